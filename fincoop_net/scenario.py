"""The TOML scenario: load, validate, built-ins (the format: docs/scenarios.md).

A scenario fixes everything a run needs: robots (radius, starts, graph, formation offsets
d_i of docs/model.md §1), the law's gains (``LawParams``), the target U(t), the box workspace W
and the disk obstacles. Loading is all or nothing: every problem found is reported at once,
one line each, as ``<file>: <key>: <what is wrong>``, and no partial Scenario escapes.

Defaults where the file is silent: ``name`` = file stem, ``description`` = "",
``duration`` = 40 s, ``rate`` = 100 Hz, ``robots.graph`` = "ring", no formation (d_i = 0),
no obstacles, the paper's gains for ``[algorithm]``; a disk body, single-integrator
kinematics facing U(0), and the built-in world (the ``Key`` entries below hold every
default of the robots' body/kinematics/sensing keys and of ``[world]``). ``radius``, ``initial``, ``[target]``
and ``[workspace]`` are required: they have no sensible default.

Geometric checks follow docs/model.md §2/§6: a start must lie strictly inside W ⊖ r and have
clearance ||x - o_k|| - ρ_k - r > 0 (the log barrier is infinite on the boundary); robots
must not overlap (||x_i - x_j|| >= 2r); obstacles are disjoint disks inside W; and the
point each robot is asked to reach, U(t) + d_i sampled over the run, must itself be a
collision-free spot for a robot (otherwise the barrier can never let it settle).
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from fincoop_net.core import graphs
from fincoop_net.core.params import (
    CONSENSUS,
    CONTROLLERS,
    ETAS,
    LAWS,
    ROBOT_ROWS,
    STALL_REMEDIES,
    LawParams,
    validate_params,
)
from fincoop_net.core.trajectories import KIND_KEYS, KINDS, Static, Trajectory, sample_path

DEFAULT_SCENARIO = "paper-ring5"
DEFAULT_DURATION = 40.0
DEFAULT_RATE = 100.0
MAX_TICKS = 10**8  # a run longer than this is a typo, not a plan
MAX_PATH_SAMPLES = 20001  # target-path check resolution cap (one sample per tick below it)
# The automatic formation keeps its slots' paths clear of obstacles at this many points of
# the run (a slot n x samples x obstacles array per packing round, at load).
FORMATION_PATH_SAMPLES = 1001

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

Vec = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be used. ``str(e)`` is one line per problem; ``e.errors`` lists them."""

    def __init__(self, errors: list[str] | str) -> None:
        self.errors = [errors] if isinstance(errors, str) else list(errors)
        super().__init__("\n".join(self.errors))


@dataclass(frozen=True)
class Obstacle:
    center: Vec
    radius: float


@dataclass(frozen=True)
class Workspace:
    min: Vec
    max: Vec

    def halfplanes(self) -> list[tuple[Vec, float]]:
        """The four walls as (n, h) with n^T x <= h and unit n (docs/model.md §2)."""
        return [
            ((1.0, 0.0), self.max[0]),
            ((-1.0, 0.0), -self.min[0]),
            ((0.0, 1.0), self.max[1]),
            ((0.0, -1.0), -self.min[1]),
        ]


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float
    rate: float
    radius: float
    initial: tuple[Vec, ...]
    graph: tuple[tuple[int, ...], ...]
    formation: tuple[Vec, ...]  # d_i, zeros when the file has none
    params: LawParams
    target: Trajectory
    workspace: Workspace
    obstacles: tuple[Obstacle, ...]
    body: str  # "disk" (radius r) or "point"
    kinematics: str  # "single-integrator" or "unicycle"
    max_turn_rate: float | None  # rad/s; None: unlimited
    control_offset: float  # m, the unicycle's look-ahead point
    headings: tuple[float, ...]  # rad, one per robot
    sensing_range: float  # m
    formation_auto: bool  # a disk swarm whose file gives no formation: offsets to be packed
    world_engine: str  # "builtin" or "irsim"
    sensing_delay_ticks: int
    max_command_age_ticks: int
    command_lead_ticks: int
    # Where it came from and the dict it was built from: not part of what the scenario *is*.
    source: str = field(default="<dict>", compare=False)
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    # What the loader noticed but let run (e.g. a target path through an obstacle): the
    # law keeps every robot clear, so the swarm follows as closely as it safely can.
    warnings: tuple[str, ...] = field(default=(), compare=False)

    @property
    def n(self) -> int:
        return len(self.initial)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def ticks(self) -> int:
        return round(self.duration * self.rate)


# ---------------------------------------------------------------------------------------------
# Error collection and typed readers. Each reader returns None after recording an error, so
# later checks that depend on the value can skip quietly instead of piling up noise.


class _Errors:
    def __init__(self, label: str) -> None:
        self.label = label
        self.items: list[str] = []
        self.warnings: list[str] = []

    def add(self, key: str, what: str) -> None:
        self.items.append(f"{self.label}: {key}: {what}")

    def warn(self, key: str, what: str) -> None:
        """A scenario that runs safely but cannot be followed exactly: kept, and said."""
        self.warnings.append(f"{self.label}: {key}: {what}")

    def raise_if_any(self) -> None:
        if self.items:
            raise ScenarioError(self.items)


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list | tuple):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return f"a {type(v).__name__}"


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _num(v: Any, key: str, errs: _Errors) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        errs.add(key, f"expected a number, got {_kind(v)} {_show(v)}")
        return None
    try:
        f = float(v)
    except OverflowError:
        errs.add(key, f"number out of range: {_show(v)}")
        return None
    if not math.isfinite(f):
        errs.add(key, f"must be a finite number, got {f!r}")
        return None
    return f


def _positive(v: Any, key: str, errs: _Errors) -> float | None:
    f = _num(v, key, errs)
    if f is not None and not f > 0:
        errs.add(key, f"must be > 0, got {_fmt(f)}")
        return None
    return f


def _pair(v: Any, key: str, errs: _Errors) -> Vec | None:
    if not isinstance(v, list | tuple) or len(v) != 2:
        errs.add(key, f"expected an [x, y] pair of numbers, got {_kind(v)} {_show(v)}")
        return None
    sub = _Errors(errs.label)
    xy = [_num(c, key, sub) for c in v]
    if sub.items:
        errs.add(key, f"expected an [x, y] pair of finite numbers, got {_show(v)}")
        return None
    return (xy[0], xy[1])  # type: ignore[return-value]


def _pairs(v: Any, key: str, errs: _Errors, *, nonempty: bool) -> tuple[Vec, ...] | None:
    if not isinstance(v, list | tuple):
        errs.add(key, f"expected an array of [x, y] pairs, got {_kind(v)} {_show(v)}")
        return None
    if nonempty and not v:
        errs.add(key, "must not be empty")
        return None
    out = [_pair(p, f"{key}[{i}]", errs) for i, p in enumerate(v)]
    if any(p is None for p in out):
        return None
    return tuple(out)  # type: ignore[arg-type]


def _table(d: dict, key: str, errs: _Errors, *, required: bool) -> dict | None:
    if key not in d:
        if required:
            errs.add(key, f"missing table [{key}]")
        return None
    v = d[key]
    if not isinstance(v, dict):
        errs.add(key, f"expected a table [{key}], got {_kind(v)} {_show(v)}")
        return None
    return v


