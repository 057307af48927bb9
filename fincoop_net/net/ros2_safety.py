"""The ROS 2 bridge's safety stops (net/ros2_plant.py, docs/ros2.md "Safety first").

A ROS robot drives on with its last cmd_vel. The bridge sends a zero Twist to a robot whose
pose is stale, whose controller fell silent, whose command for the tick is late, or whose pose
the robots will refuse (guards.Reach); each rule counted apart for summary.json.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from fincoop_net.net import messages as m

# How long into a tick a robot's command for it may come before the robot is stopped: a
# fraction of the tick, not below what a quiet loopback round trip's p99 is (~10 ms), at most
# the tick (then the next tick's rule takes over)
LATE_OF_TICK, LATE_MIN_S = 0.5, 0.02


class SafetyStops:
    """The four stop rules of a fleet of ``n`` robots; ``zero(i)`` sends robot i a zero Twist."""

    def __init__(self, n: int, dt: float, max_age: int, reach: m.Reach | None, zero: Callable[[int], None],
                 log: logging.Logger) -> None:  # fmt: skip
        self.n, self.max_age, self.reach, self.zero, self.log = n, max_age, reach, zero, log
        self.late_s = min(dt, max(LATE_OF_TICK * dt, LATE_MIN_S))
        self.late_stopped: dict[int, int] = {}  # robot -> its newest command's tick when stopped late
        self.stale = self.silent = self.late = self.unreachable = 0

    @property
    def total(self) -> int:
        return self.stale + self.silent + self.late + self.unreachable

    def each_tick(self, k: int, fresh: dict, posed: dict, last_cmd_k: dict[int, int]) -> None:
        """At tick k: stop every robot whose pose is stale (it had one, or a command) or whose
        controller has sent nothing for more than 1 + max_command_age_ticks ticks."""
        for i in range(self.n):
            last = last_cmd_k.get(i)
            if i not in fresh and (i in posed or last is not None):
                self.stale += 1
            elif last is not None and k - last > 1 + self.max_age:
                self.silent += 1
            else:
                continue
            self.zero(i)

    def late_commands(self, k: int, tick_seen: float, last_cmd_k: dict[int, int]) -> None:
        """Stop, once, every robot whose command for tick k has not come ``late_s`` after the
        tick did (``tick_seen``, monotonic; with max_command_age_ticks N: none for N + 1 ticks):
        the robot would drive on with an older one."""
        if time.monotonic() - tick_seen < self.late_s:
            return
        for i, last in last_cmd_k.items():
            if k - last > self.max_age and self.late_stopped.get(i) != last:
                self.late_stopped[i] = last
                self.late += 1
                self.zero(i)

    def within_reach(self, i: int, k: int, xy) -> None:
        """The robots' own check of a plant's pose (guards.Reach): a pose they will refuse
        costs robot i this tick's command, so it is stopped now, not ``late_s`` later; and the
        first time, the likely cause is logged (a noisy pose, and no world.pose_noise)."""
        if self.reach is None:
            return
        try:
            self.reach.check(i, k, xy)
            self.reach.accept(i, k, xy)
        except m.BadMessage as e:
            self.unreachable += 1
            self.zero(i)
            if self.unreachable == 1:
                self.log.warning(
                    "robot %d: %s -- the robots refuse such a pose and lose the tick; if the robots' "
                    "poses are noisy, say how much with --set world.pose_noise=M (docs/ros2.md)", i, e.reason,
                )  # fmt: skip

    def counts(self) -> dict[str, int]:
        """summary.json's ``world.ros2`` stop counters."""
        return {"stale_pose_stops": self.stale, "silent_robot_stops": self.silent,
                "late_command_stops": self.late, "unreachable_pose_stops": self.unreachable}  # fmt: skip
