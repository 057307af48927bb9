"""The plant boundary's messages (docs/plant.md): pose, cmd, the world's frame and judgement."""

from __future__ import annotations

import math
import struct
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
    fixed_head,
    packer,
    uint_at,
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
    most MAX_SENSED groups. The per-tick path of a plant (N of these a tick), without the
    ``PoseMsg`` and the conversions of ``encode_pose``; in the template's layout
    (``pose_template``) when every part has the types it takes."""
    ids = flat[0::4]
    if (
        type(t) is float
        and len(flat) % 4 == 0
        and len(ids) <= MAX_SENSED
        and len(pose) == 3
        and set(map(type, pose)) == {float}
        and set(map(type, ids)) <= {int}
        and (not ids or (min(ids) >= 0 and max(ids) <= 0xFFFF))
        and set(map(type, flat[1::4])) | set(map(type, flat[2::4])) | set(map(type, flat[3::4])) <= {float}
    ):
        groups = b"".join([pose_group(*flat[g : g + 4]) for g in range(0, len(flat), 4)])
        out = pose_template(swarm, ident, k, t, pose, ks, groups, len(ids))
        if out is not None:
            return out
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


# A pose of the 9 keys of pose_payload in its order, floats as float64 and every sensed
# robot's id as a uint16, is one byte layout but for the swarm, the robot's id, k, ks and
# how many robots it senses: the plant packs each sensed robot's group once a tick (every
# robot that senses it gets the same 30 bytes) and a robot reads its pose with one struct
# for the header and one for the groups, no map or list objects. Still msgpack: any decoder
# reads the same map (a uint16 where the shortest form would be a fixint is the same int).
_POSE_MID = struct.Struct(">3sd7sdBdBd3s")  # t, pose: the constants between the floats, up to ks
_POSE_SEPS = (b"\xa1t\xcb", b"\xa4pose\x93\xcb", 0xCB, 0xCB, b"\xa2ks")
_SENSED_KEY = b"\xa6sensed"
_POSE_GROUP = struct.Struct(">BHBdBdBd")  # one sensed robot: uint16 id, x, y, heading
_CD = [b"\xcd" * i for i in range(MAX_SENSED + 1)]
_CB = [b"\xcb" * i for i in range(MAX_SENSED + 1)]
_group_structs: dict[int, struct.Struct] = {}


def pose_group(j: int, x: float, y: float, th: float) -> bytes:
    """One sensed robot's bytes in a pose (``pose_template``): 0 <= j <= 0xFFFF, floats."""
    return _POSE_GROUP.pack(0xCD, j, 0xCB, x, 0xCB, y, 0xCB, th)


def pose_template(
    swarm: str, ident: int, k: int, t: float, pose: list, ks: int, groups: bytes, count: int
) -> bytes | None:
    """The pose message of ``pose_payload`` from ``count`` <= MAX_SENSED sensed robots'
    ``groups`` (``pose_group`` each, joined); None if it would exceed MAX_PAYLOAD."""
    p = packer()
    mid = _POSE_MID.pack(
        _POSE_SEPS[0], t, _POSE_SEPS[1], pose[0], 0xCB, pose[1], 0xCB, pose[2], _POSE_SEPS[4]
    )
    n = 4 * count
    arr = bytes((0x90 | n,)) if n < 16 else b"\xdc" + n.to_bytes(2, "big")
    out = fixed_head("pose", 9, swarm, ident) + p.pack(k) + mid + p.pack(ks) + _SENSED_KEY + arr + groups
    return out if len(out) <= MAX_PAYLOAD else None


def _groups_struct(count: int) -> struct.Struct:
    """``count`` groups' ids and floats; the markers between them are read as pad bytes
    (checked by the caller on the bytes themselves)."""
    got = _group_structs.get(count)
    if got is None:
        got = _group_structs[count] = struct.Struct(">" + "xHxdxdxd" * count)
    return got


