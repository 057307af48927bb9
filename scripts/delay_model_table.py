"""Every built-in over robot links of a constant delay (what robots send; the poses are not
delayed, as `fincoop run --fault` shapes them), in the deterministic model of the realtime
runtime (sim.DelayedSwarm: commands planned a lead ahead, applied at their tick where they
were planned for) beside the closed loop without delay (fincoop simulate).

    python scripts/delay_model_table.py --delay 0.1
    python scripts/delay_model_table.py --delay 0.1 --names paper-ring5,stress-rotate6

Prints a markdown table: settling time, final tracking error, contacts and min_separation
of both, and the plant's stopped / mispredicted robot-ticks of the delayed run.
"""

from __future__ import annotations

import argparse

from fincoop_net.net.launcher import command_lead_ticks
from fincoop_net.scenario import builtin_names, load, with_settings
from fincoop_net.sim import DelayedSwarm, simulate
from fincoop_net.summary import summarize


def row(name: str, delay_s: float) -> list[str]:
    base = load(name)
    out = [name]
    for delayed in (False, True):
        if delayed:
            lead = command_lead_ticks(delay_s, base.rate)
            scn = with_settings(base, [f"world.command_lead_ticks={lead}"])
            swarm = DelayedSwarm(scn, round(delay_s * scn.rate), lead, pose_delay=0)
            res = simulate(scn, swarm=swarm)
        else:
            scn, swarm = base, None
            res = simulate(scn)
        s = summarize(scn, res.times, res.positions, res.targets, "simulate", headings=res.headings)
        settle = s["settling_time_s"]
        contacts = sum(s["contacts"].values())
        sep = s["min_separation"]
        out += [
            "never" if settle is None else f"{settle:.2f}",
            f"{s['tracking_error']['final']:.4f}",
            str(contacts),
            "–" if sep is None else f"{sep:.3f}",
        ]
        if swarm is not None:
            out += [f"{lead}", f"{swarm.stopped} / {swarm.mispredicted}"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--delay", type=float, default=0.1, help="s each way on every robot's link")
    ap.add_argument("--names", default="", help="comma-separated scenarios (default: every built-in)")
    args = ap.parse_args()
    names = [n for n in args.names.split(",") if n] or list(builtin_names())
    ms = f"{args.delay * 1e3:g} ms"
    print(
        f"| scenario | settles (s), no delay | tracking final | contacts | min_separation "
        f"| settles (s), {ms} | tracking final | contacts | min_separation | lead (ticks) "
        f"| stopped / mispredicted |"
    )
    print("|---" * 11 + "|")
    for name in names:
        print("| " + " | ".join(row(name, args.delay)) + " |", flush=True)


if __name__ == "__main__":
    main()
