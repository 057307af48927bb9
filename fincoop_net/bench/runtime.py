"""The runtime benchmark: ``fincoop run`` subprocesses (N robot processes at several rates),
their tick-to-swarm latency, missed ticks, raw Zenoh round trip, start-up and memory."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.bench.config import BenchConfig
from fincoop_net.summary import read_summary

# ---------------------------------------------------------------------------------------------
# Runtime (fincoop run subprocesses)


def scenario_toml(raw: dict) -> str:
    """A scenario dict (Scenario.raw) as TOML: the scenario module's writer, the launcher's too."""
    from fincoop_net.scenario import to_toml

    return to_toml(raw)


def _fincoop_cmd() -> list[str]:
    exe = shutil.which("fincoop")
    return [exe] if exe else [sys.executable, "-m", "fincoop_net"]


def runtime_available(timeout: float = 60.0) -> tuple[bool, str]:
    """Whether ``fincoop run`` exists here and completes a 3 s realtime paper-ring5 run."""
    try:
        h = subprocess.run(
            [*_fincoop_cmd(), "run", "--help"], capture_output=True, text=True, timeout=timeout
        )
    except (OSError, subprocess.TimeoutExpired) as e:
        return False, f"fincoop run --help failed: {e}"
    if h.returncode != 0:
        return False, f"fincoop run --help exited {h.returncode}"
    return True, "ok"


def _descendants(pid: int) -> list[int]:
    """Child processes of pid, recursively, from /proc/<pid>/task/*/children."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for t in tasks:
            try:
                kids = Path(f"/proc/{p}/task/{t}/children").read_text().split()
            except OSError:
                continue
            for k in kids:
                out.append(int(k))
                todo.append(int(k))
    return out


def _mem_kib(pid: int) -> tuple[int | None, int | None, str]:
    """(RSS, PSS, command line) of a process: RSS counts shared libraries in full, PSS
    (proportional set size) shares them out among the processes mapping them."""
    try:
        roll = Path(f"/proc/{pid}/smaps_rollup").read_text()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return None, None, ""
    rss = pss = None
    for line in roll.splitlines():
        if line.startswith("Rss:"):
            rss = int(line.split()[1])
        elif line.startswith("Pss:"):
            pss = int(line.split()[1])
    return rss, pss, cmd


def _rss_now_kib(pid: int) -> int | None:
    """A process's RSS from /proc/<pid>/status: kernel counters, no page-table walk, so cheap
    enough to read ten times a second beside a run (smaps_rollup walks every mapping)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


# The monitor allocates its per-record arrays and first figures during the first ticks: its
# start sample is taken this long after tick 0, so that it measures what the ticks add and
# not the start-up.
MONITOR_START_MARGIN_S = 1.0


def _find_monitor(root: int) -> tuple[int | None, float | None]:
    """The monitor among ``root``'s descendants, and the launcher's start on its command line
    (``--launched-at``, the wall time its ``startup_s`` counts from); (None, None) before it
    runs. Command lines only: cheap enough every 0.1 s, unlike the memory maps."""
    for pid in _descendants(root):
        try:
            words = (
                Path(f"/proc/{pid}/cmdline")
                .read_bytes()
                .replace(b"\0", b" ")
                .decode(errors="replace")
                .split()
            )
        except OSError:
            continue
        if "monitor" in words:
            try:
                return pid, float(words[words.index("--launched-at") + 1])
            except (ValueError, IndexError):
                return pid, None
    return None, None


def monitor_growth(
    samples: list[tuple[float, int]], startup_s: float | None, duration: float, rate: float | None
) -> dict[str, Any]:
    """The monitor's RSS at the start and the end of the ticks and its growth per 1000 ticks,
    from (seconds since the launch, RSS KiB) samples: the first sample at least
    MONITOR_START_MARGIN_S after the first tick and the last one before the ticks end (the
    run log's writer and the summary come after), both inside the ticks, so the ticks between
    them are their time apart times the rate. None where there are not two such samples."""
    out: dict[str, Any] = {
        "monitor_rss_start_mib": None,
        "monitor_rss_end_mib": None,
        "monitor_rss_ticks": None,
        "monitor_rss_kib_per_1000_ticks": None,
    }
    if startup_s is None or not rate or not samples:
        return out
    inside = [(t, r) for t, r in samples if startup_s + MONITOR_START_MARGIN_S <= t <= startup_s + duration]
    if len(inside) < 2:
        return out
    (ta, ra), (tb, rb) = inside[0], inside[-1]
    ticks = (tb - ta) * rate
    out.update(
        {
            "monitor_rss_start_mib": ra / 1024,
            "monitor_rss_end_mib": rb / 1024,
            "monitor_rss_ticks": ticks,
            "monitor_rss_kib_per_1000_ticks": (rb - ra) / ticks * 1000 if ticks > 0 else None,
        }
    )
    return out


def rate_variant(raw: dict, rate: float, workdir: Path) -> Path:
    """A TOML copy of a scenario at another clock rate (``fincoop run`` has no --rate)."""
    d = json.loads(json.dumps(raw))
    d["rate"] = float(rate)
    d["name"] = f"{raw['name']}-{rate:g}hz"
    path = workdir / f"{d['name']}.toml"
    path.write_text(scenario_toml(d))
    return path


class StallProbe:
    """A thread that sleeps ``period_s`` at a time and records every wake-up later than
    ``threshold_s``: the machine's own stalls during a run (a VM descheduled by its host)
    plus the run queue's delay when the run saturates the cores. It runs in the bench's
    process, beside the swarm, not in it, so it measures the floor, not the swarm's code."""

    def __init__(self, period_s: float = 0.002, threshold_s: float = 0.015) -> None:
        self.period_s, self.threshold_s = period_s, threshold_s
        self.gaps_ms: list[float] = []
        self.seconds = 0.0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="stall-probe", daemon=True)

    def _loop(self) -> None:
        t0 = last = time.perf_counter()
        while not self._halt.is_set():
            time.sleep(self.period_s)
            now = time.perf_counter()
            late = now - last - self.period_s
            if late > self.threshold_s:
                self.gaps_ms.append(late * 1e3)
            last = now
        self.seconds = time.perf_counter() - t0

    def __enter__(self) -> StallProbe:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._halt.set()
        self._thread.join()

    def summary(self) -> dict[str, Any]:
        g = self.gaps_ms
        return {
            "stalls": len(g),
            "stalls_over_50ms": sum(1 for x in g if x > 50),
            "stall_max_ms": max(g, default=0.0),
            "probe_s": self.seconds,
            "threshold_ms": self.threshold_s * 1e3,
        }


def run_once(scenario_arg: str, robots: int, duration: float, out_dir: Path, timeout: float) -> dict:
    """One ``fincoop run --mode realtime`` subprocess: the figures of its summary.json, the
    peak RSS of its robot processes (sampled from /proc once a second: reading the page
    tables of 100 processes more often perturbs the run), the monitor's RSS over the ticks
    (monitor_growth; read every 0.1 s), the stalls of the machine meanwhile (StallProbe) and
    its wall time."""
    cmd = [*_fincoop_cmd(), "run", scenario_arg, "--robots", str(robots), "--mode", "realtime"]
    cmd += ["--duration", f"{duration:g}", "--out", str(out_dir), "--no-progress", "--no-plot"]
    t0, t0_wall = time.perf_counter(), time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak: dict[int, tuple[int, int]] = {}  # pid -> peak (RSS, PSS) KiB
    cmdline: dict[int, str] = {}
    monitor: list[tuple[float, int]] = []  # (wall time, RSS KiB) of the monitor process
    monitor_pid: int | None = None
    launched_at: float | None = None  # the launcher's start, which startup_s counts from
    try:
        with StallProbe() as probe:
            while proc.poll() is None:
                if time.perf_counter() - t0 > timeout:
                    proc.terminate()  # the launcher stops its own children on SIGTERM
                    try:
                        proc.wait(15)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                    break
                for pid in _descendants(proc.pid):
                    rss, pss, c = _mem_kib(pid)
                    if rss is not None and pss is not None:
                        old = peak.get(pid, (0, 0))
                        peak[pid] = (max(old[0], rss), max(old[1], pss))
                        cmdline[pid] = c  # a forked child sets its own a moment after the fork
                for _ in range(10):  # poll the exit every 0.1 s, sample memory every 1 s
                    if proc.poll() is not None:
                        break
                    if monitor_pid is None:  # from its start: a loaded host starts it late
                        monitor_pid, launched_at = _find_monitor(proc.pid)
                    if monitor_pid is not None:
                        rss = _rss_now_kib(monitor_pid)
                        if rss is not None:
                            monitor.append((time.time(), rss))
                    time.sleep(0.1)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    row: dict[str, Any] = {"robots": robots, "duration_s": duration, "wall_s": time.perf_counter() - t0}
    row["host"] = probe.summary()
    summ = Path(out_dir) / "summary.json"
    if proc.returncode != 0 or not summ.exists():
        tail = (stderr or stdout or "").strip().splitlines()[-1:] or [""]
        row["error"] = f"exit {proc.returncode}: {tail[0][:200]}"
        return row
    s = read_summary(out_dir) or {}
    pids = {int(v) for k, v in (s.get("processes") or {}).items() if k.startswith("robot")}
    if not pids:  # no process table: recognise robots by their command line
        pids = {p for p, c in cmdline.items() if " robot " in f" {c} "}
    mem = [peak[p] for p in pids if p in peak]
    lat = s.get("latency_ms") or {}
    rtt = s.get("zenoh_rtt_ms") or {}
    row.update(
        {
            "rate_hz": 1.0 / (s["duration_s"] / s["ticks"]) if s.get("ticks") else None,
            "latency_p50_ms": lat.get("p50"),
            "latency_p99_ms": lat.get("p99"),
            "latency_samples": lat.get("samples"),
            # summary.json's two figures under its names: robot-ticks not acted on, and the
            # deadline figure (states later than one period at the monitor, or never there)
            "missed_ticks": s.get("missed_ticks"),
            "late_states": s["late_states"] + s.get("lost_states", 0) if "late_states" in s else None,
            "robot_ticks": robots * s.get("ticks", 0),
            "rtt_p50_ms": rtt.get("p50"),
            "rtt_p99_ms": rtt.get("p99"),
            "rtt_samples": rtt.get("samples"),
            "startup_s": s.get("startup_s"),
            "robot_rss_mib": float(np.median([m[0] for m in mem])) / 1024 if mem else None,
            "robot_pss_mib": float(np.median([m[1] for m in mem])) / 1024 if mem else None,
            "robot_processes_sampled": len(mem),
            "tracking_final": (s.get("tracking_error") or {}).get("final"),
        }
    )
    if row["latency_p50_ms"] and row["rtt_p50_ms"]:
        row["p50_over_rtt"] = row["latency_p50_ms"] / row["rtt_p50_ms"]
    # the plant's hop: the world's tick k -> every command of tick k back at the world
    hop = ((s.get("world") or {}).get("all_commands_ms")) or {}
    row["world_p50_ms"], row["world_p99_ms"] = hop.get("p50"), hop.get("p99")
    world = s.get("world") or {}
    row["world_held"], row["world_stopped"] = world.get("held"), world.get("stopped")
    if row["world_p99_ms"] and row["rtt_p99_ms"]:
        row["world_p99_over_rtt"] = row["world_p99_ms"] / row["rtt_p99_ms"]
    # the series is one process's: a monitor restarted during the run has another pid
    same = (s.get("processes") or {}).get("monitor", monitor_pid) == monitor_pid
    # in startup_s's time: since the launcher's start, which comes after our Popen by its own
    # start-up (a second or more on a loaded host; our Popen's time if the monitor had no --launched-at)
    base = t0_wall if launched_at is None else launched_at
    series = [(w - base, rss) for w, rss in monitor] if same else []
    row.update(monitor_growth(series, s.get("startup_s"), duration, row["rate_hz"]))
    return row


def bench_runtime(cfg: BenchConfig, log: Callable[[str], None]) -> dict:
    """The runtime table, or {"skipped": reason} when ``fincoop run`` is not usable here:
    the gate is `fincoop run --help` and `fincoop run paper-ring5 --mode realtime --duration 3`."""
    from fincoop_net.scenario import load

    ok, why = runtime_available()
    if not ok:
        return {"skipped": why}
    raw = load("paper-ring5").raw
    rows = []
    with tempfile.TemporaryDirectory(prefix="fincoop-bench-") as tmp:
        work = Path(tmp)
        log("runtime: gate, fincoop run paper-ring5 --mode realtime --duration 3")
        gate = run_once("paper-ring5", 5, 3.0, work / "gate", timeout=120)
        if "error" in gate:
            return {
                "skipped": f"fincoop run paper-ring5 --mode realtime --duration 3 failed: {gate['error']}"
            }
        for rate in cfg.runtime_rates:
            path = rate_variant(raw, rate, work)
            for n in cfg.runtime_robots:
                log(f"runtime: {n} robot processes at {rate:g} Hz for {cfg.runtime_duration:g} s")
                row = run_once(
                    str(path), n, cfg.runtime_duration, work / f"n{n}-{rate:g}", timeout=90 + 2 * n
                )
                row["rate_hz"] = rate
                rows.append(row)
    return {"rows": rows, "gate": gate, "scenario": "paper-ring5", "duration_s": cfg.runtime_duration}
