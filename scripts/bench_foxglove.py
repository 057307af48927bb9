"""Numbers of docs/replay.md, "Foxglove, rosbag2 and the live view": run by hand.

    python scripts/bench_foxglove.py export     # export time and size per 1000 ticks, 5 and 100 robots
    python scripts/bench_foxglove.py live       # 100 robots realtime: no viewer vs a connected viewer,
                                              # back to back (--pairs N, default 2)

Prints one JSON line per measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from fincoop_net.summary import read_summary


def _size(path: Path) -> int:
    return (
        path.stat().st_size
        if path.is_file()
        else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    )


def bench_export(work: Path) -> None:
    from fincoop_net.export import export_mcap
    from fincoop_net.rosbag import export_rosbag2
    from fincoop_net.rundir import simulate_to_dir
    from fincoop_net.scenario import load, with_overrides

    try:
        from fincoop_net.rundata import load_run
    except ImportError:
        from fincoop_net.replay import load_run

    for n in (5, 100):
        scn = with_overrides(load("paper-ring5"), robots=n, duration=10.0)  # 1000 ticks at 100 Hz
        run_dir = work / f"sim{n}"
        simulate_to_dir(scn, run_dir)
        run = load_run(run_dir)
        per = 1000 / run.k_count
        t0 = time.perf_counter()
        res = export_mcap(run, run_dir / "run.mcap")
        t_mcap = time.perf_counter() - t0
        t0 = time.perf_counter()
        bag = export_rosbag2(run, run_dir / "bag")
        t_bag = time.perf_counter() - t0
        print(
            json.dumps(
                {
                    "robots": n,
                    "ticks": run.k_count,
                    "mcap_s_per_1000_ticks": round(t_mcap * per, 3),
                    "mcap_MB_per_1000_ticks": round(_size(res.path) * per / 1e6, 3),
                    "mcap_messages": res.messages,
                    "rosbag2_s_per_1000_ticks": round(t_bag * per, 3),
                    "rosbag2_MB_per_1000_ticks": round(_size(bag.path) * per / 1e6, 3),
                    "log_MB": round(_size(run.log_path) / 1e6, 3),
                }
            ),
            flush=True,
        )


def _viewer(port: int, stop: threading.Event, counts: dict) -> None:
    """A live Foxglove client: subscribes to every channel and reads everything until ``stop``."""
    from foxglove_client import FoxgloveClient  # beside this script

    deadline = time.monotonic() + 60
    client = None
    while client is None and not stop.is_set():
        try:
            client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        except OSError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.1)
    if client is None:
        return
    client.subscribe(*client.channels)
    while not stop.is_set():
        for topic, _, _ in client.messages(timeout=0.5):
            counts[topic] = counts.get(topic, 0) + 1
            if stop.is_set():
                break
    client.close()


def bench_live(work: Path, pairs: int, robots: int, rate: float, duration: float) -> None:
    from fincoop_net.bench.runtime import rate_variant
    from fincoop_net.net.session import free_port
    from fincoop_net.scenario import load

    scn_path = rate_variant(load("paper-ring5").raw, rate, work)
    for pair in range(pairs):
        for viewer in (False, True):
            out = work / f"live{pair}-{'view' if viewer else 'plain'}"
            cmd = [sys.executable, "-m", "fincoop_net", "run", str(scn_path), "--robots", str(robots)]
            cmd += ["--mode", "realtime", "--duration", f"{duration:g}", "--out", str(out)]
            cmd += ["--no-plot", "--no-progress"]
            port = free_port()
            if viewer:
                cmd += ["--view-at", f"127.0.0.1:{port}"]
            stop, counts = threading.Event(), {}
            th = threading.Thread(target=_viewer, args=(port, stop, counts), daemon=True) if viewer else None
            t0 = time.perf_counter()
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if th:
                th.start()
            _, err = proc.communicate(timeout=duration + 120)
            stop.set()
            if th:
                th.join(10)
            if proc.returncode:
                print(json.dumps({"error": err.strip().splitlines()[-1:], "out": str(out)}), flush=True)
                continue
            s = read_summary(out) or {}
            view_line = ""
            if viewer and (out / "processes" / "view.log").is_file():
                view_line = next(
                    (
                        ln
                        for ln in (out / "processes" / "view.log").read_text().splitlines()
                        if ln.startswith("view: ")
                    ),
                    "",
                )
            print(
                json.dumps(
                    {
                        "pair": pair,
                        "viewer": viewer,
                        "robots": robots,
                        "rate_hz": rate,
                        "duration_s": duration,
                        "missed_ticks": s.get("missed_ticks"),
                        "robot_ticks": robots * round(duration * rate),
                        "latency_p50_ms": round(s["latency_ms"]["p50"], 2),
                        "latency_p99_ms": round(s["latency_ms"]["p99"], 2),
                        "wall_s": round(time.perf_counter() - t0, 1),
                        "viewer_received": counts or None,
                        "view": view_line or None,
                    }
                ),
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["export", "live"])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--robots", type=int, default=100)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--duration", type=float, default=10.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-fox-") as d:
        if a.what == "export":
            bench_export(Path(d))
        else:
            bench_live(Path(d), a.pairs, a.robots, a.rate, a.duration)
    os._exit(0)  # the SDK's atexit shutdown is not needed for a bench


if __name__ == "__main__":
    main()
