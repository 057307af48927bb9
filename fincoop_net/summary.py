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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.core import arrival, metrics
from fincoop_net.core.barrier import initial_gradient_sum
from fincoop_net.core.geometry import World
from fincoop_net.plant import count_contacts, count_outside
from fincoop_net.verdict import judge_run

SUMMARY_NAME = "summary.json"
BAND_EXITS_LISTED = 20  # settling.band_exits_s lists at most this many; band_exit_count counts all


# ---------------------------------------------------------------- from recorded arrays


def body_centres(scn, positions: np.ndarray, headings: np.ndarray | None) -> np.ndarray:
    """The body centres of recorded control points (a unicycle's point is l ahead)."""
    if scn.kinematics != "unicycle" or headings is None:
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
    N = positions.shape[1]
    offsets = arrival.offsets_at(scn, times)  # (N, 2), or (K, N, 2) for a trail
    e_t = metrics.tracking_error(positions, offsets, targets)
    e_c = metrics.consensus_error(positions, offsets)
    centres = body_centres(scn, positions, headings)
    clear = _clearances(scn, World.from_scenario(scn), centres)
    sep = metrics.separation(centres, scn.radius)
    i0 = metrics.settling_index(e_t, e_c)
    first, exits = metrics.band_crossings(e_t, e_c)
    after_t = e_t[i0:] if i0 is not None else None
    after_c = e_c[i0:] if i0 is not None else None
    after = None
    if after_t is not None:
        after = (float(after_t.max()), float(np.sqrt(np.mean(after_t**2))), float(after_c.max()))
    figures = _Figures(
        duration=float(times[-1] - times[0]) if len(times) else 0.0,
        ticks=int(len(times) - 1),
        settled_at=float(times[i0]) if i0 is not None else None,
        band_first=float(times[first]) if first is not None else None,
        band_exits=[float(times[k]) for k in exits[:BAND_EXITS_LISTED]],
        band_exit_count=len(exits),
        track_final=float(e_t[-1]),
        cons_final=float(e_c[-1]),
        after=after,
        min_clearance=float(clear.min()),
        min_separation=float(sep.min()) if N > 1 else math.inf,
        collisions=int((clear < 0).sum()),
        final_positions=positions[-1].tolist(),
        contacts=count_contacts(centres, scn),
        peaks=_peaks(scn, commands),
        outside=count_outside(centres, scn),
    )
    return _summary_keys(scn, mode, int(N), figures, extra)


class _BodyTally:
    """The bodies' figures over the rows added so far, as ``summarize`` computes them over a
    whole run: smallest clearance and separation, robot-ticks in collision, contacts by
    kind, robot-ticks outside the workspace (``SummaryStream`` and ``Judge`` both keep one)."""

    def __init__(self, scn, world: World) -> None:
        self.scn, self.world = scn, world
        self.clear = self.sep = math.inf
        self.collisions = self.outside = 0
        self.contacts = {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}

    def add(self, centres: np.ndarray) -> None:
        """Rows of body centres (T, N, 2)."""
        clear = _clearances(self.scn, self.world, centres)
        self.clear = min(self.clear, float(clear.min()))
        self.collisions += int((clear < 0).sum())
        if self.scn.n > 1:
            self.sep = min(self.sep, float(metrics.separation(centres, self.scn.radius).min()))
        for key, v in count_contacts(centres, self.scn).items():
            self.contacts[key] += v
        self.outside += count_outside(centres, self.scn)


@dataclass
class _Figures:
    """What summary.json says of a run's recorded rows (``summarize``, ``SummaryStream``).
    ``after``: (max tracking error, its rms, max consensus error) from settling on, or None."""

    duration: float
    ticks: int
    settled_at: float | None
    band_first: float | None  # the first time in the settling band
    band_exits: list[float]  # times it left the band after that (the first BAND_EXITS_LISTED)
    band_exit_count: int
    track_final: float
    cons_final: float
    after: tuple[float, float, float] | None
    min_clearance: float
    min_separation: float
    collisions: int
    final_positions: list
    contacts: dict[str, int]
    peaks: dict[str, float]
    outside: int = 0  # robot-ticks with the body centre outside the workspace


