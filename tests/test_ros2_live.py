"""ROS 2 robots as the plant, against a ROS 2 side not written here: a fake diff-drive fleet
(scripts/ros2_fake_fleet.py) built on zenoh-ros2-sdk closes the loop with
``fincoop run --plant ros2`` over loopback; the fleet records every cmd_vel it receives."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fincoop_net.net.session import free_port

pytest.importorskip("zenoh_ros2_sdk")
pytestmark = [pytest.mark.net, pytest.mark.ros2]

ROOT = Path(__file__).resolve().parents[1]
FLEET = ROOT / "scripts" / "ros2_fake_fleet.py"
RATE = "rate=20"  # a rate a loaded two-core host keeps for 5 robots, a bridge and a fleet


class Loop:
    """A fake fleet on a free port and a ``fincoop run --plant ros2`` joined to it."""

    def __init__(
        self, tmp: Path, scenario: str, duration: float, *extra: str, router: bool = False, fleet: tuple = ()
    ) -> None:
        self.tmp, self.port = tmp, free_port()
        self.record = tmp / "fleet.json"
        self.out = tmp / "run"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        ep = f"tcp/127.0.0.1:{self.port}"
        self.router = None
        if router:  # a router of the ROS side's own (rmw_zenoh's zenohd): it outlives the launcher
            code = (
                "import time, zenoh; from fincoop_net.net.session import make_config; "
                f"s = zenoh.open(make_config('router', listen=['{ep}'])); time.sleep(120)"
            )
            self.router = subprocess.Popen([sys.executable, "-c", code], env=env)
        with open(tmp / "fleet.log", "wb") as flog, open(tmp / "run.log", "wb") as rlog:  # a file, not a pipe
            self.fleet = subprocess.Popen(
                [sys.executable, str(FLEET), scenario, "--router", f"127.0.0.1:{self.port}", "--record",
                 str(self.record), "--max-s", "90", *fleet],
                stdout=subprocess.PIPE, stderr=flog, env=env, text=True,
            )  # fmt: skip
            self.run = subprocess.Popen(
                [sys.executable, "-m", "fincoop_net", "run", scenario, "--plant", "ros2", "--set", RATE,
                 "--duration", str(duration), "-e" if router else "-l", ep, "--no-plot", "--no-progress",
                 "-o", str(self.out), *extra],
                stdout=subprocess.DEVNULL, stderr=rlog, env=env,
            )  # fmt: skip

    def wait_moving(self, timeout: float = 40.0) -> None:
        """Until the fleet's first command that moves a robot (it prints "up", then "moving")."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = self.fleet.stdout.readline()
            if line.strip() == "moving":
                return
            if not line and self.fleet.poll() is not None:
                break
        pytest.fail(f"the fleet never moved: {(self.tmp / 'run.log').read_text()[-1500:]}")

    def robot_pid(self, i: int) -> int:
        """The pid of robot i of this run (its command line names the run's scenario file)."""
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                argv = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            text = [a.decode(errors="replace") for a in argv]
            if (
                "robot" in text
                and str(self.out) in " ".join(text)
                and text[text.index("--id") + 1 :][:1] == [str(i)]
            ):
                return int(d.name)
        raise AssertionError(f"robot {i} of {self.out} is not running")

    def fleet_record(self) -> list[dict]:
        self.fleet.send_signal(signal.SIGINT)
        assert self.fleet.wait(timeout=20) == 0, (self.tmp / "fleet.log").read_text()[-1500:]
        return json.loads(self.record.read_text())["robots"]

    def close(self) -> None:
        for p in (self.run, self.fleet, self.router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


@pytest.fixture
def loop_factory(tmp_path):
    made: list[Loop] = []

    def make(*a, **kw) -> Loop:
        made.append(Loop(tmp_path, *a, **kw))
        return made[-1]

    yield make
    for lp in made:
        lp.close()


def _moved(cmds: list) -> list:
    return [c for c in cmds if any(c[1:])]


@pytest.mark.paced
def test_fake_fleet_closes_the_loop_is_stopped_at_the_end_and_a_peer_sees_the_swarm(loop_factory):
    # TwistStamped on cmd_vel (Jazzy's diff_drive_controller), the fleet subscribing to that type:
    # a Twist subscriber would hear nothing (another type, another key) and the robots not move
    lp = loop_factory("unicycle-ring5", 8.0, "--ros2", "--twist", "stamped", fleet=("--twist", "stamped"))
    _peer_sees_the_swarm(lp.tmp, lp.port, lp.tmp / "run.log")  # while the run goes on
    assert lp.run.wait(timeout=90) == 0, (lp.tmp / "run.log").read_text()[-2000:]
    robots = lp.fleet_record()
    s = json.loads((lp.out / "summary.json").read_text())
    assert s["completed"], s.get("stop_reason")
    assert s["world"]["engine"] == "ros2"
    assert sum(s["contacts"].values()) == 0
    for i, r in enumerate(robots):
        cmds = r["commands"]
        assert len(_moved(cmds)) > 10, f"robot {i} was hardly commanded: {len(cmds)} commands"
        assert cmds[-1][1:] == [0.0, 0.0, 0.0], f"robot {i}'s last command {cmds[-1]} is not a stop"
        # within the scenario's limits, whatever the law asked: |v| <= 0.5 m/s, |w| <= 3 rad/s
        assert max(abs(c[1]) for c in cmds) <= 0.5 + 1e-9
        assert max(abs(c[3]) for c in cmds) <= 3.0 + 1e-9
        assert all(c[2] == 0.0 for c in cmds)  # a unicycle is never asked to move sideways
    moved = [r["pose"] for r in robots]
    assert len({tuple(round(v, 3) for v in p) for p in moved}) == len(moved)


@pytest.mark.realtime
def test_a_killed_robot_is_stopped_and_sigint_stops_every_robot(loop_factory):
    # poses as geometry_msgs/PoseStamped (motion capture), not Odometry
    topic = ("--pose-type", "pose")
    lp = loop_factory(
        "paper-ring5",
        60.0,
        *topic,
        "--pose-topic",
        "/robot{i}/pose",
        fleet=(*topic, "--odom-topic", "/robot{i}/pose"),
    )
    lp.wait_moving()
    time.sleep(0.5)
    os.kill(lp.robot_pid(2), signal.SIGKILL)
    killed_at = time.time()
    time.sleep(1.0)
    lp.run.send_signal(signal.SIGINT)
    stopped_at = time.time()
    lp.run.wait(timeout=30)
    robots = lp.fleet_record()
    # robot 2: a zero Twist soon after its controller died (2 ticks of 50 ms, plus the
    # bridge's wake-up and a loaded host), and nothing that moves it after that
    after = [c for c in robots[2]["commands"] if c[0] > killed_at]
    assert after and after[0][0] - killed_at < 1.0
    first_zero = next(c for c in after if not any(c[1:]))
    assert first_zero[0] - killed_at < 1.0, after[:5]
    assert not _moved([c for c in after if c[0] > first_zero[0]])
    for i, r in enumerate(robots):
        last = r["commands"][-1]
        assert last[1:] == [0.0, 0.0, 0.0], f"robot {i}: last command {last}"
        assert last[0] >= stopped_at or i == 2


def test_kill_9_of_the_launcher_stops_every_robot(loop_factory):
    lp = loop_factory("paper-ring5", 60.0, router=True)
    lp.wait_moving()
    time.sleep(0.5)
    lp.run.kill()
    killed_at = time.time()
    lp.run.wait()
    time.sleep(1.5)  # the bridge hears SIGTERM from Linux (its parent died) and stops the fleet
    robots = lp.fleet_record()
    for i, r in enumerate(robots):
        last = r["commands"][-1]
        assert last[1:] == [0.0, 0.0, 0.0] and last[0] >= killed_at, f"robot {i}: last command {last}"


def _wait_port(port: int, timeout: float = 40.0) -> None:
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    pytest.fail(f"nothing listens on {port}")


def _message_dir(tmp: Path) -> Path:
    """The wheels' .msg tree, plus tf2_msgs/TFMessage (no wheel ships it): its definition is
    this one line."""
    d = tmp / "msgs"
    d.mkdir()
    share = Path(sys.prefix) / "share"
    for pkg in share.iterdir():
        if (pkg / "msg").is_dir():
            (d / pkg.name).symlink_to(pkg)
    (d / "tf2_msgs" / "msg").mkdir(parents=True)
    (d / "tf2_msgs" / "msg" / "TFMessage.msg").write_text("geometry_msgs/TransformStamped[] transforms\n")
    return d


def _peer_sees_the_swarm(tmp: Path, port: int, run_log: Path) -> None:
    """zenoh-ros2-sdk, in this process, as the ROS 2 side: its subscribers decode the --ros2
    topics, its discovery lists them with their types, and a Zenoh advanced subscriber with
    history (rmw_zenoh's transient-local subscription) gets the latched markers at once."""
    import zenoh
    import zenoh.ext
    from zenoh_ros2_sdk import (
        ROS2Subscriber,
        ZenohSession,
        get_registry,
        get_topic_info,
        get_topic_names_and_types,
    )

    from fincoop_net.net.ros2 import Ros2Wire

    got: dict[str, list] = {}
    subs = []
    try:
        _wait_port(port)
        get_registry(str(_message_dir(tmp)))
        wanted = {
            "/fincoop/robot3/odom": "nav_msgs/msg/Odometry",
            "/fincoop/target": "geometry_msgs/msg/PoseStamped",
            "/fincoop/markers": "visualization_msgs/msg/MarkerArray",
            "/clock": "rosgraph_msgs/msg/Clock",
            "/tf": "tf2_msgs/msg/TFMessage",
        }
        for topic, typename in wanted.items():
            subs.append(
                ROS2Subscriber(
                    topic,
                    typename,
                    lambda msg, t=topic: got.setdefault(t, []).append(msg),
                    router_ip="127.0.0.1",
                    router_port=port,
                )  # fmt: skip
            )

        def spaces_heard() -> set[str]:
            return {mk.ns for m in list(got.get("/fincoop/markers", [])) for mk in m.markers}

        # the static markers (obstacles, workspace) come again every STATIC_EVERY_S for a plain
        # subscriber like these: one that subscribed after their first copy hears them only then,
        # while > 5 of every other topic can come sooner (the markers at the run's rate)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (
            all(len(got.get(t, [])) > 5 for t in wanted) and {"obstacles", "workspace"} <= spaces_heard()
        ):
            time.sleep(0.1)
        assert set(got) == set(wanted), f"heard only {sorted(got)}: {run_log.read_text()[-1500:]}"
        odom = got["/fincoop/robot3/odom"][-1]
        assert (odom.header.frame_id, odom.child_frame_id) == ("map", "robot3/base_link")
        assert abs(odom.pose.pose.orientation.w) <= 1.0 and odom.header.stamp.sec > 1_700_000_000
        frames = {t.child_frame_id for m in got["/tf"] for t in m.transforms}
        assert frames == {f"robot{i}/base_link" for i in range(5)}
        spaces = {mk.ns for m in got["/fincoop/markers"] for mk in m.markers}
        assert {"robots", "headings", "obstacles", "workspace", "target"} <= spaces
        listed = dict(get_topic_names_and_types(router_ip="127.0.0.1", router_port=port, timeout=2.0))
        for topic, typename in wanted.items():
            assert typename in listed.get(topic, []), (topic, listed.get(topic))
        assert {f"/fincoop/robot{i}/odom" for i in range(5)} <= set(listed)
        # `ros2 topic info -v`: who publishes, from the node and publisher tokens; the clock's
        # static markers are transient local, depth 1 (QoS field ":1:,1:...", rmw_zenoh's)
        where = {"router_ip": "127.0.0.1", "router_port": port, "timeout": 2.0, "verbose": True}
        odom = get_topic_info("/fincoop/robot3/odom", **where)
        assert [(p.node_name, p.node_namespace) for p in odom.publishers] == [("robot3", "/fincoop")]
        markers = get_topic_info("/fincoop/markers", **where)
        by = {(p.node_name, p.node_namespace) for p in markers.publishers}
        assert {("clock", "/fincoop"), ("robot0", "/fincoop")} <= by
        assert any(p.node_name == "clock" and p.qos.startswith(":1:,1:") for p in markers.publishers)

        session = ZenohSession.get_instance("127.0.0.1", port).session
        wire = Ros2Wire("jazzy")
        key = wire.data_key("/fincoop/markers", "visualization_msgs/msg/MarkerArray")
        late: list = []
        t0 = time.monotonic()
        adv = zenoh.ext.declare_advanced_subscriber(
            session, key, lambda s: late.append((time.monotonic() - t0, s.payload.to_bytes())),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        )  # fmt: skip
        time.sleep(0.5)
        adv.undeclare()
        first = [wire.deserialize(p, "visualization_msgs/msg/MarkerArray") for at, p in late if at < 0.5]
        assert any(mk.ns == "obstacles" for m in first for mk in m.markers)
    finally:
        for s in subs:
            s.close()
        if ZenohSession._instance is not None:
            ZenohSession._instance.close()
            ZenohSession._instance = None
