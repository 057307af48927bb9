"""The monitor's raw round trip beside the swarm's traffic: monitor -> router -> clock -> router
-> monitor, the same two hops as tick -> robot -> state at the monitor, minus the robot's work
(summary.json's ``zenoh_rtt_ms``, docs/summary.md)."""

from __future__ import annotations

import contextlib
import struct
import time
from collections import deque

import zenoh

from fincoop_net.net import messages as m
from fincoop_net.summary import Quantiles

PROBE_EVERY_S = 0.02  # round-trip probe period (50 Hz: well below the swarm's own traffic)


class RoundTrip:
    """Pings on the probe key, the clock's pongs timed into ``rtts``. Only an echo of a ping
    sent here (each once) is a round trip; anything else on the pong key is forged or stale and
    counted in ``rejected``."""

    def __init__(self, session: zenoh.Session, swarm: str) -> None:
        self.rtts = Quantiles()
        self.rejected = 0
        self.next_ping = 0.0
        # REMOTE: the ping is for the clock; delivered to this session's own subscriber on the
        # swarm's keys it would only wake the loop to be dropped there
        self.ping = session.declare_publisher(
            m.probe_key(swarm, "ping"),
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
            allowed_destination=zenoh.Locality.REMOTE,
        )
        # The pong callback runs on Zenoh's thread: it only queues the round trip (a deque's
        # append is atomic), the loop folds the queue into ``rtts`` (``fold``), so no add races
        # the summary's read of the bins.
        self.heard: deque[float] = deque()
        self.pings_out: dict[bytes, None] = {}
        heard, pings_out = self.heard, self.pings_out

        def pong(sample) -> None:
            payload = sample.payload.to_bytes()
            if pings_out.pop(payload, False) is None:
                heard.append((time.perf_counter() - struct.unpack("<d", payload)[0]) * 1e3)
            else:
                self.rejected += 1

        self.pong_sub = session.declare_subscriber(m.probe_key(swarm, "pong"), pong)

    def step(self, flowing: bool) -> None:
        """Fold the round trips heard; while ``flowing``, a ping every PROBE_EVERY_S."""
        self.fold()
        now = time.perf_counter()
        if flowing and now >= self.next_ping:
            payload = struct.pack("<d", now)
            self.pings_out[payload] = None
            # unanswered pings: forget the oldest (the pong callback pops on its own thread)
            with contextlib.suppress(StopIteration, RuntimeError):
                while len(self.pings_out) > 256:
                    self.pings_out.pop(next(iter(self.pings_out)), None)
            self.ping.put(payload)
            self.next_ping = now + PROBE_EVERY_S

    def fold(self) -> None:
        heard, add = self.heard, self.rtts.add
        while heard:
            add(heard.popleft())

    def close(self) -> None:
        self.pong_sub.undeclare()
        self.ping.undeclare()
        self.fold()  # the pong subscriber is gone: nothing is added after this
