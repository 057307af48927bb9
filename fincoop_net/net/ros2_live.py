"""The swarm as ROS 2 topics (``fincoop run --ros2``): what each role publishes.

Every robot process is the ROS 2 node ``robot<i>`` in the swarm's namespace and the clock
process the node ``clock``; the topics, their types, stamps and QoS are docs/ros2.md's
("``fincoop run --ros2``: the swarm as ROS 2 topics"). The clock's markers go out at most
MARKER_HZ times a second. ``fincoop export --rosbag2`` writes the same topics
(fincoop_net/rosbag.py), built by the same functions below.
"""

from __future__ import annotations

import colorsys
import logging
import math
import time
from dataclasses import dataclass

from fincoop_net.net.ros2 import (
    CYLINDER,
    LINE_STRIP,
    SPHERE_LIST,
    Ros2Node,
    Ros2Wire,
    check_namespace,
    wire_of,
)

FRAME = "map"
MARKER_HZ = 10.0
STATIC_EVERY_S = 1.0  # obstacles and workspace again, for subscribers that are not transient local
ARROW = 0  # visualization_msgs/Marker ARROW
RED = (0.85, 0.1, 0.1, 0.9)
ODOM, TF, MARKERS = "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage", "visualization_msgs/msg/MarkerArray"
POSE, CLOCK = "geometry_msgs/msg/PoseStamped", "rosgraph_msgs/msg/Clock"


def topics(namespace: str, n: int) -> dict[str, str]:
    """Every topic a run publishes, with its type (the live stream's and the bag's)."""
    ns = check_namespace(namespace).rstrip("/")
    out = {f"{ns}/robot{i}/odom": ODOM for i in range(n)}
    out |= {"/tf": TF, f"{ns}/markers": MARKERS, f"{ns}/target": POSE, "/clock": CLOCK}
    return out


def child_frame(i: int) -> str:
    return f"robot{i}/base_link"


def robot_rgba(i: int, n: int) -> tuple[float, float, float, float]:
    """Robot i's colour of n: hues spread round the wheel."""
    r, g, b = colorsys.hsv_to_rgb((i / max(1, n)) % 1.0, 0.75, 0.9)
    return r, g, b, 0.9


def body_twist(kinematics: str, a: float, b: float, heading: float) -> tuple[float, float, float]:
    """A command (a, b) as a body-frame twist (forward, sideways, turn): a unicycle's (v, omega)
    as it is; a single integrator's world-frame (vx, vy) turned into the body frame."""
    if kinematics == "unicycle":
        return a, 0.0, b
    c, s = math.cos(heading), math.sin(heading)
    return c * a + s * b, -s * a + c * b, 0.0


def robot_markers(build, header, i: int, n: int, pose, radius: float) -> list:
    """Robot i's disk (a cylinder of its radius) and an arrow along its heading."""
    x, y, th = pose
    h, d = 0.2 * radius, 2 * radius
    rgba = robot_rgba(i, n)
    disk = build.marker(header, "robots", i, CYLINDER, build.pose(x, y, 0.0, h / 2), (d, d, h), rgba)
    arrow = build.marker(header, "headings", i, ARROW, build.pose(x, y, th, h), (d, h, h), rgba)
    return [disk, arrow]


def body_markers(build, header, i: int, n: int, radius: float) -> list:
    """Robot i's disk and heading arrow in its own frame ``header`` (robot<i>/base_link),
    frame-locked: they move with /tf, so they need not be sent every tick."""
    return [
        build.marker(m.header, m.ns, m.id, m.type, m.pose, (m.scale.x, m.scale.y, m.scale.z),
                     (m.color.r, m.color.g, m.color.b, m.color.a), locked=True)
        for m in robot_markers(build, header, i, n, (0.0, 0.0, 0.0), radius)
    ]  # fmt: skip


