"""Synchronized approach: CAPT's straight, synchronized paths as a time-varying formation
(docs/model.md §8, "Synchronized approach"; Turpin, Michael and Kumar, "CAPT: Concurrent
assignment and planning of trajectories for multiple robots", IJRR 2014, in the target's
frame):

    d_i(t) = a_i + beta_i(t) (D_i(t) - a_i),     beta_i(t) = clip((t - s_i) / (T - s_i), 0, 1)

a_i = x_i(0) - U(0): every slot starts at its robot (z_i(0) = U(0) for all i), so the
consensus starts agreed; D_i(t) the final offsets (constant, or a trail's); s_i a unicycle's
first turn onto its line, min(|dth_i|, pi - |dth_i|) / omega_max (0 for a single
integrator), so that its slot waits for it; T the common arrival, the slowest robot's
s_i + ||D_i(0) - a_i|| / (f v_max - max_t ||U'||), f = SPEED_FRACTION, so that no slot moves
faster than f v_max in the world and its robot can follow. The Agent feeds the slot's
velocity forward as a secant of d_i(t) (core/agent.py). Every process computes the same
floats from the scenario alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Vec = tuple[float, float]
APPROACHES = ("direct", "synchronized")
# The share of v_max a slot may move at: the rest lets a robot that fell behind catch up.
SPEED_FRACTION = 0.9
# Below this share of v_max left over by the target, no approach (the slots would crawl).
MIN_SPARE_FRACTION = 0.2
TARGET_SPEED_SAMPLES = 1001


@dataclass(frozen=True)
class Approach:
    start: tuple[Vec, ...]  # a_i = x_i(0) - U(0)
    delay: tuple[float, ...]  # s_i, s
    arrival: float  # T, s

    def blend(self, i: int, t: float) -> float:
        """beta_i(t): 0 until the robot's turn is done, 1 from the common arrival T."""
        s = self.delay[i]
        span = self.arrival - s
        if t >= self.arrival or span <= 0.0:
            return 1.0
        if t <= s:
            return 0.0
        return (t - s) / span

    def at(self, i: int, t: float, final: Vec) -> Vec:
        """d_i(t) for the final offset ``final`` = D_i(t), as plain floats."""
        b = self.blend(i, t)
        if b == 1.0:
            return (float(final[0]), float(final[1]))
        ax, ay = self.start[i]
        return (ax + b * (final[0] - ax), ay + b * (final[1] - ay))


def plan(
    starts: np.ndarray,
    target0: Vec,
    final: np.ndarray,
    max_speed: float,
    target_speed: float,
    headings: np.ndarray | None = None,
    max_turn_rate: float | None = None,
) -> Approach | None:
    """The synchronized approach from ``starts`` (N, 2, the points the law steers) to the
    offsets ``final`` (N, 2, at t = 0) around a target starting at ``target0`` whose speed is
    at most ``target_speed``; None when the target leaves less than MIN_SPARE_FRACTION of
    ``max_speed`` for the slots to move with."""
    spare = SPEED_FRACTION * max_speed - target_speed
    if not spare > MIN_SPARE_FRACTION * max_speed:
        return None
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    final = np.asarray(final, dtype=float).reshape(-1, 2)
    a = starts - np.asarray(target0, dtype=float).reshape(1, 2)
    gap = final - a
    dist = np.hypot(gap[:, 0], gap[:, 1])
    delay = np.zeros(len(a))
    if headings is not None and max_turn_rate:
        dth = np.abs(np.remainder(np.arctan2(gap[:, 1], gap[:, 0]) - headings + math.pi, math.tau) - math.pi)
        delay = np.where(dist > 0.0, np.minimum(dth, math.pi - dth), 0.0) / max_turn_rate
    arrival = float((delay + dist / spare).max()) if len(a) else 0.0
    return Approach(tuple((float(x), float(y)) for x, y in a), tuple(float(s) for s in delay), arrival)


def from_scenario(scn) -> Approach | None:
    """The scenario's synchronized approach (``robots.approach = "synchronized"``, disk bodies
    with a speed limit), or None: constant offsets, the paper's approach. ``body = "point"``
    runs (the paper's figures) never get one."""
    if scn.approach != "synchronized" or scn.body != "disk" or scn.params.max_speed is None:
        return None
    from fincoop_net.core.arrival import control_starts, offsets_at

    times = np.linspace(0.0, float(scn.duration), TARGET_SPEED_SAMPLES)
    vel = np.array([scn.target.at(float(t))[1] for t in times], dtype=float)
    speed = float(np.hypot(vel[:, 0], vel[:, 1]).max())
    unicycle = scn.kinematics == "unicycle"
    d0 = offsets_at(scn, np.zeros(1))
    return plan(
        control_starts(scn),
        tuple(scn.target.at(0.0)[0]),
        d0[0] if d0.ndim == 3 else d0,
        scn.params.max_speed,
        speed,
        np.asarray(scn.headings, dtype=float) if unicycle else None,
        scn.max_turn_rate if unicycle else None,
    )


def schedule(approach: Approach, i: int, final: Callable[[float], Vec]) -> Callable[[float], Vec]:
    """Robot i's d_i(t) of ``approach`` towards the final offsets ``final(t)``."""

    def d(t: float) -> Vec:
        return approach.at(i, t, final(t))

    return d
