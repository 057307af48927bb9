"""Supervision under overload and for long runs: every overload stops in bounded time, a
signal always leaves a partial summary (docs/runtime.md, "Supervision")."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fincoop_net.net.host import rate_problem
from fincoop_net.net.launcher import plan_run

SW = "paper-ring5"


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fincoop_net", *args]


@contextlib.contextmanager
def _launched(*args: str):
    """``fincoop run ARGS`` in its own process group, killed (group and all) on the way out."""
    proc = subprocess.Popen(
        _cmd("run", *args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _wait_started(out: Path, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    log = out / "processes" / "clock.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.is_file() and "starting" in log.read_text():
            return
        assert proc.poll() is None, f"fincoop run exited early: {proc.returncode}"
        time.sleep(0.05)
    raise AssertionError("the run did not start")


# ---------------------------------------------------------------- a rate the machine cannot serve


def test_a_rate_no_machine_serves_is_refused_before_anything_starts(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ValueError) as e:
        plan_run(SW, settings=["rate=100000"], duration=2.0, out=out)
    line = str(e.value)
    assert "\n" not in line and "100000 Hz" in line and "--force" in line
    assert not out.exists()  # refused before the run directory was made


def test_rate_problem_only_far_beyond_the_load_warning():
    assert rate_problem(5, 100.0, "realtime", 2) is None  # the paper's swarm
    assert rate_problem(100, 20.0, "realtime", 2) is None  # warned about, but it runs
    assert rate_problem(100, 100.0, "realtime", 2) is None  # 7.5 CPU-s/s: heavily overloaded, runs
    assert rate_problem(5, 100000.0, "lockstep", 2) is None  # lockstep only takes longer
    assert "more than one core" in rate_problem(1, 2000.0, "realtime", 64)  # one robot alone cannot
    assert "cores" in rate_problem(300, 100.0, "realtime", 2)


def test_cli_refuses_it_in_one_line_with_exit_2(tmp_path):
    r = subprocess.run(
        _cmd("run", "--set", "rate=100000", "--duration", "2", "--no-plot", "--out", str(tmp_path / "r")),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("fincoop: error: a realtime clock at 100000 Hz")


# ---------------------------------------------------------------- bounded time, with a summary


@pytest.mark.net
def test_an_overloaded_clock_stops_at_its_duration_plus_a_grace_with_a_summary(tmp_path):
    """rate=100000 with --force: the clock cannot publish its ticks in time; the run ends
    within duration + 15 s, with a summary that says why and is not complete."""
    out = tmp_path / "run"
    t0 = time.monotonic()
    with _launched(SW, "--set", "rate=100000", "--duration", "2", "--force", "--no-plot", "--no-progress",
                   "--out", str(out)) as proc:  # fmt: skip
        try:
            _, err = proc.communicate(timeout=2 + 15 + 10)  # +10: start-up on a loaded host
        except subprocess.TimeoutExpired:
            pytest.fail("the run did not stop")
    wall = time.monotonic() - t0
    s = json.loads((out / "summary.json").read_text())
    startup = s.get("startup_s") or 0.0
    assert wall - startup < 2 + 15, (wall, startup)
    assert proc.returncode == 1
    assert s["completed"] is False and "overrun" in s["stop_reason"], s["stop_reason"]
    assert "overrun" in err.decode().strip().splitlines()[-1]


@pytest.mark.net
def test_sigterm_of_an_overloaded_run_leaves_a_partial_summary(tmp_path):
    out = tmp_path / "run"
    with _launched(SW, "--set", "rate=100000", "--duration", "60", "--force", "--no-plot", "--no-progress",
                   "--out", str(out)) as proc:  # fmt: skip
        _wait_started(out, proc)
        time.sleep(1.5)  # the roles' queues are flooded by now
        proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            pytest.fail("SIGTERM did not stop the run")
    assert proc.returncode == 128 + signal.SIGTERM
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and "SIGTERM" in s["stop_reason"]
    procs = json.loads((out / "processes.json").read_text())
    killed = [k for k, v in procs.items() if k != "router" and v["exit"] == -signal.SIGKILL]
    assert killed == [], procs  # every role shut down on SIGTERM, none needed SIGKILL
