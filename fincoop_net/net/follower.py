"""The loop of a role that follows the clock -- the world, the ROS 2 plant, the monitor, and
the robot's clock messages: the clock's ticks and stops (a stop obeyed only when plausible,
``StopGuard``), its liveliness token, and the run until a signal, the clock's stop or the
clock gone without one, with per-wake hooks (docs/runtime.md, "Protocol").
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable

from fincoop_net.net.guards import STOP_CONFIRM_S, Rejects, StopGuard
from fincoop_net.net.role import ALIVE, CLOCK, drain
from fincoop_net.net.wire import BadMessage, StopMsg, TickMsg


class Follower:
    """The loop of a role that follows the clock (world, ROS 2 plant, monitor; the robot
    takes its clock messages the same way): the clock's ticks and stops on its key, its
    liveliness token, and the run until a signal, the clock's stop (``StopGuard``: obeyed
    only when plausible), or the clock gone without one.

    A subclass sets ``swarm``, ``q``, ``log`` and ``order`` (its ``TickOrder``), calls
    ``_follow_clock``, and gives ``_handle`` (one queue item) and the hooks."""

    role = "role"  # as its reasons name it: "world stopped by signal 15"
    swarm: str
    q: queue.SimpleQueue
    log: logging.Logger
    order: object  # guards.TickOrder
    rejected: int

    def _follow_clock(self, ticks: int | None, dt: float) -> None:
        self.rejects = Rejects(self.log)
        self.stop: StopMsg | None = None
        # a stop is obeyed only when plausible, or when no tick of the clock follows it (StopGuard)
        self.stop_guard = StopGuard(ticks, max(STOP_CONFIRM_S, 3 * dt))
        self.clock_gone_at: float | None = None  # monotonic time the clock's token went

    def _hear_clock(self, session) -> list:
        """Subscribe to the clock's key and its liveliness token (history: one already up
        counts), queued as ``(CLOCK, key, payload)`` and ``(ALIVE, key, up)`` for ``_handle``
        (``_clock_msg``, ``_clock_alive``). Returns the two subscribers."""
        import zenoh

        from fincoop_net.net.keys import alive_key, clock_key

        q = self.q
        return [
            session.declare_subscriber(
                clock_key(self.swarm), lambda s: q.put((CLOCK, str(s.key_expr), s.payload.to_bytes()))
            ),
            session.liveliness().declare_subscriber(
                alive_key(self.swarm, "clock", "*"),
                lambda s: q.put((ALIVE, str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
                history=True,
            ),
        ]

    def _clock_msg(self, key: str, msg: TickMsg | StopMsg, posed_k: int | None = None) -> bool:
        """A decoded message on the clock's key: a stop is offered to the StopGuard (False);
        a tick withdraws a pending stop that is not final, and is True when it is new."""
        if isinstance(msg, StopMsg):
            self.stop_guard.offer(msg, self.order.newest.get("clock"), posed_k)
            return False
        fresh = self.order.accept("clock", msg.k)
        for _ in range(self.stop_guard.ticked()):
            self._stop_withdrawn(key)
        return fresh

    def _stop_withdrawn(self, key: str, why: str = "the clock ticked on after it") -> None:
        """The clock ticked after a stop that was not final: that stop was forged (StopGuard)."""
        self.rejected += 1
        self.rejects.reject(key, BadMessage(f"stop withdrawn: {why}"))

    def _clock_alive(self, up: bool) -> None:
        """The clock's liveliness token came (back) or went."""
        self.clock_gone_at = None if up else time.monotonic()

    # hooks of the loop (``follow``)
    def _handle(self, item: tuple) -> None:
        raise NotImplementedError

    def _woken(self) -> None:
        """After each wake of the loop, before its checks."""

    def _stopped(self) -> None:
        """The clock's stop is to be obeyed (``self.stop``): the last work before the end."""

    def _clock_left(self) -> str:
        """The clock's token has been gone for the grace without a stop: the reason."""
        return "the clock left without a stop message"

    def _idle(self) -> None:
        """After each wake that did not end the run."""

    def follow(
        self, sig, timeout: float, clock_grace_s: float, handle: Callable[[tuple], None] | None = None
    ) -> str:
        """Drain the queue (``handle``, default ``_handle``; up to ``timeout`` s a wake), until
        a signal, the clock's stop or the clock gone for ``clock_grace_s``: the reason."""
        handle = handle or self._handle
        while True:
            drain(self.q, handle, timeout)
            self._woken()
            if sig.signum is not None:
                return f"{self.role} stopped by signal {sig.signum}"
            self.stop = self.stop_guard.due(self.clock_gone_at is not None)
            if self.stop is not None:
                self._stopped()
                return self.stop.reason
            gone = self.clock_gone_at
            if gone is not None and time.monotonic() - gone > clock_grace_s:
                return self._clock_left()
            self._idle()
