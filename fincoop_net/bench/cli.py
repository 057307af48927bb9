"""``fincoop bench`` and ``python -m fincoop_net.bench``: every section of a BenchConfig,
then the tables and the files asked for."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fincoop_net.bench.config import BenchConfig
from fincoop_net.bench.laws import bench_baselines
from fincoop_net.bench.report import print_tables, write_outputs
from fincoop_net.bench.runtime import bench_runtime
from fincoop_net.bench.safety import bench_safety, bench_stress_set
from fincoop_net.bench.timing import bench_batch, bench_step, check_batch, machine, machine_info
from fincoop_net.core.baselines import STEPS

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
    res["safety"] = bench_safety(cfg.safety_scenarios, cfg.duration, log=log)
    if cfg.stress_seeds:
        res["stress_set"] = bench_stress_set(cfg.stress_seeds, cfg.stress_duration, log=log)
    res["wall_s"] = time.perf_counter() - t0
    return res


class BenchError(ValueError):
    """A bad ``fincoop bench`` request: one line, no traceback."""


def bench_command(
    quick: bool = False,
    json_path: str | None = None,
    md_path: str | None = None,
    scenarios: list[str] | None = None,
    duration: float | None = None,
    runtime: bool = True,
    stress_set: str | None = None,
) -> list[Path]:
    """``fincoop bench``: check the request, run every section with progress on stderr, print
    the tables, write the files asked for. Returns the files written."""
    from rich.console import Console

    from fincoop_net.bench.stress_set import parse_seeds
    from fincoop_net.scenario import DEFAULT_SCENARIO, ScenarioError, builtin_names, load

    if duration is not None and not duration > 0:
        raise BenchError(f"--duration: must be > 0 seconds, got {duration!r}")
    try:
        seeds = parse_seeds(stress_set) if stress_set else ()
    except ValueError as e:
        raise BenchError(f"--stress-set: {e}") from None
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
    cmd += [f"--stress-set {stress_set}"] if stress_set else []
    cmd += ([f"--json {json_path}"] if json_path else []) + ([f"--markdown {md_path}"] if md_path else [])
    kw: dict[str, Any] = {"runtime": runtime, "command": " ".join(cmd)}
    if scenarios:
        kw["scenarios"] = tuple(scenarios)
    elif not quick:  # every built-in, the paper's first
        kw["scenarios"] = (DEFAULT_SCENARIO, *(n for n in builtin_names() if n != DEFAULT_SCENARIO))
    if duration is not None:
        kw["duration"] = kw["stress_duration"] = duration
    if seeds:
        kw["stress_seeds"] = seeds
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
