"""The rmw_zenoh wire (fincoop_net/net/ros2.py) against references not written here: CDR bytes
made by ROS 2 Jazzy's typesupport (tests/data/ros2_golden.json, scripts/ros2_golden.py), the
type description JSON the ros-jazzy-* message wheels ship, and zenoh's own serializer."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from fincoop_net.net import ros2

pytestmark = pytest.mark.ros2

GOLDEN = json.loads((Path(__file__).parent / "data" / "ros2_golden.json").read_text())
SHARE = Path(sys.prefix) / "share"  # where the ros-jazzy-* wheels put share/<pkg>/msg/*.json


@pytest.fixture(scope="module")
def wire() -> ros2.Ros2Wire:
    return ros2.Ros2Wire("jazzy")


def _ns(c: dict) -> int:
    return c["sec"] * 1_000_000_000 + c["nanosec"]


def _build(wire: ros2.Ros2Wire, c: dict):
    b = wire.build
    kind = c["type"].rsplit("/", 1)[1]
    if kind == "Twist":
        return b.twist(c["v"], c["w"])
    if kind == "Odometry":
        return b.odometry(_ns(c), c["frame"], c["child"], c["x"], c["y"], c["heading"], c["v"], c["w"])
    if kind == "PoseStamped":
        return b.pose_stamped(_ns(c), c["frame"], c["x"], c["y"], c["heading"])
    header = b.header(_ns(c), c["frame"])
    return b.marker_array(
        [
            b.marker(
                header,
                mk["ns"],
                mk["id"],
                mk["kind"],
                b.pose(mk["x"], mk["y"], mk["heading"], mk["z"]),
                mk["scale"],
                mk["rgba"],
                mk["points"],
            )  # fmt: skip
            for mk in c["markers"]
        ]
    )


def _padding_only(ours: bytes, ref: bytes) -> list[tuple[int, int]]:
    """The runs where the two differ that are not alignment padding. Fast-CDR leaves padding
    as it found the buffer (not zeroed), so the reference may hold anything there; ours writes
    zeros. Padding: fewer than 8 bytes, zero in ours, ending at an offset aligned (from the
    byte after the 4-byte header) to 4 or 8."""
    diff = [i for i in range(len(ours)) if ours[i] != ref[i]]
    runs, bad = [], []
    for i in diff:
        if runs and runs[-1][1] == i:
            runs[-1][1] = i + 1
        else:
            runs.append([i, i + 1])
    for a, b in runs:
        end = b
        while end < len(ours) and (end - 4) % 4 and ours[end] == 0:
            end += 1  # a run may stop short of the boundary where the garbage was a zero too
        if end - a >= 8 or (end - 4) % 4 or any(ours[a:b]):
            bad.append((a, b))
    return bad


@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_cdr_equals_the_real_typesupport(wire, case):
    c = GOLDEN[case]
    ref = bytes.fromhex(c["cdr"])
    ours = wire.serialize(_build(wire, c), c["type"])
    assert len(ours) == len(ref)
    assert _padding_only(ours, ref) == []  # byte-equal but for the padding rclpy leaves unset
    # and the reference, read with the same type, is our message again
    assert wire.serialize(wire.deserialize(ref, c["type"]), c["type"]) == ours


def test_padding_check_can_fail():
    ref = bytes.fromhex(GOLDEN["twist"]["cdr"])
    bent = bytearray(ref)
    bent[12] ^= 1  # inside linear.x: data, not padding
    assert _padding_only(bytes(bent), ref) == [(12, 13)]


def test_golden_sizes_are_the_documented_ones():
    # the sizes rmw_zenoh's wire notes give (with the 4-byte header): a check on the reference itself
    assert len(bytes.fromhex(GOLDEN["twist"]["cdr"])) == 52
    assert len(bytes.fromhex(GOLDEN["pose_stamped"]["cdr"])) == 76
    assert bytes.fromhex(GOLDEN["odometry"]["cdr"])[:4] == b"\x00\x01\x00\x00"


TYPES = [
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/PoseStamped",
    "nav_msgs/msg/Odometry",
    "visualization_msgs/msg/MarkerArray",
    "rosgraph_msgs/msg/Clock",
]


@pytest.mark.parametrize("typename", TYPES)
def test_type_hash_equals_the_shipped_description(wire, typename):
    pkg, _, name = typename.split("/")
    path = SHARE / pkg / "msg" / f"{name}.json"
    if not path.exists():
        pytest.skip(f"{path} missing: pip install -e '.[test]' installs the ros-jazzy-*-msgs wheels")
    hashes = {h["type_name"]: h["hash_string"] for h in json.loads(path.read_text())["type_hashes"]}
    assert wire.type_hash(typename) == hashes[typename]
    assert wire.type_hash(typename).startswith("RIHS01_")


def test_keys_tokens_and_qos(wire):
    h = wire.type_hash("geometry_msgs/msg/Twist")
    assert wire.data_key("/robot0/cmd_vel", "geometry_msgs/msg/Twist") == (
        f"0/robot0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{h}"
    )
    assert (
        ros2.Ros2Wire("humble", 7)
        .data_key("/a/b", "geometry_msgs/msg/Twist")
        .endswith("Twist_/TypeHashNotSupported")
    )
    assert ros2.Ros2Wire("humble", 7).data_key("/a/b", "geometry_msgs/msg/Twist").startswith("7/a/b/")
    assert wire.node_token("abc", 3, "robot1", "/fincoop") == "@ros2_lv/0/abc/3/3/NN/%/%fincoop/robot1"
    tok = wire.endpoint_token(
        "abc", 3, 9, "MP", "robot1", "/fincoop", "/fincoop/robot1/odom", "nav_msgs/msg/Odometry"
    )
    assert tok.startswith(
        "@ros2_lv/0/abc/3/9/MP/%/%fincoop/robot1/%fincoop%robot1%odom/nav_msgs::msg::dds_::Odometry_/RIHS01_"
    )
    assert tok.endswith("/::,10:,:,:,,")
    assert all(tok.split("/"))  # no empty chunk: rmw_zenoh drops such a token
    assert ros2.qos_string(reliability=ros2.BEST_EFFORT, depth=5) == "2::,5:,:,:,,"
    assert ros2.QOS_LATCHED == ":1:,1:,:,:,,"
    assert ros2.qos_string(depth=42) == "::,:,:,:,,"


def test_names_and_bad_input():
    assert ros2.qualify("odom", "/fincoop/robot1") == "/fincoop/robot1/odom"
    assert ros2.qualify("/clock", "/fincoop") == "/clock"
    assert ros2.check_namespace("fincoop/") == "/fincoop"
    assert ros2.check_namespace("/") == "/"
    for bad in ("/a//b", "/9a", "/a-b"):
        with pytest.raises(ValueError, match="namespace"):
            ros2.check_namespace(bad)
    with pytest.raises(ValueError, match="topic"):
        ros2.qualify("/robot 1/odom")
    with pytest.raises(ValueError, match="ros-distro"):
        ros2.Ros2Wire("iron")
    with pytest.raises(ValueError, match="ros-domain"):
        ros2.Ros2Wire("jazzy", 300)


def test_attachment_is_zenoh_ext_serialization_of_the_triple():
    from zenoh.ext import Int64, z_serialize

    gid = ros2.gid_of("@ros2_lv/0/x")
    ours = ros2.attachment(5, 1_766_640_000_123_456_789, gid)
    assert len(ours) == ros2.ATTACHMENT_LEN
    assert ours == z_serialize((Int64(5), Int64(1_766_640_000_123_456_789), gid)).to_bytes()
    assert ros2.parse_attachment(ours) == (5, 1_766_640_000_123_456_789, gid)
    with pytest.raises(ValueError):
        ros2.parse_attachment(ours[:-1])


@pytest.mark.parametrize("distro", ros2.DISTROS)
def test_every_distro_serializes_the_project_types(distro):
    w = ros2.Ros2Wire(distro)
    b = w.build
    assert len(w.serialize(b.twist(0.1, 0.2), "geometry_msgs/msg/Twist")) == 52
    arr = b.marker_array(
        [b.marker(b.header(1, "map"), "r", 0, ros2.CYLINDER, b.pose(0, 0, 0), (1, 1, 1), (1, 1, 1, 1))]
    )
    assert (
        w.deserialize(
            w.serialize(arr, "visualization_msgs/msg/MarkerArray"), "visualization_msgs/msg/MarkerArray"
        )
        .markers[0]
        .ns
        == "r"
    )
    assert (distro == "humble") != w.type_hash("nav_msgs/msg/Odometry").startswith("RIHS01_")


def test_plant_frames_limits_and_options():
    import math

    from fincoop_net.core.controller import Body
    from fincoop_net.net import ros2_plant as rp
    from fincoop_net.net.ros2_poses import to_scenario

    # an odometry origin at (1, 2) turned by 90 degrees: odom +x is scenario +y
    x, y, th = to_scenario((1.0, 2.0, math.pi / 2), 1.0, 0.0, 0.0)
    assert (round(x, 12), round(y, 12), round(th, 12)) == (1.0, 3.0, round(math.pi / 2, 12))
    assert to_scenario(None, 1.0, 2.0, 0.5) == (1.0, 2.0, 0.5)
    uni = Body("unicycle", 0.1, 0.05, 0.0, 0.5, 3.0, True)
    v, vy, w = rp.limited_twist(uni, 2.0, 1.0, 0.0)  # twice too fast: scaled by one factor
    assert (v, vy, w) == (0.5, 0.0, 0.25) and rp.clamp_reason(uni, 2.0, 1.0) == "speed"
    v, vy, w = rp.limited_twist(uni, 0.1, 12.0, 0.0)  # turning too fast
    assert (
        abs(w) <= 3.0 and math.isclose(v / w, 0.1 / 12.0) and rp.clamp_reason(uni, 0.1, 12.0) == "turn_rate"
    )
    si = Body("single-integrator", 0.1, 0.0, 0.0, 0.5, None, False)
    v, vy, w = rp.limited_twist(si, 0.0, 1.0, math.pi / 2)  # +y in the world is forward when facing +y
    assert math.isclose(v, 0.5) and abs(vy) < 1e-12 and w == 0.0
    assert rp.clamp_reason(si, 0.3, 0.3) is None and rp.clamp_reason(si, 0.4, 0.4) == "speed"
    # the law's own saturation, a rounding error over the limit, is not a clamp (as the world's guard)
    assert (
        rp.clamp_reason(si, 0.5 * (1 + 1e-12), 0.0) is None and rp.clamp_reason(uni, 0.5 + 1e-13, 3.0) is None
    )
    assert rp.parse_origin("3=1.5,-2") == (3, (1.5, -2.0, 0.0))
    assert rp.parse_origin("0=0,0,1.57") == (0, (0.0, 0.0, 1.57))
    for bad in ("x=1,2", "1=2", "1=a,b", "-1=0,0", "1=0,0,0,0", "1=nan,0"):
        with pytest.raises(ValueError, match="--odom-origin"):
            rp.parse_origin(bad)
    with pytest.raises(ValueError, match="--cmd-topic"):
        rp.Ros2PlantConfig(cmd_topic="/robot{j}/cmd_vel")
    with pytest.raises(ValueError, match="--pose-type"):
        rp.Ros2PlantConfig(pose_type="imu")


def test_run_refuses_ros2_plant_settings_it_cannot_keep(tmp_path):
    from fincoop_net.net.launcher import plan_run
    from fincoop_net.net.options import WorldOptions
    from fincoop_net.net.ros2_plant import check_plan
    from fincoop_net.scenario import resolve

    scn = resolve("paper-ring5")
    with pytest.raises(ValueError, match="realtime"):
        check_plan(scn, "lockstep", "ros2", {}, {})
    with pytest.raises(ValueError, match="command_lead_ticks"):
        check_plan(
            resolve("paper-ring5", settings=["world.command_lead_ticks=2"]), "realtime", "ros2", {}, {}
        )
    with pytest.raises(ValueError, match="outside 0..4"):
        check_plan(scn, "realtime", "ros2", {}, {"odom_origin": ("7=0,0",)})
    with pytest.raises(ValueError, match="is for --plant ros2"):
        check_plan(scn, "realtime", "world", {}, {"cmd_topic": "/tb{i}/cmd_vel"})
    with pytest.raises(ValueError, match="ros-distro"):
        check_plan(scn, "realtime", "world", {"ros2": True, "ros_distro": "iron"}, {})
    # and fincoop run's plan checks them (one-line errors), then hands them to the bridge
    with pytest.raises(ValueError, match="realtime"):
        plan_run("paper-ring5", out=str(tmp_path / "a"), plant="ros2", mode="lockstep")
    p = plan_run(
        "paper-ring5", out=str(tmp_path / "b"), plant="ros2",
        ros_plant={"cmd_topic": "/tb{i}/cmd_vel", "odom_origin": ("1=0.5,0.5",)},
    )  # fmt: skip
    argv = p.options(WorldOptions, "tcp/127.0.0.1:1").to_argv()
    assert "--ros2-plant" in argv and argv[argv.index("--cmd-topic") + 1] == "/tb{i}/cmd_vel"
    assert argv[argv.index("--odom-origin") + 1] == "1=0.5,0.5"


def test_bridge_safety_rules_on_a_real_session():
    """The bridge's rules, driven by hand on one real Zenoh session (no network): a stale pose
    and a silent controller each get a zero Twist at the tick, a command over the limits goes
    out limited, a late command is not driven with, and closing sends every robot zeros."""
    import logging
    import queue
    import time

    import zenoh

    from fincoop_net.net import messages as m
    from fincoop_net.net import ros2_plant as rp
    from fincoop_net.net.ros2 import Ros2Wire
    from fincoop_net.net.session import make_config
    from fincoop_net.scenario import resolve

    scn = resolve("unicycle-ring5", settings=["rate=20"])
    wire = Ros2Wire("jazzy")
    got: dict[int, list] = {i: [] for i in range(scn.n)}
    with zenoh.open(make_config("peer")) as session:
        subs = [
            session.declare_subscriber(
                wire.data_key(f"/robot{i}/cmd_vel", "geometry_msgs/msg/Twist"),
                lambda s, i=i: got[i].append(
                    wire.deserialize(s.payload.to_bytes(), "geometry_msgs/msg/Twist")
                ),
            )
            for i in range(scn.n)
        ]
        p = rp._Ros2Plant(
            session, scn, "s", rp.Ros2PlantConfig(), queue.SimpleQueue(), logging.getLogger("t")
        )
        now = time.monotonic()
        for i in range(scn.n):
            p.poses.pose[i], p.poses.pose_at[i], p.poses.pose_wall[i] = (0.5 * i, 0.0, 0.0), now, time.time()
        p.poses.pose_at[4] = now - 1.0  # robot 4's odometry stopped a second ago
        p._on_tick(1, time.time())

        def cmd(i: int, k: int, a: float, b: float) -> None:
            p._on_cmd(m.cmd_key("s", i), m.encode_cmd(m.CmdMsg("s", i, k, a, b, None)), time.monotonic())

        cmd(0, 1, 2.0, 1.0)  # twice max_speed: scaled by one factor
        cmd(1, 1, 0.2, 0.1)
        for i in (2, 3):
            cmd(i, 1, 0.1, 0.0)
        p.poses.pose_at = {i: time.monotonic() for i in range(scn.n - 1)} | {4: now - 1.0}
        p._on_tick(2, time.time())
        cmd(1, 2, 0.2, 0.1)  # robots 0, 2 and 3 fall silent after tick 1
        p._on_tick(3, time.time())
        cmd(3, 0, 0.3, 0.0)  # a command three ticks late: not driven with
        time.sleep(0.3)
        seen = {i: list(v) for i, v in got.items()}
        p.close()
        time.sleep(0.3)
        for s in subs:
            s.undeclare()

    def vw(t) -> tuple[float, float]:
        return t.linear.x, t.angular.z

    assert seen[4] and all(vw(t) == (0.0, 0.0) for t in seen[4])  # stale: zeros each tick, no more
    assert vw(seen[0][0]) == (0.5, 0.25)
    assert [vw(t) for t in seen[1]] == [(0.2, 0.1), (0.2, 0.1)]
    assert vw(seen[2][-1]) == (0.0, 0.0) and vw(seen[2][0]) == (0.1, 0.0)  # silent at tick 3: stopped
    assert (0.3, 0.0) not in [vw(t) for t in seen[3]]
    assert p.stops.stale >= 2 and p.stops.silent == 3 and p.limited == 1  # 0, 2 and 3 at tick 3
    for i, msgs in got.items():
        assert [vw(t) for t in msgs[-rp.ZERO_REPEATS :]] == [(0.0, 0.0)] * rp.ZERO_REPEATS, i


def test_a_command_late_for_its_tick_stops_the_robot_once():
    """The built-in world stops a body for a tick its command missed; a ROS robot would drive
    on with the older command, so the bridge sends it a zero Twist ``late_s`` into that tick
    (once), and drives the late command when it comes."""
    import logging
    import queue
    import time

    import zenoh

    from fincoop_net.net import messages as m
    from fincoop_net.net import ros2_plant as rp
    from fincoop_net.net.ros2 import Ros2Wire
    from fincoop_net.net.session import make_config
    from fincoop_net.scenario import resolve

    scn = resolve("unicycle-ring5", settings=["rate=20"])
    wire = Ros2Wire("jazzy")
    got: list = []
    with zenoh.open(make_config("peer")) as session:
        sub = session.declare_subscriber(
            wire.data_key("/robot0/cmd_vel", "geometry_msgs/msg/Twist"),
            lambda s: got.append(wire.deserialize(s.payload.to_bytes(), "geometry_msgs/msg/Twist")),
        )
        p = rp._Ros2Plant(
            session, scn, "s", rp.Ros2PlantConfig(), queue.SimpleQueue(), logging.getLogger("t")
        )
        assert p.stops.late_s == 0.025  # half a tick at 20 Hz

        def tick(k: int) -> None:
            for i in range(scn.n):
                p.poses.pose[i], p.poses.pose_at[i], p.poses.pose_wall[i] = (
                    (0.5 * i, 0.0, 0.0),
                    time.monotonic(),
                    time.time(),
                )
            p._on_tick(k, time.time())

        def cmd(k: int, v: float) -> None:
            p._on_cmd(m.cmd_key("s", 0), m.encode_cmd(m.CmdMsg("s", 0, k, v, 0.0, None)), time.monotonic())

        def heard() -> list[float]:
            time.sleep(0.1)
            return [t.linear.x for t in got]

        tick(1)
        cmd(1, 0.2)
        p._woken()  # in time: nothing
        assert heard() == [0.2]
        tick(2)
        p._woken()  # the command of tick 2 is not late yet
        assert heard() == [0.2] and p.stops.late == 0
        time.sleep(p.stops.late_s)
        p._woken()
        p._woken()  # once
        assert heard() == [0.2, 0.0] and p.stops.late == 1
        cmd(2, 0.3)  # late, but for this tick: driven
        p._woken()
        assert heard() == [0.2, 0.0, 0.3] and p.stops.late == 1
        sub.undeclare()
        p.close()


def test_a_pose_the_robots_will_refuse_stops_its_robot_at_once():
    """A pose farther from the last than max_speed allows is refused by the robots (guards.Reach),
    which then lose the tick: the bridge runs the same check and stops the robot at once."""
    import logging
    import queue
    import time

    import zenoh

    from fincoop_net.net import ros2_plant as rp
    from fincoop_net.net.session import make_config
    from fincoop_net.scenario import resolve

    step = 0.5 / 20  # a tick at max_speed
    for noise, stops in ((0.0, 1), (0.002, 0)):
        scn = resolve("paper-ring5", settings=["rate=20", f"world.pose_noise={noise}"])
        with zenoh.open(make_config("peer")) as session:
            p = rp._Ros2Plant(
                session, scn, "s", rp.Ros2PlantConfig(), queue.SimpleQueue(), logging.getLogger("t")
            )
            for k, x in ((1, 0.0), (2, step + 0.003)):  # 3 mm too far: 1.5 mm of noise on each pose
                for i in range(scn.n):
                    p.poses.pose[i], p.poses.pose_at[i], p.poses.pose_wall[i] = (
                        (0.3 * i, 0.0, 0.0),
                        time.monotonic(),
                        time.time(),
                    )
                p.poses.pose[0] = (x, 0.0, 0.0)
                p._on_tick(k, time.time())
            assert p.stops.unreachable == stops, noise
            assert p.applied[0].tolist() == [0.0, 0.0]
            p.close()


def test_bridge_stats_are_checked():
    from fincoop_net.net import messages as m
    from fincoop_net.net.ros2_plant import checked_stats

    ok = {"stale_pose_stops": 1, "limited": 2, "pose_to_cmd_ms": {"p50": 1.0, "p99": 2.0, "samples": 3}}
    assert checked_stats(ok)["limited"] == 2 and checked_stats(ok)["silent_robot_stops"] == 0
    for bad in (
        [],
        {"limited": -1},
        {"limited": 1.5},
        {"pose_to_cmd_ms": {"p99": float("nan")}},
        {"pose_to_cmd_ms": 3},
    ):
        with pytest.raises(m.BadMessage):
            checked_stats(bad)


def test_ros2_topics_never_stop_a_robot():
    """A ROS 2 side failure (here: a pose rosbags cannot serialize) is counted, not raised."""
    import zenoh

    from fincoop_net.net.ros2_live import RobotTopics, Ros2Settings
    from fincoop_net.net.session import make_config
    from fincoop_net.scenario import resolve

    scn = resolve("paper-ring5")
    with zenoh.open(make_config("peer")) as session:
        rt = RobotTopics(session, scn, 0, Ros2Settings())
        rt.tick(1, (0.0, 0.0, 0.0), (0.1, 0.0))
        assert rt.failed == 0
        rt.tick(2, ("x", 0.0, 0.0), (0.1, 0.0))
        rt.tick(3, ("x", 0.0, 0.0), (0.1, 0.0))
        assert rt.failed == 2
        rt.close()
