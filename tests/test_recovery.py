"""Recovery from process faults in a real realtime run (docs/faults.md, "Recovery").

One ``fincoop run`` with a clock restart, a monitor restart, and a robot killed and
restarted later; every assertion reads that run's log, summary.json and processes.json.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import LiveRun, world_stops

from fincoop_net.core import metrics
from fincoop_net.net.faults.recovery import on_track_series
from fincoop_net.rundata import load_run
from fincoop_net.runlog import read_log
from fincoop_net.scenario import load, with_overrides

pytestmark = [pytest.mark.net, pytest.mark.realtime]  # every test reads one realtime run's timing

# The paper's point robots (the recovery of the runtime, not bodies, is measured here: a
# killed disk robot's body stays where it stopped and may block a passage, a different
# experiment -- tests/test_runtime.py kills the world and docs/plant.md says what a dead body does)
SW = "paper-points5"
DURATION = 18.0
# apart enough that each recovery is over before the next fault (a restart takes ~0.3-1.5 s).
# The monitor's restart comes 2 s after the clock's: the old monitor writes the records of
# the ticks after the clock's return only once the outage's empty records are out (its 0.5 s
# window); with the restart 1 s after the clock's, a slow start (a fresh venv) let the gap
# swallow those records and the clock's return was first seen 1.1 s late.
FAULTS = ["clock-restart@1s", "monitor-restart@3s", "kill=2@5s", "restart=2@9.5s"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The run, and robot 2's states as a session of our own on it heard them: (wall, k, pos)."""
    from fincoop_net.net import messages as m

    heard: list[tuple[float, int, list[float]]] = []

    def on_state(sample) -> None:
        with contextlib.suppress(m.BadMessage):
            st = m.decode_state(sample.payload.to_bytes(), 2, SW)
            if isinstance(st, m.StateMsg):
                heard.append((time.time(), st.k, list(st.pos)))

    faults = [a for f in FAULTS for a in ("--fault", f)]
    with LiveRun(tmp_path_factory.mktemp("recovery"), "--duration", str(DURATION), *faults, swarm=SW) as live:
        sub = live.session.declare_subscriber(m.state_key(SW, 2), on_state)
        rc, err = live.finish(timeout=120)
        sub.undeclare()
    assert rc == 0, err  # a launcher-initiated kill does not fail the run
    out = live.out
    lg = read_log(out / "run.fclog")
    s = json.loads((out / "summary.json").read_text())
    rec = {(e["action"], e["target"]): e for e in s["recovery"]}
    print("recovery:", json.dumps(s["recovery"], indent=1))
    return out, lg, s, rec, heard


def _ticks(lg):
    return [r for r in lg.records if r["kind"] == "tick"]


def _events(lg, name: str) -> list[dict]:
    return [r for r in lg.records if r["kind"] == "event" and r["event"] == name]


def _stretches(ticks: list[dict], gone) -> list[list[dict]]:
    """The runs of consecutive tick records for which ``gone(record)`` holds."""
    runs: list[list[dict]] = []
    for r in ticks:
        if gone(r):
            if runs and runs[-1][-1]["k"] == r["k"] - 1:
                runs[-1].append(r)
            else:
                runs.append([r])
    return runs


def _outage(ticks: list[dict], i: int = 2) -> list[int]:
    """The ticks of robot ``i``'s outage: the longest stretch of tick records without it. A
    single state a loaded machine delivered late is "missing" too, and no outage; and no run
    time splits before from after: a lagging swarm's ticks run behind the wall clock, so a
    restarted robot's first ticks can have a t before the moment of its restart."""
    runs = _stretches(ticks, lambda r: i in r["missing"])
    assert runs, f"robot {i} was never missing: the kill did not happen"
    return [r["k"] for r in max(runs, key=len)]


def test_run_completes_without_collision_and_logs_every_fault(run):
    out, lg, s, rec, _ = run
    # ran to its end; the monitor's restart left ticks unrecorded: not completed, degraded
    assert s["stop_reason"] == "done" and s["collisions"] == 0 and s["ticks"] == int(DURATION * 100)
    lost = sum(g["detail"]["lost_ticks"] for g in _events(lg, "monitor_gap"))
    assert s["completed"] is (lost == 0) and s["verdict"] != "failed", (lost, s["verdict_reasons"])
    faults = [e["detail"] for e in _events(lg, "fault")]
    assert sorted(e["fault"] for e in faults) == sorted(FAULTS)
    assert sorted(e["seq"] for e in faults) == list(range(len(FAULTS)))  # each once, none lost
    procs = json.loads((out / "processes.json").read_text())
    killed = {k for k, v in procs.items() if v.get("killed_by_fault")}
    assert killed == {"clock#0", "monitor#0", "robot/2#0"}, procs
    assert all(v["exit"] == 0 for k, v in procs.items() if k not in killed | {"router"}), procs


