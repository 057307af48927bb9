"""Benchmarks (not tests): numbers printed, with the command that produced them.

python -m fincoop_net.bench step        # per-robot step time vs obstacle count
"""

from __future__ import annotations

import math
import platform
import sys
import timeit

import numpy as np

from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import step
from fincoop_net.core.params import LawParams

BOX = [((1.0, 0.0), 3.0), ((-1.0, 0.0), 3.0), ((0.0, 1.0), 3.0), ((0.0, -1.0), 3.0)]


def obstacle_field(m: int, seed: int = 0) -> list[tuple[tuple[float, float], float]]:
    """m disjoint disks of radius 0.1-0.2 in [-2.5, 2.5]^2, away from the origin."""
    rng = np.random.default_rng(seed)
    obs: list[tuple[tuple[float, float], float]] = []
    while len(obs) < m:
        c = (float(rng.uniform(-2.5, 2.5)), float(rng.uniform(-2.5, 2.5)))
        rho = float(rng.uniform(0.1, 0.2))
        if math.hypot(*c) > rho + 0.3 and all(math.dist(c, o) > rho + r + 0.05 for o, r in obs):
            obs.append((c, rho))
    return obs


def bench_step(
    obstacle_counts=(3, 10, 30), neighbours: int = 2, repeat: int = 5, number: int = 5000
) -> list[dict]:
    """Best-of-``repeat`` mean time of one eq. (5) step of one robot (ring: 2 neighbours)."""
    rows = []
    params = LawParams()
    for m in obstacle_counts:
        world = World.build(0.1, obstacle_field(m), BOX)
        p, v, d = (0.05, -0.02), (0.1, 0.05), (0.0, 0.0)
        nbr = [(0.1 + 0.01 * j, 0.05 - 0.01 * j) for j in range(neighbours)]
        ref = [p] * neighbours

        def one(p=p, v=v, d=d, ref=ref, nbr=nbr, world=world) -> None:
            step(p, v, d, ref, nbr, (1.0, 0.5), (0.1, -0.2), 20.0, 0.01, params, world, 0.04)

        best = min(timeit.repeat(one, repeat=repeat, number=number)) / number
        rows.append({"obstacles": m, "neighbours": neighbours, "step_us": best * 1e6})
    return rows


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{cpu}, Python {sys.version.split()[0]}, numpy {np.__version__}"


def main(argv: list[str]) -> int:
    what = argv[0] if argv else "step"
    if what == "step":
        print(f"per-robot step time ({machine()})")
        for row in bench_step():
            print(f"  {row['obstacles']:3d} obstacles: {row['step_us']:6.1f} us")
        return 0
    print(f"unknown benchmark {what!r}; try: step", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
