"""What the two plant roles share, the built-in world (net/world.py) and the ROS 2 plant
(net/ros2_plant.py): pose 0 re-sent before the start, and at the end the judge's figures and
the plant's counters on their keys (docs/plant.md, "The judge"; docs/runtime.md).
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import zenoh

from fincoop_net.net import messages as m
from fincoop_net.net.follower import Follower
from fincoop_net.net.role import ALIVE, CLOCK, WAKE

CMD, MONITOR = "cmd", "monitor"  # queue items: a robot's command; a monitor came up
RESEND_S = 0.05  # lockstep: re-publish the current poses after this long without every command
# Before any command, pose 0 is re-published at twice the previous interval up to this (as
# robots re-send their state 0): a robot that comes up asks for nothing, it waits for one
PRESTART_MAX_S = 0.4


def percentiles(xs: list[float]) -> dict:
    """p50, p99 and the count of ``xs`` (ms) for the plant's counters; {} for none."""
    if not xs:
        return {}
    a = np.array(xs)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "samples": len(xs)}


class PlantRole(Follower):
    """A plant that follows the clock. A subclass sets ``session``, ``judge``
    (summary.Judge), ``counts`` (plant.CommandCounts), ``n``, ``last_put``,
    ``prestart_every`` (start: RESEND_S) and gives ``_publish`` (the current poses),
    ``_on_clock_tick`` (a new tick of the clock) and ``_on_cmd`` (a message on a command key)."""

    def _publish(self) -> None:
        raise NotImplementedError

    def _on_clock_tick(self, msg: m.TickMsg) -> None:
        raise NotImplementedError

    def _on_cmd(self, key: str, payload: bytes, came: float) -> None:
        """``came``: when it was received (monotonic). Raises BadMessage to reject it."""
        raise NotImplementedError

    def _handle(self, item: tuple) -> None:
        """One queue item: the clock's tick or stop, its token, a monitor up, a command; a
        message that fails a check is rejected and counted."""
        kind = item[0]
        if kind == WAKE:
            return
        if kind == MONITOR:
            self._publish()  # a monitor came up: it records the poses of the current tick
            return
        if kind == ALIVE:
            self._clock_alive(item[2])
            return
        self.received += 1
        key, payload = item[1], item[2]
        try:
            if kind == CLOCK:
                msg = m.decode_clock(payload, self.swarm)
                if self._clock_msg(key, msg):
                    self._on_clock_tick(msg)
            else:
                self._on_cmd(key, payload, item[3])
        except m.BadMessage as e:
            self.rejected += 1
            self.rejects.reject(key, e)

    def _prestart_publish(self) -> None:
        """Before the start: pose 0 again, at doubling intervals up to PRESTART_MAX_S."""
        if time.monotonic() - self.last_put > self.prestart_every:
            self._publish()
            self.prestart_every = min(PRESTART_MAX_S, 2 * self.prestart_every)

    def _publish_judge(self, final: bool) -> None:
        """The judge's figures of ticks 0..k on the judge key (periodic, and once at the end)."""
        if self.judge.k < 0:
            return  # no tick judged: the robots never all had a pose
        msg = m.judge_message(
            self.swarm, self.judge.k, final, self.judge.figures(), self.counts.figures(), self.n
        )
        self._put(m.judge_key(self.swarm), m.encode_judge(msg), "judgement")

    def _put_stats(self, stats: dict) -> None:
        """The plant's counters at its end (the monitor waits for them)."""
        self._put(
            m.world_stats_key(self.swarm), msgpack.packb(stats, use_bin_type=True), "stats", linger_s=0.05
        )

    def _put(self, key: str, payload: bytes, what: str, linger_s: float = 0.0) -> None:
        # BLOCK, not a put's default DROP: when the plant stops, the monitor's link is full
        # of the robots' last states, and a dropped message loses the run's counters
        try:
            self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            if linger_s:
                time.sleep(linger_s)
        except zenoh.ZError as e:
            self.log.warning("could not publish the %s's %s: %s", self.role, what, e)
