"""Supervision under overload and for long runs: every overload stops in bounded time, a
signal always leaves a partial summary (docs/runtime.md, "Supervision")."""

from __future__ import annotations

import contextlib
import datetime
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import fincoop_in_process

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
    r = fincoop_in_process(
        "run", "--set", "rate=100000", "--duration", "2", "--no-plot", "--out", str(tmp_path / "r")
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("fincoop: error: a realtime clock at 100000 Hz")


# ---------------------------------------------------------------- bounded time, with a summary


@pytest.mark.net
def test_an_overloaded_clock_stops_at_its_duration_plus_a_grace_with_a_summary(tmp_path):
    """rate=100000 with --force: the clock cannot publish its ticks in time; the run ends
    within duration + 15 s, with a summary that says why and is not complete. (Two robots:
    every role of an overloaded run spins, and the overrun is the clock's alone.)"""
    out = tmp_path / "run"
    with _launched(SW, "--set", "rate=100000", "--robots", "2", "--duration", "2", "--force", "--no-plot",
                   "--no-progress", "--out", str(out)) as proc:  # fmt: skip
        try:
            _, err = proc.communicate(timeout=2 + 15 + 30)  # +30: imports and start-up on a loaded host
        except subprocess.TimeoutExpired:
            pytest.fail("the run did not stop")
    ended = time.time()
    # from tick 0 (the clock's "starting" line; logging's local time, as time.time() reads it)
    line = next(ln for ln in (out / "processes" / "clock.log").read_text().splitlines() if "starting" in ln)
    started = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
    assert ended - started < 2 + 15, ended - started
    s = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 1
    assert s["completed"] is False and "overrun" in s["stop_reason"], s["stop_reason"]
    assert "overrun" in err.decode().strip().splitlines()[-1]


@pytest.mark.net
def test_sigterm_of_an_overloaded_run_leaves_a_partial_summary(tmp_path):
    out = tmp_path / "run"
    with _launched(SW, "--set", "rate=100000", "--robots", "2", "--duration", "60", "--force", "--no-plot",
                   "--no-progress", "--out", str(out)) as proc:  # fmt: skip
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


# ---------------------------------------------------------------- --restart robots


def _robot_pid(launcher: int, i: int) -> int:
    """The pid of robot ``i`` among the launcher's children (its command line ends ``--id i``)."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().decode().rstrip("\0").split("\0")
        except OSError:
            continue
        ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
        if ppid == launcher and "robot" in argv[:4] and argv[-2:] == ["--id", str(i)]:
            return int(d.name)
    raise AssertionError(f"no robot {i} under pid {launcher}")


@pytest.mark.net
@pytest.mark.realtime
def test_a_killed_robot_is_restarted_and_rejoins_while_the_swarm_goes_on(tmp_path):
    """--restart robots: SIGKILL robot 2 mid-run. The run completes (rc 0, where without the
    flag it fails), summary.json lists the restart and its time to rejoin, the world held the
    dead robot's body still, and the others kept moving."""
    from fincoop_net.runlog import read_log

    out = tmp_path / "run"
    with _launched(SW, "--duration", "8", "--restart", "robots", "--no-plot", "--no-progress",
                   "--out", str(out)) as proc:  # fmt: skip
        _wait_started(out, proc)
        time.sleep(2.0)
        victim = _robot_pid(proc.pid, 2)
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err.decode()[-2000:]
    s = json.loads((out / "summary.json").read_text())
    [r] = s["restarts"]
    assert r["robot"] == 2 and r["old_pid"] == victim and "SIGKILL" in r["died"]
    assert r["rejoined_s"] is not None and 0 < r["rejoined_s"] < 3.0, r  # target 2 s; a loaded host
    procs = json.loads((out / "processes.json").read_text())
    assert procs["robot/2#0"]["exit"] == -signal.SIGKILL and procs["robot/2"]["exit"] == 0
    assert procs["robot/2"]["pid"] == r["pid"]
    ticks = [x for x in read_log(out / "run.fclog").records if x["kind"] == "tick"]
    pos = [x["pos"] for x in ticks]
    k_seen = int(r["at_s"] * 100)  # 100 Hz: the tick the launcher saw it dead at
    k_dead, k_back = k_seen + 2, r["rejoin_tick"] - 1  # a tick either side for what was in flight
    assert k_back > k_dead, r  # ~0.1 s on a quiet host, seconds on a loaded one
    still = max(abs(pos[k][2][c] - pos[k_dead][2][c]) for k in range(k_dead, k_back + 1) for c in (0, 1))
    assert still < 1e-12  # no command, no motion: the world stopped the body
    moved = [math.dist(pos[k_seen][i], pos[k_seen + 50][i]) for i in (0, 1, 3, 4)]
    assert min(moved) > 1e-3, moved  # the rest tracked the moving target meanwhile


@pytest.mark.net
def test_lockstep_with_a_robot_killed_and_restarted_still_equals_simulate(tmp_path):
    """The restarted robot resumes from the monitor's record of its newest state, v_prev
    included, and the lockstep clock waits for it: the run is simulate's, bit for bit."""
    import numpy as np

    from fincoop_net.runlog import read_log
    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate

    out = tmp_path / "run"
    with _launched(SW, "--mode", "lockstep", "--duration", "3", "--restart", "robots", "--no-plot",
                   "--no-progress", "--out", str(out)) as proc:  # fmt: skip
        _wait_started(out, proc)
        log = out / "run.fclog"
        while not log.is_file() or log.stat().st_size < 10_000:  # a few ticks recorded: mid-run
            assert proc.poll() is None, "the run ended before the kill"
            time.sleep(0.01)
        os.kill(_robot_pid(proc.pid, 2), signal.SIGKILL)
        _, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err.decode()[-2000:]
    s = json.loads((out / "summary.json").read_text())
    [r] = s["restarts"]
    assert r["rejoined_s"] is not None and s["completed"] is True
    pos = np.array([x["pos"] for x in read_log(out / "run.fclog").records if x["kind"] == "tick"])
    ref = simulate(with_overrides(load(SW), duration=3.0))
    np.testing.assert_array_equal(pos, ref.positions)


def test_restart_takes_only_robots(tmp_path):
    with pytest.raises(ValueError, match="--restart must be one of robots, got 'world'"):
        plan_run(SW, restart=["world"], out=tmp_path / "run")
    assert not (tmp_path / "run").exists()
