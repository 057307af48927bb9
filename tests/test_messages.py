"""Wire schema (net/wire.py, plant_messages.py, guards.py): round trips, validation, junk never crashes."""

from __future__ import annotations

import contextlib
import math
import time

import msgpack
import pytest
from helpers import examples
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fincoop_net.net import messages as m
from fincoop_net.net import plant_messages, wire

SW = "paper-ring5"


def _state(**kw) -> m.StateMsg:
    base = dict(swarm=SW, id=3, k=7, t=0.07, pos=(0.1, -2.3), vel=(0.5, 1e-300), z=(0.1, -2.3))
    base.update(kw)
    return m.StateMsg(**base)


def _tick(**kw) -> m.TickMsg:
    base = dict(
        swarm=SW, k=7, t=0.07, dt=0.01, U=(0.0, -1.0), dU=(0.3, 0.0), sent=1.7e9, U_next=(0.003, -1.0)
    )
    base.update(kw)
    return m.TickMsg(**base)


def _raw(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def test_state_round_trip_is_bit_exact():
    s = _state(pos=(math.pi, -1 / 3), z=(math.e, 5e-324), ready=False)
    assert m.decode_state(m.encode_state(s), 3, SW) == s
    s0 = _state(k=0, t=0.0, ready=True, pid=1234, host="robot-a")
    assert m.decode_state(m.encode_state(s0), 3, SW) == s0


def test_tick_stop_stats_round_trip():
    t = _tick()
    assert m.decode_clock(m.encode_tick(t), SW) == t
    assert m.decode_tick(m.encode_tick(t)) == t
    assert m.decode_clock(m.encode_tick(_tick(U_next=None))).U_next is None
    stop = m.StopMsg(SW, 4000, 40.0, "done", 99, 4001, 20000, 3)
    assert m.decode_clock(m.encode_stop(stop), SW) == stop
    stats = m.StatsMsg(SW, 2, 77, 10, 30, 1, 0, {"1": 10, "3": 10, "clock": 10})
    assert m.decode_state(m.encode_stats(stats), 2, SW) == stats
    timed = m.StatsMsg(SW, 2, 77, 10, 30, 1, 0, {"1": 10}, cpu_s=1.25)
    assert m.decode_state(m.encode_stats(timed), 2, SW) == timed


def test_sender_id_must_match_key():
    with pytest.raises(m.BadMessage, match="does not match key id"):
        m.decode_state(m.encode_state(_state(id=3)), 4, SW)


def test_wrong_swarm_rejected():
    with pytest.raises(m.BadMessage, match="swarm"):
        m.decode_state(m.encode_state(_state()), 3, "other")


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"v": 2}, "schema version"),
        ({"v": True}, "schema version"),
        ({"type": "tick"}, "type"),
        ({"k": -1}, "outside"),
        ({"k": 1.0}, "want int"),
        ({"k": True}, "want int"),
        ({"id": "3"}, "want int"),
        ({"t": "0.1"}, "want number"),
        ({"t": float("nan")}, "not finite"),
        ({"pos": [0.0, float("inf")]}, "not finite"),
        ({"pos": [0.0]}, "want \\[x, y\\]"),
        ({"pos": [0.0, 1.0, 2.0]}, "want \\[x, y\\]"),
        ({"vel": ["a", 1.0]}, "want numbers"),
        ({"z": None}, "want \\[x, y\\]"),
        ({"ready": 1}, "want bool"),
        ({"swarm": 5}, "swarm"),
    ],
)
def test_state_field_validation(change, reason):
    d = msgpack.unpackb(m.encode_state(_state()))
    d.update(change)
    with pytest.raises(m.BadMessage, match=reason):
        m.decode_state(_raw(d), 3, SW)


def test_missing_field_rejected():
    for name in ("id", "k", "t", "pos", "vel", "z", "type", "swarm", "v"):
        d = msgpack.unpackb(m.encode_state(_state()))
        del d[name]
        with pytest.raises(m.BadMessage):
            m.decode_state(_raw(d), 3, SW)


@pytest.mark.parametrize(
    "change, reason",
    [({"dt": 0.0}, "dt"), ({"dt": -0.01}, "dt"), ({"U": [1, 2, 3]}, "U"), ({"sent": None}, "sent")],
)
def test_tick_field_validation(change, reason):
    d = msgpack.unpackb(m.encode_tick(_tick()))
    d.update(change)
    with pytest.raises(m.BadMessage, match=reason):
        m.decode_clock(_raw(d), SW)