def _template_pose(p: bytes, key_id: int, swarm: str, hi: int, sensed: bool) -> PoseMsg | None:
    """The pose in ``p`` if it has exactly the layout ``pose_template`` writes, every float
    finite, every sensed id <= ``hi`` and not ``key_id``; else None (then msgpack and the
    checks decide). It accepts only bytes that the flat test of the unpacked map accepts too,
    and builds the same message."""
    head = fixed_head("pose", 9, swarm, key_id)
    if not p.startswith(head) or (got := uint_at(p, len(head))) is None:
        return None
    k, at = got
    end = at + _POSE_MID.size
    if k > MAX_TICK or len(p) < end:
        return None
    v = _POSE_MID.unpack_from(p, at)
    if v[0::2] != _POSE_SEPS or (got := uint_at(p, end)) is None:
        return None
    ks, at = got
    t, x, y, th = v[1::2]
    if ks > k or p[at : at + 7] != _SENSED_KEY or len(p) <= at + 7 or not _isfinite(t + x + y + th):
        return None
    b, at = p[at + 7], at + 8
    if 0x90 <= b <= 0x9F:
        n = b - 0x90
    elif b == 0xDC and len(p) >= at + 2:
        n, at = int.from_bytes(p[at : at + 2], "big"), at + 2
    else:
        return None
    count = n // 4
    if n % 4 or count > MAX_SENSED or len(p) - at != _POSE_GROUP.size * count:
        return None
    pose = (x, y, th)
    if not count:
        return PoseMsg(swarm, key_id, k, t, pose, ks, ())
    size = _POSE_GROUP.size
    if (
        p[at::size] != _CD[count]  # each group's uint16 marker, then its three float64 markers
        or p[at + 3 :: size] != _CB[count]
        or p[at + 12 :: size] != _CB[count]
        or p[at + 21 :: size] != _CB[count]
    ):
        return None
    g = _groups_struct(count).unpack_from(p, at)
    ids, xs, ys, ths = g[0::4], g[1::4], g[2::4], g[3::4]
    if max(ids) > hi or key_id in ids or not _isfinite(sum(xs) + sum(ys) + sum(ths)):
        return None
    return PoseMsg(swarm, key_id, k, t, pose, ks, tuple(zip(ids, xs, ys, ths, strict=True)) if sensed else ())


def decode_pose(
    payload, key_id: int, swarm: str | None = None, n: int | None = None, sensed: bool = True
) -> PoseMsg:
    """A message from a robot's pose key; its ``id`` must equal the key's, sensed ids < n.
    ``sensed=False``: the sensed robots are not read (a recorder that only needs the pose)."""
    hi = MAX_ID if n is None else n - 1
    if type(payload) is bytes and swarm is not None and len(swarm) <= 64 and 0 <= key_id <= MAX_ID:
        msg = _template_pose(payload, key_id, swarm, hi, sensed)
        if msg is not None:
            return msg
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


# A command is one byte layout but for the swarm, the robot's id and k (the 7 keys of
# encode_cmd, or 8 with ``at``; floats as float64): the robot packs it with one struct and the
# plant reads it back with one (decode_cmd falls back to msgpack for any other bytes).
_CMD_TAIL = struct.Struct(">3sd3sd")  # a, b
_CMD_AT_TAIL = struct.Struct(">3sd3sd5sdBdBd")  # a, b, at
_CMD_SEPS = (b"\xa1a\xcb", b"\xa1b\xcb")
_CMD_AT_SEPS = (*_CMD_SEPS, b"\xa2at\x93\xcb", 0xCB, 0xCB)


def encode_cmd(m: CmdMsg) -> bytes:
    """The command as msgpack's map of its fields would be, ints and float64s (the bytes of
    ``_pack`` of that map), by the template."""
    head = fixed_head("cmd", 7 if m.at is None else 8, m.swarm, int(m.id)) + packer().pack(int(m.k))
    c = _CMD_AT_SEPS
    if m.at is None:
        return head + _CMD_TAIL.pack(c[0], m.a, c[1], m.b)
    at = m.at
    return head + _CMD_AT_TAIL.pack(c[0], m.a, c[1], m.b, c[2], at[0], 0xCB, at[1], 0xCB, at[2])


def decode_cmd(payload, key_id: int, swarm: str | None = None) -> CmdMsg:
    """A message from a robot's cmd key; its ``id`` must equal the key's."""
    if type(payload) is bytes and swarm is not None and len(swarm) <= 64 and 0 <= key_id <= MAX_ID:
        msg = _template_cmd(payload, key_id, swarm)
        if msg is not None:
            return msg
    d = _unpack(payload)
    return _fast_cmd(d, key_id, swarm) or _walk_cmd(d, key_id, swarm)


def _template_cmd(p: bytes, key_id: int, swarm: str) -> CmdMsg | None:
    """The command in ``p`` if it has exactly the layout ``encode_cmd`` writes, every float
    finite; else None (then msgpack and the checks decide). It accepts only bytes that the
    flat test of the unpacked map accepts too, and builds the same message."""
    for keys in (7, 8):
        head = fixed_head("cmd", keys, swarm, key_id)
        if p.startswith(head):
            break
    else:
        return None
    tail = _CMD_TAIL if keys == 7 else _CMD_AT_TAIL
    got = uint_at(p, len(head))
    if got is None or got[0] > MAX_TICK or len(p) - got[1] != tail.size:
        return None
    k, at = got
    v = tail.unpack_from(p, at)
    if keys == 7:
        if v[0::2] != _CMD_SEPS or not _isfinite(v[1] + v[3]):
            return None
        return CmdMsg(swarm, key_id, k, v[1], v[3], None)
    if v[0::2] != _CMD_AT_SEPS or not _isfinite(v[1] + v[3]) or not _isfinite(v[5] + v[7] + v[9]):
        return None
    return CmdMsg(swarm, key_id, k, v[1], v[3], (v[5], v[7], v[9]))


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
