#!/usr/bin/env python3
"""Tracking and consensus error against network delay, paper-exact law vs delay-robust law,
in real ``fincoop run`` realtime runs with the delay injected on the real Zenoh links
(docs/faults.md, "Delay table").

    python deploy/delay_table.py --out /tmp/delay-table            # the table in docs/faults.md
    python deploy/delay_table.py --delays 0,100 --laws robust --duration 20

For each law and delay D it runs ``fincoop run SCENARIO --mode realtime --fault delay=Dms``
(every robot's link: what a robot sends reaches everyone D later; ticks are not delayed),
then reads the run log and reports, over the window t >= --from (the swarm has settled by
then without delay), the mean and max tracking error ||mean_i z_i - U|| and consensus error
max_i ||z_i - mean z|| (docs/model.md §6), and the run's collisions and missed ticks. ``law=paper``
is the scenario with ``[algorithm] law = "paper"``. Runs are sequential: a realtime
measurement must not share the CPU with another run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fincoop_net.core import metrics
from fincoop_net.runlog import read_log
from fincoop_net.scenario import builtin_names, load
from fincoop_net.summary import read_summary

# name -> [algorithm] keys; "paper-sign" is the paper's law taken literally (sign term, no
# boundary layer), "paper" keeps the default sat layer whose width follows the delay
LAWS = {
    "paper": {"law": "paper"},
    "robust": {"law": "robust"},
    "paper-sign": {"law": "paper", "consensus": "sign"},
}


def scenario_with_law(scenario: str, law: str, where: Path) -> Path:
    """A copy of ``scenario``'s TOML with the ``[algorithm]`` keys of LAWS[law] (its name is
    kept, so the swarm and the run directories read as the scenario's)."""
    if scenario in builtin_names():
        from importlib import resources

        text = resources.files("fincoop_net").joinpath("scenarios", f"{scenario}.toml").read_text()
    else:
        text = Path(scenario).read_text()
    keys = "".join(f'{k} = "{v}"\n' for k, v in LAWS[law].items())
    if "[algorithm]" in text:
        text = text.replace("[algorithm]\n", "[algorithm]\n" + keys, 1)
    else:
        text += "\n[algorithm]\n" + keys
    out = where / f"{Path(scenario).stem}-{law}.toml"
    out.write_text(text)
    params = load(str(out)).params
    if any(getattr(params, k) != v for k, v in LAWS[law].items()):
        raise ValueError(f"{scenario}: could not set {LAWS[law]} (does it set them itself?)")
    return out


def errors_after(run_dir: Path, scn, t_from: float) -> dict:
    """Mean/max tracking and consensus error over t >= t_from, from the run log alone."""
    lg = read_log(run_dir / "run.fclog")
    ticks = [r for r in lg.records if r.get("kind") == "tick" and r["t"] >= t_from]
    pos = np.array([r["pos"] for r in ticks], dtype=float)
    tgt = np.array([r["target"] for r in ticks], dtype=float)
    off = np.array(scn.formation, dtype=float).reshape(scn.n, 2)
    e_t = metrics.tracking_error(pos, off, tgt)
    e_c = metrics.consensus_error(pos, off)
    return {
        "track_mean": float(e_t.mean()),
        "track_max": float(e_t.max()),
        "cons_mean": float(e_c.mean()),
        "cons_max": float(e_c.max()),
        "records": len(ticks),
    }