def _check_keys(table: dict, allowed: tuple[str, ...], prefix: str, errs: _Errors) -> None:
    """Typo protection: every key must be one we know."""
    for k in table:
        if k in allowed:
            continue
        name = str(k)
        full = f"{prefix}.{name}" if prefix else name
        hint = difflib.get_close_matches(name, allowed, n=1)
        more = f"; did you mean {hint[0]}?" if hint else ""
        errs.add(full, f"unknown key {full} (expected one of: {', '.join(allowed)}{more})")


def _plain(v: Any) -> Any:
    """Deep copy into plain dict/list/scalars, so ``raw`` serialises to JSON and msgpack."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return copy.copy(v)


def _label(source: str) -> str:
    """What error messages call the scenario: the file name, or the built-in's tag."""
    if source.startswith("builtin:") or source.startswith("<"):
        return source
    return Path(source).name


def _default_name(source: str) -> str:
    if source.startswith("builtin:"):
        return source[len("builtin:") :]
    if source.startswith("<"):
        return "scenario"
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "-", Path(source).stem).strip("-.")
    return stem[:64] or "scenario"


# ---------------------------------------------------------------------------------------------
# The format, described once. Every key a scenario file may hold is one ``Key`` below; the
# loader reads and checks each value from its entry (type, bounds, choices, default) and
# ``schema()`` turns the same entries into a JSON Schema. What a key-by-key description
# cannot say (robots vs formation counts, a connected graph, geometry) is checked after.


@dataclass(frozen=True)
class Table:
    name: str
    doc: str
    required: bool = False
    array: bool = False  # an array of tables, [[name]]


@dataclass(frozen=True)
class Key:
    """One scenario key. ``default`` None with ``required`` False: absent is allowed and
    means "none" (or what ``doc`` says is derived). ``constraint`` is the human form of a
    ``pattern``, used in error messages."""

    table: str  # "" for the top level, else a Table name
    name: str
    type: str  # number | integer | string | numbers | pair | pairs | edges
    default: Any = None
    unit: str = ""
    doc: str = ""
    required: bool = False
    choices: tuple[str, ...] = ()
    gt: float | None = None  # value > gt
    ge: float | None = None  # value >= ge
    lt: float | None = None  # value < lt
    nonempty: bool = False  # arrays
    pattern: str = ""  # strings
    constraint: str = ""
    missing: str = ""  # the hint after "missing" when a required key is absent

    @property
    def path(self) -> str:
        return f"{self.table}.{self.name}" if self.table else self.name


_CONTROLLER_CHOICES = tuple(c for c in CONTROLLERS if c != "centralised")

TABLES = (
    Table("robots", "the robots: shape, starts, communication graph, formation, kinematics", required=True),
    Table("algorithm", "the law's gains and variants (core/params.py, docs/model.md §3)"),
    Table("target", "the target path U(t); which keys a kind takes: docs/scenarios.md", required=True),
    Table("workspace", "the box W every robot stays inside", required=True),
    Table("obstacles", "disk obstacles, disjoint and inside the workspace", array=True),
    Table("world", "the plant that moves the robots and what it reports"),
)

_P = "an [x, y] pair"
SPEC: tuple[Key, ...] = (
    # top level
    Key("", "name", "string", None, doc="the swarm's name (default: the file's stem)",
        pattern=_NAME_RE.pattern,
        constraint="1-64 letters, digits, '-', '_' or '.', starting with a letter or digit "
        "(it names the Zenoh key space fincoop/<name>/...)"),
    Key("", "description", "string", "", doc="what the scenario shows; its first line is listed"),
    Key("", "duration", "number", DEFAULT_DURATION, "s", "how long the run lasts", gt=0.0),
    Key("", "rate", "number", DEFAULT_RATE, "Hz", "control ticks per second", gt=0.0),
    # [robots]
    Key("robots", "radius", "number", None, "m", "the robots' disk radius r", required=True, gt=0.0,
        missing="the robots' disk radius"),
    Key("robots", "initial", "pairs", None, "m", "one [x, y] start per robot; their count is N",
        required=True, nonempty=True, missing="one [x, y] start per robot"),
    Key("robots", "graph", "string", "ring", doc="a named communication graph (or give edges)",
        choices=tuple(graphs.NAMED)),
    Key("robots", "edges", "edges", None, doc="the communication graph as [i, j] robot pairs "
        "(instead of graph)"),
    Key("robots", "formation", "pairs", None, "m", "one offset d_i per robot: robot i tracks U(t) + d_i "
        "(default: none)"),
    Key("robots", "max_speed", "number", None, "m/s", "saturates ||x'|| (absent: no limit)", gt=0.0),
    Key("robots", "body", "string", "disk", doc="the robots' shape: a disk of radius r, or a point",
        choices=("disk", "point")),
    Key("robots", "kinematics", "string", "single-integrator",
        doc="x' = u (single-integrator), or a unicycle steered through a point control_offset ahead",
        choices=("single-integrator", "unicycle")),
    Key("robots", "max_turn_rate", "number", None, "rad/s",
        "a unicycle's turn-rate limit (absent: unlimited)", gt=0.0),
    Key("robots", "control_offset", "number", 0.05, "m",
        "distance ahead of a unicycle's axle of the point the law steers", gt=0.0),
    Key("robots", "headings", "numbers", None, "rad",
        "one start heading per robot (default: each faces the target at t = 0)"),
    Key("robots", "sensing_range", "number", 1.0, "m", "how far a robot senses obstacles and other robots",
        gt=0.0),
    # [algorithm]: LawParams' fields (robots.max_speed aside); cross-field rules in validate_params
    Key("algorithm", "xi1", "number", LawParams.xi1, doc="consensus (sliding-mode) gain", gt=0.0),
    Key("algorithm", "xi2", "number", LawParams.xi2, doc="finite-time gradient gain", gt=0.0),
    Key("algorithm", "kappa", "number", LawParams.kappa, doc="finite-time exponent", gt=0.0, lt=1.0),
    Key("algorithm", "q", "number", LawParams.q, doc="tracking weight in f_i = q ||x - d_i - U||^2", gt=0.0),
    Key("algorithm", "c0", "number", LawParams.c0, doc="barrier parameter c(0) (at most c_max)", gt=0.0),
    Key("algorithm", "c_growth", "number", LawParams.c_growth, "1/s", "gamma in c(t) = c0 exp(gamma t)",
        ge=0.0),
    Key("algorithm", "c_max", "number", LawParams.c_max, doc="cap of c(t)", gt=0.0),
    Key("algorithm", "tau", "number", LawParams.tau, doc="fraction-to-boundary factor", ge=0.5, lt=1.0),
    Key("algorithm", "consensus", "string", LawParams.consensus, doc="the consensus term", choices=CONSENSUS),
    Key("algorithm", "phi", "number", LawParams.phi, doc="boundary-layer width for sat (0: follow the delay)",
        ge=0.0),
    Key("algorithm", "law", "string", LawParams.law, doc="paper: z_j(t - delay) as received; robust: "
        "time-aligned", choices=LAWS),
    Key("algorithm", "eta", "string", LawParams.eta, doc="the finite-time term", choices=ETAS),
    Key("algorithm", "controller", "string", LawParams.controller, doc="the law a robot runs",
        choices=_CONTROLLER_CHOICES),
    Key("algorithm", "K", "number", LawParams.K, "1/s", "gain of the projected-goal baseline", gt=0.0),
    Key("algorithm", "robot_rows", "string", LawParams.robot_rows, doc="sensed robots' rows: in the barrier "
        "and the step (barrier) or the step only (step), docs/model.md §8", choices=ROBOT_ROWS),
    Key("algorithm", "right_hand", "number", LawParams.right_hand, "rad", "turn of the robot rows' barrier "
        "normals: robots meeting head on pass on their right (docs/model.md §8)", gt=-1.5, lt=1.5),
    Key("algorithm", "stall_remedy", "string", LawParams.stall_remedy, doc="a robot stopped by another's "
        "row slides past it to the right (right-hand) or stays (none), docs/model.md §8",
        choices=STALL_REMEDIES),
    # [target]: which of these a kind requires or allows is KIND_KEYS (core/trajectories.py)
    Key("target", "kind", "string", None, doc="the kind of path", required=True, choices=tuple(KINDS),
        missing=f"one of: {', '.join(KINDS)}"),
    Key("target", "point", "pair", None, "m", "static: where the target stays"),
    Key("target", "start", "pair", None, "m", "line: U(0)"),
    Key("target", "velocity", "pair", None, "m/s", "line: U'"),
    Key("target", "center", "pair", None, "m", "circle, lemniscate: the centre"),
    Key("target", "radius", "number", None, "m", "circle, lemniscate: the size", gt=0.0),
    Key("target", "omega", "number", None, "rad/s", "circle, lemniscate: angular rate"),
    Key("target", "phase", "number", None, "rad", "circle, lemniscate: angle at t = 0"),
    Key("target", "points", "pairs", None, "m", "waypoints: the points, visited in order", nonempty=True),
    Key("target", "times", "numbers", None, "s", "waypoints: when each point is reached, increasing",
        nonempty=True),
    # [workspace]
    Key("workspace", "min", "pair", None, "m", "lower-left corner", required=True,
        missing="need min = [x, y] and max = [x, y]"),
    Key("workspace", "max", "pair", None, "m", "upper-right corner", required=True,
        missing="need min = [x, y] and max = [x, y]"),
    # [[obstacles]]
    Key("obstacles", "center", "pair", None, "m", "the disk's centre", required=True,
        missing="an obstacle needs center = [x, y] and radius"),
    Key("obstacles", "radius", "number", None, "m", "the disk's radius", required=True, gt=0.0,
        missing="an obstacle needs center = [x, y] and radius"),
    # [world]
    Key("world", "engine", "string", "builtin", doc="the plant that moves the robots",
        choices=("builtin", "irsim")),
    Key("world", "sensing_delay_ticks", "integer", 0, "ticks", "how many ticks old the world's sensing is",
        ge=0),
    Key("world", "max_command_age_ticks", "integer", 0, "ticks", "the oldest command the world still applies",
        ge=0),
    Key("world", "command_lead_ticks", "integer", 0, "ticks",
        "realtime: how many ticks ahead of its pose each robot plans its command", ge=0),
)  # fmt: skip

