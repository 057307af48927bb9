"""The world process: the plant that owns the robots' bodies (docs/plant.md).

Every tick it publishes each robot's pose and the robots it senses (``pose`` key), takes each
robot's command (``cmd`` key; net/world_intake.py) and moves the bodies over the tick with
their kinematics (fincoop_net/plant.py, the code ``fincoop simulate`` runs in-process). When
it publishes, and which command a body moves with in lockstep, realtime and with a command
lead: docs/plant.md, "What a plant must do each tick". It stops with the clock's stop, or
when the clock has been gone for ``clock_grace_s``; its counters go out on its stats key.
"""

from __future__ import annotations

import logging
import os
import queue
import time

import numpy as np
import zenoh

from fincoop_net.engine import make_plant
from fincoop_net.net import MODES, RoleResult, drain, role_main
from fincoop_net.net import messages as m
from fincoop_net.net.options import WorldOptions
from fincoop_net.net.plant_role import CMD, MONITOR, RESEND_S, PlantRole, percentiles
from fincoop_net.net.role import role_session
from fincoop_net.net.world_intake import WorldIntake
from fincoop_net.plant import sensed_by
from fincoop_net.summary import Judge

CLOCK_GONE_GRACE_S: float = WorldOptions.clock_grace  # the --clock-grace default
FINAL_CMDS_S = 0.5  # how long the last commands are waited for after the stop
# Realtime: the share of a tick each robot has from its pose going out to its command coming
# in, however soon the next tick follows (a tick the world took in late, then one on time):
# the world waits for the commands until then rather than stop robots that answered in time.
COMMAND_GRACE_OF_DT = 0.75


