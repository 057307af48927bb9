"""The robot process: one ``Agent`` driven by the clock, talking only to its graph neighbours.

It publishes its state 0 until tick 0 comes, acts on tick k with ``agent.act(tick_k,
neighbour states)`` -- the step ``simulate`` uses -- and publishes its state k+1: the
protocol and the two modes are docs/runtime.md's "Protocol" and "Modes". It subscribes to
the clock and its neighbours' state keys only (with a plant, its pose and command keys
too); what it hears is net/robot_inbox.py's, how it steps net/robot_step.py's, a restarted
robot's rejoin net/rejoin.py's. Its counters, per sender, go out in its stats message.
"""

from __future__ import annotations

import contextlib
import copy
import gc
import logging
import math
import os
import queue
import socket
import time
from collections import deque

import zenoh

from fincoop_net.core.agent import Agent, NonFiniteState, tick_of
from fincoop_net.core.controller import Controller
from fincoop_net.net import MODES, RoleResult, load_role_scenario, role_config, role_entry
from fincoop_net.net import messages as m
from fincoop_net.net.options import RobotOptions
from fincoop_net.net.rejoin import last_state_in_swarm
from fincoop_net.net.robot_inbox import _ALIVE, END_LISTEN_S, POSE_GAP_S, RobotInbox, _cpu_s
from fincoop_net.net.robot_step import RobotStep
from fincoop_net.net.role import role_session
from fincoop_net.net.ros2_live import Ros2Settings
from fincoop_net.net.session import StopSignals, open_session, use_lean_runtime
from fincoop_net.scenario import position_problems

# State 0 is re-sent before the clock starts: first after REPUBLISH_S, then at twice the
# previous interval up to REPUBLISH_MAX_S. Whoever joins late is answered at once (a new
# neighbour's state 0 makes a robot re-send); the re-sends are for a monitor or clock that
# came up after it, and 20 a second from every robot of a large swarm slowed their start.
REPUBLISH_S = 0.05
REPUBLISH_MAX_S = 0.4
# wait this long for a stop message after the clock's token goes (the --clock-grace default)
CLOCK_GONE_GRACE_S: float = RobotOptions.clock_grace
# realtime: a neighbour's states wait in a ring of this many until the loop drains it (every
# tick); more than MAX_CATCHUP, so only a robot stalled for longer loses (the oldest) states
NBR_RING = 256
RING_POLL_S = 0.1  # ... drained at least this often when no pose comes (the stop, a dead plant)
# Recovery (docs/faults.md): realtime ignores a neighbour whose newest state is older than
# STALE_S (net/robot_step.py). Lockstep, blocked for RESEND_S: re-send the newest state, and the one before
# it when a neighbour is still at that tick (a state lost with a dropped session -- a cut or
# pause beyond the lease, a restart -- would otherwise block the swarm for good). Receivers
# ignore an exact repeat, and a state one tick older than their newest unless they need it.
RESEND_S = 0.25
# A robot started without --start first asks the swarm for its own newest state (the monitor
# answers queries on the state keys): a robot restarted by systemd or by hand rejoins from
# where it was, not from its scenario start. No queryable: Zenoh ends the query at once.
REJOIN_QUERY_S = 1.0

PLANTS = ("world", "self")


def _slack(mode: str) -> int:
    """How many ticks past the newest one it knows a receiver takes a message of at once
    (TickOrder). Lockstep: nobody is ever more than one tick ahead of anyone. Realtime: the
    same ticks, heard over links of different delays; wall time since adds its own allowance."""
    return 2 if mode == "lockstep" else 10


class _Counters:
    def __init__(self) -> None:
        self.published = 0
        self.received = 0
        self.rejected = 0
        self.skipped = 0
        self.per_sender: dict[str, int] = {}

    def heard(self, sender: str) -> None:
        self.received += 1
        self.per_sender[sender] = self.per_sender.get(sender, 0) + 1


