"""Every built-in as real `fincoop run` realtime runs, without delay and with a delay on every
robot's link: settling, contacts and min_separation as the world judged them, and what the
world stopped. Runs are sequential (a realtime run must not share the CPU with another).

    python scripts/realtime_acceptance.py --delay-ms 100 --out /tmp/acceptance
    python scripts/realtime_acceptance.py --names paper-ring5,stress-rotate6 --duration 20

Prints a markdown table and writes it (and the per-run summaries) under --out.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from fincoop_net.scenario import builtin_names
from fincoop_net.summary import read_summary


def run(name: str, delay_ms: float, duration: float | None, out: Path) -> dict:
    cmd = [sys.executable, "-m", "fincoop_net", "run", name, "--out", str(out), "--no-plot"]
    if delay_ms:
        cmd += ["--fault", f"delay={delay_ms:g}ms"]
    if duration:
        cmd += ["--duration", f"{duration:g}"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    s = read_summary(out)
    if s is None:
        return {"rc": p.returncode, "error": p.stderr.strip().splitlines()[-1:] or ["no summary"]}
    s["rc"] = p.returncode
    return s


def cells(s: dict) -> list[str]:
    if "error" in s:
        return [f"rc {s['rc']}: {s['error'][0][:60]}"] + [""] * 5
    settle = s.get("settling_time_s")
    world = s.get("world") or {}
    c = s.get("contacts") or {}
    sep = s.get("min_separation")
    return [
        "never" if settle is None else f"{settle:.2f}",
        f"{c.get('robot_robot', '?')} / {c.get('robot_obstacle', '?')}",
        "–" if sep is None else f"{sep:.3f}",
        f"{world.get('stopped', 0)} / {world.get('mispredicted', 0)}",
        str((s.get("messages") or {}).get("rejected", "?")),
        str(s["rc"]),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--delay-ms", type=float, default=100.0)
    ap.add_argument("--names", default="", help="comma-separated (default: every built-in)")
    ap.add_argument("--duration", type=float, default=None, help="s (default: each scenario's)")
    ap.add_argument("--out", default="/tmp/fincoop-acceptance")
    args = ap.parse_args()
    names = [n for n in args.names.split(",") if n] or builtin_names()
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    head = (
        "settles (s) | contacts robot / obstacle | min_separation | world stopped / mispredicted "
        "| rejected | rc"
    )
    lines = [
        f"| scenario | delay | {head} |",
        "|---" * 8 + "|",
    ]
    print("\n".join(lines), flush=True)
    for name in names:
        for delay in (0.0, args.delay_ms):
            s = run(name, delay, args.duration, root / f"{name}-{delay:g}ms")
            line = f"| {name} | {delay:g} ms | " + " | ".join(cells(s)) + " |"
            print(line, flush=True)
            lines.append(line)
    (root / "table.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
