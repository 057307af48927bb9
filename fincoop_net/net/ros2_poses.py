"""The fleet's poses as the ROS 2 bridge hears them (net/ros2_plant.py, docs/ros2.md).

Each robot's newest odometry (or PoseStamped) sample, moved into the scenario frame, with when
it was measured and the velocity it reported; read back as the poses that are fresh and as
every pose moved to the time its tick is due.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from fincoop_net.net.ros2 import yaw_of

CLOCK_AGREE_S = 0.5  # a pose's stamp within this of our clock is taken as when it was measured

Pose = tuple[float, float, float]  # x, y, heading in the scenario frame


def to_scenario(origin: Pose | None, x: float, y: float, th: float) -> Pose:
    """A pose in a robot's odometry frame, in the scenario frame: the frame's origin pose
    (ox, oy, oth) composed with it (a rotation by oth, then a shift)."""
    if origin is None:
        return x, y, th
    ox, oy, oth = origin
    c, s = math.cos(oth), math.sin(oth)
    return ox + c * x - s * y, oy + s * x + c * y, math.remainder(th + oth, math.tau)


class FleetPoses:
    """Every robot's newest pose; written on Zenoh's threads, read by the bridge's loop."""

    def __init__(self, deserialize: Callable, typename: str, origins: dict[int, Pose], stale_s: float,
                 max_speed: float | None, on_bad: Callable[[int, Exception], None]) -> None:  # fmt: skip
        self.deserialize, self.typename, self.origins = deserialize, typename, origins
        self.odometry = typename.endswith("Odometry")  # an Odometry carries its twist; a pose does not
        self.stale_s, self.max_speed, self.on_bad = stale_s, max_speed, on_bad
        self.lock = threading.Lock()
        self.pose: dict[int, Pose] = {}
        self.pose_at: dict[int, float] = {}  # when it was measured, by the monotonic clock
        self.pose_wall: dict[int, float] = {}  # ... and by the wall clock
        self.vel: dict[int, Pose] = {}  # the velocity it was moving with (scenario frame)

    def callback(self, i: int) -> Callable[[bytes, bytes | None], None]:
        """The subscriber callback of robot ``i``'s pose topic (a malformed sample: ``on_bad``)."""
        origin = self.origins.get(i)

        def cb(cdr: bytes, _attachment: bytes | None) -> None:
            try:
                msg = self.deserialize(cdr, self.typename)
                p = msg.pose.pose if self.odometry else msg.pose
                x, y, th = p.position.x, p.position.y, yaw_of(p.orientation)
                tw = msg.twist.twist if self.odometry else None
                body = (tw.linear.x, tw.linear.y, tw.angular.z) if tw is not None else (0.0, 0.0, 0.0)
                if not all(math.isfinite(v) for v in (x, y, th, *body)):
                    raise ValueError("a pose that is not finite")
            except Exception as e:  # noqa: BLE001 -- a malformed sample is counted, never fatal
                self.on_bad(i, e)
                return
            pose = to_scenario(origin, x, y, th)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            now = time.time()
            # when the pose was measured: its stamp, if this host's clock and the robot's agree
            # (a callback may run well after the sample came on a loaded host), else now
            st = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            measured = st if abs(now - st) < CLOCK_AGREE_S else now
            with self.lock:
                self.pose[i] = pose
                self.pose_at[i], self.pose_wall[i] = time.monotonic() - (now - min(now, measured)), measured
                if tw is not None:  # the twist is in the body frame: turned into the scenario's
                    self.vel[i] = (c * body[0] - s * body[1], s * body[0] + c * body[1], body[2])

        return cb

    def commanded(self, i: int, v: float, vy: float, w: float) -> None:
        """A bare pose says nothing of the velocity: take the commanded one (body frame)."""
        if self.odometry:
            return
        with self.lock:
            th = self.pose.get(i, (0.0, 0.0, 0.0))[2]
            c, s = math.cos(th), math.sin(th)
            self.vel[i] = (c * v - s * vy, s * v + c * vy, w)

    def heading(self, i: int) -> float:
        with self.lock:
            return self.pose.get(i, (0.0, 0.0, 0.0))[2]

    def fresh(self, now: float) -> dict[int, Pose]:
        """The poses measured at most ``stale_s`` before ``now`` (monotonic)."""
        with self.lock:
            return {i: p for i, p in self.pose.items() if now - self.pose_at[i] <= self.stale_s}

    def aligned(self, due: float) -> dict[int, Pose]:
        """Every robot's newest pose moved to ``due`` (wall clock: when its tick is due), along
        the velocity it reported (at most max_speed, over at most the pose timeout): a robot's
        odometry is sampled on its own clock, and without this two poses a tick apart could be
        up to an odometry period more or less than a tick apart -- farther than the robot can
        move in a tick, which the robots and the monitor refuse as unreachable."""
        with self.lock:
            known, wall, vel = dict(self.pose), dict(self.pose_wall), dict(self.vel)
        vmax = self.max_speed
        out = {}
        for i, (x, y, th) in known.items():
            vx, vy, w = vel.get(i, (0.0, 0.0, 0.0))
            sp = math.hypot(vx, vy)
            if vmax is not None and sp > vmax:
                vx, vy = vx * vmax / sp, vy * vmax / sp
            h = min(max(due - wall[i], -self.stale_s), self.stale_s)
            out[i] = (x + vx * h, y + vy * h, math.remainder(th + w * h, math.tau))
        return out