KEYS: dict[str, Key] = {k.path: k for k in SPEC}


def table_keys(table: str) -> tuple[str, ...]:
    """The key names a table takes ("" for the top level: its keys and the tables)."""
    own = tuple(k.name for k in SPEC if k.table == table)
    return own + tuple(t.name for t in TABLES) if table == "" else own


def _interval(k: Key) -> str:
    lo = "" if k.gt is None and k.ge is None else ("(" if k.gt is not None else "[")
    lo_v = k.gt if k.gt is not None else k.ge
    if k.lt is not None and lo:
        return f"in {lo}{_fmt(lo_v)}, {_fmt(k.lt)})"
    if k.lt is not None:
        return f"< {_fmt(k.lt)}"
    return f"> {_fmt(k.gt)}" if k.gt is not None else f">= {_fmt(k.ge)}"


def _in_bounds(k: Key, f: float, path: str, errs: _Errors) -> bool:
    ok = (k.gt is None or f > k.gt) and (k.ge is None or f >= k.ge) and (k.lt is None or f < k.lt)
    if not ok:
        errs.add(path, f"must be {_interval(k)}, got {_fmt(f)}")
    return ok


def _value(k: Key, v: Any, path: str, errs: _Errors) -> Any:
    """``v`` checked against ``k``'s type, choices and bounds; None after recording an error."""
    if k.type == "number":
        f = _num(v, path, errs)
        return f if f is not None and _in_bounds(k, f, path, errs) else None
    if k.type == "integer":
        if isinstance(v, bool) or not isinstance(v, int):
            errs.add(path, f"expected an integer, got {_kind(v)} {_show(v)}")
            return None
        return v if _in_bounds(k, v, path, errs) else None
    if k.type == "string":
        if not isinstance(v, str):
            errs.add(path, f"expected a string, got {_kind(v)} {_show(v)}")
            return None
        if k.choices and v not in k.choices:
            errs.add(path, f"must be one of {', '.join(k.choices)}, got {_show(v)}")
            return None
        if k.pattern and not re.match(k.pattern, v):
            errs.add(path, f"must be {k.constraint}, got {_show(v)}")
            return None
        return v
    if k.type == "pair":
        return _pair(v, path, errs)
    if k.type in ("pairs", "numbers", "edges"):
        what = {"pairs": "[x, y] pairs", "numbers": "numbers", "edges": "[i, j] robot pairs"}[k.type]
        if not isinstance(v, list | tuple):
            errs.add(path, f"expected an array of {what}, got {_kind(v)} {_show(v)}")
            return None
        if k.nonempty and not v:
            errs.add(path, "must not be empty")
            return None
        if k.type == "pairs":
            out = [_pair(p, f"{path}[{i}]", errs) for i, p in enumerate(v)]
        elif k.type == "numbers":
            out = [_num(x, f"{path}[{i}]", errs) for i, x in enumerate(v)]
        else:
            out = [_edge(e, f"{path}[{i}]", errs) for i, e in enumerate(v)]
        return None if any(x is None for x in out) else tuple(out)
    raise AssertionError(f"unknown key type {k.type!r}")  # pragma: no cover - a bug in SPEC


def _edge(e: Any, path: str, errs: _Errors) -> tuple[int, int] | None:
    if (
        not isinstance(e, list | tuple)
        or len(e) != 2
        or any(isinstance(x, bool) or not isinstance(x, int) for x in e)
    ):
        errs.add(path, f"expected an [i, j] pair of robot indices (integers), got {_show(e)}")
        return None
    return (e[0], e[1])


def _read_table(
    table: dict | None,
    name: str,
    errs: _Errors,
    *,
    prefix: str | None = None,
    only: tuple[str, ...] = (),
    check: bool = True,
) -> dict[str, Any]:
    """Every SPEC key of table ``name`` read from ``table``: {key: value}, the default when
    absent, None after an error (the error recorded) or when absent without a default.
    Unknown keys are errors unless ``check`` is off. ``only`` narrows the keys (a target
    kind's), ``prefix`` names the table in messages (``obstacles[2]``)."""
    prefix = name if prefix is None else prefix
    keys = [k for k in SPEC if k.table == name and (not only or k.name in only)]
    if table is None:
        return {k.name: (None if k.required else k.default) for k in keys}
    if check:
        allowed = tuple(k.name for k in keys) if only else table_keys(name)
        _check_keys(table, allowed, prefix, errs)
    out: dict[str, Any] = {}
    for k in keys:
        path = f"{prefix}.{k.name}" if prefix else k.name
        if k.name in table:
            out[k.name] = _value(k, table[k.name], path, errs)
        else:
            if k.required:
                errs.add(path, f"missing ({k.missing or k.doc})")
            out[k.name] = None if k.required else k.default
    return out


