"""Random scenarios (scripts/random_scenarios.py) through all three paths: ``fincoop simulate``,
``fincoop run --mode lockstep`` and ``fincoop run`` in realtime (not a test: prints numbers).

    python scripts/runtime_sweep.py 41 90 --duration 8
    python scripts/runtime_sweep.py 25 60 --duration 4 --set world.engine=irsim

For each seed: every run's return code, its summary.json against the keys scripts rely on
(scripts/contract.py, docs/summary.md), the contacts the world judged and the engine's own
collisions (IR-SIM's, with ``world.engine=irsim``), the realtime run's missed ticks, and
whether the lockstep run's final positions equal simulate's bit for bit. A last line tallies
the seeds. Exit 1 if any seed failed a check (missed ticks in realtime are reported, not
failed: they are the host's). Runs are sequential, under a new OUT/<time>-<random>/ (a run directory
must be new: a second sweep into the same --out runs afresh, never reads the first's).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fincoop_net.summary import read_summary

HERE = Path(__file__).resolve().parent
MODES = ("simulate", "lockstep", "realtime")


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def command(mode: str, scn: Path, out: Path, duration: float, sets: list[str]) -> list[str]:
    base = [sys.executable, "-m", "fincoop_net"]
    if mode == "simulate":
        cmd = base + ["simulate", str(scn)]
    else:
        cmd = base + ["run", str(scn), "--mode", mode, "--no-progress"]
    cmd += ["--duration", f"{duration:g}", "--no-plot", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def check_seed(
    seed: int, root: Path, duration: float, sets: list[str], scenarios, contract
) -> tuple[str, bool]:
    """One line for the seed, and whether every check held (``scenarios``: random_scenarios.py,
    ``contract``: scripts/contract.py, as modules)."""
    text = scenarios.scenario_text(seed)
    scn = root / f"s{seed}.toml"
    scn.write_text(text)
    ok, parts, finals = True, [], {}
    for mode in MODES:
        out = root / f"s{seed}-{mode}"
        p = subprocess.run(command(mode, scn, out, duration, sets), capture_output=True, text=True)
        s = read_summary(out)
        if s is None:
            tail = (p.stderr.strip().splitlines() or ["no summary"])[-1]
            parts.append(f"{mode} rc {p.returncode}: {tail[:80]}")
            ok = False
            continue
        bad = contract.problems(out)
        contacts = sum(v for v in (s.get("contacts") or {}).values() if type(v) is int)
        engine = (s.get("world") or {}).get("engine_collisions") or 0
        ok &= p.returncode == 0 and not bad and contacts == 0 and engine == 0
        cell = f"{mode} rc {p.returncode} contract {'ok' if not bad else bad[0][:60]} contacts {contacts}"
        cell += f" engine {engine}"
        if mode == "realtime":
            cell += f" missed {s.get('missed_ticks')}"
        parts.append(cell)
        finals[mode] = s.get("final_positions")
    same = finals.get("lockstep") is not None and finals.get("lockstep") == finals.get("simulate")
    ok &= same
    parts.append(f"lockstep == simulate {same}")
    return f"seed {seed}: " + "; ".join(parts), ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("first", type=int)
    ap.add_argument("last", type=int)
    ap.add_argument("--duration", type=float, default=8.0, help="s of each run")
    ap.add_argument("--set", action="append", default=[], help="a scenario key for every run")
    ap.add_argument("--out", default="/tmp/fincoop-sweep")
    args = ap.parse_args(argv)
    scenarios = _load(HERE / "random_scenarios.py", "random_scenarios")
    contract = _load(HERE / "contract.py", "contract")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=time.strftime("%Y%m%dT%H%M%S-"), dir=args.out))
    print(f"runs under {root}", flush=True)
    failed = []
    for seed in range(args.first, args.last + 1):
        line, ok = check_seed(seed, root, args.duration, args.set, scenarios, contract)
        print(line, flush=True)
        if not ok:
            failed.append(seed)
    n = args.last - args.first + 1
    print(f"{n - len(failed)} of {n} seeds passed every check" + (f"; failed: {failed}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
