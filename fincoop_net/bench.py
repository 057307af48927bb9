"""Benchmarks and baseline comparisons (not tests): numbers, the machine, and the command.

    fincoop bench [--quick] [--json FILE] [--markdown FILE]   # everything (docs/benchmarks.md)
    python -m fincoop_net.bench step                           # per-robot step time only

Sections (``run_bench``):
- step:      one robot's step (every per-robot law) against the number of obstacles;
- batch:     the vectorised swarm (fincoop_net.batch) in robot-steps per second, and its
             agreement with the per-robot simulator on every built-in;
- baselines: every law of core/baselines.py on the same scenarios and time step, with
             settling time, steady errors, collisions and our law's ratio against each;
- runtime:   ``fincoop run`` subprocesses (N robot processes at several rates): tick-to-swarm
             latency, missed ticks, the raw Zenoh round trip of the same run, start-up, memory.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import timeit
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.core.baselines import STEPS
from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import step
from fincoop_net.core.params import LawParams

BOX = [((1.0, 0.0), 3.0), ((-1.0, 0.0), 3.0), ((0.0, 1.0), 3.0), ((0.0, -1.0), 3.0)]
STEADY_FRACTION = 0.25  # "steady" errors: mean over the last quarter of the run
K_GRID = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)  # projected-goal tuning grid
K_DT_MAX = 0.5  # tuned K keeps K dt <= 0.5: beyond, the step is a jump, not a control law
OURS = "fincoop (ours)"


@dataclass(frozen=True)
class BenchConfig:
    """What one ``fincoop bench`` run measures. ``quick()`` and ``full()`` are the two presets."""

    scenarios: tuple[str, ...] = (
        "paper-ring5",
        "formation-square4",
        "static-complete6",
        "waypoints-path5",
        "lemniscate-ring8",
    )
    duration: float | None = None  # override the baseline scenarios' durations (s)
    step_obstacles: tuple[int, ...] = (3, 10, 30)
    step_number: int = 3000
    step_repeat: int = 5
    batch_sizes: tuple[int, ...] = (10, 100, 1000)
    batch_ticks: int = 300
    batch_obstacles: int = 10
    check_ticks: int = 300  # batch vs per-robot agreement, on every built-in
    k_grid: tuple[float, ...] = K_GRID
    runtime: bool = True
    runtime_robots: tuple[int, ...] = (5, 20, 50, 100)
    runtime_rates: tuple[float, ...] = (20.0, 50.0, 100.0)
    runtime_duration: float = 5.0
    # inter-robot safety: ours vs ORCA vs barrier-certificate QP (fincoop_net/safety_baselines.py)
    safety_scenarios: tuple[str, ...] = (
        "stress-swap8",
        "stress-rotate6",
        "stress-ring12",
        "stress-gap3",
        "stress-dense30",
        "paper-ring5",
        "formation-square4",
        "static-complete6",
        "waypoints-path5",
        "lemniscate-ring8",
    )
    quick: bool = False
    command: str = "fincoop bench"
    extra: dict = field(default_factory=dict)

    @classmethod
    def full(cls, **kw) -> BenchConfig:
        return cls(**kw)

    @classmethod
    def quick_preset(cls, **kw) -> BenchConfig:
        base = dict(
            scenarios=("paper-ring5", "formation-square4", "static-complete6"),
            duration=15.0,
            step_number=1000,
            step_repeat=3,
            batch_ticks=60,
            check_ticks=150,
            k_grid=(0.05, 0.5, 5.0, 50.0),
            runtime_robots=(5,),
            runtime_rates=(50.0,),
            runtime_duration=3.0,
            safety_scenarios=("stress-swap8",),
            quick=True,
        )
        return cls(**(base | kw))


# ---------------------------------------------------------------------------------------------
# The machine


def machine_info() -> dict[str, Any]:
    """CPU model (from /proc/cpuinfo), cores, load, Python/numpy/zenoh versions."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import zenoh

        zv = getattr(zenoh, "__version__", None) or _dist_version("eclipse-zenoh")
    except ImportError:
        zv = None
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_avg": load,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "zenoh": zv,
        "platform": platform.platform(),
    }


def _dist_version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


def machine() -> str:
    m = machine_info()
    return f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}"


# ---------------------------------------------------------------------------------------------
# Step compute per robot


def obstacle_field(m: int, seed: int = 0) -> list[tuple[tuple[float, float], float]]:
    """m disjoint disks of radius 0.1-0.2 in [-2.5, 2.5]^2, away from the origin."""
    rng = np.random.default_rng(seed)
    obs: list[tuple[tuple[float, float], float]] = []
    while len(obs) < m:
        c = (float(rng.uniform(-2.5, 2.5)), float(rng.uniform(-2.5, 2.5)))
        rho = float(rng.uniform(0.1, 0.2))
        if math.hypot(*c) > rho + 0.3 and all(math.dist(c, o) > rho + r + 0.05 for o, r in obs):
            obs.append((c, rho))
    return obs


