"""The runtime target as repeated real runs: `fincoop run` of a large realtime swarm, a row per
run with what decides whether it held (not a test: prints numbers; docs/runtime.md,
"Good runs and bad runs").

    python scripts/target_runs.py --runs 8                  # 100 robots at 20 Hz, 5 s runs
    python scripts/target_runs.py --runs 8 --code /tmp/a --code /tmp/b   # A/B, alternating

Each row: missed ticks (robot-ticks not acted on, summary.json's ``missed_ticks``) and late
states as shares of the run's robot-ticks, the robots' CPU per robot-tick (their own
``cpu_s`` from tick 0 on, summed over the robots that reported it, over their number x
ticks), the world's stopped commands, the latency p50 / p99, the world's, monitor's and
clock's CPU per second of run (``processes.json``'s ``cpu_s_sampled`` over the duration),
and, with ``--probe``, the median CPU time of a fixed pure-Python loop timed every 0.5 s
beside the run (it shares the cores: the host's speed and the swarm's cache pressure
together). ``--threads A,B`` adds a line per run: the CPU of every thread of the swarm
between A and B s after the launch, by role and thread (``/proc/<pid>/task/<tid>/schedstat``:
``robot/main`` the robots' Python, ``robot/app-0`` their Zenoh worker, ``launcher/tx-0``
the router's). ``--code DIR`` runs the code of DIR (a checkout or ``git archive`` of one,
imported through PYTHONPATH); given more than once, the trees alternate run by run, so that
the host's slow and fast minutes fall on both. Runs are sequential: a realtime run must not
share the CPU with another.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from fincoop_net.summary import read_summary

PROBE_LOOP = 100_000
PROBE_EVERY_S = 0.5


def target_command(args: argparse.Namespace, out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "fincoop_net", "run", args.scenario, "--robots", str(args.robots)]
    cmd += ["--set", f"rate={args.rate:g}", "--duration", f"{args.duration:g}", "--no-plot"]
    cmd += ["--no-progress", "--out", str(out)]
    for s in args.set or ():
        cmd += ["--set", s]
    return cmd


def probe_ms() -> float:
    """CPU time of one fixed pure-Python loop, in ms."""
    t = time.process_time()
    s = 0
    for i in range(PROBE_LOOP):
        s += i * i % 7
    return (time.process_time() - t) * 1e3


def _descendants(root: int) -> list[int]:
    """``root`` and every live process below it (the forked roles are children of the launcher)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                line = next(x for x in (d / "status").read_text().splitlines() if x.startswith("PPid:"))
            except (OSError, StopIteration):
                continue
            children.setdefault(int(line.split()[1]), []).append(int(d.name))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def _thread_seconds(task: Path, hz: int) -> tuple[str, float]:
    """A thread's name and CPU seconds so far: the scheduler's own count of the time it ran
    (``schedstat``, ns), else utime + stime of ``stat`` (whole clock ticks of 1 / hz s: a
    Zenoh thread of a robot runs ~1 ms a second, so over a few seconds a tick more or less
    is most of it)."""
    stat = (task / "stat").read_text()
    name = stat[stat.index("(") + 1 : stat.rindex(")")]
    try:
        return name, int((task / "schedstat").read_text().split()[0]) / 1e9
    except (OSError, ValueError, IndexError):
        fields = stat[stat.rindex(")") + 2 :].split()
        return name, (int(fields[11]) + int(fields[12])) / hz  # utime, stime


def thread_cpu(root: int) -> dict[tuple[int, int], tuple[str, str, float]]:
    """CPU seconds so far of every thread of ``root``'s process tree, by (pid, tid): (role,
    thread, seconds). The role is the process's name with a robot's id dropped (``robot``),
    ``launcher`` for ``root``; the thread is ``main`` or its own name (Zenoh's workers:
    ``app-0``, ``tx-0``, ...)."""
    hz = os.sysconf("SC_CLK_TCK")
    out = {}
    for pid in _descendants(root):
        try:
            comm = Path(f"/proc/{pid}/comm").read_text().strip()
            tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
            role = "launcher" if pid == root else ("robot" if comm.startswith("robot-") else comm)
            for tid in tids:
                name, secs = _thread_seconds(Path(f"/proc/{pid}/task/{tid}"), hz)
                out[(pid, tid)] = (role, "main" if tid == pid else name, secs)
        except (OSError, ValueError):
            continue  # gone meanwhile
    return out


