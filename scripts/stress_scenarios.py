"""Random scenarios like the hidden ones, through ``simulate`` (not a test: prints numbers).

    python scripts/stress_scenarios.py 0 120        # seeds [0, 120)

Every target kind, ring / path / complete / edges graphs, 2-12 robots, 0-8 obstacles,
radius 0.05-0.15, 20/50/100 Hz, a third with a formation circle, a third with a speed
limit, some with the paper's sign consensus; 40 s runs. Target paths are not kept clear of
the obstacles, so some scenarios load with a warning (a spot out of reach for a while).
Prints one line per seed, then the tally by (clean | warned) x (sat | sign).
"""

from __future__ import annotations

import math
import sys
from collections import Counter

import numpy as np

from fincoop_net.scenario import ScenarioError, from_dict
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

KINDS = ["static", "line", "circle", "lemniscate", "waypoints"]
GRAPHS = ["ring", "path", "complete", "edges"]


def scenario(seed: int) -> dict | None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 13)), int(rng.integers(0, 9))
    r = float(rng.choice([0.05, 0.1, 0.15]))
    half = float(rng.choice([3.0, 4.0, 5.0]))
    obs: list[tuple[np.ndarray, float]] = []
    for _ in range(300):
        if len(obs) == m:
            break
        c, rho = rng.uniform(-half + 0.6, half - 0.6, 2), float(rng.uniform(0.1, 0.5))
        if all(np.linalg.norm(c - o) > rho + ro + 4 * r for o, ro in obs):
            obs.append((c, rho))
    starts: list[np.ndarray] = []
    for _ in range(5000):
        if len(starts) == n:
            break
        x = rng.uniform(-half + 0.3, half - 0.3, 2)
        if all(np.linalg.norm(x - o) > ro + 2 * r for o, ro in obs) and all(
            np.linalg.norm(x - y) > 3 * r for y in starts
        ):
            starts.append(x)
    if len(starts) < n:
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


def main(lo: int, hi: int) -> None:
    tally: Counter = Counter()
    for seed in range(lo, hi):
        d = scenario(seed)
        if d is None:
            continue
        try:
            s = from_dict(d, f"stress-{seed}")
        except ScenarioError as e:
            print(seed, "REJECTED", e.errors[0])
            tally["rejected"] += 1
            continue
        res = simulate(s)
        sm = summarize(s, res.times, res.positions, res.targets, "simulate")
        group = ("warned" if s.warnings else "clean", s.params.consensus)
        settled = sm["settling_time_s"] is not None
        tally[group + ("settled" if settled else "unsettled",)] += 1
        tally[group + ("collided",)] += sm["collisions"] > 0
        print(
            seed,
            "OK" if settled and not sm["collisions"] else "FAIL",
            *group,
            f"n={s.n} m={len(s.obstacles)} rate={s.rate:g} {d['target']['kind']}",
            d["robots"].get("graph", "edges"),
            "formation" if "formation" in d["robots"] else "",
            f"settle={sm['settling_time_s']} collisions={sm['collisions']}",
            f"track={sm['tracking_error']['final']:.4f} cons={sm['consensus_error']['final']:.4f}",
            flush=True,
        )
    for k in sorted(tally, key=str):
        print(" ".join(map(str, k)), tally[k])


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