def run_world(
    scn,
    conf: zenoh.Config,
    *,
    mode: str = "lockstep",
    swarm: str | None = None,
    connect_timeout_s: float = 10.0,
    clock_grace_s: float = CLOCK_GONE_GRACE_S,
) -> RoleResult:
    """Run the plant of ``scn`` until the clock's stop (or a signal)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    swarm = m.check_swarm(swarm or scn.name)
    log = logging.getLogger("fincoop.world")
    with role_session(conf, connect_timeout_s) as (session, q, sig):
        w = _World(session, scn, swarm, mode, q, log)
        try:
            return w.run(sig, clock_grace_s)
        finally:
            w.close()


def main(opts: WorldOptions) -> RoleResult:
    """``fincoop world``: load the scenario, build the Zenoh config, run the plant."""
    if opts.ros2_plant:  # ROS 2 robots are the plant: this process bridges to them
        from fincoop_net.net.ros2_plant import main as ros2_plant_main

        return ros2_plant_main(opts)

    def run(scn, conf: zenoh.Config) -> RoleResult:
        return run_world(scn, conf, mode=opts.mode, swarm=opts.swarm, clock_grace_s=opts.clock_grace)

    return role_main("world", opts, run)


class _World(WorldIntake, PlantRole):
    """The world's loop: the bodies, what it publishes, and its run until the clock's stop;
    the commands it takes in are WorldIntake's (net/world_intake.py)."""

    role = "world"

    def __init__(self, session, scn, swarm: str, mode: str, q, log) -> None:
        self.session, self.scn, self.swarm, self.mode, self.q, self.log = session, scn, swarm, mode, q, log
        self.n, self.K, self.dt = scn.n, scn.ticks, scn.dt
        self.plant = make_plant(scn)
        # ground truth (docs/plant.md): what the plant's guard clamped and refused, and the
        # judge of the bodies' contacts, clearance and speed at every tick
        self.counts = self.plant.guard.counts
        self.judge = Judge(scn)
        self.judge_every = max(1, round(1.0 / self.dt))  # ticks between two judge messages
        self.conflicted: dict[int, set[int]] = {i: set() for i in range(self.n)}  # robot -> ticks
        self.disk = scn.body == "disk"
        self.delay = scn.sensing_delay_ticks
        self.max_age = scn.max_command_age_ticks
        self.lead = scn.command_lead(mode)
        self.body = scn.body_model
        self.ahead: dict[int, dict[int, m.CmdMsg]] = {i: {} for i in range(self.n)}  # lead: by tick
        self.mispredicted = 0
        self.k = 0  # tick of the current poses
        self.past: list[np.ndarray] = []  # poses of the last ``delay`` ticks (stale sensing)
        self.cmds: dict[int, m.CmdMsg] = {}  # robot -> newest command received
        self.applied: dict[int, m.CmdMsg] = {}  # robot -> command applied last
        self.published = self.received = self.rejected = 0
        self.held = self.stopped = 0
        self.order = m.TickOrder(self.K, slack=2 if mode == "lockstep" else 10, dt=None)
        self._follow_clock(self.K, self.dt)
        self.last_put = 0.0
        self.pose_at = 0.0  # realtime: when the poses of tick k went out (monotonic)
        self.prestart_every = RESEND_S  # the pose-0 re-send interval before the first command
        self.engine_collisions = 0
        self.ticked = False  # realtime: the clock's first tick has come
        # realtime: tick k heard -> every command of tick k in (the extra hop's cost)
        self.tick_at: dict[int, float] = {}
        self.all_in_ms: list[float] = []
        cc = zenoh.CongestionControl.BLOCK
        # Not express: a tick's N poses leave in a few batches, not N writes the router reads
        # one by one; an idle link still sends at once (docs/runtime.md, "Performance",
        # "Poses and commands not express").
        self.pubs = [
            session.declare_publisher(m.pose_key(swarm, i), express=False, congestion_control=cc)
            for i in range(self.n)
        ]
        # Recorders take every robot's pose and applied command of a tick from one message
        # (docs/plant.md): N messages a tick fewer for the router to forward and for them to take.
        self.frame_pub = session.declare_publisher(m.frame_key(swarm), express=True, congestion_control=cc)
        self.applied_cmds: np.ndarray | None = None  # the commands the bodies moved with last
        self.cmd_ids = {m.cmd_key(swarm, i): i for i in range(self.n)}  # the known keys, at once
        self.cmds_in: dict[int, int] = {}  # tick -> robots whose newest command is of that tick
        # Realtime: the commands wait in a queue of their own, taken in when the loop wakes
        # (a tick, a timeout) -- N wake-ups of this thread a tick fewer; each keeps the time it
        # came (the "every command in" figure). Lockstep waits for commands: they wake the loop.
        self.cq: queue.SimpleQueue = queue.SimpleQueue() if mode == "realtime" else q
        cq = self.cq
        # Plain callables, not the queue's C ``put`` on Zenoh's receiving thread: that thread
        # would wait for the GIL while this loop publishes N poses, and under congestion
        # control BLOCK stall the router's forwarding to everyone (docs/runtime.md).
        self.subs = [
            session.declare_subscriber(
                m.cmds_pattern(swarm),
                lambda s: cq.put((CMD, str(s.key_expr), s.payload.to_bytes(), time.monotonic())),
            ),
            *self._hear_clock(session),
            # A monitor that comes up records the poses of the current tick: it may have
            # subscribed after the last re-send of pose 0 (or be a restarted one)
            session.liveliness().declare_subscriber(
                m.alive_key(swarm, "monitor", "*"),
                lambda s: q.put((MONITOR,)) if s.kind == zenoh.SampleKind.PUT else None,
                history=True,
            ),
        ]
        self.token = session.liveliness().declare_token(m.alive_key(swarm, "world", 0))

    # ------------------------------------------------------------ publishing

    def _publish(self, only: set[int] | None = None) -> None:
        """Pose of tick k of every robot (or of ``only``), with the robots it senses."""
        poses = self.plant.poses()
        seen = self.past[0] if self.past else poses
        ks = self.k - (len(self.past) - 1) if self.past else self.k
        near = sensed_by(seen, self.scn.sensing_range) if self.disk else [[] for _ in range(self.n)]
        t = self.k * self.dt
        # plain floats (the same float64 values): indexing the arrays would make N x sensed
        # numpy scalars a tick
        pl = poses.tolist()
        sl = pl if seen is poses else seen.tolist()
        if self.n <= 0xFFFF:  # every robot's bytes as sensed, packed once: each pose joins its own
            group = m.pose_group
            groups = [group(j, s[0], s[1], s[2]) for j, s in enumerate(sl)]
        for i in range(self.n):
            if only is not None and i not in only:
                continue
            seen_i = near[i][: m.MAX_SENSED]
            payload = None
            if self.n <= 0xFFFF:
                joined = b"".join([groups[j] for j in seen_i])
                payload = m.pose_template(self.swarm, i, self.k, t, pl[i], ks, joined, len(seen_i))
            if payload is None:
                flat: list = []
                for j in seen_i:  # ints and floats already (tolist)
                    flat.append(j)
                    flat += sl[j]
                payload = m.pose_payload(self.swarm, i, self.k, t, pl[i], ks, flat)
            self.pubs[i].put(payload)
            self.published += 1
        if only is None:
            applied = None if self.applied_cmds is None else self.applied_cmds.tolist()
            for part in m.encode_frames(self.swarm, self.k, t, pl, applied):
                self.frame_pub.put(part)
                self.published += 1
        self.last_put = time.monotonic()
        if only is None:
            self.pose_at = self.last_put

    def _remember(self) -> None:
        """The poses of the current tick enter the sensing history."""
        self.past.append(self.plant.poses())
        if len(self.past) > self.delay + 1:
            self.past.pop(0)

    def _apply(self, cmds: np.ndarray) -> None:
        self.plant.apply(cmds, self.dt)
        self.applied_cmds = self.plant.applied  # over [t_k, t_k+1], as the guard let it: in frame k+1
        flags = self.plant.collisions()
        if flags is not None:
            self.engine_collisions += int(np.count_nonzero(flags))
        self.k += 1
        self._remember()
        self.judge.add(self.k, self.past[-1], self.applied_cmds)
        if self.k % self.judge_every == 0:
            self._publish_judge(final=False)

    # ------------------------------------------------------------ receiving

    def _on_clock_tick(self, msg: m.TickMsg) -> None:
        if self.mode == "realtime":  # lockstep moves on the commands, not on the ticks
            self._on_tick(msg.k)

    def _handle_woken(self, item: tuple) -> None:
        self._take_cmds()  # first: what came before the item (a tick applies them)
        self._handle(item)

    def _on_tick(self, k: int) -> None:
        """Realtime: the clock's tick k -- move the bodies up to t_k, publish pose k."""
        self.ticked = True
        if k < self.k:
            return
        while self.k < k:
            if self.k == k - 1:  # the poses of self.k went out: their commands may be on the way
                self._await_cmds()
            self._apply(self._realtime_cmds(self.k))
        self._publish()
        self.tick_at = {kk: t for kk, t in self.tick_at.items() if kk > k - 100}  # bounded
        self.tick_at[k] = time.monotonic()

    def _await_cmds(self) -> None:
        """Realtime, before the commands of tick k are applied: wait for those still missing
        until COMMAND_GRACE_OF_DT dt after pose k went out. A tick taken in late (the host
        stalled this process) is followed by the next one on time; without the wait the world
        would stop every robot for its own lateness. Bounded: a world on time does not wait
        (the next tick comes a whole dt after its pose), and after a stall the poses catch up
        on the clock by a quarter tick a tick. With a command lead a command is for a later
        tick than the pose it was planned from, so there is nothing to wait for."""
        if self.lead or self.cq is self.q or not self.cmds:
            return
        kk = self.k
        deadline = self.pose_at + COMMAND_GRACE_OF_DT * self.dt
        while sum(c for kj, c in self.cmds_in.items() if kj >= kk) < self.n:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return
            try:
                item = self.cq.get(timeout=left)
            except queue.Empty:
                return
            self._handle(item)

    # ------------------------------------------------------------ main loop

    def run(self, sig, clock_grace_s: float) -> RoleResult:
        self._remember()
        self.judge.add(0, self.past[-1])
        self._publish()  # pose 0: a robot is ready (and the clock starts) once it has it
        reason = self.follow(sig, RESEND_S / 2, clock_grace_s, self._handle_woken)
        self.log.info(
            "world: %s at tick %d; %d held, %d stopped commands, %d rejected",
            reason, self.k, self.held, self.stopped, self.rejected,
        )  # fmt: skip
        self._publish_stats(reason)
        code = 0 if reason in ("done", "") or self.stop is not None else 1
        return RoleResult(code, reason)

    def _woken(self) -> None:
        self._take_cmds()

    def _idle(self) -> None:
        if self.mode == "lockstep":
            self._lockstep()
        elif not self.ticked:
            self._prestart_publish()  # until the first tick: robots that joined late need pose 0

    def _stopped(self) -> None:
        """The clock stopped at tick K: the last commands (of tick K-1) may still be in flight
        -- the router keeps each sender's messages in order, not one sender's against another's,
        so on a loaded host a command can come after the clock's stop. Wait for them a little,
        then move the bodies to t_K and publish pose K, the run's last record (lockstep: only
        with every command of tick K-1, as every lockstep tick)."""
        last = min(self.stop.k, self.K)
        if self.k >= last:
            return
        deadline = time.monotonic() + FINAL_CMDS_S
        while time.monotonic() < deadline:
            if all((c := self.cmds.get(i)) is not None and c.k >= last - 1 for i in range(self.n)):
                break
            drain(self.q, self._handle_woken, 0.01)
            self._take_cmds()
        if self.mode == "lockstep":
            self._lockstep()
            return
        self.ticked = True
        while self.k < last:
            self._apply(self._realtime_cmds(self.k))
        self._publish()

    def _lockstep(self) -> None:
        if self.k >= self.K:
            return
        waiting = {i for i in range(self.n) if (c := self.cmds.get(i)) is None or c.k != self.k}
        if not waiting:
            cmds = np.array([self._sent(i, self.cmds[i]) for i in range(self.n)], dtype=float)
            self._apply(cmds)
            self._publish()
        elif self.k == 0 and not self.cmds:  # before the start
            self._prestart_publish()
        elif time.monotonic() - self.last_put > RESEND_S:
            self._publish(waiting)

    def _publish_stats(self, reason: str) -> None:
        stats = {
            "v": m.SCHEMA_VERSION,
            "type": "world",
            "swarm": self.swarm,
            "k": self.k,
            "pid": os.getpid(),
            "published": self.published,
            "received": self.received,
            "rejected": self.rejected - self.order.withdrawn,  # corroborated catch-ups: no junk
            "held": self.held,
            "stopped": self.stopped,
            "mispredicted": self.mispredicted,
            "engine": self.scn.world_engine,
            "engine_collisions": self.engine_collisions,
            "all_commands_ms": percentiles(self.all_in_ms),
            "reason": reason[:200],
        }
        self._publish_judge(final=True)  # before the counters: the monitor waits for those
        self._put_stats(stats)

    def close(self) -> None:
        self.plant.close()
        for s in self.subs:
            s.undeclare()
        for p in self.pubs:
            p.undeclare()
        self.frame_pub.undeclare()
        self.token.undeclare()
