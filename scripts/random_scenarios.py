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

import math
import random
import sys
import tomllib
from pathlib import Path

import numpy as np

from fincoop_net.scenario import ScenarioError, from_dict
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize


def scenario_text(seed: int) -> str:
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
