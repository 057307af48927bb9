"""Well-formed forgeries published into a live run by an extra Zenoh session.

A message outside the run (0..K) or implausibly far ahead of the receiver's newest tick is
rejected and counted, and changes nothing: the run stays what it would have been.
"""

from __future__ import annotations

import contextlib
import json
import logging
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from fincoop_net.net import messages as m
from fincoop_net.net.robot import last_state_in_swarm
from fincoop_net.net.session import free_port, loopback_endpoint, make_config, open_session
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


class _Live:
    """``fincoop run`` on its own router port, and a session of our own on it."""

    def __init__(self, tmp_path, mode: str, duration: float) -> None:
        self.port = free_port()
        self.out = tmp_path / "run"
        args = [SW, "--mode", mode, "--duration", str(duration), "--out", str(self.out)]
        args += ["--no-plot", "--no-progress", "--listen", loopback_endpoint(self.port)]
        self.proc = subprocess.Popen(_cmd("run", *args), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.newest = -1

    def __enter__(self):
        self.session = open_session(make_config("client", connect=[loopback_endpoint(self.port)]), 20)
        s = self.session.__enter__()

        def on_tick(sample):
            with contextlib.suppress(m.BadMessage):
                self.newest = max(self.newest, m.decode_tick(sample.payload.to_bytes(), SW).k)

        self.sub = s.declare_subscriber(m.clock_key(SW), on_tick, allowed_origin=zenoh.Locality.REMOTE)
        return self

    def wait_tick(self, k: int, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while self.newest < k:
            assert time.monotonic() < deadline and self.proc.poll() is None, "the run did not get there"
            time.sleep(0.002)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def finish(self, timeout: float = 90) -> dict:
        self.sub.undeclare()
        _, err = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, err.decode()[-2000:]
        return json.loads((self.out / "summary.json").read_text())

    def __exit__(self, *exc):
        with contextlib.suppress(Exception):
            self.session.__exit__(None, None, None)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _forge(live: _Live, K: int) -> int:
    """One of each forgery, once; returns how many were sent on the clock key."""
    k = live.newest
    live.put(m.clock_key(SW), _forged_tick(10**9 - 5))  # outside the run
    live.put(m.clock_key(SW), _forged_tick(K - 5))  # inside the run, far from now
    live.put(m.state_key(SW, 2), _forged_state(2, 10**6))
    live.put(m.state_key(SW, 2), _forged_state(2, k + 60))
    return 2


def test_forged_far_future_tick_and_state_change_nothing_in_lockstep(tmp_path):
    duration = 6.0
    scn = with_overrides(load(SW), duration=duration)
    with _Live(tmp_path, "lockstep", duration) as live:
        live.wait_tick(100)
        _forge(live, scn.ticks)
        s = live.finish()
    assert s["completed"] is True, s["stop_reason"]
    by = s["messages"]["rejected_by"]
    assert by["monitor"] == 4  # both ticks, both states
    assert by["clock"] == 2  # both states
    for i in range(scn.n):
        want = 2 + (2 if 2 in scn.graph[i] else 0)
        assert by[f"robot/{i}"] == want, (i, by)
        assert s["robot_stats"][str(i)]["skipped_ticks"] == 0
    # bit for bit the simulation: the forgeries changed nothing
    ticks = [r for r in read_log(live.out / "run.fclog").records if r["kind"] == "tick"]
    assert [r["k"] for r in ticks] == list(range(scn.ticks + 1))
    ref = simulate(scn)
    assert np.abs(np.array([r["pos"] for r in ticks]) - ref.positions).max() <= 1e-9


def test_forged_far_future_tick_and_state_realtime_keeps_tracking(tmp_path):
    duration = 8.0
    scn = with_overrides(load(SW), duration=duration)
    with _Live(tmp_path, "realtime", duration) as live:
        live.wait_tick(100)
        _forge(live, scn.ticks)
        s = live.finish()
    ref = simulate(scn)
    assert s["completed"] is True
    skipped = [st["skipped_ticks"] for st in s["robot_stats"].values()]
    assert max(skipped) < 50, skipped
    by = s["messages"]["rejected_by"]
    assert by["monitor"] >= 4 and all(by[f"robot/{i}"] >= 2 for i in range(scn.n)), by
    assert s["tracking_error"]["final"] < ref.tracking_error[-1] + 0.02, s["tracking_error"]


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


def test_forged_probe_pongs_are_rejected_and_do_not_make_the_rtt(tmp_path):
    import struct

    with _Live(tmp_path, "realtime", 4.0) as live:
        live.wait_tick(50)
        for _ in range(20):  # a timestamp from a minute ago: a 60 000 ms "round trip"
            live.put(m.probe_key(SW, "pong"), struct.pack("<d", time.perf_counter() - 59.0))
        s = live.finish()
    assert s["zenoh_rtt_ms"]["p99"] < 1000, s["zenoh_rtt_ms"]
    assert s["messages"]["monitor_rejected_reasons"].get("forged or stale pong") == 20


def _state_at(rid: int, k: int, pos: tuple[float, float]) -> bytes:
    return m.encode_state(m.StateMsg(SW, rid, k, k * 0.01, pos, (0.0, 0.0), pos))


def test_forged_positions_outside_the_workspace_or_in_an_obstacle_are_rejected(tmp_path):
    """A state at (1e300, -1e300) or at an obstacle's centre is counted as rejected by the
    monitor and by the robots that hear it, and changes nothing: lockstep stays simulate."""
    duration = 4.0
    scn = with_overrides(load(SW), duration=duration)
    centre = scn.obstacles[0].center
    with _Live(tmp_path, "lockstep", duration) as live:
        live.wait_tick(100)
        k = live.newest
        live.put(m.state_key(SW, 2), _state_at(2, k + 2, (1e300, -1e300)))
        live.put(m.state_key(SW, 3), _state_at(3, k + 2, tuple(centre)))
        s = live.finish()
    assert s["completed"] is True, s["stop_reason"]
    reasons = s["messages"]["monitor_rejected_reasons"]
    assert any("outside the workspace" in r for r in reasons), reasons
    assert any("inside an obstacle" in r for r in reasons), reasons
    by = s["messages"]["rejected_by"]
    assert by["monitor"] == 2 and by["clock"] == 2, by  # the clock's wait for states too
    for i in range(scn.n):  # each robot hears the forgeries of its neighbours 2 and 3
        want = (2 in scn.graph[i]) + (3 in scn.graph[i])
        assert by[f"robot/{i}"] == want, (i, by)
    assert s["collisions"] == 0 and s["min_clearance"] > 0
    ticks = [r for r in read_log(live.out / "run.fclog").records if r["kind"] == "tick"]
    ref = simulate(scn)
    assert np.abs(np.array([r["pos"] for r in ticks]) - ref.positions).max() <= 1e-9


def test_forged_stop_done_at_tick_100_does_not_complete_the_run(tmp_path):
    """A stop "done" from an outside session at tick 100 of 600: the run may end, but never
    as completed, and no record is written for a tick nobody reached."""
    duration = 6.0
    scn = with_overrides(load(SW), duration=duration)
    with _Live(tmp_path, "lockstep", duration) as live:
        live.wait_tick(100)
        live.put(m.clock_key(SW), m.encode_stop(m.StopMsg(SW, scn.ticks, scn.duration, "done")))
        _, err = live.proc.communicate(timeout=90)
    s = json.loads((live.out / "summary.json").read_text())
    assert s["completed"] is False and live.proc.returncode != 0, (s["stop_reason"], err.decode()[-1000:])
    ticks = [r for r in read_log(live.out / "run.fclog").records if r["kind"] == "tick"]
    assert ticks[-1]["k"] < 300, ticks[-1]["k"]  # no made-up records up to K
    # only the newest tick may be partial (states of it were on their way), and it says so
    assert all(not r.get("missing") for r in ticks[:-1]), [r["k"] for r in ticks if r.get("missing")][:5]
    assert s["ticks"] < 300
