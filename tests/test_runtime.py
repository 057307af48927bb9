"""The distributed runtime end to end: `fincoop run` with real processes on loopback.

Every run has its own router on a free port, so tests never meet. Each test kills what it
started, even on failure.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from helpers import load_file, world_stops

from fincoop_net.net import messages as m
from fincoop_net.net import robot as robot_mod
from fincoop_net.net.session import free_port, loopback_endpoint, make_config, open_session
from fincoop_net.runlog import read_log
from fincoop_net.scenario import load, with_overrides
from fincoop_net.scenario.generate import user_text
from fincoop_net.sim import simulate

assert_contract = load_file("scripts/contract.py").assert_contract

pytestmark = pytest.mark.net

SW = "paper-ring5"


# ---------------------------------------------------------------- helpers


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fincoop_net", *args]


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (a /proc scan: no psutil needed)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == pid:
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().rstrip("\0").split("\0")
    except OSError:
        return []


def _kill_all(pids) -> None:
    for p in pids:
        if _alive(p):
            os.kill(p, signal.SIGKILL)


def _wait_started(run_dir: Path, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    log = run_dir / "processes" / "clock.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.is_file() and "starting" in log.read_text():
            return
        assert proc.poll() is None, f"fincoop run exited early: {proc.returncode}"
        time.sleep(0.05)
    raise AssertionError("the run did not start")


def _wait_gone(pids, timeout: float = 10.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def _run(args: list[str], timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run(_cmd("run", *args), capture_output=True, text=True, timeout=timeout)


def _contract_ok(run_dir: Path) -> None:
    """summary.json has every key of its mode, with the right types (scripts/contract.py)."""
    assert_contract(run_dir)


def _recorded(run_dir: Path) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    lg = read_log(run_dir / "run.fclog")
    ticks = [r for r in lg.records if r["kind"] == "tick"]
    assert [r["k"] for r in ticks] == list(range(len(ticks)))
    return np.array([r["pos"] for r in ticks]), np.array([r["vel"] for r in ticks]), lg.records


# ---------------------------------------------------------------- lockstep == simulate


def _lockstep_against_simulate(scenario: str, out: Path) -> tuple[dict, np.ndarray, list[dict]]:
    """`fincoop run SCENARIO --mode lockstep` for 2 s against simulate of the same scenario:
    the recorded positions, velocities and headings must be simulate's floats exactly, not
    nearly. Returns the summary, the recorded headings and the records."""
    args = ["--mode", "lockstep", "--duration", "2", "--out", str(out), "--no-plot", "--no-progress"]
    r = _run([scenario, *args])
    assert r.returncode == 0, r.stderr
    _contract_ok(out)
    pos, vel, records = _recorded(out)
    ref = simulate(with_overrides(load(scenario), duration=2.0))
    assert pos.shape == ref.positions.shape
    np.testing.assert_array_equal(pos, ref.positions)
    np.testing.assert_array_equal(vel, ref.velocities)
    heading = np.array([rec["heading"] for rec in records if rec["kind"] == "tick"])
    np.testing.assert_array_equal(heading, ref.headings)
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "lockstep" and s["completed"]
    assert s["final_positions"] == ref.positions[-1].tolist()
    return s, heading, records


@pytest.mark.parametrize(("name", "kinematics"), [(SW, "single-integrator"), ("unicycle-ring5", "unicycle")])
def test_lockstep_equals_simulate(tmp_path, name, kinematics):
    """Every kinematics: the robots' processes, the world's and the monitor's record give
    simulate's floats exactly."""
    s, heading, records = _lockstep_against_simulate(name, tmp_path / "run")
    assert s["kinematics"] == kinematics
    if kinematics == "unicycle":  # the bodies turned: a heading that stayed put tests nothing
        assert np.ptp(heading[:, 0]) > 0.1
    roles = {"launcher", "monitor", "clock", "world", *(f"robot/{i}" for i in range(5))}
    assert set(s["processes"]) >= roles
    assert len(set(s["processes"].values())) == len(s["processes"])  # a pid each
    assert records[-1] == {"kind": "end", "t": 2.0, "ticks": 200, "reason": "done"}


