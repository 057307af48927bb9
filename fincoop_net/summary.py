"""summary.json: the figures of a run (docs/summary.md) and the one way it is written.

Pure functions from recorded data to summary keys, and one writer: atomic (a temporary
file, fsync, rename, fsync of the directory) and NaN-safe (JSON has no NaN or infinity:
they are written as null). Every process that writes or amends summary.json goes through
``write_summary`` / ``update_summary``, so a reader never sees a half-written file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.core import metrics
from fincoop_net.core.geometry import World
from fincoop_net.plant import count_contacts

SUMMARY_NAME = "summary.json"


# ---------------------------------------------------------------- from recorded arrays


def body_centres(scn, positions: np.ndarray, headings: np.ndarray | None) -> np.ndarray:
    """The body centres of recorded control points (a unicycle's point is l ahead)."""
    if getattr(scn, "kinematics", "single-integrator") != "unicycle" or headings is None:
        return positions
    return metrics.body_centres(positions, headings, scn.control_offset)


def summarize(
    scn,
    times: np.ndarray,
    positions: np.ndarray,
    targets: np.ndarray,
    mode: str,
    headings: np.ndarray | None = None,
    commands: np.ndarray | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict:
    """The summary.json keys common to every mode (docs/summary.md), from recorded arrays:
    ``positions`` the control points the law steers, ``headings`` the bodies' headings,
    ``commands`` the body commands applied from each tick. Clearance, separation and
    contacts are judged on the bodies (radius r around each centre). ``extra``: keys computed
    elsewhere (a caller's own figures), added last."""
    from fincoop_net.sim import initial_gradient_sum  # the scenario's t = 0 gradient: the law's side

    N = positions.shape[1]
    offsets = np.array(scn.formation, dtype=float).reshape(N, 2)
    e_t = metrics.tracking_error(positions, offsets, targets)
    e_c = metrics.consensus_error(positions, offsets)
    centres = body_centres(scn, positions, headings)
    world = World.from_scenario(scn)
    if world.m:
        clear = metrics.clearances(centres, world.obs_c, world.obs_r, scn.radius)
    else:
        # No obstacles: the workspace walls are the only thing to hit (docs/model.md).
        clear = (world.wall_h[None, None, :] - centres @ world.wall_n.T).min(axis=2)
    sep = metrics.separation(centres, scn.radius)
    i0 = metrics.settling_index(e_t, e_c)
    after_t = e_t[i0:] if i0 is not None else None
    after_c = e_c[i0:] if i0 is not None else None
    return {
        "scenario": scn.name,
        "mode": mode,
        "warnings": list(scn.warnings),  # what the loader let run (scenario.Scenario.warnings)
        "robots": int(N),
        "duration_s": float(times[-1] - times[0]) if len(times) else 0.0,
        "ticks": int(len(times) - 1),
        "settling_time_s": float(times[i0]) if i0 is not None else None,
        "lemma2_bound_s": metrics.lemma2_bound(initial_gradient_sum(scn), scn.params.xi2, scn.params.kappa),
        "tracking_error": {
            "final": float(e_t[-1]),
            "max_after_settling": float(after_t.max()) if after_t is not None else None,
            "rms_after_settling": float(np.sqrt(np.mean(after_t**2))) if after_t is not None else None,
        },
        "consensus_error": {
            "final": float(e_c[-1]),
            "max_after_settling": float(after_c.max()) if after_c is not None else None,
        },
        "min_clearance": float(clear.min()),
        # One robot has no pair: report the workspace diagonal, a distance nothing can exceed.
        "min_separation": float(sep.min()) if N > 1 else _diagonal(scn),
        "collisions": int((clear < 0).sum()),
        "final_positions": positions[-1].tolist(),
        "body": getattr(scn, "body", "point"),
        "kinematics": getattr(scn, "kinematics", "single-integrator"),
        "contacts": count_contacts(centres, scn),
        "formation": [[float(d[0]), float(d[1])] for d in scn.formation],
        "formation_auto": bool(getattr(scn, "formation_auto", False)),
        **_peaks(scn, commands),
        **dict(extra or {}),
    }


def _peaks(scn, commands: np.ndarray | None) -> dict:
    """The fastest body command of the run (and turn rate, for unicycles)."""
    if commands is None or not len(commands):
        return {}
    c = np.asarray(commands, dtype=float).reshape(-1, 2)
    c = c[np.isfinite(c).all(axis=1)]
    if not len(c):
        return {}
    if getattr(scn, "kinematics", "single-integrator") == "unicycle":
        return {"peak_speed": float(np.abs(c[:, 0]).max()), "peak_turn_rate": float(np.abs(c[:, 1]).max())}
    return {"peak_speed": float(np.hypot(c[:, 0], c[:, 1]).max())}


def _diagonal(scn) -> float:
    (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
    return float(np.hypot(x1 - x0, y1 - y0))


# ---------------------------------------------------------------- writing


def json_safe(obj: Any) -> Any:
    """JSON has no inf or nan: write them as null rather than as invalid JSON."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` so that a reader sees the old file or the new one, never
    a part: a temporary file beside it, flushed to disk, renamed over it. The temporary
    file is removed if anything fails (a full disk), and the error is raised."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # the rename itself, on disk (not every fs allows it)
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    return path


def write_summary(out_dir: Path, summary: Mapping[str, Any]) -> Path:
    """summary.json in ``out_dir``, atomically, NaN as null."""
    text = json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n"
    return write_atomic(Path(out_dir) / SUMMARY_NAME, text)


def read_summary(out_dir: Path) -> dict[str, Any] | None:
    """summary.json of ``out_dir``, or None when there is none (or it is not JSON)."""
    try:
        return json.loads((Path(out_dir) / SUMMARY_NAME).read_text())
    except (OSError, ValueError):
        return None


def update_summary(out_dir: Path, **keys: Any) -> dict[str, Any] | None:
    """Add ``keys`` to the summary.json of ``out_dir`` (atomically); None if there is none."""
    s = read_summary(out_dir)
    if s is None:
        return None
    s.update(keys)
    write_summary(out_dir, s)
    return s


# ---------------------------------------------------------------- figures


def complete_rows(missing: Iterable[Iterable[int]]) -> np.ndarray:
    """Indices of the tick records that hold every robot's own state (no held position):
    the only ones a summary figure may be computed from."""
    return np.array([i for i, miss in enumerate(missing) if not len(miss)], dtype=int)


def percentiles(values_ms: list[float]) -> dict[str, Any]:
    """p50 / p99 / max / mean / samples of a list of milliseconds (p50, p99 None if empty)."""
    if not values_ms:
        return {"p50": None, "p99": None, "samples": 0}
    a = np.asarray(values_ms, dtype=float)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "samples": int(len(a)),
    }


def arrival_figures(
    arrival: Mapping[tuple[int, int], float], sent: Mapping[int, float], n: int, last: int, dt: float
) -> dict[str, Any]:
    """Tick-to-state latencies at the monitor: state k of robot i arrived at
    ``arrival[(i, k)]``, tick k-1 was sent at ``sent[k-1]`` (wall times). ``late_states``:
    arrived later than one period dt; ``lost_states``: never arrived (ticks 1..last whose
    tick was heard), in all and ``lost_by_robot``. Lateness is a latency, not a tick the
    robot did not act on."""
    lat: list[float] = []
    late = 0
    lost: dict[int, int] = {}
    for k in range(1, last + 1):
        t0 = sent.get(k - 1)
        if t0 is None:
            continue
        for i in range(n):
            at = arrival.get((i, k))
            if at is None:
                lost[i] = lost.get(i, 0) + 1
                continue
            d = at - t0
            lat.append(d * 1e3)
            if d > dt:
                late += 1
    return {
        "latency_ms": percentiles(lat),
        "late_states": late,
        "lost_states": sum(lost.values()),
        "lost_by_robot": lost,
    }


def missed_ticks(skipped_by_robot: Mapping[int, int], lost_by_robot: Mapping[int, int], n: int) -> int:
    """Robot-ticks a robot did not act on: its own count (the ``skipped`` of its stats), or,
    for a robot that sent no stats (it died), the states of it that never arrived."""
    return int(sum(skipped_by_robot.get(i, lost_by_robot.get(i, 0)) for i in range(n)))
