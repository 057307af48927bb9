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

SUMMARY_NAME = "summary.json"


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
