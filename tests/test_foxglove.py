"""Foxglove-native MCAP channels and the rosbag2 export, read back by independent readers.

The MCAP export is decoded by the ``mcap`` reader with mcap-protobuf-support (the Foxglove
channels) and json (the fincoop.* channels); the rosbag2 directory by ``rosbags`` and, its
MCAP storage file, by the ``mcap`` reader with mcap-ros2-support. Every message of both
exports is decoded; positions must equal the log's (load_run / runlog.read_log) bit for bit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from typer.testing import CliRunner

from fincoop_net.cli import app
from fincoop_net.export import export_mcap, log_time_ns
from fincoop_net.rundata import load_run
from fincoop_net.rundir import run_header, simulate_to_dir, tick_record
from fincoop_net.runlog import LOG_NAME, RunLogWriter, read_log
from fincoop_net.scenario import load, with_overrides

runner = CliRunner()
FOX_TOPICS = {
    "/fincoop/scene/world": "foxglove.SceneUpdate",
    "/fincoop/scene": "foxglove.SceneUpdate",
    "/fincoop/robots/poses": "foxglove.PosesInFrame",
    "/tf": "foxglove.FrameTransforms",
}


@pytest.fixture(scope="module")
def scn():
    return with_overrides(load("paper-ring5"), duration=1.0)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, scn) -> Path:
    d = tmp_path_factory.mktemp("run")
    simulate_to_dir(scn, d)
    return d


def decode_all(path: Path) -> list[tuple[str, str, int, object]]:
    """(topic, schema name, log_time, decoded) of every message; raises if any fails to decode."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=_json_decoder_factories())
        for sch, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True):
            out.append((ch.topic, sch.name, msg.log_time, dec))
    return out