def _summary_keys(scn, mode: str, n: int, f: _Figures, extra: Mapping[str, Any] | None) -> dict:

    after = f.after
    return {
        "scenario": scn.name,
        "mode": mode,
        "warnings": list(scn.warnings),  # what the loader let run (scenario.Scenario.warnings)
        "robots": n,
        "duration_s": f.duration,
        "ticks": f.ticks,
        "planned_ticks": int(scn.ticks),
        "settling_time_s": f.settled_at,
        "settling": {
            "first_in_band_s": f.band_first,
            "band_exits_s": f.band_exits,
            "band_exit_count": f.band_exit_count,
        },
        **arrival.settle_figures(scn, f.settled_at),
        "lemma2_bound_s": metrics.lemma2_bound(initial_gradient_sum(scn), scn.params.xi2, scn.params.kappa),
        "tracking_error": {
            "final": f.track_final,
            "max_after_settling": after[0] if after is not None else None,
            "rms_after_settling": after[1] if after is not None else None,
        },
        "consensus_error": {
            "final": f.cons_final,
            "max_after_settling": after[2] if after is not None else None,
        },
        "min_clearance": f.min_clearance,
        # One robot has no pair: report the workspace diagonal, a distance nothing can exceed.
        "min_separation": f.min_separation if n > 1 else _diagonal(scn),
        "collisions": f.collisions,
        "final_positions": f.final_positions,
        "body": scn.body,
        "kinematics": scn.kinematics,
        "contacts": f.contacts,
        "outside_workspace": f.outside,
        "formation": [[float(d[0]), float(d[1])] for d in scn.formation],
        "formation_auto": scn.formation_auto,
        "formation_kind": scn.formation_kind,
        "formation_lags_s": list(scn.formation_lags),
        "formation_lanes_m": list(scn.formation_lanes),
        # the lanes' sideways shift along the path: [[s, delta m], ...] knots, [] for none
        "formation_shift": (
            []
            if scn.formation_shift is None
            else [[s, v] for s, v in zip(scn.formation_shift.times, scn.formation_shift.values, strict=True)]
        ),
        "formation_approach": scn.approach if scn.approach_plan is not None else "direct",
        # the swarm's centroid rides this far from U(t) (t = 0 for a trail): an automatic
        # formation beside a wall may need it (docs/model.md §8)
        "formation_mean_offset": _mean_offset(scn.formation),
        **f.peaks,
        **dict(extra or {}),
    }


def _mean_offset(formation) -> list[float]:
    """mean_i d_i as [x, y], a rounding of the mean-zero packings' centring written as 0."""
    d = np.asarray(formation, dtype=float).reshape(-1, 2)
    m = d.mean(axis=0) if len(d) else np.zeros(2)
    return [0.0 if abs(float(v)) < 1e-12 else float(v) for v in m]


def _clearances(scn, world: World, centres: np.ndarray) -> np.ndarray:
    """(K, N) clearance of each body: to the nearest obstacle, or with none to the nearest wall."""
    if world.m:
        return metrics.clearances(centres, world.obs_c, world.obs_r, scn.radius)
    # No obstacles: the workspace walls are the only thing to hit (docs/model.md).
    return (world.wall_h[None, None, :] - centres @ world.wall_n.T).min(axis=2)


