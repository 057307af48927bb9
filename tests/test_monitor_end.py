"""The monitor's end of a run: the world's final counters that come after the robots' last
states (an overloaded world sends its pose K and counters seconds after the clock's stop)."""

from __future__ import annotations

import logging
import queue
import threading
import time
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
import zenoh

from fincoop_net.engine import make_plant
from fincoop_net.net import messages as m
from fincoop_net.net import monitor as mon
from fincoop_net.net.monitor_summary import run_summary
from fincoop_net.net.session import make_config
from fincoop_net.rundir import run_header
from fincoop_net.runlog import RunLogWriter
from fincoop_net.scenario import load
from fincoop_net.scenario.resize import with_overrides
from fincoop_net.summary import Judge
from fincoop_net.verdict import judge_run

pytestmark = pytest.mark.net

SW = "sw"


def _item(key: str, payload: bytes) -> tuple:
    return (mon._DATA, key, payload, time.time())


def _state(i: int, k: int, dt: float, pos) -> tuple:
    return _item(m.state_key(SW, i), m.encode_state(m.StateMsg(SW, i, k, k * dt, pos, (0.0, 0.0), pos)))


def _end_of_run(tmp_path, world_late_s: float | None) -> dict:
    """A lockstep run fed by hand: every tick, state and frame up to the robots' states K and
    the clock's stop "done"; the world's frame K, final judgement and counters come
    ``world_late_s`` after the monitor's run started (None: never). The summary."""
    scn = with_overrides(load("paper-ring5"), duration=0.05)
    n, K, dt = scn.n, scn.ticks, scn.dt
    pos = [(float(x), float(y)) for x, y in scn.initial]
    heads = [(x, y, 0.0) for x, y in pos]
    still = [(0.0, 0.0)] * n
    q: queue.SimpleQueue = queue.SimpleQueue()
    for k in range(K):
        tick = m.TickMsg(SW, k, k * dt, dt, (0.0, 0.0), (0.0, 0.0), time.time())
        q.put(_item(m.clock_key(SW), m.encode_tick(tick)))
        for i in range(n):
            q.put(_state(i, k, dt, pos[i]))
        for part in m.encode_frames(SW, k, k * dt, heads, still if k else None):
            q.put(_item(m.frame_key(SW), part))
    for i in range(n):  # state K comes from pose K-1: before the world's frame K
        q.put(_state(i, K, dt, pos[i]))
        q.put(_item(m.state_key(SW, i), m.encode_stats(m.StatsMsg(SW, i, 1000 + i, K, K, 0, 0))))
    q.put(_item(m.clock_key(SW), m.encode_stop(m.StopMsg(SW, K, K * dt, "done", pid=999))))

    judge = Judge(scn)
    for k in range(K + 1):
        judge.add(k, np.array(heads), np.array(still) if k else None)
    counts = make_plant(scn).guard.counts.figures()
    final = m.encode_judge(m.judge_message(SW, K, True, judge.figures(), counts, n))
    stats = {"v": m.SCHEMA_VERSION, "type": "world", "swarm": SW, "k": K, "pid": 998, "published": 7,
             "received": 8, "rejected": 0, "held": 0, "stopped": 3, "mispredicted": 0}  # fmt: skip

    def world_at_last() -> None:
        time.sleep(world_late_s)
        for part in m.encode_frames(SW, K, K * dt, heads, still):
            q.put(_item(m.frame_key(SW), part))
        q.put(_item(m.judge_key(SW), final))
        q.put(_item(m.world_stats_key(SW), msgpack.packb(stats, use_bin_type=True)))

    log_path = tmp_path / "run.fclog"
    header = run_header(scn, "lockstep", SW)
    with zenoh.open(make_config("peer")) as session, RunLogWriter(log_path, header) as w:
        mo = mon._Monitor(session, scn, SW, "lockstep", q, logging.getLogger("t"), w)
        late = threading.Thread(target=world_at_last, daemon=True) if world_late_s is not None else None
        try:
            if late:
                late.start()
            reason = mo.run(SimpleNamespace(signum=None), False, stop_grace_s=0.2)
        finally:
            mo.close()
            if late:
                late.join()
    assert reason == "done"
    s = run_summary(mo, reason, None)
    return s | judge_run(s)


def test_the_world_s_counters_after_the_robots_last_states_are_waited_for(tmp_path):
    """The robots' states K are in and the stop's grace is over: the monitor still waits while
    the world's counters may come (LAG_WAIT_S without anything new), and records them."""
    s = _end_of_run(tmp_path, world_late_s=0.8)
    assert s["world"]["stopped"] == 3, s.get("world_counters_missing")
    assert "world_counters_missing" not in s
    assert s["judged_by"] == "world" and s["judged_ticks"] == s["ticks"]


def test_a_world_s_counters_that_never_come_are_named_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(mon, "LAG_WAIT_S", 0.3)
    s = _end_of_run(tmp_path, world_late_s=None)
    assert "world" not in s
    assert s["world_counters_missing"].startswith("the world's final counters did not reach the monitor")
    assert s["world_counters_missing"] in s["verdict_reasons"] and s["verdict"] == "degraded"