def _json_decoder_factories():
    """The fincoop.* channels are JSON: a decoder factory for them, so that iter_decoded_messages
    decodes every message of the file, not only the protobuf ones."""
    from mcap.decoder import DecoderFactory

    class Json(DecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    return [Json(), ProtobufDecoders()]


def test_mcap_foxglove_channels(run_dir, scn, tmp_path) -> None:
    run = load_run(run_dir)
    res = export_mcap(run_dir, tmp_path / "run.mcap")
    with open(res.path, "rb") as f:
        reader = make_reader(f, decoder_factories=_json_decoder_factories())
        msgs = [(s, c, m, d) for s, c, m, d in reader.iter_decoded_messages(log_time_order=True)]
        summary = reader.get_summary()
    assert len(msgs) == res.messages  # every message decoded, none skipped
    schemas = summary.schemas
    topics = {c.topic: (c.message_encoding, schemas[c.schema_id].name) for c in summary.channels.values()}
    for topic, name in FOX_TOPICS.items():
        assert topics[topic] == ("protobuf", name)
    start = run.header["started_unix"]
    by: dict[str, list] = {}
    for _, ch, m, d in msgs:
        by.setdefault(ch.topic, []).append((m, d))

    # the static world: workspace box, obstacles to scale, the target path
    ((m, world),) = by["/fincoop/scene/world"]
    ents = {e.id: e for e in world.entities}
    (loop,) = ents["workspace"].lines
    ws = scn.workspace
    assert [(p.x, p.y) for p in loop.points] == [
        (ws.min[0], ws.min[1]),
        (ws.max[0], ws.min[1]),
        (ws.max[0], ws.max[1]),
        (ws.min[0], ws.max[1]),
    ]
    cyl = ents["obstacles"].cylinders
    assert len(cyl) == len(scn.obstacles) > 0
    for c, o in zip(cyl, scn.obstacles, strict=True):
        assert (c.pose.position.x, c.pose.position.y) == o.center
        assert c.size.x == c.size.y == 2 * o.radius
    path = np.array([(p.x, p.y) for p in ents["target_path"].lines[0].points])
    np.testing.assert_array_equal(path, run.targets)

    # per tick: every robot a disk of radius r at the log's position, its k in the metadata
    headings = [r["heading"] for r in read_log(run.log_path).records if r.get("kind") == "tick"]
    assert len(headings) == run.k_count
    scenes = by["/fincoop/scene"]
    assert len(scenes) == run.k_count
    for row, (m, s) in enumerate(scenes):
        assert m.log_time == log_time_ns(start, run.times[row])
        robots = [e for e in s.entities if e.id.startswith("robot/")]
        assert [e.id for e in robots] == [f"robot/{i}" for i in range(run.n)]
        for i, e in enumerate(robots):
            meta = {kv.key: kv.value for kv in e.metadata}
            assert int(meta["k"]) == run.ks[row]
            (c,) = e.cylinders
            assert (c.pose.position.x, c.pose.position.y) == tuple(run.positions[row, i])
            assert c.size.x == 2 * scn.radius
            (arrow,) = e.arrows  # simulate logs headings: an arrow along each robot's heading
            q = arrow.pose.orientation
            assert math.isclose(
                2 * math.atan2(q.z, q.w), math.remainder(headings[row][i], 2 * math.pi), abs_tol=1e-9
            )
        (tgt,) = [e for e in s.entities if e.id == "target"]
        assert (tgt.spheres[0].pose.position.x, tgt.spheres[0].pose.position.y) == tuple(run.targets[row])
    for row, (_, p) in enumerate(by["/fincoop/robots/poses"]):
        assert p.frame_id == "world"
        np.testing.assert_array_equal([(q.position.x, q.position.y) for q in p.poses], run.positions[row])
    for row, (m, tf) in enumerate(by["/tf"]):
        assert [t.child_frame_id for t in tf.transforms] == [f"robot_{i}" for i in range(run.n)]
        np.testing.assert_array_equal(
            [(t.translation.x, t.translation.y) for t in tf.transforms], run.positions[row]
        )
        assert tf.transforms[0].timestamp.seconds * 10**9 + tf.transforms[0].timestamp.nanos == m.log_time


def _gappy_run(tmp_path: Path, scn, headings: bool = False) -> Path:
    """A log by hand: robot 1 silent for ticks 5..9 (realtime 'missing')."""
    from fincoop_net.core.agent import tick_of

    with RunLogWriter(tmp_path / LOG_NAME, run_header(scn, "realtime", scn.name)) as w:
        for k in range(20):
            tk = tick_of(scn, k)
            pos = np.array(scn.initial, dtype=float) + 0.01 * k
            missing = [1] if 5 <= k < 10 else []
            w.write(tick_record(k, tk.t, tk.U, tk.dU, pos, np.zeros_like(pos), missing=missing))
        w.write({"kind": "end", "t": 0.19, "ticks": 19, "reason": "done"})
    return tmp_path


def test_mcap_missing_robot_and_headings(tmp_path, scn) -> None:
    run = load_run(_gappy_run(tmp_path, scn))
    run.headings = np.tile(np.linspace(0, math.pi, run.n), (run.k_count, 1))  # as a log with headings
    res = export_mcap(run, tmp_path / "h.mcap")
    msgs = decode_all(res.path)
    scenes = [d for topic, _, _, d in msgs if topic == "/fincoop/scene"]
    for row, s in enumerate(scenes):
        ids = [int(e.id.split("/")[1]) for e in s.entities if e.id.startswith("robot/")]
        assert ids == ([0] + list(range(2, run.n)) if 5 <= row < 10 else list(range(run.n)))
        for e in s.entities:
            if e.id.startswith("robot/"):
                i = int(e.id.split("/")[1])
                (arrow,) = e.arrows  # oriented: an arrow along the heading
                q = arrow.pose.orientation
                assert math.isclose(2 * math.atan2(q.z, q.w), run.headings[row, i], abs_tol=1e-12)
                assert (e.cylinders[0].pose.position.x, e.cylinders[0].pose.position.y) == tuple(
                    run.positions[row, i]
                )
    tfs = [d for topic, _, _, d in msgs if topic == "/tf"]
    assert [len(t.transforms) for t in tfs] == [run.n - 1 if 5 <= r < 10 else run.n for r in range(20)]


def test_export_cli_foxglove(run_dir, tmp_path) -> None:
    out = tmp_path / "x.mcap"
    result = runner.invoke(app, ["export", str(run_dir), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert {t for t, *_ in decode_all(out)} >= set(FOX_TOPICS)


# --------------------------------------------------------------------------- rosbag2


def _read_bag(bag: Path) -> dict[str, list]:
    """topic -> [(bag time, message, type)], by rosbags' own reader and type store."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    by: dict[str, list] = {}
    with Reader(bag) as reader:
        for conn, ts, raw in reader.messages():
            by.setdefault(conn.topic, []).append((ts, store.deserialize_cdr(raw, conn.msgtype), conn.msgtype))
    return by


def test_rosbag2_read_back(run_dir, scn, tmp_path) -> None:
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

    from fincoop_net.net.ros2_live import topics

    run = load_run(run_dir)
    result = runner.invoke(app, ["export", str(run_dir), "--rosbag2", "--out", str(tmp_path / "bag")])
    assert result.exit_code == 0, result.output
    bag = tmp_path / "bag"
    assert (bag / "metadata.yaml").is_file() and (bag / "bag.mcap").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    assert "ros_distro: jazzy" in (bag / "metadata.yaml").read_text()  # a real distro, not "rosbags"
    start = run.header["started_unix"]

    by = _read_bag(bag)
    # the live stream's topics and types (fincoop run --ros2): one set of names
    assert {t: v[0][2] for t, v in by.items()} == topics("/fincoop", run.n)
    assert by["/fincoop/robot0/odom"][0][2] == "nav_msgs/msg/Odometry"
    for i in range(run.n):
        odom = by[f"/fincoop/robot{i}/odom"]
        assert len(odom) == run.k_count
        for row, (ts, msg, _) in enumerate(odom):
            ns = log_time_ns(start, run.times[row])
            assert ts == ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert (msg.header.frame_id, msg.child_frame_id) == ("map", f"robot{i}/base_link")
            assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == tuple(run.positions[row, i])
        # the twist is the recorded velocity in the body frame: turned back by the heading, the world's
        yaw = np.array([_yaw(m.pose.pose.orientation) for _, m, _ in odom])
        tx, ty = np.array([(m.twist.twist.linear.x, m.twist.twist.linear.y) for _, m, _ in odom]).T
        world = np.stack([np.cos(yaw) * tx - np.sin(yaw) * ty, np.sin(yaw) * tx + np.cos(yaw) * ty], axis=1)
        np.testing.assert_allclose(world, run.velocities[:, i], atol=1e-12)
    tf = by["/tf"]
    assert len(tf) == run.k_count
    assert [t.child_frame_id for t in tf[-1][1].transforms] == [f"robot{i}/base_link" for i in range(run.n)]
    target = [(m.pose.position.x, m.pose.position.y) for _, m, _ in by["/fincoop/target"]]
    np.testing.assert_array_equal(target, run.targets)
    assert len(by["/clock"]) == run.k_count
    markers = by["/fincoop/markers"]
    assert len(markers) == 1 + run.k_count  # the static ones first, then one array a tick
    obstacles = [mk for mk in markers[0][1].markers if mk.ns == "obstacles"]
    assert [(mk.pose.position.x, mk.pose.position.y, mk.scale.x / 2) for mk in obstacles] == [
        (*o.center, o.radius) for o in scn.obstacles
    ]
    for row, (_, arr, _) in enumerate(markers[1:]):
        disks = [mk for mk in arr.markers if mk.ns == "robots"]
        assert [mk.id for mk in disks] == list(range(run.n))
        assert disks[0].scale.x == 2 * scn.radius
        np.testing.assert_array_equal(
            [(m.pose.position.x, m.pose.position.y) for m in disks], run.positions[row]
        )

    # the MCAP storage file, decoded by mcap + mcap-ros2-support: every message
    with open(bag / "bag.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[Ros2Decoders()])
        decoded = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(decoded) == sum(len(v) for v in by.values()) == 1 + (4 + run.n) * run.k_count
    poses = [d for _, ch, _, d in decoded if ch.topic == "/fincoop/robot2/odom"]
    xy = [(d.pose.pose.position.x, d.pose.pose.position.y) for d in poses]
    np.testing.assert_array_equal(xy, run.positions[:, 2])


def test_rosbag2_refuses_existing_dir(run_dir, tmp_path) -> None:
    (tmp_path / "bag").mkdir()
    result = runner.invoke(app, ["export", str(run_dir), "--rosbag2", "--out", str(tmp_path / "bag")])
    assert result.exit_code == 2 and "already exists" in result.stderr


# --------------------------------------------------------------------------- unicycle bodies


@pytest.fixture(scope="module")
def uni_dir(tmp_path_factory) -> Path:
    """`fincoop simulate unicycle-ring5 --duration 2`: unicycles (control point l ahead of the centre)."""
    d = tmp_path_factory.mktemp("uni")
    result = runner.invoke(
        app, ["simulate", "unicycle-ring5", "--duration", "2", "--out", str(d), "--no-plot"]
    )
    assert result.exit_code == 0, result.output
    return d


def _log_centres(run_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos, heading, centre) straight from the tick records and the header's control_offset."""
    lg = read_log(run_dir / LOG_NAME)
    assert lg.header["scenario"]["robots"]["kinematics"] == "unicycle"
    l = lg.header["scenario"]["robots"]["control_offset"]
    ticks = [r for r in lg.records if r.get("kind") == "tick"]
    pos = np.array([r["pos"] for r in ticks], dtype=float)
    head = np.array([r["heading"] for r in ticks], dtype=float)
    return pos, head, pos - l * np.stack([np.cos(head), np.sin(head)], axis=-1)


def _yaw(q) -> float:
    assert q.x == 0.0 and q.y == 0.0
    return 2 * math.atan2(q.z, q.w)


def _same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < 1e-9


def test_mcap_unicycle_bodies_at_their_centres(uni_dir, tmp_path) -> None:
    pos, head, centre = _log_centres(uni_dir)
    assert np.abs(centre - pos).max() > 0.09  # l = 0.1: centre and control point are apart
    res = export_mcap(uni_dir, tmp_path / "uni.mcap")
    by: dict[str, list] = {}
    for topic, _, _, d in decode_all(res.path):
        by.setdefault(topic, []).append(d)
    assert len(by["/fincoop/robots/poses"]) == len(by["/fincoop/scene"]) == len(by["/tf"]) == len(pos)
    for row, p in enumerate(by["/fincoop/robots/poses"]):
        np.testing.assert_allclose([(q.position.x, q.position.y) for q in p.poses], centre[row], atol=1e-12)
        assert all(_same_angle(_yaw(q.orientation), head[row, i]) for i, q in enumerate(p.poses))
    for row, s in enumerate(by["/fincoop/scene"]):
        robots = [e for e in s.entities if e.id.startswith("robot/")]
        assert len(robots) == pos.shape[1]
        for i, e in enumerate(robots):
            (c,) = e.cylinders
            np.testing.assert_allclose((c.pose.position.x, c.pose.position.y), centre[row, i], atol=1e-12)
            (arrow,) = e.arrows
            np.testing.assert_allclose(
                (arrow.pose.position.x, arrow.pose.position.y), centre[row, i], atol=1e-12
            )
            assert _same_angle(_yaw(arrow.pose.orientation), head[row, i])
    for row, tf in enumerate(by["/tf"]):
        np.testing.assert_allclose(
            [(t.translation.x, t.translation.y) for t in tf.transforms], centre[row], atol=1e-12
        )
    # the fincoop.* JSON state stays what the law steers: the logged control point
    for i in range(pos.shape[1]):
        states = by[f"/fincoop/robot/{i}/state"]
        np.testing.assert_array_equal([(b["x"], b["y"]) for b in states], pos[:, i])


def test_rosbag2_unicycle_poses_at_their_centres(uni_dir, tmp_path) -> None:
    pos, head, centre = _log_centres(uni_dir)
    result = runner.invoke(app, ["export", str(uni_dir), "--rosbag2", "--out", str(tmp_path / "bag")])
    assert result.exit_code == 0, result.output
    by = _read_bag(tmp_path / "bag")
    for i in range(pos.shape[1]):
        odom = [m for _, m, _ in by[f"/fincoop/robot{i}/odom"]]
        assert len(odom) == len(pos)
        xy = [(m.pose.pose.position.x, m.pose.pose.position.y) for m in odom]
        np.testing.assert_allclose(xy, centre[:, i], atol=1e-12)
        assert all(_same_angle(_yaw(m.pose.pose.orientation), head[row, i]) for row, m in enumerate(odom))
        assert all(m.twist.twist.linear.y == 0.0 for m in odom)  # a unicycle never slides sideways
    for row, (_, arr, _) in enumerate(by["/fincoop/markers"][1:]):
        disks = [mk for mk in arr.markers if mk.ns == "robots"]
        np.testing.assert_allclose(
            [(m.pose.position.x, m.pose.position.y) for m in disks], centre[row], atol=1e-12
        )
