"""Well-formed forgeries published into a live run by an extra Zenoh session.

A message outside the run (0..K) or implausibly far ahead of the receiver's newest tick is
rejected and counted, and changes nothing: the run stays what it would have been.
"""

from __future__ import annotations

import logging
import sys
import time

import numpy as np
import pytest
from helpers import LiveRun

from fincoop_net.net import messages as m
from fincoop_net.net.rejoin import last_state_in_swarm
from fincoop_net.runlog import read_log
from fincoop_net.scenario import load, with_overrides
from fincoop_net.sim import simulate

pytestmark = pytest.mark.net

SW = "paper-ring5"


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fincoop_net", *args]


def _forged_tick(k: int) -> bytes:
    return m.encode_tick(m.TickMsg(SW, k, k * 0.01, 0.01, (9.0, 9.0), (0.0, 0.0), time.time()))


def _forged_state(rid: int, k: int) -> bytes:
    return m.encode_state(m.StateMsg(SW, rid, k, k * 0.01, (0.5, 0.5), (0.0, 0.0), (0.5, 0.5)))


class _Live(LiveRun):
    """A run in ``mode`` for ``duration`` s (helpers.LiveRun); finish: its summary, once it
    exited 0."""

    def __init__(self, tmp_path, mode: str, duration: float, *extra: str) -> None:
        super().__init__(tmp_path, "--mode", mode, "--duration", str(duration), *extra, swarm=SW)

    def finish(self, timeout: float = 90) -> dict:
        rc, err = super().finish(timeout)
        assert rc == 0, err
        return self.summary()


def _forge(live: _Live, K: int) -> int:
    """One of each forgery, once; returns how many were sent on the clock key."""
    k = live.newest
    live.put(m.clock_key(SW), _forged_tick(10**9 - 5))  # outside the run
    live.put(m.clock_key(SW), _forged_tick(K - 5))  # inside the run, far from now
    live.put(m.state_key(SW, 2), _forged_state(2, 10**6))
    live.put(m.state_key(SW, 2), _forged_state(2, k + 60))
    return 2


@pytest.fixture(scope="module")
def lockstep_forged(tmp_path_factory):
    """A 6 s lockstep run into which an outside session puts, at tick 100, robot 2's state at
    (1e300, -1e300) and robot 3's at obstacle 0's centre (two ticks ahead), then _forge's far-
    future ticks and states. Returns (scenario, summary, the recorded tick records)."""
    scn = with_overrides(load(SW), duration=6.0)
    centre = scn.obstacles[0].center
    with _Live(tmp_path_factory.mktemp("forged"), "lockstep", scn.duration) as live:
        live.wait_tick(100)
        k = live.newest
        live.put(m.state_key(SW, 2), _state_at(2, k + 2, (1e300, -1e300)))
        live.put(m.state_key(SW, 3), _state_at(3, k + 2, tuple(centre)))
        _forge(live, scn.ticks)
        s = live.finish()
    ticks = [r for r in read_log(live.out / "run.fclog").records if r["kind"] == "tick"]
    return scn, s, ticks


def test_forged_far_future_tick_and_state_change_nothing_in_lockstep(lockstep_forged):
    scn, s, ticks = lockstep_forged
    assert s["completed"] is True, s["stop_reason"]
    by = s["messages"]["rejected_by"]
    # both far ticks and both far states (4), the two positions below (2)
    assert by["monitor"] == 4 + 2
    assert by["clock"] == 2 + 2  # the states (the clock's wait for states)
    for i in range(scn.n):  # both ticks; robot 2's two far states and its bad position; robot 3's
        want = 2 + (3 if 2 in scn.graph[i] else 0) + (3 in scn.graph[i])
        assert by[f"robot/{i}"] == want, (i, by)
        assert s["robot_stats"][str(i)]["skipped_ticks"] == 0
    # bit for bit the simulation: the forgeries changed nothing
    assert [r["k"] for r in ticks] == list(range(scn.ticks + 1))
    ref = simulate(scn)
    assert np.abs(np.array([r["pos"] for r in ticks]) - ref.positions).max() <= 1e-9


