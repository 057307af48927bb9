"""ROS 2 over rmw_zenoh, the wire in one module (docs/ros2.md, "The wire").

rmw_zenoh is ROS 2's Zenoh middleware: a Zenoh session that puts CDR on the right keys, with
its attachment, and declares the right liveliness tokens is a ROS 2 node to ``ros2 topic
list``, ``ros2 topic echo`` and RViz, with nothing from ROS installed here. The keys, type
hashes, tokens, QoS field, attachment and payload are docs/ros2.md's. Everything
distro-specific is in ``Ros2Wire`` (one ``--ros-distro``), everything session-specific (ids,
tokens, sequence numbers) in ``Ros2Node``.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

DISTROS = ("humble", "jazzy", "kilted", "rolling")
DEFAULT_DISTRO = "jazzy"
DEFAULT_NAMESPACE = "/fincoop"
NO_TYPE_HASH = "TypeHashNotSupported"  # what Humble's rmw_zenoh puts where the hash goes
LIVELINESS_PREFIX = "@ros2_lv"
ATTACHMENT_LEN = 33

# rmw's enum numbers, as the QoS string of a token writes them
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
CYLINDER, LINE_STRIP, SPHERE_LIST = 3, 4, 7  # visualization_msgs/Marker types
_QOS_DEFAULT_DEPTH = 42  # rmw_zenoh's default depth: written as an empty field


def _store_name(distro: str) -> str:
    # rosbags' type stores; rolling follows the newest one it has
    return {"humble": "ROS2_HUMBLE", "jazzy": "ROS2_JAZZY", "kilted": "ROS2_KILTED", "rolling": "LATEST"}[
        distro
    ]


def check_distro(distro: str) -> str:
    d = distro.strip().lower()
    if d not in DISTROS:
        raise ValueError(f"--ros-distro must be one of {', '.join(DISTROS)}, got {distro!r}")
    return d


def check_domain(domain_id: int) -> int:
    # ROS 2's own range (DDS maps 0..232 onto ports; rmw_zenoh takes the same ids)
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"--ros-domain must be in 0..232, got {domain_id}")
    return int(domain_id)


def check_namespace(namespace: str) -> str:
    """A ROS 2 namespace: absolute, no trailing or doubled ``/``, name characters only."""
    ns = "/" + namespace.strip().strip("/")
    parts = [p for p in ns.split("/") if p]
    if ns != "/" + "/".join(parts) or any(not _ros_name(p) for p in parts):
        raise ValueError(f"--ros-namespace {namespace!r}: use /name[/name...] of letters, digits and _")
    return ns


def _ros_name(s: str) -> bool:
    return bool(s) and not s[0].isdigit() and all(c.isalnum() or c == "_" for c in s) and s.isascii()


def qualify(name: str, namespace: str = "/") -> str:
    """The fully qualified topic name: ``name`` if absolute, else under ``namespace``."""
    full = name if name.startswith("/") else namespace.rstrip("/") + "/" + name
    parts = [p for p in full.split("/") if p]
    if not parts or any(not _ros_name(p) for p in parts):
        raise ValueError(f"topic {name!r}: use /name[/name...] of letters, digits and _")
    return "/" + "/".join(parts)


def mangle(field: str) -> str:
    """A token field: every ``/`` becomes ``%`` (no chunk of a token may be empty)."""
    return field.replace("/", "%") or "%"


def dds_type(typename: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_`` (rmw_zenoh's type field)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def qos_string(
    reliability: int = RELIABLE, durability: int = VOLATILE, history: int = KEEP_LAST, depth: int = 10
) -> str:
    """rmw_zenoh's QoS field of an endpoint token: ``rel:dur:hist,depth:deadline:lifespan:liveliness``,
    each part empty where it is rmw_zenoh's default (reliable, volatile, keep last 42, infinite
    durations, automatic liveliness), else rmw's enum number."""
    rel = "" if reliability == RELIABLE else str(reliability)
    dur = "" if durability == VOLATILE else str(durability)
    hist = "" if history == KEEP_LAST else str(history)
    dep = "" if depth == _QOS_DEFAULT_DEPTH else str(depth)
    return f"{rel}:{dur}:{hist},{dep}:,:,:,,"


