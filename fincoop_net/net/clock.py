"""The clock process: owns the target trajectory and paces the swarm (docs/runtime.md,
"Protocol" and "Modes").

It starts once every robot has published a *ready* state 0 and, unless told otherwise, the
monitor's liveliness token is up. Then ``lockstep`` publishes tick k+1 as soon as every
state k+1 is in, ``realtime`` tick k at ``t0 + k dt`` on absolute deadlines (no drift). Ticks
come from ``tick_of(scn, k)``, the simulator's own function; the stop message carries the
clock's counters and the reason. Recovery (docs/faults.md): a restarted clock
(``resume_tick``, ``t0_wall``) resumes at the current tick; a blocked lockstep clock
re-publishes its newest tick every ``RESEND_S``; with ``rejoin_wait_s`` it waits for a robot
whose token went instead of stopping the run.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time

import zenoh

from fincoop_net.core.agent import tick_of
from fincoop_net.net import MODES, RoleResult, role_main
from fincoop_net.net import messages as m
from fincoop_net.net.clock_inbox import _ALIVE, _STATE, ClockInbox
from fincoop_net.net.options import ClockOptions
from fincoop_net.net.role import role_session
from fincoop_net.net.ros2_live import Ros2Settings
from fincoop_net.net.session import StopSignals

PROBE_BYTES = 8  # the monitor's probe payload: its perf_counter() as a float64
STOP_LINGER_S = 0.1  # keep the token up a little after the stop, so the stop usually arrives first
# ... and until every robot's token has gone (each heard the stop and left), up to STOP_WAIT_S,
# with the stop published again every STOP_RESEND_S. On an overloaded machine (100 robots at
# 50-100 Hz on 2 cores) the clock's messages reach the robots seconds late (measured: the stop
# arrived 6.7 s after it was sent), and a stop sent just before the session closed was lost
# with it: every robot ended with "the clock left before the end of the run".
# A realtime controller hears the clock key again only once its poses have stopped for
# robot.POSE_GAP_S (the plant obeys the stop first): a copy soon after that reaches it
# before the launcher, 1 s after the clock's SIGTERM, signals everyone.
STOP_WAIT_S = 10.0
STOP_RESEND_S = 0.25
# Stopped by a signal mid-run, the clock stays up to this long for the robots to leave: a robot
# the host starved for a second after the stop still has its poses' gap and a copy to come.
# Signalled by the launcher, the rest get their SIGTERM 1 s later anyway (and leave); signalled
# alone, nobody else ends them: with 1 s, a robot SIGSTOPped for 1.5 s at the clock's SIGTERM
# missed every copy and was ended by the launcher's SIGTERM (exit -15) instead of exiting 0.
SIGNAL_STOP_WAIT_S = 3.0
RESEND_S = 0.25  # lockstep: re-publish the newest tick after this long without progress
# Realtime: a clock still this far behind its deadlines after the run's last one stops
# (docs/runtime.md, "Supervision": every overload stops in bounded time).
OVERRUN_S = 3.0


def run_clock(
    scn,
    conf: zenoh.Config,
    *,
    mode: str = "lockstep",
    swarm: str | None = None,
    wait_monitor: bool = True,
    connect_timeout_s: float = 10.0,
    start_timeout_s: float | None = None,
    stall_s: float = 10.0,
    resume_tick: int | None = None,
    t0_wall: float | None = None,
    rejoin_wait_s: float = 0.0,
    ros2=None,
) -> RoleResult:
    """Pace ``scn.ticks`` ticks for ``scn.n`` robots; return how it ended.

    ``resume_tick``/``t0_wall``: take over from a clock that died after publishing tick
    ``resume_tick`` of a run whose tick 0 was published at wall time ``t0_wall``.
    ``rejoin_wait_s``: lockstep waits that long for a robot that left to come back.
    ``ros2``: a net/ros2_live.Ros2Settings -- also be the ROS 2 node clock (docs/ros2.md)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if resume_tick is not None and not 0 <= resume_tick < scn.ticks:
        raise ValueError(f"--resume-tick {resume_tick} is outside 0..{scn.ticks - 1}")
    if not (rejoin_wait_s >= 0 and math.isfinite(rejoin_wait_s)):
        raise ValueError(f"--rejoin-wait must be a number of seconds >= 0, got {rejoin_wait_s!r}")
    swarm = m.check_swarm(swarm or scn.name)
    log = logging.getLogger("fincoop.clock")
    with role_session(conf, connect_timeout_s) as (session, q, sig):
        c = _Clock(session, scn, swarm, mode, q, log, wait_monitor)
        c.rejoin_wait_s = rejoin_wait_s
        if ros2 is not None:
            from fincoop_net.net.ros2_live import ClockTopics

            c.ros = ClockTopics(session, scn, ros2)
        try:
            return c.run(sig, start_timeout_s, max(stall_s, rejoin_wait_s), resume_tick, t0_wall)
        finally:
            c.close()


