"""Bad input and broken environments end in one line, never a traceback (docs/runtime.md).

A refusal that starts nothing runs the command line's own entry (the app ``python -m
fincoop_net`` runs) in this process through typer's CliRunner: the message is the case, and a
``python -m fincoop_net`` process costs a second of imports to refuse. An escaping exception
counts as a traceback. The real process is run where it is the case (a file-descriptor limit
on it) and by every distributed case, which starts real processes over real Zenoh sessions.
Cases that need a mount (a read-only or a tiny filesystem) skip when this machine refuses
``mount``; with FINCOOP_REQUIRE_MOUNT=1 (set by .ci/run, which runs as root) that skip is a
failure.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import fincoop_in_process

SW = "paper-ring5"


def _fincoop(*args: str, timeout: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fincoop_net", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


_cli = fincoop_in_process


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
        _one_line(_cli(*cmd, "--out", str(out)), 2, f"--out {out}", needle)
    assert f.read_text() == "x"


@pytest.mark.parametrize("cmd", [SIM, RUN], ids=["simulate", "run"])
def test_out_on_a_read_only_mount(tmp_path, cmd):
    with _mounted(tmp_path / "ro", "ro,size=64k") as ro:
        _one_line(_cli(*cmd, "--out", str(ro / "run")), 2, "Read-only file system")


def test_simulate_and_run_refuse_a_run_directory_alike(tmp_path):
    out = tmp_path / "done"
    assert _cli(*SIM, "--out", str(out)).returncode == 0
    before = sorted(p.name for p in out.iterdir())
    needle = "directory exists and is not empty"
    lines = {_one_line(_cli(*cmd, "--out", str(out)), 2, needle) for cmd in (SIM, RUN)}
    assert len(lines) == 1, lines  # the same line from both
    assert sorted(p.name for p in out.iterdir()) == before


def test_listen_garbage_is_usage_and_creates_nothing(tmp_path):
    out = tmp_path / "lg"
    _one_line(_cli(*RUN, "--out", str(out), "--listen", "garbage"), 2, "--listen 'garbage'")
    assert not out.exists()


@pytest.mark.net  # starts a swarm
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
    _one_line(_cli(*SIM, *XI, "--out", str(out)), 1, "tick 0", "robot 0", "not finite")
    assert not (out / "summary.json").exists()  # no summary judged on NaN positions
    from fincoop_net.runlog import read_log

    assert read_log(out / "run.fclog").end["reason"].startswith("failed: tick 0")


@pytest.mark.net  # starts a swarm
def test_run_stops_on_a_non_finite_state(tmp_path):
    out = tmp_path / "nan"
    line = _one_line(_fincoop(*RUN, *XI, "--out", str(out)), 1, "tick 0", "not finite", "robot ")
    assert "stalled" not in line


# ---------------------------------------------------------------- resource limits

BIG = """name = "big"
duration = 10.0
rate = 20.0

[robots]
radius = 0.05
initial = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
graph = "ring"
body = "point"

[target]
kind = "circle"
center = [0.0, 0.0]
radius = 5.0
omega = 0.1

