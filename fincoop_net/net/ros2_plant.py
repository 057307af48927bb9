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
import threading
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
from fincoop_net.net.ros2 import DEFAULT_DISTRO, Ros2Node, Ros2Wire, wire_of, yaw_of
from fincoop_net.plant import LIMIT_SLACK, CommandCounts, sensed_by
from fincoop_net.summary import Judge

POSE_TYPES = {"odom": "nav_msgs/msg/Odometry", "pose": "geometry_msgs/msg/PoseStamped"}
TWIST_TYPES = {"plain": "geometry_msgs/msg/Twist", "stamped": "geometry_msgs/msg/TwistStamped"}
ZERO_REPEATS = 3  # zero Twists sent at the end, 20 ms apart: one lost sample must not leave a robot driving
# A pose older than this stops its robot, by default: a real base publishes odometry at
# 20-100 Hz with jitter, so a tick or two of a 100 Hz scenario would stop it between samples
POSE_TIMEOUT_S = 0.1
CLOCK_AGREE_S = 0.5  # a pose's stamp within this of our clock is taken as when it was measured
# How long into a tick a robot's command for it may come before the robot is stopped: a
# fraction of the tick, not below what a quiet loopback round trip's p99 is (~10 ms), at most
# the tick (then the next tick's rule takes over)
LATE_OF_TICK, LATE_MIN_S = 0.5, 0.02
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