def bench_step(
    obstacle_counts=(3, 10, 30),
    neighbours: int = 2,
    repeat: int = 5,
    number: int = 5000,
    laws: tuple[str, ...] = ("fincoop",),
) -> list[dict]:
    """Best-of-``repeat`` mean time of one step of one robot (ring: 2 neighbours), per law.
    ``step_us`` is eq. (5)'s; ``laws`` maps every law timed to its microseconds."""
    rows = []
    params = LawParams()
    for m in obstacle_counts:
        world = World.build(0.1, obstacle_field(m), BOX)
        p, v, d = (0.05, -0.02), (0.1, 0.05), (0.0, 0.0)
        nbr = [(0.1 + 0.01 * j, 0.05 - 0.01 * j) for j in range(neighbours)]
        ref = [p] * neighbours
        times = {}
        for law in laws:
            fn = step if law == "fincoop" else STEPS[law]

            def one(fn=fn, p=p, v=v, d=d, ref=ref, nbr=nbr, world=world) -> None:
                fn(p, v, d, ref, nbr, (1.0, 0.5), (0.1, -0.2), 20.0, 0.01, params, world, 0.04)

            times[law] = min(timeit.repeat(one, repeat=repeat, number=number)) / number * 1e6
        rows.append(
            {"obstacles": m, "neighbours": neighbours, "step_us": times.get("fincoop"), "laws": times}
        )
    return rows


# ---------------------------------------------------------------------------------------------
# Batch simulator