def _random_scenario(seed: int, path: Path) -> Path:
    """The scenario of ``seed`` that scripts/random_scenarios.py sweeps (the kind a user writes)."""
    path.write_text(user_text(seed))
    return path


# seed 1: point bodies, an edge list, waypoints, 100 Hz; 5: 11 unicycles on a path graph
# between two obstacles at 20 Hz; 31: two unicycle points
@pytest.mark.parametrize("seed", [1, 5, 31])
def test_lockstep_equals_simulate_on_random_scenarios(tmp_path, seed):
    """Scenarios unlike the built-ins take the same path, exactly, with no contact."""
    scn_file = _random_scenario(seed, tmp_path / f"s{seed}.toml")
    s, _, _ = _lockstep_against_simulate(str(scn_file), tmp_path / "run")
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}


def test_lockstep_world_behind_the_clock_still_sends_the_last_pose(tmp_path):
    """A world that is mostly descheduled (SIGSTOP 40 ms, SIGCONT 1 ms, as on a loaded host)
    gets the clock's stop with the last commands (tick K-1), or before some of them (the
    router keeps each sender's order, not one sender's against another's): it must still
    apply them and publish pose K, the run's last record, so the run ends where simulate
    does. (Off by one step in 4 of 5 such runs when the stop was obeyed at once.)"""
    out = tmp_path / "run"
    argv = _cmd("run", SW, "--mode", "lockstep", "--duration", "0.5", "--out", str(out), "--no-plot")
    proc = subprocess.Popen([*argv, "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    world = None
    try:
        deadline = time.monotonic() + 30
        while world is None and proc.poll() is None:
            assert time.monotonic() < deadline, "no world process"
            world = next((c for c in _children(proc.pid) if _cmdline(c)[:2] == ["fincoop", "world"]), None)
            time.sleep(0.01)
        while proc.poll() is None and _alive(world):
            with contextlib.suppress(ProcessLookupError):
                os.kill(world, signal.SIGSTOP)
                time.sleep(0.04)
                os.kill(world, signal.SIGCONT)
            time.sleep(0.001)
        _, err = proc.communicate(timeout=60)
    finally:
        if world is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(world, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err.decode()[-2000:]
    ref = simulate(with_overrides(load(SW), duration=0.5))
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["ticks"] == 50
    assert np.abs(np.array(s["final_positions"]) - ref.positions[-1]).max() <= 1e-9
    pos, _, _ = _recorded(out)
    assert np.abs(pos - ref.positions).max() <= 1e-9


# ---------------------------------------------------------------- realtime paper-ring5


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rt") / "run"
    t0 = time.monotonic()
    # 12 s: simulate settles at ~7 s; the margin absorbs a descheduled robot on a busy machine
    r = _run([SW, "--mode", "realtime", "--duration", "12", "--out", str(out), "--no-plot", "--no-progress"])
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "summary.json").read_text()), wall


@pytest.mark.realtime
def test_realtime_completes_settles_without_collision(realtime_run):
    out, s, wall = realtime_run
    _contract_ok(out)
    assert s["mode"] == "realtime" and s["completed"]
    assert s["ticks"] == 1200
    assert s["collisions"] == 0
    if s["settling_time_s"] is None:
        # Only a stall of the host does this (docs/runtime.md, "The VM's floor"): the world
        # stops every robot for the ticks it could not serve (their commands came late), the
        # robots fall behind the moving target, and a stall in the last seconds of the run
        # leaves them no time to close up. The log shows it: ticks after the settling time of
        # a quiet run (~8.2 s) on which the world stopped all five at once.
        _, _, records = _recorded(out)
        stalls = [t for t, idle in world_stops(records) if t >= 8.0 and len(idle) == 5]
        assert stalls, "did not settle, and no host stall explains it"
    else:
        # A quiet run settles at ~8.2 s. Ticks on which the world stopped robots (host stalls,
        # as above) hold the swarm back by about as long: the bound moves by the mean time each
        # robot was stopped before it settled, so a slow law on a quiet host still fails.
        settle = s["settling_time_s"]
        _, _, records = _recorded(out)
        stopped = sum(len(idle) for t, idle in world_stops(records) if t < settle) / s["robots"]
        assert settle < 11.0 + stopped * load(SW).dt, (settle, stopped)
    assert 12.0 <= wall < 40.0  # realtime: paced by the wall clock
    lat = s["latency_ms"]
    assert 0 < lat["p50"] <= lat["p99"]
    # Misses come in machine-wide stall episodes (docs/runtime.md, "The VM's floor": a host
    # that stalls for tens of ms a few times a second makes every robot miss those ticks at
    # 100 Hz). The total bound leaves room for that; a robot late as a rule is caught per
    # robot just below.
    assert 0 <= s["missed_ticks"] < 0.35 * 5 * 1200
    # no robot is late as a rule: each robot's median tick-to-monitor latency is within one
    # period of the swarm's (stall episodes cannot move a median, a robot that misses most
    # ticks or answers a tick late does). The swarm's own median is the host's: it read
    # 12-13 ms for every robot at once beside CPU-bound idle-priority work on both cores
    # (--realtime-apart); a pipeline late as a rule (beyond 3 periods) still fails.
    _, _, records = _recorded(out)
    lat_by_robot = np.array(
        [[np.inf if x is None else x for x in r["latency_ms"]] for r in records if r["kind"] == "tick"]
    )
    period_ms = 1e3 / load(SW).rate
    med = np.median(lat_by_robot, axis=0)
    swarm = float(np.median(med))
    assert swarm < 3 * period_ms and (med < swarm + period_ms).all(), med


@pytest.mark.realtime
def test_realtime_robots_hear_only_neighbours(realtime_run):
    _, s, _ = realtime_run
    graph = load(SW).graph
    assert len(s["robot_stats"]) == 5
    for i, st in s["robot_stats"].items():
        want = {str(j) for j in graph[int(i)]} | {"clock", "world"}  # the world: its pose
        assert set(st["per_sender"]) == want, (i, st["per_sender"])
        heard = dict(st["per_sender"])
        clock = heard.pop("clock")
        assert all(v > 1100 for v in heard.values()), heard  # heard nearly every tick
        # the clock only before the start and over the run's last END_LISTEN_S (its stop):
        # while the plant's poses come, a controller takes its ticks from the scenario
        end = math.ceil(robot_mod.END_LISTEN_S * load(SW).rate)
        assert 2 <= clock <= end + 20, clock


# ---------------------------------------------------------------- junk on every key


def _junk_state(rid: int) -> list[bytes]:
    good = m.encode_state(m.StateMsg(SW, rid, 0, 0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
    d = msgpack.unpackb(good)
    return [
        b"\xc1\xc1 not msgpack",
        good[: len(good) // 2],  # truncated
        b"\x92" + b"\x00" * (m.MAX_PAYLOAD + 10),  # oversized
        msgpack.packb(d | {"k": "seven"}),  # wrong-typed
        msgpack.packb(d | {"pos": [math.nan, 0.0]}),  # not finite
        msgpack.packb(d | {"v": 99}),  # wrong schema version
        msgpack.packb(d | {"id": rid + 1}),  # sender id does not match the key
        msgpack.packb([1, 2, 3]),  # not a map
        good,  # valid, but tick 0 again after the start: backwards
    ]


def _junk_clock() -> list[bytes]:
    good = m.encode_tick(m.TickMsg(SW, 0, 0.0, 0.01, (9.0, 9.0), (0.0, 0.0), 0.0))
    d = msgpack.unpackb(good)
    return [
        b"",
        b"\xff" * 40,
        good[:-3],
        b"\xc4" + b"\x01" * (m.MAX_PAYLOAD + 1),
        msgpack.packb(d | {"U": "north"}),
        msgpack.packb(d | {"dt": -1.0}),
        msgpack.packb(d | {"type": "bogus"}),
        good,  # valid, but tick 0 after tick >= 5: backwards
    ]


def test_junk_on_every_key_is_rejected_and_counted(tmp_path):
    import zenoh

    n, k_total = 5, 600
    port = free_port()
    out = tmp_path / "run"
    args = [SW, "--mode", "lockstep", "--duration", "6", "--out", str(out), "--no-plot", "--no-progress"]
    proc = subprocess.Popen(
        _cmd("run", *args, "--listen", loopback_endpoint(port)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    sent: dict[str, int] = {}
    pids: list[int] = []
    try:
        conf = make_config("client", connect=[loopback_endpoint(port)])
        with open_session(conf, timeout_s=20) as session:
            newest = [-1]

            def on_tick(sample):
                with contextlib.suppress(m.BadMessage):
                    newest[0] = max(newest[0], m.decode_tick(sample.payload.to_bytes(), SW).k)

            sub = session.declare_subscriber(m.clock_key(SW), on_tick, allowed_origin=zenoh.Locality.REMOTE)
            targets = {m.clock_key(SW): _junk_clock()}
            for i in range(n):
                targets[m.state_key(SW, i)] = _junk_state(i)
            targets[m.state_key(SW, 99)] = _junk_state(99)  # no such robot
            targets[m.alive_key(SW, "robot", 0)] = [b"put on a liveliness key"]
            targets[f"fincoop/{SW}/nonsense"] = [b"\x00"]
            deadline = time.monotonic() + 30
            while newest[0] < 5:  # after the start, so a valid old tick is "backwards"
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(0.005)
            pids = _children(proc.pid)
            # stop the flood 400 ticks (~0.6 s of lockstep here) before the end, so that every
            # junk message is through the router long before the stop: the counts below are exact
            deadline = time.monotonic() + 120
            while newest[0] < k_total - 400:
                assert time.monotonic() < deadline and proc.poll() is None, "the run stalled under junk"
                for key, payloads in targets.items():
                    for p in payloads:
                        session.put(key, p, congestion_control=zenoh.CongestionControl.BLOCK)
                        sent[key] = sent.get(key, 0) + 1
                time.sleep(0.01)
            sub.undeclare()
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _kill_all(pids)
    assert proc.returncode == 0, stderr.decode()
    _contract_ok(out)
    s = json.loads((out / "summary.json").read_text())
    by = s["messages"]["rejected_by"]
    total = sum(sent.values())
    assert total > 500
    # Everything sent under the swarm reached the monitor and was rejected, one by one.
    assert by["monitor"] == total
    # The clock hears robot/*/state: every robot key, including the unknown robot 99.
    assert by["clock"] == sum(v for key, v in sent.items() if key.endswith("/state"))
    assert by["world"] == sent[m.clock_key(SW)]  # the world hears the clock (and commands)
    graph = load(SW).graph
    for i in range(n):
        want = sent[m.clock_key(SW)] + sum(sent[m.state_key(SW, j)] for j in graph[i])
        assert by[f"robot/{i}"] == want
        # junk flooded every robot key, yet robot i heard only its neighbours (and the clock)
        assert set(s["robot_stats"][str(i)]["per_sender"]) == {str(j) for j in graph[i]} | {"clock", "world"}
    assert s["messages"]["rejected"] == sum(by.values())
    # ... and the run is still exactly the simulation.
    pos, _, _ = _recorded(out)
    ref = simulate(with_overrides(load(SW), duration=6.0))
    assert np.abs(pos - ref.positions).max() <= 1e-9


# ---------------------------------------------------------------- supervision


def _start_long_run(tmp_path, *extra: str) -> tuple[subprocess.Popen, Path, list[int]]:
    out = tmp_path / "run"
    args = [
        SW,
        "--mode",
        "realtime",
        "--duration",
        "60",
        "--out",
        str(out),
        "--no-plot",
        "--no-progress",
        *extra,
    ]
    proc = subprocess.Popen(_cmd("run", *args), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_started(out, proc)
    except BaseException:
        _kill_all(_children(proc.pid))
        proc.kill()
        proc.wait()
        raise
    kids = _children(proc.pid)
    assert len(kids) == 8  # monitor, clock, world, 5 robots
    return proc, out, kids


@contextlib.contextmanager
def _long_run(tmp_path, *extra: str):
    """_start_long_run's (proc, out, kids), each process killed on the way out."""
    proc, out, kids = _start_long_run(tmp_path, *extra)
    try:
        yield proc, out, kids
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _kill_all(kids)


def test_sigterm_stops_every_process(tmp_path):
    with _long_run(tmp_path) as (proc, out, kids):
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=20)
        assert proc.returncode == 128 + signal.SIGTERM
        assert "SIGTERM" in stderr.decode()
        assert _wait_gone(kids, 5) == []
    # the monitor shut down cleanly: an end record and a partial summary
    _, _, records = _recorded(out)
    assert records[-1]["kind"] == "end" and records[-1]["reason"] != "done"
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False


def test_sigkill_of_a_robot_is_detected_and_reported(tmp_path):
    with _long_run(tmp_path) as (proc, out, kids):
        victim = next(p for p in kids if _cmdline(p)[-2:] == ["--id", "2"])
        time.sleep(0.3)
        os.kill(victim, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=20)
        err = stderr.decode()
        assert proc.returncode == 1
        assert f"robot 2 (pid {victim}) died: killed by SIGKILL" in err
        assert len(err.strip().splitlines()) == 1  # one line, no traceback
        assert _wait_gone(kids, 5) == []
    _, _, records = _recorded(out)
    left = [r for r in records if r["kind"] == "event" and r["event"] == "left"]
    assert {"role": "robot", "id": "2"} in [r["detail"] for r in left]


def test_sigterm_of_the_clock_alone_stops_every_robot_cleanly(tmp_path):
    """The clock, stopped by a signal, publishes its stop: the world obeys it and poses no
    more, and the robots -- realtime controllers that do not hear the clock mid-run -- listen
    once their poses stop and obey it too (exit 0, the clock's reason in their logs)."""
    with _long_run(tmp_path) as (proc, out, kids):
        clock = next(p for p in kids if "clock" in _cmdline(p)[:4])  # python -m fincoop_net clock
        time.sleep(1.0)
        os.kill(clock, signal.SIGTERM)
        _, stderr = proc.communicate(timeout=30)
        # the launcher's line names the first role that ended failed: the clock (its 143), or
        # the monitor with the clock's stop as its reason when it ended first (the clock stays
        # while robots are up, clock.SIGNAL_STOP_WAIT_S)
        err = stderr.decode()
        assert proc.returncode == 1 and ("clock (pid" in err or "clock stopped by signal 15" in err), err
        assert _wait_gone(kids, 5) == []
    procs = json.loads((out / "processes.json").read_text())
    ended = {k: v["exit"] for k, v in procs.items() if k.startswith(("robot/", "world"))}
    assert ended == {"world": 0, **{f"robot/{i}": 0 for i in range(5)}}, procs
    for i in range(5):
        log = (out / "processes" / f"robot-{i}.log").read_text()
        assert "clock stopped by signal 15" in log, log[-1000:]


def test_sigkill_of_the_launcher_leaves_no_orphan(tmp_path):
    with _long_run(tmp_path) as (proc, _, kids):
        proc.kill()
        proc.wait()
        assert _wait_gone(kids, 10) == []  # PR_SET_PDEATHSIG took them with it


@pytest.mark.parametrize("last_tick", [True, False], ids=["after-last-tick", "mid-run"])
def test_robot_whose_clock_vanishes_without_a_stop(tmp_path, last_tick):
    """A stand-in clock publishes ticks, then closes its session with no stop message (a
    stop lost on an overloaded machine, or a crashed clock). A robot that has acted on every
    tick ends 0 (the run is over); one that has not ends 1 with the reason, after its grace."""
    import zenoh

    from fincoop_net.core.agent import tick_of

    scn = with_overrides(load(SW), duration=0.2)  # 20 ticks
    port = free_port()
    ep = loopback_endpoint(port)
    with open_session(make_config("router", listen=[ep]), timeout_s=10):  # the swarm's router
        conf = make_config("client", connect=[ep])
        with open_session(conf, timeout_s=10) as clock:
            heard: list[int] = []

            def on_state(sample):
                with contextlib.suppress(m.BadMessage):
                    msg = m.decode_state(sample.payload.to_bytes(), 0, SW)
                    if isinstance(msg, m.StateMsg):  # not the robot's stats at its end
                        heard.append(msg.k)

            sub = clock.declare_subscriber(m.state_key(SW, 0), on_state)
            token = clock.liveliness().declare_token(m.alive_key(SW, "clock", 0))
            # --plant self: the test is about the clock's exit; no world publishes poses here
            robot = subprocess.Popen(
                _cmd("robot", "-s", SW, "--duration", "0.2", "--mode", "realtime", "--id", "0", "-e", ep)
                + ["--clock-grace", "1.0", "--plant", "self"],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                deadline = time.monotonic() + 30
                while 0 not in heard:  # the robot is up and has published its state 0
                    assert time.monotonic() < deadline and robot.poll() is None, robot.stderr
                    time.sleep(0.02)
                pub = clock.declare_publisher(
                    m.clock_key(SW), congestion_control=zenoh.CongestionControl.BLOCK
                )
                ticks = scn.ticks if last_tick else scn.ticks // 2
                for k in range(ticks):
                    tk = tick_of(scn, k)
                    pub.put(m.encode_tick(m.TickMsg(SW, k, tk.t, tk.dt, tk.U, tk.dU, time.time(), tk.U_next)))
                    time.sleep(scn.dt)
                while max(heard) < ticks:  # it has acted on the last tick sent
                    assert time.monotonic() < deadline and robot.poll() is None
                    time.sleep(0.02)
                pub.undeclare()
                token.undeclare()
                sub.undeclare()
            except BaseException:
                robot.kill()
                raise
        # the clock's session is closed here: its token is gone, and no stop was ever sent
        try:
            _, err = robot.communicate(timeout=30)
        finally:
            if robot.poll() is None:
                robot.kill()
    if last_tick:
        assert robot.returncode == 0, err
    else:
        assert robot.returncode == 1, err
        assert "the clock left before the end of the run" in err


# ---------------------------------------------------------------- the world role


def test_sigkill_of_the_world_is_detected_and_reported(tmp_path):
    """The world (the plant) dies mid-run: the launcher says so in one line, like for any
    role, and stops every other process."""
    with _long_run(tmp_path) as (proc, out, kids):
        victim = next(p for p in kids if "world" in _cmdline(p)[:4])  # python -m fincoop_net world
        time.sleep(0.5)
        os.kill(victim, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=20)
        err = stderr.decode()
        assert proc.returncode == 1
        assert f"world (pid {victim}) died: killed by SIGKILL" in err, err
        assert len(err.strip().splitlines()) == 1  # one line, no traceback
        assert _wait_gone(kids, 5) == []  # no orphan
    _, _, records = _recorded(out)
    left = [r for r in records if r["kind"] == "event" and r["event"] == "left"]
    assert {"role": "world", "id": "0"} in [r["detail"] for r in left]


def _bad_poses(rid: int) -> list[bytes]:
    good = m.encode_pose(m.PoseMsg(SW, rid, 0, 0.0, (0.0, 0.0, 0.0), 0))
    d = msgpack.unpackb(good)
    return [
        b"\xc1 not msgpack",
        good[: len(good) // 2],  # truncated
        msgpack.packb(d | {"id": rid + 1}),  # sender id does not match the key
        msgpack.packb(d | {"v": 99}),  # wrong schema version
        msgpack.packb(d | {"k": "seven"}),  # wrong-typed
        msgpack.packb([1, 2, 3]),  # not a map
    ]


def test_bad_poses_are_rejected_counted_and_change_nothing(tmp_path):
    """An extra session publishes malformed poses on every robot's pose key into a live
    lockstep run: each robot rejects and counts every one, and the run is still simulate's."""
    import zenoh

    port = free_port()
    out = tmp_path / "run"
    args = [SW, "--mode", "lockstep", "--duration", "6", "--out", str(out), "--no-plot", "--no-progress"]
    proc = subprocess.Popen(
        _cmd("run", *args, "--listen", loopback_endpoint(port)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    sent = [0] * 5
    pids: list[int] = []
    try:
        with open_session(make_config("client", connect=[loopback_endpoint(port)]), timeout_s=20) as session:
            newest = [-1]

            def on_tick(sample):
                with contextlib.suppress(m.BadMessage):
                    newest[0] = max(newest[0], m.decode_tick(sample.payload.to_bytes(), SW).k)

            sub = session.declare_subscriber(m.clock_key(SW), on_tick, allowed_origin=zenoh.Locality.REMOTE)
            deadline = time.monotonic() + 30
            while newest[0] < 5:
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(0.005)
            pids = _children(proc.pid)
            deadline = time.monotonic() + 120
            while newest[0] < 300:  # well before the end: every bad pose is through by the stop
                assert time.monotonic() < deadline and proc.poll() is None, "the run stalled"
                for i in range(5):
                    for p in _bad_poses(i):
                        session.put(m.pose_key(SW, i), p, congestion_control=zenoh.CongestionControl.BLOCK)
                        sent[i] += 1
                time.sleep(0.01)
            sub.undeclare()
        _, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _kill_all(pids)
    assert proc.returncode == 0, stderr.decode()
    s = json.loads((out / "summary.json").read_text())
    assert min(sent) > 50
    for i in range(5):
        st = s["robot_stats"][str(i)]
        assert st["rejected"] == sent[i], (i, st["rejected"], sent[i])
        assert s["messages"]["rejected_by"][f"robot/{i}"] == sent[i]
    pos, _, _ = _recorded(out)
    ref = simulate(with_overrides(load(SW), duration=6.0))
    assert pos.shape == ref.positions.shape
    assert np.abs(pos - ref.positions).max() <= 1e-9


@pytest.mark.realtime
def test_state_zero_is_resent_less_and_less_often_before_the_clock_starts():
    """Before tick 0 a robot re-sends its state 0 at growing intervals (robot.REPUBLISH_S
    doubling up to REPUBLISH_MAX_S): late joiners still hear it, and a large swarm waiting
    for its clock does not flood the router with 20 copies a second from every robot."""
    from fincoop_net.net.robot import REPUBLISH_MAX_S, REPUBLISH_S

    ep = loopback_endpoint(free_port())
    with (
        open_session(make_config("router", listen=[ep]), timeout_s=10),
        open_session(make_config("client", connect=[ep]), timeout_s=10) as s,
    ):
        heard: list[float] = []
        sub = s.declare_subscriber(m.state_key(SW, 0), lambda _: heard.append(time.monotonic()))
        robot = subprocess.Popen(
            _cmd("robot", "-s", SW, "--mode", "realtime", "--id", "0", "-e", ep, "--plant", "self"),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 30
            while not heard:
                assert time.monotonic() < deadline and robot.poll() is None
                time.sleep(0.01)
            time.sleep(3.0)
        finally:
            robot.terminate()
            robot.wait(timeout=10)
            sub.undeclare()
    gaps = [b - a for a, b in itertools.pairwise(heard[: int(3.0 / REPUBLISH_S)])]
    # 3 s at a fixed REPUBLISH_S would be ~60 copies; doubling to the cap gives ~10
    assert 5 <= len(heard) <= 3.0 / REPUBLISH_MAX_S + 6, heard
    assert max(gaps) >= 0.8 * REPUBLISH_MAX_S and min(gaps) < 2 * REPUBLISH_S, gaps
