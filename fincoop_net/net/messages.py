"""The wire schema (version 1): msgpack maps on the keys of docs/runtime.md, validated on receipt.

Keys (``<swarm>`` defaults to the scenario name):

    fincoop/<swarm>/clock              tick and stop messages from the clock
    fincoop/<swarm>/robot/<id>/state   state and stats messages from robot <id>
    fincoop/<swarm>/alive/<role>/<id>  liveliness tokens (no payload)
    fincoop/<swarm>/probe/ping|pong    round-trip probe: monitor -> clock -> monitor

Messages (every map has ``v`` = SCHEMA_VERSION, ``type`` and ``swarm``; unknown extra keys
are ignored so that version 1 can grow):

    state  id:int k:int t:float pos:[x,y] vel:[vx,vy] z:[zx,zy] [ready:bool pid:int host:str]
           pos = x_i(t_k); z = x_i(t_k) - d_i; vel = velocity applied over [t_{k-1}, t_k]
           (zeros at k = 0). ``ready`` (tick 0 only): the robot holds every neighbour's
           state 0, so the clock may start.
    stats  id:int pid:int published:int received:int rejected:int skipped:int
           per_sender:{"<id>"|"clock": int} [cpu_s:float]  -- a robot's counters, sent once at exit
    tick   k:int t:float dt:float U:[x,y] dU:[vx,vy] sent:float (wall clock, s since epoch)
           [U_next:[x,y]]  U(t_{k+1}), for the step's secant feed-forward (core/agent.py)
    stop   k:int t:float reason:str [pid:int published:int received:int rejected:int]

Floats travel as msgpack float64, so a receiver gets the sender's numbers bit for bit.
Every decoder raises ``BadMessage`` and nothing else, whatever bytes it is given.
"""

from __future__ import annotations

import logging
import math
import re
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import msgpack

SCHEMA_VERSION = 1
PREFIX = "fincoop"

MAX_PAYLOAD = 16 * 1024  # bytes; the largest legal message (stats of a robot with ~1000 neighbours)
_LIMITS = dict(
    max_str_len=256,
    max_bin_len=0,
    max_array_len=64,
    max_map_len=1100,
    max_ext_len=0,
)
MAX_TICK = 10**9  # 115 days at 100 Hz: anything larger is garbage
MAX_ID = 10**6
_SWARM_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")

Vec = tuple[float, float]