def thread_split(a: dict, b: dict, seconds: float) -> dict[tuple[str, str], float]:
    """Cores (CPU s per s) by (role, thread) between two ``thread_cpu`` snapshots."""
    split: dict[tuple[str, str], float] = {}
    for key, (role, name, secs) in b.items():
        if key in a:
            split[(role, name)] = split.get((role, name), 0.0) + (secs - a[key][2]) / seconds
    return split


def row(run_dir: Path) -> dict:
    """The figures of one finished run, from its summary.json and processes.json."""
    s = read_summary(run_dir) or {}
    procs = json.loads((run_dir / "processes.json").read_text())
    stats = s.get("robot_stats") or {}
    robot_ticks = s["robots"] * s["ticks"]
    cpu = [v["cpu_s"] for v in stats.values() if v.get("cpu_s") is not None]
    lat = s.get("latency_ms") or {}
    world = s.get("world") or {}
    dur = s["duration_s"]
    return {
        "missed_pct": 100.0 * s["missed_ticks"] / robot_ticks,
        "late_pct": 100.0 * (s.get("late_states", 0) + s.get("lost_states", 0)) / robot_ticks,
        # ticks acted on by the robots that reported their CPU
        "cpu_per_tick_ms": 1e3 * sum(cpu) / (len(cpu) * s["ticks"]) if cpu else None,
        "stopped_pct": 100.0 * world.get("stopped", 0) / robot_ticks,
        "lat_p50_ms": lat.get("p50"),
        "lat_p99_ms": lat.get("p99"),
    } | {
        f"{r}_cores": (procs.get(r) or {}).get("cpu_s_sampled", 0.0) / dur
        for r in ("world", "monitor", "clock")
    }


def label(code: str | None) -> str:
    """A code tree's name in the rows: its directory's, or ``installed``."""
    return Path(code).name if code else "installed"


def code_env(code: str | None) -> dict[str, str]:
    env = dict(os.environ)
    if code:
        env["PYTHONPATH"] = str(Path(code).resolve())
    return env


def imported_from(code: str | None, cwd: Path) -> Path:
    """The package directory a run of ``code`` imports, started as run_once starts it.
    ``python -m`` puts its working directory first on sys.path, ahead of PYTHONPATH: started
    inside a checkout, every tree would import that checkout."""
    probe = "import fincoop_net; print(fincoop_net.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", probe], env=code_env(code), cwd=cwd, capture_output=True, text=True, check=True
    )
    return Path(out.stdout.strip()).resolve().parent


