"""Bad input and broken environments end in one line, never a traceback (docs/runtime.md).

Every case runs the real command line (``python -m fincoop_net``); the distributed ones start
real processes over real Zenoh sessions. Cases that need a mount (a read-only or a tiny
filesystem) skip when this machine refuses ``mount``; with FINCOOP_REQUIRE_MOUNT=1 (set by
.ci/run, which runs as root) that skip is a failure.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

SW = "paper-ring5"


def _fincoop(*args: str, timeout: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fincoop_net", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


def _one_line(p: subprocess.CompletedProcess, rc: int, *needles: str) -> str:
    """``p`` failed with ``rc`` and said why in one ``fincoop: error:`` line, nothing more."""
    err = [ln for ln in p.stderr.splitlines() if ln.strip() and "warning" not in ln]
    assert p.returncode == rc, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr and "╭" not in p.stderr, p.stderr[-2000:]
    assert len(err) == 1 and err[0].startswith("fincoop: error: "), p.stderr[-2000:]
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


@contextlib.contextmanager
def _mounted(where: Path, options: str):
    """A tmpfs mounted at ``where`` with ``options``; skip (or fail, FINCOOP_REQUIRE_MOUNT=1)
    when this machine does not let us mount."""
    where.mkdir(parents=True, exist_ok=True)
    argv = ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)]
    p = subprocess.run(argv, capture_output=True, text=True)
    if p.returncode != 0:
        why = f"cannot mount a tmpfs ({options}): {p.stderr.strip() or p.returncode}"
        if os.environ.get("FINCOOP_REQUIRE_MOUNT") == "1":
            pytest.fail(f"{why}, and FINCOOP_REQUIRE_MOUNT=1")
        pytest.skip(why)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


# ---------------------------------------------------------------- --out that cannot hold a run

RUN = ("run", SW, "--mode", "lockstep", "--duration", "0.2", "--no-plot", "--no-progress")
SIM = ("simulate", SW, "--duration", "0.2", "--no-plot")


@pytest.mark.parametrize("cmd", [SIM, RUN], ids=["simulate", "run"])
def test_out_not_a_directory(tmp_path, cmd):
    f = tmp_path / "afile"
    f.write_text("x")
    for out, needle in ((f, "exists and is not a directory"), ("/dev/null", "exists and is not a directory"),
                        ("/proc/x", "cannot create a run directory")):  # fmt: skip
        _one_line(_fincoop(*cmd, "--out", str(out)), 2, f"--out {out}", needle)
    assert f.read_text() == "x"


@pytest.mark.parametrize("cmd", [SIM, RUN], ids=["simulate", "run"])
def test_out_on_a_read_only_mount(tmp_path, cmd):
    with _mounted(tmp_path / "ro", "ro,size=64k") as ro:
        _one_line(_fincoop(*cmd, "--out", str(ro / "run")), 2, "Read-only file system")


def test_simulate_and_run_refuse_a_run_directory_alike(tmp_path):
    out = tmp_path / "done"
    assert _fincoop(*SIM, "--out", str(out)).returncode == 0
    before = sorted(p.name for p in out.iterdir())
    needle = "directory exists and is not empty"
    lines = {_one_line(_fincoop(*cmd, "--out", str(out)), 2, needle) for cmd in (SIM, RUN)}
    assert len(lines) == 1, lines  # the same line from both
    assert sorted(p.name for p in out.iterdir()) == before


def test_listen_garbage_is_usage_and_creates_nothing(tmp_path):
    out = tmp_path / "lg"
    _one_line(_fincoop(*RUN, "--out", str(out), "--listen", "garbage"), 2, "--listen 'garbage'")
    assert not out.exists()


def test_a_failed_start_leaves_the_out_dir_reusable(tmp_path):
    out = tmp_path / "again"
    # parses, but no local interface has this address: the router cannot bind it
    _one_line(_fincoop(*RUN, "--out", str(out), "--listen", "tcp/192.0.2.1:7447"), 1, "router")
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())
    p = _fincoop(*RUN, "--out", str(out))
    assert p.returncode == 0, p.stderr[-2000:]
    assert (out / "summary.json").is_file()


# ---------------------------------------------------------------- a law that overflows

XI = ("--set", "algorithm.xi2=1e308")


def test_simulate_stops_on_a_non_finite_state(tmp_path):
    out = tmp_path / "nan"
    _one_line(_fincoop(*SIM, *XI, "--out", str(out)), 1, "tick 0", "robot 0", "not finite")
    assert not (out / "summary.json").exists()  # no summary judged on NaN positions
    from fincoop_net.runlog import read_log

    assert read_log(out / "run.fclog").end["reason"].startswith("failed: tick 0")


def test_run_stops_on_a_non_finite_state(tmp_path):
    out = tmp_path / "nan"
    line = _one_line(_fincoop(*RUN, *XI, "--out", str(out)), 1, "tick 0", "not finite", "robot ")
    assert "stalled" not in line