def run_robot(
    scn,
    robot_id: int,
    conf: zenoh.Config,
    *,
    mode: str = "lockstep",
    swarm: str | None = None,
    connect_timeout_s: float = 10.0,
    start_timeout_s: float | None = None,
    stall_s: float = 10.0,
    via: dict[int, zenoh.Config] | None = None,
    start: tuple[float, float] | None = None,
    start_tick: int = 0,
    clock_grace_s: float = CLOCK_GONE_GRACE_S,
    start_vel: tuple[float, float] | None = None,
    rejoin: bool = True,
    plant: str = "world",
    ros2=None,
) -> RoleResult:
    """Run robot ``robot_id`` of ``scn`` until the clock's stop message (or a signal).

    ``plant``: "world" -- the robot is a controller (docs/plant.md): it acts on the pose the
    plant publishes and answers with a body command; "self" -- it moves itself as a point
    (no body, no sensing of other robots; the plant-less runtime).

    ``start_timeout_s``: give up if no tick arrives that long after start (None: wait).
    ``stall_s``: give up when the clock goes silent that long after it started.
    ``via``: neighbour j's state is heard on an extra session of config ``via[j]`` (one
    shaped link per graph edge, docs/faults.md). ``start``/``start_tick``: rejoin a running
    swarm at position ``start`` as of tick ``start_tick`` (a restarted robot; realtime).
    ``start_vel``: the velocity of that state (lockstep continues bit for bit with it).
    ``clock_grace_s``: how long a clock that vanished without a stop message is waited for.
    ``rejoin``: with no ``start``, resume from the newest state of this robot that the swarm
    holds (``last_state_in_swarm``), if the swarm is past tick 0. ``ros2``: a
    net/ros2_live.Ros2Settings -- also be the ROS 2 node robot<i> (docs/ros2.md)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if not 0 <= robot_id < scn.n:
        raise ValueError(f"robot id {robot_id} is outside 0..{scn.n - 1} for scenario {scn.name!r}")
    via = via or {}
    strangers = sorted(set(via) - set(scn.graph[robot_id]))
    if strangers:
        raise ValueError(f"--via {strangers[0]}: robot {strangers[0]} is not a neighbour of robot {robot_id}")
    if not 0 <= start_tick < scn.ticks:
        raise ValueError(f"--start-tick {start_tick} is outside 0..{scn.ticks - 1}")
    if start is not None and (why := start_problem(scn, start)) is not None:
        raise ValueError(f"--start: {why}")
    swarm = m.check_swarm(swarm or scn.name)
    log = logging.getLogger(f"fincoop.robot.{robot_id}")
    if plant not in PLANTS:
        raise ValueError(f"--plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    ctrl = None
    if plant == "world":
        hold, lead = scn.command_hold(mode), scn.command_lead(mode)
        ctrl = Controller.from_scenario(scn, robot_id, hold_ticks=hold, lead_ticks=lead)
        agent = ctrl.agent
    else:
        agent = Agent.from_scenario(scn, robot_id)
    if start is not None:  # rejoin: the same robot, from where it was
        # start_vel: the step's v_prev, the velocity applied up to the start tick
        agent.resume(start, start_tick, start_vel or (0.0, 0.0))
    # One throw-away step first: the first call of every code path is slow, and it must
    # not be paid on the clock's first realtime tick.
    copy.deepcopy(agent).act(tick_of(scn, 0), {})
    use_lean_runtime(conf)  # one Zenoh thread, not six: before the first session (session.py)
    with (
        role_session(conf, connect_timeout_s) as (session, q, sig),
        contextlib.ExitStack() as extra,
    ):
        via_sessions = {j: extra.enter_context(open_session(c, connect_timeout_s)) for j, c in via.items()}
        if start is None and rejoin:

            def usable(s: m.StateMsg) -> str | None:
                if not 0 <= s.k < scn.ticks:
                    return f"tick {s.k} is outside 0..{scn.ticks - 1}"
                return start_problem(scn, s.pos)

            last = last_state_in_swarm(session, swarm, robot_id, REJOIN_QUERY_S, log, usable)
            if last is not None and last.k > 0:
                # lockstep: the step's v_prev too, so the run goes on bit for bit (as --start-vel)
                agent.resume(last.pos, last.k, last.vel if mode == "lockstep" else (0.0, 0.0))
                log.info("rejoined the running swarm at tick %d from %s (its newest state)", last.k, last.pos)
        loop = _RobotLoop(
            session, agent, swarm, mode, q, log, scn.dt, via_sessions, clock_grace_s, scn.ticks, ctrl, scn.n
        )
        loop.bounds = m.StateBounds.for_scenario(scn)
        loop.reach = m.Reach.for_scenario(scn, realtime=mode == "realtime")
        loop.pose_reach = m.Reach.for_scenario(scn, pose=True)
        if ros2 is not None:
            from fincoop_net.net.ros2_live import RobotTopics

            loop.ros = RobotTopics(session, scn, robot_id, ros2)
        try:
            # Everything built so far lives for the whole run: out of the collector's sight,
            # so a full collection scans only what the ticks allocate, not the scenario,
            # the law's tables and the session (a tick allocates a few hundred objects)
            gc.freeze()
            return loop.run(sig, start_timeout_s, max(stall_s, clock_grace_s))
        finally:
            loop.close()


def start_problem(scn, x: tuple[float, float]) -> str | None:
    """Why a robot of ``scn`` cannot start at ``x`` (scenario.position_problems), or None."""
    problems = position_problems(scn.radius, x, scn.workspace, scn.obstacles)
    return problems[0] if problems else None


def main(opts: RobotOptions) -> RoleResult:
    """``fincoop robot``: load the scenario, build the Zenoh config, run robot ``opts.robot_id``.
    ``via``: ``J=ENDPOINT`` items; ``start``: ``"X,Y"``."""

    def body() -> RoleResult:
        scn = load_role_scenario(opts)
        conf = role_config(opts.connect, opts.listen, opts.config)
        via_confs = {j: role_config((ep,), (), opts.config) for j, ep in _parse_via(opts.via).items()}
        grace = opts.clock_grace
        if not (grace >= 0 and math.isfinite(grace)):
            raise ValueError(f"--clock-grace must be a number of seconds >= 0, got {grace!r}")
        return run_robot(
            scn,
            opts.robot_id,
            conf,
            mode=opts.mode,
            swarm=opts.swarm,
            start_timeout_s=opts.start_timeout,
            via=via_confs,
            start=None if opts.start is None else _parse_point(opts.start),
            start_tick=opts.start_tick,
            clock_grace_s=grace,
            start_vel=None if opts.start_vel is None else _parse_point(opts.start_vel, "--start-vel"),
            rejoin=opts.rejoin,
            plant=opts.plant,
            ros2=Ros2Settings.from_options(opts),
        )

    return role_entry(f"robot {opts.robot_id}", body)


def _parse_via(items: tuple[str, ...]) -> dict[int, str]:
    """``("1=tcp/127.0.0.1:7448", ...)`` -> {1: "tcp/127.0.0.1:7448"} (ValueError, one line)."""
    out: dict[int, str] = {}
    for item in items:
        j, eq, ep = item.partition("=")
        if not eq or not j.strip().isdigit() or not ep.strip():
            raise ValueError(f"--via {item!r}: want NEIGHBOUR=ENDPOINT, e.g. 1=tcp/127.0.0.1:7448")
        out[int(j)] = ep.strip()
    return out


def _parse_point(text: str, what: str = "--start") -> tuple[float, float]:
    """``"-0.4,-2.4"`` -> (-0.4, -2.4): two finite numbers (ValueError, one line)."""
    parts = text.split(",")
    try:
        x, y = (float(v) for v in parts)
    except ValueError:
        raise ValueError(f"{what} {text!r}: want X,Y (two numbers)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{what} {text!r}: coordinates must be finite")
    return (x, y)


class _RobotLoop(RobotInbox, RobotStep):
    """One robot's loop: its subscriptions and publishers, what it sends, and its run until
    the clock's stop; what it hears is RobotInbox's (net/robot_inbox.py), how it steps on a
    tick RobotStep's (net/robot_step.py)."""

    role = "robot"

    def __init__(
        self,
        session: zenoh.Session,
        agent: Agent,
        swarm: str,
        mode: str,
        q,
        log,
        dt: float,
        via: dict[int, zenoh.Session] | None = None,
        clock_grace_s: float = CLOCK_GONE_GRACE_S,
        ticks: int | None = None,
        ctrl: Controller | None = None,
        n: int | None = None,
    ) -> None:
        self.session, self.agent, self.swarm, self.mode = session, agent, swarm, mode
        self.ctrl, self.n = ctrl, n
        self.bounds: m.StateBounds | None = None  # where a neighbour's state can be (run_robot sets it)
        self.reach: m.Reach | None = None  # how far it can move in a tick (None: no speed limit)
        self.pose_reach: m.Reach | None = None  # the same for this robot's body, from the world
        self.ros = None  # net/ros2_live.RobotTopics with --ros2
        self.poses: dict[int, m.PoseMsg] = {}  # the plant's poses of this robot, by tick
        self.pose_key = m.pose_key(swarm, agent.id)
        self.ticks_total = ticks  # K: the run is over once the robot has acted on tick K-1
        self.clock_grace_s = clock_grace_s
        self.sent: deque[tuple[int, bytes]] = deque(maxlen=2)  # last two states as sent (re-sends)
        self.last_put = time.monotonic()
        self.q, self.log = q, log
        self._dt = dt  # replaced by the tick's own dt (the same float) once ticks arrive
        self.last_clock = 0.0
        self.c = _Counters()
        # a forged far-future tick or state is refused before it counts (TickOrder)
        # with a command lead the neighbours' states are that many ticks ahead of the clock's
        lead = ctrl.lead if ctrl is not None else 0
        self.order = m.TickOrder(
            ticks, front=agent.k, slack=_slack(mode) + lead, dt=dt if mode == "realtime" else None
        )
        self.nbr_ids = agent.neighbours
        # neighbour states by tick: lockstep needs exactly tick k, realtime the newest <= k
        self.buf: dict[int, dict[int, m.StateMsg]] = {j: {} for j in self.nbr_ids}
        self.ticks: dict[int, m.TickMsg] = {}
        self.rt_ticks: list[m.TickMsg] = []  # realtime: ticks not acted on yet, in order
        self._follow_clock(ticks, dt)
        self.clock_gone = False  # its token went after the start (the grace runs from last_clock)
        self.started = False  # tick 0 seen
        self.cpu_at_start: float | None = None
        self.vel = (0.0, 0.0)
        self.x = (float(agent.x[0]), float(agent.x[1]))  # x(t_k) as published (tuples: no arrays per tick)
        self.pid = os.getpid()
        self.host = socket.gethostname()
        # BLOCK in both modes: a full queue delays a state rather than losing it for the log.
        # Not express: the router may then batch the states bound for one link (the monitor
        # hears all N at once); Zenoh batches only under back-pressure, so an idle link sends
        # at once (docs/runtime.md, "Performance": -30 % monitor and router CPU at N = 50).
        cc = zenoh.CongestionControl.BLOCK
        key = m.state_key(swarm, agent.id)
        self.pub = session.declare_publisher(key, express=False, congestion_control=cc)

        # How samples reach this loop (docs/runtime.md, "Performance"). A plain Python callable
        # gets a Python thread of its own per subscriber: one more thread wake-up and GIL
        # hand-off per sample. Instead the clock's ticks are queued as they are (the Sample) by
        # the queue's own C ``put``, run on Zenoh's receiving thread (indirect=False): no Python
        # code there; _drain decodes. In realtime the neighbours' states go into ring channels
        # that the loop drains when it wakes anyway (a tick, a timeout): a robot acts only on
        # ticks, so a state need not wake it. Lockstep waits for states: they are queued too.
        self.clock_key = m.clock_key(swarm)

        def queued() -> zenoh.handlers.Callback:
            return zenoh.handlers.Callback(q.put, indirect=False)

        # A realtime controller acts on its pose, and the plant publishes pose k only once it
        # has tick k, so tick k is in before pose k (one router, and its link to this robot,
        # in order): the ticks wait in a ring drained when the pose wakes the loop -- one
        # wake-up of this thread a tick instead of two (each costs more than the decoding).
        self.clock_ring: zenoh.Subscriber | None = None
        self.quiet = mode == "realtime" and ctrl is not None  # hears the ticks only when it must
        self.last_pose = time.monotonic()
        self.listen_until = 0.0
        self.pose_gap_s = max(POSE_GAP_S, 4 * dt)
        self.end_k = (ticks if ticks is not None else 2**62) - max(3, math.ceil(END_LISTEN_S / dt))
        self.subs = []
        if self.quiet:
            self._listen(True)
        else:
            self.subs.append(session.declare_subscriber(self.clock_key, queued()))
        if ctrl is not None:  # the plant's pose of this robot, and where its command goes
            self.subs.append(session.declare_subscriber(self.pose_key, queued()))
            ck = m.cmd_key(swarm, agent.id)
            # Not express, as the state: the command and the state put just after it leave in
            # one batch, and the router can batch the commands bound for the world
            self.cmd_pub = session.declare_publisher(ck, express=False, congestion_control=cc)
        # a neighbour with its own (shaped) link is heard there only: no duplicates
        via = via or {}
        # (sender, its counter's name, key, subscriber) drained by _drain: the ring says who sent
        self.rings: list[tuple[int, str, str, zenoh.Subscriber]] = []
        for j in self.nbr_ids:
            key, s = m.state_key(swarm, j), via.get(j, session)
            if mode == "realtime":
                self.rings.append(
                    (j, str(j), key, s.declare_subscriber(key, zenoh.handlers.RingChannel(NBR_RING)))
                )
            else:
                self.subs.append(s.declare_subscriber(key, queued()))
        self.subs += [r[3] for r in self.rings]
        self.subs.append(
            session.liveliness().declare_subscriber(
                m.alive_key(swarm, "clock", "*"),
                zenoh.handlers.Callback(
                    lambda s: q.put((_ALIVE, str(s.key_expr), s.kind == zenoh.SampleKind.PUT)), indirect=False
                ),
                history=True,
            )
        )
        # Declared after the subscriptions: a robot that is alive is listening.
        self.token = session.liveliness().declare_token(m.alive_key(swarm, "robot", agent.id))

    # ------------------------------------------------------------ publishing

    def _publish_state(self) -> None:
        a = self.agent
        k = a.k
        t = 0.0 if k == 0 else k * self._dt
        if k:  # every tick's: floats and ints already, the same bytes as encode_state's
            payload = m.state_payload(self.swarm, a.id, k, t, self.x, self.vel, a.z_tuple)
        else:
            posed = self.ctrl is None or 0 in self.poses  # a controller needs its pose 0 too
            ready = all(0 in self.buf[j] for j in self.nbr_ids) and posed
            msg = m.StateMsg(self.swarm, a.id, k, t, self.x, self.vel, a.z_tuple, ready, self.pid, self.host)
            payload = m.encode_state(msg)
        if self.sent and self.sent[-1][0] == k:
            self.sent[-1] = (k, payload)
        else:
            self.sent.append((k, payload))
        self.pub.put(payload)
        self.last_put = time.monotonic()
        self.c.published += 1

    def _publish_stats(self) -> None:
        c = self.c
        stats = m.StatsMsg(
            self.swarm,
            self.agent.id,
            self.pid,
            c.published + 1,
            c.received,
            c.rejected - self.order.withdrawn,  # a corroborated catch-up was no junk (TickOrder)
            c.skipped,
            c.per_sender,
            _cpu_s() - self.cpu_at_start if self.cpu_at_start is not None else None,
        )
        try:
            self.pub.put(m.encode_stats(stats))
        except Exception as e:  # noqa: BLE001 -- the session may already be closing
            self.log.warning("could not publish final stats: %s", e)
        time.sleep(0.05)  # let the stats leave before the token goes (the monitor waits for them)

    # ------------------------------------------------------------ main loop

    def run(self, sig: StopSignals, start_timeout_s: float | None, stall_s: float) -> RoleResult:
        try:
            return self._run(sig, start_timeout_s, stall_s)
        except NonFiniteState as e:  # nothing non-finite is ever published: the run stops here
            return RoleResult(1, f"run stopped: {e}")

    def _run(self, sig: StopSignals, start_timeout_s: float | None, stall_s: float) -> RoleResult:
        # Not Follower.follow (net/follower.py), on purpose -- it would change the robot's timing:
        # each wait here is as long as the robot's schedule allows (state 0's re-sends, the clock
        # ring's poll, the pose gap), the Samples are taken straight from the queue and the step
        # follows them in the same wake, the clock's grace runs from its newest message (a backlog
        # of late ticks is a live clock), and the start and stall timeouts end the run.
        # The clock messages themselves go through Follower's _clock_msg and StopGuard.
        a = self.agent
        t_start = time.monotonic()
        self.last_clock = t_start
        next_republish = t_start
        every = REPUBLISH_S
        self.log.info("robot %d up: neighbours %s, mode %s", a.id, list(self.nbr_ids), self.mode)
        while True:
            now = time.monotonic()
            if not self.started and now >= next_republish:
                self._publish_state()
                next_republish = now + every
                every = min(REPUBLISH_MAX_S, 2 * every)
            timeout = max(0.0, next_republish - now) if not self.started else 0.5
            if self.clock_ring is not None:
                timeout = min(timeout, RING_POLL_S)
            if self.quiet:
                timeout = min(timeout, self.pose_gap_s)  # notice when the poses stop
            try:
                first = self.q.get(timeout=timeout)
            except queue.Empty:
                first = None
            if self._drain(first):
                self._advance()
            if self.quiet:
                self._keep_listening()
            if self.mode == "lockstep" and self.started and time.monotonic() - self.last_put > RESEND_S:
                self._resend()
            if sig.signum is not None:
                return RoleResult(128 + sig.signum, f"robot {a.id}: stopped by signal {sig.signum}")
            self.stop = self.stop_guard.due(self.clock_gone)
            if self.stop is not None:
                return self._stop_result()
            if self.clock_gone:
                # The token's DELETE can overtake the stop message, and a restarted clock
                # (or a healed link) brings the token back: give either a moment.
                # Ticks still arriving are the clock's backlog (an overloaded machine delivers
                # them seconds late): the grace runs from the newest message of the clock.
                deadline = time.monotonic() + self.clock_grace_s
                while self.stop is None and self.clock_gone and (left := deadline - time.monotonic()) > 0:
                    try:
                        first = self.q.get(timeout=min(left, RING_POLL_S))
                    except queue.Empty:
                        first = None  # still drained: the clock's ring (a stop, a restarted clock)
                    if self._drain(first):
                        self._advance()
                    if self.quiet:
                        self._keep_listening()
                    deadline = max(deadline, self.last_clock + self.clock_grace_s)
                    self.stop = self.stop_guard.due(self.clock_gone)
                    if sig.signum is not None:
                        break
                if self.stop is not None:
                    return self._stop_result()
                if self.clock_gone and sig.signum is None:
                    if self.ticks_total is not None and a.k >= self.ticks_total:
                        # every tick done: the run ended, only its stop message was lost
                        self.log.warning("the clock left after the last tick without a stop message")
                        return RoleResult(0, f"robot {a.id}: done (the clock left after the last tick)")
                    return RoleResult(1, f"robot {a.id}: the clock left before the end of the run")
                continue
            now = time.monotonic()
            if not self.started and start_timeout_s is not None and now - t_start > start_timeout_s:
                return RoleResult(1, f"robot {a.id}: no tick from the clock within {start_timeout_s:g} s")
            if self.started and now - self.last_clock > stall_s:
                return RoleResult(1, f"robot {a.id}: no message from the clock for {stall_s:g} s")

    def _resend(self) -> None:
        """Lockstep, blocked: the newest state again, after the one before it when a
        neighbour's newest state is of that tick (it may have lost ours with its session)."""
        k = self.agent.k
        lag = any(self.order.newest.get(j) == k - 1 for j in self.nbr_ids)
        for kk, payload in self.sent:
            if kk == k or (lag and kk == k - 1):
                self.pub.put(payload)
        self.last_put = time.monotonic()

    def _stop_result(self) -> RoleResult:
        self.log.info("stop at tick %d: %s", self.stop.k, self.stop.reason)
        return RoleResult(0, f"robot {self.agent.id}: stopped by the clock ({self.stop.reason})")

    def close(self) -> None:
        self._publish_stats()
        for s in self.subs:
            s.undeclare()
        self._listen(False)
        self.token.undeclare()
        self.pub.undeclare()
        if self.ctrl is not None:
            self.cmd_pub.undeclare()
        if self.ros is not None:
            self.ros.close()