def one_run(scenario_file: Path, delay_ms: float, duration: float, out: Path, t_from: float) -> dict:
    argv = [sys.executable, "-m", "fincoop_net", "run", str(scenario_file), "--mode", "realtime"]
    argv += ["--duration", repr(duration), "--out", str(out), "--no-plot", "--no-progress"]
    if delay_ms > 0:
        argv += ["--fault", f"delay={delay_ms:g}ms"]
    t0 = time.monotonic()
    r = subprocess.run(argv, capture_output=True, text=True, timeout=duration * 3 + 120)
    row = {"delay_ms": delay_ms, "exit": r.returncode, "wall_s": round(time.monotonic() - t0, 1)}
    if r.returncode != 0:
        row["error"] = (r.stderr.strip().splitlines() or ["?"])[-1]
        return row
    s = read_summary(out) or {}
    # the run's own resolved scenario: --fault delay sets the command lead, which spreads an
    # automatic formation (its offsets are the ones to measure against)
    row |= errors_after(out, load(str(out / "scenario.toml")), t_from)
    row |= {
        "collisions": s["collisions"],
        "min_separation": s.get("min_separation"),
        "robot_contacts": (s.get("contacts") or {}).get("robot_robot"),
        "missed_ticks": s.get("missed_ticks"),
        "latency_p50_ms": (s.get("latency_ms") or {}).get("p50"),
        "settling_time_s": s.get("settling_time_s"),
    }
    return row


def _sep(x) -> str:
    return "-" if x is None else f"{x:.3f}"


def markdown(rows: dict[str, list[dict]], scenario: str, duration: float, t_from: float) -> str:
    lines = [
        f"{scenario}, realtime, {duration:g} s runs, errors over t >= {t_from:g} s "
        "(mean / max); `delay` on every robot's link",
        "",
        "| delay | law | tracking error mean / max | consensus error mean / max | collisions "
        "| robot contacts | min_separation | missed ticks | latency p50 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    delays = sorted({r["delay_ms"] for rs in rows.values() for r in rs})
    for d in delays:
        for law, rs in rows.items():
            r = next((x for x in rs if x["delay_ms"] == d), None)
            if r is None:
                continue
            if "track_mean" not in r:
                lines.append(f"| {d:g} ms | {law} | failed: {r.get('error', '?')} | | | | | | |")
                continue
            lat = r["latency_p50_ms"]
            lines.append(
                f"| {d:g} ms | {law} | {r['track_mean']:.4f} / {r['track_max']:.4f} "
                f"| {r['cons_mean']:.4f} / {r['cons_max']:.4f} | {r['collisions']} "
                f"| {r.get('robot_contacts')} | {_sep(r.get('min_separation'))} "
                f"| {r['missed_ticks']} | {'-' if lat is None else f'{lat:.1f} ms'} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-ring5")
    ap.add_argument("--delays", default="0,20,50,100,200,500", help="ms, comma-separated")
    ap.add_argument("--laws", default="paper,robust", help=f"comma-separated, of {', '.join(LAWS)}")
    ap.add_argument("--duration", type=float, default=25.0, help="seconds per run")
    ap.add_argument("--from", dest="t_from", type=float, default=10.0, help="error window start (s)")
    ap.add_argument("--out", default=None, help="directory for the runs and table.{md,json}")
    a = ap.parse_args(argv)
    try:
        delays = [float(x) for x in a.delays.split(",") if x.strip()]
        laws = [x.strip() for x in a.laws.split(",") if x.strip()]
        bad = [x for x in laws if x not in LAWS]
        if bad or not delays or any(d < 0 for d in delays):
            raise ValueError(f"laws must be among {', '.join(LAWS)}; delays >= 0 ms")
        if not 0 <= a.t_from < a.duration:
            raise ValueError("--from must be inside the run")
        load(a.scenario)
    except ValueError as e:
        print(f"delay_table: error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out or tempfile.mkdtemp(prefix="delay-table-"))
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict]] = {}
    for law in laws:
        scn_file = scenario_with_law(a.scenario, law, out)
        for d in delays:
            row = one_run(scn_file, d, a.duration, out / f"{law}-{d:g}ms", a.t_from)
            rows.setdefault(law, []).append(row)
            print(json.dumps({"law": law, **row}), flush=True)
    (out / "table.json").write_text(json.dumps(rows, indent=2) + "\n")
    table = markdown(rows, a.scenario, a.duration, a.t_from)
    (out / "table.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
