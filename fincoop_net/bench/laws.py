"""The law comparison: every law of core/baselines.py on the same scenarios and time step,
with settling time, steady errors, collisions and our law's ratio against each."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

STEADY_FRACTION = 0.25  # "steady" errors: mean over the last quarter of the run
K_GRID = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)  # projected-goal tuning grid
K_DT_MAX = 0.5  # tuned K keeps K dt <= 0.5: beyond, the step is a jump, not a control law
OURS = "fincoop (ours)"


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
    from fincoop_net.summary import summarize

    s = summarize(scn, run.times, run.positions, run.targets, "bench")
    tail = max(1, int(round(STEADY_FRACTION * len(run.times))))
    return {
        "law": run.label,
        "controller": run.controller,
        "K": run.K,
        "settling_time_s": s["settling_time_s"],
        "settle_ratio": s["settle_ratio"],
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
    from fincoop_net.scenario import resolve

    out = []
    for name in names:
        scn = resolve(name, duration=duration)
        log(f"baselines: {name} ({scn.duration:g} s at {scn.rate:g} Hz)")
        K_best, k_scores = tune_k(scn, k_grid)
        other_eta = "tanh" if scn.params.eta == "sign" else "sign"  # ours runs the scenario's eta
        runs = [
            run_law(scn, "fincoop", label=OURS),
            run_law(scn, "fincoop", label=f"{OURS} with eta={other_eta}", eta=other_eta),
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