[workspace]
min = [-100.0, -100.0]
max = [100.0, 100.0]
"""


def test_ten_thousand_robots_are_refused_up_front():
    """What the machine has now against what the run would take (both modes plan alike)."""
    from fincoop_net.net.host import Capacity, capacity_problem, measure_capacity

    cap = measure_capacity()
    assert cap.mem_available_kib and cap.own_private_kib > 0
    line = capacity_problem(10_000, 3, True, cap)
    assert line is not None and "10000 robot processes" in line and "memory" in line and "--force" in line
    assert capacity_problem(5, 3, True, cap) is None  # the paper's swarm fits anywhere this runs
    tight = Capacity(10**9, 100, None, None, 20_000)
    assert "pid_max" in capacity_problem(50, 3, True, tight)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_big_run_refused_with_one_line_and_nothing_started(tmp_path, mode):
    (tmp_path / "big.toml").write_text(BIG)
    out = tmp_path / "big"
    # a safety net, should the check ever go: with 256 files the launcher runs out of pipes
    # after ~120 forks instead of filling the machine
    argv = ["prlimit", "--nofile=256:256", sys.executable, "-m", "fincoop_net", "run", "big.toml",
            "--robots", "10000", "--mode", mode, "--out", str(out), "--no-plot"]  # fmt: skip
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    line = _one_line(p, 2, "cannot hold 10000 robot processes", "memory", "--force")
    assert "Traceback" not in line and not out.exists()


@pytest.mark.net  # starts a swarm
def test_a_process_limit_refuses_and_force_insists(tmp_path):
    """RLIMIT_NOFILE 65 (hard, so the launcher cannot raise it): one robot needs ~66 files."""
    run1 = ("run", SW, "--robots", "1", "--mode", "lockstep", "--duration", "0.2", "--no-plot")
    pre = ["prlimit", "--nofile=65:65", sys.executable, "-m", "fincoop_net"]

    def go(*extra):
        return subprocess.run([*pre, *run1, *extra], capture_output=True, text=True, timeout=120)

    _one_line(go("--out", str(tmp_path / "a")), 2, "RLIMIT_NOFILE is 65", "--force")
    p = go("--out", str(tmp_path / "b"), "--force")
    assert p.returncode == 0, p.stderr[-2000:]
    assert "fincoop: warning: this machine cannot hold" in p.stderr and "--force: starting anyway" in p.stderr


FORK_FAILS = """
import errno, os, subprocess, sys
from fincoop_net.cli import run_args
from fincoop_net.net import spawner
kind, nth = sys.argv[1], int(sys.argv[2])
calls = [0]
if kind == "popen":
    real = subprocess.Popen
    def popen(*a, **kw):
        calls[0] += 1
        if calls[0] == nth:
            raise BlockingIOError(errno.EAGAIN, os.strerror(errno.EAGAIN))
        return real(*a, **kw)
    subprocess.Popen = popen  # the module children.py starts every exec'd child with
else:
    real = os.fork
    def fork():
        calls[0] += 1
        if calls[0] == nth:
            raise BlockingIOError(errno.EAGAIN, os.strerror(errno.EAGAIN))
        return real()
    spawner.os.fork = fork