@pytest.mark.paced
def test_forged_far_future_tick_and_state_are_refused_by_every_realtime_receiver(tmp_path):
    """A realtime run has no reference to equal, so this checks what the forgeries could do:
    every receiver refuses each one it hears, and nothing after it. A forgery that took hold
    would be someone's newest tick, and every genuine message after it refused as going
    backwards: extra rejections, or a run that ended early. (The swarm's tracking at the end
    measured the host, not the forgeries: under shared load, five runs with these forgeries
    and five without, interleaved, all ended 1.0-3.2 m off, where simulate ends at 7e-5.) 8 s:
    the forged tick K-5 stays 700 ticks ahead, beyond what a receiver stalled for seconds takes
    as a catch-up (TickOrder)."""
    duration = 8.0
    scn = with_overrides(load(SW), duration=duration)
    with _Live(tmp_path, "realtime", duration) as live:
        live.wait_tick(100)
        _forge(live, scn.ticks)
        s = live.finish()
    assert s["completed"] is True and s["ticks"] == scn.ticks, s["stop_reason"]
    reasons = s["messages"]["monitor_rejected_reasons"]
    assert not [r for r in reasons if "backwards" in r], reasons
    # the monitor hears all four: two ticks and a state outside the run, a tick far ahead, and
    # the state 60 ticks ahead: refused as far ahead, or first as a jump no body makes
    outside = sum(v for r, v in reasons.items() if "outside the run" in r)
    far = sum(v for r, v in reasons.items() if "implausibly far ahead" in r or r == "pos unreachable")
    assert (outside, far, sum(reasons.values())) == (2, 2, 4), reasons
    by = s["messages"]["rejected_by"]
    assert by["monitor"] == 4 and by["world"] == 2, by  # the world hears the ticks
    for i in range(scn.n):
        # 2's neighbours both forged states; a controller hears the clock mid-run only while
        # its poses stop (into a ring: the newest few), so at most the two forged ticks too
        assert 0 <= by[f"robot/{i}"] - (2 if 2 in scn.graph[i] else 0) <= 2, (i, by)


def test_forged_rejoin_reply_past_the_clock_is_ignored(tmp_path):
    duration = 30.0
    scn = with_overrides(load(SW), duration=duration)
    with _Live(tmp_path, "realtime", duration) as live:
        live.wait_tick(150)
        forged = _forged_state(0, scn.ticks - 2)
        s = live.session

        def answer(query):
            with query:
                query.reply(m.state_key(SW, 0), forged)

        qa = s.declare_queryable(m.state_key(SW, 0), answer)
        try:
            got = last_state_in_swarm(s, SW, 0, 1.0, logging.getLogger("test"))
        finally:
            qa.undeclare()
        assert got is not None
        assert got.k < live.newest + 2, (got.k, live.newest)
        live.proc.terminate()
        live.proc.communicate(timeout=30)


def _state_at(rid: int, k: int, pos: tuple[float, float]) -> bytes:
    return m.encode_state(m.StateMsg(SW, rid, k, k * 0.01, pos, (0.0, 0.0), pos))


def test_forged_positions_outside_the_workspace_or_in_an_obstacle_are_rejected(lockstep_forged):
    """A state at (1e300, -1e300) or at an obstacle's centre is rejected for what it is, by the
    monitor and by the robots that hear it (counted with the far-future forgeries of the same
    run above), and changes nothing: no contact, and lockstep stays simulate (above)."""
    _, s, _ = lockstep_forged
    assert s["completed"] is True, s["stop_reason"]
    reasons = s["messages"]["monitor_rejected_reasons"]
    assert any("outside the workspace" in r for r in reasons), reasons
    assert any("inside an obstacle" in r for r in reasons), reasons
    assert s["collisions"] == 0 and s["min_clearance"] > 0


# ---------------------------------------------------------------- stops and fault records


def _stop(k: int, reason: str) -> bytes:
    return m.encode_stop(m.StopMsg(SW, k, k * 0.01, reason))


def _withdrawn_and_refused(s: dict) -> dict[str, int]:
    """Per receiver of the clock key: its rejected count (robots, world, monitor)."""
    by = dict(s["messages"]["rejected_by"])
    by["world"] = s["world"]["rejected"]
    return {k: v for k, v in by.items() if k != "clock"}


def test_forged_stops_do_not_end_a_lockstep_run(tmp_path):
    """Stops from an outside session: "done" at tick K while the run is at tick 100 (pending:
    withdrawn by the clock's next tick), "done" at a tick the receivers have the clock's tick
    of already (refused: the clock stops at the tick after its last), and an early stop at
    tick 200 (withdrawn like the first). Robots, the world and the monitor go on; the run
    completes and equals simulate bit for bit."""
    duration = 6.0
    scn = with_overrides(load(SW), duration=duration)
    with _Live(tmp_path, "lockstep", duration) as live:
        live.wait_tick(100)
        live.put(m.clock_key(SW), _stop(scn.ticks, "done"))
        live.put(m.clock_key(SW), _stop(live.newest - 5, "done"))
        live.wait_tick(200)
        live.put(m.clock_key(SW), _stop(live.newest + 1, f"robot 3 left at tick {live.newest + 1}"))
        s = live.finish()
    assert s["completed"] is True and s["stop_reason"] == "done", s["stop_reason"]
    by = _withdrawn_and_refused(s)
    assert by == {"monitor": 3, "world": 3, **{f"robot/{i}": 3 for i in range(scn.n)}}, by
    reasons = s["messages"]["monitor_rejected_reasons"]
    # the first is withdrawn, the second refused; the third, at the tick after the newest this
    # test saw, is withdrawn, or refused at once when the lockstep run got there before it came
    at = sum(v for r, v in reasons.items() if r.startswith("stop at tick"))
    assert reasons.get("stop withdrawn") in (1, 2) and sum(reasons.values()) == 3, reasons
    assert at == 3 - reasons["stop withdrawn"], reasons
    ticks = [r for r in read_log(live.out / "run.fclog").records if r["kind"] == "tick"]
    assert [r["k"] for r in ticks] == list(range(scn.ticks + 1))
    ref = simulate(scn)
    assert np.abs(np.array([r["pos"] for r in ticks]) - ref.positions).max() <= 1e-9


