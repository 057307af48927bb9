"""Random scenarios (``stress`` of fincoop_net/scenario/generate.py) through ``simulate``
(not a test: prints numbers).

    python scripts/stress_scenarios.py 0 120        # seeds [0, 120)

Every target kind, ring / path / complete / edges graphs, 2-12 robots, 0-8 obstacles,
radius 0.05-0.15, 20/50/100 Hz, a third with a formation circle, a third with a speed
limit, some with the paper's sign consensus; 40 s runs. Target paths are not kept clear of
the obstacles, so some scenarios load with a warning (a spot out of reach for a while).
Prints one line per seed, then the tally by (clean | warned) x (sat | sign).
"""

from __future__ import annotations

import sys
from collections import Counter

from fincoop_net.scenario import ScenarioError, from_dict
from fincoop_net.scenario.generate import stress
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize


def main(lo: int, hi: int) -> None:
    tally: Counter = Counter()
    for seed in range(lo, hi):
        d = stress(seed)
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
