"""Random scenarios of the kind a user writes, through ``fincoop simulate``'s code path (not a
test: prints numbers). docs/model.md §8, "Stalls that remain".

    python scripts/random_scenarios.py FIRST LAST [--write DIR]

Seed s gives 2-12 robots of radius 0.05-0.2 m in a band below the target, a ring, path,
complete or chain graph, a speed limit in 70 % of them (then unicycles in 40 %), point
bodies in 20 %, a static, line, circle, lemniscate or waypoints target, 0-3 disjoint
obstacles between starts and target, 40 or 60 s at 20, 50 or 100 Hz. Each line: the seed,
the robots, the settling time (None: never), contacts, and for a run that never settles
whether the target outruns the speed limit (no swarm can follow it) or which robots
stopped more than 0.1 m off their goal. ``--write DIR`` also writes each scenario as
DIR/sSEED.toml (to replay one with ``fincoop simulate``).
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

from fincoop_net.scenario import ScenarioError, from_dict
from fincoop_net.scenario.generate import user_text as scenario_text
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize


def why(scn, res, sm: dict) -> str:
    """For a run that never settled: the target outruns the limit, or who stopped off goal."""
    vmax = scn.params.max_speed
    peak = float(np.linalg.norm([scn.target.at(t)[1] for t in res.times], axis=1).max())
    if vmax is not None and peak >= vmax:
        return f"target {peak:.2f} m/s >= max_speed {vmax}"
    d = np.array(scn.formation)
    err = np.linalg.norm(res.positions[-1] - d - res.targets[-1], axis=1)
    moved = np.linalg.norm(res.positions[-1] - res.positions[len(res.positions) // 2], axis=1)
    stuck = [i for i in range(scn.n) if err[i] > 0.1 and moved[i] < 0.02]
    return f"stopped off goal: robots {stuck}" if stuck else "still moving"


def main(argv: list[str]) -> int:
    first, last = int(argv[0]), int(argv[1])
    out = Path(argv[3]) if len(argv) > 3 and argv[2] == "--write" else None
    never = 0
    for seed in range(first, last + 1):
        text = scenario_text(seed)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / f"s{seed}.toml").write_text(text)
        try:
            scn = from_dict(tomllib.loads(text), f"random{seed}.toml")
        except ScenarioError as e:
            print(f"seed {seed}: refused: {e}")
            continue
        res = simulate(scn)
        sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
        c = sm["contacts"]
        line = f"seed {seed}: n {scn.n} settles {sm['settling_time_s']} contacts {c['robot_obstacle']}/"
        line += f"{c['robot_robot']}/{c['wall']}"
        if sm["settling_time_s"] is None:
            never += 1
            line += f" -- {why(scn, res, sm)}"
        print(line, flush=True)
    print(f"never settled: {never} of {last - first + 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