sys.exit(run_args(sys.argv[3:]))
"""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except OSError:
        return False


FORK_CASES = [("popen", 2, "clock"), ("popen", 4, "robot 0"), ("fork", 3, "robot 2")]


@pytest.mark.net  # starts a swarm
@pytest.mark.parametrize("kind,nth,who", FORK_CASES)
def test_a_fork_failure_is_one_line_and_a_clean_stop(tmp_path, kind, nth, who):
    """fork() returning EAGAIN (a process limit) at the nth process: the launcher says so in one
    line and stops the processes it had started (real ones, joined to its real router)."""
    import json

    out = tmp_path / "run"
    env = {**os.environ, "FINCOOP_PREFORK": "0" if kind == "popen" else "1"}
    p = subprocess.run(
        [sys.executable, "-c", FORK_FAILS, kind, str(nth), *RUN, "--out", str(out)],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    _one_line(p, 1, f"cannot start {who}", "Resource temporarily unavailable")
    if kind == "popen":  # processes had been started: they are named, each reaped
        info = json.loads((out / "processes.json").read_text())
        kids = {k: v for k, v in info.items() if k != "router"}
        assert kids and all(v["exit"] is not None for v in kids.values()), info
        assert not any(_alive(v["pid"]) for v in kids.values())
    else:  # the forked robots were stopped before anything else started: nothing is left behind
        assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


# ---------------------------------------------------------------- a full disk


def _procs_mentioning(text: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            with contextlib.suppress(OSError):
                if text in (d / "cmdline").read_bytes().decode(errors="replace") and _alive(int(d.name)):
                    pids.append(int(d.name))
    return pids


def test_simulate_on_a_full_disk(tmp_path):
    with _mounted(tmp_path / "full", "size=200k") as full:
        out = full / "sim"
        _one_line(_cli("simulate", SW, "--duration", "20", "--no-plot", "--out", str(out)), 1,
                  "no space left on device writing run.fclog")  # fmt: skip
        assert not (out / "summary.json").exists()


@pytest.mark.net  # starts a swarm
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_run_on_a_full_disk_stops_the_swarm_in_one_line(tmp_path, mode):
    from fincoop_net.runlog import read_log

    with _mounted(tmp_path / "full", "size=200k") as full:
        out = full / "run"
        cmd = ("run", SW, "--mode", mode, "--duration", "20", "--no-plot", "--no-progress", "--out", str(out))
        _one_line(_fincoop(*cmd), 1, "no space left on device writing run.fclog")
        assert _procs_mentioning(str(out)) == []  # every process of the run is gone
        for name in ("processes.json", "summary.json", "scenario.toml"):  # whole or absent
            f = out / name
            assert not f.exists() or f.stat().st_size > 0, name
        assert (out / "scenario.toml").stat().st_size > 0
        log = read_log(out / "run.fclog")  # what was written replays
        assert any(r["kind"] == "tick" for r in log.records)


# ---------------------------------------------------------------- the monitor's memory


@pytest.mark.net  # starts a swarm
def test_a_long_lockstep_run_keeps_the_monitors_maps_bounded(tmp_path):
    """500 ticks of 5 robots: the per-tick maps hold a window's worth of ticks (50), not the
    run (maps that kept every tick would hold 10 windows' worth here, five times the bound)."""
    import json

    out = tmp_path / "long"
    p = _fincoop("run", SW, "--mode", "lockstep", "--duration", "5", "--no-plot", "--no-progress",
                 "--out", str(out), timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    held, window = s["monitor_held_peak"], 50  # WINDOW_S / dt ticks stay open for late states
    assert s["ticks"] == 500 and s["step_latency_ms"]["samples"] == 500 * 5
    # at most two windows' worth (a record also waits for the next frame's commands, a busy
    # machine delivers a few ticks late): bounded, against 500 ticks of the run
    assert held["arrival"] <= 5 * 2 * window, held
    assert held["sent"] <= 2 * window and held["states"] <= window, held


# ---------------------------------------------------------------- stop_reason names the first failure


def _child_pid(launcher: int, needle: str) -> int:
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            stat = (d / "stat").read_text()
            if int(stat[stat.rindex(")") + 2 :].split()[1]) != launcher:
                continue
            if needle in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode():
                return int(d.name)
    raise AssertionError(f"no child of {launcher} runs {needle!r}")


def _started(out: Path, timeout: float = 60.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    log = out / "run.fclog"
    while not (log.is_file() and log.stat().st_size > 30_000):  # ticks are flowing
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.1)


@pytest.mark.net  # starts a swarm
@pytest.mark.parametrize(
    "victim,needle,says",
    [("clock", " clock ", "clock"), ("robot 3", "--id 3", "robot 3"), ("launcher", None, "interrupted")],
)
def test_stop_reason_names_the_first_failure(tmp_path, victim, needle, says):
    import json
    import signal

    out = tmp_path / "run"
    argv = [sys.executable, "-m", "fincoop_net", "run", SW, "--duration", "60", "--no-plot", "--no-progress",
            "--out", str(out)]  # fmt: skip
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _started(out)
        if needle is None:
            p.send_signal(signal.SIGINT)  # a terminal's Ctrl-C reaches only the launcher
        else:
            os.kill(_child_pid(p.pid, needle), signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode != 0
    s = json.loads((out / "summary.json").read_text())
    assert says in s["stop_reason"] and s["completed"] is False, (s["stop_reason"], err[-1000:])
    if needle is not None:
        assert "died" in s["stop_reason"] and "SIGKILL" in s["stop_reason"], s["stop_reason"]
    assert "signal 15" not in s["stop_reason"]


def test_a_fault_after_the_end_of_the_run_is_refused(tmp_path):
    out = tmp_path / "f"
    _one_line(
        _cli("run", SW, "--duration", "5", "--fault", "kill=2@10s", "--out", str(out), "--no-plot"),
        2, "kill=2@10s", "after the end of the run", "never happen",
    )  # fmt: skip
    assert not out.exists()


def test_summary_table_says_what_collisions_count():
    from rich.console import Console

    from fincoop_net.rundir import summary_table

    console = Console(width=120, record=True)
    console.print(summary_table({"collisions": 0, "contacts": {"robot_robot": 7, "robot_obstacle": 0}}))
    text = console.export_text()
    assert "obstacle contacts" in text and "robot-robot contacts" in text and "7" in text
    assert "│ collisions" not in text