def _face_target(target: Trajectory | None, initial: tuple[Vec, ...]) -> tuple[float, ...] | None:
    """Each robot's heading towards U(0); 0.0 for a robot already there."""
    if target is None:
        return None
    try:
        (ux, uy), _ = target.at(0.0)
    except (ValueError, OverflowError, ArithmeticError):
        return None
    return tuple(0.0 if (ux, uy) == (x, y) else math.atan2(uy - y, ux - x) for x, y in initial)


# ---------------------------------------------------------------------------------------------
# The JSON Schema (draft 2020-12), generated from SPEC and TABLES


def _key_schema(k: Key) -> dict[str, Any]:
    num: dict[str, Any] = {"type": "number"}
    pair = {"type": "array", "items": num, "minItems": 2, "maxItems": 2}
    if k.type in ("number", "integer"):
        s: dict[str, Any] = {"type": k.type}
        if k.gt is not None:
            s["exclusiveMinimum"] = k.gt
        if k.ge is not None:
            s["minimum"] = k.ge
        if k.lt is not None:
            s["exclusiveMaximum"] = k.lt
    elif k.type == "string":
        s = {"type": "string"}
        if k.choices:
            s["enum"] = list(k.choices)
        if k.pattern:
            s["pattern"] = k.pattern
    elif k.type == "pair":
        s = pair
    elif k.type in ("pairs", "numbers", "edges"):
        item = {
            "pairs": pair,
            "numbers": num,
            "edges": {**pair, "items": {"type": "integer", "minimum": 0}},
        }[k.type]
        s = {"type": "array", "items": item}
        if k.nonempty:
            s["minItems"] = 1
    else:  # pragma: no cover - a bug in SPEC
        raise AssertionError(k.type)
    doc = k.doc + (f" [{k.unit}]" if k.unit else "")
    s["description"] = doc
    if k.default is not None:
        s["default"] = k.default
    return s


def _object_schema(table: str) -> dict[str, Any]:
    keys = [k for k in SPEC if k.table == table]
    return {
        "type": "object",
        "properties": {k.name: _key_schema(k) for k in keys},
        "required": [k.name for k in keys if k.required],
        "additionalProperties": False,
    }


def schema() -> dict[str, Any]:
    """The scenario format as a JSON Schema (draft 2020-12). Type, range and key-name checks
    only: what it cannot say (counts that must match N, a connected graph, geometry), the
    loader checks; a file the loader accepts always passes the schema."""
    top = _object_schema("")
    for t in TABLES:
        obj = _object_schema(t.name)
        obj["description"] = t.doc
        if t.name == "robots":
            obj["not"] = {"required": ["graph", "edges"]}
        if t.name == "target":
            obj["allOf"] = [
                {
                    "if": {"properties": {"kind": {"const": kind}}, "required": ["kind"]},
                    "then": {
                        "required": ["kind", *req],
                        "propertyNames": {"enum": ["kind", *req, *opt]},
                    },
                }
                for kind, (req, opt) in KIND_KEYS.items()
            ]
        top["properties"][t.name] = {"type": "array", "items": obj, "description": t.doc} if t.array else obj
        if t.required:
            top["required"].append(t.name)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://fincoop-net/scenario.schema.json",
        "title": "fincoop-net scenario",
        "description": "A scenario file (TOML) of fincoop-net; docs/scenarios.md explains every key.",
        **top,
    }


# ---------------------------------------------------------------------------------------------
# Sections: SPEC has read and checked each value; these build the objects and check what
# one key alone cannot say.


def _parse_params(alg: dict | None, max_speed: float | None, errs: _Errors) -> LawParams | None:
    """[algorithm] onto LawParams fields, plus robots.max_speed; validate_params on the result."""
    n_before = len(errs.items)
    kw: dict[str, Any] = {}
    if alg is not None:
        alg = dict(alg)
        if "max_speed" in alg:
            errs.add("algorithm.max_speed", "belongs in [robots] (robots.max_speed), not [algorithm]")
            del alg["max_speed"]
        if alg.get("controller") == "centralised":
            errs.add(
                "algorithm.controller",
                "'centralised' is a whole-swarm reference solver for `fincoop bench`, "
                "not a law robots can run",
            )
            del alg["controller"]
        values = _read_table(alg, "algorithm", errs)
        kw = {k: v for k, v in values.items() if k in alg and v is not None}
    if max_speed is not None:
        kw["max_speed"] = max_speed
    # validate_params only reads attributes: check a stand-in holding the well-typed values
    # (defaults for the rest), so its "field: msg" lines map onto our keys one by one (its
    # cross-field rules, and any rule SPEC would have missed).
    trial = SimpleNamespace(**{f.name: f.default for f in fields(LawParams)} | kw)
    for p in validate_params(trial):  # type: ignore[arg-type]
        fname, _, msg = p.partition(": ")
        key = "robots.max_speed" if fname == "max_speed" else f"algorithm.{fname}"
        errs.add(key, msg or p)
    if len(errs.items) > n_before:
        return None
    try:
        return LawParams(**kw)
    except (ValueError, TypeError) as e:  # a rule validate_params did not report
        errs.add("algorithm", str(e))
        return None


def _parse_target(tgt: dict | None, errs: _Errors) -> Trajectory | None:
    if tgt is None:
        return None
    kind = _read_table(tgt, "target", errs, only=("kind",), check=False) if "kind" in tgt else None
    if kind is None:
        errs.add("target.kind", f"missing (one of: {', '.join(KINDS)})")
        return None
    kind = kind["kind"]
    if kind is None:
        return None
    required, optional = KIND_KEYS[kind]
    n_before = len(errs.items)
    kw = _read_table(tgt, "target", errs, only=("kind", *required, *optional))
    del kw["kind"]
    for k in required:
        if k not in tgt:
            errs.add(f"target.{k}", f"missing (a {kind} target needs: {', '.join(required)})")
    if kind == "waypoints" and kw.get("points") is not None and kw.get("times") is not None:
        pts, ts = kw["points"], kw["times"]
        if len(pts) != len(ts):
            errs.add("target.times", f"has {len(ts)} entries for {len(pts)} points (need one time per point)")
        for i in range(1, len(ts)):
            if not ts[i] > ts[i - 1]:
                errs.add(
                    f"target.times[{i}]",
                    f"times must increase strictly, got {_fmt(ts[i - 1])} then {_fmt(ts[i])}",
                )
                break
    if len(errs.items) > n_before:
        return None
    for k, default in optional.items():
        if kw.get(k) is None:
            kw[k] = default
    return KINDS[kind](**kw)


def _parse_workspace(ws: dict | None, errs: _Errors) -> Workspace | None:
    if ws is None:
        return None
    v = _read_table(ws, "workspace", errs)
    lo, hi = v["min"], v["max"]
    if lo is None or hi is None:
        return None
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        errs.add("workspace", f"min must be < max in both coordinates, got min {list(lo)} max {list(hi)}")
        return None
    return Workspace(lo, hi)


def _parse_obstacles(d: dict, errs: _Errors) -> tuple[Obstacle, ...] | None:
    if "obstacles" not in d:
        return ()
    obs = d["obstacles"]
    if not isinstance(obs, list | tuple):
        errs.add("obstacles", f"expected an array of tables [[obstacles]], got {_kind(obs)} {_show(obs)}")
        return None
    out: list[Obstacle | None] = []
    for k, o in enumerate(obs):
        key = f"obstacles[{k}]"
        if not isinstance(o, dict):
            errs.add(key, f"expected a table with center and radius, got {_kind(o)} {_show(o)}")
            out.append(None)
            continue
        v = _read_table(o, "obstacles", errs, prefix=key)
        c, r = v["center"], v["radius"]
        out.append(Obstacle(c, r) if c is not None and r is not None else None)
    if any(o is None for o in out):
        return None
    return tuple(out)  # type: ignore[arg-type]


