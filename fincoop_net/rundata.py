"""One reader from a run log to arrays: what replay, the exports, the recovery analysis and a
resumed monitor all read a run through.

``load_run(path)`` reads ``run.fclog`` (docs/runlog.md) with runlog's resyncing reader into a
``RunData``: ticks sorted by k, robots in id order, NaN where a robot did not report, the
scenario from the log header (else the run directory's scenario.toml), events, the end record
and what the reader skipped; control points and body centres as docs/replay.md describes.
No plotting library is imported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.core import arrival, metrics
from fincoop_net.runlog import LogRead, RunLogError, find_log, iter_log

__all__ = [
    "SCENARIO_FILE",
    "ErrorSeries",
    "ReplayError",
    "RunData",
    "RunLogError",  # re-exported: callers catch it from here along with ReplayError
    "error_series",
    "load_run",
    "run_notes",
]

SCENARIO_FILE = "scenario.toml"  # the resolved scenario the launcher writes beside the log
_MAX_ROBOTS = 100_000  # a robot count beyond this in a record is damage, not a swarm
_DEFAULT_CONTROL_OFFSET = 0.05  # m: the scenario's robots.control_offset default


class ReplayError(ValueError):
    """A run that cannot be replayed or exported (no ticks, bad format, unwritable output); one line."""


@dataclass
class RunData:
    """A run as arrays, rebuilt from its log. K ticks, N robots; NaN where a robot did not report.

    ``ks`` and ``times`` (K,), ``positions`` (control points) and ``velocities`` (K, N, 2),
    ``targets`` and ``target_vel`` (K, 2), sorted by tick number k (a duplicated k keeps its
    first record). ``headings`` (K, N) in rad when the tick records carry them (NaN where a robot
    did not report), else None; ``centres`` the body centres. ``scenario`` is rebuilt from the
    header (or the run dir's scenario.toml; None when neither validates: the figures then fall
    back to the data's extent). ``held_positions`` (only with ``load_run(..., held=True)``): the
    positions exactly as recorded, a monitor's held value where a robot is listed missing.
    The skip counters are runlog's; ``malformed_records`` counts intact records whose content
    was unusable.
    """

    log_path: Path
    run_dir: Path
    header: dict[str, Any]
    scenario: Any  # fincoop_net.scenario.Scenario | None
    ks: np.ndarray
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    targets: np.ndarray
    target_vel: np.ndarray
    events: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    skipped_records: int = 0
    skipped_bytes: int = 0
    truncated_tail: bool = False
    tail_bytes: int = 0
    malformed_records: int = 0
    problems: list[str] = field(default_factory=list)
    headings: np.ndarray | None = None
    held_positions: np.ndarray | None = None
    scenario_source: str | None = None  # "header", the scenario.toml path, or None

    @property
    def n(self) -> int:
        return int(self.positions.shape[1])

    @property
    def k_count(self) -> int:
        return int(len(self.times))

    @property
    def name(self) -> str:
        if self.scenario is not None:
            return str(self.scenario.name)
        raw = self.header.get("scenario")
        for name in (self.header.get("swarm"), raw.get("name") if isinstance(raw, dict) else None):
            if isinstance(name, str) and name:
                return name
        return self.log_path.parent.name or "run"

    @property
    def mode(self) -> str:
        mode = self.header.get("mode")
        return mode if isinstance(mode, str) else "unknown mode"

    @property
    def radius(self) -> float | None:
        return float(self.scenario.radius) if self.scenario is not None else None

    def _raw_robots(self) -> dict[str, Any]:
        raw = self.header.get("scenario")
        robots = raw.get("robots") if isinstance(raw, dict) else None
        return robots if isinstance(robots, dict) else {}

    @property
    def kinematics(self) -> str:
        """The kinematics ("unicycle" or "single-integrator"): the scenario's, else the header's robots."""
        if self.scenario is not None:
            return str(getattr(self.scenario, "kinematics", "single-integrator"))
        k = self._raw_robots().get("kinematics")
        return k if k in ("unicycle", "single-integrator") else "single-integrator"

    @property
    def control_offset(self) -> float:
        """l, the unicycle's look-ahead from body centre to control point (m); 0 otherwise."""
        if self.kinematics != "unicycle":
            return 0.0
        if self.scenario is not None:
            return float(self.scenario.control_offset)
        v = self._raw_robots().get("control_offset", _DEFAULT_CONTROL_OFFSET)
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
        return float(v) if ok else _DEFAULT_CONTROL_OFFSET

    @property
    def oriented(self) -> bool:
        """The log carries a usable heading for at least one robot-tick."""
        return self.headings is not None and bool(np.isfinite(self.headings).any())

    @property
    def centres(self) -> np.ndarray:
        """Body centres (K, N, 2): pos - l (cos h, sin h) for a unicycle with headings, else pos.
        NaN where the robot did not report (or, for a unicycle, where its heading is unknown)."""
        l = self.control_offset
        h = self.headings
        if h is None or h.shape != self.positions.shape[:2]:
            return self.positions
        from fincoop_net.core.metrics import body_centres

        return body_centres(self.positions, h, l)

    @property
    def offsets(self) -> np.ndarray:
        """Formation offsets d_i (N, 2); zeros when the scenario is unknown or does not match N."""
        if self.scenario is not None and len(self.scenario.formation) == self.n:
            return np.asarray(self.scenario.formation, dtype=float).reshape(self.n, 2)
        return np.zeros((self.n, 2))

    @property
    def formation_auto(self) -> bool:
        """The offsets were packed automatically (a disk swarm given none, docs/model.md §8)."""
        return bool(self.scenario is not None and getattr(self.scenario, "formation_auto", False))

    @property
    def ticks_absent(self) -> int:
        """Tick numbers missing between the first and last surviving tick (lost or never recorded)."""
        if self.k_count == 0:
            return 0
        return int(self.ks[-1] - self.ks[0] + 1 - self.k_count)

    @property
    def damaged(self) -> bool:
        return bool(self.skipped_records or self.truncated_tail or self.malformed_records or not self.header)

    def damage_report(self) -> str | None:
        """One line saying what the reader skipped, or None for a clean log."""
        if not self.damaged:
            return None
        return f"damaged log {self.log_path}: " + ", ".join(self.damage_parts())

    def damage_parts(self) -> list[str]:
        """What was skipped, one phrase per kind of damage, ending with what was replayed."""
        parts = []
        if not self.header:
            parts.append("header lost")
        if self.skipped_records:
            parts.append(f"{self.skipped_records} corrupt region(s) skipped ({self.skipped_bytes} bytes)")
        if self.truncated_tail:
            parts.append(f"torn final record ({self.tail_bytes} bytes)")
        if self.malformed_records:
            parts.append(f"{self.malformed_records} unusable record(s) ignored")
        if self.ticks_absent:
            parts.append(f"{self.ticks_absent} tick(s) absent between k={self.ks[0]} and k={self.ks[-1]}")
        parts.append(f"replayed {self.k_count} tick(s)")
        return parts


def run_notes(run: RunData) -> list[str]:
    """At most two lines: what the reader skipped, and whether the run closed its log."""
    notes = []
    report = run.damage_report()
    if report:
        notes.append(report)
    if run.end is None:
        notes.append(f"{run.log_path}: no end record: the run did not finish or its last records were lost")
    return notes


# --------------------------------------------------------------------------- reading


def _num(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return math.nan
    try:
        return float(v)
    except OverflowError:
        return math.nan


def _vec2(v: Any) -> tuple[float, float]:
    if isinstance(v, list | tuple) and len(v) == 2:
        return _num(v[0]), _num(v[1])
    return math.nan, math.nan


def _rows(v: Any) -> np.ndarray | None:
    """An [[x, y] | None, ...] list as an (n, 2) float array (None -> NaN); None if not a list."""
    if not isinstance(v, list | tuple) or len(v) > _MAX_ROBOTS:
        return None
    try:  # fast path: a well-formed list of pairs
        arr = np.asarray(v, dtype=float)
        if arr.shape == (len(v), 2):
            return arr
    except (TypeError, ValueError):
        pass
    return np.array([_vec2(p) for p in v], dtype=float).reshape(len(v), 2)


def _scalars(v: Any) -> np.ndarray | None:
    """A [h | None, ...] list as an (n,) float array (anything not a number -> NaN)."""
    if not isinstance(v, list | tuple) or len(v) > _MAX_ROBOTS:
        return None
    try:
        arr = np.asarray(v, dtype=float)
        if arr.shape == (len(v),):
            return arr
    except (TypeError, ValueError):
        pass
    return np.array([_num(h) for h in v], dtype=float)


def _scenario_of(header: dict[str, Any], log: Path, problems: list[str]) -> tuple[Any, str | None]:
    """The scenario of the header; when that is lost or does not validate, the run dir's
    scenario.toml (the launcher's resolved copy); else None."""
    from fincoop_net.scenario import ScenarioError, from_dict

    raw = header.get("scenario")
    if isinstance(raw, dict):
        try:
            return from_dict(raw, f"{log}:header"), "header"
        except ScenarioError as e:
            problems.append(f"scenario in the header does not validate ({e.errors[0]}); drawing without it")
        except Exception as e:  # noqa: BLE001 - a log from another version must still replay
            problems.append(
                f"scenario in the header cannot be rebuilt ({type(e).__name__}); drawing without it"
            )
    beside = log.parent / SCENARIO_FILE
    if beside.is_file():
        from fincoop_net.scenario import load

        try:
            scn = load(beside)
        except Exception:  # noqa: BLE001 - an unreadable side file changes nothing
            return None, None
        if raw is not None and problems and problems[-1].endswith("drawing without it"):
            problems[-1] = problems[-1].replace("drawing without it", f"using {beside} instead")
        return scn, str(beside)
    return None, None


def load_run(path: str | Path, *, held: bool = False) -> RunData:
    """Read a run directory or a run log into arrays (see RunData). Raises RunLogError only when
    the file is not a run log at all (missing, empty, wrong magic); damage is reported, not raised.
    ``held``: also keep the positions as recorded (``held_positions``), held values included."""
    log = find_log(path)
    info = LogRead(path=str(log))
    ticks: dict[int, tuple] = {}
    events: list[dict[str, Any]] = []
    end: dict[str, Any] | None = None
    malformed = 0
    for rec in iter_log(log, into=info):
        if rec is info.header:
            continue
        kind = rec["kind"]
        if kind == "tick":
            k, t, pos = rec.get("k"), _num(rec.get("t")), _rows(rec.get("pos"))
            if isinstance(k, bool) or not isinstance(k, int) or not math.isfinite(t) or pos is None:
                malformed += 1
                continue
            if k not in ticks:  # a resumed monitor may repeat a tick: the first record wins
                ticks[k] = (
                    t,
                    _vec2(rec.get("target")),
                    _vec2(rec.get("target_vel")),
                    pos,
                    _rows(rec.get("vel")),
                    rec.get("missing"),
                    _scalars(rec.get("heading")),
                )
        elif kind == "event":
            t = _num(rec.get("t"))
            name = rec.get("event")
            if not math.isfinite(t) or not isinstance(name, str):
                malformed += 1
                continue
            detail = rec.get("detail")
            ev = {"t": t, "event": name, "detail": detail if isinstance(detail, dict) else {}}
            wall = _num(rec.get("wall"))
            if math.isfinite(wall):
                ev["wall"] = wall  # the monitor's wall clock at the event (recovery times)
            events.append(ev)
        elif kind == "end":
            end = rec
    header = info.header or {}
    problems = list(info.problems)
    n_header = header.get("robots")
    n = (
        n_header
        if isinstance(n_header, int) and not isinstance(n_header, bool) and 0 < n_header <= _MAX_ROBOTS
        else 0
    )
    n = max([n, *(len(v[3]) for v in ticks.values())])
    order = sorted(ticks)
    K = len(order)
    pos = np.full((K, n, 2), np.nan)
    vel = np.full((K, n, 2), np.nan)
    head = np.full((K, n), np.nan) if any(v[6] is not None for v in ticks.values()) else None
    for row, k in enumerate(order):
        _, _, _, p, v, missing, h = ticks[k]
        pos[row, : len(p)] = p
        if v is not None:
            m = min(len(v), n)
            vel[row, :m] = v[:m]
        if h is not None and head is not None:
            m = min(len(h), n)
            head[row, :m] = h[:m]
        if isinstance(missing, list | tuple):
            ids = [i for i in missing if isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n]
            pos[row, ids] = np.nan  # no fresh state: whatever the monitor held is not this tick's
            vel[row, ids] = np.nan
            if head is not None:
                head[row, ids] = np.nan
    held_pos = None
    if held:
        held_pos = np.full((K, n, 2), np.nan)
        for row, k in enumerate(order):
            p = ticks[k][3]  # the record's rows, untouched by the NaN marking above
            held_pos[row, : len(p)] = p
    events.sort(key=lambda e: e["t"])
    scenario, source = _scenario_of(header, log, problems)
    return RunData(
        log_path=log,
        run_dir=log.parent,
        header=header,
        scenario=scenario,
        ks=np.array(order, dtype=np.int64),
        times=np.array([ticks[k][0] for k in order], dtype=float),
        positions=pos,
        velocities=vel,
        targets=np.array([ticks[k][1] for k in order], dtype=float).reshape(K, 2),
        target_vel=np.array([ticks[k][2] for k in order], dtype=float).reshape(K, 2),
        events=events,
        end=end,
        skipped_records=info.skipped_records,
        skipped_bytes=info.skipped_bytes,
        truncated_tail=info.truncated_tail,
        tail_bytes=info.tail_bytes,
        malformed_records=malformed,
        problems=problems,
        headings=head,
        held_positions=held_pos,
        scenario_source=source,
    )


# --------------------------------------------------------------------------- metrics


@dataclass
class ErrorSeries:
    """docs/model.md §6 per tick, over the robots that reported in that tick (NaN where none did).

    Tracking and consensus are of the control points (what the law steers); ``clearance`` (the
    minimum robot-obstacle clearance, or robot-wall when the scenario has no obstacles;
    ``clearance_of`` says which, None when the scenario is unknown) and ``separation`` are of
    the bodies (radius r around each centre), as summary.json judges them.
    """

    times: np.ndarray
    tracking: np.ndarray
    consensus: np.ndarray
    clearance: np.ndarray
    separation: np.ndarray
    clearance_of: str | None
    settling_time: float | None
    settle_bound: float | None = None  # summary.json's settle_bound_s (core/arrival.py)


def error_series(run: RunData) -> ErrorSeries:
    K = run.k_count
    tracking, consensus = np.full(K, np.nan), np.full(K, np.nan)
    clearance, separation = np.full(K, np.nan), np.full(K, np.nan)
    scn, offsets = run.scenario, run.offsets
    if scn is not None and scn.formation_kind == "trail" and len(run.times):
        offsets = arrival.offsets_at(scn, run.times)  # (K, N, 2): turned with the target
    world = None
    if scn is not None:
        from fincoop_net.core.geometry import World

        world = World.from_scenario(scn)
    clearance_of = None if world is None else ("obstacles" if world.m else "walls")
    if K and run.n:
        centres = run.centres
        reported = np.isfinite(run.positions).all(axis=2)  # (K, N)
        patterns, inverse = np.unique(reported, axis=0, return_inverse=True)
        inverse = np.asarray(inverse).reshape(-1)
        for j, mask in enumerate(patterns):
            if not mask.any():
                continue
            rows = np.flatnonzero(inverse == j)
            P = run.positions[rows][:, mask]
            d = offsets[mask] if offsets.ndim == 2 else offsets[rows][:, mask]
            tracking[rows] = metrics.tracking_error(P, d, run.targets[rows])
            consensus[rows] = metrics.consensus_error(P, d)
            if world is not None:
                C = centres[rows][:, mask]
                if world.m:
                    clearance[rows] = metrics.clearances(C, world.obs_c, world.obs_r, world.radius).min(
                        axis=1
                    )
                else:  # the walls (already shrunk by r) are all there is to hit, as in summarize
                    clearance[rows] = (world.wall_h[None, None, :] - C @ world.wall_n.T).min(axis=(1, 2))
                separation[rows] = metrics.separation(C, world.radius)
    idx = metrics.settling_index(tracking, consensus) if K else None
    return ErrorSeries(
        times=run.times,
        tracking=tracking,
        consensus=consensus,
        clearance=clearance,
        separation=separation,
        clearance_of=clearance_of,
        settling_time=float(run.times[idx]) if idx is not None else None,
        settle_bound=None if scn is None else arrival.settle_figures(scn, None)["settle_bound_s"],
    )