QOS_DEFAULT = qos_string()  # reliable, volatile, depth 10: rclcpp's default
QOS_LATCHED = qos_string(durability=TRANSIENT_LOCAL, depth=1)  # a late joiner gets the last one


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes every sample carries: int64 LE sequence number (from 1), int64 LE source
    timestamp (ns since the epoch), the length 16 and the publisher's GID."""
    if len(gid) != 16:
        raise ValueError("a publisher GID is 16 bytes")
    return struct.pack("<qqB16s", seq, stamp_ns, 16, gid)


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an attachment; ValueError if malformed."""
    if len(raw) != ATTACHMENT_LEN or raw[16] != 16:
        raise ValueError(f"an rmw_zenoh attachment is {ATTACHMENT_LEN} bytes with length 16 at byte 16")
    seq, ts, _, gid = struct.unpack("<qqB16s", raw)
    return seq, ts, gid


def gid_of(token_key: str) -> bytes:
    """A publisher's GID: 16 bytes fixed by its token key (rmw_zenoh hashes it too)."""
    return hashlib.sha256(token_key.encode()).digest()[:16]


def stamp(ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a time in ns."""
    return ns // 1_000_000_000, ns % 1_000_000_000


@dataclass(frozen=True)
class Ros2Wire:
    """What a distro and a domain fix: the types, their hashes, the keys."""

    distro: str = DEFAULT_DISTRO
    domain_id: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "distro", check_distro(self.distro))
        object.__setattr__(self, "domain_id", check_domain(self.domain_id))

    @cached_property
    def store(self):
        from rosbags.typesys import Stores, get_typestore

        return get_typestore(getattr(Stores, _store_name(self.distro)))

    @cached_property
    def _hashes(self) -> dict[str, str]:
        return {}

    def type_hash(self, typename: str) -> str:
        """RIHS01 of the type's description (REP 2011), or Humble's ``TypeHashNotSupported``."""
        if self.distro == "humble":
            return NO_TYPE_HASH
        h = self._hashes.get(typename)
        if h is None:
            h = self._hashes[typename] = self.store.hash_rihs01(typename)
        return h

    def data_key(self, topic: str, typename: str) -> str:
        """``<domain>/<topic>/<type>/<hash>``: the key a sample of ``topic`` travels on."""
        return f"{self.domain_id}/{topic.strip('/')}/{dds_type(typename)}/{self.type_hash(typename)}"

    def data_pattern(self, topic: str, typename: str) -> str:
        """The key of ``topic`` with any type hash: a subscriber hears Humble's and Jazzy's alike
        (their CDR is the same for every type this project uses)."""
        return f"{self.domain_id}/{topic.strip('/')}/{dds_type(typename)}/*"

    def node_token(self, zid: str, nid: int, node: str, namespace: str, enclave: str = "/") -> str:
        where = f"{LIVELINESS_PREFIX}/{self.domain_id}/{zid}/{nid}/{nid}"
        return f"{where}/NN/{mangle(enclave)}/{mangle(namespace)}/{node}"

    def endpoint_token(
        self,
        zid: str,
        nid: int,
        eid: int,
        kind: str,
        node: str,
        namespace: str,
        topic: str,
        typename: str,
        qos: str = QOS_DEFAULT,
        enclave: str = "/",
    ) -> str:
        """``kind``: MP (publisher), MS (subscription)."""
        if kind not in ("MP", "MS", "SS", "SC"):
            raise ValueError(f"endpoint kind {kind!r}")
        return (
            f"{LIVELINESS_PREFIX}/{self.domain_id}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{mangle(namespace)}"
            f"/{node}/{mangle(topic)}/{dds_type(typename)}/{self.type_hash(typename)}/{qos}"
        )

    def serialize(self, msg, typename: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, typename))

    def deserialize(self, data: bytes, typename: str):
        return self.store.deserialize_cdr(data, typename)

    def msg(self, typename: str):
        return self.store.types[typename]

    @cached_property
    def build(self) -> Messages:
        return Messages(self)


@functools.lru_cache(maxsize=8)
def wire_of(distro: str = DEFAULT_DISTRO, domain_id: int = 0) -> Ros2Wire:
    """One shared Ros2Wire per distro and domain: its type store, hashes and rosbags' generated
    serializers are built once per process (or once before a fork, ros2_live.warm)."""
    return Ros2Wire(distro, domain_id)


class Messages:
    """Builders of the messages this project sends, from the distro's type store."""

    def __init__(self, wire: Ros2Wire) -> None:
        t = wire.store.types
        self.t = t
        self.Time, self.Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self.Point, self.Quat = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
        self.Vec, self.Pose = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Pose"]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.Marker, self.Color = t["visualization_msgs/msg/Marker"], t["std_msgs/msg/ColorRGBA"]
        self._marker_fields = set(self.Marker.__dataclass_fields__)  # Humble's Marker has fewer

    def header(self, ns: int, frame: str):
        s, n = stamp(ns)
        return self.Header(stamp=self.Time(sec=s, nanosec=n), frame_id=frame)

    def quat(self, heading: float):
        return self.Quat(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))

    def pose(self, x: float, y: float, heading: float, z: float = 0.0):
        return self.Pose(
            position=self.Point(x=float(x), y=float(y), z=float(z)), orientation=self.quat(heading)
        )

    def twist(self, v: float = 0.0, w: float = 0.0, vy: float = 0.0):
        """Forward speed v (m/s, body x), sideways vy, turn rate w (rad/s)."""
        return self.Twist(
            linear=self.Vec(x=float(v), y=float(vy), z=0.0), angular=self.Vec(x=0.0, y=0.0, z=float(w))
        )

    def twist_stamped(self, ns: int, frame: str, v: float = 0.0, w: float = 0.0, vy: float = 0.0):
        return self.t["geometry_msgs/msg/TwistStamped"](
            header=self.header(ns, frame), twist=self.twist(v, w, vy)
        )

    def pose_stamped(self, ns: int, frame: str, x: float, y: float, heading: float):
        return self.t["geometry_msgs/msg/PoseStamped"](
            header=self.header(ns, frame), pose=self.pose(x, y, heading)
        )

    def odometry(
        self, ns: int, frame: str, child: str, x: float, y: float, heading: float, v=0.0, w=0.0, vy=0.0
    ):
        """nav_msgs/Odometry: the pose in ``frame``, the twist in ``child`` (the body frame)."""
        t = self.t
        return t["nav_msgs/msg/Odometry"](
            header=self.header(ns, frame),
            child_frame_id=child,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(x, y, heading), covariance=self._cov()
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.twist(v, w, vy), covariance=self._cov()
            ),
        )

    def _cov(self):
        import numpy as np

        return np.zeros(36, dtype=np.float64)

    def marker(
        self, header, ns: str, ident: int, kind: int, pose, scale, rgba, points=(), locked: bool = False
    ):
        """visualization_msgs/Marker (ADD, for ever); ``points``: (x, y) pairs of a line strip;
        ``locked``: frame_locked, the marker moves with its frame's transform."""
        import numpy as np

        t = self.t
        empty = np.zeros(0, dtype=np.uint8)
        fields = {
            "header": header, "ns": ns, "id": int(ident), "type": int(kind), "action": 0, "pose": pose,
            "scale": self.Vec(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            "color": self.Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3])),
            "lifetime": t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), "frame_locked": bool(locked),
            "points": [self.Point(x=float(x), y=float(y), z=0.0) for x, y in points], "colors": [],
            "texture_resource": "", "uv_coordinates": [], "text": "", "mesh_resource": "",
            "mesh_use_embedded_materials": False,
        }  # fmt: skip
        if "texture" in self._marker_fields:
            none = self.header(0, "")  # no texture: the message's defaults, as rclpy leaves them
            fields["texture"] = t["sensor_msgs/msg/CompressedImage"](header=none, format="", data=empty)
            fields["mesh_file"] = t["visualization_msgs/msg/MeshFile"](filename="", data=empty)
        return self.Marker(**{k: v for k, v in fields.items() if k in self._marker_fields})

    def marker_array(self, markers: list):
        return self.t["visualization_msgs/msg/MarkerArray"](markers=markers)

    def transform(self, ns: int, frame: str, child: str, x: float, y: float, heading: float):
        t = self.t
        return t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, frame),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=self.Vec(x=float(x), y=float(y), z=0.0), rotation=self.quat(heading)
            ),
        )

    def tf(self, transforms: list):
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def clock(self, ns: int):
        s, n = stamp(ns)
        return self.t["rosgraph_msgs/msg/Clock"](clock=self.Time(sec=s, nanosec=n))