def test_stop_is_not_a_tick():
    stop = m.encode_stop(m.StopMsg(SW, 1, 0.01, "done"))
    with pytest.raises(m.BadMessage, match="stop message"):
        m.decode_tick(stop)


def test_unknown_fields_are_ignored():
    d = msgpack.unpackb(m.encode_state(_state()))
    d["future_field"] = {"nested": [1, 2]}
    assert m.decode_state(_raw(d), 3, SW) == _state()


def test_bounded_sizes():
    big = b"\x00" * (m.MAX_PAYLOAD + 1)
    with pytest.raises(m.BadMessage, match="oversized"):
        m.decode_state(big, 0)
    d = msgpack.unpackb(m.encode_state(_state()))
    d["host"] = "h" * 1000  # longer than the unpacker's string cap
    with pytest.raises(m.BadMessage, match="not msgpack"):
        m.decode_state(_raw(d), 3, SW)
    d = msgpack.unpackb(m.encode_state(_state()))
    d["junk"] = list(range(1000))  # longer than the array cap
    with pytest.raises(m.BadMessage, match="not msgpack"):
        m.decode_state(_raw(d), 3, SW)
    with pytest.raises(m.BadMessage):
        m.decode_state(_raw([[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]), 0)


def test_truncated_and_garbage():
    good = m.encode_state(_state())
    for cut in range(len(good)):
        with pytest.raises(m.BadMessage):
            m.decode_state(good[:cut], 3, SW)
    with pytest.raises(m.BadMessage, match="not msgpack"):
        m.decode_state(good + b"\x00", 3, SW)  # trailing bytes
    with pytest.raises(m.BadMessage, match="not a map"):
        m.decode_clock(_raw([1, 2, 3]))
    with pytest.raises(m.BadMessage):
        m.decode_clock("a string, not bytes")


def test_encoder_refuses_what_receivers_reject():
    per = {f"{i:016d}": 2**40 for i in range(1000)}  # ~25 kB: more than MAX_PAYLOAD
    with pytest.raises(ValueError, match="MAX_PAYLOAD"):
        m.encode_stats(m.StatsMsg(SW, 0, 1, 0, 0, 0, 0, per))


def test_keys():
    assert m.state_key(SW, 12) == "fincoop/paper-ring5/robot/12/state"
    assert m.clock_key(SW) == "fincoop/paper-ring5/clock"
    assert m.alive_key(SW, "robot", 3) == "fincoop/paper-ring5/alive/robot/3"
    assert m.parse_state_key("fincoop/paper-ring5/robot/12/state", SW) == 12
    for bad in (
        "fincoop/paper-ring5/robot/x/state",
        "fincoop/paper-ring5/robot/012/state",
        "fincoop/other/robot/1/state",
        "fincoop/paper-ring5/robot/1/state/extra",
        "fincoop/paper-ring5/clock",
    ):
        with pytest.raises(m.BadMessage):
            m.parse_state_key(bad, SW)
    assert m.parse_alive_key("fincoop/s/alive/robot/3", "s") == ("robot", "3")
    for bad in ("a/b", "x*y", "", "a" * 65, "has space"):
        with pytest.raises(ValueError):
            m.check_swarm(bad)


def test_tick_order():
    order = m.TickOrder()
    assert order.accept(1, 0)
    assert not order.accept(1, 0)  # repeated state 0: ignored, not an error
    assert order.accept(1, 5)
    assert order.accept(2, 0)  # per sender
    with pytest.raises(m.BadMessage, match="backwards"):
        order.accept(1, 4)


def test_tick_order_refuses_ticks_outside_the_run_or_far_ahead_and_records_nothing():
    order = m.TickOrder(100, slack=2)
    assert order.accept("clock", 0) and order.accept("clock", 1)
    for k in (101, 10**9 - 5, 50):  # outside 0..K; inside, but far from tick 1
        with pytest.raises(m.BadMessage, match="outside|implausibly"):
            order.accept("clock", k)
        assert order.newest["clock"] == 1 and order.front == 1
    assert order.accept("clock", 2)  # the genuine stream goes on
    order.advance(10)  # the receiver's own progress moves the window
    assert order.accept(3, 12)
    # a receiver that was away: a far tick is taken once its sender's next one follows it
    with pytest.raises(m.BadMessage):
        order.accept(4, 80)
    assert order.accept(4, 81) and order.front == 81
    # ... and that refusal is withdrawn (genuine, it only came first); a lone forgery is not
    assert order.withdrawn == 1 and order.withdrawn_reasons == {"tick 80 implausibly far ahead of tick 12": 1}
    with pytest.raises(m.BadMessage):
        order.accept(5, 95)
    assert order.accept(5, 82) and order.withdrawn == 1
    # realtime: wall time since the front last moved widens the window
    rt = m.TickOrder(10_000, slack=2, dt=0.001)
    rt.accept(0, 0)
    time.sleep(0.05)
    assert rt.accept(0, 60)


def test_rejects_are_counted_and_rate_limited(caplog):
    import logging

    r = m.Rejects(logging.getLogger("t"), every_s=3600)
    for _ in range(50):
        r.reject("k", m.BadMessage("not msgpack: FormatError"))
    assert r.total == 50
    assert r.by_reason == {"not msgpack": 50}
    assert len([rec for rec in caplog.records if rec.name == "t"]) == 1


@settings(max_examples=examples(400), deadline=None)
@given(st.binary(max_size=300), st.integers(0, 10))
def test_junk_bytes_only_ever_raise_bad_message(data, key_id):
    for decode in (lambda: m.decode_state(data, key_id, SW), lambda: m.decode_clock(data, SW)):
        with contextlib.suppress(m.BadMessage):
            decode()


_leaf = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=5)
    | st.binary(max_size=5)
)
_junk_values = st.recursive(
    _leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4)
)


