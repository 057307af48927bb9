"""The ``--fault SPEC`` grammar (``parse_fault``, ``parse_time``, ``parse_rate``, the fault types)
and the pure schedule of a run's faults (``FaultPlan``: which links need a shaper, the timed
``Action``s, what the launcher must prepare for); docs/faults.md.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from fincoop_net.net.faults.shaper import CLEAR, Shape


class FaultError(ValueError):
    """A ``--fault`` spec that does not parse or does not fit the scenario (one line)."""


Edge = tuple[int, int]  # an undirected graph edge, i < j


@dataclass(frozen=True)
class ShapeFault:
    """delay / jitter / bandwidth on every robot's link (``robot`` and ``link`` None), on one
    robot's link, or on one graph edge; from ``at_s`` for ``for_s`` seconds (None: to the end)."""

    kind = "shape"  # a class constant, not a field: every fault has a kind
    spec: str
    shape: Shape
    robot: int | None = None
    link: Edge | None = None
    at_s: float = 0.0
    for_s: float | None = None


@dataclass(frozen=True)
class LinkFault:
    """``cut`` (for ``for_s``, None: to the end) or ``reset`` of one robot's link or one edge."""

    spec: str
    kind: str  # "cut" | "reset"
    robot: int | None = None
    link: Edge | None = None
    at_s: float = 0.0
    for_s: float | None = None
    mode: str = "hold"


@dataclass(frozen=True)
class ProcessFault:
    """``kill`` (SIGKILL), ``restart`` (start again; SIGKILL first if still running),
    ``pause`` (SIGSTOP for ``for_s``, then SIGCONT) of robot ``robot``; ``clock-restart``
    and ``monitor-restart`` (SIGKILL and start again at once)."""

    spec: str
    kind: str  # "kill" | "restart" | "pause" | "clock-restart" | "monitor-restart"
    robot: int | None = None
    at_s: float = 0.0
    for_s: float | None = None


Fault = ShapeFault | LinkFault | ProcessFault

_NUM = r"(\d+(?:\.\d*)?|\.\d+)"
_TIME_RE = re.compile(_NUM + r"\s*(ms|s)$")
_RATE_RE = re.compile(_NUM + r"\s*([A-Za-z]+/s)$")
_WINDOW_RE = re.compile(r"^(.*?)@([^@+]*)(?:\+([^@+]*))?$")
RATE_UNITS = {
    "B/s": 1.0,
    "kB/s": 1e3,
    "KB/s": 1e3,
    "MB/s": 1e6,
    "KiB/s": 1024.0,
    "MiB/s": 1024.0**2,
    "kbit/s": 125.0,
    "Mbit/s": 125e3,
}
MAX_DELAY_S = 60.0
MAX_TIME_S = 1e6
_SHAPE_KEYS = ("delay", "jitter", "bandwidth")
_EVENT_KEYS = ("cut", "reset", "kill", "restart", "pause", "clock-restart", "monitor-restart")
_MODIFIERS = {"link": "shape", "robot": "shape", "mode": "cut"}
_KNOWN = (*_SHAPE_KEYS, "link", "robot", *_EVENT_KEYS, "mode")


def parse_time(text: str, what: str = "time") -> float:
    """``"250ms"`` -> 0.25, ``"5s"`` -> 5.0. A unit is required."""
    t = text.strip()
    m = _TIME_RE.match(t)
    if not m:
        if re.match(_NUM + "$", t):
            raise ValueError(f"{what} {t!r} needs a unit: ms or s (e.g. {t}ms)")
        raise ValueError(f"{what} {t!r} is not a duration like 100ms or 5s")
    value = float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)
    if value > MAX_TIME_S:
        raise ValueError(f"{what} {t!r} is longer than {MAX_TIME_S:g} s")
    return value


