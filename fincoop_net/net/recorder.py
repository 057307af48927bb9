"""The monitor's recorder: what arrived, by tick, written as the run log's tick records.

It holds the per-tick maps the monitor's receiving side fills -- robots' states, the plant's
poses and applied commands, arrival and clock-publication wall times -- and writes record k
(fincoop_net.runlog) once it is complete, overdue in realtime, or at the end, in tick order.
Each record's row goes into the summary's figures (``SummaryStream``) as it is written, and
each tick's arrivals into the latency figures once its window has passed, so what the
monitor holds stays a window of ticks, not the run (docs/runtime.md).
"""

from __future__ import annotations

import time

import numpy as np

from fincoop_net.core.agent import tick_of
from fincoop_net.core.controller import initial_pose
from fincoop_net.net import messages as m
from fincoop_net.rundir import tick_record
from fincoop_net.runlog import RunLogWriter
from fincoop_net.summary import Quantiles, SummaryStream


class Recorder:
    """Record k holds every robot's x(t_k) and the velocity applied from t_k (with a world:
    the plant's poses and the commands it applied); see the monitor's module docstring."""

    def __init__(self, scn, mode: str, writer: RunLogWriter, window: int, lead: int) -> None:
        self.scn, self.mode, self.writer = scn, mode, writer
        self.n, self.K, self.dt = scn.n, scn.ticks, scn.dt
        self.window, self.lead = window, lead
        # The summary's figures are folded in as records are written (SummaryStream): what the
        # monitor holds does not grow with the run's length
        self.figures = SummaryStream(scn, mode)
        self.records = self.complete_records = 0
        self.last_k = -1  # the newest record's tick
        self.states: dict[int, dict[int, m.StateMsg]] = {}  # k -> robot -> state
        # (robot, k) -> wall time at the monitor, and tick k -> the clock's publish wall time:
        # both only for the ticks not yet accounted (``account``), so a long run's memory is flat
        self.arrival: dict[tuple[int, int], float] = {}
        self.sent: dict[int, float] = {}
        self.sent0: float | None = None  # tick 0's, kept for startup_s
        self.acct_k = 1  # the next tick whose states' arrivals go into the figures below
        self.lat_ms = Quantiles()  # tick-to-state latencies of the accounted ticks
        self.late_states = 0
        self.lost_by_robot: dict[int, int] = {}
        self.peak_held = {"arrival": 0, "sent": 0, "states": 0}  # summary.json: memory stays flat
        self.newest_k = -1  # the newest tick any robot's state came for
        self.framed_k = -1  # the newest tick of the world's frames (every robot's pose)
        self.next_k = 0  # next record to write
        # the plant's side (docs/plant.md): poses and commands by tick, once a world is heard
        self.body = scn.body_model
        self.with_world = False
        self.framed = False  # the world's frames come (and replace the pose and cmd keys)
        self.poses: dict[int, dict[int, tuple[float, float, float]]] = {}
        self.cmds: dict[int, dict[int, tuple[float, float]]] = {}
        starts = [initial_pose(scn, i) for i in range(self.n)]
        self.last_head = np.array([p[2] for p in starts], dtype=float)
        self.last_pos = np.array([self.body.point(p) for p in starts], dtype=float).reshape(self.n, 2)
        self.missing_total = 0
        self.t_now = 0.0  # run time of the newest tick heard or recorded

    def event(self, event: str, wall: float | None = None, **detail) -> None:
        rec = {"kind": "event", "t": self.t_now, "event": event, "detail": detail}
        rec["wall"] = time.time() if wall is None else wall
        self.writer.write(rec)

    def unplanned(self, k: int) -> bool:
        """With a command lead L no robot plans ticks 1..L (its first command is for tick L,
        from pose 0): no state of them is ever sent, the plant's poses are the record."""
        return self.with_world and 0 < k <= self.lead

    def complete(self, k: int) -> bool:
        if len(self.states.get(k, ())) < self.n and not self.unplanned(k):
            return False
        if self.with_world and len(self.poses.get(k, ())) < self.n:
            return False
        if self.framed and k < self.K and len(self.cmds.get(k, ())) < self.n:
            return False  # the commands applied from tick k come with frame k+1
        return k == self.K or len(self.states.get(k + 1, ())) == self.n or self.unplanned(k + 1)

    def flush(self, final: bool = False) -> None:
        """Write every record that is complete (or overdue in realtime, or all at the end)."""
        # never past the newest tick any state came for: a record of a tick nobody reached
        # would be all held positions (a forged or early stop "done"); at the end of a run,
        # up to the world's newest frame too: its poses are the bodies', not held ones
        newest = max(self.newest_k, self.framed_k) if final else self.newest_k
        last = min(self.K, newest)
        while self.next_k <= last:
            k = self.next_k
            overdue = self.mode == "realtime" and self.newest_k - k > self.window
            if not (self.complete(k) or overdue or final):
                return
            self.write(k)
            self.next_k += 1

    def write(self, k: int) -> None:
        # Rows are gathered in lists and made arrays once: a numpy row assignment per robot
        # costs more than the whole conversion.
        now_states = self.states.pop(k, {})
        nxt = self.states.get(k + 1, {})
        pos = self.last_pos.tolist()
        vel = [(0.0, 0.0)] * self.n
        for i, s in now_states.items():
            pos[i] = s.pos
        for i, s in nxt.items():
            vel[i] = s.vel  # velocity applied over [t_k, t_k+1]
        extra = {}
        poses = self.poses.pop(k, {})
        if self.with_world:  # the plant's truth, not the controllers' beliefs
            head = self.last_head.tolist()
            point = self.body.point
            for i, pz in poses.items():
                pos[i] = point(pz)
                head[i] = pz[2]
            for i, c in self.cmds.pop(k, {}).items():
                vel[i] = c  # the body command applied over [t_k, t_k+1]
            self.last_head = np.array(head, dtype=float)
            extra["heading"] = self.last_head
        pos = np.array(pos, dtype=float)
        vel = np.array(vel, dtype=float)
        have = set(now_states)
        if self.with_world:  # a robot-tick is there when the plant's pose of it is
            have = set(poses) if self.unplanned(k) else have & set(poses)
        missing = sorted(set(range(self.n)) - have)
        tk = tick_of(self.scn, k)
        if self.mode == "realtime" or missing:  # lockstep: only a resumed or stopped run
            extra["missing"] = missing
        if self.mode == "realtime":
            sent = self.sent.get(k - 1 - self.lead)
            if sent is None:
                lat = [None] * self.n
            else:
                got = self.arrival.get
                lat = [None if (at := got((i, k))) is None else (at - sent) * 1e3 for i in range(self.n)]
            # an array when every robot has one: the log writer then converts it in one call
            extra["latency_ms"] = lat if None in lat else np.array(lat, dtype=float)
        self.missing_total += len(missing)
        self.writer.write(tick_record(k, tk.t, tk.U, tk.dU, pos, vel, **extra))
        # arrivals stay open ``window`` ticks after their record (a late state is a latency)
        self.account(k - self.window)
        peak = self.peak_held
        for name, held in (("arrival", self.arrival), ("sent", self.sent), ("states", self.states)):
            peak[name] = max(peak[name], len(held))
        world = self.with_world
        self.recorded(k, pos, not missing, self.last_head if world else None, vel if world else None, tk.U)
        self.t_now = max(self.t_now, tk.t)

    def recorded(self, k: int, pos: np.ndarray, complete: bool, head, cmd, target=None) -> None:
        """Record k is in the log: it counts, and if it holds every robot's own state (no held
        position) its row goes into the summary's figures. ``target``: U(t_k), if known."""
        self.records += 1
        self.last_k = k
        self.last_pos = pos
        if complete:
            self.complete_records += 1
            if target is None:
                target = tick_of(self.scn, k).U
            self.figures.add(k / self.scn.rate, pos, target, head, cmd)

    def account(self, upto: int) -> None:
        """Fold the arrivals of ticks acct_k..upto into the latency figures (what
        summary.arrival_figures computes from whole maps) and forget them and their ticks."""
        while self.acct_k <= upto:
            k = self.acct_k
            t0 = self.sent.get(k - 1 - self.lead)
            for i in range(self.n):
                at = self.arrival.pop((i, k), None)
                if t0 is None:
                    continue  # tick k-1 unheard: no latency to measure, nothing lost
                if at is None:
                    self.lost_by_robot[i] = self.lost_by_robot.get(i, 0) + 1
                    continue
                d = at - t0
                self.lat_ms.add(d * 1e3)
                self.late_states += d > self.dt
            if len(self.sent) > 1:  # the newest tick stays: "ticks flow" (_probe, _lag_note)
                self.sent.pop(k - 1 - self.lead, None)
            self.acct_k += 1

    def in_flight_s(self, cap_s: float = 10.0) -> float:
        """How long the newest states take to get here: the worst tick-to-state latency
        of the last ticks heard (twice it, at most ``cap_s``)."""
        worst = 0.0
        for (_i, k), at in list(self.arrival.items())[-4 * self.n :]:
            sent = self.sent.get(k - 1)
            if sent is not None:
                worst = max(worst, at - sent)
        return min(cap_s, 2 * worst)
