"""Random scenarios for property tests and sweeps: one seed, one scenario, always the same.

Three families share the rejection sampling of disks and starts: ``sampled`` (the property
tests' small swarms), ``stress`` (every target kind and graph, formations, speed limits; the
stress sweep) and ``user_text`` (TOML text of the kind a user writes: starts in a band below
the target, unicycles, point bodies; docs/model.md §8). Each returns None, or a scenario that
may still be refused by the loader (the caller counts those).
"""

from __future__ import annotations

import math
import random

import numpy as np

KINDS = ("static", "line", "circle", "lemniscate", "waypoints")
GRAPHS = ("ring", "path", "complete", "edges")


def _disks(rng: np.random.Generator, m: int, half: float, rho_hi: float, r: float, tries: int) -> list:
    """Up to m disks (centre in [-half, half]^2, radius in [0.1, rho_hi)), 4 r apart."""
    out: list[tuple[np.ndarray, float]] = []
    for _ in range(tries):
        if len(out) == m:
            break
        c, rho = rng.uniform(-half, half, 2), float(rng.uniform(0.1, rho_hi))
        if all(np.linalg.norm(c - o) > rho + ro + 4 * r for o, ro in out):
            out.append((c, rho))
    return out


def _starts(rng: np.random.Generator, n: int, half: float, obs: list, r: float, tries: int) -> list | None:
    """n starts in [-half, half]^2, clear of ``obs`` and 3 r apart; None when they do not fit."""
    out: list[np.ndarray] = []
    for _ in range(tries):
        if len(out) == n:
            break
        x = rng.uniform(-half, half, 2)
        if all(np.linalg.norm(x - o) > ro + 2 * r for o, ro in obs) and all(
            np.linalg.norm(x - y) > 3 * r for y in out
        ):
            out.append(x)
    return out if len(out) == n else None


def sampled(seed: int, rate: float, n: int, m: int, kind: str) -> dict | None:
    """n robots of radius 0.1 and m obstacles in a 6 m box, a static, line or circle target,
    3 s at ``rate``: the scenario dict, or None when rejection sampling gives up."""
    rng = np.random.default_rng(seed)
    r = 0.1
    obstacles = _disks(rng, m, 2.3, 0.45, r, 200)
    starts = _starts(rng, n, 2.8, obstacles, r, 2000)
    if starts is None:
        return None
    target = {
        "static": {"kind": "static", "point": rng.uniform(-2.5, 2.5, 2).tolist()},
        "line": {
            "kind": "line",
            "start": rng.uniform(-1, 1, 2).tolist(),
            "velocity": rng.uniform(-0.1, 0.1, 2).tolist(),
        },
        "circle": {"kind": "circle", "center": [0.0, 0.0], "radius": 1.5, "omega": 0.3},
    }[kind]
    return {
        "name": f"random-{seed}",
        "duration": 3.0,
        "rate": rate,
        "robots": {"radius": r, "initial": [s.tolist() for s in starts], "graph": "ring"},
        "target": target,
        "workspace": {"min": [-3.0, -3.0], "max": [3.0, 3.0]},
        "obstacles": [{"center": c.tolist(), "radius": rho} for c, rho in obstacles],
    }