def _parse_graph(
    robots: dict, v: dict[str, Any], n: int | None, errs: _Errors
) -> tuple[tuple[int, ...], ...] | None:
    if "graph" in robots and "edges" in robots:
        errs.add(
            "robots.graph", 'give either graph = "ring|path|complete" or edges = [[i, j], ...], not both'
        )
        return None
    if "edges" in robots:
        key = "robots.edges"
        if v["edges"] is None or n is None:
            return None
        try:
            g = graphs.from_edges(n, [list(e) for e in v["edges"]])
        except ValueError as e:
            errs.add(key, str(e))
            return None
    else:
        key = "robots.graph"
        if v["graph"] is None or n is None:
            return None
        g = graphs.NAMED[v["graph"]](n)
    lost = graphs.unreachable(g)
    if lost:
        errs.add(key, f"the graph is not connected: robot(s) {lost[:10]} cannot be reached from robot 0")
        return None
    return g


# ---------------------------------------------------------------------------------------------
# Geometry


def _check_obstacles(ws: Workspace, obs: tuple[Obstacle, ...], errs: _Errors, r: float | None = None) -> bool:
    """Inside the workspace and disjoint (errors); a gap a robot of radius r cannot pass
    (a warning: two such disks act as one wall, and a pocket between them can trap a robot)."""
    ok = True
    for k, o in enumerate(obs):
        (x, y), rho = o.center, o.radius
        if x - rho < ws.min[0] or x + rho > ws.max[0] or y - rho < ws.min[1] or y + rho > ws.max[1]:
            errs.add(
                f"obstacles[{k}]",
                f"is not inside the workspace (center {list(o.center)}, radius {_fmt(rho)})",
            )
            ok = False
        for j in range(k):
            gap = math.dist(o.center, obs[j].center) - rho - obs[j].radius
            if gap <= 0:
                errs.add(
                    f"obstacles[{k}]", f"overlaps obstacle {j} (gap {_fmt(gap)}); obstacles must be disjoint"
                )
                ok = False
            elif r is not None and gap <= 2 * r:
                errs.warn(
                    f"obstacles[{k}]",
                    f"gap {_fmt(gap)} to obstacle {j} is no wider than a robot (2 radius = {_fmt(2 * r)}): "
                    "robots cannot pass between them",
                )
    return ok


def position_problems(r: float, p: Vec, ws: Workspace, obs: tuple[Obstacle, ...]) -> list[str]:
    """Why a robot of radius ``r`` cannot be at ``p``: outside the workspace shrunk by r, or
    inside / touching an obstacle (the barrier needs a positive slack). Empty if it can."""
    (x, y), out = p, []
    lo = (ws.min[0] + r, ws.min[1] + r)
    hi = (ws.max[0] - r, ws.max[1] - r)
    if not (lo[0] < x < hi[0] and lo[1] < y < hi[1]):
        out.append(
            f"starts at {[x, y]}, outside the workspace shrunk by the radius "
            f"(x in ({_fmt(lo[0])}, {_fmt(hi[0])}), y in ({_fmt(lo[1])}, {_fmt(hi[1])}))"
        )
    for k, o in enumerate(obs):
        c = math.dist((x, y), o.center) - o.radius - r
        if c < 0:
            out.append(f"starts inside obstacle {k} (clearance {_fmt(c)})")
        elif c == 0:
            out.append(f"touches obstacle {k} (clearance 0)")
    return out


class _PointGrid:
    """Points by grid cell of side ``side``: ``near(q)`` yields every point that can be less
    than ``side`` from q (those of the 3 x 3 cells around q's), so that checking thousands of
    robots needs no N x N comparison. A point whose cell index overflows goes to a list that
    every query yields too; so does every point for a side below 1e-150, where a distance's
    square underflows and points far apart in cells compute as close (as the matrix did)."""

    def __init__(self, side: float) -> None:
        self.side = side * (1.0 + 1e-9)  # a pair just under ``side`` apart never rounds 2 cells apart
        self.tiny = not side >= 1e-150
        self.cells: dict[tuple[int, int], list[tuple[int, Vec]]] = {}
        self.odd: list[tuple[int, Vec]] = []

    def _cell(self, q: Vec) -> tuple[int, int] | None:
        if self.tiny:
            return None
        fx, fy = q[0] / self.side, q[1] / self.side
        return (math.floor(fx), math.floor(fy)) if math.isfinite(fx) and math.isfinite(fy) else None

    def add(self, q: Vec, i: int = -1) -> None:
        """Point q, with its index i (for the caller; -1: none)."""
        c = self._cell(q)
        (self.odd if c is None else self.cells.setdefault(c, [])).append((i, q))

    def near(self, q: Vec) -> Iterator[tuple[int, Vec]]:
        c = self._cell(q)
        if c is None:
            for members in self.cells.values():
                yield from members
        else:
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    yield from self.cells.get((c[0] + dx, c[1] + dy), ())
        yield from self.odd


def _close_pairs(pts: tuple[Vec, ...], limit: float) -> list[tuple[int, int, float]]:
    """Every pair i < j of points less than ``limit`` apart, with their distance, in (i, j)
    order (a non-finite point is near nothing)."""
    grid, out = _PointGrid(limit), []
    for j, (x, y) in enumerate(pts):
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        for i, (xi, yi) in grid.near((x, y)):
            ex, ey = xi - x, yi - y
            d = math.sqrt(ex * ex + ey * ey)
            if d < limit:
                out.append((i, j, d))
        grid.add((x, y), j)
    out.sort()
    return out


def _check_starts(
    r: float, xs: tuple[Vec, ...], ws: Workspace, obs: tuple[Obstacle, ...], errs: _Errors
) -> None:
    for i, x in enumerate(xs):
        for what in position_problems(r, x, ws, obs):
            errs.add(f"robots.initial[{i}]", what)
    for i, j, d in _close_pairs(xs, 2 * r):
        errs.add(
            f"robots.initial[{j}]",
            f"overlaps robot {i} (centres {_fmt(d)} apart, need >= 2 radius = {_fmt(2 * r)})",
        )


def _check_formation(r: float, ds: tuple[Vec, ...], errs: _Errors) -> None:
    for i, j, d in _close_pairs(ds, 2 * r):
        errs.warn(
            f"robots.formation[{j}]",
            f"offset is {_fmt(d)} from offset {i}; robots at their spots would overlap "
            f"(>= 2 radius = {_fmt(2 * r)} keeps them apart; the law has no robot-robot constraint)",
        )