def test_killed_robot_is_detected_within_2s(run):
    _, lg, _, rec, _ = run
    kill = rec[("kill", "robot/2")]
    assert kill["detected_s"] is not None and 0 <= kill["detected_s"] < 2.0, kill
    left = [e for e in _events(lg, "left") if e["detail"] == {"role": "robot", "id": "2"}]
    assert left, "the monitor did not log robot 2 leaving"


def test_neighbours_drop_the_dead_robots_stale_state(run):
    """While robot 2 is dead its neighbours (1, 3) must not follow where it was: past the
    stale timeout (1 s) the four live robots keep tracking the moving target. (Measured in
    a simulation of this very outage: live tracking error 0.009 mean with the timeout,
    0.027 when the dead robot's last state keeps counting, once the robust law's 2 s of own
    history no longer covers its tick.)"""
    _, lg, _, rec, _ = run
    t_kill, t_restart = rec[("kill", "robot/2")]["t"], rec[("restart", "robot/2")]["t"]
    gone = _outage(_ticks(lg))  # up to its return (a lagging swarm's ticks come before t_restart)
    ticks = [r for r in _ticks(lg) if t_kill + 2.5 <= r["t"] <= t_restart - 0.1 and r["k"] <= gone[-1]]
    assert len(ticks) > 100
    assert all(2 in r["missing"] for r in ticks)
    live = np.array([[r["pos"][i] for i in (0, 1, 3, 4)] for r in ticks])
    tgt = np.array([r["target"] for r in ticks])
    e_live = metrics.tracking_error(live, np.zeros((4, 2)), tgt)
    dead = np.array([r["pos"][2] for r in ticks])
    print(
        f"live robots' tracking error while robot 2 is dead: mean {e_live.mean():.4f}, max {e_live.max():.4f}"
    )
    if e_live.mean() >= 0.018:  # a stall of the host stops the live robots too: the log shows it
        t0, t1 = ticks[0]["t"], ticks[-1]["t"]
        stalls = [
            t for t, idle in world_stops(lg.records) if t0 - 1.0 <= t <= t1 and set(idle) >= {0, 1, 3, 4}
        ]
        assert stalls, (
            "tracking worse than with the stale timeout, and no host stall explains it",
            e_live.mean(),
        )
    assert np.linalg.norm(dead[-1] - tgt[-1]) > 0.3  # ... while robot 2 itself stayed behind


def test_restarted_robot_rejoins_from_its_last_position_and_swarm_reconverges(run):
    out, lg, s, rec, heard = run
    restart = rec[("restart", "robot/2")]
    kill, fault = (
        next(e["detail"] for e in _events(lg, "fault") if e["detail"]["fault"] == f) for f in FAULTS[2:4]
    )
    ticks = _ticks(lg)
    gone = _outage(ticks)
    before = [r for r in ticks if 2 not in r["missing"] and r["k"] < gone[0]]
    after = [r for r in ticks if 2 not in r["missing"] and r["k"] > gone[-1]]
    assert after, "robot 2 never came back"
    # the launcher handed over robot 2's newest state, exactly: the one our own session heard
    # last before the restart (its old process's states, the kill halfway between them)
    old = [(k, pos) for wall, k, pos in heard if wall < (kill["wall"] + fault["wall"]) / 2]
    assert old, "our session heard no state of robot 2 before its kill"
    assert (fault["start_tick"], fault["start"]) == max(old), (max(old), fault)
    # ... of the tick the monitor last recorded it at. That record, with a world, holds the
    # body's pose, and the state the robot's plan of it (its pose one tick before and the step
    # commanded): the same where the world applied the step; when the command came late the
    # world stopped the body instead, one step short of the plan
    assert fault["start_tick"] == before[-1]["k"], (fault, before[-1]["k"])
    assert np.linalg.norm(np.array(before[-1]["pos"][2]) - fault["start"]) < 0.15, (before[-1], fault)
    # its first step starts there, not at its scenario start: one step of the law (~0.05 at
    # 100 Hz; a first step after seconds away may be a little longer) and far from the start
    first = np.array(after[0]["pos"][2])
    back_jump = np.linalg.norm(first - fault["start"])
    from_scenario_start = np.linalg.norm(first - np.array(load(SW).initial[2]))
    assert back_jump < 0.15 and back_jump < 0.25 * from_scenario_start, (back_jump, from_scenario_start)
    assert restart["back_s"] is not None and restart["back_s"] < 5.0
    # back on the no-fault run (tracking within 0.01 of simulate's, consensus < 0.05) and stays
    if restart["reconverged_s"] is None:
        _stalled_after_reconverging(out, lg, restart["t"])
    else:
        assert restart["reconverged_s"] < DURATION - restart["t"]
    assert s["consensus_error"]["final"] < 0.05


