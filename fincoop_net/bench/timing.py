"""The machine, and compute timings: one robot's step per law, the batch simulator's
throughput and its agreement with the per-robot simulator."""

from __future__ import annotations

import math
import os
import platform
import sys
import time
import timeit
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.core.baselines import STEPS
from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import LawInput, step
from fincoop_net.core.params import LawParams

BOX = [((1.0, 0.0), 3.0), ((-1.0, 0.0), 3.0), ((0.0, 1.0), 3.0), ((0.0, -1.0), 3.0)]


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
    ``step_us`` is eq. (5)'s; ``laws`` maps every law timed to its microseconds. The law's
    input is built once: the time is the law's alone (Agent.act builds one a tick)."""
    rows = []
    params = LawParams()
    for m in obstacle_counts:
        world = World.build(0.1, obstacle_field(m), BOX)
        p, v, d = (0.05, -0.02), (0.1, 0.05), (0.0, 0.0)
        nbr = [(0.1 + 0.01 * j, 0.05 - 0.01 * j) for j in range(neighbours)]
        ref = [p] * neighbours
        inp = LawInput(p, v, d, ref, nbr, (1.0, 0.5), (0.1, -0.2), 20.0, 0.01, world, 0.04)
        times = {}
        for law in laws:
            fn = step if law == "fincoop" else STEPS[law]

            def one(fn=fn, inp=inp) -> None:
                fn(inp, params)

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
    from fincoop_net.scenario import resolve, with_overrides
    from fincoop_net.sim import simulate

    out = []
    for name in names:
        scn = point_variant(resolve(name))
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