def to_scenario(
    origin: tuple[float, float, float] | None, x: float, y: float, th: float
) -> tuple[float, float, float]:
    """A pose in a robot's odometry frame, in the scenario frame: the frame's origin pose
    (ox, oy, oth) composed with it (a rotation by oth, then a shift)."""
    if origin is None:
        return x, y, th
    ox, oy, oth = origin
    c, s = math.cos(oth), math.sin(oth)
    return ox + c * x - s * y, oy + s * x + c * y, math.remainder(th + oth, math.tau)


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
        self.stale_s = cfg.pose_timeout_s or max(POSE_TIMEOUT_S, (1 + self.max_age) * self.dt)
        self.late_s = min(self.dt, max(LATE_OF_TICK * self.dt, LATE_MIN_S))
        self.late_stopped: dict[int, int] = {}  # robot -> its newest command's tick when stopped late
        self.tick_seen = 0.0  # when the current tick came (monotonic)
        self.wire = wire_of(cfg.distro, cfg.domain_id)
        self.build = self.wire.build
        self.twist_type = TWIST_TYPES[cfg.twist]
        self.pose_type = POSE_TYPES[cfg.pose_type]
        self.lock = threading.Lock()
        # robot -> (x, y, heading) in the scenario frame, and when it came (monotonic)
        self.pose: dict[int, tuple[float, float, float]] = {}
        self.pose_at: dict[int, float] = {}
        # ... when it came by the wall clock, and the velocity it was moving with (scenario frame)
        self.pose_wall: dict[int, float] = {}
        self.vel: dict[int, tuple[float, float, float]] = {}
        self.t0_wall: float | None = None  # the clock's schedule: tick k is due at t0 + k dt
        self.has_twist = self.pose_type.endswith("Odometry")
        self.k = 0  # the clock's newest tick
        self.ticked = False
        self.last_cmd_k: dict[int, int] = {}
        self.published = self.received = self.rejected = self.ros_rejected = 0
        self.stale_stops = self.silent_stops = self.limited = self.late_stops = self.unreachable_stops = 0
        self.reach = m.Reach.for_scenario(scn, pose=True)  # the robots' check of our poses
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
            self.node.subscribe(cfg.topic(cfg.pose_topic, i), self.pose_type, self._on_ros_pose(i))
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

    def _on_ros_pose(self, i: int):
        origin = self.cfg.origins.get(i)
        typename = self.pose_type

        def cb(cdr: bytes, _attachment: bytes | None) -> None:
            try:
                msg = self.wire.deserialize(cdr, typename)
                p = msg.pose.pose if typename.endswith("Odometry") else msg.pose
                x, y, th = p.position.x, p.position.y, yaw_of(p.orientation)
                tw = msg.twist.twist if typename.endswith("Odometry") else None
                body = (tw.linear.x, tw.linear.y, tw.angular.z) if tw is not None else (0.0, 0.0, 0.0)
                if not all(math.isfinite(v) for v in (x, y, th, *body)):
                    raise ValueError("a pose that is not finite")
            except Exception as e:  # noqa: BLE001 -- a malformed sample is counted, never fatal
                self.ros_rejected += 1
                self.rejects.reject(
                    f"ROS {self.cfg.topic(self.cfg.pose_topic, i)}", m.BadMessage(str(e)[:120])
                )
                return
            pose = to_scenario(origin, x, y, th)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            now = time.time()
            # when the pose was measured: its stamp, if this host's clock and the robot's agree
            # (a callback may run well after the sample came on a loaded host), else now
            st = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            measured = st if abs(now - st) < CLOCK_AGREE_S else now
            with self.lock:
                self.pose[i] = pose
                self.pose_at[i], self.pose_wall[i] = time.monotonic() - (now - min(now, measured)), measured
                if tw is not None:  # the twist is in the body frame: turned into the scenario's
                    self.vel[i] = (c * body[0] - s * body[1], s * body[0] + c * body[1], body[2])

        return cb

    def _twist(
        self, i: int, v: float, vy: float, w: float, applied: tuple[float, float] = (0.0, 0.0)
    ) -> None:
        self.applied[i] = applied
        if self.twist_type.endswith("Stamped"):
            msg = self.build.twist_stamped(time.time_ns(), f"robot{i}/base_link", v, w, vy)
        else:
            msg = self.build.twist(v, w, vy)
        self.cmd_vel[i].put(msg)
        if not self.has_twist:  # a bare pose says nothing of the velocity: take the commanded one
            with self.lock:
                th = self.pose.get(i, (0.0, 0.0, 0.0))[2]
                c, s = math.cos(th), math.sin(th)
                self.vel[i] = (c * v - s * vy, s * v + c * vy, w)

    def _zero(self, i: int) -> None:
        self._twist(i, 0.0, 0.0, 0.0)

    def zero_all(self) -> None:
        for _ in range(ZERO_REPEATS):
            for i in range(self.n):
                with contextlib.suppress(Exception):  # a closing session: try every robot regardless
                    self._zero(i)
            time.sleep(0.02)

    # ------------------------------------------------------------ swarm side

    def _fresh(self, now: float) -> dict[int, tuple[float, float, float]]:
        with self.lock:
            return {i: p for i, p in self.pose.items() if now - self.pose_at[i] <= self.stale_s}

    def _aligned(self) -> dict[int, tuple[float, float, float]]:
        """Every robot's newest pose moved to the time its tick is due (t0 + k dt), along the
        velocity it reported (at most max_speed, over at most the pose timeout): a robot's
        odometry is sampled on its own clock, and without this two poses a tick apart could be
        up to an odometry period more or less than a tick apart -- farther than the robot can
        move in a tick, which the robots and the monitor refuse as unreachable."""
        with self.lock:
            known, wall, vel = dict(self.pose), dict(self.pose_wall), dict(self.vel)
        due = time.time() if self.t0_wall is None else self.t0_wall + self.k * self.dt
        vmax = self.body.max_speed
        out = {}
        for i, (x, y, th) in known.items():
            vx, vy, w = vel.get(i, (0.0, 0.0, 0.0))
            sp = math.hypot(vx, vy)
            if vmax is not None and sp > vmax:
                vx, vy = vx * vmax / sp, vy * vmax / sp
            h = min(max(due - wall[i], -self.stale_s), self.stale_s)
            out[i] = (x + vx * h, y + vy * h, math.remainder(th + w * h, math.tau))
        return out

    def _publish(self) -> None:
        """Pose of the current tick of every robot with a fresh pose, with the robots it senses
        (every robot's newest pose, stale or not: a stopped robot is still where it stopped)."""
        now = time.monotonic()
        fresh = self._fresh(now)
        known = self._aligned()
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
            self._within_reach(i, known[i])
            self.pubs[i].put(m.pose_payload(self.swarm, i, self.k, t, list(known[i]), self.k, flat))
            self.posed_at[i] = now
            self.published += 1
        self.last_put = now
        if self.ticked and len(known) == self.n and self.k > self.judge.k:
            poses = np.array([known[i] for i in range(self.n)], dtype=float)
            self.judge.add(self.k, poses, self.applied.copy() if self.k else None)
            if self.k % self.judge_every == 0:
                self._publish_judge(final=False)

    def _within_reach(self, i: int, pose: tuple[float, float, float]) -> None:
        """The robots' own check of a plant's pose (guards.Reach): a pose they will refuse
        costs robot i this tick's command, so it is stopped now, not ``late_s`` later; and the
        first time, the likely cause is logged (a noisy pose, and no world.pose_noise)."""
        if self.reach is None:
            return
        try:
            self.reach.check(i, self.k, pose[:2])
            self.reach.accept(i, self.k, pose[:2])
        except m.BadMessage as e:
            self.unreachable_stops += 1
            self._zero(i)
            if self.unreachable_stops == 1:
                self.log.warning(
                    "robot %d: %s -- the robots refuse such a pose and lose the tick; if the robots' "
                    "poses are noisy, say how much with --set world.pose_noise=M (docs/ros2.md)", i, e.reason,
                )  # fmt: skip

    def _safety(self) -> None:
        """Each tick: a zero Twist to every robot whose pose is stale or whose controller fell silent."""
        now = time.monotonic()
        fresh = self._fresh(now)
        for i in range(self.n):
            last = self.last_cmd_k.get(i)
            if i not in fresh and (i in self.pose or last is not None):
                self.stale_stops += 1
            elif last is not None and self.k - last > 1 + self.max_age:
                self.silent_stops += 1
            else:
                continue
            self._zero(i)

    def _late(self) -> None:
        """A zero Twist, once, to every robot whose command for the current tick has not come
        ``late_s`` after the tick did here (with max_command_age_ticks N: none for N + 1
        ticks): the robot would drive on with an older one."""
        if not self.ticked or time.monotonic() - self.tick_seen < self.late_s:
            return
        for i, last in self.last_cmd_k.items():
            if self.k - last > self.max_age and self.late_stopped.get(i) != last:
                self.late_stopped[i] = last
                self.late_stops += 1
                self._zero(i)

    def _woken(self) -> None:
        self._late()

    def _on_tick(self, k: int, sent: float) -> None:
        self.ticked = True
        if k <= self.k and k:
            return
        self.k = k
        self.tick_seen = time.monotonic()
        origin = sent - k * self.dt  # the least delayed tick tells the schedule best
        self.t0_wall = origin if self.t0_wall is None else min(self.t0_wall, origin)
        self._safety()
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
        with self.lock:
            heading = self.pose.get(rid, (0.0, 0.0, 0.0))[2]
        v, vy, w = limited_twist(self.body, cmd.a, cmd.b, heading)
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
            reason, self.k, self.stale_stops, self.silent_stops, self.limited, self.rejected,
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
            "stopped": self.stale_stops + self.silent_stops + self.late_stops + self.unreachable_stops,
            "mispredicted": 0, "engine": "ros2",
            "engine_collisions": 0, "all_commands_ms": {}, "reason": reason[:200],
            "ros2": {
                "stale_pose_stops": self.stale_stops, "silent_robot_stops": self.silent_stops,
                "late_command_stops": self.late_stops, "unreachable_pose_stops": self.unreachable_stops,
                "limited": self.limited, "ros_rejected": self.ros_rejected,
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