def run_once(args: argparse.Namespace, code: str | None, out: Path) -> dict:
    err_path = out.with_name(out.name + ".stderr")  # a file: a pipe read only at the end can fill
    with err_path.open("w") as err_file:
        # cwd: the runs' own directory, so that -m imports the tree of PYTHONPATH (imported_from)
        p = subprocess.Popen(
            target_command(args, out),
            env=code_env(code),
            cwd=out.parent,
            stdout=subprocess.DEVNULL,
            stderr=err_file,
        )
    probes = []
    launched = time.monotonic()
    snaps: list[tuple[float, dict]] = []
    while p.poll() is None:
        if args.probe:
            probes.append(probe_ms())
        if args.threads and len(snaps) < 2 and time.monotonic() - launched >= args.threads[len(snaps)]:
            snaps.append((time.monotonic(), thread_cpu(p.pid)))
        time.sleep(PROBE_EVERY_S)
    err = err_path.read_text(errors="replace")
    if p.returncode != 0 or not (out / "summary.json").exists():
        return {"rc": p.returncode, "error": (err.strip().splitlines() or ["no summary"])[-1]}
    r = row(out)
    r["rc"] = p.returncode
    # the first probes are of the start-up, the swarm not yet ticking
    r["probe_ms"] = statistics.median(probes[len(probes) // 3 :]) if len(probes) >= 3 else None
    if len(snaps) == 2:
        r["threads"] = thread_split(snaps[0][1], snaps[1][1], snaps[1][0] - snaps[0][0])
    return r


def fmt(label: str, r: dict) -> str:
    if "error" in r:
        return f"| {label} | rc {r['rc']}: {r['error'][:70]} |"

    def f(v, spec: str) -> str:
        return "–" if v is None else format(v, spec)

    cells = [
        f(r["missed_pct"], ".2f"),
        f(r["late_pct"], ".1f"),
        f(r["cpu_per_tick_ms"], ".3f"),
        f(r["stopped_pct"], ".1f"),
        f"{f(r['lat_p50_ms'], '.1f')} / {f(r['lat_p99_ms'], '.1f')}",
        f"{r['world_cores']:.3f} / {r['monitor_cores']:.3f} / {r['clock_cores']:.3f}",
        f(r["probe_ms"], ".2f"),
    ]
    return f"| {label} | " + " | ".join(cells) + " |"


HEAD = (
    "| code | missed % | late % | robot CPU / tick (ms) | world stopped % | latency p50 / p99 (ms) "
    "| world / monitor / clock (cores) | probe (ms) |\n" + "|---" * 8 + "|"
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=6, help="runs of each code tree")
    ap.add_argument("--scenario", default="paper-ring5")
    ap.add_argument("--robots", type=int, default=100)
    ap.add_argument("--rate", type=float, default=20.0, help="Hz")
    ap.add_argument("--duration", type=float, default=5.0, help="s of each run")
    ap.add_argument("--set", action="append", help="a further scenario key, as fincoop run --set")
    ap.add_argument("--code", action="append", help="a code tree to import (repeatable: A/B)")
    ap.add_argument("--probe", action="store_true", help="time a fixed Python loop beside each run")
    ap.add_argument(
        "--threads",
        type=lambda s: tuple(float(x) for x in s.split(",")),
        help="A,B: every thread's CPU between A and B s after each launch (e.g. 4,7)",
    )
    ap.add_argument("--out", default="/tmp/fincoop-target", help="runs go under OUT/<time>-<pid>/")
    args = ap.parse_args(argv)
    codes = args.code or [None]
    root = Path(args.out) / f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"  # run dirs must be new
    root.mkdir(parents=True, exist_ok=True)
    for code in codes:
        pkg = imported_from(code, root)
        if code and not pkg.is_relative_to(Path(code).resolve()):
            print(f"--code {code}: the runs would import {pkg}, not that tree", file=sys.stderr)
            return 2
        print(f"{label(code)}: imports {pkg}", flush=True)
    print(HEAD, flush=True)
    rows: dict[str, list[dict]] = {}
    for i in range(args.runs):
        for j, code in enumerate(codes):
            tree = label(code)
            r = run_once(args, code, root / f"run{i:02d}-{j}")
            rows.setdefault(tree, []).append(r)
            print(fmt(tree, r), flush=True)
            if r.get("threads"):
                top = sorted(r["threads"].items(), key=lambda kv: -kv[1])
                cells = ", ".join(f"{role}/{name} {v:.3f}" for (role, name), v in top if v >= 0.005)
                print(f"  threads (cores): {cells}; total {sum(r['threads'].values()):.3f}", flush=True)
    for tree, rs in rows.items():
        ok = [r for r in rs if "error" not in r]
        held = sum(r["missed_pct"] <= 1.0 for r in ok)
        cpus = [r["cpu_per_tick_ms"] for r in ok if r["cpu_per_tick_ms"] is not None]
        med = f"{statistics.median(cpus):.3f} ms" if cpus else "–"
        print(f"{tree}: missed <= 1 % in {held} of {len(rs)} runs; robot CPU per tick median {med}")
    return 0 if all("error" not in r for rs in rows.values() for r in rs) else 1


if __name__ == "__main__":
    sys.exit(main())
