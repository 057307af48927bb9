"""A restarted monitor's continuation of a run log, and the gap it leaves (docs/faults.md).

``resume=True``: the tick records already in the log are taken over (the summary covers the
whole run), and a ``monitor_gap`` event is written for the ticks that went unrecorded while
no monitor ran, once the new monitor knows where its own records start; their records are
absent, not invented. The fault records it missed are the monitor's to copy in.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from fincoop_net.core.agent import tick_of
from fincoop_net.net.recorder import Recorder


class Gaps:
    """The records a resumed monitor takes over (``take_over``) and its gap (``arm``, then
    ``closes`` on every flush until it is written)."""

    def __init__(self, rec: Recorder, log: logging.Logger) -> None:
        self.rec, self.log = rec, log
        self.gap: dict | None = None  # armed: the gap to record when the first state arrives

    def take_over(self, old) -> None:
        """The tick records of ``old`` (the log as arrays, rundata.load_run(..., held=True))
        count as this monitor's, from its next record on."""
        rec = self.rec
        for row in range(old.k_count):
            k = int(old.ks[row])
            if k < rec.next_k:
                continue
            pos = old.held_positions[row].reshape(rec.n, 2).copy()  # as recorded, held values too
            head = cmd = None
            if old.headings is not None:  # the plant's headings (a run with a world role)
                head = np.where(np.isfinite(old.headings[row]), old.headings[row], rec.last_head)
                cmd = old.velocities[row]  # the body commands (NaN: missing)
                rec.last_head = head
            rec.recorded(k, pos, np.isfinite(old.positions[row]).all(), head, cmd)
            rec.next_k = k + 1
            rec.t_now = max(rec.t_now, float(old.times[row]))

    def arm(self, last_write: float | None) -> None:
        """The gap starts after the records taken over; ``last_write``: the old log's last
        write (wall time, ~ when the old monitor died)."""
        rec = self.rec
        self.gap = {"from_k": rec.next_k, "from_t": rec.t_now, "last_write_wall": last_write}
        self.log.info("resumed the run log after tick %d (%d records)", rec.next_k - 1, rec.records)

    def closes(self, final: bool) -> bool:
        """No gap, or it is written now: a resumed monitor starts recording at the first tick
        it holds complete (every robot's state; the states of the ticks before may be gone for
        good), or, realtime, at the oldest tick it heard once that is overdue, or at the end."""
        if self.gap is None:
            return True
        rec = self.rec
        ks = sorted(k for k in rec.states if k >= self.gap["from_k"])
        if not ks:
            return False
        first = next((k for k in ks if rec.complete(k)), None)
        if first is None and (final or (rec.mode == "realtime" and rec.newest_k - ks[0] > rec.window)):
            first = ks[0]
        if first is None:
            return False
        self._close(first)
        return True

    def _close(self, k: int) -> None:
        """Record the ticks a resumed monitor did not record as a monitor_gap event."""
        rec = self.rec
        g, self.gap = self.gap, None
        to_k = max(k, g["from_k"])
        now = time.time()
        down = None if g["last_write_wall"] is None else now - g["last_write_wall"]
        rec.next_k = to_k
        rec.states = {kk: v for kk, v in rec.states.items() if kk >= to_k}
        rec.event(
            "monitor_gap",
            from_k=g["from_k"],
            to_k=to_k,
            lost_ticks=to_k - g["from_k"],
            from_t=g["from_t"],
            to_t=tick_of(rec.scn, to_k).t,
            down_s=down,
        )
        self.log.warning("monitor gap: ticks %d..%d not recorded", g["from_k"], to_k - 1)