def yaw_of(q) -> float:
    """Heading (rad) of a quaternion about z (a planar robot's orientation)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Ros2Node:
    """One ROS 2 node on a Zenoh session: its token, its publishers and subscriptions.

    ``ros2 node list`` shows ``<namespace>/<name>``; each publisher declares its MP token and
    puts CDR with the attachment; each subscription its MS token. A latched publisher (transient
    local, depth 1) keeps its last sample in a Zenoh advanced-publisher cache, where rmw_zenoh's
    transient-local subscribers (and any Zenoh ``AdvancedSubscriber`` with history) find it."""

    _ids = threading.Lock()
    _next_id = 0

    def __init__(self, session, wire: Ros2Wire, name: str, namespace: str = DEFAULT_NAMESPACE) -> None:
        if not _ros_name(name):
            raise ValueError(f"ROS 2 node name {name!r}: letters, digits and _ only")
        self.session, self.wire, self.name = session, wire, name
        self.namespace = check_namespace(namespace)
        self.zid = str(session.info.zid())
        self.nid = self._new_id()
        self.tokens = [
            session.liveliness().declare_token(wire.node_token(self.zid, self.nid, name, self.namespace))
        ]
        self.pubs: list[Ros2Publisher] = []
        self.subs: list = []

    @classmethod
    def _new_id(cls) -> int:
        with cls._ids:
            cls._next_id += 1
            return cls._next_id

    def publisher(
        self, topic: str, typename: str, *, latched: bool = False, depth: int = 10
    ) -> Ros2Publisher:
        topic = qualify(topic, self.namespace)
        qos = qos_string(durability=TRANSIENT_LOCAL, depth=1) if latched else qos_string(depth=depth)
        token = self.wire.endpoint_token(
            self.zid, self.nid, self._new_id(), "MP", self.name, self.namespace, topic, typename, qos
        )
        self.tokens.append(self.session.liveliness().declare_token(token))
        pub = Ros2Publisher(self.session, self.wire, topic, typename, gid_of(token), latched)
        self.pubs.append(pub)
        return pub

    def subscribe(self, topic: str, typename: str, callback: Callable[[bytes, bytes | None], None],
                  *, depth: int = 10) -> str:  # fmt: skip
        """Call ``callback(cdr, attachment)`` on Zenoh's thread for each sample of ``topic``
        (any type hash). Returns the qualified topic."""
        topic = qualify(topic, self.namespace)
        token = self.wire.endpoint_token(
            self.zid,
            self.nid,
            self._new_id(),
            "MS",
            self.name,
            self.namespace,
            topic,
            typename,
            qos_string(depth=depth),
        )
        self.tokens.append(self.session.liveliness().declare_token(token))

        def on_sample(s) -> None:
            a = s.attachment
            callback(s.payload.to_bytes(), None if a is None else a.to_bytes())

        self.subs.append(self.session.declare_subscriber(self.wire.data_pattern(topic, typename), on_sample))
        return topic

    def close(self) -> None:
        for x in [*self.subs, *self.pubs, *reversed(self.tokens)]:
            with contextlib.suppress(Exception):  # a closed session: nothing left to undeclare
                x.undeclare()
        self.subs, self.pubs, self.tokens = [], [], []


class Ros2Publisher:
    """One topic's publisher: CDR of the distro's type, the attachment, a sequence number."""

    def __init__(self, session, wire: Ros2Wire, topic: str, typename: str, gid: bytes, latched: bool) -> None:
        import zenoh

        self.wire, self.topic, self.typename, self.gid = wire, topic, typename, gid
        self.key = wire.data_key(topic, typename)
        self.seq = 0
        cc = zenoh.CongestionControl.BLOCK  # reliable: rmw_zenoh's reliable publishers block too
        if latched:
            import zenoh.ext

            self._pub = zenoh.ext.declare_advanced_publisher(
                session,
                self.key,
                congestion_control=cc,
                cache=zenoh.ext.CacheConfig(max_samples=1),
                # sequence numbers, not timestamps: the sessions need no timestamping then
                sample_miss_detection=zenoh.ext.MissDetectionConfig(),
                publisher_detection=True,
            )
        else:
            self._pub = session.declare_publisher(self.key, congestion_control=cc)

    def put(self, msg, stamp_ns: int | None = None) -> None:
        self.put_cdr(self.wire.serialize(msg, self.typename), stamp_ns)

    def put_cdr(self, cdr: bytes, stamp_ns: int | None = None) -> None:
        self.seq += 1
        ts = time.time_ns() if stamp_ns is None else stamp_ns
        self._pub.put(cdr, attachment=attachment(self.seq, ts, self.gid))

    def undeclare(self) -> None:
        self._pub.undeclare()