class SummaryStream:
    """``summarize`` of rows fed one at a time (``add``), in memory that does not grow with the
    run (a recorder's summary of a long run): rows are folded in blocks of CHUNK by the same
    vectorised metrics, and only minima, maxima, sums and counts are kept. ``result`` has the
    keys ``summarize`` gives for the same rows; only the rms after settling is summed in
    another order (it may differ in its last bits). The last row's command is left out, as
    ``summarize`` is given one command fewer than rows; a row without a heading or a command
    drops the figures that need them from the whole summary (peak speed, turn rate)."""

    CHUNK = 256

    def __init__(self, scn, mode: str) -> None:
        self.scn, self.mode = scn, mode
        self.n = scn.n
        self.offsets = np.array(scn.formation, dtype=float).reshape(self.n, 2)
        self.world = World.from_scenario(scn)
        self.rows = 0
        self._block: list[tuple] = []  # (t, positions, target, headings or None)
        self._cmds: list = []  # commands of rows before the newest
        self._cmd_last = None
        self._no_cmds = False  # a row came without its command or heading
        self._first_t = self._last_t = 0.0
        self._last: tuple | None = None  # (positions, e_track, e_cons) of the newest row
        self._bodies = _BodyTally(scn, self.world)
        # from the row after the newest one over a settling threshold: its time, and the errors
        self._settled_at: float | None = None
        self._band_first: float | None = None
        self._band_exits: list[float] = []
        self._band_exit_count = 0
        self._band_prev = False  # the newest folded row was in the band
        self._after = [-math.inf, 0.0, 0, -math.inf]  # max e_track, sum e_track^2, rows, max e_cons
        self._peak = [-math.inf, -math.inf]  # speed (unicycle: |v|), |omega|

    def add(self, t: float, positions, target, headings=None, command=None) -> None:
        """One recorded row: time, positions (N, 2), the target U(t), headings (N,), the body
        commands (N, 2) applied from this row on."""
        if self.rows + len(self._block) == 0:
            self._first_t = float(t)
        if self._cmd_last is not None:
            self._cmds.append(self._cmd_last)
        self._cmd_last = None if command is None else np.array(command, dtype=float)
        if headings is None or command is None:
            self._no_cmds = True
        head = None if headings is None else np.array(headings, dtype=float)
        row = (float(t), np.array(positions, dtype=float), np.asarray(target, dtype=float), head)
        self._block.append(row)
        if len(self._block) >= self.CHUNK:
            self._fold()

    def _fold(self) -> None:
        if not self._block:
            return
        times = np.array([b[0] for b in self._block])
        pos = np.stack([b[1] for b in self._block])
        targets = np.stack([b[2] for b in self._block])
        heads = None if any(b[3] is None for b in self._block) else np.stack([b[3] for b in self._block])
        self._block = []
        offsets = arrival.offsets_at(self.scn, times)
        e_t = metrics.tracking_error(pos, offsets, targets)
        e_c = metrics.consensus_error(pos, offsets)
        self._bodies.add(body_centres(self.scn, pos, heads))
        ok = (e_t < metrics.SETTLE_TRACK) & (e_c < metrics.SETTLE_CONS)
        prev = np.concatenate([[self._band_prev], ok[:-1]])
        if self._band_first is None and ok.any():
            self._band_first = float(times[int(np.argmax(ok))])
        for k in np.flatnonzero(prev & ~ok):  # left the band (prev is False before the first entry)
            self._band_exit_count += 1
            if len(self._band_exits) < BAND_EXITS_LISTED:
                self._band_exits.append(float(times[k]))
        self._band_prev = bool(ok[-1])
        bad = np.flatnonzero(~ok)
        j = 0
        if len(bad):  # over a threshold: settling starts again after that row
            j = int(bad[-1]) + 1
            self._settled_at, self._after = None, [-math.inf, 0.0, 0, -math.inf]
        if j < len(times):
            if self._settled_at is None:
                self._settled_at = float(times[j])
            a = self._after
            a[0] = max(a[0], float(e_t[j:].max()))
            a[1] += float(np.sum(e_t[j:] ** 2))
            a[2] += len(times) - j
            a[3] = max(a[3], float(e_c[j:].max()))
        self.rows += len(times)
        self._last_t = float(times[-1])
        self._last = (pos[-1], float(e_t[-1]), float(e_c[-1]))
        if self._cmds:
            peaks = _peaks(self.scn, np.stack(self._cmds))
            self._cmds = []
            self._peak[0] = max(self._peak[0], peaks.get("peak_speed", -math.inf))
            self._peak[1] = max(self._peak[1], peaks.get("peak_turn_rate", -math.inf))

    def result(self, extra: Mapping[str, Any] | None = None) -> dict | None:
        """The summary keys of the rows so far (None before the first row)."""
        self._fold()
        if self._last is None:
            return None
        a = self._after
        after = None if self._settled_at is None else (a[0], math.sqrt(a[1] / a[2]), a[3])
        peaks: dict[str, float] = {}
        if not self._no_cmds and math.isfinite(self._peak[0]):
            peaks["peak_speed"] = self._peak[0]
            if self.scn.kinematics == "unicycle":
                peaks["peak_turn_rate"] = self._peak[1]
        figures = _Figures(
            duration=self._last_t - self._first_t,
            ticks=self.rows - 1,
            settled_at=self._settled_at,
            band_first=self._band_first,
            band_exits=list(self._band_exits),
            band_exit_count=self._band_exit_count,
            track_final=self._last[1],
            cons_final=self._last[2],
            after=after,
            min_clearance=self._bodies.clear,
            min_separation=self._bodies.sep,
            collisions=self._bodies.collisions,
            final_positions=self._last[0].tolist(),
            contacts=dict(self._bodies.contacts),
            peaks=peaks,
            outside=self._bodies.outside,
        )
        return _summary_keys(self.scn, self.mode, self.n, figures, extra)