def _check_target_path(
    traj: Trajectory,
    duration: float,
    ticks: int,
    r: float,
    offsets: tuple[Vec, ...],
    ws: Workspace,
    obs: tuple[Obstacle, ...],
    errs: _Errors,
) -> None:
    """Warn where a spot U(t) + d_i a robot is sent to is not collision-free for radius r.

    Not an error: the barrier keeps the robot clear whatever the target does, so such a
    run is safe; the swarm only lags while the spot is out of reach (and may settle after)."""
    n = max(2, min(ticks + 1, MAX_PATH_SAMPLES))
    try:
        path = np.asarray(sample_path(traj, duration, n), dtype=float)
    except (ValueError, OverflowError, ArithmeticError) as e:
        errs.add("target", f"path cannot be evaluated over the {_fmt(duration)} s run: {e}")
        return
    ts = np.linspace(0.0, duration, n)
    uniq = sorted(set(offsets))
    lo = np.array([ws.min[0] + r, ws.min[1] + r])
    hi = np.array([ws.max[0] - r, ws.max[1] - r])
    with np.errstate(all="ignore"):
        for d in uniq:
            what = "path" if d == (0.0, 0.0) else f"path + formation[{offsets.index(d)}]"
            q = path + np.asarray(d)
            if not np.isfinite(q).all():
                errs.add("target", f"{what} leaves the range of finite numbers during the run")
                continue
            slack = np.minimum(q - lo, hi - q).min(axis=1)
            t_bad = int(np.argmin(slack))
            if slack[t_bad] <= 0:
                errs.warn(
                    "target",
                    f"{what} leaves the workspace shrunk by the radius (at t = {_fmt(ts[t_bad])} s it is at "
                    f"[{_fmt(q[t_bad, 0])}, {_fmt(q[t_bad, 1])}])",
                )
            for k, o in enumerate(obs):
                gap = np.hypot(q[:, 0] - o.center[0], q[:, 1] - o.center[1]) - o.radius
                i = int(np.argmin(gap))
                if gap[i] <= r:
                    errs.warn(
                        "target",
                        f"{what} comes within {_fmt(gap[i])} of obstacle {k} (at t = {_fmt(ts[i])} s); "
                        f"a robot of radius {_fmt(r)} needs more than {_fmt(r)}: it stays clear and "
                        "lags there",
                    )


def _check_target_speed(traj: Trajectory, duration: float, ticks: int, vmax: float, errs: _Errors) -> None:
    """Warn when the target moves at least as fast as the robots may: every robot tracks
    U(t) + d_i, so it needs the target's speed, and where the target is as fast as the limit
    the swarm falls behind (a run that ends so never settles). Sampled at the ticks (at
    most MAX_PATH_SAMPLES)."""
    n = max(2, min(ticks + 1, MAX_PATH_SAMPLES))
    ts = np.linspace(0.0, duration, n)
    with np.errstate(all="ignore"):
        try:
            speed = np.array([math.hypot(*traj.at(float(t))[1]) for t in ts])
        except (ValueError, OverflowError, ArithmeticError):
            return  # _check_target_path reports a path that cannot be evaluated
    k = int(np.argmax(speed))
    if speed[k] >= vmax:
        errs.warn(
            "robots.max_speed",
            f"{_fmt(vmax)} m/s, but the target moves at up to {_fmt(speed[k])} m/s (at t = {_fmt(ts[k])} s): "
            "the robots fall behind wherever it is that fast, and a run that ends so never settles",
        )


# ---------------------------------------------------------------------------------------------
# Building


def _build(d: Any, source: str) -> Scenario:
    errs = _Errors(_label(source))
    if not isinstance(d, dict):
        errs.add("(top level)", f"expected a table, got {_kind(d)}")
        errs.raise_if_any()
    raw = _plain(d)
    if "name" not in raw:
        raw = {"name": _default_name(source), **raw}  # raw must rebuild the same scenario
    top = _read_table(raw, "", errs)
    name, description, duration, rate = (top[k] for k in ("name", "description", "duration", "rate"))
    ticks = None
    if duration is not None and rate is not None:
        prod = duration * rate
        if not prod >= 0.5:
            errs.add("duration", f"duration * rate = {_fmt(prod)} gives no clock tick")
        elif not prod <= MAX_TICKS:
            errs.add("duration", f"duration * rate = {_fmt(prod)} ticks, more than the limit {MAX_TICKS:.0e}")
        else:
            ticks = round(prod)

    robots = _table(raw, "robots", errs, required=True)
    rv = _read_table(robots, "robots", errs) if robots is not None else _read_table(None, "robots", errs)
    radius, initial = rv["radius"], rv["initial"]
    graph = formation = None
    n = None if initial is None else len(initial)
    if robots is not None:
        graph = _parse_graph(robots, rv, n, errs)
        formation = rv["formation"]
        if formation is not None and n is not None and len(formation) != n:
            errs.add("robots.formation", f"has {len(formation)} offsets for {n} robots (need one per robot)")
            formation = None
        elif formation is not None and radius is not None:
            _check_formation(radius, formation, errs)
        elif "formation" not in robots and n is not None:
            formation = tuple((0.0, 0.0) for _ in range(n))
    headings = rv["headings"]
    if headings is not None and n is not None and len(headings) != n:
        errs.add("robots.headings", f"has {len(headings)} headings for {n} robots (need one per robot)")
    formation_auto = rv["body"] == "disk" and robots is not None and "formation" not in robots
    world = _read_table(_table(raw, "world", errs, required=False), "world", errs)

    params = _parse_params(_table(raw, "algorithm", errs, required=False), rv["max_speed"], errs)
    target = _parse_target(_table(raw, "target", errs, required=True), errs)
    workspace = _parse_workspace(_table(raw, "workspace", errs, required=True), errs)
    obstacles = _parse_obstacles(raw, errs)
    if headings is None and initial is not None and target is not None:
        headings = _face_target(target, initial)
    if formation_auto and n is not None and radius is not None and target is not None and not errs.items:
        span = duration if ticks is not None else None
        formation = _auto_formation(
            rv, radius, initial, headings, target, params, rate, world, obstacles, workspace, span
        )
    if rv["body"] == "disk" and radius is not None and rate is not None and params is not None:
        _check_sensing_range(rv, radius, params.max_speed, rate, world, errs)
    lead = world["command_lead_ticks"] or 0
    if lead > 0 and rv["body"] == "disk" and params is not None and params.max_speed is None:
        errs.warn(
            "world.command_lead_ticks",
            "robots.max_speed is not set: robots that plan ahead cannot bound how far the others "
            "move in the meantime, so their rows do not cover it",
        )
    if (world["max_command_age_ticks"] or 0) > 0 and lead > 0:
        errs.add(
            "world.command_lead_ticks",
            "cannot be combined with world.max_command_age_ticks > 0 (a held command is applied at a "
            "pose it was not planned for; with a lead a late command stops the robot)",
        )

    if workspace is not None and obstacles is not None:
        obs_ok = _check_obstacles(workspace, obstacles, errs, radius)
        if radius is not None and initial is not None:
            _check_starts(radius, initial, workspace, obstacles, errs)
        if (
            obs_ok
            and radius is not None
            and target is not None
            and formation is not None
            and ticks is not None
        ):
            _check_target_path(target, duration, ticks, radius, formation, workspace, obstacles, errs)
    if target is not None and ticks is not None and params is not None and params.max_speed is not None:
        _check_target_speed(target, duration, ticks, params.max_speed, errs)

    if headings is None and initial is not None:
        headings = _face_target(target, initial)
    errs.raise_if_any()
    return Scenario(
        name=name,
        description=description,
        duration=duration,
        rate=rate,
        radius=radius,
        initial=initial,
        graph=graph,
        formation=formation,
        params=params,
        target=target,
        workspace=workspace,
        obstacles=obstacles,
        body=rv["body"],
        kinematics=rv["kinematics"],
        max_turn_rate=rv["max_turn_rate"],
        control_offset=rv["control_offset"],
        headings=headings,
        sensing_range=rv["sensing_range"],
        formation_auto=formation_auto,
        world_engine=world["engine"],
        sensing_delay_ticks=world["sensing_delay_ticks"],
        max_command_age_ticks=world["max_command_age_ticks"],
        command_lead_ticks=world["command_lead_ticks"],
        source=source,
        raw=raw,
        warnings=tuple(errs.warnings),
    )


