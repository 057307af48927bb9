"""The "Bodies on the built-ins" table of docs/model.md §8, measured with ``fincoop simulate``'s
code path (sim.simulate + summary.summarize) on every built-in scenario:

- as shipped (disk bodies, speed limit; a built-in's own formation or the automatic one),
- with point bodies (``--set robots.body=point``: the paper's robots, d_i = 0 unless given),
- as unicycles (``--set robots.kinematics=unicycle --set robots.max_turn_rate=3.0``).

    python scripts/bodies_table.py [NAME ...]     # default: every built-in

Prints one markdown table; each row is one run of the whole scenario duration.
"""

from __future__ import annotations

import sys

from fincoop_net.scenario import builtin_names, load, with_settings
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

VARIANTS = {
    "as shipped": [],
    "body=point": ["robots.body=point"],
    "unicycle": ["robots.kinematics=unicycle", "robots.max_turn_rate=3.0"],
}


def measure(name: str, settings: list[str]) -> dict:
    scn = with_settings(load(name), settings)
    res = simulate(scn)
    return summarize(
        scn, res.times, res.positions, res.targets, "simulate", headings=res.headings, commands=res.velocities
    )


def _f(v, fmt: str) -> str:
    return "—" if v is None else fmt.format(v)


def row(name: str, variant: str, s: dict) -> str:
    c = s["contacts"]
    contacts = f"{c['robot_obstacle']}/{c['robot_robot']}/{c['wall']}"
    return (
        f"| {name} | {variant} | {s['body']} | {s['kinematics']} | {_f(s['settling_time_s'], '{:.2f}')} | "
        f"{s['tracking_error']['final']:.1e} | {s['min_separation']:.3f} | {s['min_clearance']:.3f} | "
        f"{contacts} | {_f(s.get('peak_speed'), '{:.3f}')} |"
    )


def main(argv: list[str]) -> int:
    names = argv or builtin_names()
    print(
        "| scenario | variant | body | kinematics | settling (s) | final tracking (m) | "
        "min separation (m) | min clearance (m) | contacts o/r/w | peak speed (m/s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        base = load(name)
        for variant, settings in VARIANTS.items():
            if variant == "unicycle" and base.kinematics == "unicycle":
                continue  # already one: "as shipped" is the unicycle row
            if variant == "body=point" and base.body == "point":
                continue
            print(row(name, variant, measure(name, settings)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