def parse_rate(text: str) -> float:
    """``"10kB/s"`` -> 10000.0 bytes/s (kB = 1000 B, KiB = 1024 B, kbit = 125 B)."""
    t = text.strip()
    m = _RATE_RE.match(t)
    if not m or m.group(2) not in RATE_UNITS:
        raise ValueError(f"bandwidth {t!r} is not a rate like 10kB/s (units: {', '.join(RATE_UNITS)})")
    value = float(m.group(1)) * RATE_UNITS[m.group(2)]
    if value <= 0:
        raise ValueError(f"bandwidth {t!r} must be > 0")
    return value


def _parse_robot(text: str, what: str) -> int:
    t = text.strip()
    if not re.fullmatch(r"\d{1,6}", t):
        raise ValueError(f"{what} {t!r} is not a robot id (0, 1, 2, ...)")
    return int(t)


def _parse_edge(text: str) -> Edge:
    t = text.strip()
    m = re.fullmatch(r"(\d{1,6})-(\d{1,6})", t)
    if not m:
        raise ValueError(f"link {t!r} is not a graph edge like 1-2")
    i, j = int(m.group(1)), int(m.group(2))
    if i == j:
        raise ValueError(f"link {t!r} joins robot {i} to itself")
    return (min(i, j), max(i, j))


def _parse_target(text: str) -> tuple[int | None, Edge | None]:
    """``"2-3"`` -> the edge (2, 3); ``"3"`` -> robot 3's own link."""
    if "-" in text:
        return None, _parse_edge(text)
    return _parse_robot(text, "link target"), None


def parse_fault(spec: str) -> Fault:
    """Parse one ``--fault`` SPEC (grammar in docs/faults.md). Raises FaultError naming the
    spec and what is wrong, and nothing else, whatever the text."""
    try:
        return _parse_fault(spec)
    except FaultError:
        raise
    except ValueError as e:
        raise FaultError(f"--fault {spec!r}: {e}") from None


def _parse_fault(spec: str) -> Fault:
    if not isinstance(spec, str):
        raise FaultError(f"--fault {spec!r}: a fault spec must be text")
    if not spec.strip():
        raise ValueError("empty fault spec (e.g. delay=100ms or kill=3@4s)")
    items: dict[str, str | None] = {}
    windows: list[tuple[str, str | None]] = []
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            raise ValueError("empty item between commas")
        w = _WINDOW_RE.match(item)
        if w:
            item = w.group(1).strip()
            windows.append((w.group(2).strip(), w.group(3)))
        elif "+" in item:
            raise ValueError(f"{item!r}: a '+duration' must follow an '@time' (e.g. @5s+3s)")
        key, eq, value = item.partition("=")
        key = key.strip().lower()
        if key not in _KNOWN:
            raise ValueError(f"unknown key {key!r} (known: {', '.join(_KNOWN)})")
        if key in items:
            raise ValueError(f"{key!r} is given twice")
        if key in ("clock-restart", "monitor-restart"):
            if eq:
                raise ValueError(f"{key} takes no value (write {key}@6s)")
        elif not eq or not value.strip():
            raise ValueError(f"{key!r} needs a value ({key}=...)")
        items[key] = value.strip() if eq else None
    events = [k for k in items if k in _EVENT_KEYS]
    shapes = [k for k in items if k in _SHAPE_KEYS]
    if len(events) > 1:
        raise ValueError(f"one fault per spec: {' and '.join(events)} given (use --fault twice)")
    if events and shapes:
        raise ValueError(f"{events[0]} cannot be combined with {shapes[0]} (use --fault twice)")
    if not events and not shapes:
        raise ValueError("no fault given: say delay=, jitter=, bandwidth=, cut=, reset=, kill=, ...")
    if len(windows) > 1:
        raise ValueError("only one @time window is allowed per fault")
    window = windows[0] if windows else None
    kind = events[0] if events else "shape"
    for k in items:
        need = _MODIFIERS.get(k)
        if need is not None and need != kind:
            raise ValueError(f"{k}= only goes with {'delay/jitter/bandwidth' if need == 'shape' else need}=")
    at_s, for_s = 0.0, None
    if window is not None:
        at_s = parse_time(window[0], "start time")
        if window[1] is not None:
            for_s = parse_time(window[1], "duration")
            if for_s <= 0:
                raise ValueError(f"duration +{window[1].strip()} must be > 0")

    if kind == "shape":
        delay = parse_time(items["delay"], "delay") if "delay" in items else 0.0
        jitter = parse_time(items["jitter"], "jitter") if "jitter" in items else 0.0
        bw = parse_rate(items["bandwidth"]) if "bandwidth" in items else None
        if delay > MAX_DELAY_S or jitter > MAX_DELAY_S:
            raise ValueError(f"delay and jitter must be at most {MAX_DELAY_S:g} s")
        if "link" in items and "robot" in items:
            raise ValueError("give link=i-j or robot=i, not both")
        link = _parse_edge(items["link"]) if "link" in items else None
        robot = _parse_robot(items["robot"], "robot") if "robot" in items else None
        return ShapeFault(spec, Shape(delay, jitter, bw), robot, link, at_s, for_s)

    if window is None:
        raise ValueError(f"{kind} needs a time: {kind}{'' if items[kind] is None else '=' + items[kind]}@5s")
    if kind in ("cut", "reset"):
        robot, link = _parse_target(items[kind])
        mode = (items.get("mode") or "hold").lower()
        if mode not in ("hold", "drop"):
            raise ValueError(f"mode={mode!r}: a cut is mode=hold or mode=drop")
        if kind == "reset" and for_s is not None:
            raise ValueError("a reset is instantaneous: no +duration (use cut=...@T+D for an outage)")
        return LinkFault(spec, kind, robot, link, at_s, for_s, mode)
    if kind == "pause":
        if for_s is None:
            raise ValueError("pause needs a duration: pause=1@3s+2s")
    elif for_s is not None:
        raise ValueError(f"{kind} is instantaneous: no +duration")
    robot = None if items[kind] is None else _parse_robot(items[kind], kind)
    return ProcessFault(spec, kind, robot, at_s, for_s)


