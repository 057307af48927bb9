"""Target trajectories U(t) with exact velocities U'(t) (docs/scenarios.md, [target] table).

Each kind is a small frozen dataclass with ``at(t) -> (U, U')`` returning two float
tuples. They are pure functions of t, so the clock process and the in-process simulator
compute the same target bit for bit.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

Vec = tuple[float, float]


@dataclass(frozen=True)
class Static:
    point: Vec

    def at(self, t: float) -> tuple[Vec, Vec]:
        return self.point, (0.0, 0.0)


@dataclass(frozen=True)
class Line:
    start: Vec
    velocity: Vec

    def at(self, t: float) -> tuple[Vec, Vec]:
        (x0, y0), (vx, vy) = self.start, self.velocity
        return (x0 + vx * t, y0 + vy * t), (vx, vy)


@dataclass(frozen=True)
class Circle:
    center: Vec
    radius: float
    omega: float
    phase: float = 0.0

    def at(self, t: float) -> tuple[Vec, Vec]:
        th = self.omega * t + self.phase
        c, s = math.cos(th), math.sin(th)
        r, w = self.radius, self.omega
        return (self.center[0] + r * c, self.center[1] + r * s), (-r * w * s, r * w * c)


@dataclass(frozen=True)
class Lemniscate:
    """Figure eight: center + radius [sin th, sin th cos th], th = omega t + phase."""

    center: Vec
    radius: float
    omega: float
    phase: float = 0.0

    def at(self, t: float) -> tuple[Vec, Vec]:
        th = self.omega * t + self.phase
        s, c = math.sin(th), math.cos(th)
        r, w = self.radius, self.omega
        pos = (self.center[0] + r * s, self.center[1] + r * s * c)
        # d/dt sin th cos th = w cos 2th
        vel = (r * w * c, r * w * (c * c - s * s))
        return pos, vel


@dataclass(frozen=True)
class Waypoints:
    """Piecewise linear through ``points`` at strictly increasing ``times``; holds outside."""

    points: tuple[Vec, ...]
    times: tuple[float, ...]

    def at(self, t: float) -> tuple[Vec, Vec]:
        ts, ps = self.times, self.points
        if t <= ts[0]:
            return ps[0], (0.0, 0.0)
        if t >= ts[-1]:
            return ps[-1], (0.0, 0.0)
        j = bisect.bisect_right(ts, t) - 1
        t0, t1 = ts[j], ts[j + 1]
        (x0, y0), (x1, y1) = ps[j], ps[j + 1]
        vx, vy = (x1 - x0) / (t1 - t0), (y1 - y0) / (t1 - t0)
        return (x0 + vx * (t - t0), y0 + vy * (t - t0)), (vx, vy)


Trajectory = Static | Line | Circle | Lemniscate | Waypoints

KINDS: dict[str, type] = {
    "static": Static,
    "line": Line,
    "circle": Circle,
    "lemniscate": Lemniscate,
    "waypoints": Waypoints,
}

# Keys each kind takes: (required, optional-with-default).
KIND_KEYS: dict[str, tuple[tuple[str, ...], dict[str, float]]] = {
    "static": (("point",), {}),
    "line": (("start", "velocity"), {}),
    "circle": (("center", "radius", "omega"), {"phase": 0.0}),
    "lemniscate": (("center", "radius", "omega"), {"phase": 0.0}),
    "waypoints": (("points", "times"), {}),
}


def sample_path(traj: Trajectory, t_end: float, n: int = 400) -> list[Vec]:
    """Points of the path on [0, t_end], for clearance checks and plots."""
    return [traj.at(t_end * i / (n - 1))[0] for i in range(n)]
