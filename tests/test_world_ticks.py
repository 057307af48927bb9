"""The realtime world's tick handling, in one process (a real Zenoh session, no network
traffic the test depends on): a tick taken in late, then the next one at once, must not stop
the robots whose commands for the late tick's poses are still on their way (net/world.py,
``_await_cmds``; docs/plant.md, "What a plant must do each tick")."""

from __future__ import annotations

import logging
import queue
import time

import numpy as np
import zenoh

from fincoop_net.net import messages as m
from fincoop_net.net import world as wmod
from fincoop_net.net.plant_role import CMD
from fincoop_net.net.session import make_config
from fincoop_net.scenario import load, with_settings

SW = "ticks"


class InFlight(queue.SimpleQueue):
    """A command queue whose ``coming`` items are on their way: they arrive while the world
    blocks waiting on the queue, never before (what the router delivers a few ms after the
    poses went out), so the test needs no timing."""

    def __init__(self) -> None:
        super().__init__()
        self.coming: list[tuple] = []

    def get(self, block: bool = True, timeout: float | None = None):
        if block and self.coming:
            for item in self.coming:
                self.put(item)
            self.coming = []
        return super().get(block, timeout)


def _cmd(k: int, i: int, v: tuple[float, float]) -> tuple:
    payload = m.encode_cmd(m.CmdMsg(SW, i, k, *v))
    return (CMD, m.cmd_key(SW, i), payload, time.monotonic())


def _world(session, scn) -> wmod._World:
    w = wmod._World(session, scn, SW, "realtime", queue.SimpleQueue(), logging.getLogger("test.world"))
    w.cq = InFlight()
    w._remember()
    w.judge.add(0, w.past[-1])
    w._publish()  # pose 0
    return w


def _late_then_on_time(w: wmod._World, v: tuple[float, float], pose_age_s: float = 0.0) -> np.ndarray:
    """Commands of tick 0 in, tick 1; then tick 2 at once while tick 1's commands are still in
    flight. Returns the bodies' positions after tick 1's commands were (or were not) applied."""
    n = w.n
    for i in range(n):
        w.cq.put(_cmd(0, i, v))
    w._take_cmds()
    w._on_tick(1)  # pose 1 out
    w.pose_at -= pose_age_s
    w.cq.coming = [_cmd(1, i, v) for i in range(n)]
    before = w.plant.poses()[:, :2].copy()
    w._on_tick(2)  # the next tick at once: the world took tick 1 in late
    return w.plant.poses()[:, :2] - before


def test_a_late_tick_does_not_stop_robots_whose_commands_are_on_their_way():
    scn = with_settings(load("paper-ring5"), ["duration=1"])
    v = (0.1, -0.05)
    with zenoh.open(make_config("peer")) as session:
        w = _world(session, scn)
        try:
            moved = _late_then_on_time(w, v)
            assert w.stopped == 0, "the world stopped robots for its own lateness"
            assert not w.cq.coming, "the world did not wait for the commands of its poses"
            np.testing.assert_allclose(moved, np.tile(np.array(v) * scn.dt, (w.n, 1)), atol=1e-12)
        finally:
            w.close()


def test_a_world_on_time_does_not_wait_for_a_late_command():
    """Pose 1 went out long enough before tick 2 (more than the grace): a command not in by
    then is late, the robot is stopped for the tick, and the world does not wait for it."""
    scn = with_settings(load("paper-ring5"), ["duration=1"])
    with zenoh.open(make_config("peer")) as session:
        w = _world(session, scn)
        try:
            moved = _late_then_on_time(w, (0.1, 0.0), pose_age_s=wmod.COMMAND_GRACE_OF_DT * scn.dt)
            assert w.stopped == w.n
            assert len(w.cq.coming) == w.n  # never waited on the queue
            assert not moved.any()
        finally:
            w.close()