class Judge:
    """The plant's figures of a run from its own bodies, tick by tick (docs/plant.md, "The
    judge"): robot-ticks in contact (``contacts``) and with the body centre outside the
    workspace, obstacle collisions, the smallest clearance and separation, and the fastest
    command the bodies moved with -- the definitions ``summarize`` uses, on the body poses
    the plant holds, not on what a recorder managed to hear. ``add`` takes the poses of
    each tick; they are folded in blocks of CHUNK (memory flat over the run)."""

    CHUNK = 64

    def __init__(self, scn) -> None:
        self.scn, self.n = scn, scn.n
        self.world = World.from_scenario(scn)
        self.k = -1  # the newest tick judged
        self._centres: list[np.ndarray] = []
        self._cmds: list[np.ndarray] = []
        self._bodies = _BodyTally(scn, self.world)
        self._peak = [-math.inf, -math.inf]  # speed (unicycle: |v|), |omega|

    def add(self, k: int, poses, applied=None) -> None:
        """The poses (N, 3: body centre, heading) of tick k, and the commands (N, 2) the
        bodies moved with over [t_k-1, t_k] (None at tick 0)."""
        self.k = int(k)
        self._centres.append(np.array(poses, dtype=float)[:, :2])
        if applied is not None:
            self._cmds.append(np.array(applied, dtype=float))
        if len(self._centres) >= self.CHUNK:
            self._fold()

    def _fold(self) -> None:
        if self._centres:
            self._bodies.add(np.stack(self._centres))
            self._centres = []
        if self._cmds:
            peaks = _peaks(self.scn, np.stack(self._cmds))
            self._cmds = []
            self._peak[0] = max(self._peak[0], peaks.get("peak_speed", -math.inf))
            self._peak[1] = max(self._peak[1], peaks.get("peak_turn_rate", -math.inf))

    def figures(self) -> dict[str, Any]:
        """summary.json's keys of the ticks judged so far (docs/summary.md)."""
        self._fold()
        out: dict[str, Any] = {
            "judged_ticks": self.k,
            "contacts": dict(self._bodies.contacts),
            "outside_workspace": self._bodies.outside,
            "collisions": self._bodies.collisions,
            "min_clearance": self._bodies.clear,
            "min_separation": self._bodies.sep if self.n > 1 else _diagonal(self.scn),
        }
        if math.isfinite(self._peak[0]):
            out["peak_speed"] = self._peak[0]
            if self.scn.kinematics == "unicycle":
                out["peak_turn_rate"] = self._peak[1]
        return out


