"""Dense crossings (issue 24 item 4; docs/model.md §8, "Dense crossings"): how often a crowd of
GRITSbots crossing a Robotarium arena stalls (not a test: prints numbers).

    python scripts/dense_crossings.py [--set KEY=VALUE ...] [--only NAME]

16 and 20 robots of r = 0.055 m in the 3.2 x 2 m arena, 0.15 m/s, as unicycles (0.9 rad/s)
and as single integrators, 60 s at 20 Hz, static target at the centre:
- ``swapN``: two columns at x = -/+1.25 trade sides, each robot straight across (given offsets);
- ``crossN``: the same columns trade sides with the rows reversed (every path crosses the centre);
- ``antipodeN``: a ring of radius 0.82 m, each robot to the opposite point (given offsets);
- ``closeN``: the same ring closes in onto the automatic formation at the centre.
One line per run (contacts obstacle/robot/wall, settling time, settle bound, ratio, final
tracking error, the robots farthest from their slots at the end), then the never-settled count.
"""

from __future__ import annotations

import math
import sys

from fincoop_net.scenario import from_dict, with_settings
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

R, VMAX, WMAX = 0.055, 0.15, 0.9
HALF = (1.6, 1.0)


def _columns(n: int) -> tuple[list[list[float]], list[list[float]]]:
    """Two columns of n / 2 at x = -/+1.25, spaced over the arena's height."""
    k = n // 2
    ys = [round(-0.85 + 1.7 * j / (k - 1), 3) for j in range(k)]
    left = [[-1.25 + (0.12 if j % 2 else 0.0), y] for j, y in enumerate(ys)]
    right = [[1.25 - (0.12 if j % 2 else 0.0), y] for j, y in enumerate(ys)]
    return left, right


def layout(kind: str, n: int, unicycle: bool) -> dict:
    """The scenario dict of one crossing."""
    robots: dict = {"radius": R, "graph": "ring", "max_speed": VMAX}
    if kind in ("swap", "cross"):
        left, right = _columns(n)
        robots["initial"] = left + right
        if kind == "swap":  # straight across
            robots["formation"] = [[-x, y] for x, y in left + right]
        else:  # across and upside down: every path passes near the centre
            robots["formation"] = [[-x, -y] for x, y in left + right]
    else:
        ring = [
            [round(0.82 * math.cos(math.tau * i / n), 4), round(0.82 * math.sin(math.tau * i / n), 4)]
            for i in range(n)
        ]
        robots["initial"] = ring
        if kind == "antipode":
            robots["formation"] = [[-x, -y] for x, y in ring]
    if unicycle:
        robots.update(kinematics="unicycle", max_turn_rate=WMAX)
        # every robot starts facing where it must go: the turn is not what is measured
        goals = robots.get("formation") or [[0.0, 0.0]] * n
        robots["headings"] = [
            round(math.atan2(g[1] - p[1], g[0] - p[0]), 4)
            for p, g in zip(robots["initial"], goals, strict=True)
        ]
    return {
        "name": f"{kind}{n}-{'uni' if unicycle else 'si'}",
        "duration": 60.0,
        "rate": 20.0,
        "robots": robots,
        "target": {"kind": "static", "point": [0.0, 0.0]},
        "workspace": {"min": [-HALF[0], -HALF[1]], "max": [HALF[0], HALF[1]]},
    }


LAYOUTS = [(k, n, u) for k in ("swap", "cross", "antipode", "close") for n in (16, 20) for u in (False, True)]


def run(d: dict, settings: list[str]) -> tuple[str, dict]:
    scn = with_settings(from_dict(d, d["name"] + ".toml"), settings)
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    c = sm["contacts"]
    import numpy as np

    d_off = np.asarray(scn.formation, dtype=float)
    err = np.linalg.norm(res.positions[-1] - (res.targets[-1] + d_off), axis=1)
    worst = np.argsort(-err)[:3]
    fmt = lambda v: "—" if v is None else f"{v:.2f}"  # noqa: E731
    line = (
        f"{scn.name:<16} {'W' if scn.warnings else ' '}"
        f" contacts {c['robot_obstacle']}/{c['robot_robot']}/{c['wall']}"
        f" settles {fmt(sm['settling_time_s']):>6} bound {fmt(sm['settle_bound_s']):>6}"
        f" ratio {fmt(sm['settle_ratio']):>5} final {sm['tracking_error']['final']:.3g}"
        f" off-slot {' '.join(f'{i}:{err[i]:.2f}' for i in worst)}"
    )
    return line, sm


def main(argv: list[str]) -> int:
    settings, only = [], None
    it = iter(argv)
    for a in it:
        if a == "--set":
            settings.append(next(it))
        elif a == "--only":
            only = next(it)
    rows = []
    for kind, n, uni in LAYOUTS:
        d = layout(kind, n, uni)
        if only is not None and only not in d["name"]:
            continue
        line, sm = run(d, settings)
        rows.append(sm)
        print(line, flush=True)
    never = sum(s["settling_time_s"] is None for s in rows)
    contacts = sum(sum(s["contacts"].values()) for s in rows)
    print(f"runs {len(rows)}; never settled: {never}; contacts (robot-ticks, every kind): {contacts}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
