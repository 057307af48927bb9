"""The scenario format, described once: every key (type, unit, default, bounds), and the
JSON Schema made from them."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from fincoop_net.core import graphs
from fincoop_net.core.params import CONSENSUS, CONTROLLERS, ETAS, LAWS, ROBOT_ROWS, STALL_REMEDIES, LawParams
from fincoop_net.core.trajectories import KIND_KEYS, KINDS
from fincoop_net.scenario.model import DEFAULT_DURATION, DEFAULT_RATE

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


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
    Key("robots", "approach", "string", "direct", doc="direct: each robot tracks U(t) + d_i from the start; "
        "synchronized: every slot starts at its robot and all reach d_i together (disk bodies with "
        "max_speed)", choices=("direct", "synchronized")),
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
    Key("world", "pose_noise", "number", 0.0, "m",
        "a measured plant's pose error (ROS 2 robots, motion capture): poses may move this much "
        "more than the speed allows, and a planned command is applied this much off its pose", ge=0.0),
)  # fmt: skip

KEYS: dict[str, Key] = {k.path: k for k in SPEC}


def table_keys(table: str) -> tuple[str, ...]:
    """The key names a table takes ("" for the top level: its keys and the tables)."""
    own = tuple(k.name for k in SPEC if k.table == table)
    return own + tuple(t.name for t in TABLES) if table == "" else own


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
