"""The plant boundary's messages (docs/plant.md): pose, cmd, the world's frame and judgement."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import msgpack

from fincoop_net.net.wire import (
    _LIMITS,
    MAX_ID,
    MAX_PAYLOAD,
    MAX_TICK,
    SCHEMA_VERSION,
    BadMessage,
    _flat_head,
    _float,
    _head,
    _int,
    _isfinite,
    _num,
    _pack,
    _unpack,
)
from fincoop_net.plant import CLAMP_REASONS, REFUSE_REASONS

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
        and type(p[0]) is float
        and type(p[1]) is float
        and type(p[2]) is float
        and _isfinite(p[0] + p[1] + p[2])  # inf or nan in any makes the sum so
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
    ids = flat[0::4]
    if not ids:
        return PoseMsg(sw, ident, k, t, pose, ks, ())
    xs, ys, ths = flat[1::4], flat[2::4], flat[3::4]
    if (
        set(map(type, ids)) == {int}
        and min(ids) >= 0
        and max(ids) <= hi
        and ident not in ids
        and set(map(type, xs)) | set(map(type, ys)) | set(map(type, ths)) == {float}
        # one C loop: an inf or a nan anywhere makes the sum so (a finite list whose sum
        # overflows takes the walk below, which accepts it)
        and _isfinite(sum(xs) + sum(ys) + sum(ths))
    ):  # the world's shape (floats already): no conversion
        return PoseMsg(sw, ident, k, t, pose, ks, tuple(zip(ids, xs, ys, ths, strict=True)))
    vals = xs + ys + ths
    if (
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


# ---------------------------------------------------------------- the world's judgement (docs/plant.md)
#
#   fincoop/<swarm>/world/judge   the world's figures of the run from its own bodies
#
#   judge  k:int final:bool contacts:[robot_obstacle, robot_robot, wall] outside:int
#          collisions:int min_clearance:float|nil min_separation:float|nil
#          peak_speed:float|nil peak_turn_rate:float|nil
#          clamped:{reason: int} clamped_by:{"<id>": int} refused:{reason: int} refused_by:{"<id>": int}
#          ticks 0..k judged; every count in robot-ticks (the commands: in commands)

_JUDGE_FLOATS = ("min_clearance", "min_separation", "peak_speed", "peak_turn_rate")


@dataclass(frozen=True)
class JudgeMsg:
    """The world's judgement of ticks 0..k from its own bodies (plant.Judge, plant.Guard):
    robot-ticks in contact (``contacts``: obstacle, robot, wall), with the body centre
    outside the workspace, with an obstacle clearance < 0; the smallest clearance and
    separation; the fastest applied command; the commands it clamped and refused, by reason
    and by robot. ``final``: sent once, when the world stops."""

    swarm: str
    k: int
    final: bool
    contacts: tuple[int, int, int]
    outside: int
    collisions: int
    min_clearance: float | None = None
    min_separation: float | None = None
    peak_speed: float | None = None
    peak_turn_rate: float | None = None
    clamped: dict[str, int] = field(default_factory=dict)
    clamped_by: dict[int, int] = field(default_factory=dict)
    refused: dict[str, int] = field(default_factory=dict)
    refused_by: dict[int, int] = field(default_factory=dict)


def judge_message(swarm: str, k: int, final: bool, figures: dict, counts: dict, n: int) -> JudgeMsg:
    """The judge message of a plant's figures (``summary.Judge.figures``) and command counts
    (``plant.CommandCounts.figures``) of ticks 0..k: every plant that judges sends this one."""
    c, clamped, refused = figures["contacts"], counts["commands_clamped"], counts["commands_refused"]
    return JudgeMsg(
        swarm, k, final, (c["robot_obstacle"], c["robot_robot"], c["wall"]),
        figures["outside_workspace"], figures["collisions"], figures["min_clearance"],
        figures["min_separation"] if n > 1 else None,
        figures.get("peak_speed"), figures.get("peak_turn_rate"),
        clamped["by_reason"], {int(i): v for i, v in clamped["by_robot"].items()},
        refused["by_reason"], {int(i): v for i, v in refused["by_robot"].items()},
    )  # fmt: skip


def encode_judge(j: JudgeMsg) -> bytes:
    d = {"v": SCHEMA_VERSION, "type": "judge", "swarm": j.swarm, "k": int(j.k), "final": bool(j.final)}
    d["contacts"] = [int(c) for c in j.contacts]
    d["outside"], d["collisions"] = int(j.outside), int(j.collisions)
    for name in _JUDGE_FLOATS:
        x = getattr(j, name)
        d[name] = float(x) if x is not None and math.isfinite(x) else None
    for name in ("clamped", "refused"):
        d[name] = {str(r): int(n) for r, n in getattr(j, name).items()}
        d[name + "_by"] = {str(i): int(n) for i, n in getattr(j, name + "_by").items()}
    return _pack(d)


def _counts(d: dict, name: str, keys: tuple[str, ...] | None, n: int | None) -> dict:
    """A map of counts: by reason (one of ``keys``) or, ``keys`` None, by robot id < n."""
    x = d.get(name, {})
    if not isinstance(x, dict):
        raise BadMessage(f"{name}: want a map of counts")
    out: dict = {}
    for key, v in x.items():
        if keys is not None:
            if key not in keys:
                raise BadMessage(f"{name}: unknown reason {key!r:.30}")
        else:
            if not (isinstance(key, str) and key.isdigit() and len(key) <= 7):
                raise BadMessage(f"{name}: bad robot id {key!r:.20}")
            key = int(key)
            if n is not None and key >= n:
                raise BadMessage(f"{name}: robot id {key} outside 0..{n - 1}")
        if type(v) is not int or not 0 <= v <= MAX_TICK * 1000:
            raise BadMessage(f"{name}: want counts >= 0")
        out[key] = v
    return out


def decode_judge(payload, swarm: str | None = None, n: int | None = None) -> JudgeMsg:
    """A message from the judge key (its robot ids < n); BadMessage if malformed."""
    d = _unpack(payload)
    _head(d, ("judge",), swarm)
    k = _int(d, "k", 0, MAX_TICK)
    final = d.get("final")
    if type(final) is not bool:
        raise BadMessage("final: want a bool")
    c = d.get("contacts")
    if not isinstance(c, list) or len(c) != 3 or any(type(x) is not int or x < 0 for x in c):
        raise BadMessage("contacts: want [robot_obstacle, robot_robot, wall] counts")
    per_tick = (k + 1) * (MAX_ID if n is None else n)  # robot-ticks judged, at most
    floats = {}
    for name in _JUDGE_FLOATS:
        floats[name] = None if d.get(name) is None else _float(d, name)
    return JudgeMsg(
        d["swarm"],
        k,
        final,
        (c[0], c[1], c[2]),
        _int(d, "outside", 0, per_tick),
        _int(d, "collisions", 0, per_tick),
        **floats,
        clamped=_counts(d, "clamped", CLAMP_REASONS, n),
        clamped_by=_counts(d, "clamped_by", None, n),
        refused=_counts(d, "refused", REFUSE_REASONS, n),
        refused_by=_counts(d, "refused_by", None, n),
    )
