"""How much a unicycle swarm shakes once it has arrived (not a test: prints numbers).
docs/model.md §9 ("At the slot").

    python scripts/unicycle_chatter.py [NAME_OR_SEED ...] [--set KEY=VALUE ...] [--no-deadbeat]

A name is a built-in scenario (default unicycle-ring5), an integer a stress layout
(scripts/robotarium_stress.py's arenaSEED). For each run, simulate, then over the ticks after
the swarm's settling time (the whole run when it never settles) per robot: the turning
sum |omega| dt (rad), the number of sign flips of v between two commands of |v| >= 1 mm/s
(smaller ones are rounding, not motion), and the rms of v and omega. One line
per robot, then the swarm's totals. ``--no-deadbeat``: without the cap of the finite-time term
at 3/4 of a Newton step (core/controller.py DEADBEAT), to compare.
"""

from __future__ import annotations

import sys

import numpy as np

from fincoop_net.bench.stress_set import layout
from fincoop_net.core import controller
from fincoop_net.scenario import from_dict, load, with_settings
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

FLIP_V = 1e-3  # m/s: a sign flip of v counts between commands at least this fast


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if len(x) else 0.0


def chatter(scn) -> None:
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    ts = sm["settling_time_s"]
    k0 = 0 if ts is None else int(round(ts * scn.rate))
    cmd = res.velocities[k0:-1]  # (v, omega) applied from each tick on
    v, w = cmd[:, :, 0], cmd[:, :, 1]
    turn = np.abs(w).sum(axis=0) * scn.dt
    sv = np.where(np.abs(v) >= FLIP_V, np.sign(v), 0.0)
    flips = ((sv[1:] * sv[:-1]) < 0).sum(axis=0)
    span = (len(cmd)) * scn.dt
    settled = "never settles" if ts is None else f"settles {ts:.2f} s"
    print(f"{scn.name}: n {scn.n}, {settled}; after it, {span:.1f} s:")
    for i in range(scn.n):
        print(
            f"  robot {i:>2}: turning {turn[i]:7.3f} rad  v flips {flips[i]:>4}"
            f"  rms v {rms(v[:, i]):.4f} m/s  rms w {rms(w[:, i]):.4f} rad/s"
        )
    print(
        f"  swarm: turning {turn.sum():.3f} rad (robot mean {turn.mean():.3f}, worst {turn.max():.3f}),"
        f" v flips {int(flips.sum())} (worst {int(flips.max())}); final tracking"
        f" {sm['tracking_error']['final']:.3g}"
    )


def main(argv: list[str]) -> int:
    settings: list[str] = []
    names: list[str] = []
    it = iter(argv)
    for a in it:
        if a == "--set":
            settings.append(next(it))
        elif a == "--no-deadbeat":
            controller.DEADBEAT = False
        else:
            names.append(a)
    for name in names or ["unicycle-ring5"]:
        scn = from_dict(layout(int(name)), f"arena{name}.toml") if name.isdigit() else load(name)
        scn = with_settings(scn, settings)
        if scn.kinematics != "unicycle":
            print(f"{scn.name}: not unicycles, skipped")
            continue
        chatter(scn)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
