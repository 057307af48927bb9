"""The clock process: owns the target trajectory and paces the swarm.

It waits until every robot has published a *ready* state 0 (it holds its neighbours'
states 0) and, unless told otherwise, until the monitor's liveliness token is up (the
monitor declares it once it holds every state 0). Then:

- ``lockstep``: publish tick k+1 as soon as every robot has published its state k+1
  (tick 0 once all are ready); after the last tick, wait for every state K, then stop.
- ``realtime``: publish tick k at ``t0 + k dt`` on absolute deadlines (a late tick does not
  delay the next ones: no drift), then stop at ``t0 + K dt``.

Ticks come from ``tick_of(scn, k)``, the same function the simulator uses. The stop
message carries the clock's own message counters and the reason.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import time

import zenoh

from fincoop_net.core.agent import tick_of
from fincoop_net.net import MODES, RoleResult, load_role_scenario, role_config, role_entry
from fincoop_net.net import messages as m
from fincoop_net.net.session import StopSignals, open_session

_STATE, _ALIVE, _WAKE = "state", "alive", "wake"
PROBE_BYTES = 8  # the monitor's probe payload: its perf_counter() as a float64
STOP_LINGER_S = 0.1  # keep the token up a little after the stop, so the stop usually arrives first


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
) -> RoleResult:
    """Pace ``scn.ticks`` ticks for ``scn.n`` robots; return how it ended."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    swarm = m.check_swarm(swarm or scn.name)
    log = logging.getLogger("fincoop.clock")
    q: queue.SimpleQueue = queue.SimpleQueue()
    with open_session(conf, connect_timeout_s) as session, StopSignals(q, (_WAKE,)) as sig:
        c = _Clock(session, scn, swarm, mode, q, log, wait_monitor)
        try:
            return c.run(sig, start_timeout_s, stall_s)
        finally:
            c.close()


def main(
    scenario: str | None,
    *,
    mode: str = "lockstep",
    swarm: str | None = None,
    robots: int | None = None,
    duration: float | None = None,
    connect: tuple[str, ...] = (),
    listen: tuple[str, ...] = (),
    config: str | None = None,
    wait_monitor: bool = True,
    start_timeout_s: float | None = None,
) -> RoleResult:
    """``fincoop clock``: load the scenario, build the Zenoh config, pace the run."""

    def body() -> RoleResult:
        scn = load_role_scenario(scenario, robots, duration)
        conf = role_config(connect, listen, config)
        return run_clock(
            scn, conf, mode=mode, swarm=swarm, wait_monitor=wait_monitor, start_timeout_s=start_timeout_s
        )

    return role_entry("clock", body)


class _Clock:
    def __init__(self, session, scn, swarm: str, mode: str, q, log, wait_monitor: bool) -> None:
        self.scn, self.swarm, self.mode, self.q, self.log = scn, swarm, mode, q, log
        self.session = session
        self.wait_monitor = wait_monitor
        self.n, self.K = scn.n, scn.ticks
        self.published = self.received = self.rejected = 0
        self.rejects = m.Rejects(log)
        self.order = m.TickOrder()
        self.ready: set[int] = set()
        self.have: dict[int, set[int]] = {}  # tick -> robots whose state of that tick arrived
        self.alive_robots: set[int] = set()
        self.monitor_up = False
        self.left: list[int] = []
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

    # ------------------------------------------------------------ receiving

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == _WAKE:
            return
        if kind == _ALIVE:
            try:
                role, ident = m.parse_alive_key(item[1], self.swarm)
            except m.BadMessage:
                return
            if role == "monitor":
                self.monitor_up = item[2]
            elif role == "robot" and ident.isdigit() and int(ident) < self.n:
                i = int(ident)
                if item[2]:
                    self.alive_robots.add(i)
                else:
                    self.alive_robots.discard(i)
                    self.ready.discard(i)
                    if self.k_next > 0:
                        self.left.append(i)
            return
        self.received += 1
        key, payload = item[1], item[2]
        try:
            rid = m.parse_state_key(key, self.swarm)
            if rid >= self.n:
                raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
            msg = m.decode_state(payload, rid, self.swarm)
            if isinstance(msg, m.StatsMsg):
                return
            if msg.k == 0 and msg.ready and self.k_next == 0:
                self.ready.add(rid)
            if not self.order.accept(rid, msg.k):
                return
        except m.BadMessage as e:
            self.rejected += 1
            self.rejects.reject(key, e)
            return
        if msg.k >= self.k_next:
            self.have.setdefault(msg.k, set()).add(rid)

    def _wait(self, timeout: float) -> None:
        """Handle queue items for up to ``timeout`` s (returns after the first batch)."""
        try:
            item = self.q.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return
        while True:
            self._handle(item)
            try:
                item = self.q.get_nowait()
            except queue.Empty:
                return

    # ------------------------------------------------------------ publishing

    def _tick(self, k: int) -> None:
        tk = tick_of(self.scn, k)
        msg = m.TickMsg(self.swarm, k, tk.t, tk.dt, tk.U, tk.dU, time.time(), tk.U_next)
        self.pub.put(m.encode_tick(msg))
        self.published += 1
        self.k_next = k + 1
        self.have.pop(k, None)

    def _stop(self, reason: str) -> None:
        t = tick_of(self.scn, min(self.k_next, self.K)).t
        msg = m.StopMsg(
            self.swarm, self.k_next, t, reason, os.getpid(), self.published + 1, self.received, self.rejected
        )
        try:
            self.pub.put(m.encode_stop(msg))
        except Exception as e:  # noqa: BLE001 -- must not mask the reason we are stopping
            self.log.warning("could not publish stop: %s", e)
        time.sleep(STOP_LINGER_S)

    # ------------------------------------------------------------ main loop

    def _can_start(self) -> bool:
        return len(self.ready) == self.n and (self.monitor_up or not self.wait_monitor)

    def run(self, sig: StopSignals, start_timeout_s: float | None, stall_s: float) -> RoleResult:
        t0 = time.monotonic()
        self.log.info("clock up: %d robots, %d ticks at %g Hz, %s", self.n, self.K, self.scn.rate, self.mode)
        while not self._can_start():
            self._wait(0.5)
            if sig.signum is not None:
                self._stop(f"clock stopped by signal {sig.signum} before the start")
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

    def _run_lockstep(self, sig: StopSignals, stall_s: float) -> RoleResult:
        self._tick(0)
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
            self._wait(0.5)
            if sig.signum is not None:
                self._stop(f"clock stopped by signal {sig.signum}")
                return RoleResult(128 + sig.signum, f"clock: stopped by signal {sig.signum}")
            if self.left:
                why = f"robot {self.left[0]} left at tick {k}"
                self._stop(why)
                return RoleResult(1, f"clock: {why}; lockstep cannot go on")
            if time.monotonic() - last_progress > stall_s:
                missing = sorted(set(range(self.n)) - self.have.get(k, set()))
                why = f"stalled at tick {k}: no state from robots {missing} for {stall_s:g} s"
                self._stop(why)
                return RoleResult(1, f"clock: {why}")

    def _run_realtime(self, sig: StopSignals) -> RoleResult:
        dt = self.scn.dt
        t0 = time.monotonic()
        late = 0
        worst = 0.0
        for k in range(self.K + 1):
            deadline = t0 + k * dt  # absolute: lateness never accumulates
            while (now := time.monotonic()) < deadline:
                self._wait(deadline - now)
                if sig.signum is not None:
                    self._stop(f"clock stopped by signal {sig.signum}")
                    return RoleResult(128 + sig.signum, f"clock: stopped by signal {sig.signum}")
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