@settings(max_examples=examples(150), deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(
            [
                "v",
                "type",
                "swarm",
                "id",
                "k",
                "t",
                "pos",
                "vel",
                "z",
                "ready",
                "dt",
                "U",
                "dU",
                "sent",
                "reason",
                "per_sender",
                "pid",
                "host",
            ]
        ),
        _junk_values,
    )
)
def test_wrong_typed_maps_only_ever_raise_bad_message(fields):
    payload = _raw(fields)
    for decode in (lambda: m.decode_state(payload, 3, SW), lambda: m.decode_clock(payload, SW)):
        try:
            msg = decode()
        except m.BadMessage:
            continue
        # whatever got through is well-formed: finite floats, ints where ints belong
        for name in ("t", "dt", "sent"):
            if hasattr(msg, name):
                assert math.isfinite(getattr(msg, name))
        assert type(msg.k if hasattr(msg, "k") else 0) is int


# The decoders' flat tests (wire._fast_*, plant_messages._fast_cmd) must accept only what the
# field-by-field walk accepts, and build the same message: maps near the common shape, each
# field perturbed.
_near_float = st.floats() | st.integers(-3, 3) | st.booleans() | st.none() | st.just("x")
_near_vec = st.lists(_near_float, min_size=0, max_size=3) | _near_float
_FIELDS = {
    "state": dict(
        v=1, type="state", swarm=SW, id=3, k=7, t=0.07, pos=[0.1, -2.3], vel=[0.5, 0.0], z=[0.1, -2.3]
    ),
    "tick": dict(
        v=1,
        type="tick",
        swarm=SW,
        k=7,
        t=0.07,
        dt=0.01,
        U=[0.0, -1.0],
        dU=[0.3, 0.0],
        sent=1.7e9,
        U_next=[0.0, -1.0],
    ),
    "cmd": dict(v=1, type="cmd", swarm=SW, id=3, k=7, a=0.2, b=-0.1, at=[0.1, 0.2, 0.3]),
}
_PERTURB = {
    "swarm": st.sampled_from([SW, "other", 3, "x" * 70]),
    "type": st.sampled_from(["state", "tick", "cmd", "stats", "stop", 1]),
    "id": st.sampled_from([3, 4, -1, True, 3.0, 10**7]),
    "k": st.sampled_from([7, 0, -1, 10**9, 10**9 + 1, True, 7.0]),
    "ready": st.sampled_from([True, False, 1, None]),
    "pid": st.sampled_from([12, -1, None]),
    "host": st.sampled_from(["h", None, 3]),
}