def stress(seed: int) -> dict | None:
    """2-12 robots of radius 0.05-0.15, 0-8 obstacles, every target kind (by seed % 5) and
    graph (seed % 4), a third with a formation circle, a third with a speed limit, some
    with sign consensus; 40 s. Target paths are not kept clear of the obstacles."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 13)), int(rng.integers(0, 9))
    r = float(rng.choice([0.05, 0.1, 0.15]))
    half = float(rng.choice([3.0, 4.0, 5.0]))
    obs = _disks(rng, m, half - 0.6, 0.5, r, 300)
    starts = _starts(rng, n, half - 0.3, obs, r, 5000)
    if starts is None:
        return None
    R = float(rng.uniform(0.8, half - 1.0))
    kind = KINDS[seed % 5]
    target = {
        "static": {"point": rng.uniform(-half + 1, half - 1, 2).tolist()},
        "line": {"start": rng.uniform(-1, 1, 2).tolist(), "velocity": rng.uniform(-0.05, 0.05, 2).tolist()},
        "circle": {"center": [0.0, 0.0], "radius": R, "omega": float(rng.uniform(0.05, 0.3))},
        "lemniscate": {"center": [0.0, 0.0], "radius": R, "omega": float(rng.uniform(0.05, 0.25))},
        "waypoints": {
            "points": rng.uniform(-half + 1, half - 1, (4, 2)).tolist(),
            "times": [0.0, 8.0, 16.0, 24.0],
        },
    }[kind]
    if kind in ("circle", "lemniscate"):
        target["phase"] = float(rng.uniform(0, 6))
    robots: dict = {"radius": r, "initial": [s.tolist() for s in starts]}
    graph = GRAPHS[seed % 4]
    if graph == "edges":
        robots["edges"] = [[i, i + 1] for i in range(n - 1)] + ([[0, n - 1]] if n > 2 else [])
    else:
        robots["graph"] = graph
    if rng.random() < 0.35:
        ring = max(0.3, 1.6 * r * n / (2 * np.pi) + 2 * r)
        robots["formation"] = [
            [ring * math.cos(a), ring * math.sin(a)] for a in np.linspace(0, 2 * np.pi, n, endpoint=False)
        ]
    if rng.random() < 0.3:
        robots["max_speed"] = float(rng.uniform(0.5, 2.0))
    d = {
        "name": f"stress-{seed}",
        "duration": 40.0,
        "rate": float(rng.choice([20.0, 50.0, 100.0])),
        "robots": robots,
        "target": {"kind": kind, **target},
        "workspace": {"min": [-half, -half], "max": [half, half]},
        "obstacles": [{"center": c.tolist(), "radius": rho} for c, rho in obs],
    }
    if rng.random() < 0.3:
        d["algorithm"] = {"consensus": "sign"}
    return d


def user_text(seed: int) -> str:
    """TOML text of 2-12 robots of radius 0.05-0.2 m in a band below the target, a ring,
    path, complete or chain graph, a speed limit in 70 % (then unicycles in 40 %), point
    bodies in 20 %, any target kind, 0-3 obstacles between starts and target, 40 or 60 s
    at 20, 50 or 100 Hz."""
    rng = random.Random(seed)
    n = rng.randint(2, 12)
    r = rng.choice([0.05, 0.1, 0.15, 0.2])
    w = rng.choice([3.0, 4.0, 6.0])
    sp = max(4 * r, 0.35)
    cols = max(1, int((2 * w - 1) // sp))
    starts = [
        (round(-w + 0.6 + (i % cols) * sp + rng.uniform(-0.05, 0.05), 3),
         round(-w / 2 - 0.9 + (i // cols) * sp + rng.uniform(-0.05, 0.05), 3))
        for i in range(n)
    ]  # fmt: skip
    kind = rng.choice(["circle", "line", "lemniscate", "static", "waypoints"])
    out = [f'name = "random{seed}"', f"duration = {rng.choice([40.0, 60.0])}"]
    out += [f"rate = {rng.choice([20.0, 50.0, 100.0])}", "", "[robots]", f"radius = {r}"]
    out.append("initial = [" + ", ".join(f"[{x}, {y}]" for x, y in starts) + "]")
    graph = rng.choice(["ring", "path", "complete", "edges"])
    if graph == "edges":
        out.append("edges = [" + ", ".join(f"[{i}, {i + 1}]" for i in range(n - 1)) + "]")
    else:
        out.append(f'graph = "{graph}"')
    limited = rng.random() < 0.7
    if limited:
        out.append(f"max_speed = {rng.choice([0.3, 0.5, 1.0])}")
    if limited and rng.random() < 0.4:
        out += ['kinematics = "unicycle"', f"max_turn_rate = {rng.choice([1.5, 2.0, 3.0])}"]
    if rng.random() < 0.2:
        out.append('body = "point"')
    out += ["", "[target]", f'kind = "{kind}"']
    cx, cy = round(rng.uniform(-0.5, 0.5), 2), round(rng.uniform(0.0, 1.0), 2)
    if kind in ("circle", "lemniscate"):
        out += [f"center = [{cx}, {cy}]", f"radius = {rng.choice([1.0, 1.5])}"]
        out.append(f"omega = {rng.choice([0.05, 0.1, 0.2])}")
    elif kind == "line":
        out += [f"start = [{-w / 2}, 0.0]", f"velocity = [{rng.choice([0.02, 0.05])}, 0.0]"]
    elif kind == "static":
        out.append(f"point = [{cx}, {cy}]")
    else:
        out.append(f"points = [[{cx}, {cy}], [{cx + 1}, {cy}], [{cx + 1}, {cy + 1}]]")
        out.append("times = [0.0, 10.0, 20.0]")
    out += ["", "[workspace]", f"min = [{-w}, {-w}]", f"max = [{w}, {w}]"]
    obstacles: list[tuple[float, float, float]] = []
    for _ in range(rng.randint(0, 3)):
        for _ in range(50):
            ox, oy = rng.uniform(-w + 0.8, w - 0.8), rng.uniform(-w / 2, -0.5)
            rho = rng.choice([0.2, 0.3])
            clear = all(math.hypot(ox - x, oy - y) > rho + r + 0.3 for x, y in starts)
            apart = all(math.hypot(ox - a, oy - b) > rho + rb + 4 * r + 0.1 for a, b, rb in obstacles)
            if clear and apart:
                obstacles.append((ox, oy, rho))
                out += ["", "[[obstacles]]", f"center = [{ox:.2f}, {oy:.2f}]", f"radius = {rho}"]
                break
    return "\n".join(out) + "\n"
