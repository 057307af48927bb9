"""The world's frame messages (docs/plant.md, ``world/frame``) and the monitor that records from them."""

from __future__ import annotations

import contextlib
import logging
import math
import queue

import msgpack
import pytest
import zenoh
from helpers import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from fincoop_net.net import messages as m
from fincoop_net.net import monitor as mon
from fincoop_net.net.session import make_config
from fincoop_net.rundata import load_run
from fincoop_net.rundir import run_header
from fincoop_net.runlog import RunLogWriter
from fincoop_net.scenario import load

SW = "sw"


def _poses(n: int) -> list[tuple[float, float, float]]:
    return [(0.1 * i + 1 / 3, -0.2 * i - 1 / 7, 0.01 * i) for i in range(n)]


def test_frame_round_trip_is_bit_exact_and_splits_large_swarms():
    n = m.FRAME_ROBOTS + 5
    poses = _poses(n)
    applied = [(1 / (i + 3), -1 / (i + 7)) for i in range(n)]
    parts = m.encode_frames(SW, 7, 0.07, poses, applied)
    assert len(parts) == 2 and all(len(p) <= m.MAX_PAYLOAD for p in parts)
    got = [m.decode_frame(p, SW, n) for p in parts]
    assert [f.i0 for f in got] == [0, m.FRAME_ROBOTS]
    assert sum((f.poses for f in got), ()) == tuple(poses)
    assert sum((f.applied for f in got), ()) == tuple(applied)
    assert {(f.k, f.t) for f in got} == {(7, 0.07)}
    (first,) = m.encode_frames(SW, 0, 0.0, poses[:3])
    assert m.decode_frame(first, SW, 3).applied is None  # tick 0: nothing applied yet


def _frame(**change) -> bytes:
    d = {"v": 1, "type": "frame", "swarm": SW, "k": 1, "t": 0.01, "i0": 0, "pose": [0.0, 0.0, 0.0] * 2}
    d.update(change)
    return msgpack.packb({k: v for k, v in d.items() if v is not None}, use_bin_type=True)


@pytest.mark.parametrize(
    "change",
    [
        {"i0": 1},  # robots 1, 2 of a swarm of 2
        {"pose": [0.0] * 5},
        {"pose": []},
        {"pose": [0.0, 0.0, float("nan")] * 2},
        {"pose": [0.0, True, 0.0] * 2},
        {"applied": [0.0] * 3},
        {"applied": [0.0, float("inf")] * 2},
        {"swarm": "other"},
        {"k": -1},
        {"type": "pose"},
        {"i0": None},
    ],
)
def test_bad_frames_are_rejected(change):
    m.decode_frame(_frame(), SW, 2)
    with pytest.raises(m.BadMessage):
        m.decode_frame(_frame(**change), SW, 2)


@settings(max_examples=examples(300), deadline=None)
@given(st.binary(max_size=300))
def test_junk_frames_only_ever_raise_bad_message(data):
    with contextlib.suppress(m.BadMessage):
        m.decode_frame(data, SW, 5)


def _state(i: int, k: int, pos) -> bytes:
    return m.encode_state(m.StateMsg(SW, i, k, k * 0.01, pos, (0.5, 0.5), pos))


def test_monitor_records_the_commands_the_world_applied_from_its_frames(tmp_path):
    """With frames the monitor records each robot's pose and the command the world applied
    (a hold or a stop shows as such), not what the robot sent; and it stops taking the
    per-robot pose and cmd streams."""
    scn = load("paper-ring5")
    n = scn.n
    pos = [(float(x), float(y)) for x, y in scn.initial]
    heads = [(x, y, 0.0) for x, y in pos]
    applied = {1: [(0.1 * i, -0.1 * i) for i in range(n)], 2: [(0.2 * i, 0.0) for i in range(n)]}
    sent = {k: [(9.0, 9.0)] * n for k in (0, 1, 2)}  # what the robots sent: never recorded
    log_path = tmp_path / "run.fclog"
    q: queue.SimpleQueue = queue.SimpleQueue()
    conf = make_config("peer")
    with zenoh.open(conf) as session, RunLogWriter(log_path, run_header(scn, "lockstep", SW)) as writer:
        mo = mon._Monitor(session, scn, SW, "lockstep", q, logging.getLogger("t"), writer)
        try:
            assert not mo.rec.framed
            for k in (0, 1, 2):
                for i in range(n):
                    mo._handle((mon._DATA, m.state_key(SW, i), _state(i, k, pos[i]), 0.0))
                    cmd = m.encode_cmd(m.CmdMsg(SW, i, k, *sent[k][i]))
                    mo._handle((mon._DATA, m.cmd_key(SW, i), cmd, 0.0))
                for part in m.encode_frames(SW, k, k * 0.01, heads, applied.get(k)):
                    mo._handle((mon._DATA, m.frame_key(SW), part, 0.0))
                assert mo.rec.framed  # narrowed at the first frame
                mo._flush()
            assert mo.rec.next_k == 2  # record 2 waits for its states 3 and its frame 3
            assert mo.rejected == 0
            # a frame whose bodies jumped farther than max_speed allows: refused whole
            far = [(x + 1.0, y, th) for x, y, th in heads]
            for part in m.encode_frames(SW, 3, 0.03, far, applied[2]):
                mo._handle((mon._DATA, m.frame_key(SW), part, 0.0))
            assert mo.rejected == 1 and 3 not in mo.rec.poses and 2 not in mo.rec.cmds
        finally:
            mo.close()
    run = load_run(log_path)
    assert run.k_count == 2
    for k in (0, 1):
        assert run.velocities[k].tolist() == [list(c) for c in applied[k + 1]]


# ---------------------------------------------------------------- the pose's sensed list


def _sensed_by_hand(flat, ident: int, n: int):
    """The sensed groups as a plain loop checks them, one value at a time (or None: rejected)."""
    out = []
    for g in range(0, len(flat), 4):
        j, vals = flat[g], flat[g + 1 : g + 4]
        if type(j) is not int or not 0 <= j < n or j == ident:
            return None
        if any(type(v) not in (float, int) or not math.isfinite(v) for v in vals):
            return None
        out.append((j, *(float(v) for v in vals)))
    return tuple(out)


_value = st.one_of(
    st.integers(-3, 12), st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.text(max_size=2)
)


@settings(max_examples=examples(150), deadline=None)
@given(st.lists(st.tuples(st.integers(-2, 12), _value, _value, _value), max_size=6))
def test_pose_sensed_lists_are_checked_value_by_value(groups):
    n, ident = 10, 3
    flat = [v for g in groups for v in g]
    d = {"v": 1, "type": "pose", "swarm": SW, "id": ident, "k": 4, "t": 0.04, "pose": [0.0, 0.0, 0.0]}
    d |= {"ks": 4, "sensed": flat}
    payload = msgpack.packb(d, use_bin_type=True)
    want = _sensed_by_hand(flat, ident, n)
    if want is None:
        with pytest.raises(m.BadMessage):
            m.decode_pose(payload, ident, SW, n)
    else:
        got = m.decode_pose(payload, ident, SW, n).sensed
        assert got == want and all(type(v) is float for g in got for v in g[1:])