def _check_sensing_range(rv: dict, radius: float, vmax: float | None, rate: float, world: dict, errs) -> None:
    """Warn when a robot could come inside another's buffer before either senses it: the
    range must exceed both buffers plus what two robots close in a tick -- or, with a command
    lead of L ticks, since the snapshot the rows come from (docs/model.md §8)."""
    if vmax is None or rv["sensing_range"] is None or rv["control_offset"] is None or errs.items:
        return  # no speed bound (nothing to compare the range with), or the keys are already wrong
    from fincoop_net.core.controller import DRIFT_TICKS, ROW_GAP_OF_R

    hold, lead = world["max_command_age_ticks"] or 0, world["command_lead_ticks"] or 0
    l = rv["control_offset"] if rv["kinematics"] == "unicycle" else 0.0
    buffer = radius + l + ROW_GAP_OF_R * radius
    if lead:  # the snapshot rows' drift (controller.snapshot_buffer)
        buffer += DRIFT_TICKS * math.hypot(vmax, l * (rv["max_turn_rate"] or 0.0)) / rate
    else:
        buffer += vmax * hold / rate
    need = 2.0 * buffer + 2.0 * vmax * (1 + hold + lead) / rate
    if rv["sensing_range"] <= need:
        errs.warn(
            "robots.sensing_range",
            f"{_fmt(rv['sensing_range'])} m is not more than two robots' buffers plus what they close in "
            f"a tick ({_fmt(need)} m): a robot may be inside another's buffer before it is sensed",
        )


def _auto_formation(
    rv: dict, radius: float, initial, headings, target, params, rate, world: dict, obstacles, ws, duration
) -> tuple:
    """Offsets packed around the target for a disk swarm given none (docs/model.md §8): the
    radius the law protects (a unicycle's r + l + margin), room for the rows' realtime
    buffers (controller.formation_margin), the control points at t = 0; no slot U(t) + d_i
    on an obstacle or at a wall over the run's ``duration`` (None: at t = 0 only), where a
    packing allows it."""
    from types import SimpleNamespace

    from fincoop_net.core import bodies
    from fincoop_net.core.controller import Body, formation_margin
    from fincoop_net.core.formation import auto_formation

    vmax = params.max_speed if params is not None else None
    shape = SimpleNamespace(
        kinematics=rv["kinematics"], params=SimpleNamespace(max_speed=vmax),
        max_turn_rate=rv["max_turn_rate"], body="disk", control_offset=rv["control_offset"],
        radius=radius, dt=1.0 / rate,
    )  # fmt: skip
    body = Body.from_scenario(shape)
    starts = list(initial)
    if rv["kinematics"] == "unicycle":
        starts = [bodies.control_point(c, th, body.l) for c, th in zip(initial, headings, strict=True)]
    U0, _ = target.at(0.0)
    hold, lag = (world["max_command_age_ticks"] or 0) / rate, (world["command_lead_ticks"] or 0) / rate
    margin = formation_margin(body, hold, lag, 1.0 / rate)
    disks = tuple((o.center[0], o.center[1], o.radius) for o in obstacles)
    path = None
    if duration is not None and not isinstance(target, Static):
        try:
            with np.errstate(all="ignore"):
                path = np.asarray(sample_path(target, duration, FORMATION_PATH_SAMPLES), dtype=float)
        except (ValueError, OverflowError, ArithmeticError):
            path = None  # _check_target_path reports it, naming the key
        if path is not None and not np.isfinite(path).all():
            path = None
    target0 = (float(U0[0]), float(U0[1]))
    return auto_formation(len(initial), body.r_eff, starts, target0, margin, disks, (ws.min, ws.max), path)


def from_dict(d: dict, source: str = "<dict>") -> Scenario:
    """Validate a scenario given as the dict TOML would load (docs/scenarios.md)."""
    return _build(d, source)


