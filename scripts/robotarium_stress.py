"""A Robotarium-scale stress set: how close to the settle bound swarms arrive (not a test:
prints numbers). docs/model.md §6 ("Settle bound"), "Arriving" in §8.

    python scripts/robotarium_stress.py FIRST LAST [--set KEY=VALUE ...] [--write DIR]
    python scripts/robotarium_stress.py --builtins [--set KEY=VALUE ...]
    python scripts/robotarium_stress.py FIRST LAST --plant irsim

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
the automatic formations assigned by bottleneck instead of least squares. ``--plant irsim``:
every layout also with IR-SIM moving the bodies (``[world] engine = "irsim"``, docs/plant.md)
as an independent judge: the line gives IR-SIM's run (its own collision count beside our
contacts) and the built-in world's settling time with the difference, then whether the two
agree within 10 % (settling time, never-settled, contacts).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fincoop_net.bench.stress_set import layout
from fincoop_net.core import formation
from fincoop_net.scenario import ScenarioError, builtin_names, from_dict, load, to_toml, with_settings
from fincoop_net.sim import Swarm, simulate
from fincoop_net.summary import summarize

AGREE = 0.10  # IR-SIM and the built-in world agree when settling times are within 10 %


def run_sim(scn) -> dict:
    """The summary of ``fincoop simulate`` on ``scn``, with the plant's own collision count and
    the steps its guard refused as a contact (``stopped``: robot-ticks the body stood)."""
    swarm = Swarm(scn)
    res = simulate(scn, swarm=swarm)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    sm["engine_collisions"] = res.plant_collisions
    sm["stopped"] = sum(c.get("contact", 0) for c in swarm.plant.guard.counts.refused.values())
    return sm


def agree(a: dict, b: dict) -> bool:
    """Do two runs of one layout give the same figures: settling within AGREE (or both never),
    contact counts within AGREE of each other (so 0 against 0)."""
    ta, tb = a["settling_time_s"], b["settling_time_s"]
    if (ta is None) != (tb is None) or (ta is not None and abs(ta - tb) > AGREE * tb):
        return False
    ca, cb = sum(a["contacts"].values()), sum(b["contacts"].values())
    return abs(ca - cb) <= AGREE * max(ca, cb)


def run_line(scn, plant: str = "builtin") -> tuple[str, dict]:
    sm = run_sim(with_settings(scn, ["world.engine=irsim"]) if plant == "irsim" else scn)
    c = sm["contacts"]
    kin = "uni" if scn.kinematics == "unicycle" else "si"
    kind = type(scn.target).__name__.lower()
    fmt = lambda v, f="{:.2f}": "—" if v is None else f.format(v)  # noqa: E731
    line = (
        f"{scn.name:<18} n {scn.n:>2} obs {len(scn.obstacles)} {kin:<3} {kind:<10}"
        f" {'W' if scn.warnings else ' '} contacts {c['robot_obstacle']}/{c['robot_robot']}/{c['wall']}"
        f" stopped {sm['stopped']:>3}"
        f" settles {fmt(sm['settling_time_s']):>6} bound {fmt(sm['settle_bound_s']):>6}"
        f" ratio {fmt(sm['settle_ratio']):>5} final {sm['tracking_error']['final']:.3g}"
    )
    if plant == "irsim":  # the same layout in the built-in world, beside
        ref = run_sim(scn)
        sm["builtin"] = ref
        t, tb = sm["settling_time_s"], ref["settling_time_s"]
        diff = "" if t is None or tb is None else f" ({100 * (t - tb) / tb:+.1f} %)"
        rc = ref["contacts"]
        line += (
            f" | irsim collisions {sm['engine_collisions']} | builtin contacts"
            f" {rc['robot_obstacle']}/{rc['robot_robot']}/{rc['wall']} settles {fmt(tb)}{diff}"
            f" {'agree' if agree(sm, ref) else 'DIFFER'}"
        )
    return line, sm


def report(rows: list[dict], refused: int) -> None:
    settled = [s for s in rows if s["settling_time_s"] is not None]
    ratios = np.array([s["settle_ratio"] for s in settled if s["settle_ratio"] is not None])
    contacts = sum(sum(s["contacts"].values()) for s in rows)
    warned = sum(bool(s["warnings"]) for s in rows)
    print(f"runs {len(rows)} (refused by the loader: {refused}, loaded with a warning: {warned})")
    print(f"never settled: {len(rows) - len(settled)}; contacts (robot-ticks, every kind): {contacts}")
    stopped = sum(s["stopped"] for s in rows)
    print(f"steps the plant refused as a contact (robot-ticks, the body stopped): {stopped}")
    if len(ratios):
        q = np.percentile(ratios, [0, 25, 50, 75, 90, 100])
        names = ("min", "p25", "median", "p75", "p90", "worst")
        print(
            "settle ratio of the settled: " + " ".join(f"{a} {b:.2f}" for a, b in zip(names, q, strict=True))
        )
    pairs = [(s, s["builtin"]) for s in rows if "builtin" in s]
    if pairs:
        both = [(s["settling_time_s"], b["settling_time_s"]) for s, b in pairs]
        diffs = [abs(t - tb) / tb for t, tb in both if t is not None and tb is not None]
        print(
            f"IR-SIM against the built-in world: {sum(agree(s, b) for s, b in pairs)} of {len(pairs)} agree"
            f" within {AGREE:.0%}; settling time |difference| median {np.median(diffs) if diffs else 0:.1%}"
            f" worst {max(diffs, default=0):.1%} over the {len(diffs)} settled in both;"
            f" settled in one only: {sum((t is None) != (tb is None) for t, tb in both)};"
            f" IR-SIM's own collisions: {sum(s['engine_collisions'] for s, _ in pairs)}"
        )


def main(argv: list[str]) -> int:
    settings: list[str] = []
    write: Path | None = None
    rest: list[str] = []
    plant = "builtin"
    it = iter(argv)
    for a in it:
        if a == "--set":
            settings.append(next(it))
        elif a == "--write":
            write = Path(next(it))
        elif a == "--assign":  # the automatic formation's assignment (core/formation.py)
            formation.ASSIGNMENT = next(it)
        elif a == "--plant":
            plant = next(it)
            if plant not in ("builtin", "irsim"):
                print(f"--plant: builtin or irsim, got {plant!r}", file=sys.stderr)
                return 2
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
        line, sm = run_line(scn, plant)
        rows.append(sm)
        print(line, flush=True)
    report(rows, refused)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
