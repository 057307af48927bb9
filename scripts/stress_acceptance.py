"""Issue 24's acceptance table: every built-in and every stress layout in ``fincoop simulate``
and in ``fincoop run`` realtime, without delay and with a delay on every robot's link; then
one table built from the run directories alone (so it can be redone, or extended, later).
Not a test: it prints numbers. docs/plant.md, "The stress set".

    python scripts/stress_acceptance.py run ROOT [--layouts builtins,0-39] [--modes simulate,rt0,rt100]
    python scripts/stress_acceptance.py table ROOT [ROOT2 ...] [--markdown FILE]

``run``: layout L in mode M goes to ROOT/L/M/ (``simulate``: ``fincoop simulate``; ``rt0``:
``fincoop run`` realtime; ``rtD``: the same with ``--fault delay=Dms``; ``modelD``: the
deterministic model of that delayed loop, ``sim.DelayedSwarm`` with the command lead ``fincoop
run`` plans, as ``scripts/delay_model_table.py`` runs it: cheap, and the same on any host). Stress layouts are
``scripts/robotarium_stress.py``'s seeds, written to ROOT/layouts/arenaS.toml first. Beside
each run, ROOT/L/M/judge-run.json records the command, its return code, its wall time and
the commit of the code that ran (``--commit``, else ``git rev-parse HEAD`` of the package's
checkout). A realtime run is valid only when its missed robot-ticks (summary.json's
``missed_ticks``) are at most ``--max-missed`` (1 %) of its robot-ticks; an invalid one is
kept as ROOT/L/M.invalid-K/ and run again, up to ``--retries`` times. A mode whose valid run
is there already is skipped (``--again`` runs it anyway). Runs are sequential: start several
``run`` commands on disjoint ``--layouts`` to use more cores. ``--wrap CMD`` puts CMD before
every run's command (e.g. a lock that runs it alone on a shared machine: the realtime runs'
missed ticks depend on what else runs).

``table``: for every layout and mode, contacts obstacle/robot/wall (robot-ticks, as the world
or the in-process plant judged them), the settling time or ``never``, the settle ratio, the
missed robot-ticks and the commit; then per mode the distribution of settle ratios, the
never-settled count, the contacts and whether the acceptance bars hold (0 contacts, all
settle, median ratio <= 1.5, worst <= 2.5). With several ROOTs the later ones win per layout
and mode (re-measured runs beside a first batch).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import fincoop_net
from fincoop_net.bench.stress_set import layout
from fincoop_net.scenario import builtin_names, to_toml
from fincoop_net.summary import read_summary

META = "judge-run.json"
MEDIAN_BAR, WORST_BAR = 1.5, 2.5  # issue 24's acceptance bars on the settle ratio


def parse_layouts(spec: str) -> list[str]:
    """``builtins,0-39,41`` -> built-in names then arenaS names, in that order."""
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        if part == "builtins":
            out += builtin_names()
        elif part in builtin_names():
            out.append(part)
        elif "-" in part:
            a, b = part.split("-", 1)
            out += [f"arena{s}" for s in range(int(a), int(b) + 1)]
        else:
            out.append(f"arena{int(part.removeprefix('arena'))}")
    return out


def parse_mode(mode: str) -> float | None:
    """``simulate`` -> None; ``rtD`` or ``modelD`` -> the link delay D in ms (``rt0``: none)."""
    if mode == "simulate":
        return None
    for head in ("rt", "model"):
        if mode.startswith(head) and mode[len(head) :].isdigit():
            return float(mode[len(head) :])
    raise SystemExit(f"--modes: {mode!r} is not simulate, rtD or modelD (D the link delay in ms, e.g. rt100)")


def run_model(src: str, out: Path, delay_ms: float) -> None:
    """``modelD``: the delayed loop in one process (sim.DelayedSwarm), its summary.json in ``out``."""
    from fincoop_net.net.launcher import command_lead_ticks
    from fincoop_net.scenario import load, with_settings
    from fincoop_net.sim import DelayedSwarm, simulate
    from fincoop_net.summary import summarize, write_summary

    base = load(src)
    lead = command_lead_ticks(delay_ms / 1e3, base.rate)
    scn = with_settings(base, [f"world.command_lead_ticks={lead}"])
    swarm = DelayedSwarm(scn, round(delay_ms / 1e3 * scn.rate), lead, pose_delay=0)
    res = simulate(scn, swarm=swarm)
    s = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    s |= {"completed": True, "model_delay_ms": delay_ms, "command_lead_ticks": lead}
    s["world"] = {"stopped": swarm.stopped, "mispredicted": swarm.mispredicted}
    out.mkdir(parents=True, exist_ok=True)
    write_summary(out, s)


def source(name: str, root: Path) -> str:
    """What ``fincoop simulate/run`` is given for layout ``name``: a built-in's name or a file."""
    if not name.startswith("arena"):
        return name
    path = root / "layouts" / f"{name}.toml"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(to_toml(layout(int(name[len("arena") :]))))
    return str(path)