def _builtin_dir() -> Any:
    return resources.files("fincoop_net").joinpath("scenarios")


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in fincoop_net/scenarios/*.toml, sorted."""
    return sorted(p.name[: -len(".toml")] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def describe_builtins() -> list[tuple[str, str]]:
    """(name, one-line description) of every built-in, each fully validated."""
    out = []
    for n in builtin_names():
        lines = load(n).description.splitlines()
        out.append((n, lines[0] if lines else ""))
    return out


def _parse_text(text: str, source: str) -> Scenario:
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"at line (\d+)", str(e))
        where = f"line {m.group(1)}" if m else "(syntax)"
        raise ScenarioError(f"{_label(source)}: {where}: invalid TOML: {e}") from None
    return _build(d, source)


def load(name_or_path: str | Path | None = None) -> Scenario:
    """A built-in by name (``paper-ring5``, or ``builtin:paper-ring5``) or a ``.toml`` file path.

    None means the default, ``paper-ring5``. A bare name that is a built-in wins over a file
    of that name in the working directory; write ``./name`` to force the file.
    """
    if name_or_path is None:
        name_or_path = DEFAULT_SCENARIO
    if isinstance(name_or_path, str):
        tag = name_or_path.removeprefix("builtin:")
        if tag in builtin_names() and (name_or_path.startswith("builtin:") or "/" not in tag):
            text = _builtin_dir().joinpath(f"{tag}.toml").read_text(encoding="utf-8")
            return _parse_text(text, f"builtin:{tag}")
        if name_or_path.startswith("builtin:"):
            raise ScenarioError(
                f"{name_or_path}: no such built-in scenario (built-ins: {', '.join(builtin_names())})"
            )
    path = Path(name_or_path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(
            f"{path}: no such file, and not a built-in scenario (built-ins: {', '.join(builtin_names())})"
        ) from None
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path.name}: byte {e.start}: not UTF-8 text (TOML files are UTF-8)") from None
    return _parse_text(text, str(path))


# ---------------------------------------------------------------------------------------------
# Overrides (--robots, --duration)

_MAX_CANDIDATES = 200_000


def _digits(step: float) -> int:
    """Decimals that keep placed coordinates readable yet exact to a millionth of ``step``."""
    return 6 - math.floor(math.log10(step))


def _grid_fill(
    centre: Vec, step: float, taken: list[Vec], k: int, fits: Any, max_layer: int
) -> list[Vec] | None:
    """k points of the grid centre + step * (i, j), visited ring by ring outwards (nearest
    first, ties by j then i), each >= step from ``taken`` and from each other and passing
    ``fits``; None when the grid runs out. Deterministic: same inputs, same points."""
    nd = _digits(step)
    placed = _PointGrid(step)
    for q in taken:
        placed.add(q)
    new: list[Vec] = []
    tried = 0
    for layer in range(max_layer + 1):
        if layer == 0:
            ring = [(0, 0)]
        else:
            ring = [(i, j) for i in range(-layer, layer + 1) for j in (-layer, layer)]
            ring += [(i, j) for i in (-layer, layer) for j in range(-layer + 1, layer)]
            ring.sort(key=lambda ij: (ij[0] ** 2 + ij[1] ** 2, ij[1], ij[0]))
        for i, j in ring:
            tried += 1
            if tried > _MAX_CANDIDATES:
                return None
            p = (round(centre[0] + i * step, nd), round(centre[1] + j * step, nd))
            if any(math.dist(p, q) < 0.999 * step for _, q in placed.near(p)):  # 0.999: grid neighbours pass
                continue
            if not fits(p):
                continue
            placed.add(p)
            new.append(p)
            if len(new) == k:
                return new
    return None


def _layers(s: Scenario, centre: Vec, step: float) -> int:
    ws = s.workspace
    reach = max(abs(centre[0] - ws.min[0]), abs(centre[0] - ws.max[0]))
    reach = max(reach, abs(centre[1] - ws.min[1]), abs(centre[1] - ws.max[1]))
    return min(math.ceil(reach / step) + 1, 10**6)


def _place_extra(s: Scenario, k: int) -> list[Vec] | None:
    """k more starts: a grid of spacing 3r centred on the starts' centroid, keeping spots
    >= 3r from every robot, clearance >= r from every obstacle and >= 2r inside the walls
    (margins so the new robots are not born boxed in)."""
    r = s.radius
    lo = (s.workspace.min[0] + 2 * r, s.workspace.min[1] + 2 * r)
    hi = (s.workspace.max[0] - 2 * r, s.workspace.max[1] - 2 * r)

    def fits(p: Vec) -> bool:
        if not (lo[0] < p[0] < hi[0] and lo[1] < p[1] < hi[1]):
            return False
        return all(math.dist(p, o.center) - o.radius - r >= r for o in s.obstacles)

    centre = (sum(p[0] for p in s.initial) / s.n, sum(p[1] for p in s.initial) / s.n)
    return _grid_fill(centre, 3.0 * r, list(s.initial), k, fits, _layers(s, centre, 3.0 * r))


def _extend_formation(s: Scenario, k: int) -> list[Vec] | None:
    """k more offsets d: a grid of spacing 3r around the formation centre (0, 0), >= 3r from
    the other offsets, and only where the spot U(t) + d stays >= 2r inside the walls and
    more than 2r from every obstacle over the whole run (a margin r over what validation
    demands). None when no such offsets exist."""
    r = s.radius
    n = max(2, min(s.ticks + 1, MAX_PATH_SAMPLES))
    path = np.asarray(sample_path(s.target, s.duration, n), dtype=float)
    lo = np.array([s.workspace.min[0] + 2 * r, s.workspace.min[1] + 2 * r])
    hi = np.array([s.workspace.max[0] - 2 * r, s.workspace.max[1] - 2 * r])
    oc = np.array([o.center for o in s.obstacles], dtype=float).reshape(-1, 2)
    orad = np.array([o.radius for o in s.obstacles], dtype=float)

    def fits(d: Vec) -> bool:
        q = path + np.asarray(d)
        if not ((q > lo).all() and (q < hi).all()):
            return False
        gaps = np.hypot(q[:, None, 0] - oc[None, :, 0], q[:, None, 1] - oc[None, :, 1]) - orad[None, :]
        return bool((gaps > 2 * r).all())

    return _grid_fill((0.0, 0.0), 3.0 * r, list(s.formation), k, fits, _layers(s, (0.0, 0.0), 3.0 * r))


def with_overrides(s: Scenario, *, robots: int | None = None, duration: float | None = None) -> Scenario:
    """The scenario with N robots and/or another duration, re-validated; ``raw`` shows the change.

    Fewer robots keep the first N starts, offsets and the edges among them. More robots get
    starts from ``_place_extra`` and offsets from ``_extend_formation`` (both: the nearest
    free spots of a grid of spacing 3r, searched outwards); an explicit edge
    list grows as a chain (new robot i links to i - 1) so the graph stays connected.
    """
    label = _label(s.source)
    if robots is None and duration is None:
        return s
    raw = _plain(s.raw)
    notes = []
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, int | float):
            raise ScenarioError(f"{label}: --duration: expected a number of seconds, got {_show(duration)}")
        raw["duration"] = float(duration)
        notes.append(f"--duration {duration}")
    if robots is not None:
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
            raise ScenarioError(f"{label}: --robots: expected an integer >= 1, got {_show(robots)}")
        notes.append(f"--robots {robots}")
        rob = raw["robots"]
        n0 = s.n
        if robots < n0:
            rob["initial"] = rob["initial"][:robots]
            if "formation" in rob:
                rob["formation"] = rob["formation"][:robots]
            if "edges" in rob:
                rob["edges"] = [e for e in rob["edges"] if e[0] < robots and e[1] < robots]
            if "headings" in rob:
                rob["headings"] = rob["headings"][:robots]
        elif robots > n0:
            extra = _place_extra(s, robots - n0)
            if extra is None:
                raise ScenarioError(
                    f"{label}: --robots: no collision-free room for {robots - n0} more robot(s) of radius "
                    f"{_fmt(s.radius)} in the workspace"
                )
            rob["initial"] = list(rob["initial"]) + [list(p) for p in extra]
            if "formation" in rob:
                offsets = _extend_formation(s, robots - n0)
                if offsets is None:
                    raise ScenarioError(
                        f"{label}: --robots: no room for {robots - n0} more formation offset(s): every "
                        "free spot near the formation brings U(t) + d_i near an obstacle or a wall"
                    )
                rob["formation"] = list(rob["formation"]) + [list(d) for d in offsets]
            if "edges" in rob:
                rob["edges"] = list(rob["edges"]) + [[i - 1, i] for i in range(n0, robots)]
            if "headings" in rob:  # the new robots face the target, as by default
                rob["headings"] = list(rob["headings"]) + list(_face_target(s.target, tuple(extra)) or ())
    try:
        return _build(raw, s.source)
    except ScenarioError as e:
        raise ScenarioError(
            [*e.errors, f"{label}: overrides: the problems above appear after {', '.join(notes)}"]
        ) from None


def with_settings(s: Scenario, settings: list[str] | tuple[str, ...]) -> Scenario:
    """The scenario with ``KEY=VALUE`` settings applied (``--set algorithm.consensus=sign``),
    re-validated. KEY is a dotted path into the TOML tables; VALUE is read as a TOML value
    (``2.5``, ``"sign"``, ``[1, 2]``), or taken as a bare string when it is not one."""
    if not settings:
        return s
    label = _label(s.source)
    raw = _plain(s.raw)
    for item in settings:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key or any(not part for part in key.split(".")):
            raise ScenarioError(f"{label}: --set {item}: expected KEY=VALUE, e.g. algorithm.xi1=2.5")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        *tables, leaf = key.split(".")
        node = raw
        for t in tables:
            child = node.setdefault(t, {})
            if not isinstance(child, dict):
                raise ScenarioError(f"{label}: --set {item}: {t} is not a table")
            node = child
        node[leaf] = value
    return from_dict(raw, s.source)


# ---------------------------------------------------------------------------------------------
# One resolved scenario per run, and the TOML that carries it to every process


def resolve(
    scenario: str | Path | None,
    *,
    robots: int | None = None,
    duration: float | None = None,
    settings: list[str] | tuple[str, ...] = (),
) -> Scenario:
    """The one way a command turns what the user gave into a Scenario: the file or built-in,
    then ``--set`` settings, then ``--robots``/``--duration`` (raises ScenarioError)."""
    scn = with_settings(load(scenario), list(settings))
    if robots is not None or duration is not None:
        scn = with_overrides(scn, robots=robots, duration=duration)
    return scn


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest repr: reads back to the same double (nan, inf are TOML too)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(raw: dict) -> str:
    """A scenario dict (``Scenario.raw``) as TOML: top-level keys, tables, [[obstacles]].
    ``load`` of the text gives back the same scenario, bit for bit."""
    out = [f"{k} = {_toml_value(v)}" for k, v in raw.items() if not isinstance(v, dict) and k != "obstacles"]
    for k, v in raw.items():
        if isinstance(v, dict):
            out.append(f"\n[{k}]")
            out.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
    for o in raw.get("obstacles", []):
        out.append("\n[[obstacles]]")
        out.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in o.items())
    return "\n".join(out) + "\n"