@settings(max_examples=examples(200), deadline=None)
@given(
    st.sampled_from(sorted(_FIELDS)),
    st.data(),
)
def test_fast_paths_accept_a_subset_of_the_walk_and_agree(kind, data):
    d = dict(_FIELDS[kind])
    for name in data.draw(st.lists(st.sampled_from([*d, "ready", "pid", "host"]), max_size=3, unique=True)):
        if data.draw(st.booleans()):
            d.pop(name, None)
        elif name in _PERTURB:
            d[name] = data.draw(_PERTURB[name])
        else:
            d[name] = data.draw(_near_vec if isinstance(d.get(name), list) else _near_float)
    fast, walk = {
        "state": (lambda: wire._fast_state(d, 3, SW), lambda: wire._walk_state(d, 3, SW)),
        "tick": (lambda: wire._fast_tick(d, SW), lambda: wire._walk_clock(d, SW)),
        "cmd": (lambda: plant_messages._fast_cmd(d, 3, SW), lambda: plant_messages._walk_cmd(d, 3, SW)),
    }[kind]
    got = fast()
    if got is None:
        return  # the walk decides (and names the problem)
    assert got == walk()


def test_fast_paths_take_the_common_shape():
    """The messages robots and the world send every tick go through the flat tests."""
    state = msgpack.unpackb(m.encode_state(_state()))
    assert wire._fast_state(state, 3, SW) == wire._walk_state(state, 3, SW)
    tick = msgpack.unpackb(m.encode_tick(_tick()))
    assert wire._fast_tick(tick, SW) == wire._walk_clock(tick, SW)
    for at in (None, (0.1, 0.2, 0.3)):
        cmd = msgpack.unpackb(m.encode_cmd(m.CmdMsg(SW, 3, 7, 0.2, -0.1, at)))
        assert plant_messages._fast_cmd(cmd, 3, SW) == plant_messages._walk_cmd(cmd, 3, SW) is not None


_wire_float = st.floats(allow_nan=False, allow_infinity=False) | st.sampled_from([-0.0, 5e-324, 1.7e308])
_wire_vec = st.tuples(_wire_float, _wire_float)


@settings(max_examples=examples(150), deadline=None)
@given(
    st.sampled_from([SW, "s", "x" * 64, "é"]),
    st.sampled_from([0, 3, 127, 128, 255, 256, 65535, 65536, 10**6]),
    st.integers(1, 10**9) | st.sampled_from([1, 127, 128, 255, 256, 65535, 65536, 10**9]),
    _wire_float,
    _wire_vec,
    _wire_vec,
    _wire_vec,
)
@example("paper-ring5", 0, 1, 1.7e308, (0.0, 0.0), (0.0, 0.0), (1.7e308, -1.6023068651376842e308))
def test_state_payload_is_encode_states_bytes_and_decodes_as_the_map_would(sw, ident, k, t, pos, vel, z):
    """The robot's per-tick state (wire.state_payload) is encode_state's bytes, and the
    template read of decode_state gives what msgpack and the flat test give."""
    s = m.StateMsg(sw, ident, k, t, pos, vel, z)
    data = m.encode_state(s)
    assert m.state_payload(sw, ident, k, t, pos, vel, z) == data
    d = wire._unpack(data)
    want = wire._fast_state(d, ident, sw)
    assert m.decode_state(data, ident, sw) == want
    got = wire._template_state(data, ident, sw)
    # only a sum of the floats that overflows (each finite) leaves the decision to msgpack: the
    # template's own sum, in its order (another order can stay finite where this one overflows)
    total = t + pos[0] + pos[1] + vel[0] + vel[1] + z[0] + z[1]
    assert got == want or (got is None and not math.isfinite(total))


def _mutated(good: bytes, at: int, byte: int, cut: int | None) -> bytes:
    """``good`` with byte ``at`` set to ``byte``, then ``cut`` bytes off its end (-1: one
    appended), then, unless ``at % 7``, cut at ``at``: down to nothing."""
    data = bytearray(good)
    data[min(at, len(data) - 1)] = byte
    data = bytes(data)
    if cut is not None:
        data = data[:-cut] if cut > 0 else data + b"\x00"
    return data[: len(data) if at % 7 else at]


@settings(max_examples=examples(300), deadline=None)
@given(st.integers(0, 121), st.integers(0, 255), st.sampled_from([None, 1, -1, 3]))
def test_state_template_accepts_only_what_the_map_path_accepts(at, byte, cut):
    """Any byte of a state changed, or its length: the template read takes it only as the
    msgpack path would (the same message), else msgpack and the checks decide."""
    good = m.encode_state(_state(k=300))
    data = _mutated(good, at, byte, cut)
    got = wire._template_state(data, 3, SW)
    try:
        d = wire._unpack(data)
        want = wire._fast_state(d, 3, SW) or wire._walk_state(d, 3, SW)
    except m.BadMessage as e:
        assert got is None, e
        with pytest.raises(m.BadMessage):
            m.decode_state(data, 3, SW)
        return
    assert got is None or got == want
    assert m.decode_state(data, 3, SW) == want


