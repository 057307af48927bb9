"""A Robotarium-scale stress set: how close to the settle bound swarms arrive (not a test:
prints numbers). docs/model.md §6 ("Settle bound"), "Arriving" in §8.

    python scripts/robotarium_stress.py FIRST LAST [--set KEY=VALUE ...] [--write DIR]
    python scripts/robotarium_stress.py --builtins [--set KEY=VALUE ...]

Seed s: a 3.2 x 2 m arena (the Robotarium's), 4-20 robots of r = 0.055 m (a GRITSbot),
0-4 obstacles of radius 0.05-0.2 m, starts spread, clustered or in two groups on opposite
sides; a static target (every other one within 0.5 m of a wall) or a moving one (line,
circle, figure eight, at most 0.05 m/s); even seeds unicycles at the GRITSbot's limits
(0.15 m/s, 0.9 rad/s), odd seeds single integrators at 0.15 m/s; 60 s at 20 Hz, automatic
formation. One line per seed (the layout, contacts obstacle/robot/wall, settling time,
settle bound, ratio, final tracking error), then the distribution of the settle ratios of
the runs that settle, the never-settled count and the contacts. A scenario the loader
refuses is counted apart; one it warns about is marked ``W``.
``--builtins``: the same line for every built-in scenario as shipped. ``--set``: scenario
overrides for every run (as ``fincoop simulate --set``). ``--write DIR``: each layout as
DIR/aSEED.toml (replay one with ``fincoop simulate DIR/aSEED.toml``). ``--assign bottleneck``:
the automatic formations assigned by bottleneck instead of least squares.
"""

from __future__ import annotations

import math
import random
import sys
from pathlib import Path

import numpy as np

from fincoop_net.core import formation
from fincoop_net.scenario import ScenarioError, builtin_names, from_dict, load, to_toml, with_settings
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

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


def run_line(scn) -> tuple[str, dict]:
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    c = sm["contacts"]
    kin = "uni" if scn.kinematics == "unicycle" else "si"
    kind = type(scn.target).__name__.lower()
    fmt = lambda v, f="{:.2f}": "—" if v is None else f.format(v)  # noqa: E731
    line = (
        f"{scn.name:<18} n {scn.n:>2} obs {len(scn.obstacles)} {kin:<3} {kind:<10}"
        f" {'W' if scn.warnings else ' '} contacts {c['robot_obstacle']}/{c['robot_robot']}/{c['wall']}"
        f" settles {fmt(sm['settling_time_s']):>6} bound {fmt(sm['settle_bound_s']):>6}"
        f" ratio {fmt(sm['settle_ratio']):>5} final {sm['tracking_error']['final']:.3g}"
    )
    return line, sm


def report(rows: list[dict], refused: int) -> None:
    settled = [s for s in rows if s["settling_time_s"] is not None]
    ratios = np.array([s["settle_ratio"] for s in settled if s["settle_ratio"] is not None])
    contacts = sum(sum(s["contacts"].values()) for s in rows)
    warned = sum(bool(s["warnings"]) for s in rows)
    print(f"runs {len(rows)} (refused by the loader: {refused}, loaded with a warning: {warned})")
    print(f"never settled: {len(rows) - len(settled)}; contacts (robot-ticks, every kind): {contacts}")
    if len(ratios):
        q = np.percentile(ratios, [0, 25, 50, 75, 90, 100])
        names = ("min", "p25", "median", "p75", "p90", "worst")
        print(
            "settle ratio of the settled: " + " ".join(f"{a} {b:.2f}" for a, b in zip(names, q, strict=True))
        )


def main(argv: list[str]) -> int:
    settings: list[str] = []
    write: Path | None = None
    rest: list[str] = []
    it = iter(argv)
    for a in it:
        if a == "--set":
            settings.append(next(it))
        elif a == "--write":
            write = Path(next(it))
        elif a == "--assign":  # the automatic formation's assignment (core/formation.py)
            formation.ASSIGNMENT = next(it)
        else:
            rest.append(a)
    rows, refused = [], 0
    if rest and rest[0] == "--builtins":
        scns = [with_settings(load(name), settings) for name in builtin_names()]
    else:
        first, last = int(rest[0]), int(rest[1])
        scns = []
        for seed in range(first, last + 1):
            d = layout(seed)
            if write is not None:
                write.mkdir(parents=True, exist_ok=True)
                (write / f"a{seed}.toml").write_text(to_toml(d))
            try:
                scns.append(with_settings(from_dict(d, f"arena{seed}.toml"), settings))
            except ScenarioError as e:
                refused += 1
                print(f"arena{seed}: refused: {str(e).splitlines()[0]}", flush=True)
    for scn in scns:
        line, sm = run_line(scn)
        rows.append(sm)
        print(line, flush=True)
    report(rows, refused)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
