"""The Robotarium-scale stress set (issue 24): seeded arena layouts, one scenario dict per seed.

Seed s: a 3.2 x 2 m arena (the Robotarium's), 4-20 robots of r = 0.055 m (a GRITSbot), 0-4
obstacles of radius 0.05-0.2 m, starts spread, clustered or in two groups on opposite sides;
a static target (every other one within 0.5 m of a wall) or a moving one (line, circle,
figure eight, at most 0.05 m/s); even seeds unicycles at the GRITSbot's limits (0.15 m/s,
0.9 rad/s), odd seeds single integrators at 0.15 m/s; 60 s at 20 Hz, automatic formation.
``scripts/robotarium_stress.py`` runs them; ``fincoop bench --stress-set`` runs ours, ORCA and
BC-QP on them (docs/benchmarks.md).
"""

from __future__ import annotations

import math
import random

HALF = (1.6, 1.0)  # the arena's half widths, m
R = 0.055  # GRITSbot body radius, m
VMAX, WMAX = 0.15, 0.9  # GRITSbot limits, m/s and rad/s


def layout(seed: int) -> dict:
    """The scenario dict of seed ``seed`` (deterministic)."""
    rng = random.Random(seed)
    n, m = rng.randint(4, 20), rng.randint(0, 4)
    hx, hy = HALF
    obstacles: list[tuple[float, float, float]] = []
    for _ in range(200):
        if len(obstacles) == m:
            break
        rho = rng.uniform(0.05, 0.2)
        o = (rng.uniform(-hx + 0.4, hx - 0.4), rng.uniform(-hy + 0.3, hy - 0.3), rho)
        if all(math.hypot(o[0] - a, o[1] - b) > rho + rb + 0.35 for a, b, rb in obstacles):
            obstacles.append(o)
    family = ("spread", "cluster", "two-sides")[seed % 3]
    starts: list[tuple[float, float]] = []
    cx, cy = rng.uniform(-hx + 0.5, hx - 0.5), rng.uniform(-hy + 0.4, hy - 0.4)
    for _ in range(20000):
        if len(starts) == n:
            break
        if family == "spread":
            p = (rng.uniform(-hx + 0.1, hx - 0.1), rng.uniform(-hy + 0.1, hy - 0.1))
        elif family == "cluster":
            p = (cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.4, 0.4))
        else:  # two groups near the left and right walls
            side = -1.0 if len(starts) % 2 == 0 else 1.0
            p = (side * rng.uniform(hx - 0.5, hx - 0.1), rng.uniform(-hy + 0.1, hy - 0.1))
        inside = abs(p[0]) < hx - R - 0.02 and abs(p[1]) < hy - R - 0.02
        free = all(math.hypot(p[0] - a, p[1] - b) > rho + R + 0.05 for a, b, rho in obstacles)
        apart = all(math.hypot(p[0] - a, p[1] - b) > 3 * R for a, b in starts)
        if inside and free and apart:
            starts.append((round(p[0], 3), round(p[1], 3)))
    kind = ("static", "line", "circle", "static", "lemniscate")[seed % 5]
    if kind == "static":
        near_wall = seed % 2 == 0
        if near_wall:  # within 0.5 m of a wall
            x = rng.choice([-1.0, 1.0]) * rng.uniform(hx - 0.5, hx - 0.3)
            y = rng.uniform(-hy + 0.3, hy - 0.3)
        else:
            x, y = rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)
        target = {"kind": "static", "point": [round(x, 3), round(y, 3)]}
    elif kind == "line":
        speed = rng.uniform(0.01, 0.03)
        target = {"kind": "line", "start": [-0.6, round(rng.uniform(-0.3, 0.3), 3)], "velocity": [speed, 0.0]}
    else:
        radius = rng.uniform(0.3, 0.6)
        omega = min(0.05 / radius, rng.uniform(0.05, 0.15))
        target = {"kind": kind, "center": [0.0, 0.0], "radius": round(radius, 3), "omega": round(omega, 4)}
    robots: dict = {"radius": R, "initial": [list(p) for p in starts], "graph": "ring", "max_speed": VMAX}
    if seed % 2 == 0:
        robots.update(kinematics="unicycle", max_turn_rate=WMAX)
    d: dict = {
        "name": f"arena{seed}",
        "duration": 60.0,
        "rate": 20.0,
        "robots": robots,
        "target": target,
        "workspace": {"min": [-hx, -hy], "max": [hx, hy]},
    }
    if obstacles:
        d["obstacles"] = [
            {"center": [round(a, 3), round(b, 3)], "radius": round(c, 3)} for a, b, c in obstacles
        ]
    return d


def parse_seeds(spec: str) -> tuple[int, ...]:
    """``0-39`` or ``2,5,10-12`` -> the seeds, in order; ValueError with the bad part named."""
    out: list[int] = []
    for part in (p.strip() for p in spec.split(",")):
        try:
            a, _, b = part.partition("-")
            first, last = int(a), int(b or a)
        except ValueError:
            raise ValueError(f"{part!r} is not a seed or a range FIRST-LAST") from None
        if first < 0 or last < first:
            raise ValueError(f"{part!r}: seeds are >= 0 and FIRST <= LAST")
        out += range(first, last + 1)
    return tuple(out)
