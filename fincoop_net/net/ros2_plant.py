"""ROS 2 robots as the plant (``fincoop run --plant ros2``, docs/ros2.md).

In the world role's place, the bridge between the swarm's keys (docs/plant.md) and ROS 2
robots over rmw_zenoh (net/ros2.py): each robot's pose in from its odom (or PoseStamped) topic,
moved into the scenario frame and out as its ``pose`` of the clock's tick; its command back,
limited to the scenario's speed and turn rate, out at once on its cmd_vel. A ROS robot drives
on with its last cmd_vel, so this process sends zero Twists for a stale pose, a late command, a
silent controller, and at every way out (docs/ros2.md "Safety first").
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from fincoop_net.core import bodies
from fincoop_net.core.controller import Body
from fincoop_net.net import RoleResult
from fincoop_net.net import messages as m
from fincoop_net.net.plant_role import CMD, RESEND_S, PlantRole, percentiles
from fincoop_net.net.role import role_session
from fincoop_net.net.ros2 import DEFAULT_DISTRO, Ros2Node, Ros2Wire, wire_of
from fincoop_net.net.ros2_poses import FleetPoses
from fincoop_net.net.ros2_safety import SafetyStops
from fincoop_net.plant import LIMIT_SLACK, CommandCounts, sensed_by
from fincoop_net.summary import Judge

POSE_TYPES = {"odom": "nav_msgs/msg/Odometry", "pose": "geometry_msgs/msg/PoseStamped"}
TWIST_TYPES = {"plain": "geometry_msgs/msg/Twist", "stamped": "geometry_msgs/msg/TwistStamped"}
ZERO_REPEATS = 3  # zero Twists sent at the end, 20 ms apart: one lost sample must not leave a robot driving
# A pose older than this stops its robot, by default: a real base publishes odometry at
# 20-100 Hz with jitter, so a tick or two of a 100 Hz scenario would stop it between samples
POSE_TIMEOUT_S = 0.1
WAKE_S = 0.005  # the bridge's loop wakes at least this often: the late-command rule's resolution


@dataclass(frozen=True)
class Ros2PlantConfig:
    """How the swarm finds its ROS 2 robots (``{i}``: the robot's number)."""

    cmd_topic: str = "/robot{i}/cmd_vel"
    pose_topic: str = "/robot{i}/odom"
    pose_type: str = "odom"  # odom: nav_msgs/Odometry; pose: geometry_msgs/PoseStamped
    twist: str = "plain"  # plain: geometry_msgs/Twist; stamped: TwistStamped
    origins: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # robot -> odom origin
    distro: str = DEFAULT_DISTRO
    domain_id: int = 0
    pose_timeout_s: float | None = None  # None: max(POSE_TIMEOUT_S, (1 + max_command_age_ticks) dt)
    node: str = "fincoop_plant"
    namespace: str = "/fincoop"

    def __post_init__(self) -> None:
        if self.pose_type not in POSE_TYPES:
            raise ValueError(f"--pose-type must be one of {', '.join(POSE_TYPES)}, got {self.pose_type!r}")
        if self.twist not in TWIST_TYPES:
            raise ValueError(f"--twist must be one of {', '.join(TWIST_TYPES)}, got {self.twist!r}")
        if self.pose_timeout_s is not None and not (0 < self.pose_timeout_s < math.inf):
            raise ValueError(f"--pose-timeout must be a number of seconds > 0, got {self.pose_timeout_s!r}")
        for flag, tpl in (("--cmd-topic", self.cmd_topic), ("--pose-topic", self.pose_topic)):
            try:
                tpl.format(i=0)
            except (KeyError, IndexError, ValueError) as e:
                raise ValueError(
                    f"{flag} {tpl!r}: a template with {{i}} for the robot number ({e})"
                ) from None

    def topic(self, template: str, i: int) -> str:
        return template.format(i=i)


def parse_origin(text: str) -> tuple[int, tuple[float, float, float]]:
    """``I=X,Y[,TH]``: robot I's odometry origin in the scenario frame (TH in rad)."""
    ident, sep, rest = text.partition("=")
    try:
        parts = [float(p) for p in rest.split(",")]
        i = int(ident)
    except ValueError:
        parts, i = [], -1
    if not sep or i < 0 or len(parts) not in (2, 3) or not all(math.isfinite(p) for p in parts):
        raise ValueError(f"--odom-origin {text!r}: use I=X,Y or I=X,Y,HEADING (robot number, metres, rad)")
    return i, (parts[0], parts[1], parts[2] if len(parts) == 3 else 0.0)


def limited_twist(body: Body, a: float, b: float, heading: float) -> tuple[float, float, float]:
    """The Twist (forward v, sideways vy, turn w) of a command, within the scenario's limits
    whatever it asks: a unicycle's (v, omega) scaled by one common factor (bodies.limit); a
    single integrator's (vx, vy), scaled to max_speed, turned into the body frame."""
    if body.kinematics == "unicycle":
        v, w = bodies.limit(a, b, body.max_speed, body.max_turn_rate)
        return v, 0.0, w
    speed = math.hypot(a, b)
    if body.max_speed is not None and speed > body.max_speed:
        a, b = a * body.max_speed / speed, b * body.max_speed / speed
    c, s = math.cos(heading), math.sin(heading)
    return c * a + s * b, -s * a + c * b, 0.0


def clamp_reason(body: Body, a: float, b: float) -> str | None:
    """Why a command asks for more than the scenario's limits ("speed", "turn_rate"), or None
    (``limited_twist`` then scales it): beyond them by more than rounding (plant.LIMIT_SLACK,
    as the built-in world's guard counts it)."""
    over = 1.0 + LIMIT_SLACK
    if body.kinematics == "unicycle":
        if body.max_speed is not None and abs(a) > body.max_speed * over:
            return "speed"
        if body.max_turn_rate is not None and abs(b) > body.max_turn_rate * over:
            return "turn_rate"
        return None
    return "speed" if body.max_speed is not None and math.hypot(a, b) > body.max_speed * over else None


def _scaled(a: float, b: float, vmax: float | None) -> tuple[float, float]:
    sp = math.hypot(a, b)
    return (a, b) if vmax is None or sp <= vmax else (a * vmax / sp, b * vmax / sp)


def sigterm_with_parent() -> None:
    """Ask Linux for SIGTERM, not SIGKILL, when the launcher dies: this process must still
    stop the fleet (the other roles are killed outright, net/session.py die_with_parent)."""
    if not sys.platform.startswith("linux") or not os.environ.get("FINCOOP_PARENT_PID"):
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # 1: PR_SET_PDEATHSIG


def _check_bridge(scn, mode: str, cfg: Ros2PlantConfig) -> None:
    """What a ROS 2 plant needs of the run: realtime, no command lead, origins of real robots."""
    if mode != "realtime":
        raise ValueError("--plant ros2 runs in realtime (ROS robots move on the wall clock), not lockstep")
    if scn.command_lead_ticks:
        raise ValueError("--plant ros2 applies each command at once: it needs world.command_lead_ticks = 0")
    bad = sorted(i for i in cfg.origins if i >= scn.n)
    if bad:
        raise ValueError(f"--odom-origin {bad[0]}=...: robot {bad[0]} is outside 0..{scn.n - 1}")


def run_ros2_plant(scn, conf: zenoh.Config, cfg: Ros2PlantConfig, *, mode: str = "realtime",
                   swarm: str | None = None, connect_timeout_s: float = 10.0,
                   clock_grace_s: float = 2.0) -> RoleResult:  # fmt: skip
    """Bridge the swarm of ``scn`` to its ROS 2 robots until the clock's stop (or a signal)."""
    _check_bridge(scn, mode, cfg)
    swarm = m.check_swarm(swarm or scn.name)
    sigterm_with_parent()
    log = logging.getLogger("fincoop.ros2plant")
    with role_session(conf, connect_timeout_s) as (session, q, sig):
        p = _Ros2Plant(session, scn, swarm, cfg, q, log)
        try:
            return p.run(sig, clock_grace_s)
        finally:
            p.close()  # zero Twists first: on any way out, exceptions included


class _Ros2Plant(PlantRole):
    role = "ros2 plant"

    def __init__(self, session, scn, swarm: str, cfg: Ros2PlantConfig, q, log) -> None:
        self.session, self.scn, self.swarm, self.cfg, self.q, self.log = session, scn, swarm, cfg, q, log
        self.n, self.K, self.dt = scn.n, scn.ticks, scn.dt
        self.body = scn.body_model
        self.disk = scn.body == "disk"
        self.max_age = scn.max_command_age_ticks
        self.tick_seen = 0.0  # when the current tick came (monotonic)
        self.wire = wire_of(cfg.distro, cfg.domain_id)
        self.build = self.wire.build
        self.twist_type = TWIST_TYPES[cfg.twist]
        self.poses = FleetPoses(
            self.wire.deserialize, POSE_TYPES[cfg.pose_type], cfg.origins,
            cfg.pose_timeout_s or max(POSE_TIMEOUT_S, (1 + self.max_age) * self.dt), self.body.max_speed,
            self._bad_ros_pose,
        )  # fmt: skip
        self.stops = SafetyStops(
            self.n, self.dt, self.max_age, m.Reach.for_scenario(scn, pose=True), self._zero, log
        )
        self.t0_wall: float | None = None  # the clock's schedule: tick k is due at t0 + k dt
        self.k = 0  # the clock's newest tick
        self.ticked = False
        self.last_cmd_k: dict[int, int] = {}
        self.published = self.received = self.rejected = self.ros_rejected = self.limited = 0
        # the plant's judgement of the run from the robots' own poses (summary.Judge, as the
        # built-in world's), with the commands as the robots were told to move
        self.judge = Judge(scn)
        self.judge_every = max(1, round(1.0 / self.dt))
        self.counts = CommandCounts()
        self.applied = np.zeros((self.n, 2))  # each robot's command now, limited (a, b)
        # pose k out -> its command in (the swarm's own round trip, as with the built-in world),
        # and -> its Twist out on cmd_vel (the same plus this bridge's part of the ROS 2 path)
        self.native_ms: list[float] = []
        self.cmd_ms: list[float] = []
        self.posed_at: dict[int, float] = {}
        self.order = m.TickOrder(self.K, slack=10, dt=None)
        self._follow_clock(self.K, self.dt)
        self.last_put = 0.0
        self.prestart_every = RESEND_S
        cc = zenoh.CongestionControl.BLOCK
        self.pubs = [
            session.declare_publisher(m.pose_key(swarm, i), congestion_control=cc) for i in range(self.n)
        ]
        self.node = Ros2Node(session, self.wire, cfg.node, cfg.namespace)
        self.cmd_vel = [
            self.node.publisher(cfg.topic(cfg.cmd_topic, i), self.twist_type) for i in range(self.n)
        ]
        for i in range(self.n):
            self.node.subscribe(cfg.topic(cfg.pose_topic, i), self.poses.typename, self.poses.callback(i))
        self.cmd_ids = {m.cmd_key(swarm, i): i for i in range(self.n)}
        self.subs = [
            session.declare_subscriber(
                m.cmds_pattern(swarm),
                lambda s: q.put((CMD, str(s.key_expr), s.payload.to_bytes(), time.monotonic())),
            ),
            *self._hear_clock(session),
        ]
        self.token = session.liveliness().declare_token(m.alive_key(swarm, "world", 0))
        self.closed = False

    # ------------------------------------------------------------ ROS side

    def _bad_ros_pose(self, i: int, e: Exception) -> None:
        self.ros_rejected += 1
        self.rejects.reject(f"ROS {self.cfg.topic(self.cfg.pose_topic, i)}", m.BadMessage(str(e)[:120]))

    def _twist(
        self, i: int, v: float, vy: float, w: float, applied: tuple[float, float] = (0.0, 0.0)
    ) -> None:
        self.applied[i] = applied
        if self.twist_type.endswith("Stamped"):
            msg = self.build.twist_stamped(time.time_ns(), f"robot{i}/base_link", v, w, vy)
        else:
            msg = self.build.twist(v, w, vy)
        self.cmd_vel[i].put(msg)
        self.poses.commanded(i, v, vy, w)

    def _zero(self, i: int) -> None:
        self._twist(i, 0.0, 0.0, 0.0)

    def zero_all(self) -> None:
        for _ in range(ZERO_REPEATS):
            for i in range(self.n):
                with contextlib.suppress(Exception):  # a closing session: try every robot regardless
                    self._zero(i)
            time.sleep(0.02)

    # ------------------------------------------------------------ swarm side

    def _publish(self) -> None:
        """Pose of the current tick of every robot with a fresh pose, with the robots it senses
        (every robot's newest pose, stale or not: a stopped robot is still where it stopped)."""
        now = time.monotonic()
        fresh = self.poses.fresh(now)
        known = self.poses.aligned(time.time() if self.t0_wall is None else self.t0_wall + self.k * self.dt)
        if not known:
            return
        ids = sorted(known)
        arr = np.array([known[i] for i in ids], dtype=float)
        near = sensed_by(arr, self.scn.sensing_range) if self.disk else [[] for _ in ids]
        t = self.k * self.dt
        for row, i in enumerate(ids):
            if i not in fresh:
                continue
            flat: list = []
            for j in near[row][: m.MAX_SENSED]:
                flat.append(ids[j])
                flat += list(known[ids[j]])
            self.stops.within_reach(i, self.k, known[i][:2])
            self.pubs[i].put(m.pose_payload(self.swarm, i, self.k, t, list(known[i]), self.k, flat))
            self.posed_at[i] = now
            self.published += 1
        self.last_put = now
        if self.ticked and len(known) == self.n and self.k > self.judge.k:
            poses = np.array([known[i] for i in range(self.n)], dtype=float)
            self.judge.add(self.k, poses, self.applied.copy() if self.k else None)
            if self.k % self.judge_every == 0:
                self._publish_judge(final=False)

    def _woken(self) -> None:
        if self.ticked:
            self.stops.late_commands(self.k, self.tick_seen, self.last_cmd_k)

    def _on_tick(self, k: int, sent: float) -> None:
        self.ticked = True
        if k <= self.k and k:
            return
        self.k = k
        self.tick_seen = time.monotonic()
        origin = sent - k * self.dt  # the least delayed tick tells the schedule best
        self.t0_wall = origin if self.t0_wall is None else min(self.t0_wall, origin)
        self.stops.each_tick(k, self.poses.fresh(self.tick_seen), self.poses.pose, self.last_cmd_k)
        self._publish()

    def _on_cmd(self, key: str, payload: bytes, came: float) -> None:
        rid = self.cmd_ids.get(key)
        if rid is None:
            rid = m.parse_robot_key(key, self.swarm, "cmd")
        if rid >= self.n:
            raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
        cmd = m.decode_cmd(payload, rid, self.swarm)
        if cmd.k > self.k:
            raise m.BadMessage(f"command for tick {cmd.k}, but the poses are of tick {self.k}")
        old = self.last_cmd_k.get(rid)
        if old is not None and cmd.k <= old:
            return  # a repeat or an overtaken command
        self.last_cmd_k[rid] = cmd.k
        if self.k - cmd.k > 1 + self.max_age:
            return  # too old to drive with (the world's rule: a command of tick k drives until
            # tick k + 1 + max_command_age_ticks)
        v, vy, w = limited_twist(self.body, cmd.a, cmd.b, self.poses.heading(rid))
        a, b = cmd.a, cmd.b
        why = clamp_reason(self.body, a, b)
        if why is not None:
            self.limited += 1
            self.counts.clamp(rid, why)
            a, b = (v, w) if self.body.kinematics == "unicycle" else _scaled(a, b, self.body.max_speed)
        self._twist(rid, v, vy, w, (a, b))
        at = self.posed_at.get(rid)
        if at is not None and cmd.k == self.k:
            self.native_ms.append((came - at) * 1e3)
            self.cmd_ms.append((time.monotonic() - at) * 1e3)

    def _on_clock_tick(self, msg: m.TickMsg) -> None:
        self._on_tick(msg.k, msg.sent)

    def run(self, sig, clock_grace_s: float) -> RoleResult:
        reason = self.follow(sig, WAKE_S, clock_grace_s)
        self.zero_all()
        self.log.info(
            "ros2 plant: %s at tick %d; %d stale-pose stops, %d silent-robot stops, %d limited, %d rejected",
            reason, self.k, self.stops.stale, self.stops.silent, self.limited, self.rejected,
        )  # fmt: skip
        self._publish_judge(final=True)  # before the counters: the monitor waits for those
        self._publish_stats(reason)
        code = 0 if reason in ("done", "") or self.stop is not None else 1
        return RoleResult(code, reason)

    def _stopped(self) -> None:
        last = min(self.stop.k, self.K)
        if self.ticked and last > self.k:  # pose K, the run's last record (as the world's)
            self.k = last
            self._publish()

    def _idle(self) -> None:
        if not self.ticked:
            self._prestart_publish()  # pose 0 until the first tick: robots are ready once they have it

    def _publish_stats(self, reason: str) -> None:
        stats = {
            "v": m.SCHEMA_VERSION, "type": "world", "swarm": self.swarm, "k": self.k, "pid": os.getpid(),
            "published": self.published, "received": self.received,
            "rejected": self.rejected - self.order.withdrawn, "held": 0,
            "stopped": self.stops.total, "mispredicted": 0, "engine": "ros2",
            "engine_collisions": 0, "all_commands_ms": {}, "reason": reason[:200],
            "ros2": {
                **self.stops.counts(), "limited": self.limited, "ros_rejected": self.ros_rejected,
                "pose_to_cmd_ms": percentiles(self.native_ms),
                "pose_to_cmd_vel_ms": percentiles(self.cmd_ms),
            },
        }  # fmt: skip
        self._put_stats(stats)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.zero_all()  # again: a way out through an exception skipped run's
        for s in self.subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        for p in self.pubs:
            with contextlib.suppress(Exception):
                p.undeclare()
        self.node.close()
        with contextlib.suppress(Exception):
            self.token.undeclare()


def config_from_options(opts) -> Ros2PlantConfig:
    """The bridge's settings from the world role's options (net/options.py WorldOptions)."""
    origins: dict[int, tuple[float, float, float]] = {}
    for text in opts.odom_origin:
        i, pose = parse_origin(text)
        if i in origins:
            raise ValueError(f"--odom-origin {i}=... given twice")
        origins[i] = pose
    return Ros2PlantConfig(
        cmd_topic=opts.cmd_topic, pose_topic=opts.pose_topic, pose_type=opts.pose_type, twist=opts.twist,
        origins=origins, pose_timeout_s=opts.pose_timeout, distro=opts.ros_distro, domain_id=opts.ros_domain,
        namespace=opts.ros_namespace,
    )  # fmt: skip


def main(opts) -> RoleResult:
    """``fincoop world --ros2-plant``: the world role's place taken by the bridge to ROS 2 robots."""
    from fincoop_net.net import role_main

    def run(scn, conf: zenoh.Config) -> RoleResult:
        cfg = config_from_options(opts)
        return run_ros2_plant(
            scn, conf, cfg, mode=opts.mode, swarm=opts.swarm, clock_grace_s=opts.clock_grace
        )

    return role_main("ros2 plant", opts, run)


def check_plan(scn, mode: str, plant: str, ros: dict, ros_plant: dict) -> None:
    """``fincoop run``'s ROS 2 options checked before any process starts (ValueError: one line)."""
    from fincoop_net.net.options import WorldOptions
    from fincoop_net.net.ros2 import check_namespace

    opts = WorldOptions(**ros, **ros_plant)
    Ros2Wire(opts.ros_distro, opts.ros_domain)
    check_namespace(opts.ros_namespace)
    if plant != "ros2":
        if ros_plant:
            raise ValueError(f"--{next(iter(ros_plant)).replace('_', '-')} is for --plant ros2")
        return
    cfg = config_from_options(opts)
    _check_bridge(scn, mode, cfg)


def ros_run_options(ros2: bool, distro: str, domain: int, namespace: str, cmd_topic: str | None,
                    pose_topic: str | None, pose_type: str | None, twist: str | None,
                    odom_origin: list[str], pose_timeout: float | None = None) -> dict:  # fmt: skip
    """``plan_run``'s ``ros`` and ``ros_plant`` from ``fincoop run``'s ROS 2 options (only the
    ones given, so a role's command line stays short)."""
    ros: dict = {}
    if ros2:
        ros["ros2"] = True
    for k, v, default in (("ros_distro", distro, "jazzy"), ("ros_domain", domain, 0),
                          ("ros_namespace", namespace, "/fincoop")):  # fmt: skip
        if v != default:
            ros[k] = v
    given = (("cmd_topic", cmd_topic), ("pose_topic", pose_topic), ("pose_type", pose_type), ("twist", twist),
             ("pose_timeout", pose_timeout))  # fmt: skip
    plant = {k: v for k, v in given if v is not None}
    if odom_origin:
        plant["odom_origin"] = tuple(odom_origin)
    return {"ros": ros, "ros_plant": plant}


_STAT_COUNTS = ("stale_pose_stops", "silent_robot_stops", "late_command_stops", "unreachable_pose_stops",
                "limited", "ros_rejected")  # fmt: skip
_STAT_LATENCIES = ("pose_to_cmd_ms", "pose_to_cmd_vel_ms")


def checked_stats(d) -> dict:
    """The bridge's ``ros2`` counters as the monitor takes them into summary.json's ``world``:
    known keys only, counts as ints, latencies as {p50, p99, samples}; BadMessage otherwise."""
    if not isinstance(d, dict):
        raise m.BadMessage("world stats: ros2 is not a map")
    out: dict = {}
    for k in _STAT_COUNTS:
        v = d.get(k, 0)
        if type(v) is not int or not 0 <= v < 2**62:
            raise m.BadMessage(f"world stats: ros2.{k} is not a count")
        out[k] = v
    for k in _STAT_LATENCIES:
        p = d.get(k, {})
        if not isinstance(p, dict) or any(
            not isinstance(p.get(q, 0), int | float) or not math.isfinite(p.get(q, 0))
            for q in ("p50", "p99", "samples")
        ):
            raise m.BadMessage(f"world stats: ros2.{k} is not percentiles")
        out[k] = {q: p[q] for q in ("p50", "p99", "samples") if q in p}
    return out