def _stalled_after_reconverging(out, lg, t_restart: float) -> None:
    """A run whose swarm is off the no-fault run at its end must have been back on it for a
    second first, and then been stopped by the host: a stall makes the world stop the robots
    whose commands came late (docs/runtime.md, "The VM's floor"), the swarm falls behind the
    moving target (0.3 m/s: one tick of all five stopped is 0.003 m of the 0.01 margin) and
    closes up again over seconds -- too late when the stall comes near the end."""
    run_ = load_run(out, held=True)
    on = on_track_series(run_, load(SW)) & (run_.times > t_restart)
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    stretches = [(run_.times[a], run_.times[b - 1]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    long = [(a, b) for a, b in stretches if b - a >= 1.0]
    assert long, f"robot 2 never brought the swarm back on the no-fault run: {stretches}"
    t_on, t_off = long[0]
    stops = [t for t, _ in world_stops(lg.records) if t_on <= t <= t_off + 0.1]
    assert stops, f"back on the no-fault run from {t_on} s to {t_off} s, and off it with no stall"


def test_restarted_clock_resumes_at_the_current_tick(run):
    _, lg, _, rec, _ = run
    clk = rec[("restart", "clock")]
    assert clk["back_s"] is not None and clk["back_s"] < 5.0, clk
    fault = next(e["detail"] for e in _events(lg, "fault") if e["detail"]["target"] == "clock")
    ticks = _ticks(lg)
    # the old clock's last tick, then the ticks no one published while no clock ran: the
    # longest stretch without any robot from then on (a loaded host's swarm also skips a tick
    # now and then, every robot at once: no outage, and no end of this one)
    runs = _stretches(
        ticks, lambda r: len(r["missing"]) == 5 and fault["at"] - 0.05 <= r["t"] <= fault["at"] + 5
    )
    assert runs, "no tick was lost: the clock did not really go"
    silent = max(runs, key=len)
    first_back = next(r for r in ticks if r["t"] > silent[-1]["t"] and len(r["missing"]) < 5)
    # realtime keeps its time origin: the first tick after the restart is the one due then
    assert abs(first_back["t"] - (fault["at"] + clk["back_s"])) < 0.5, (first_back["t"], clk)
    assert first_back["t"] > silent[0]["t"]


def test_realtime_controllers_hear_the_restarted_clock_only_while_their_poses_stop(run):
    """The run has a world: its robots, realtime controllers, take their ticks from the
    scenario while their poses come and listen to the clock only before the start, while the
    clock is down (the world poses no more then) and over the run's end; the run goes on with
    the new clock to its end (test_run_completes_...: stop reason "done", every process that
    no fault killed exits 0)."""
    _, _, s, _, _ = run
    assert len(s["robot_stats"]) == 5
    for i, rs in s["robot_stats"].items():
        assert rs["per_sender"]["clock"] < 250 < rs["per_sender"]["world"], (i, rs["per_sender"])


def test_restarted_monitor_appends_and_records_its_gap(run):
    out, lg, s, rec, _ = run
    assert lg.header is not None and lg.skipped_records == 0
    assert sum(1 for r in lg.records if r.get("kind") == "end") == 1
    gaps = _events(lg, "monitor_gap")
    assert len(gaps) == 1
    g = gaps[0]["detail"]
    mon = rec[("restart", "monitor")]
    assert 0 <= g["lost_ticks"] == mon["lost_ticks"] and g["to_k"] - g["from_k"] == g["lost_ticks"]
    assert g["down_s"] is not None and 0 < g["down_s"] < 5.0
    ks = [r["k"] for r in _ticks(lg)]
    lost = set(range(g["from_k"], g["to_k"]))
    assert ks == [k for k in range(int(DURATION * 100) + 1) if k not in lost]  # the rest is all there
    assert s["recorded_ticks"] == len(ks)
    # the fault records before and during the monitor's absence are in the log, once each
    assert {e["detail"]["fault"] for e in _events(lg, "fault")} >= {
        "clock-restart@1s",
        "monitor-restart@3s",
    }
    # summary.json covers the whole run, the first monitor's records included (from t = 0, not
    # from its restart at 3 s). Its figures take the records that hold every robot: on a loaded
    # host the last few may miss one (realtime may lose a window's worth of final states)
    scn = with_overrides(load(SW), duration=DURATION)
    assert scn.duration - 1.0 < s["duration_s"] <= scn.duration, s["duration_s"]


def test_robot_restarted_by_hand_rejoins_from_the_state_the_swarm_holds(tmp_path):
    """A robot restarted outside the launcher (systemd, by hand: no --start) asks the swarm for
    its newest state and goes on from there. An outside queryable answers the same query with
    junk, another robot's state, a tick past the end and a position inside an obstacle: all
    ignored, the monitor's answer wins."""
    import time

    import zenoh

    from fincoop_net.net import messages as m
    from fincoop_net.net.session import free_port, loopback_endpoint, make_config, open_session

    port = free_port()
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "fincoop_net", "run", SW, "--duration", "12", "--out", str(out)]
    argv += ["--no-plot", "--no-progress", "--listen", loopback_endpoint(port), "--fault", "kill=2@2s"]
    launcher = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    robot = None
    try:
        with open_session(make_config("client", connect=[loopback_endpoint(port)]), timeout_s=20) as session:
            o, p = load(SW).obstacles[0].center, (0.0, -2.0)

            def state(i: int, k: int, x: tuple[float, float]) -> bytes:
                return m.encode_state(m.StateMsg(SW, i, k, k / 100, x, (0.0, 0.0), x))

            # each newer than the real last state: the newest *valid* one must win
            bad = [b"\x00junk", state(1, 390, p), state(2, 5000, p), state(2, 390, o)]
            # (not msgpack; robot 1's state; a tick past the end; inside obstacle 0)

            def lie(query) -> None:
                with query:
                    for payload in bad:
                        query.reply(query.key_expr, payload)

            newest = [-1]

            def on_tick(sample):
                with contextlib.suppress(m.BadMessage):
                    newest[0] = max(newest[0], m.decode_tick(sample.payload.to_bytes(), SW).k)

            liar = session.declare_queryable(m.state_key(SW, 2), lie)
            sub = session.declare_subscriber(m.clock_key(SW), on_tick, allowed_origin=zenoh.Locality.REMOTE)
            deadline = time.monotonic() + 60
            while newest[0] < 350:  # the kill at 2 s is well past
                assert time.monotonic() < deadline and launcher.poll() is None, "the run did not get going"
                time.sleep(0.01)
            cmd = [sys.executable, "-m", "fincoop_net", "robot", SW, "--id", "2", "--mode", "realtime"]
            cmd += ["-e", loopback_endpoint(port)]
            robot = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            _, err = robot.communicate(timeout=60)
            sub.undeclare()
            liar.undeclare()
        assert robot.returncode == 0, err
        assert err.count("ignored a bad reply") == len(bad) and "rejoined the running swarm" in err, err
        assert launcher.wait(timeout=60) == 0, launcher.stderr.read()
    finally:
        for p in (launcher, robot):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    lg = read_log(out / "run.fclog")
    ticks = _ticks(lg)
    gone = _outage(ticks)
    before = [r for r in ticks if 2 not in r["missing"] and r["k"] < gone[0]]
    after = [r for r in ticks if 2 not in r["missing"] and r["k"] > gone[-1]]
    assert after, "robot 2 never came back"
    first = np.array(after[0]["pos"][2])
    back_jump = np.linalg.norm(first - np.array(before[-1]["pos"][2]))  # from its last state ...
    from_start = np.linalg.norm(first - np.array(load(SW).initial[2]))  # ... not its scenario start
    print(
        f"rejoined after ticks {gone[0]}..{gone[-1]}: {back_jump:.4f} from its last state,",
        f"{from_start:.3f} from start",
    )
    assert back_jump < 0.15 and back_jump < 0.25 * from_start, (back_jump, from_start)
    s = json.loads((out / "summary.json").read_text())
    assert s["collisions"] == 0 and s["stop_reason"] == "done"
    assert s["consensus_error"]["final"] < 0.05
