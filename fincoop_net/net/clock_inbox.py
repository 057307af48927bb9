"""What the clock hears: the robots' states (checked as every receiver checks them, counted
per tick for lockstep's pace) and the liveliness of robots and monitor (ready, gone, back).
``ClockInbox`` works on the clock's own state (``_Clock`` in net/clock.py derives from it).
"""

from __future__ import annotations

import time

from fincoop_net.net import drain
from fincoop_net.net import messages as m

_STATE, _ALIVE, _WAKE = "state", "alive", "wake"


class ClockInbox:
    """The clock's queue items: states, liveliness; ``_wait`` handles them for a while."""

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
                    if self.gone.pop(i, None) is not None:
                        self.log.info("robot %d is back at tick %d", i, self.k_next)
                else:
                    self.alive_robots.discard(i)
                    self.ready.discard(i)
                    if self.k_next > 0:
                        self.left.append(i)
                        self.gone[i] = time.monotonic()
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
            self.bounds.check(msg.pos)  # a forged state must not move this robot's TickOrder
            if self.reach is not None:
                self.reach.check(rid, msg.k, msg.pos)
            if msg.k == 0 and msg.ready and self.k_next == 0:
                self.ready.add(rid)
            if msg.k == self.order.newest.get(rid, -2) - 1:
                return  # a lockstep catch-up re-send for a neighbour that lost it (robot.py)
            if not self.order.accept(rid, msg.k):
                return
        except m.BadMessage as e:
            self.rejected += 1
            self.rejects.reject(key, e)
            return
        if self.reach is not None:
            self.reach.accept(rid, msg.k, msg.pos)
        if msg.k >= self.k_next:
            self.have.setdefault(msg.k, set()).add(rid)

    def _wait(self, timeout: float) -> None:
        """Handle queue items for up to ``timeout`` s (returns after the first batch)."""
        drain(self.q, self._handle, timeout)