def bench_batch(sizes=(10, 100, 1000), ticks: int = 300, obstacles: int = 10, repeat: int = 3) -> list[dict]:
    """Robot-steps per second of BatchSwarm on grid_scenario(N) (best of ``repeat`` runs of
    ``ticks`` ticks), beside the per-robot simulator on the same scenario (fewer ticks at
    large N), and the largest position difference between the two over ``check`` ticks."""
    from fincoop_net.batch import BatchSwarm, batch_simulate, grid_scenario
    from fincoop_net.sim import Swarm

    rows = []
    for n in sizes:
        scn = grid_scenario(n, obstacles=obstacles)
        best = math.inf
        for _ in range(repeat):
            sw = BatchSwarm(scn)
            t0 = time.perf_counter()
            for _ in range(ticks):
                sw.step()
            best = min(best, time.perf_counter() - t0)
        # The per-robot loop is the slow reference (N Python steps a tick): time a few ticks only.
        k_ref = max(3, min(ticks, 30_000 // n))
        ref = Swarm(scn)
        t0 = time.perf_counter()
        for _ in range(k_ref):
            ref.step()
        per_robot = time.perf_counter() - t0
        dev = float(np.abs(batch_simulate(scn, ticks=k_ref).positions[-1] - ref.positions).max())
        rows.append(
            {
                "robots": n,
                "obstacles": len(scn.obstacles),
                "ticks": ticks,
                "tick_us": best / ticks * 1e6,
                "robot_steps_per_s": n * ticks / best,
                "per_robot_sim_robot_steps_per_s": n * k_ref / per_robot,
                "speedup": (n * ticks / best) / (n * k_ref / per_robot),
                "check_ticks": k_ref,
                "max_dev_vs_per_robot": dev,
            }
        )
    return rows


def check_batch(names: list[str], ticks: int) -> list[dict]:
    """Batch vs per-robot sim.simulate on built-ins for ``ticks`` ticks: the largest position
    difference with numpy's rounding, and whether exact mode is bit-identical. Both run the
    point-body variant of each built-in (batch.point_variant: the batch senses no robots)."""
    from fincoop_net.batch import batch_simulate, point_variant
    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate

    out = []
    for name in names:
        scn = point_variant(load(name))
        ticks_n = min(ticks, scn.ticks)
        ref = simulate(with_overrides(scn, duration=ticks_n / scn.rate))
        fast = batch_simulate(scn, ticks=ticks_n)
        exact = batch_simulate(scn, ticks=ticks_n, exact=True)
        out.append(
            {
                "scenario": name,
                "ticks": ticks_n,
                "max_dev": float(np.abs(fast.positions - ref.positions).max()),
                "exact_bit_identical": bool(np.array_equal(exact.positions, ref.positions)),
            }
        )
    return out


# ---------------------------------------------------------------------------------------------
# Baselines


@dataclass
class LawRun:
    label: str
    controller: str
    K: float | None
    times: np.ndarray
    positions: np.ndarray
    targets: np.ndarray
    tracking_error: np.ndarray
    consensus_error: np.ndarray
    peak_speed: float
    wall_s: float


def with_controller(scn, controller: str, K: float | None = None, **params: Any):
    """The same scenario running another law (in-process only: ``raw`` is not updated)."""
    kw: dict[str, Any] = {"controller": controller, **params}
    if K is not None:
        kw["K"] = K
    return dataclasses.replace(scn, params=dataclasses.replace(scn.params, **kw))


def run_law(scn, controller: str, K: float | None = None, label: str | None = None, **params: Any) -> LawRun:
    """Simulate ``scn`` under one law: per-robot laws through sim.simulate (Agent.act
    dispatch), the centralised reference through batch.simulate_centralised. ``params``
    override other LawParams fields for this law only."""
    from fincoop_net.batch import simulate_centralised
    from fincoop_net.sim import simulate

    t0 = time.perf_counter()
    if controller == "centralised":
        r = simulate_centralised(scn)
        speed = float(r.speeds.max()) if len(r.speeds) else 0.0
    else:
        r = simulate(with_controller(scn, controller, K, **params))
        speed = float(np.linalg.norm(r.velocities, axis=2).max())
    wall = time.perf_counter() - t0
    return LawRun(
        label or controller,
        controller,
        K,
        r.times,
        r.positions,
        r.targets,
        r.tracking_error,
        r.consensus_error,
        speed,
        wall,
    )


def law_metrics(scn, run: LawRun) -> dict[str, Any]:
    """Settling time (docs/model.md §6 thresholds), steady errors (mean over the last quarter),
    mean tracking error over the whole run, collisions and clearance, peak speed."""
    from fincoop_net.sim import summarize

    s = summarize(scn, run.times, run.positions, run.targets, "bench")
    tail = max(1, int(round(STEADY_FRACTION * len(run.times))))
    return {
        "law": run.label,
        "controller": run.controller,
        "K": run.K,
        "settling_time_s": s["settling_time_s"],
        "steady_tracking": float(run.tracking_error[-tail:].mean()),
        "steady_consensus": float(run.consensus_error[-tail:].mean()),
        "mean_tracking": float(run.tracking_error.mean()),
        "final_tracking": float(run.tracking_error[-1]),
        "collisions": s["collisions"],
        "min_clearance": s["min_clearance"],
        "peak_speed": run.peak_speed,
        "wall_s": run.wall_s,
    }


RATIO_KEYS = ("settling_time_s", "steady_tracking", "steady_consensus", "mean_tracking")


def ratios(ours: dict, other: dict) -> dict[str, float | None]:
    """ours / theirs per metric (< 1: ours is better); None where either is missing or the
    baseline's value is at the rounding floor (< 1e-12), where a ratio means nothing."""
    out: dict[str, float | None] = {}
    for k in RATIO_KEYS:
        a, b = ours.get(k), other.get(k)
        out[k] = None if a is None or b is None or abs(b) < 1e-12 else a / b
    return out


def tune_k(scn, grid: tuple[float, ...]) -> tuple[float, dict[float, float]]:
    """The projected-goal gain with the lowest mean tracking error over the run, on ``grid``
    restricted to K dt <= K_DT_MAX. Returns (best K, {K: mean tracking error})."""
    scores = {}
    for K in grid:
        if K / scn.rate > K_DT_MAX:
            continue
        r = run_law(scn, "projected-goal", K)
        scores[K] = float(r.tracking_error.mean())
    return min(scores, key=scores.get), scores


def bench_baselines(
    names: tuple[str, ...], duration: float | None, k_grid: tuple[float, ...], log: Callable[[str], None]
) -> list[dict]:
    """Every law on every scenario; each entry has the metrics, ratios and (for the plot,
    not written to JSON) the tracking error series."""
    from fincoop_net.scenario import load, with_overrides

    out = []
    for name in names:
        scn = load(name)
        if duration is not None:
            scn = with_overrides(scn, duration=duration)
        log(f"baselines: {name} ({scn.duration:g} s at {scn.rate:g} Hz)")
        K_best, k_scores = tune_k(scn, k_grid)
        runs = [
            run_law(scn, "fincoop", label=OURS),
            run_law(scn, "fincoop", label=f"{OURS}, eta=sign", eta="sign"),
            run_law(scn, "dgd"),
            run_law(scn, "rahili-ren", label=f"rahili-ren (gain xi2={scn.params.xi2:g})"),
            run_law(scn, "rahili-ren", label="rahili-ren (gain 1, as published)", xi2=1.0),
            run_law(scn, "projected-goal", 0.05, "projected-goal K=0.05"),
            run_law(scn, "projected-goal", K_best, f"projected-goal K={K_best:g} (tuned)"),
            run_law(scn, "centralised", label="centralised (reference)"),
        ]
        rows = [law_metrics(scn, r) for r in runs]
        for row in rows[1:]:
            row["ours_over_this"] = ratios(rows[0], row)
        out.append(
            {
                "scenario": name,
                "robots": scn.n,
                "obstacles": len(scn.obstacles),
                "duration_s": scn.duration,
                "rate": scn.rate,
                "tuned_K": K_best,
                "k_scores": {f"{k:g}": v for k, v in k_scores.items()},
                "laws": rows,
                "_series": [(r.label, r.times, r.tracking_error) for r in runs],
            }
        )
    return out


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
    tables of 100 processes more often perturbs the run), the stalls of the machine meanwhile
    (StallProbe) and its wall time."""
    cmd = [*_fincoop_cmd(), "run", scenario_arg, "--robots", str(robots), "--mode", "realtime"]
    cmd += ["--duration", f"{duration:g}", "--out", str(out_dir), "--no-progress", "--no-plot"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak: dict[int, tuple[int, int]] = {}  # pid -> peak (RSS, PSS) KiB
    cmdline: dict[int, str] = {}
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
                        cmdline.setdefault(pid, c)
                for _ in range(10):  # poll the exit every 0.1 s, sample memory every 1 s
                    if proc.poll() is not None:
                        break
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
    s = json.loads(summ.read_text())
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
            # the deadline figure: states late or never at the monitor (not the ticks not acted on)
            "missed_ticks": (s["late_states"] + s["lost_states"])
            if "late_states" in s
            else s.get("missed_ticks"),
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


# ---------------------------------------------------------------------------------------------
# The whole run


def run_bench(cfg: BenchConfig, log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Every section of ``cfg``; the result is JSON-ready except the ``_series`` keys."""
    from fincoop_net.scenario import builtin_names

    t0 = time.perf_counter()
    res: dict[str, Any] = {
        "command": cfg.command,
        "quick": cfg.quick,
        "machine": machine_info(),
        "started_unix": time.time(),
    }
    log("step: per-robot step time")
    res["step"] = bench_step(
        cfg.step_obstacles, repeat=cfg.step_repeat, number=cfg.step_number, laws=("fincoop", *STEPS)
    )
    log("batch: vectorised swarm throughput")
    res["batch"] = bench_batch(cfg.batch_sizes, cfg.batch_ticks, cfg.batch_obstacles)
    res["batch_check"] = check_batch(builtin_names(), cfg.check_ticks)
    res["baselines"] = bench_baselines(cfg.scenarios, cfg.duration, cfg.k_grid, log)
    res["runtime"] = bench_runtime(cfg, log) if cfg.runtime else {"skipped": "not asked for (--no-runtime)"}
    from fincoop_net.safety_baselines import bench_safety

    res["safety"] = bench_safety(cfg.safety_scenarios, cfg.duration, log=log)
    res["wall_s"] = time.perf_counter() - t0
    return res


def json_ready(res: dict) -> dict:
    """The results without the plot series (they are in the PNG)."""
    out = dict(res)
    out["baselines"] = [{k: v for k, v in b.items() if not k.startswith("_")} for b in res["baselines"]]
    return _finite(out)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


# ---------------------------------------------------------------------------------------------
# Rendering


def _f(v: Any, fmt: str = "{:.3g}") -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    return fmt.format(v)


def _ratio(v: float | None) -> str:
    return "—" if v is None else f"{v:.2g}"


def tables(res: dict) -> list[tuple[str, list[str], list[list[str]], str]]:
    """(title, header, rows, note) of every table: one source for the terminal and markdown."""
    out = []
    laws = list(res["step"][0]["laws"]) if res["step"] else []
    out.append(
        (
            "Step compute per robot (µs, one call, 2 neighbours, best of repeats)",
            ["obstacles", *laws],
            [[str(r["obstacles"]), *(_f(r["laws"][k], "{:.1f}") for k in laws)] for r in res["step"]],
            "Plain-float step of core/neurodynamics.py and core/baselines.py; 4 walls + the obstacles.",
        )
    )
    out.append(
        (
            "Batch simulator throughput (fincoop law, fincoop_net.batch)",
            [
                "robots",
                "obstacles",
                "µs/tick",
                "robot-steps/s",
                "per-robot sim",
                "speed-up",
                "max |Δx| vs per-robot",
            ],
            [
                [
                    str(r["robots"]),
                    str(r["obstacles"]),
                    _f(r["tick_us"], "{:.0f}"),
                    _f(r["robot_steps_per_s"], "{:.3g}"),
                    _f(r["per_robot_sim_robot_steps_per_s"], "{:.3g}"),
                    _f(r["speedup"], "{:.1f}×"),
                    f"{_f(r['max_dev_vs_per_robot'], '{:.1e}')} ({r['check_ticks']} ticks)",
                ]
                for r in res["batch"]
            ],
            "grid_scenario(N): robots on a grid, ring graph, obstacles broadcast to every robot, "
            f"{res['batch'][0]['ticks'] if res['batch'] else 0} ticks, best of 3.",
        )
    )
    out.append(
        (
            "Batch vs per-robot simulator on the built-ins",
            ["scenario", "ticks", "max |Δx| (numpy rounding)", "exact mode bit-identical"],
            [
                [
                    c["scenario"],
                    str(c["ticks"]),
                    _f(c["max_dev"], "{:.1e}"),
                    "yes" if c["exact_bit_identical"] else "NO",
                ]
                for c in res["batch_check"]
            ],
            "Exact mode rounds tanh, pow and hypot through the per-robot code. The numpy mode differs by "
            "1 ulp in those; a swarm on a symmetric saddle (static-complete6) amplifies that last bit.",
        )
    )
    for b in res["baselines"]:
        rows = []
        for m in b["laws"]:
            r = m.get("ours_over_this") or {}
            rows.append(
                [
                    m["law"],
                    _f(m["settling_time_s"], "{:.2f}"),
                    _f(m["steady_tracking"], "{:.2e}"),
                    _f(m["steady_consensus"], "{:.2e}"),
                    _f(m["mean_tracking"], "{:.3f}"),
                    str(m["collisions"]),
                    _f(m["min_clearance"], "{:.2g}"),
                    _f(m["peak_speed"], "{:.2g}"),
                    *(("",) * len(RATIO_KEYS) if not r else (_ratio(r[k]) for k in RATIO_KEYS)),
                ]
            )
        out.append(
            (
                f"Baselines: {b['scenario']} ({b['robots']} robots, {b['obstacles']} obstacles, "
                f"{b['duration_s']:g} s at {b['rate']:g} Hz)",
                [
                    "law",
                    "settling s",
                    "steady track",
                    "steady cons",
                    "mean track",
                    "collisions",
                    "min clear",
                    "peak m/s",
                    "ours/this settling",
                    "ours/this steady track",
                    "ours/this steady cons",
                    "ours/this mean track",
                ],
                rows,
                f"Tuned K = {b['tuned_K']:g} (grid: "
                + ", ".join(f"{k}: {v:.3f}" for k, v in b["k_scores"].items())
                + " mean tracking error).",
            )
        )
    rt = res.get("runtime") or {}
    if "rows" in rt:
        out.append(
            (
                f"Runtime: fincoop run {rt['scenario']} --mode realtime, {rt['duration_s']:g} s per run",
                [
                    "robots",
                    "Hz",
                    "latency p50 ms",
                    "p99 ms",
                    "missed ticks",
                    "Zenoh RTT p50 ms",
                    "RTT p99 ms",
                    "p50 / RTT",
                    "world: all cmds p50 / p99 ms",
                    "p99 / RTT p99",
                    "late cmds held / stopped",
                    "swarm start-up s",
                    "RSS/robot MiB",
                    "PSS/robot MiB",
                    "stalls >15 / >50 ms",
                    "worst stall ms",
                ],
                [
                    [
                        str(r["robots"]),
                        _f(r["rate_hz"], "{:g}"),
                        _f(r.get("latency_p50_ms"), "{:.2f}"),
                        _f(r.get("latency_p99_ms"), "{:.2f}"),
                        "run failed (below)"
                        if "error" in r
                        else f"{r.get('missed_ticks')} / {r.get('robot_ticks')}",
                        _f(r.get("rtt_p50_ms"), "{:.3f}"),
                        _f(r.get("rtt_p99_ms"), "{:.3f}"),
                        _f(r.get("p50_over_rtt"), "{:.1f}"),
                        f"{_f(r.get('world_p50_ms'), '{:.2f}')} / {_f(r.get('world_p99_ms'), '{:.2f}')}",
                        _f(r.get("world_p99_over_rtt"), "{:.1f}"),
                        f"{r.get('world_held')} / {r.get('world_stopped')}",
                        _f(r.get("startup_s"), "{:.2f}"),
                        _f(r.get("robot_rss_mib"), "{:.0f}"),
                        _f(r.get("robot_pss_mib"), "{:.0f}"),
                        f"{r['host']['stalls']} / {r['host']['stalls_over_50ms']}" if r.get("host") else "—",
                        _f((r.get("host") or {}).get("stall_max_ms"), "{:.0f}"),
                    ]
                    for r in rt["rows"]
                ],
                "Latency: clock tick to the robot's state at the monitor; world: the world's tick k to every "
                "robot's command of tick k back at the world (pose out, law, command in: the plant's hop); "
                "late cmds: commands the world held (or stopped the robot for) because they came after the "
                "next tick; missed: robot-ticks whose state "
                "missed its deadline; RTT: the monitor's raw Zenoh ping via the same router, same run; "
                "start-up: launch to the first tick (every process up); RSS/PSS: median peak per robot "
                "process (PSS shares the libraries out among the processes that map them); stalls: "
                "wake-ups of an idle probe thread beside the run (2 ms sleeps) that came more than 15 "
                "(50) ms late: the machine's own stalls, plus the run queue once the run fills both cores."
                + "".join(
                    f" Failed: {r['robots']} robots at {r['rate_hz']:g} Hz: {r['error']}."
                    for r in rt["rows"]
                    if "error" in r
                ),
            )
        )
    from fincoop_net import safety_baselines

    return out + safety_baselines.tables(res)


def findings(res: dict) -> list[str]:
    """Headline sentences computed from the numbers (so they stay true when rerun)."""
    out = []
    if res["batch"]:
        big = max(res["batch"], key=lambda r: r["robots"])
        met = "meets" if big["robot_steps_per_s"] >= 1e6 else "misses"
        out.append(
            f"Batch simulator: {big['robot_steps_per_s']:.3g} robot-steps/s at N = {big['robots']} "
            f"({big['obstacles']} obstacles), {big['speedup']:.0f}x the per-robot loop; {met} the 1e6 target."
        )
    same = [c["scenario"] for c in res["batch_check"] if c["exact_bit_identical"]]
    if res["batch_check"]:
        worst = max(res["batch_check"], key=lambda c: c["max_dev"])
        out.append(
            f"Batch vs per-robot: bit-identical in exact mode on {len(same)} of {len(res['batch_check'])} "
            f"built-ins; largest difference in numpy mode {worst['max_dev']:.1e} ({worst['scenario']})."
        )
    bl = res["baselines"]
    if bl:
        labels = [m["law"] for m in bl[0]["laws"][1:]]
        for j, label in enumerate(labels):
            faster = lower = n = 0
            for b in bl:
                ours, other = b["laws"][0], b["laws"][j + 1]
                n += 1
                so, st = ours["settling_time_s"], other["settling_time_s"]
                faster += so is not None and (st is None or so < st)
                lower += ours["steady_tracking"] < other["steady_tracking"]
            out.append(
                f"vs {label}: ours settles sooner on {faster} of {n} scenarios and has the lower steady "
                f"tracking error on {lower} of {n}."
            )
        coll = sum(m["collisions"] for b in bl for m in b["laws"])
        out.append(f"Collisions, every law on every scenario: {coll}.")
    rows = [r for r in (res.get("runtime") or {}).get("rows", []) if "p50_over_rtt" in r]
    if rows:
        lo, hi = min(r["p50_over_rtt"] for r in rows), max(r["p50_over_rtt"] for r in rows)
        out.append(f"Runtime: tick-to-swarm latency p50 is {lo:.1f}-{hi:.1f}x the raw Zenoh round trip.")
    rows = [r for r in (res.get("runtime") or {}).get("rows", []) if r.get("missed_ticks") is not None]
    for rate in sorted({r["rate_hz"] for r in rows}):
        clean = [r["robots"] for r in rows if r["rate_hz"] == rate and r["missed_ticks"] == 0]
        worst = max((r for r in rows if r["rate_hz"] == rate), key=lambda r: r["robots"])
        stalls = (worst.get("host") or {}).get("stalls")
        pct = 100 * worst["missed_ticks"] / max(1, worst["robot_ticks"])
        line = f"At {rate:g} Hz: " + (
            f"zero missed ticks with {', '.join(map(str, clean))} robot processes"
            if clean
            else "every size measured missed some ticks"
        )
        if worst["missed_ticks"]:
            line += f"; {worst['robots']} robots missed {pct:.1f} % of their robot-ticks" + (
                f" (an idle probe saw {stalls} stalls > 15 ms in that run)" if stalls is not None else ""
            )
        out.append(line + ".")
    small = [r for r in rows if r["robots"] == min(x["robots"] for x in rows) and r.get("rtt_p99_ms")]
    for r in small:  # the runtime's latency target: p99 within 3x of the raw round trip
        ratio = r["latency_p99_ms"] / r["rtt_p99_ms"]
        out.append(
            f"{r['robots']} robots at {r['rate_hz']:g} Hz: latency p99 {r['latency_p99_ms']:.2f} ms, "
            f"{ratio:.1f}x the raw round trip's p99 ({r['rtt_p99_ms']:.2f} ms)."
        )
    return out


def print_tables(res: dict, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    if console is None:
        console = Console()
        if not console.is_terminal:  # a pipe or a file: do not squeeze the tables into 80 columns
            console = Console(width=160)
    m = res["machine"]
    console.print(f"[bold]machine[/bold]: {m['cpu']}, {m['cores']} cores, load {m['load_avg']}, "
                  f"Python {m['python']}, numpy {m['numpy']}, zenoh {m['zenoh']}")  # fmt: skip
    for title, header, rows, note in tables(res):
        t = Table(title=title, caption=note, caption_justify="left")
        for i, h in enumerate(header):
            t.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
        for r in rows:
            t.add_row(*r)
        console.print(t)
    rt = res.get("runtime") or {}
    if "skipped" in rt:
        console.print(f"[yellow]runtime section skipped: {rt['skipped']}[/yellow]")
    for f in findings(res):
        console.print(f"- {f}")
    console.print(f"bench wall time {res['wall_s']:.1f} s; command: {res['command']}")


def plot_tracking(res: dict, path: Path) -> Path:
    """Tracking error against time, every law on the same axes, one panel per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bl = res["baselines"]
    height = 3.0 * len(bl) + 0.7  # 0.7 inch below the panels for the legend
    fig, axes = plt.subplots(len(bl), 1, figsize=(9, height), squeeze=False)
    for ax, b in zip(axes[:, 0], bl, strict=True):
        for label, t, e in b["_series"]:
            # The reference dashed on top: the laws that reach it would otherwise hide under it.
            style = {"lw": 2.0} if label == OURS else {"lw": 1.0}
            if label.startswith("centralised"):
                style = {"lw": 1.2, "ls": "--", "color": "black", "zorder": 3}
            ax.semilogy(t, np.maximum(e, 1e-7), label=label, **style)
        ax.axhline(0.01, color="grey", lw=0.6, ls=":")
        ax.set_title(b["scenario"], fontsize=10)
        ax.set_ylabel("tracking error (m)")
        ax.set_ylim(1e-6, 10)
        ax.grid(True, which="major", alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.7 / height, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in r] for r in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in esc]
    return "\n".join(lines)


MD_INTRO = """\
# Benchmarks and baselines

Generated by `{command}` (do not edit by hand: rerun the command). {kind}
Machine: {cpu}, {cores} cores (load average {load} at the start; other jobs may have been
running), Python {python}, numpy {numpy}, eclipse-zenoh {zenoh}, {platform}. Took {wall:.0f} s.

## The laws compared

All laws get the same inputs as `core/neurodynamics.step` (own state, neighbours' states,
target and its velocity, t, dt) and end with the same fraction-to-boundary rule (`tau`),
so every law is collision-free by construction and they differ only in the velocity they ask for.
Select one with `controller = "..."` under `[algorithm]`.

| law | `controller` | x_dot |
|---|---|---|
| ours, paper eq. (5) | `fincoop` | -H^-1 [xi1 sum_j sgn(z_i - z_j) + eta_i + dt grad L_i] |
| gradient descent + linear consensus | `dgd` | -alpha grad L_i - beta sum_j (z_i - z_j) |
| Rahili-Ren | `rahili-ren` | -H^-1 [xi1 sum_j sgn(z_i - z_j) + xi2 grad L_i + dt grad L_i] |
| move to projected goal | `projected-goal` | -K (x - Pi_LF(x)(U + d_i)) |
| centralised reference | `centralised` | z* = argmin sum_i L_i(z + d_i) over the common cell |

(sgn: the consensus term as eq. (5) realises it, `consensus` = sat or sign; dt grad L_i: the
partial time derivative of grad L_i, the prediction term.)

- **dgd**: alpha gives the gradient flow the rate of our Newton-scaled correction near the
  optimum away from walls (-H^-1 xi2 g ≈ -xi2 (x - U)); beta is the paper's consensus gain used
  as a linear gain (1/s). No prediction term, so it lags a moving target by |U'| / (2 q alpha).
- **rahili-ren** (Rahili and Ren, IEEE TAC 2017): eq. (5) with the finite-time term eta
  replaced by the linear correction xi2 grad L_i. They place the sign term outside H^-1 and use
  gain 1; we keep the consensus term exactly as eq. (5) realises it (`consensus`, `phi`) and
  run it twice: with our gain xi2 (the row that isolates the effect of eta alone) and with gain 1
  (their choice; set `xi2 = 1` for it, which under `rahili-ren` is only that gain).
- **projected-goal**: Pi is the exact Euclidean projection onto the robot's own cell
  (`core/baselines.py::project`, tested against brute force). No communication at all. The
  tuned K is the grid value with the lowest mean tracking error, with K dt <= {kdt} (beyond
  that a tick is a jump, not a control law).
- **centralised**: a reference solver over the whole swarm, not a per-robot law: at tick k,
  damped Newton on sum_i L_i(z + d_i, t_k+1) (target U(t_k+1), c(t_k+1)) over the intersection of
  every robot's current cell, then each robot moves to z* + d_i under the same fraction-to-boundary
  rule; when the cells have no common point, each robot moves to its own cell optimum. It has no
  dynamics and no speed limit: it shows what solving the barrier problem exactly each tick gives.

## Metrics

Settling time: first time after which tracking error < 0.01 and consensus error < 0.05 for
the rest of the run (docs/model.md §6). Steady tracking / consensus: mean over the last
{steady}% of the run. Mean tracking: mean over the whole run (the integral of the error over
the duration). Collisions: robot-ticks with obstacle clearance < 0. Peak speed: the largest
speed any robot applied. "ours/this" is our law's value divided by that law's (< 1: ours is
lower, i.e. better); "—" when either is missing (never settled) or the other law sits at the
rounding floor.
"""


MD_NOTES = """\
Why the laws rank as they do (facts about the laws, not measurements):

- Near the optimum eta_i = xi2 tanh(g) |g|^kappa / ||g||^(1-kappa) has size about
  xi2 ||g||^(2 kappa): with kappa = 0.8 that is weaker than the linear correction xi2 ||g|| of
  rahili-ren whenever ||g|| < 1, by ||g||^0.6 (a factor 40 at 1 mm of tracking error, g = 2e-3).
  So eq. (5) converges polynomially, not in finite time, at the end (docs/model.md), while the
  linear correction converges exponentially down to the barrier bias.
- The barrier schedule c(t) = min(c0 e^t, c_max) limits everybody equally: the bias 1/c is above the
  settling threshold for the first few seconds, which is why the centralised reference does not
  settle at once; it reaches c_max at t = ln(c_max / c0) = 6.9 s (the kink in the plot).
- projected-goal with a large K follows the target closely (lag |U'|/K) but with huge speeds.
  A robot whose target lies exactly behind a disk sits on a saddle of the cell geometry
  (static-complete6 has one); every law leaves it through the shared head-on tie-break of the
  fraction-to-boundary step (docs/model.md, "Symmetric deadlock"), which also lets
  projected-goal and the centralised reference settle there instead of parking.
- dgd has no prediction term: it lags a moving target by |U'| / (2 q alpha).

"""


def render_markdown(res: dict, png_name: str | None) -> str:
    m = res["machine"]
    kind = (
        "Quick version (`--quick`): shorter runs and a coarser K grid." if res["quick"] else "Full version."
    )
    parts = [
        MD_INTRO.format(
            command=res["command"],
            kind=kind,
            cpu=m["cpu"],
            cores=m["cores"],
            load=m["load_avg"],
            python=m["python"],
            numpy=m["numpy"],
            zenoh=m["zenoh"],
            platform=m["platform"],
            wall=res["wall_s"],
            kdt=K_DT_MAX,
            steady=int(STEADY_FRACTION * 100),
        )
    ]
    parts.append("## Findings (computed from the tables below)\n")
    parts.append("\n".join(f"- {f}" for f in findings(res)) + "\n\n" + MD_NOTES)
    parts.append("## Results\n")
    for title, header, rows, note in tables(res):
        parts.append(f"### {title}\n\n{_md_table(header, rows)}\n\n{note}\n")
    rt = res.get("runtime") or {}
    if "skipped" in rt:
        parts.append(f"### Runtime\n\nNot measured in this run: {rt['skipped']}\n")
    if png_name:
        parts.append(
            f"### Tracking error against time\n\nEvery law on the same axes, one panel per scenario "
            f"(log scale; dotted: the 0.01 settling threshold).\n\n![tracking error]({png_name})\n"
        )
    return "\n".join(parts)


def write_outputs(res: dict, json_path: str | Path | None, md_path: str | Path | None) -> list[Path]:
    """JSON (without series) and/or markdown with its PNG beside it (<stem>-tracking.png)."""
    written = []
    if json_path:
        p = Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(json_ready(res), indent=2) + "\n")
        written.append(p)
    if md_path:
        p = Path(md_path)
        png = p.with_name(f"{p.stem}-tracking.png")
        plot_tracking(res, png)
        p.write_text(render_markdown(res, png.name))
        written += [p, png]
    return written


class BenchError(ValueError):
    """A bad ``fincoop bench`` request: one line, no traceback."""


def bench_command(
    quick: bool = False,
    json_path: str | None = None,
    md_path: str | None = None,
    scenarios: list[str] | None = None,
    duration: float | None = None,
    runtime: bool = True,
) -> list[Path]:
    """``fincoop bench``: check the request, run every section with progress on stderr, print
    the tables, write the files asked for. Returns the files written."""
    from rich.console import Console

    from fincoop_net.scenario import DEFAULT_SCENARIO, ScenarioError, builtin_names, load

    if duration is not None and not duration > 0:
        raise BenchError(f"--duration: must be > 0 seconds, got {duration!r}")
    for name in scenarios or []:
        try:
            load(name)
        except ScenarioError as e:
            raise BenchError(str(e).splitlines()[0]) from None
    cmd = ["fincoop", "bench"] + (["--quick"] if quick else [])
    cmd += [f"--scenario {n}" for n in scenarios or []]
    cmd += ([f"--duration {duration:g}"] if duration is not None else []) + (
        [] if runtime else ["--no-runtime"]
    )
    cmd += ([f"--json {json_path}"] if json_path else []) + ([f"--markdown {md_path}"] if md_path else [])
    kw: dict[str, Any] = {"runtime": runtime, "command": " ".join(cmd)}
    if scenarios:
        kw["scenarios"] = tuple(scenarios)
    elif not quick:  # every built-in, the paper's first
        kw["scenarios"] = (DEFAULT_SCENARIO, *(n for n in builtin_names() if n != DEFAULT_SCENARIO))
    if duration is not None:
        kw["duration"] = duration
    cfg = BenchConfig.quick_preset(**kw) if quick else BenchConfig.full(**kw)
    err = Console(stderr=True)
    res = run_bench(cfg, log=lambda m: err.print(f"[dim]bench: {m}[/dim]"))
    print_tables(res)
    try:
        return write_outputs(res, json_path, md_path)
    except OSError as e:
        raise BenchError(f"cannot write the results: {e}") from None


def main(argv: list[str]) -> int:
    what = argv[0] if argv else "step"
    if what == "step":
        print(f"per-robot step time ({machine()})")
        for row in bench_step():
            print(f"  {row['obstacles']:3d} obstacles: {row['step_us']:6.1f} us")
        return 0
    print(f"unknown benchmark {what!r}; try: step (or `fincoop bench` for everything)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