# ====================================================================== the schedule

# Link ids: "access/<i>" is robot i's link to the router, "edge/<i>-<j>" the dedicated path
# that carries the states of graph edge i-j. Process ids: "robot/<i>", "clock", "monitor".


def access_link(i: int) -> str:
    return f"access/{i}"


def edge_link(e: Edge) -> str:
    return f"edge/{e[0]}-{e[1]}"


@dataclass(frozen=True)
class Action:
    """One thing to do at run time ``t`` (seconds after the first tick).

    kind: "shape" (set the link to ``shape``), "cut", "heal", "reset" on a link id;
    "kill", "restart", "pause", "resume", "clock-restart", "monitor-restart" on a process."""

    t: float
    kind: str
    target: str
    spec: str
    shape: Shape | None = None
    mode: str | None = None

    def event(self) -> dict:
        """The run-log record of this action."""
        ev = {"t": self.t, "fault": self.spec, "action": self.kind, "target": self.target}
        if self.shape is not None:
            ev.update(
                delay_s=self.shape.delay_s,
                jitter_s=self.shape.jitter_s,
                bandwidth_Bps=self.shape.bandwidth_Bps,
            )
        if self.mode is not None:
            ev["mode"] = self.mode
        return ev


@dataclass
class FaultPlan:
    """The faults of one run, checked against the swarm (``n`` robots, graph ``edges``)."""

    faults: tuple[Fault, ...]
    n: int
    edges: frozenset[Edge] | None = None

    @classmethod
    def from_specs(
        cls, specs: Iterable[str], n: int, edges: Iterable[Sequence[int]] | None = None
    ) -> FaultPlan:
        return cls(tuple(parse_fault(s) for s in specs), n, _edges(edges))

    @classmethod
    def for_scenario(cls, specs: Iterable[str], scn) -> FaultPlan:
        """The plan of ``specs`` for a loaded scenario (its ``n`` and adjacency ``graph``)."""
        edges = [(i, j) for i, nbrs in enumerate(scn.graph) for j in nbrs]
        return cls.from_specs(specs, scn.n, edges)

    def __post_init__(self) -> None:
        self.edges = _edges(self.edges)
        for f in self.faults:
            robot = getattr(f, "robot", None)
            if robot is not None and not 0 <= robot < self.n:
                raise FaultError(f"--fault {f.spec!r}: robot {robot} is outside 0..{self.n - 1}")
            link = getattr(f, "link", None)
            if link is not None:
                if not all(0 <= i < self.n for i in link):
                    raise FaultError(
                        f"--fault {f.spec!r}: link {link[0]}-{link[1]} names a robot outside 0..{self.n - 1}"
                    )
                if self.edges is not None and link not in self.edges:
                    raise FaultError(f"--fault {f.spec!r}: {link[0]}-{link[1]} is not an edge of the graph")

    # ---- which links need a shaper

    def _link_ids(self, f: ShapeFault | LinkFault) -> list[str]:
        if f.link is not None:
            return [edge_link(f.link)]
        if f.robot is not None:
            return [access_link(f.robot)]
        return [access_link(i) for i in range(self.n)]

    def links(self) -> list[str]:
        """Every link that some fault touches (each needs a shaper), sorted."""
        out: set[str] = set()
        for f in self.faults:
            if isinstance(f, ShapeFault | LinkFault):
                out.update(self._link_ids(f))
        return sorted(out, key=_link_sort_key)

    def shaped_edges(self) -> list[Edge]:
        return [tuple(map(int, lk[5:].split("-"))) for lk in self.links() if lk.startswith("edge/")]

    def shape_at(self, link: str, t: float) -> Shape:
        """The link's shape at run time ``t``: every active shape fault on it, added up."""
        s = CLEAR
        for f in self.faults:
            if isinstance(f, ShapeFault) and link in self._link_ids(f) and _active(f.at_s, f.for_s, t):
                s = s.plus(f.shape)
        return s

    def cut_at(self, link: str, t: float) -> LinkFault | None:
        for f in self.faults:
            cut = isinstance(f, LinkFault) and f.kind == "cut" and link in self._link_ids(f)
            if cut and _active(f.at_s, f.for_s, t):
                return f
        return None

    def schedule(self) -> list[Action]:
        """Every timed action, in time order; within one instant, in the order of the specs.

        Shapes and cuts that hold from t = 0 are not actions: the shapers start with them
        (``shape_at(link, 0)``, ``cut_at(link, 0)``), so the first tick already sees them.
        Overlapping cuts of one link make one outage (one cut, one heal)."""
        acts: list[tuple[float, int, int, Action]] = []

        def add(a: Action, idx: int) -> None:
            acts.append((a.t, idx, len(acts), a))

        index = {id(f): k for k, f in enumerate(self.faults)}
        for link in self.links():
            times = sorted(
                {
                    t
                    for f in self.faults
                    if f.kind in ("shape", "cut") and link in self._link_ids(f)
                    for t in _edges_of_window(f.at_s, f.for_s)
                    if t > 0
                }
            )
            prev_shape, prev_cut = self.shape_at(link, 0.0), self.cut_at(link, 0.0)
            for t in times:
                s, c = self.shape_at(link, t), self.cut_at(link, t)
                if s != prev_shape:
                    causes = self._causes(link, t)
                    add(
                        Action(t, "shape", link, "; ".join(f.spec for f in causes), shape=s),
                        index[id(causes[0])],
                    )
                if c is not None and prev_cut is None:
                    add(Action(t, "cut", link, c.spec, mode=c.mode), index[id(c)])
                elif c is None and prev_cut is not None:
                    add(Action(t, "heal", link, prev_cut.spec), index[id(prev_cut)])
                prev_shape, prev_cut = s, c
        for k, f in enumerate(self.faults):
            if f.kind == "reset":
                for link in self._link_ids(f):
                    add(Action(f.at_s, "reset", link, f.spec), k)
            elif isinstance(f, ProcessFault):
                if f.robot is None:  # clock-restart / monitor-restart
                    target, kind = f.kind.removesuffix("-restart"), "restart"
                else:
                    target, kind = f"robot/{f.robot}", f.kind
                add(Action(f.at_s, kind, target, f.spec), k)
                if f.kind == "pause":
                    add(Action(f.at_s + f.for_s, "resume", target, f.spec), k)
        return [a for *_, a in sorted(acts, key=lambda x: x[:3])]

    def _causes(self, link: str, t: float) -> list[ShapeFault]:
        """The shape faults whose window opens or closes on ``link`` at ``t`` (at t = 0:
        every one active), for the log."""
        mine = [f for f in self.faults if isinstance(f, ShapeFault) and link in self._link_ids(f)]
        edge = [f for f in mine if t in _edges_of_window(f.at_s, f.for_s)]
        return edge or [f for f in mine if _active(f.at_s, f.for_s, t)]

    def describe(self) -> list[dict]:
        """The plan as run-log records (static shapes at t = 0, then the schedule)."""
        out = []
        for link in self.links():
            s, c = self.shape_at(link, 0.0), self.cut_at(link, 0.0)
            if not s.is_clear:
                cause = "; ".join(f.spec for f in self._causes(link, 0.0))
                out.append(Action(0.0, "shape", link, cause, s).event())
            if c is not None:
                out.append(Action(0.0, "cut", link, c.spec, mode=c.mode).event())
        return out + [a.event() for a in self.schedule()]

    # ---- what the launcher must prepare for

    def kinds(self) -> set[str]:
        return {f.kind for f in self.faults}

    def restarted_robots(self) -> set[int]:
        """Robots that a ``restart`` fault starts again (the launcher keeps their last state)."""
        return {f.robot for f in self.faults if f.kind == "restart" and f.robot is not None}

    def max_added_delay_s(self) -> float:
        """An upper bound of the delay any state can pick up: every shape's delay + jitter
        added together (a path crosses at most an access link and an edge link)."""
        return sum(f.shape.delay_s + f.shape.jitter_s for f in self.faults if isinstance(f, ShapeFault))

    def _revival(self, kill: ProcessFault) -> float | None:
        """When a killed robot is started again (the first restart of it after the kill)."""
        later = [f.at_s for f in self.faults if f.kind == "restart" and f.robot == kill.robot]
        later = [t for t in later if t >= kill.at_s]
        return min(later) if later else None

    def longest_outage_s(self) -> float:
        """The longest time a process may be cut off, stopped or dead (``inf``: to the end of
        the run); 0 without cuts, pauses and kills."""
        out = 0.0
        for f in self.faults:
            if f.kind in ("cut", "pause"):
                out = max(out, math.inf if f.for_s is None else f.for_s)
            elif f.kind == "kill":
                back = self._revival(f)
                out = max(out, math.inf if back is None else back - f.at_s)
        return out

    def check_mode(self, mode: str) -> None:
        """Lockstep cannot finish without every robot: a killed robot must be restarted."""
        if mode != "lockstep":
            return
        for f in self.faults:
            if f.kind == "kill" and self._revival(f) is None:
                raise FaultError(
                    f"--fault {f.spec!r}: lockstep cannot finish without robot {f.robot}: add "
                    f"--fault restart={f.robot}@... or use --mode realtime"
                )

    def check_schedule(self, duration_s: float) -> None:
        """A fault that would start at or after the end of a realtime run never happens: say
        so at start instead of running without it. (Lockstep's run time is wall time, which
        the scenario's duration does not bound, so it is not checked there.)"""
        for f in self.faults:
            if f.at_s >= duration_s:
                raise FaultError(
                    f"--fault {f.spec!r}: starts at {f.at_s:g} s, at or after the end of the run "
                    f"({duration_s:g} s): it would never happen"
                )


def _edges(edges) -> frozenset[Edge] | None:
    if edges is None:
        return None
    return frozenset((min(int(a), int(b)), max(int(a), int(b))) for a, b in edges)


def _link_sort_key(link: str):
    kind, _, rest = link.partition("/")
    return (kind, tuple(int(x) for x in rest.split("-")))


def _active(at_s: float, for_s: float | None, t: float) -> bool:
    return at_s <= t and (for_s is None or t < at_s + for_s)


def _edges_of_window(at_s: float, for_s: float | None) -> tuple[float, ...]:
    return (at_s,) if for_s is None else (at_s, at_s + for_s)
