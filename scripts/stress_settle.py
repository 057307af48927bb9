"""Settling on random scenarios like the hidden ones (not a test: prints numbers).

    python scripts/stress_settle.py sat     # or: sign

60 seeds x (5 robots, 4 obstacles) and (8 robots, 8 obstacles), 40 s runs at 20/50/100 Hz,
ring / complete / path graphs, static / line / circle targets, from the
property tests' generator (``sampled`` of fincoop_net/scenario/generate.py).
"""

import sys

import numpy as np

from fincoop_net.scenario import ScenarioError, from_dict
from fincoop_net.scenario.generate import sampled
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

cons = sys.argv[1] if len(sys.argv) > 1 else "sat"
rows = []
fails = []
for seed in range(60):
    for n, m in [(5, 4), (8, 8)]:
        raw = sampled(seed, [20.0, 50.0, 100.0][seed % 3], n, m, ["static", "line", "circle"][seed % 3])
        if raw is None:
            continue
        raw["duration"] = 40.0
        raw["robots"]["graph"] = ["ring", "complete", "path"][seed % 3]
        raw["algorithm"] = {"consensus": cons}
        try:
            s = from_dict(raw, "r")
        except ScenarioError:
            continue
        r = simulate(s)
        sm = summarize(s, r.times, r.positions, r.targets, "simulate")
        rows.append(sm["settling_time_s"])
        if sm["settling_time_s"] is None or sm["collisions"]:
            fails.append(
                (
                    seed,
                    n,
                    m,
                    raw["rate"],
                    raw["robots"]["graph"],
                    raw["target"]["kind"],
                    sm["collisions"],
                    round(sm["tracking_error"]["final"], 4),
                    round(sm["consensus_error"]["final"], 4),
                )
            )
st = [x for x in rows if x is not None]
print(cons, "ran", len(rows), "settled", len(st), "median", np.median(st), "max", max(st))
for f in fails:
    print(" FAIL", f)