def _fault_record(seq: int, t: float, fault: str, action: str, target: str) -> bytes:
    from fincoop_net.net.faults import events

    ev = dict(seq=seq, t=t, at=t, wall=time.time(), fault=fault, action=action, target=target)
    return events.encode_fault_event(ev)


def _logged_faults(out) -> list[dict]:
    return [r["detail"] for r in read_log(out / "run.fclog").records if r.get("event") == "fault"]


@pytest.mark.paced
def test_only_the_plans_fault_records_are_logged(tmp_path):
    """A run with --fault: the launcher's records are logged; a forged record of another
    time, and a copy of a genuine one under a new number, are rejected and counted."""
    from fincoop_net.net.faults import events

    spec = "delay=5ms"
    with _Live(tmp_path, "realtime", 3.0, "--fault", spec) as live:
        live.wait_tick(50)
        genuine = events.read_fault_file(live.out / events.FAULTS_FILE)
        assert genuine, "the launcher wrote no fault record"
        g = genuine[0]
        live.put(events.fault_key(SW), _fault_record(90, 1.0, g["fault"], g["action"], g["target"]))
        live.put(events.fault_key(SW), _fault_record(91, g["t"], g["fault"], g["action"], g["target"]))
        s = live.finish()
    logged = _logged_faults(live.out)
    assert sorted(r["seq"] for r in logged) == sorted(r["seq"] for r in genuine)
    assert s["messages"]["monitor_rejected_reasons"].get("fault record not in the run's plan") == 2


# ---------------------------------------------------------------- one realtime run, four forgeries
# Each forgery below is rejected for its own reason (monitor_rejected_reasons) and by its own
# receivers, so one 5 s run carries them all, at ticks apart; each test reads its own part.


RT_DURATION = 5.0


@pytest.fixture(scope="module")
def realtime_forged(tmp_path_factory):
    """A 5 s realtime run without faults into which an outside session puts, at tick 50, 20
    probe pongs with a timestamp from a minute ago (a 60 000 ms "round trip") and a fault
    record of a kill the run never planned; at tick 100 a stop "done" at the run's last tick;
    at tick 150 robot 2's state a few ticks ahead, 2 m from where robot 2 is (inside the
    workspace, clear of the obstacles: farther than max_speed allows since its last state).
    Returns (summary, run directory, the jump's position)."""
    import struct

    from fincoop_net.net.faults import events

    scn = with_overrides(load(SW), duration=RT_DURATION)
    ref = simulate(scn)
    with _Live(tmp_path_factory.mktemp("forged"), "realtime", RT_DURATION) as live:
        live.wait_tick(50)
        for _ in range(20):
            live.put(m.probe_key(SW, "pong"), struct.pack("<d", time.perf_counter() - 59.0))
        live.put(events.fault_key(SW), _fault_record(0, 0.5, "kill=2@0.5s", "kill", "robot/2"))
        live.wait_tick(100)
        live.put(m.clock_key(SW), _stop(scn.ticks, "done"))
        live.wait_tick(150)
        k = live.newest + 3
        x, y = ref.positions[min(k, scn.ticks)][2]
        pos = (x + 2.0 if x < 0 else x - 2.0, y)
        m.StateBounds.for_scenario(scn).check(pos)  # a position validation alone accepts
        live.put(m.state_key(SW, 2), _state_at(2, k, pos))
        s = live.finish()
    return s, live.out, pos


@pytest.mark.paced
def test_forged_probe_pongs_are_rejected_and_do_not_make_the_rtt(realtime_forged):
    s, _, _ = realtime_forged
    assert s["zenoh_rtt_ms"]["p99"] < 1000, s["zenoh_rtt_ms"]
    assert s["messages"]["monitor_rejected_reasons"].get("forged or stale pong") == 20