def package_commit() -> str:
    pkg = Path(fincoop_net.__file__).resolve().parent
    p = subprocess.run(["git", "-C", str(pkg), "rev-parse", "HEAD"], capture_output=True, text=True)
    return p.stdout.strip() if p.returncode == 0 else "unknown"


def missed_fraction(s: dict) -> float | None:
    """Missed robot-ticks over all robot-ticks of a realtime run (None for simulate)."""
    if s.get("mode") == "simulate" or "missed_ticks" not in s:
        return None
    total = max(1, int(s.get("robots") or 1) * int(s.get("planned_ticks") or s.get("ticks") or 1))
    return int(s["missed_ticks"]) / total


def valid(out: Path, max_missed: float) -> bool:
    s = read_summary(out)
    if s is None or not s.get("completed"):
        return False
    m = missed_fraction(s)
    return m is None or m <= max_missed


def run_one(name: str, mode: str, root: Path, commit: str, wrap: list[str]) -> Path:
    out = root / name / mode
    delay = parse_mode(mode)
    if mode.startswith("model"):
        cmd = [sys.executable, __file__, "model", source(name, root), str(out), f"{delay:g}"]
    else:
        what = "simulate" if delay is None else "run"
        cmd = [sys.executable, "-m", "fincoop_net", what, source(name, root)]
        cmd += ["--out", str(out), "--no-plot"] + ([] if delay is None else ["--no-progress"])
        if delay:
            cmd += ["--fault", f"delay={delay:g}ms"]
    t0 = time.time()
    p = subprocess.run(wrap + cmd, capture_output=True, text=True)
    meta = {
        "command": " ".join(cmd[1:]),
        "rc": p.returncode,
        "wall_s": round(time.time() - t0, 2),
        "started_unix": t0,
        "commit": commit,
        "stderr_tail": p.stderr.strip().splitlines()[-3:],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / META).write_text(json.dumps(meta, indent=1) + "\n")
    return out


def cmd_run(args: argparse.Namespace) -> int:
    root = Path(args.root)
    commit = args.commit or package_commit()
    for name in parse_layouts(args.layouts):
        for mode in args.modes.split(","):
            out = root / name / mode
            if out.exists() and valid(out, args.max_missed) and not args.again:
                continue
            for attempt in range(args.retries + 1):
                if out.exists():  # keep what an invalid run said, out of the table's way
                    k = 1
                    while (root / name / f"{mode}.invalid-{k}").exists():
                        k += 1
                    out.rename(root / name / f"{mode}.invalid-{k}")
                run_one(name, mode, root, commit, shlex.split(args.wrap))
                s = read_summary(out) or {}
                m = missed_fraction(s)
                ok = valid(out, args.max_missed)
                print(
                    f"{name} {mode} try {attempt + 1}: {'valid' if ok else 'INVALID'}"
                    f" missed {'-' if m is None else f'{100 * m:.2f} %'} {line_cells(s, out)}",
                    flush=True,
                )
                if ok:
                    break
    return 0