@settings(max_examples=examples(100), deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 99),
            st.floats(-5, 5, allow_nan=False),
            st.floats(-5, 5, allow_nan=False),
            st.floats(-4, 4, allow_nan=False),
        ),
        max_size=m.MAX_SENSED + 3,
    )
)
def test_the_worlds_pose_payload_is_encode_pose(sensed):
    """The world's per-tick encoder sends the very bytes of ``encode_pose`` (at most
    MAX_SENSED groups: the world cuts the list as encode_pose does)."""
    pose = [0.25, -1.5, 0.3]
    flat = [v for g in sensed[: m.MAX_SENSED] for v in g]
    want = m.encode_pose(m.PoseMsg(SW, 3, 7, 0.35, tuple(pose), 6, tuple(sensed)))
    assert m.pose_payload(SW, 3, 7, 0.35, pose, 6, flat) == want


def _pose_map(sensed) -> dict:
    flat = [v for g in sensed for v in g]
    return dict(v=1, type="pose", swarm=SW, id=3, k=300, t=3.0, pose=[0.25, -1.5, 0.3], ks=299, sensed=flat)


_SENSED = st.lists(
    st.tuples(
        st.integers(0, 299),
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(-5, 5, allow_nan=False),
        st.floats(-4, 4, allow_nan=False),
    ),
    max_size=m.MAX_SENSED + 2,
)


@settings(max_examples=examples(200), deadline=None)
@given(_SENSED)
@example([(299, 1.7e308, 0.0, 0.0), (4, 1.7e308, 0.0, 0.0)])  # finite, but the sum overflows
@example([(3, 0.0, 0.0, 0.0)])  # the robot itself among the sensed: refused either way
def test_pose_template_is_the_map_and_decodes_as_msgpack_would(sensed):
    """A plant's pose (plant_messages.pose_payload, the template's layout) unpacks to the map
    msgpack would write, and decode_pose's template read gives what the map path gives --
    or leaves the decision to it (None), never taking what it refuses."""
    d = _pose_map(sensed[: m.MAX_SENSED])
    data = m.pose_payload(SW, 3, d["k"], d["t"], d["pose"], d["ks"], d["sensed"])
    assert _raw(msgpack.unpackb(data)) == _raw(d)  # (as bytes: a nan is not equal to itself)
    got = plant_messages._template_pose(data, 3, SW, 299, True)
    try:
        want = m.decode_pose(_raw(d), 3, SW, 300)  # the same map in msgpack's bytes: the map path
    except m.BadMessage:
        assert got is None
        with pytest.raises(m.BadMessage):
            m.decode_pose(data, 3, SW, 300)
        return
    # only a sum of the floats that overflows (each finite) leaves the decision to msgpack: the
    # template's own sums, in its order
    xs, ys, ths = ([g[i] for g in sensed[: m.MAX_SENSED]] for i in (1, 2, 3))
    assert got == want or (got is None and not math.isfinite(sum(xs) + sum(ys) + sum(ths)))
    assert m.decode_pose(data, 3, SW, 300) == want
    assert m.decode_pose(data, 3, SW, 300, sensed=False) == want._replace(sensed=())


@settings(max_examples=examples(300), deadline=None)
@given(st.integers(0, 200), st.integers(0, 255), st.sampled_from([None, 1, -1, 30]))
def test_pose_template_accepts_only_what_the_map_path_accepts(at, byte, cut):
    """Any byte of a pose changed, or its length: the template read takes it only as the
    msgpack path would (the same message), else msgpack and the checks decide."""
    d = _pose_map([(1, 0.5, 0.5, 0.0), (200, -1.0, 2.0, 3.0), (7, 0.0, 0.0, 0.0), (4, 1.0, 1.0, 1.0)])
    good = m.pose_payload(SW, 3, d["k"], d["t"], d["pose"], d["ks"], d["sensed"])
    data = _mutated(good, at, byte, cut)
    got = plant_messages._template_pose(data, 3, SW, 299, True)
    try:
        want = m.decode_pose(data, 3, SW, 300)
    except m.BadMessage:
        assert got is None
        return
    assert got is None or got == want
    # the map path alone (no template) decides the same
    d2 = plant_messages.msgpack.unpackb(data, strict_map_key=False)
    assert m.decode_pose(_raw(d2), 3, SW, 300) == want