class BadMessage(ValueError):
    """A received payload that is not a valid version-1 message. ``reason`` is one line."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# ---------------------------------------------------------------- key expressions


def check_swarm(swarm: str) -> str:
    """A swarm name must be one key chunk: letters, digits, ``_ . -`` (no ``/ * $ # ?``)."""
    if not isinstance(swarm, str) or not _SWARM_RE.match(swarm):
        raise ValueError(f"swarm name {swarm!r} must be 1-64 characters of letters, digits, '_', '.', '-'")
    return swarm


def clock_key(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/clock"


def state_key(swarm: str, robot: int) -> str:
    return f"{PREFIX}/{swarm}/robot/{robot}/state"


def states_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/robot/*/state"


def probe_key(swarm: str, leg: str) -> str:
    """``fincoop/<swarm>/probe/ping|pong``: the monitor's raw round-trip probe, echoed by the
    clock (8-byte payloads), measured beside the swarm's own traffic."""
    return f"{PREFIX}/{swarm}/probe/{leg}"


def alive_key(swarm: str, role: str, ident: int | str) -> str:
    return f"{PREFIX}/{swarm}/alive/{role}/{ident}"


def alive_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/alive/**"


def swarm_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/**"


def parse_state_key(key: str, swarm: str) -> int:
    """Robot id of ``fincoop/<swarm>/robot/<id>/state``; BadMessage for any other key."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != [PREFIX, swarm, "robot"] or parts[4] != "state":
        raise BadMessage(f"not a state key: {key[:80]!r}")
    ident = parts[3]
    if not ident.isdigit() or len(ident) > 7 or (len(ident) > 1 and ident[0] == "0"):
        raise BadMessage(f"bad robot id in key: {key[:80]!r}")
    return int(ident)


def parse_alive_key(key: str, swarm: str) -> tuple[str, str]:
    """(role, id) of ``fincoop/<swarm>/alive/<role>/<id>``; BadMessage otherwise."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != [PREFIX, swarm, "alive"]:
        raise BadMessage(f"not a liveliness key: {key[:80]!r}")
    return parts[3], parts[4]


# ---------------------------------------------------------------- decoded messages
# The messages of every tick are NamedTuples: immutable like a frozen dataclass, and built
# several times faster (a frozen dataclass sets each field through object.__setattr__), which
# counts when a hundred processes each decode and build several a tick on two cores.


class StateMsg(NamedTuple):
    swarm: str
    id: int
    k: int
    t: float
    pos: Vec
    vel: Vec
    z: Vec
    ready: bool = False
    pid: int | None = None
    host: str | None = None


@dataclass(frozen=True)
class StatsMsg:
    swarm: str
    id: int
    pid: int
    published: int
    received: int
    rejected: int
    skipped: int
    per_sender: dict[str, int] = field(default_factory=dict)
    cpu_s: float | None = None  # CPU seconds from tick 0 to the stop (per-tick cost, for benchmarks)


class TickMsg(NamedTuple):
    swarm: str
    k: int
    t: float
    dt: float
    U: Vec
    dU: Vec
    sent: float
    U_next: Vec | None = None


class StopMsg(NamedTuple):
    swarm: str
    k: int
    t: float
    reason: str
    pid: int | None = None
    published: int | None = None
    received: int | None = None
    rejected: int | None = None


# ---------------------------------------------------------------- encoding


def _vec(v) -> list[float]:
    return [float(v[0]), float(v[1])]


def _pack(obj: dict) -> bytes:
    out = msgpack.packb(obj, use_bin_type=True)
    if len(out) > MAX_PAYLOAD:  # never send what a receiver must reject
        raise ValueError(f"message of {len(out)} bytes exceeds MAX_PAYLOAD ({MAX_PAYLOAD})")
    return out


def encode_state(m: StateMsg) -> bytes:
    d = {
        "v": SCHEMA_VERSION,
        "type": "state",
        "swarm": m.swarm,
        "id": int(m.id),
        "k": int(m.k),
        "t": float(m.t),
        "pos": _vec(m.pos),
        "vel": _vec(m.vel),
        "z": _vec(m.z),
    }
    if m.k == 0:
        d["ready"] = bool(m.ready)
    if m.pid is not None:
        d["pid"] = int(m.pid)
    if m.host is not None:
        d["host"] = str(m.host)[:64]
    return _pack(d)


def encode_stats(m: StatsMsg) -> bytes:
    d = {
        "v": SCHEMA_VERSION,
        "type": "stats",
        "swarm": m.swarm,
        "id": int(m.id),
        "pid": int(m.pid),
        "published": int(m.published),
        "received": int(m.received),
        "rejected": int(m.rejected),
        "skipped": int(m.skipped),
        "per_sender": {str(k): int(v) for k, v in m.per_sender.items()},
    }
    if m.cpu_s is not None:
        d["cpu_s"] = float(m.cpu_s)
    return _pack(d)


def encode_tick(m: TickMsg) -> bytes:
    d = {
        "v": SCHEMA_VERSION,
        "type": "tick",
        "swarm": m.swarm,
        "k": int(m.k),
        "t": float(m.t),
        "dt": float(m.dt),
        "U": _vec(m.U),
        "dU": _vec(m.dU),
        "sent": float(m.sent),
    }
    if m.U_next is not None:
        d["U_next"] = _vec(m.U_next)
    return _pack(d)


def encode_stop(m: StopMsg) -> bytes:
    d = {"v": SCHEMA_VERSION, "type": "stop", "swarm": m.swarm, "k": int(m.k), "t": float(m.t)}
    d["reason"] = str(m.reason)[:200]
    for name in ("pid", "published", "received", "rejected"):
        if getattr(m, name) is not None:
            d[name] = int(getattr(m, name))
    return _pack(d)


# ---------------------------------------------------------------- decoding and validation


def _unpack(payload, limits: dict = _LIMITS) -> dict:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise BadMessage(f"payload is {type(payload).__name__}, not bytes")
    if len(payload) > MAX_PAYLOAD:
        raise BadMessage(f"oversized: {len(payload)} bytes > {MAX_PAYLOAD}")
    if len(payload) == 0:
        raise BadMessage("empty payload")
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, **limits)
    except Exception as e:  # noqa: BLE001 -- msgpack raises many kinds; all mean "not our message"
        raise BadMessage(f"not msgpack: {type(e).__name__}") from None
    if not isinstance(obj, dict):
        raise BadMessage(f"not a map but {type(obj).__name__}")
    v = obj.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise BadMessage(f"schema version {v!r:.20}, want {SCHEMA_VERSION}")
    return obj


def _int(d: dict, name: str, lo: int, hi: int) -> int:
    x = d.get(name)
    if type(x) is not int:
        raise BadMessage(f"{name}: want int, got {type(x).__name__}")
    if not lo <= x <= hi:
        raise BadMessage(f"{name}: {x} outside [{lo}, {hi}]")
    return x


def _num(x, name: str) -> float:
    """A finite number (int or float on the wire), as a float."""
    if type(x) not in (float, int):
        raise BadMessage(f"{name}: want number, got {type(x).__name__}")
    x = float(x)
    if not math.isfinite(x):
        raise BadMessage(f"{name}: not finite")
    return x


def _float(d: dict, name: str) -> float:
    return _num(d.get(name), name)


def check_stop(msg: StopMsg, last: int | None) -> StopMsg:
    """A stop message of a tick inside the run 0..last (BadMessage otherwise): a forged stop
    from the far future must not end anything."""
    if last is not None and msg.k > last:
        raise BadMessage(f"stop at tick {msg.k} outside the run 0..{last}")
    return msg


def _vec2(d: dict, name: str) -> Vec:
    x = d.get(name)
    if not isinstance(x, list) or len(x) != 2:
        raise BadMessage(f"{name}: want [x, y]")
    out = []
    for c in x:
        if type(c) not in (float, int):
            raise BadMessage(f"{name}: want numbers, got {type(c).__name__}")
        c = float(c)
        if not math.isfinite(c):
            raise BadMessage(f"{name}: not finite")
        out.append(c)
    return out[0], out[1]


def _str(d: dict, name: str, maxlen: int = 200) -> str:
    x = d.get(name)
    if not isinstance(x, str) or len(x) > maxlen:
        raise BadMessage(f"{name}: want a string of at most {maxlen} characters")
    return x


def _opt_int(d: dict, name: str, lo: int = 0, hi: int = 2**62) -> int | None:
    return None if name not in d else _int(d, name, lo, hi)


def _head(d: dict, types: tuple[str, ...], swarm: str | None) -> str:
    kind = d.get("type")
    if kind not in types:
        raise BadMessage(f"type {kind!r:.20} not one of {', '.join(types)}")
    sw = _str(d, "swarm", 64)
    if swarm is not None and sw != swarm:
        raise BadMessage(f"swarm {sw!r} is not {swarm!r}")
    return kind


# Fast paths. Every robot decodes a few messages a tick, and a swarm's processes share two
# cores: each decoder first tries one flat test of the common shape (exact types, finite
# floats, no optional fields) and only a message that fails it takes the field-by-field walk,
# which accepts more shapes (ints for floats, optional fields) and names what is wrong. The
# flat test accepts a subset of what the walk accepts and builds the same message
# (tests/test_messages.py checks both against each other).
_isfinite = math.isfinite


def _fin2(v) -> bool:
    """``v`` is [float, float], both finite (the common shape of a vector on the wire)."""
    return (
        type(v) is list
        and len(v) == 2
        and type(v[0]) is float
        and type(v[1]) is float
        and _isfinite(v[0])
        and _isfinite(v[1])
    )


def _flat_head(d: dict, kind: str, swarm: str | None, key_id: int | None = None) -> bool:
    """The flat test of what the messages share: ``type``, ``swarm``, ``id`` (when the key
    names a sender) and ``k``."""
    sw, k, ident = d.get("swarm"), d.get("k"), d.get("id")
    return (
        d.get("type") == kind
        and type(sw) is str
        and len(sw) <= 64
        and (swarm is None or sw == swarm)
        and (key_id is None or (ident == key_id and type(ident) is int and 0 <= key_id <= MAX_ID))
        and type(k) is int
        and 0 <= k <= MAX_TICK
    )


def _fast_state(d: dict, key_id: int, swarm: str | None) -> StateMsg | None:
    sw, k, t, ready = d.get("swarm"), d.get("k"), d.get("t"), d.get("ready", False)
    if (
        _flat_head(d, "state", swarm, key_id)
        and type(t) is float
        and _isfinite(t)
        and type(ready) is bool
        and "pid" not in d
        and "host" not in d
    ):
        p, v, z = d.get("pos"), d.get("vel"), d.get("z")
        if _fin2(p) and _fin2(v) and _fin2(z):
            return StateMsg(sw, key_id, k, t, (p[0], p[1]), (v[0], v[1]), (z[0], z[1]), ready)
    return None


def decode_state(payload, key_id: int, swarm: str | None = None) -> StateMsg | StatsMsg:
    """A message from a robot's state key; its ``id`` must equal ``key_id`` (the key's id)."""
    d = _unpack(payload)
    return _fast_state(d, key_id, swarm) or _walk_state(d, key_id, swarm)


def _walk_state(d: dict, key_id: int, swarm: str | None) -> StateMsg | StatsMsg:
    kind = _head(d, ("state", "stats"), swarm)
    ident = _int(d, "id", 0, MAX_ID)
    if ident != key_id:
        raise BadMessage(f"sender id {ident} does not match key id {key_id}")
    if kind == "stats":
        per = d.get("per_sender")
        if not isinstance(per, dict) or not all(
            isinstance(k, str) and len(k) <= 16 and type(v) is int and v >= 0 for k, v in per.items()
        ):
            raise BadMessage("per_sender: want {str: non-negative int}")
        return StatsMsg(
            d["swarm"],
            ident,
            _int(d, "pid", 0, 2**31),
            _int(d, "published", 0, 2**62),
            _int(d, "received", 0, 2**62),
            _int(d, "rejected", 0, 2**62),
            _int(d, "skipped", 0, 2**62),
            dict(per),
            _float(d, "cpu_s") if "cpu_s" in d else None,
        )
    k = _int(d, "k", 0, MAX_TICK)
    ready = d.get("ready", False)
    if type(ready) is not bool:
        raise BadMessage("ready: want bool")
    host = d.get("host")
    if host is not None:
        host = _str(d, "host", 64)
    return StateMsg(
        d["swarm"],
        ident,
        k,
        _float(d, "t"),
        _vec2(d, "pos"),
        _vec2(d, "vel"),
        _vec2(d, "z"),
        ready,
        _opt_int(d, "pid", 0, 2**31),
        host,
    )


def _fast_tick(d: dict, swarm: str | None) -> TickMsg | None:
    sw, k, t, dt, sent = d.get("swarm"), d.get("k"), d.get("t"), d.get("dt"), d.get("sent")
    if (
        _flat_head(d, "tick", swarm)
        and type(t) is float
        and type(dt) is float
        and type(sent) is float
        and _isfinite(t)
        and _isfinite(dt)
        and dt > 0
        and _isfinite(sent)
    ):
        U, dU, Un = d.get("U"), d.get("dU"), d.get("U_next")
        if _fin2(U) and _fin2(dU) and (Un is None and "U_next" not in d or _fin2(Un)):
            return TickMsg(
                sw, k, t, dt, (U[0], U[1]), (dU[0], dU[1]), sent, None if Un is None else (Un[0], Un[1])
            )
    return None


def decode_clock(payload, swarm: str | None = None) -> TickMsg | StopMsg:
    """A message from the clock key: a tick or the stop message."""
    d = _unpack(payload)
    return _fast_tick(d, swarm) or _walk_clock(d, swarm)


def _walk_clock(d: dict, swarm: str | None) -> TickMsg | StopMsg:
    kind = _head(d, ("tick", "stop"), swarm)
    k = _int(d, "k", 0, MAX_TICK)
    t = _float(d, "t")
    if kind == "stop":
        return StopMsg(
            d["swarm"],
            k,
            t,
            _str(d, "reason"),
            _opt_int(d, "pid", 0, 2**31),
            _opt_int(d, "published"),
            _opt_int(d, "received"),
            _opt_int(d, "rejected"),
        )
    dt = _float(d, "dt")
    if not dt > 0:
        raise BadMessage(f"dt: {dt} is not > 0")
    u_next = _vec2(d, "U_next") if "U_next" in d else None
    return TickMsg(d["swarm"], k, t, dt, _vec2(d, "U"), _vec2(d, "dU"), _float(d, "sent"), u_next)


def decode_tick(payload, swarm: str | None = None) -> TickMsg:
    """Like decode_clock, but only a tick is acceptable."""
    m = decode_clock(payload, swarm)
    if not isinstance(m, TickMsg):
        raise BadMessage("stop message where a tick was expected")
    return m


# ---------------------------------------------------------------- receiver-side state


class TickOrder:
    """The 'tick never goes backwards, and never jumps out of the run' rule, per sender.

    ``accept`` returns False for an exact repeat of a sender's newest tick (robots re-send
    state 0 until the clock starts) and raises BadMessage, recording nothing, for a tick
    that is older, beyond the run's last tick ``last`` (K), or implausibly far ahead of
    ``front``: the newest tick this receiver knows of (its own, or any accepted message's).
    One forged tick from the far future would otherwise become a sender's "newest" and
    every genuine tick after it would be refused as going backwards.

    Plausible means (``slack`` None: any tick) at most ``slack`` ticks past ``front``, plus, with ``dt`` given
    (realtime: ticks follow the wall clock), twice the ticks that wall time since the front
    last moved allows. A longer jump is taken only when the same sender's next message
    continues from it (``slack`` ticks on): a receiver that was away (a restarted monitor, a
    robot rejoining from scratch) catches up with one message's delay, while a lone forged
    message is refused (two in a row from one sender are taken like genuine ones). Such a
    catch-up refusal, once corroborated, is counted in ``withdrawn`` (and its reason in
    ``withdrawn_reasons``): a receiver reports rejected messages net of these, as the message
    was genuine and only came first."""

    def __init__(
        self, last: int | None = None, *, front: int = 0, slack: int | None = None, dt: float | None = None
    ) -> None:
        self.newest: dict[object, int] = {}
        self.last = last
        self.front = front
        self.slack = slack
        self.dt = dt
        self._front_at = time.monotonic()
        self._held: dict[object, int] = {}  # sender -> a far tick awaiting its sender's next one
        self._held_why: dict[object, str] = {}  # sender -> the reason its far tick was refused with
        self.withdrawn = 0
        self.withdrawn_reasons: dict[str, int] = {}  # as Rejects.by_reason counts them

    def advance(self, k: int) -> None:
        """The receiver itself reached tick ``k`` (a robot acted, the clock ticked)."""
        if k > self.front:
            self.front = k
            self._front_at = time.monotonic()

    def limit(self) -> int:
        """The furthest tick accepted right now without corroboration."""
        if self.slack is None:
            return 2**62
        lim = self.front + self.slack
        if self.dt:
            lim += int(2 * (time.monotonic() - self._front_at) / self.dt)
        return lim

    def accept(self, sender: object, k: int) -> bool:
        if self.last is not None and k > self.last:
            raise BadMessage(f"tick {k} outside the run 0..{self.last}")
        last = self.newest.get(sender)
        if last is not None:
            if k < last:
                raise BadMessage(f"tick went backwards for {sender}: {k} after {last}")
            if k == last:
                return False
        if k > self.limit():
            held = self._held.get(sender)
            if held is None or not held <= k <= held + self.slack:
                why = f"tick {k} implausibly far ahead of tick {self.front}"
                if len(self._held) < 4096:  # bounded: senders are few, ids in keys are not
                    self._held[sender] = k
                    self._held_why[sender] = why
                raise BadMessage(why)
        held = self._held.pop(sender, None)
        why = self._held_why.pop(sender, None)
        if held is not None and why is not None and held <= k <= held + (self.slack or 0):
            # the sender's next message continues from the far tick: that was a catch-up
            self.withdrawn += 1
            short = why.split(":")[0][:40]
            self.withdrawn_reasons[short] = self.withdrawn_reasons.get(short, 0) + 1
        self.newest[sender] = k
        self.advance(k)
        return True


class Rejects:
    """Counts rejected messages and logs them at most once per ``every_s`` (one line with the
    count since the last line and the latest reason), so junk floods cannot flood the log."""

    def __init__(self, log: logging.Logger, every_s: float = 1.0) -> None:
        self.log = log
        self.every_s = every_s
        self.total = 0
        self.by_reason: dict[str, int] = {}
        self._unlogged = 0
        self._last_log = -math.inf

    def reject(self, key: str, err: BadMessage) -> None:
        self.total += 1
        self._unlogged += 1
        short = err.reason.split(":")[0][:40]
        self.by_reason[short] = self.by_reason.get(short, 0) + 1
        now = time.monotonic()
        if now - self._last_log >= self.every_s:
            self.log.warning(
                "rejected %d message(s) (total %d); latest on %s: %s",
                self._unlogged,
                self.total,
                key[:80],
                err.reason,
            )
            self._unlogged = 0
            self._last_log = now


# ---------------------------------------------------------------- the plant boundary (docs/plant.md)
#
#   fincoop/<swarm>/robot/<id>/pose   the plant's pose of robot <id>, with the robots it senses
#   fincoop/<swarm>/robot/<id>/cmd    robot <id>'s body command
#
#   pose  id:int k:int t:float pose:[x, y, heading] ks:int sensed:[id, x, y, heading, id, ...]
#         pose = the body centre and heading at t_k; sensed = the robots within sensing range,
#         flat (4 numbers each), as sensed at tick ks (ks < k when the sensing is stale)
#   cmd   id:int k:int a:float b:float
#         computed from the pose of tick k; (a, b) = (vx, vy) m/s for a single integrator,
#         (v m/s, omega rad/s) for a unicycle

MAX_SENSED = 128  # nearest robots reported per pose: a bound on the message, not on the swarm
_POSE_LIMITS = dict(_LIMITS, max_array_len=4 * MAX_SENSED)


def pose_key(swarm: str, robot: int) -> str:
    return f"{PREFIX}/{swarm}/robot/{robot}/pose"


def cmd_key(swarm: str, robot: int) -> str:
    return f"{PREFIX}/{swarm}/robot/{robot}/cmd"


def cmds_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/robot/*/cmd"


def frame_key(swarm: str) -> str:
    """``fincoop/<swarm>/world/frame``: the world role's poses of every robot at one tick and the
    commands it applied up to that tick, for recorders (one message per tick, not 2N)."""
    return f"{PREFIX}/{swarm}/world/frame"


def parse_robot_key(key: str, swarm: str, leaf: str) -> int:
    """The robot id of ``fincoop/<swarm>/robot/<id>/<leaf>`` (BadMessage otherwise)."""
    prefix = f"{PREFIX}/{swarm}/robot/"
    if not key.startswith(prefix) or not key.endswith("/" + leaf):
        raise BadMessage(f"not a {leaf} key: {key[:80]!r}")
    ident = key[len(prefix) : -len(leaf) - 1]
    if not ident.isdigit() or len(ident) > 7:
        raise BadMessage(f"bad robot id in key: {ident[:20]!r}")
    return int(ident)


class PoseMsg(NamedTuple):
    swarm: str
    id: int
    k: int
    t: float
    pose: tuple[float, float, float]
    ks: int
    sensed: tuple[tuple[int, float, float, float], ...] = ()


class CmdMsg(NamedTuple):
    swarm: str
    id: int
    k: int
    a: float
    b: float
    at: tuple[float, float, float] | None = None  # the predicted pose of tick k it was planned for


def encode_pose(m: PoseMsg) -> bytes:
    flat: list = []
    for j, x, y, th in m.sensed[:MAX_SENSED]:
        flat += [int(j), float(x), float(y), float(th)]
    pose = [float(m.pose[0]), float(m.pose[1]), float(m.pose[2])]
    return pose_payload(m.swarm, int(m.id), int(m.k), float(m.t), pose, int(m.ks), flat)


def pose_payload(swarm: str, ident: int, k: int, t: float, pose: list, ks: int, flat: list) -> bytes:
    """The pose message from parts already of the wire's types: ints, floats, ``pose`` as
    [x, y, heading] and the sensed robots as one flat [id, x, y, heading, ...] list of at
    most MAX_SENSED groups. The world's per-tick path (N of these a tick), without the
    ``PoseMsg`` and the conversions of ``encode_pose``."""
    d = {
        "v": SCHEMA_VERSION,
        "type": "pose",
        "swarm": swarm,
        "id": ident,
        "k": k,
        "t": t,
        "pose": pose,
        "ks": ks,
        "sensed": flat,
    }
    return _pack(d)


def encode_cmd(m: CmdMsg) -> bytes:
    d = {"v": SCHEMA_VERSION, "type": "cmd", "swarm": m.swarm, "id": int(m.id), "k": int(m.k)}
    d["a"], d["b"] = float(m.a), float(m.b)
    if m.at is not None:
        d["at"] = [float(m.at[0]), float(m.at[1]), float(m.at[2])]
    return _pack(d)


def decode_pose(
    payload, key_id: int, swarm: str | None = None, n: int | None = None, sensed: bool = True
) -> PoseMsg:
    """A message from a robot's pose key; its ``id`` must equal the key's, sensed ids < n.
    ``sensed=False``: the sensed robots are not read (a recorder that only needs the pose)."""
    if isinstance(payload, bytes | bytearray | memoryview) and 0 < len(payload) <= MAX_PAYLOAD:
        try:
            d = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, **_POSE_LIMITS)
        except Exception:  # noqa: BLE001 -- every msgpack failure means "not our message"
            raise BadMessage("not msgpack") from None
        if not isinstance(d, dict) or d.get("v") != SCHEMA_VERSION or type(d.get("v")) is not int:
            raise BadMessage("not a version-1 map")
    else:
        d = _unpack(payload)
    sw, k, ks, t, p = d.get("swarm"), d.get("k"), d.get("ks"), d.get("t"), d.get("pose")
    if (
        _flat_head(d, "pose", swarm, key_id)
        and type(ks) is int
        and 0 <= ks <= k
        and type(t) is float
        and _isfinite(t)
        and type(p) is list
        and len(p) == 3
        and all(type(x) is float and _isfinite(x) for x in p)
    ):  # the flat test of the header (see _fast_state)
        ident, pose = key_id, (p[0], p[1], p[2])
    else:
        _head(d, ("pose",), swarm)
        ident = _int(d, "id", 0, MAX_ID)
        if ident != key_id:
            raise BadMessage(f"sender id {ident} does not match key id {key_id}")
        k = _int(d, "k", 0, MAX_TICK)
        ks = _int(d, "ks", 0, k)
        if not isinstance(p, list) or len(p) != 3:
            raise BadMessage("pose: want [x, y, heading]")
        pose = (_num(p[0], "pose"), _num(p[1], "pose"), _num(p[2], "pose"))
        t = _float(d, "t")
    if not sensed:
        return PoseMsg(sw, ident, k, t, pose, ks, ())
    flat = d.get("sensed")
    if not isinstance(flat, list) or len(flat) % 4:
        raise BadMessage("sensed: want a flat list of [id, x, y, heading] groups")
    hi = MAX_ID if n is None else n - 1
    # Every robot decodes one of these a tick: whole-list checks first (a few C loops, not
    # four Python calls a sensed robot); only a list that fails them is walked for the reason.
    ids, vals = flat[0::4], flat[1::4] + flat[2::4] + flat[3::4]
    if not ids or (
        set(map(type, ids)) == {int}
        and min(ids) >= 0
        and max(ids) <= hi
        and ident not in ids
        and set(map(type, vals)) <= {float, int}
        and all(map(math.isfinite, vals))
    ):
        groups = zip(ids, *(map(float, flat[i::4]) for i in (1, 2, 3)), strict=True)
        return PoseMsg(sw, ident, k, t, pose, ks, tuple(groups))
    sensed = []
    for g in range(0, len(flat), 4):
        j = flat[g]
        if type(j) is not int or not 0 <= j <= hi or j == ident:
            raise BadMessage(f"sensed: bad robot id {j!r:.20}")
        x, y, th = (_num(v, "sensed") for v in flat[g + 1 : g + 4])
        sensed.append((j, x, y, th))
    return PoseMsg(sw, ident, k, t, pose, ks, tuple(sensed))


def decode_cmd(payload, key_id: int, swarm: str | None = None) -> CmdMsg:
    """A message from a robot's cmd key; its ``id`` must equal the key's."""
    d = _unpack(payload)
    return _fast_cmd(d, key_id, swarm) or _walk_cmd(d, key_id, swarm)


def _fast_cmd(d: dict, key_id: int, swarm: str | None) -> CmdMsg | None:
    sw, k, a, b, at = d.get("swarm"), d.get("k"), d.get("a"), d.get("b"), d.get("at")
    if (
        _flat_head(d, "cmd", swarm, key_id)
        and type(a) is float
        and type(b) is float
        and _isfinite(a)
        and _isfinite(b)
    ):  # the flat test (see _fast_state)
        if at is None and "at" not in d:
            return CmdMsg(sw, key_id, k, a, b, None)
        if type(at) is list and len(at) == 3 and all(type(x) is float and _isfinite(x) for x in at):
            return CmdMsg(sw, key_id, k, a, b, (at[0], at[1], at[2]))
    return None


def _walk_cmd(d: dict, key_id: int, swarm: str | None) -> CmdMsg:
    _head(d, ("cmd",), swarm)
    ident = _int(d, "id", 0, MAX_ID)
    if ident != key_id:
        raise BadMessage(f"sender id {ident} does not match key id {key_id}")
    at = d.get("at")
    if at is not None:
        if not isinstance(at, list) or len(at) != 3:
            raise BadMessage("at: want [x, y, heading]")
        at = (_num(at[0], "at"), _num(at[1], "at"), _num(at[2], "at"))
    return CmdMsg(d["swarm"], ident, _int(d, "k", 0, MAX_TICK), _float(d, "a"), _float(d, "b"), at)


# A frame holds the robots i0 .. i0+m-1, m <= FRAME_ROBOTS (a larger swarm sends several per
# tick): 5 floats a robot keeps one message under MAX_PAYLOAD.
FRAME_ROBOTS = 256
_FRAME_LIMITS = dict(_LIMITS, max_array_len=3 * FRAME_ROBOTS)


@dataclass(frozen=True)
class FrameMsg:
    """The plant's view of robots i0 .. i0+len(poses)-1 at tick k: each body's pose (x, y,
    heading of its centre, as in ``pose``) and the command it applied over [t_k-1, t_k]
    (None at tick 0, or when the plant sends none: a zero-order hold or a stop shows as what it
    applied, not as what the robot sent)."""

    swarm: str
    k: int
    t: float
    i0: int
    poses: tuple[tuple[float, float, float], ...]
    applied: tuple[tuple[float, float], ...] | None = None


def encode_frames(swarm: str, k: int, t: float, poses: list, applied: list | None = None) -> list[bytes]:
    """The frame messages of tick k for every robot: ``poses`` (x, y, heading) by robot and
    ``applied`` (a, b) by robot, or None; FRAME_ROBOTS robots a message."""
    out = []
    for i0 in range(0, len(poses), FRAME_ROBOTS):
        part = poses[i0 : i0 + FRAME_ROBOTS]
        d = {"v": SCHEMA_VERSION, "type": "frame", "swarm": swarm, "k": int(k), "t": float(t), "i0": i0}
        d["pose"] = [float(v) for p in part for v in p[:3]]
        if applied is not None:
            d["applied"] = [float(v) for c in applied[i0 : i0 + len(part)] for v in c[:2]]
        out.append(_pack(d))
    return out


def _floats(d: dict, name: str, count: int) -> list[float]:
    x = d.get(name)
    if not isinstance(x, list) or len(x) != count:
        raise BadMessage(f"{name}: want {count} numbers")
    if not set(map(type, x)) <= {float, int} or not all(map(math.isfinite, x)):
        raise BadMessage(f"{name}: want finite numbers")
    return [float(v) for v in x]


def decode_frame(payload, swarm: str | None = None, n: int | None = None) -> FrameMsg:
    """A message from the frame key; its robots must lie in 0..n-1."""
    d = _unpack(payload, _FRAME_LIMITS)
    _head(d, ("frame",), swarm)
    k = _int(d, "k", 0, MAX_TICK)
    i0 = _int(d, "i0", 0, MAX_ID if n is None else n - 1)
    flat = d.get("pose")
    m = len(flat) // 3 if isinstance(flat, list) else 0
    if not 1 <= m <= FRAME_ROBOTS or (n is not None and i0 + m > n):
        raise BadMessage(f"pose: want 3 numbers a robot, for 1..{FRAME_ROBOTS} robots from i0 up to n")
    p = _floats(d, "pose", 3 * m)
    poses = tuple(zip(p[0::3], p[1::3], p[2::3], strict=True))
    applied = None
    if "applied" in d:
        c = _floats(d, "applied", 2 * m)
        applied = tuple(zip(c[0::2], c[1::2], strict=True))
    return FrameMsg(d["swarm"], k, _float(d, "t"), i0, poses, applied)


class StateBounds:
    """Where a robot's published position can be, from the scenario: inside the workspace
    (give or take ``margin``: a control point ahead of its body, a small overshoot) and not
    deep inside an obstacle (the barrier keeps every robot outside; half the radius in is
    never reached). A state elsewhere -- (1e300, -1e300), an obstacle's centre -- is forged
    or broken: ``check`` raises BadMessage, and the receiver counts it as rejected."""

    def __init__(self, lo: tuple[float, float], hi: tuple[float, float], obstacles=(), margin: float = 0.0):
        self.lo = (float(lo[0]) - margin, float(lo[1]) - margin)
        self.hi = (float(hi[0]) + margin, float(hi[1]) + margin)
        self.margin = margin
        self.obstacles = tuple((float(x), float(y), float(r)) for x, y, r in obstacles)

    @classmethod
    def for_scenario(cls, scn) -> StateBounds:
        from fincoop_net.core.controller import Body

        ws = scn.workspace
        diag = math.hypot(ws.max[0] - ws.min[0], ws.max[1] - ws.min[1])
        lead = float(getattr(Body.from_scenario(scn), "l", 0.0) or 0.0)
        margin = max(float(scn.radius) + lead, 0.05 * diag)
        obstacles = [(o.center[0], o.center[1], max(0.0, 0.5 * o.radius - lead)) for o in scn.obstacles]
        return cls(ws.min, ws.max, [ob for ob in obstacles if ob[2] > 0], margin)

    def check(self, pos: tuple[float, float]) -> None:
        x, y = pos
        if not (self.lo[0] <= x <= self.hi[0] and self.lo[1] <= y <= self.hi[1]):
            raise BadMessage(f"pos outside the workspace: ({x:.3g}, {y:.3g})")
        for ox, oy, deep in self.obstacles:
            if (x - ox) ** 2 + (y - oy) ** 2 < deep * deep:
                raise BadMessage(f"pos inside an obstacle: ({x:.3g}, {y:.3g}), centre ({ox:g}, {oy:g})")


class Reach:
    """How far a sender's position can get from its previous accepted one: at most
    ``speed`` x the ticks elapsed x ``dt``, plus ``slack`` (a control point ahead of its body
    swings by up to 2 l; a predicted pose misses by up to the body's margin; rounding). A
    position farther away is forged or broken: ``check`` raises BadMessage, recording
    nothing. ``accept`` records a message the receiver took.

    In realtime a robot's state is a belief: its pose of the last tick, re-read from the
    plant, plus the step it commanded. A command the plant applied late, held or stopped
    moves that belief by up to two steps more than the body moved (``realtime=True``).

    A genuine jump (a robot restarted from its initial position, a replaced plant) is taken
    when the same sender's next message, of a later tick, is reachable from the jumped-to
    position: one lone forged position is refused, as ``TickOrder`` refuses one far tick."""

    REL = 1e-3  # laws saturate ||x'|| at max_speed exactly (finish()); this is rounding room

    def __init__(self, speed: float, dt: float, slack: float = 1e-6) -> None:
        self.step = float(speed) * float(dt) * (1.0 + self.REL)
        self.slack = float(slack)
        self.last: dict[object, tuple[int, float, float]] = {}
        self._held: dict[object, tuple[int, float, float]] = {}

    @classmethod
    def for_scenario(cls, scn, pose: bool = False, realtime: bool = False) -> Reach | None:
        """The bound for a robot's published state (``pose=False``: its control point) or
        the plant's pose of its body centre; None when the scenario has no speed limit."""
        params = getattr(scn, "params", None)
        vmax = getattr(params, "max_speed", None)
        if vmax is None:
            return None
        from fincoop_net.core.controller import Body

        body = Body.from_scenario(scn)
        lead = float(getattr(body, "l", 0.0) or 0.0)
        margin = float(getattr(body, "margin", 0.0) or 0.0)
        slack = 1e-6 + (margin if pose else 2.0 * lead + margin)
        ahead = int(getattr(scn, "command_lead_ticks", 0) or 0)
        if not pose and ahead:
            # with a command lead a state is a plan from a predicted pose: two plans from
            # different poses may differ by what the body could do over both leads
            slack += 2.0 * ahead * float(vmax) * scn.dt
        if realtime and not pose:
            slack += 2.0 * float(vmax) * scn.dt
        return cls(vmax, scn.dt, slack)

    def _within(self, prev: tuple[int, float, float], k: int, pos: tuple[float, float]) -> bool:
        return math.hypot(pos[0] - prev[1], pos[1] - prev[2]) <= self.step * (k - prev[0]) + self.slack

    def check(self, sender: object, k: int, pos: tuple[float, float]) -> None:
        prev = self.last.get(sender)
        if prev is None or k <= prev[0]:
            return  # a sender's first message, or a tick the receiver's TickOrder judges
        if self._within(prev, k, pos):
            return
        held = self._held.get(sender)
        if held is not None and k > held[0] and self._within(held, k, pos):
            return  # it continues from the jump: a genuine one (see the class docstring)
        if len(self._held) < 4096 or sender in self._held:  # bounded, as TickOrder's
            self._held[sender] = (k, float(pos[0]), float(pos[1]))
        d = math.hypot(pos[0] - prev[1], pos[1] - prev[2])
        raise BadMessage(
            f"pos unreachable: {d:.3g} m from tick {prev[0]} to {k}, "
            f"at most {self.step * (k - prev[0]) + self.slack:.3g} m"
        )

    def accept(self, sender: object, k: int, pos: tuple[float, float]) -> None:
        prev = self.last.get(sender)
        if prev is None or k >= prev[0]:
            self.last[sender] = (k, float(pos[0]), float(pos[1]))
            self._held.pop(sender, None)


STOP_CONFIRM_S = 2.0  # a stop not known to be final is obeyed after this long with no tick after it


class StopGuard:
    """Which of the clock key's stop messages to obey, where anyone may publish on it (an
    open ``--listen`` endpoint: under the shipped ACL only the clock can, docs/deploy.md).

    Nothing on the wire says who sent a stop (Zenoh's ``source_info`` is whatever the
    publisher wrote), so its plausibility decides:

    - a stop outside the run (after tick K), or at a tick this receiver has a tick of the
      clock for already, is refused (``offer`` raises BadMessage): the clock's stop is of the
      tick after its last one;
    - "done" at K once this receiver has the clock's tick K-1 is final: obeyed at once;
    - any other stop is pending: obeyed ``grace_s`` after it came, unless a tick from the
      clock comes after it (``ticked``). The clock publishes every tick before its own stop
      and none after it (one publisher on one key: in order), so a tick after a stop means
      the clock is still running and that stop was not its: it is withdrawn (counted by the
      receiver as rejected, ``withdrawn`` here) and the receiver goes on.

    A realtime plant publishes pose k on the clock's tick k, and its last pose at the stop's
    tick: a receiver that hears its poses and not every tick (a realtime controller) takes
    them as the ticks' evidence (``offer``'s ``posed_k``, ``posed``): a stop is refused, or
    withdrawn, by a pose past its tick, and "done" at K is final once pose K-1 is in.

    The cost: a genuine early stop (a stall, a robot that left, a signal) is obeyed
    ``grace_s`` late. What stays open: a forger may end a run early if the clock's ticks
    reach this receiver more than ``grace_s`` apart, and a forged tick right after a genuine
    early stop withdraws it (the receiver then ends when the clock's token goes)."""

    def __init__(self, last: int | None, grace_s: float = STOP_CONFIRM_S) -> None:
        self.last = last
        self.grace_s = grace_s
        self.pending: StopMsg | None = None
        self.final = False
        self.withdrawn = 0
        self._at = 0.0
        self._held = 0  # stops pending since the clock's last tick (each is counted if withdrawn)

    def offer(self, msg: StopMsg, clock_k: int | None, posed_k: int | None = None) -> None:
        """A stop from the clock key; ``clock_k``: this receiver's newest tick of the clock;
        ``posed_k``: its newest pose of a realtime plant (None: not taken as evidence)."""
        check_stop(msg, self.last)
        if clock_k is not None and msg.k <= clock_k:
            raise BadMessage(f"stop at tick {msg.k}: the clock is at tick {clock_k} already")
        if posed_k is not None and msg.k < posed_k:
            raise BadMessage(f"stop at tick {msg.k}: the plant is at tick {posed_k} already")
        known = max(-1 if clock_k is None else clock_k, -1 if posed_k is None else posed_k)
        if self.final:
            return  # the clock's own final stop is in: a later one changes nothing
        if self.pending is None:
            self._at = time.monotonic()
        self.pending = msg
        self._held += 1
        self.final = msg.reason == "done" and (self.last is None or known >= self.last - 1)

    def ticked(self) -> int:
        """The clock's tick (new or an exact repeat) came: withdraw a pending stop that is not
        final. Returns how many stop messages that withdrew (0: none was pending)."""
        if self.pending is None or self.final:
            return 0
        n, self._held = self._held, 0
        self.pending = None
        self.withdrawn += n
        return n

    def posed(self, k: int) -> int:
        """A realtime plant's pose of tick k came: a pending "done" at K becomes final with
        pose K-1, and a pending stop that is not final is withdrawn by a pose past its tick
        (the clock ticked on). Returns how many stop messages that withdrew."""
        p = self.pending
        if p is None or self.final:
            return 0
        if p.reason == "done" and k <= p.k and (self.last is None or k >= self.last - 1):
            self.final = True
            return 0
        return self.ticked() if k > p.k else 0

    def due(self, clock_gone: bool = False) -> StopMsg | None:
        """The stop to obey now, if any (``clock_gone``: the clock's token went after it)."""
        if self.pending is None:
            return None
        if self.final or clock_gone or time.monotonic() - self._at >= self.grace_s:
            return self.pending
        return None

    def wait_s(self) -> float:
        """Seconds until a pending stop falls due (inf: none pending)."""
        if self.pending is None:
            return math.inf
        return 0.0 if self.final else max(0.0, self._at + self.grace_s - time.monotonic())