def _f(v: float | None, fmt: str = "{:.2f}") -> str:
    return "—" if v is None else fmt.format(v)


def line_cells(s: dict, out: Path) -> str:
    if not s:
        meta = _meta(out)
        return f"no summary (rc {meta.get('rc')}: {' '.join(meta.get('stderr_tail', []))[-120:]})"
    c = s.get("contacts") or {}
    settle = s.get("settling_time_s")
    return (
        f"contacts {c.get('robot_obstacle', '?')}/{c.get('robot_robot', '?')}/{c.get('wall', '?')}"
        f" settles {'never' if settle is None else f'{settle:.2f}'} ratio {_f(s.get('settle_ratio'))}"
    )


def _meta(out: Path) -> dict:
    try:
        return json.loads((out / META).read_text())
    except (OSError, ValueError):
        return {}


def collect(roots: list[Path]) -> tuple[list[str], list[str], dict[tuple[str, str], Path]]:
    """The layouts and modes found under ``roots`` and each pair's run directory (later roots win)."""
    found: dict[tuple[str, str], Path] = {}
    for root in roots:
        for d in sorted(root.glob("*/*/")):
            if d.parent.name == "layouts" or ".invalid-" in d.name or not (d / META).exists():
                continue
            found[(d.parent.name, d.name)] = d
    order = {n: i for i, n in enumerate(builtin_names())}

    def key(name: str) -> tuple[int, int, str]:
        if name.startswith("arena") and name[5:].isdigit():
            return (1, int(name[5:]), "")
        return (0, order.get(name, 10**6), name)

    names = sorted({n for n, _ in found}, key=key)

    def mode_key(m: str) -> tuple[int, float]:
        return (0, 0.0) if m == "simulate" else (1 if m.startswith("rt") else 2, parse_mode(m) or 0.0)

    modes = sorted({m for _, m in found}, key=mode_key)
    return names, modes, found


def cell(out: Path | None, max_missed: float) -> tuple[str, dict | None]:
    if out is None:
        return "not run", None
    s = read_summary(out)
    if s is None:
        return f"no summary (rc {_meta(out).get('rc')})", None
    c = s.get("contacts") or {}
    settle = s.get("settling_time_s")
    m = missed_fraction(s)
    text = (
        f"{c.get('robot_obstacle', '?')}/{c.get('robot_robot', '?')}/{c.get('wall', '?')}"
        f" · {'never' if settle is None else f'{settle:.2f} s'} · {_f(s.get('settle_ratio'))}"
    )
    if m is not None:
        stopped = int((s.get("world") or {}).get("stopped", 0))
        text += f" · {100 * m:.2f} % / {stopped}" + ("" if m <= max_missed else " INVALID")
    elif "model_delay_ms" in s:  # the model's own stopped robot-ticks (a late or mispredicted command)
        text += f" · stopped {int((s.get('world') or {}).get('stopped', 0))}"
    return text, s


def distribution(rows: list[dict]) -> list[str]:
    settled = [s for s in rows if s.get("settling_time_s") is not None]
    ratios = np.array([s["settle_ratio"] for s in settled if s.get("settle_ratio") is not None])
    kinds = ("robot_obstacle", "robot_robot", "wall")
    contacts = {k: sum(int((s.get("contacts") or {}).get(k, 0)) for s in rows) for k in kinds}
    touched = sum(any((s.get("contacts") or {}).get(k, 0) for k in kinds) for s in rows)
    out = [
        f"runs {len(rows)}; never settled {len(rows) - len(settled)}; contacts obstacle/robot/wall "
        f"{contacts['robot_obstacle']}/{contacts['robot_robot']}/{contacts['wall']}"
        f" robot-ticks in {touched} runs"
    ]
    if len(ratios):
        q = np.percentile(ratios, [0, 25, 50, 75, 90, 100])
        names = ("min", "p25", "median", "p75", "p90", "worst")
        out.append(
            f"settle ratio of the {len(ratios)} settled with a bound: "
            + " ".join(f"{a} {b:.2f}" for a, b in zip(names, q, strict=True))
        )
        bars = {
            "0 contacts": touched == 0,
            "all settle": len(settled) == len(rows),
            f"median <= {MEDIAN_BAR}": bool(q[2] <= MEDIAN_BAR),
            f"worst <= {WORST_BAR}": bool(q[5] <= WORST_BAR),
        }
        out.append("bars: " + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in bars.items()))
    return out