_FLOAT = st.floats(allow_nan=True, allow_infinity=True)


def _cmd_by_map(data: bytes):
    """Robot 3's command as the msgpack (map) path reads ``data``; None where it refuses it."""
    try:
        u = wire._unpack(data)
        return plant_messages._fast_cmd(u, 3, SW) or plant_messages._walk_cmd(u, 3, SW)
    except m.BadMessage:
        return None


@settings(max_examples=examples(200), deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    _FLOAT,
    _FLOAT,
    st.none() | st.tuples(_FLOAT, st.floats(-5, 5, allow_nan=False), st.floats(-4, 4, allow_nan=False)),
)
@example(7, 1.7e308, 1.7e308, None)  # finite, but the sum overflows
def test_cmd_template_is_the_map_and_decodes_as_msgpack_would(k, a, b, at):
    """A robot's command (encode_cmd, by the template) is the bytes msgpack writes for its map,
    and decode_cmd's template read gives what the map path gives, or leaves it to it."""
    d = dict(v=1, type="cmd", swarm=SW, id=3, k=k, a=a, b=b)
    if at is not None:
        d["at"] = list(at)
    data = m.encode_cmd(m.CmdMsg(SW, 3, k, a, b, at))
    assert data == _raw(d)
    got = plant_messages._template_cmd(data, 3, SW)
    want = _cmd_by_map(data)
    if want is None:  # refused by the map path: by the template and decode_cmd too
        assert got is None
        with pytest.raises(m.BadMessage):
            m.decode_cmd(data, 3, SW)
        return
    total = [a + b] + ([] if at is None else [sum(at)])
    assert got == want or (got is None and not all(map(math.isfinite, total)))
    assert m.decode_cmd(data, 3, SW) == want


@settings(max_examples=examples(300), deadline=None)
@given(st.integers(0, 90), st.integers(0, 255), st.sampled_from([None, 1, -1, 3]), st.booleans())
def test_cmd_template_accepts_only_what_the_map_path_accepts(at, byte, cut, planned):
    """Any byte of a command changed, or its length: the template read takes it only as the
    msgpack path would (the same message), else msgpack and the checks decide."""
    good = m.encode_cmd(m.CmdMsg(SW, 3, 300, 0.25, -0.5, (1.0, 2.0, 0.5) if planned else None))
    data = _mutated(good, at, byte, cut)
    got = plant_messages._template_cmd(data, 3, SW)
    want = _cmd_by_map(data)
    if want is None:  # refused by the map path: by the template and decode_cmd too
        assert got is None
        with pytest.raises(m.BadMessage):
            m.decode_cmd(data, 3, SW)
        return
    assert got is None or got == want
    assert m.decode_cmd(data, 3, SW) == want


def _number(x) -> bool:
    return type(x) in (int, float) and math.isfinite(x)


@settings(max_examples=examples(300), deadline=None)
@given(
    st.sampled_from(["swarm", "id", "k", "ks", "t", "pose", "type"]),
    st.sampled_from(
        [None, 3, -1, 7, 8, 0.5, True, "x", SW, "pose", [0.1, 0.2], [0.1, 0.2, math.nan], [1, 2, 3]]
    ),
)
def test_pose_header_is_decoded_by_the_schema(name, value):
    """A pose with one header field changed is taken exactly when the schema allows it (ints
    where floats may be: the walk's case, not the flat test's), with the same values."""
    d = dict(
        v=1, type="pose", swarm=SW, id=3, k=7, t=0.35, pose=[0.1, 0.2, 0.3], ks=6, sensed=[1, 0.5, 0.5, 0.0]
    )
    d[name] = value
    ok = (
        d["type"] == "pose"
        and d["swarm"] == SW
        and type(d["id"]) is int
        and d["id"] == 3
        and type(d["k"]) is int
        and type(d["ks"]) is int
        and 0 <= d["ks"] <= d["k"]
        and _number(d["t"])
        and isinstance(d["pose"], list)
        and len(d["pose"]) == 3
        and all(map(_number, d["pose"]))
    )
    try:
        got = m.decode_pose(_raw(d), 3, SW, n=5)
    except m.BadMessage:
        assert not ok
        return
    assert ok
    assert (got.k, got.ks, got.id, got.t) == (d["k"], d["ks"], 3, float(d["t"]))
    assert got.pose == tuple(float(x) for x in d["pose"]) and got.sensed == ((1, 0.5, 0.5, 0.0),)