def _peaks(scn, commands: np.ndarray | None) -> dict:
    """The fastest body command of the run (and turn rate, for unicycles)."""
    if commands is None or not len(commands):
        return {}
    c = np.asarray(commands, dtype=float).reshape(-1, 2)
    c = c[np.isfinite(c).all(axis=1)]
    if not len(c):
        return {}
    if scn.kinematics == "unicycle":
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


def update_summary(out_dir: Path, **keys: Any) -> dict[str, Any]:
    """The one composer of summary.json: ``simulate``, the monitor and the launcher each add
    their keys through it. ``keys`` are merged into the summary.json of ``out_dir`` (a new
    one when there is none), ``completed`` and the verdict are derived again from the whole
    (``judge_run``), and the file is written atomically. Returns what was written."""
    s = read_summary(out_dir) or {}
    s.update(keys)
    s.update(judge_run(s))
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


class Quantiles:
    """``percentiles`` of a stream of numbers (ms) in memory fixed at the start: counts in
    logarithmic bins REL wide from LO to HI in magnitude (so p50 and p99 are within REL/2 of
    np.percentile's, which they follow: linear between the two ranks; magnitudes below LO count
    as 0, above HI as HI), max, mean and count exact."""

    REL = 1e-3
    LO, HI = 1e-3, 1e7
    _LOG = math.log1p(REL)
    _NB = int(math.log(HI / LO) / _LOG) + 1

    PENDING = 1024  # bins counted in a Python list first, folded into ``counts`` in one call

    def __init__(self) -> None:
        self.counts = np.zeros(2 * self._NB + 1, dtype=np.int64)  # -HI .. 0 .. +HI
        self.samples = 0
        self.total = 0.0
        self.lo, self.hi = math.inf, -math.inf
        # a numpy element increment per value costs more than the bin's arithmetic
        self._pending: list[int] = []

    def add(self, v: float) -> None:
        v = float(v)
        a = abs(v)
        b = 0 if a < self.LO else min(self._NB, int(math.log(a / self.LO) / self._LOG) + 1)
        pending = self._pending
        pending.append(self._NB + (b if v >= 0 else -b))
        if len(pending) >= self.PENDING:
            self._fold()
        self.samples += 1
        self.total += v
        if v < self.lo:
            self.lo = v
        if v > self.hi:
            self.hi = v

    def _fold(self) -> None:
        if self._pending:
            np.add.at(self.counts, self._pending, 1)
            self._pending = []

    def extend(self, values: Iterable[float]) -> None:
        for v in values:
            self.add(v)

    def percentile(self, q: float) -> float | None:
        if not self.samples:
            return None
        self._fold()
        b = np.arange(-self._NB, self._NB + 1)
        centre = np.sign(b) * self.LO * np.exp((np.abs(b) - 0.5) * self._LOG)
        cum = np.cumsum(self.counts)
        rank = q / 100 * (self.samples - 1)
        lo, hi = math.floor(rank), math.ceil(rank)
        at = centre[np.searchsorted(cum, [lo, hi], side="right")]
        v_lo, v_hi = (float(v) for v in np.clip(at, self.lo, self.hi))
        return v_lo + (v_hi - v_lo) * (rank - lo)

    def figures(self) -> dict[str, Any]:
        """The keys of ``percentiles``."""
        if not self.samples:
            return {"p50": None, "p99": None, "samples": 0}
        return {
            "p50": self.percentile(50),
            "p99": self.percentile(99),
            "max": self.hi,
            "mean": self.total / self.samples,
            "samples": self.samples,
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