@pytest.mark.paced
def test_a_forged_stop_done_does_not_end_a_realtime_run(realtime_forged):
    s, _, _ = realtime_forged
    assert s["completed"] is True and s["ticks"] == int(RT_DURATION * load(SW).rate), s["stop_reason"]
    by = _withdrawn_and_refused(s)
    # the robots, controllers of a realtime plant, do not hear the clock mid-run while their
    # poses come: the world, which does, withdraws it and poses on
    assert by["world"] >= 1 and by["monitor"] >= 1, by
    assert s["messages"]["monitor_rejected_reasons"].get("stop withdrawn") == 1


@pytest.mark.paced
def test_a_forged_fault_record_is_rejected_in_a_run_without_faults(realtime_forged):
    s, out, _ = realtime_forged
    assert _logged_faults(out) == []
    assert s["messages"]["monitor_rejected_reasons"].get("fault record not in the run's plan") == 1


@pytest.mark.paced
def test_a_forged_state_that_jumps_is_rejected(realtime_forged):
    """The monitor and robot 2's neighbours reject the jump as unreachable; the monitor keeps
    taking robot 2's genuine states (a forged state that were taken would refuse them as
    going backwards)."""
    s, out, pos = realtime_forged
    reasons = s["messages"]["monitor_rejected_reasons"]
    assert reasons.get("pos unreachable") == 1, reasons
    assert "tick went backwards for 2" not in reasons, reasons
    by = s["messages"]["rejected_by"]
    graph = load(SW).graph
    for i in range(len(graph)):
        if 2 in graph[i]:
            assert by[f"robot/{i}"] >= 1, (i, by)
    ticks = [r for r in read_log(out / "run.fclog").records if r["kind"] == "tick"]
    assert all(np.hypot(*(np.array(r["pos"][2]) - pos)) > 1.0 for r in ticks)


def test_stop_guard_and_reach_rules():
    """The rules the live tests above exercise, on their own."""
    g = m.StopGuard(600, grace_s=0.05)
    with pytest.raises(m.BadMessage, match="the clock is at tick 99 already"):
        g.offer(m.StopMsg(SW, 99, 1.0, "done"), 99)
    with pytest.raises(m.BadMessage, match="outside the run"):
        g.offer(m.StopMsg(SW, 601, 6.0, "done"), 99)
    g.offer(m.StopMsg(SW, 600, 6.0, "done"), 99)  # the receiver is at tick 99: pending
    g.offer(m.StopMsg(SW, 100, 1.0, "done"), 99)  # a shorter run's end, or forged: pending
    assert g.due() is None and g.ticked() == 2 and g.pending is None and g.withdrawn == 2
    g.offer(m.StopMsg(SW, 101, 1.0, "stalled"), 100)
    assert g.due() is None and g.due(clock_gone=True) is not None
    time.sleep(0.06)
    assert g.due().reason == "stalled"  # no tick after it: obeyed
    final = m.StopGuard(600, grace_s=60)
    final.offer(m.StopMsg(SW, 600, 6.0, "done"), 599)
    assert final.due().reason == "done" and final.ticked() == 0  # never withdrawn

    # a realtime plant's poses as the ticks' evidence (a controller that does not hear them)
    posed = m.StopGuard(600, grace_s=60)
    with pytest.raises(m.BadMessage, match="the plant is at tick 300 already"):
        posed.offer(m.StopMsg(SW, 299, 3.0, "stalled"), 100, posed_k=300)
    posed.offer(m.StopMsg(SW, 600, 6.0, "done"), 100, posed_k=300)  # forged, or early: pending
    assert posed.posed(301) == 0 and posed.pending is not None  # no pose is past tick 600
    assert posed.posed(599) == 0 and posed.final and posed.due().reason == "done"
    early = m.StopGuard(600, grace_s=60)
    early.offer(m.StopMsg(SW, 310, 3.1, "stalled"), None, posed_k=300)
    assert early.posed(310) == 0 and early.pending is not None  # the plant's last pose: its tick
    assert early.posed(311) == 1 and early.pending is None and early.withdrawn == 1
    at_end = m.StopGuard(600, grace_s=60)
    at_end.offer(m.StopMsg(SW, 600, 6.0, "done"), None, posed_k=599)  # pose 599: final at once
    assert at_end.final and at_end.posed(600) == 0 and at_end.due() is not None

    r = m.Reach(speed=0.5, dt=0.01)
    r.accept(2, 10, (0.0, 0.0))
    r.check(2, 11, (0.005, 0.0))  # one tick at full speed
    with pytest.raises(m.BadMessage, match="unreachable"):
        r.check(2, 11, (0.01, 0.0))
    with pytest.raises(m.BadMessage, match="unreachable"):
        r.check(2, 12, (1.0, 0.0))  # a jump: held
    r.check(2, 13, (1.004, 0.0))  # the next state continues from it: a genuine jump
    r.accept(2, 13, (1.004, 0.0))
    r.check(2, 14, (1.008, 0.0))
    assert m.Reach.for_scenario(load("paper-points5")) is None  # no speed limit, no bound
