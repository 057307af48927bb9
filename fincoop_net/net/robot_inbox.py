"""The robot's receiving side: the clock's ticks and stop, its plant's poses and its
neighbours' states, each checked before it counts (a message that fails a check is rejected,
counted and logged, and changes nothing), and a realtime controller's on-and-off hearing of
the clock key. ``RobotInbox`` works on the robot loop's own state (``_RobotLoop`` in
net/robot.py derives from it; docs/runtime.md, "Protocol").
"""

from __future__ import annotations

import resource
import time

import zenoh

from fincoop_net.net import messages as m
from fincoop_net.net.follower import Follower

_CLOCK, _STATE, _ALIVE, _WAKE, _POSE = "clock", "state", "alive", "wake", "pose"
CLOCK_RING = 1024  # realtime controller: the ticks (and the stop) waiting for the next pose
# A realtime controller acts on pose k with tick k computed from the scenario (tick_of, the
# clock's own function: the same floats), so while its poses come it need not hear the
# clock's ticks: one message, and one wake-up of its Zenoh thread, a tick fewer
# (docs/runtime.md, "Controllers without the clock's ticks"). It listens to the clock key
# before the start, over the run's last END_LISTEN_S (the stop), and once no pose has come
# for POSE_GAP_S (a stopped or restarted clock, a dead world), then for LISTEN_HOLD_S at least.
END_LISTEN_S = 0.5
POSE_GAP_S = 0.2
LISTEN_HOLD_S = 1.0


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class RobotInbox(Follower):
    """What the robot hears (``_handle``: one queue item; ``_drain``: all that is queued)."""

    def _listen(self, on: bool) -> None:
        """A realtime controller subscribes to the clock key, or leaves it."""
        if on and self.clock_ring is None:
            ring = zenoh.handlers.RingChannel(CLOCK_RING)
            self.clock_ring = self.session.declare_subscriber(self.clock_key, ring)
        elif not on and self.clock_ring is not None:
            self.clock_ring.undeclare()
            self.clock_ring = None

    def _keep_listening(self) -> None:
        """Realtime controller: hear the clock only before the start, near the end, while a
        stop is pending, and when the poses stop (the clock's stop then comes unannounced)."""
        now = time.monotonic()
        gap = now - self.last_pose > self.pose_gap_s
        if gap and (self.clock_ring is None or now >= self.listen_until):
            self.listen_until = now + LISTEN_HOLD_S
        want = (
            not self.started
            or now < self.listen_until
            or self.stop_guard.pending is not None
            or self.order.newest.get("world", 0) >= self.end_k
        )
        if not want and self.clock_ring is not None:
            self._drain_clock()  # what came since the last drain: a stop keeps it listening
            want = self.stop_guard.pending is not None
        self._listen(want)

    def _handle(self, item: tuple) -> bool:
        """Process one queue item; True when it changed what the robot can do."""
        kind = item[0]
        if kind == _WAKE:
            return False
        if kind == _ALIVE:
            if not item[2] and self.started:
                self.clock_gone = True
            elif item[2]:
                self.clock_gone = False  # back: restarted, or our link healed
            return True
        key, payload = item[1], item[2]
        if kind == _CLOCK:
            self.c.heard("clock")
            try:
                msg = m.decode_clock(payload, self.swarm)
                posed = self.order.newest.get("world") if self.quiet else None
                if not self._clock_msg(key, msg, posed):
                    return isinstance(msg, m.StopMsg)  # a stop changes what it can do
            except m.BadMessage as e:
                self.c.rejected += 1
                self.rejects.reject(key, e)
                return False
            if self.mode == "lockstep":
                if msg.k >= self.agent.k:
                    self.ticks[msg.k] = msg
            elif self.ctrl is None:
                self.rt_ticks.append(msg)  # (a controller takes its ticks from the scenario)
            if not self.started:
                self.cpu_at_start = _cpu_s()
            self.started = True
            return True
        if kind == _POSE:
            self.c.heard("world")
            try:
                pose = m.decode_pose(payload, self.agent.id, self.swarm, self.n)
                if self.pose_reach is not None:
                    self.pose_reach.check("world", pose.k, pose.pose[:2])
                if not self.order.accept("world", pose.k):
                    return False
                if self.pose_reach is not None:
                    self.pose_reach.accept("world", pose.k, pose.pose[:2])
            except m.BadMessage as e:
                self.c.rejected += 1
                self.rejects.reject(key, e)
                return False
            if self.quiet:
                self.last_pose = self.last_clock = time.monotonic()  # pose k: the clock ticked k
                for _ in range(self.stop_guard.posed(pose.k)):
                    self._stop_withdrawn(key, "the plant posed a later tick")
            if pose.k >= self.agent.k or self.mode == "realtime":
                self.poses[pose.k] = pose
            if pose.k == 0 and not self.started:
                self._publish_state()  # now ready, if every neighbour's state 0 is here too
            return True
        # a neighbour's state key
        try:
            sender = m.parse_state_key(key, self.swarm)
        except m.BadMessage as e:
            self.c.heard("other")
            self.c.rejected += 1
            self.rejects.reject(key, e)
            return False
        return self._on_state(sender, str(sender), key, payload)

    def _on_state(self, sender: int, name: str, key: str, payload: bytes) -> bool:
        """A message on robot ``sender``'s state key (``name``: its counter's name)."""
        self.c.heard(name)
        try:
            msg = m.decode_state(payload, sender, self.swarm)
            if isinstance(msg, m.StatsMsg):
                return False
            if sender not in self.buf:
                raise m.BadMessage(f"robot {sender} is not a neighbour")
            if self.bounds is not None:
                self.bounds.check(msg.pos)  # before it changes anything (TickOrder included)
            if self.reach is not None:
                self.reach.check(sender, msg.k, msg.pos)
            if msg.k == self.order.newest.get(sender, -2) - 1:
                # a lockstep catch-up re-send (see RESEND_S): use it if it is the tick we
                # wait for, else it was meant for another robot
                if self.mode == "lockstep" and msg.k == self.agent.k:
                    self.buf[sender][msg.k] = msg
                    return True
                return False
            fresh = self.order.accept(sender, msg.k)
        except m.BadMessage as e:
            self.c.rejected += 1
            self.rejects.reject(key, e)
            return False
        if not fresh:
            return False
        if self.reach is not None:
            self.reach.accept(sender, msg.k, msg.pos)
        if msg.k >= self.agent.k or self.mode == "realtime":
            self.buf[sender][msg.k] = msg
        if msg.k == 0 and not self.started:
            # A neighbour just joined: make sure it hears our state 0 soon (ready if now complete).
            self._publish_state()
        return True

    def _drain(self, first: tuple | zenoh.Sample | None) -> bool:
        """Handle ``first`` and everything already queued behind it, so that a step uses the
        newest tick and the newest neighbour states. True if anything changed."""
        changed = self._drain_clock()  # first: the ticks came before the poses queued
        item = first
        while item is not None:
            if not isinstance(item, tuple):  # a Sample, as a subscriber's callback queued it
                key = str(item.key_expr)
                kind = _CLOCK if key == self.clock_key else (_POSE if key == self.pose_key else _STATE)
                item = (kind, key, item.payload.to_bytes())
            if item[0] == _CLOCK:
                self.last_clock = time.monotonic()
            changed = self._handle(item) or changed
            item = None if self.q.empty() else self.q.get_nowait()  # one consumer: no race
        for j, name, key, sub in self.rings:  # realtime: the neighbours' states that came meanwhile
            while (s := sub.try_recv()) is not None:
                changed = self._on_state(j, name, key, s.payload.to_bytes()) or changed
        return changed

    def _drain_clock(self) -> bool:
        """The clock's samples waiting in its ring (a realtime controller's); True if any
        changed what the robot can do."""
        changed = False
        if self.clock_ring is not None:
            while (s := self.clock_ring.try_recv()) is not None:
                self.last_clock = time.monotonic()
                changed = self._handle((_CLOCK, self.clock_key, s.payload.to_bytes())) or changed
        return changed

    def _stop_withdrawn(self, key: str, why: str = "the clock ticked on after it") -> None:
        """As Follower's, counted with the robot's other rejects."""
        self.c.rejected += 1
        self.rejects.reject(key, m.BadMessage(f"stop withdrawn: {why}"))