def cmd_table(args: argparse.Namespace) -> int:
    names, modes, found = collect([Path(r) for r in args.roots])
    lines = [
        "Cells: contacts obstacle/robot/wall (robot-ticks) · settling time or never · settle ratio"
        " · realtime: missed robot-ticks (INVALID above the limit) / robot-ticks the world stopped"
        " a body for want of a command in time (a host stall)",
        "",
        "| layout | " + " | ".join(modes) + " |",
        "|---" * (len(modes) + 1) + "|",
    ]
    per_mode: dict[str, dict[str, list[dict]]] = {m: {"built-in": [], "stress": []} for m in modes}
    commits: dict[str, set[str]] = {m: set() for m in modes}
    invalid: dict[str, int] = {m: 0 for m in modes}
    failed: dict[str, int] = {m: 0 for m in modes}  # no summary: the run did not start or died
    for name in names:
        texts = []
        for m in modes:
            out = found.get((name, m))
            text, s = cell(out, args.max_missed)
            texts.append(text)
            if out is not None:
                commits[m].add(str(_meta(out).get("commit", "unknown"))[:7])
            if s is None:
                failed[m] += out is not None
                continue
            mf = missed_fraction(s)
            if mf is not None and mf > args.max_missed:
                invalid[m] += 1
                continue
            per_mode[m]["stress" if name.startswith("arena") else "built-in"].append(s)
        lines.append(f"| {name} | " + " | ".join(texts) + " |")
    lines.append("")
    for m in modes:
        lines.append(
            f"**{m}** (commit {', '.join(sorted(commits[m]))}; left out: {invalid[m]} invalid,"
            f" {failed[m]} without a summary)"
        )
        for group, rows in per_mode[m].items():
            if rows:
                lines += [f"- {group}: " + "; ".join(distribution(rows))]
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text + "\n")
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run", help="run the layouts into ROOT")
    r.add_argument("root")
    r.add_argument("--layouts", default="builtins,0-39", help="builtins, names, seeds and seed ranges")
    r.add_argument("--modes", default="simulate,rt0,rt100", help="simulate, rt0, rtD (delay D ms)")
    r.add_argument("--retries", type=int, default=2, help="reruns of an invalid realtime run")
    r.add_argument("--again", action="store_true", help="run even where a valid run is there")
    r.add_argument("--wrap", default="", help="a command put before every run's command")
    r.add_argument("--commit", default="", help="the commit to record (default: git of the package)")
    t = sub.add_parser("table", help="the table of the runs under ROOT ...")
    t.add_argument("roots", nargs="+")
    t.add_argument("--markdown", default="", help="also write the table to this file")
    for p in (r, t):
        p.add_argument("--max-missed", type=float, default=0.01, help="fraction of robot-ticks")
    mo = sub.add_parser("model", help="one modelD run (what run does for that mode)")
    mo.add_argument("source")
    mo.add_argument("out")
    mo.add_argument("delay_ms", type=float)
    args = ap.parse_args(argv)
    if args.what == "model":
        run_model(args.source, Path(args.out), args.delay_ms)
        return 0
    return cmd_run(args) if args.what == "run" else cmd_table(args)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