def main(opts: ClockOptions) -> RoleResult:
    """``fincoop clock``: load the scenario, build the Zenoh config, pace the run."""
    o = opts
    return role_main(
        "clock", o, lambda scn, conf: run_clock(
            scn, conf, mode=o.mode, swarm=o.swarm, wait_monitor=o.wait_monitor,
            start_timeout_s=o.start_timeout, resume_tick=o.resume_tick, t0_wall=o.t0_wall,
            rejoin_wait_s=o.rejoin_wait, ros2=Ros2Settings.from_options(o),
        ),
    )  # fmt: skip


class _Clock(ClockInbox):
    """The clock: when it starts, how it paces the ticks in each mode, how it stops; what it
    hears is ClockInbox's (net/clock_inbox.py)."""

    def __init__(self, session, scn, swarm: str, mode: str, q, log, wait_monitor: bool) -> None:
        self.scn, self.swarm, self.mode, self.q, self.log = scn, swarm, mode, q, log
        self.session = session
        self.wait_monitor = wait_monitor
        self.n, self.K = scn.n, scn.ticks
        self.ros = None  # net/ros2_live.ClockTopics with --ros2
        self.published = self.received = self.rejected = 0
        self.rejects = m.Rejects(log)
        # a forged far-future state is refused before it counts (TickOrder): states run one tick
        # behind the clock's own
        self.order = m.TickOrder(self.K, slack=2)
        self.bounds = m.StateBounds.for_scenario(scn)
        self.reach = m.Reach.for_scenario(scn, realtime=mode == "realtime")  # None: no speed limit
        self.ready: set[int] = set()
        self.have: dict[int, set[int]] = {}  # tick -> robots whose state of that tick arrived
        self.alive_robots: set[int] = set()
        self.monitor_up = False
        self.left: list[int] = []
        self.gone: dict[int, float] = {}  # robot -> monotonic time its token went (after the start)
        self.rejoin_wait_s = 0.0
        self.last_tick: bytes | None = None  # the newest tick as sent, for lockstep re-sends
        self.last_put = 0.0
        self.k_next = 0  # next tick to publish
        self.pub = session.declare_publisher(
            m.clock_key(swarm), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.state_sub = session.declare_subscriber(
            m.states_pattern(swarm), lambda s: q.put((_STATE, str(s.key_expr), s.payload.to_bytes()))
        )
        self.alive_sub = session.liveliness().declare_subscriber(
            m.alive_pattern(swarm),
            lambda s: q.put((_ALIVE, str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        # Echo the monitor's round-trip probe straight from the callback: one put, no queue.
        self.pong = session.declare_publisher(
            m.probe_key(swarm, "pong"), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        pong = self.pong

        def echo(sample) -> None:
            payload = sample.payload.to_bytes()
            if len(payload) == PROBE_BYTES:
                pong.put(payload)

        self.probe_sub = session.declare_subscriber(m.probe_key(swarm, "ping"), echo)
        self.token = session.liveliness().declare_token(m.alive_key(swarm, "clock", 0))

    # ------------------------------------------------------------ publishing

    def _tick(self, k: int) -> None:
        tk = tick_of(self.scn, k)
        msg = m.TickMsg(self.swarm, k, tk.t, tk.dt, tk.U, tk.dU, time.time(), tk.U_next)
        self.last_tick = m.encode_tick(msg)
        self.pub.put(self.last_tick)
        if self.ros is not None:  # after the swarm's tick: ROS 2 never delays it
            self.ros.tick(k, tk.U, tk.dU)
        self.last_put = time.monotonic()
        self.published += 1
        self.k_next = k + 1
        self.order.advance(self.k_next)
        self.have.pop(k, None)

    def _stop(self, reason: str, wait_s: float = STOP_WAIT_S) -> None:
        """Publish the stop, then stay until every live robot has left (it heard the stop) or
        ``wait_s`` has passed, publishing it again every STOP_RESEND_S (a repeat is harmless:
        receivers keep the newest; its counters include every copy sent)."""
        t = tick_of(self.scn, min(self.k_next, self.K)).t
        start = time.monotonic()
        sent = 0
        next_put = start
        while True:
            now = time.monotonic()
            if now >= next_put:
                sent += 1
                msg = m.StopMsg(
                    self.swarm,
                    self.k_next,
                    t,
                    reason,
                    os.getpid(),
                    self.published + sent,
                    self.received,
                    self.rejected - self.order.withdrawn,  # corroborated catch-ups: no junk
                )
                try:
                    self.pub.put(m.encode_stop(msg))
                except Exception as e:  # noqa: BLE001 -- must not mask the reason we are stopping
                    self.log.warning("could not publish stop: %s", e)
                    break
                next_put = now + STOP_RESEND_S
            if now - start >= STOP_LINGER_S and not self.alive_robots:
                break
            if now - start >= wait_s:
                self.log.warning("stop: robots %s still up after %.1f s", sorted(self.alive_robots), wait_s)
                break
            wake = min(next_put, start + max(wait_s, STOP_LINGER_S))
            if now - start < STOP_LINGER_S:
                wake = min(wake, start + STOP_LINGER_S)  # robots may all be gone already
            self._wait(max(0.0, wake - now))
        if sent > 1:
            self.log.info("stop published %d times", sent)

    # ------------------------------------------------------------ main loop

    # The clock leads the run, so it runs no Follower loop (net/follower.py follows a clock's
    # ticks and stop): it shares role_session and drain (``_wait``); its loops are its pacing --
    # the start, lockstep on the states, realtime on absolute deadlines -- and its stop.

    def _can_start(self) -> bool:
        return len(self.ready) == self.n and (self.monitor_up or not self.wait_monitor)

    def run(
        self,
        sig: StopSignals,
        start_timeout_s: float | None,
        stall_s: float,
        resume_tick: int | None = None,
        t0_wall: float | None = None,
    ) -> RoleResult:
        t0 = time.monotonic()
        self.log.info("clock up: %d robots, %d ticks at %g Hz, %s", self.n, self.K, self.scn.rate, self.mode)
        if resume_tick is not None:
            return self._resume(sig, stall_s, resume_tick, t0_wall)
        while not self._can_start():
            self._wait(0.5)
            if sig.signum is not None:
                self._stop(f"clock stopped by signal {sig.signum} before the start", wait_s=1.0)
                return RoleResult(128 + sig.signum, f"clock: stopped by signal {sig.signum}")
            if start_timeout_s is not None and time.monotonic() - t0 > start_timeout_s:
                missing = sorted(set(range(self.n)) - self.ready)
                why = f"robots not ready: {missing}" if missing else "no monitor"
                self._stop(f"start timeout ({why})")
                return RoleResult(1, f"clock: swarm not ready within {start_timeout_s:g} s ({why})")
        self.log.info("all %d robots ready after %.3f s; starting", self.n, time.monotonic() - t0)
        if self.mode == "realtime":
            self.state_sub.undeclare()  # states are not needed to pace realtime ticks
            return self._run_realtime(sig)
        return self._run_lockstep(sig, stall_s)

    def _resume(
        self, sig: StopSignals, stall_s: float, resume_tick: int, t0_wall: float | None
    ) -> RoleResult:
        """Take over a running swarm after tick ``resume_tick`` (see the module docstring)."""
        dt = self.scn.dt
        self.order.advance(resume_tick)  # the robots' states are of about this tick
        # Let the subscriptions' history (liveliness) arrive first: robots alive now count.
        self._wait(0.2)
        if self.mode == "lockstep":
            self.log.info("resuming lockstep: tick %d again, then on", resume_tick)
            return self._run_lockstep(sig, stall_s, first=resume_tick)
        self.state_sub.undeclare()
        if t0_wall is None:  # no origin given: carry on as if the next tick were due now
            t0 = time.monotonic() - (resume_tick + 1) * dt
        else:
            t0 = time.monotonic() - (time.time() - t0_wall)
        k_first = max(resume_tick + 1, math.ceil((time.monotonic() - t0) / dt))
        self.log.info("resuming realtime at tick %d (old clock's last: %d)", k_first, resume_tick)
        return self._run_realtime(sig, t0=t0, k_first=k_first)

    def _run_lockstep(self, sig: StopSignals, stall_s: float, first: int = 0) -> RoleResult:
        self._tick(first)
        last_progress = time.monotonic()
        while True:
            k = self.k_next  # states k are awaited, then tick k (or stop when k == K)
            if len(self.have.get(k, ())) == self.n:
                if k == self.K:
                    self._stop("done")
                    return RoleResult(0, "clock: done")
                self._tick(k)
                last_progress = time.monotonic()
                continue
            self._wait(RESEND_S)
            if sig.signum is not None:
                self._stop(f"clock stopped by signal {sig.signum}", wait_s=SIGNAL_STOP_WAIT_S)
                return RoleResult(128 + sig.signum, f"clock: stopped by signal {sig.signum}")
            now = time.monotonic()
            if self.last_tick is not None and now - self.last_put >= RESEND_S:
                # blocked: someone may have lost the tick (a cut link, a reconnect); a repeat
                # is ignored by whoever has it
                self.pub.put(self.last_tick)
                self.last_put = now
            if self.left and self.rejoin_wait_s <= 0:
                why = f"robot {self.left[0]} left at tick {k}"
                self._stop(why)
                return RoleResult(1, f"clock: {why}; lockstep cannot go on")
            for i in self.left:
                self.log.warning("robot %d left at tick %d; waiting %g s for it", i, k, self.rejoin_wait_s)
            self.left.clear()
            lost = [i for i, at in self.gone.items() if now - at > self.rejoin_wait_s]
            if lost:
                w = self.rejoin_wait_s
                why = f"robot {lost[0]} left at tick {k} and did not come back within {w:g} s"
                self._stop(why)
                return RoleResult(1, f"clock: {why}; lockstep cannot go on")
            if time.monotonic() - last_progress > stall_s:
                missing = sorted(set(range(self.n)) - self.have.get(k, set()))
                why = f"stalled at tick {k}: no state from robots {missing} for {stall_s:g} s"
                self._stop(why)
                return RoleResult(1, f"clock: {why}")

    def _run_realtime(self, sig: StopSignals, t0: float | None = None, k_first: int = 0) -> RoleResult:
        dt = self.scn.dt
        t0 = time.monotonic() if t0 is None else t0
        late = 0
        worst = 0.0
        end = t0 + self.K * dt + OVERRUN_S
        for k in range(min(k_first, self.K), self.K + 1):
            deadline = t0 + k * dt  # absolute: lateness never accumulates
            while (now := time.monotonic()) < deadline:
                self._wait(deadline - now)
                if sig.signum is not None:
                    break
            if sig.signum is not None:  # checked on every tick: a late clock never waits above
                self._stop(f"clock stopped by signal {sig.signum}", wait_s=SIGNAL_STOP_WAIT_S)
                return RoleResult(128 + sig.signum, f"clock: stopped by signal {sig.signum}")
            if now > end:
                # a rate this machine cannot serve: the run ends at its duration plus a grace,
                # not once the backlog of ticks is out (at 100 kHz that is never)
                why = (
                    f"overrun: the clock had published {k} of {self.K} ticks at {now - t0:.1f} s, "
                    f"past the run's {self.K * dt:g} s + {OVERRUN_S:g} s (the rate "
                    f"{self.scn.rate:g} Hz is more than this machine can serve)"
                )
                self.log.warning("%s", why)
                self.k_next = k
                self._stop(why, wait_s=1.0)
                return RoleResult(1, f"clock: {why}")
            lag = now - deadline
            worst = max(worst, lag)
            if lag > dt / 2:
                late += 1
            if k < self.K:
                self._tick(k)
            if self.left:
                self.log.warning("robot(s) %s left; realtime goes on without them", self.left)
                self.left.clear()
        self.log.info(
            "realtime: %d of %d ticks more than dt/2 late, worst %.2f ms", late, self.K, worst * 1e3
        )
        self.k_next = self.K
        self._stop("done")
        return RoleResult(0, "clock: done")

    def close(self) -> None:
        for ent in (self.state_sub, self.alive_sub, self.probe_sub, self.token, self.pong, self.pub):
            with contextlib.suppress(Exception):  # realtime's state_sub is already undeclared
                ent.undeclare()
        if self.ros is not None:
            self.ros.close()