def static_markers(build, header, scn) -> list:
    """Obstacles (cylinders of their radius) and the workspace's boundary."""
    h = 0.2 * max(float(scn.radius), 0.05)
    grey = (0.45, 0.45, 0.45, 0.9)
    out = []
    for j, o in enumerate(scn.obstacles):
        d = 2 * o.radius
        out.append(
            build.marker(header, "obstacles", j, CYLINDER, build.pose(*o.center, 0.0, h / 2), (d, d, h), grey)
        )
    (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
    box = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    origin = build.pose(0.0, 0.0, 0.0)
    out.append(
        build.marker(header, "workspace", 0, LINE_STRIP, origin, (0.02, 0, 0), (0.1, 0.1, 0.1, 1.0), box)
    )
    return out


def target_markers(build, header, U, slots: list[tuple[float, float]], radius: float) -> list:
    """The target U(t) and the formation's slots U(t) + d_i."""
    s = max(radius, 0.05)
    out = [build.marker(header, "target", 0, CYLINDER, build.pose(U[0], U[1], 0.0, 0.01), (s, s, 0.02), RED)]
    if slots:
        origin, ball = build.pose(0.0, 0.0, 0.0), (0.5 * s, 0.5 * s, 0.5 * s)
        out.append(build.marker(header, "slots", 0, SPHERE_LIST, origin, ball, (*RED[:3], 0.4), slots))
    return out


def target_heading(dU) -> float:
    return math.atan2(dU[1], dU[0]) if dU[0] or dU[1] else 0.0


@dataclass(frozen=True)
class Ros2Settings:
    """A role's ROS 2 side: which distro and domain the peers speak, and the swarm's namespace."""

    distro: str = "jazzy"
    domain_id: int = 0
    namespace: str = "/fincoop"

    @classmethod
    def from_options(cls, opts) -> Ros2Settings | None:
        """None unless the role was started with ``--ros2`` (net/options.py RoleOptions)."""
        if not getattr(opts, "ros2", False):
            return None
        s = cls(opts.ros_distro, opts.ros_domain, check_namespace(opts.ros_namespace))
        Ros2Wire(s.distro, s.domain_id)  # ValueError for a bad one, before anything starts
        return s

    def wire(self) -> Ros2Wire:
        return wire_of(self.distro, self.domain_id)


def warm(distro: str = "jazzy", domain_id: int = 0) -> None:
    """Build the distro's type store, the type hashes and rosbags' serializers of every topic
    here, once, before ``fincoop run`` forks its roles (net/spawner.py): each forked process
    would otherwise spend ~0.1 s of CPU on them."""
    w = wire_of(distro, domain_id)
    b = w.build
    h = b.header(0, FRAME)
    samples = {
        ODOM: b.odometry(0, FRAME, "a", 0.0, 0.0, 0.0), TF: b.tf([b.transform(0, FRAME, "a", 0.0, 0.0, 0.0)]),
        MARKERS: b.marker_array(robot_markers(b, h, 0, 1, (0.0, 0.0, 0.0), 0.1)),
        POSE: b.pose_stamped(0, FRAME, 0.0, 0.0, 0.0), CLOCK: b.clock(0),
        "geometry_msgs/msg/Twist": b.twist(), "geometry_msgs/msg/TwistStamped": b.twist_stamped(0, FRAME),
    }  # fmt: skip
    for typename, msg in samples.items():
        w.type_hash(typename)
        w.deserialize(w.serialize(msg, typename), typename)


class RobotTopics:
    """Robot i as the ROS 2 node ``robot<i>``: its odometry, its transform, its markers."""

    def __init__(self, session, scn, i: int, settings: Ros2Settings) -> None:
        wire = settings.wire()
        self.b, self.i, self.n = wire.build, i, scn.n
        self.kin = scn.kinematics
        self.radius = max(float(scn.radius), 0.05)
        self.node = Ros2Node(session, wire, f"robot{i}", settings.namespace)
        self.odom = self.node.publisher(f"robot{i}/odom", ODOM)
        self.tf = self.node.publisher("/tf", TF)
        self.markers = self.node.publisher("markers", MARKERS)
        self.child = child_frame(i)
        self.markers_at = -math.inf
        self.failed = 0

    def tick(self, k: int, pose, cmd: tuple[float, float]) -> None:
        """Tick k: the body at ``pose`` (x, y, heading), moving with command ``cmd``. The ROS 2
        side never stops the swarm: a failure is logged (once) and counted."""
        try:
            self._tick(k, pose, cmd)
        except Exception as e:  # noqa: BLE001 -- a closing session, a value rosbags refuses
            self.failed += 1
            if self.failed == 1:
                logging.getLogger("fincoop.ros2").warning(
                    "robot%d: ROS 2 topics not published: %s", self.i, e
                )

    def _tick(self, k: int, pose, cmd: tuple[float, float]) -> None:
        b = self.b
        ns = time.time_ns()
        x, y, th = pose
        v, vy, w = body_twist(self.kin, cmd[0], cmd[1], th)
        self.odom.put(b.odometry(ns, FRAME, self.child, x, y, th, v, w, vy), ns)
        self.tf.put(b.tf([b.transform(ns, FRAME, self.child, x, y, th)]), ns)
        if time.monotonic() - self.markers_at > STATIC_EVERY_S:  # frame-locked: /tf moves them
            self.markers_at = time.monotonic()
            header = b.header(ns, self.child)
            self.markers.put(b.marker_array(body_markers(b, header, self.i, self.n, self.radius)), ns)

    def close(self) -> None:
        self.node.close()


class ClockTopics:
    """The clock as the ROS 2 node ``clock``: /clock, the target, the world's markers."""

    def __init__(self, session, scn, settings: Ros2Settings) -> None:
        wire = settings.wire()
        self.b, self.scn = wire.build, scn
        self.radius = max(float(scn.radius), 0.05)
        self.node = Ros2Node(session, wire, "clock", settings.namespace)
        self.clock = self.node.publisher("/clock", CLOCK)
        self.target = self.node.publisher("target", POSE)
        self.static = self.node.publisher("markers", MARKERS, latched=True)  # late joiners get it
        self.markers = self.node.publisher("markers", MARKERS)
        self.every = max(1, round(scn.rate / MARKER_HZ))
        self.formation = list(scn.formation)
        self.static_at = -math.inf
        self.failed = 0
        self.publish_static()

    def publish_static(self) -> None:
        ns = time.time_ns()
        self.static.put(self.b.marker_array(static_markers(self.b, self.b.header(ns, FRAME), self.scn)), ns)
        self.static_at = time.monotonic()

    def tick(self, k: int, U, dU) -> None:
        """Tick k's /clock, target and markers; a failure is logged (once) and counted."""
        try:
            self._tick(k, U, dU)
        except Exception as e:  # noqa: BLE001 -- a closing session, a value rosbags refuses
            self.failed += 1
            if self.failed == 1:
                logging.getLogger("fincoop.ros2").warning("clock: ROS 2 topics not published: %s", e)

    def _tick(self, k: int, U, dU) -> None:
        b = self.b
        ns = time.time_ns()
        self.clock.put(b.clock(ns), ns)
        self.target.put(b.pose_stamped(ns, FRAME, U[0], U[1], target_heading(dU)), ns)
        if k % self.every == 0:
            slots = [(U[0] + d[0], U[1] + d[1]) for d in self.formation]
            header = b.header(ns, FRAME)
            self.markers.put(b.marker_array(target_markers(b, header, U, slots, self.radius)), ns)
        if time.monotonic() - self.static_at > STATIC_EVERY_S:
            self.publish_static()

    def close(self) -> None:
        self.node.close()
