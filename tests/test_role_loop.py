"""The loop every clock-following role runs (net/role.py ``Follower``), without a network:
queue items in, the reason it ends with and the hooks it calls out."""

from __future__ import annotations

import logging
import queue

from fincoop_net.net import messages as m
from fincoop_net.net.follower import Follower

K = 10
SW = "loop"


class _Sig:
    signum: int | None = None


class _Role(Follower):
    role = "test role"

    def __init__(self) -> None:
        self.swarm, self.q, self.log = SW, queue.SimpleQueue(), logging.getLogger("test.role")
        self.order = m.TickOrder(K, slack=2, dt=None)
        self.rejected = 0
        self._follow_clock(K, dt=0.01)
        self.ticks: list[int] = []
        self.calls: list[str] = []

    def _handle(self, item: tuple) -> None:
        if item[0] == "wake":
            return
        if item[0] == "alive":
            self._clock_alive(item[2])
        elif self._clock_msg("clock", item[1]) and isinstance(item[1], m.TickMsg):
            self.ticks.append(item[1].k)

    def _woken(self) -> None:
        self.calls.append("woken")

    def _stopped(self) -> None:
        self.calls.append("stopped")

    def _idle(self) -> None:
        self.calls.append("idle")


def _tick(k: int) -> m.TickMsg:
    return m.TickMsg(SW, k, k * 0.01, 0.01, (0.0, 0.0), (0.0, 0.0), 0.0)


def _stop(k: int, reason: str) -> m.StopMsg:
    return m.StopMsg(SW, k, k * 0.01, reason)


def test_a_final_stop_ends_the_loop_with_its_reason_after_the_stopped_hook() -> None:
    r = _Role()
    for k in range(K):
        r.q.put(("clock", _tick(k)))
    r.q.put(("clock", _tick(K - 1)))  # an exact repeat: not a new tick
    r.q.put(("clock", _stop(K, "done")))
    assert r.follow(_Sig(), 0.01, clock_grace_s=5.0) == "done"
    assert r.ticks == list(range(K)) and r.stop is not None and r.stop.k == K
    assert r.calls[-2:] == ["woken", "stopped"] and r.rejected == 0


def test_a_stop_the_clock_ticks_past_is_withdrawn_and_counted() -> None:
    r = _Role()
    r.q.put(("clock", _tick(0)))
    r.q.put(("clock", _stop(1, "forged")))  # not final: it waits for the confirmation time
    r.q.put(("clock", _tick(1)))  # the clock ticked on: that stop was not its
    r.q.put(("clock", _stop(K, "done")))
    assert r.follow(_Sig(), 0.01, clock_grace_s=5.0) == "done"
    assert r.rejected == 1 and r.rejects.by_reason == {
        "stop withdrawn": 1
    }  # Rejects keys by the reason's head


def test_a_signal_and_a_clock_gone_without_a_stop_end_it_with_one_line_each() -> None:
    r, sig = _Role(), _Sig()
    sig.signum = 15
    r.q.put(("wake",))
    assert r.follow(sig, 0.01, clock_grace_s=5.0) == "test role stopped by signal 15"
    assert "stopped" not in r.calls
    r = _Role()
    r.q.put(("alive", "key", False))
    assert r.follow(_Sig(), 0.01, clock_grace_s=0.05) == "the clock left without a stop message"
    assert "idle" in r.calls  # the loop went on while the grace ran
