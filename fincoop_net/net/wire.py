"""The wire codecs (schema version 1): msgpack maps, validated on receipt (docs/runtime.md,
"Wire schema, version 1", lists every message and field).

Every map has ``v`` = SCHEMA_VERSION, ``type`` and ``swarm``; unknown extra keys are ignored
so that version 1 can grow. Floats travel as msgpack float64, so a receiver gets the
sender's numbers bit for bit. Every decoder raises ``BadMessage`` and nothing else, whatever
bytes it is given.
"""

from __future__ import annotations

import math
import struct
import threading
from dataclasses import dataclass, field
from typing import NamedTuple

import msgpack

SCHEMA_VERSION = 1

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

Vec = tuple[float, float]


class BadMessage(ValueError):
    """A received payload that is not a valid version-1 message. ``reason`` is one line."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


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


# One Packer per thread, reused: msgpack.packb builds a Packer (and its buffer) for every
# message, and every robot packs two a tick. Per thread: a role's Zenoh callbacks may pack too.
_packers = threading.local()


def _pack(obj: dict) -> bytes:
    out = packer().pack(obj)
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


# A state of tick k > 0 in the shape every robot sends each tick (the 9 keys of encode_state
# in its order, floats as float64) is one fixed byte layout but for the swarm, the sender's
# id and k: the robot packs it and its neighbours read it with one struct each, no map or
# list objects (decode_state falls back to msgpack for any other bytes).
_STATE_TAIL = struct.Struct(">3sd6sdBd6sdBd4sdBd")  # t, pos, vel, z: constants between floats
_STATE_SEPS = (b"\xa1t\xcb", b"\xa3pos\x92\xcb", 0xCB, b"\xa3vel\x92\xcb", 0xCB, b"\xa1z\x92\xcb", 0xCB)
_heads: dict[tuple[str, int, str, int], bytes] = {}


def fixed_head(kind: str, keys: int, swarm: str, ident: int) -> bytes:
    """The bytes of a map of ``keys`` keys whose first are ``v``, ``type`` = ``kind``,
    ``swarm`` and ``id`` = ``ident``, up to the value of its next key, ``k``: the part of a
    per-tick message fixed by the swarm and the sender (the templates of state, pose, cmd)."""
    head = _heads.get((kind, keys, swarm, ident))
    if head is None:
        p = msgpack.Packer(use_bin_type=True)
        parts = [p.pack_map_header(keys)]
        for key, value in (("v", SCHEMA_VERSION), ("type", kind), ("swarm", swarm), ("id", ident)):
            parts += [p.pack(key), p.pack(value)]
        head = _heads[(kind, keys, swarm, ident)] = b"".join(parts) + p.pack("k")
    return head


def _state_head(swarm: str, ident: int) -> bytes:
    """The bytes of a 9-key state of ``swarm``'s robot ``ident`` up to the value of ``k``."""
    return fixed_head("state", 9, swarm, ident)


def packer() -> msgpack.Packer:
    """This thread's msgpack packer (one per thread, reused: see _pack)."""
    p = getattr(_packers, "p", None)
    if p is None:
        p = _packers.p = msgpack.Packer(use_bin_type=True)
    return p


def uint_at(p: bytes, at: int) -> tuple[int, int] | None:
    """The msgpack unsigned int that starts at ``p[at]`` (a positive fixint, uint8, uint16 or
    uint32: what msgpack writes for 0 .. 2**32-1) and the index after it, or None."""
    if at >= len(p):
        return None
    b = p[at]
    if b < 0x80:
        return b, at + 1
    size = _UINT_SIZES.get(b)
    if size is None or at + 1 + size > len(p):
        return None
    return int.from_bytes(p[at + 1 : at + 1 + size], "big"), at + 1 + size


_UINT_SIZES = {0xCC: 1, 0xCD: 2, 0xCE: 4}


def state_payload(swarm: str, ident: int, k: int, t: float, pos: Vec, vel: Vec, z: Vec) -> bytes:
    """``encode_state`` of a state of tick ``k`` > 0 (no ``ready``, ``pid`` or ``host``) from
    parts already of the wire's types -- ints, and floats for every number of ``t``, ``pos``,
    ``vel`` and ``z`` -- the same bytes without a ``StateMsg``, a map or its lists (the
    robot's per-tick path; tests/test_messages.py)."""
    c = _STATE_SEPS
    tail = _STATE_TAIL.pack(
        c[0], t, c[1], pos[0], 0xCB, pos[1], c[3], vel[0], 0xCB, vel[1], c[5], z[0], 0xCB, z[1]
    )
    return _state_head(swarm, ident) + packer().pack(k) + tail


def _template_state(p: bytes, key_id: int, swarm: str) -> StateMsg | None:
    """The state in ``p`` if it has exactly the layout ``state_payload`` writes, every float
    finite; else None (then msgpack and the checks decide). It accepts only bytes that the
    flat test of the unpacked map accepts too, and builds the same message."""
    head = _state_head(swarm, key_id)
    at = len(head)
    if len(p) <= at + _STATE_TAIL.size or not p.startswith(head):
        return None  # (k takes 1 to 5 bytes: every index below is inside p)
    b = p[at]
    if b < 0x80:  # msgpack writes an int in the shortest of these forms
        k, at = b, at + 1
    elif b == 0xCC:
        k, at = p[at + 1], at + 2
    elif b == 0xCD:
        k, at = int.from_bytes(p[at + 1 : at + 3], "big"), at + 3
    elif b == 0xCE:
        k, at = int.from_bytes(p[at + 1 : at + 5], "big"), at + 5
    else:
        return None
    if len(p) - at != _STATE_TAIL.size or k > MAX_TICK:
        return None
    v = _STATE_TAIL.unpack_from(p, at)
    if v[0::2] != _STATE_SEPS:
        return None
    t, px, py, vx, vy, zx, zy = v[1::2]
    # an inf or a nan anywhere makes the sum so (a finite sum that overflows: msgpack decides)
    if not _isfinite(t + px + py + vx + vy + zx + zy):
        return None
    return StateMsg(swarm, key_id, k, t, (px, py), (vx, vy), (zx, zy), False)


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
    if type(payload) is bytes and swarm is not None and len(swarm) <= 64 and 0 <= key_id <= MAX_ID:
        msg = _template_state(payload, key_id, swarm)
        if msg is not None:
            return msg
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
