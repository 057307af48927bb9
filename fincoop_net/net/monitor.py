"""The monitor process: hears the whole swarm, writes the run log and summary.json.

It assembles per-tick records (record k: every robot's x(t_k) and the velocity applied from
t_k, as ``simulate`` records them) and writes them in tick order to ``run.fclog``; it
declares its liveliness token only once it holds every robot's state 0, so it never misses
the start. What it measures (latency, missed and late ticks): docs/runtime.md, "Modes"; its
summary.json keys: docs/summary.md; fault records, a clock waited for, a resumed monitor's
``monitor_gap``: docs/faults.md. Its parts: net/receiver.py (messages in), net/recorder.py
(the records), net/gaps.py (a resumed monitor's gap), net/monitor_summary.py (its summary
keys); this module holds the role: the session, the main loop and the end of the run.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
import zenoh

from fincoop_net.core import arrival, metrics
from fincoop_net.core.agent import tick_of
from fincoop_net.core.geometry import World
from fincoop_net.net import MODES, RoleResult, drain, load_role_scenario, role_config, role_entry
from fincoop_net.net import messages as m
from fincoop_net.net.faults import events as fl
from fincoop_net.net.follower import Follower
from fincoop_net.net.gaps import Gaps
from fincoop_net.net.monitor_summary import run_summary
from fincoop_net.net.options import MonitorOptions
from fincoop_net.net.probe import RoundTrip
from fincoop_net.net.receiver import _ALIVE, _DATA, Receiver
from fincoop_net.net.recorder import Recorder
from fincoop_net.net.role import role_session
from fincoop_net.rundata import load_run
from fincoop_net.rundir import run_header, write_error_line
from fincoop_net.runlog import LOG_NAME, RunLogWriter
from fincoop_net.summary import SUMMARY_NAME, update_summary

# realtime: a record is written at the latest this long after newer states arrive (--window)
WINDOW_S: float = MonitorOptions.window
# a clock gone without a stop message is waited for this long, a restart (--clock-grace)
CLOCK_GRACE_S: float = MonitorOptions.clock_grace
# After a stop "done", states still short of tick K are waited for while they keep coming (a
# lagging monitor on a loaded machine), LAG_WAIT_S without progress, LAG_WAIT_MAX_S at most;
# a forged early stop has no states coming after it and is told apart within LAG_WAIT_S.
LAG_WAIT_S = 2.0
LAG_WAIT_MAX_S = 60.0


def run_monitor(
    scn,
    conf: zenoh.Config,
    out_dir: str | Path,
    *,
    mode: str = "lockstep",
    swarm: str | None = None,
    progress: bool | None = None,
    print_summary: bool = True,
    processes: dict[str, int] | None = None,
    launched_at: float | None = None,
    connect_timeout_s: float = 10.0,
    stop_grace_s: float = 2.0,
    resume: bool = False,
    window_s: float = WINDOW_S,
    clock_grace_s: float = CLOCK_GRACE_S,
    faults: tuple[str, ...] | list[str] = (),
) -> RoleResult:
    """Record one run of ``scn`` into ``out_dir``; return how it ended.

    ``progress``: live rich display (None: when stdout is a terminal). ``processes``:
    extra {role: pid} for summary.json (the launcher's own). ``launched_at``: wall time
    the run was launched, to report ``startup_s``. ``resume``: continue the run log of a
    monitor that died (see the module docstring). ``window_s``: realtime, how long a record
    waits for late states (make it longer than the network's delay). ``clock_grace_s``: how
    long a clock that vanished without a stop message is waited for. ``faults``: the run's
    ``--fault`` specs; only the fault records of their plan are logged."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    for name, v in (("--window", window_s), ("--clock-grace", clock_grace_s)):
        if not (isinstance(v, int | float) and 0 <= v < 1e6):
            raise ValueError(f"{name} must be a number of seconds >= 0, got {v!r}")
    swarm = m.check_swarm(swarm or scn.name)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = logging.getLogger("fincoop.monitor")
    if progress is None:
        progress = sys.stdout.isatty()
    log_path = out / LOG_NAME
    resumed = resume and log_path.is_file()
    last_write = log_path.stat().st_mtime if resumed else None  # ~ when the old monitor died
    writing = LOG_NAME  # the file a failed write (a full disk) was for: the one line names it
    try:
        with (
            role_session(conf, connect_timeout_s) as (session, q, sig),
            RunLogWriter(log_path, append=True)
            if resumed
            else RunLogWriter(log_path, run_header(scn, mode, swarm)) as writer,
        ):
            mon = _Monitor(session, scn, swarm, mode, q, log, writer, window_s, clock_grace_s)
            if faults:
                from fincoop_net.net.faults.plan import FaultPlan

                mon.planned = fl.PlannedFaults(FaultPlan.for_scenario(list(faults), scn))
            if resumed:
                mon.restore(load_run(log_path, held=True), last_write, out / fl.FAULTS_FILE)
            mon.processes.update(processes or {})
            mon.processes["monitor"] = os.getpid()
            try:
                reason = mon.run(sig, progress, stop_grace_s)
            finally:
                mon.close()
            summary = run_summary(mon, reason, launched_at)
            if summary is None:
                return RoleResult(1, f"monitor: nothing recorded ({reason})")
            summary["log"] = LOG_NAME
            writing = SUMMARY_NAME
            summary = update_summary(out, **summary)  # atomic: whole or absent
            mon.summary_dict = summary
    except OSError as e:  # the monitor exits 1 with it; the launcher stops the swarm
        return RoleResult(1, f"monitor: {write_error_line(e, writing)}")
    if print_summary:
        from rich.console import Console

        from fincoop_net.rundir import summary_table

        Console().print(summary_table(summary))
    if reason != "done":
        return RoleResult(1, f"monitor: run ended early: {reason}")
    return RoleResult(0, "monitor: done")


def main(opts: MonitorOptions) -> RoleResult:
    """``fincoop monitor``: load the scenario, build the Zenoh config, record the run.
    ``processes``: extra ``role=pid`` entries for summary.json."""

    def body() -> RoleResult:
        from fincoop_net.rundir import default_out_dir

        scn = load_role_scenario(opts)
        extra = {}
        for item in opts.processes:
            role, _, pid = item.partition("=")
            if not role or not pid.isdigit():
                raise ValueError(f"--process {item!r}: want ROLE=PID")
            extra[role] = int(pid)
        conf = role_config(opts.connect, opts.listen, opts.config)
        out_dir = Path(opts.out) if opts.out else default_out_dir(scn.name)
        return run_monitor(
            scn,
            conf,
            out_dir,
            mode=opts.mode,
            swarm=opts.swarm,
            progress=opts.progress,
            print_summary=opts.table,
            processes=extra,
            launched_at=opts.launched_at,
            resume=opts.resume,
            window_s=opts.window,
            clock_grace_s=opts.clock_grace,
            faults=opts.faults,
        )

    return role_entry("monitor", body)


class _Monitor(Receiver, Follower):
    role = "monitor"

    def __init__(
        self,
        session,
        scn,
        swarm: str,
        mode: str,
        q,
        log,
        writer: RunLogWriter,
        window_s: float = WINDOW_S,
        clock_grace_s: float = CLOCK_GRACE_S,
    ) -> None:
        self.scn, self.swarm, self.mode, self.q, self.log, self.writer = scn, swarm, mode, q, log, writer
        self.session = session
        self.n, self.K, self.dt = scn.n, scn.ticks, scn.dt
        # with a command lead L a robot's state of tick k comes from the pose of tick k-1-L
        self.lead = scn.command_lead(mode)
        # the records (net/recorder.py) and a resumed monitor's gap (net/gaps.py)
        self.rec = Recorder(scn, mode, writer, max(3, int(round(window_s / self.dt))), self.lead)
        self.gaps = Gaps(self.rec, log)
        self.world = World.from_scenario(scn)
        self.bounds = m.StateBounds.for_scenario(scn)
        self.reach = m.Reach.for_scenario(scn, realtime=mode == "realtime")  # None: no speed limit
        self.pose_reach = m.Reach.for_scenario(scn, pose=True)
        self.planned = fl.PlannedFaults()  # no --fault: no fault record is genuine
        self.offsets = np.array(scn.formation, dtype=float).reshape(self.n, 2)
        self.clock_grace_s = clock_grace_s
        self.view: _Progress | None = None  # the live panel (run's ``progress``)
        self.clock_gone_wall: float | None = None  # when its token went, as received (wall)
        self.fault_key = fl.fault_key(swarm)
        self.fault_seqs: set[int] = set()
        self.faults_heard = 0
        self.seen: set[int] = set()  # robots whose state arrived (a resumed monitor has no state 0)
        self.received = 0
        self.rejected = 0
        # a forged far-future tick or state is refused before it counts (TickOrder)
        # (with a command lead the robots' states are plans that many ticks ahead of the clock)
        self.order = m.TickOrder(
            self.K,
            slack=2 if mode == "lockstep" else 10 + self.lead,
            dt=self.dt if mode == "realtime" else None,
        )
        self.world_key = m.world_stats_key(swarm)
        self.judge_key = m.judge_key(swarm)
        self.judge: m.JudgeMsg | None = None  # the world's newest judgement of its bodies
        self.clock_key = m.clock_key(swarm)
        self.state_ids = {m.state_key(swarm, i): i for i in range(self.n)}
        self.world_stats: dict | None = None
        self.world_pid: int | None = None
        self.stats: dict[int, m.StatsMsg] = {}
        self.pids: dict[int, int] = {}
        self.alive: set[int] = set()
        self.died: set[int] = set()
        self.clock_alive = False
        self.clock_seen = False
        self._follow_clock(self.K, self.dt)
        self.processes: dict[str, int] = {}
        self.have0: set[int] = set()
        self.token = None
        self.summary_dict: dict | None = None
        self.end_wait_s = 0.0  # how long the counters were waited for after the stop (run)

        def data(s):
            q.put((_DATA, str(s.key_expr), s.payload.to_bytes(), time.time()))

        self.data = data
        # Everything under the swarm, until the world's first frame (``_narrow``): from then on
        # every key but the per-robot pose and cmd streams, which the frames replace.
        self.subs = [session.declare_subscriber(m.swarm_pattern(swarm), data)]
        self.frame_key = m.frame_key(swarm)
        self.overlap_until = 0.0  # until then the accepted messages are remembered (_narrow)
        # oldest first, dropped from the front in O(1) (a dict's front is found by a scan)
        self.overlap_seen: OrderedDict[tuple[str, bytes], None] = OrderedDict()
        self.probe = RoundTrip(session, swarm)
        self.probe_prefix = m.probe_key(swarm, "")
        # The newest accepted state of each robot, as it came (bytes), answered to a query on
        # its state key: how a robot restarted on its own rejoins from where it was
        # (rejoin.last_state_in_swarm). Written by the loop, read on Zenoh's thread: one dict
        # lookup and one reply there.
        self.latest: dict[int, bytes] = {}
        latest = self.latest

        def answer(query) -> None:
            with query:  # finalised on exit: the querier does not wait for its timeout
                try:
                    rid = m.parse_state_key(str(query.key_expr), swarm)
                except m.BadMessage:
                    return  # only an exact state key is answered, not a wildcard
                hit = latest.get(rid)
                if hit is not None:
                    # a reply the network refuses (an ACL without the monitor-answer rule)
                    # must not raise on Zenoh's thread: the robot then starts from the scenario
                    with contextlib.suppress(zenoh.ZError):
                        query.reply(m.state_key(swarm, rid), hit)

        self.queryable = session.declare_queryable(f"{m.PREFIX}/{swarm}/robot/*/state", answer)
        self.alive_sub = session.liveliness().declare_subscriber(
            m.alive_pattern(swarm),
            lambda s: q.put((_ALIVE, str(s.key_expr), s.kind == zenoh.SampleKind.PUT, time.time())),
            history=True,
        )

    # ------------------------------------------------------------ receiving

    def restore(self, old, last_write: float | None, faults_file: Path) -> None:
        """A resumed monitor: take over the tick records and fault events already logged,
        copy in the fault records missed while no monitor ran, and arm the gap record.
        ``old`` is the log as arrays (rundata.load_run(..., held=True))."""
        self.gaps.take_over(old)
        for ev in old.events:
            seq = ev["detail"].get("seq") if ev["event"] == "fault" else None
            if isinstance(seq, int):
                self.fault_seqs.add(seq)
                with contextlib.suppress(ValueError, KeyError):  # logged: its planned entry is used
                    self.planned.take(ev["detail"])
        t_now = self.rec.t_now
        for ev in fl.read_fault_file(faults_file):
            if ev["seq"] not in self.fault_seqs:
                with contextlib.suppress(ValueError):
                    self.planned.take(ev)
            # realtime: run time since the first tick is the simulated time; lockstep: unknown
            self._fault(ev, t=float(ev.get("at", t_now)) if self.mode == "realtime" else None)
        self.gaps.arm(last_write)
        self.order.advance(self.rec.next_k)

    # ------------------------------------------------------------ records

    def _lag_note(self) -> str:
        """Why a clock may seem to leave early: this monitor heard its newest tick long after
        it was sent (a link too slow for the swarm's traffic; its backlog died with the run)."""
        if self.stop is not None or not self.rec.sent or self.clock_gone_wall is None:
            return ""
        k = max(self.rec.sent)
        lag = self.clock_gone_wall - self.rec.sent[k]
        if lag < 1.0:
            return ""
        return f" (this monitor was {lag:.1f} s behind the clock, at tick {k}: its link is too slow)"

    def _flush(self, final: bool = False) -> None:
        """Write every record that is complete (or overdue in realtime, or all at the end),
        once a resumed monitor's gap is written."""
        if self.gaps.closes(final):
            self.rec.flush(final)

    def _pump(self, timeout: float) -> None:
        drain(self.q, self._handle, timeout)

    def _woken(self) -> None:
        if self.token is None and len(self.have0) == self.n:
            # every state 0 is here: now the clock may start
            self.token = self.session.liveliness().declare_token(m.alive_key(self.swarm, "monitor", 0))
            self.log.info("all %d robots seen; monitor ready", self.n)
        self._flush()
        self.probe.step(bool(self.rec.sent) and self.stop is None)  # while ticks flow
        if self.view:
            self.view.update()

    def _clock_left(self) -> str:
        # The clock's token went without a stop message: the stop may still be queued behind
        # the token, or a restarted clock may take over. Give either one more drain.
        self._pump(0.05)
        self.stop = self.stop_guard.due(clock_gone=True)
        reason = self.stop.reason if self.stop else "the clock left without a stop message"
        return reason + self._lag_note()

    def run(self, sig, progress: bool, stop_grace_s: float) -> str:
        view = self.view = _Progress(self) if progress else None
        try:
            reason = self.follow(sig, 0.25, max(0.3, self.clock_grace_s))
            self.rec.event("stop", reason=reason)
            stopped_at = time.monotonic()
            # Stragglers: late states and every live robot's final stats.
            # States still in flight take the run's own latency to arrive: wait that long too
            deadline = time.monotonic() + stop_grace_s + self.rec.in_flight_s()
            while time.monotonic() < deadline and sig.signum is None:
                if self._all_in(reason):
                    break
                self._pump(0.05)
            # "done" is the clock's word for a run that reached tick K; the states say whether
            # it did (realtime may lose the very last ones: a window's worth is allowed). An
            # overloaded machine delivers them seconds after the stop: wait while they still
            # come. A world behind the clock sends its counters only after its pose K, which
            # comes after the robots' states of the window before it: wait for the counters
            # too while the world's frames, the states or the counters still come.
            short = self.K - (self.rec.window if self.mode == "realtime" else 0)
            progress_at, seen, give_up = time.monotonic(), self._progress(), time.monotonic() + LAG_WAIT_MAX_S
            while (
                reason == "done"
                and (self.rec.newest_k < short or not self._counters_in())
                and sig.signum is None
            ):
                now = time.monotonic()
                if now - progress_at > LAG_WAIT_S or now > give_up:
                    break
                self._pump(0.05)
                if (at := self._progress()) != seen:
                    progress_at, seen = time.monotonic(), at
            self.end_wait_s = time.monotonic() - stopped_at
            # The clock publishes every tick before its stop (one publisher: in order), so a
            # genuine "done" comes after tick K-1; a lagging swarm's states may not have.
            clock_k = self.order.newest.get("clock", -1)
            if reason == "done" and clock_k < self.K - 1 and self.rec.newest_k < short:
                reason = (
                    f"a stop 'done' came at tick {max(clock_k, self.rec.newest_k)} of {self.K}: the run did "
                    "not reach its end (a forged or early stop)"
                )
            self._flush(final=reason == "done")
            if reason != "done":  # write what we have up to the newest state
                while self.rec.next_k <= self.rec.newest_k:
                    self.rec.write(self.rec.next_k)
                    self.rec.next_k += 1
            self.writer.write(
                {"kind": "end", "t": self.rec.t_now, "ticks": max(0, self.rec.next_k - 1), "reason": reason}
            )
        finally:
            if view:
                view.close()
        return reason

    def _all_in(self, reason: str) -> bool:
        """Every live robot's final stats are in and, after a clean stop, the world's final
        judgement and counters and every state K."""
        if not self._counters_in(world=reason == "done"):
            return False
        return reason != "done" or self.rec.next_k > self.K or len(self.rec.states.get(self.K, ())) == self.n

    def _counters_in(self, world: bool = True) -> bool:
        """Every live robot's final stats and (``world``, with the world role) the world's final
        judgement and counters are in."""
        # The token's DELETE may overtake the stats message: wait for every robot that did
        # not leave before the stop, gone or not.
        if not all(i in self.stats for i in (self.have0 | self.seen) - self.died):
            return False
        # the world's last poses, judgement and counters come once it has stopped
        return not (world and self.rec.with_world and (self.world_stats is None or not self._judged()))

    def _progress(self) -> tuple:
        """The figures that, still changing after the stop, show the swarm is still sending."""
        judged = -1 if self.judge is None else self.judge.k
        return self.rec.newest_k, self.rec.framed_k, len(self.stats), self.world_stats is None, judged

    def _judged(self) -> bool:
        return self.judge is not None and self.judge.final

    def close(self) -> None:
        for ent in (*self.subs, self.queryable, self.alive_sub, self.token):
            if ent is not None:
                ent.undeclare()
        self.probe.close()
        self.rejected += self.probe.rejected
        if self.probe.rejected:
            self.rejects.by_reason["forged or stale pong"] = self.probe.rejected
        # a restarted monitor's catch-up: each sender's first far-ahead message was refused,
        # then corroborated by its next one (TickOrder): genuine, not rejected
        self.rejected -= self.order.withdrawn
        for why, n in self.order.withdrawn_reasons.items():
            left = self.rejects.by_reason.get(why, 0) - n
            if left > 0:
                self.rejects.by_reason[why] = left
            else:
                self.rejects.by_reason.pop(why, None)

    # ------------------------------------------------------------ summary


class _Progress:
    """Live rich panel: tick, tracking and consensus error, clearance, message rate, robots."""

    def __init__(self, mon: _Monitor) -> None:
        from rich.live import Live

        self.mon = mon
        self.live = Live(self._render(), refresh_per_second=4, transient=True)
        self.live.start()
        self._last = time.monotonic()
        self._count = mon.received
        self._rate = 0.0

    def _render(self):
        from rich.table import Table

        mon = self.mon
        t = Table.grid(padding=(0, 2))
        t.add_column(style="bold")
        t.add_column(justify="right")
        k = mon.rec.next_k - 1
        t.add_row("tick", f"{max(k, 0)} / {mon.K}")
        if mon.rec.records:
            p = mon.rec.last_pos[None]
            tgt = np.array([tick_of(mon.scn, k).U])
            d = arrival.offsets_at(mon.scn, np.array([max(k, 0) / mon.scn.rate]))
            t.add_row("tracking error", f"{metrics.tracking_error(p, d, tgt)[0]:.4f}")
            t.add_row("consensus error", f"{metrics.consensus_error(p, d)[0]:.4f}")
            if mon.world.m:
                clr = metrics.clearances(p, mon.world.obs_c, mon.world.obs_r, mon.scn.radius).min()
                t.add_row("min clearance", f"{clr:.4f}")
        t.add_row("messages/s", f"{getattr(self, '_rate', 0.0):.0f}")
        t.add_row("rejected", str(mon.rejected))
        t.add_row("robots alive", f"{len(mon.alive)} / {mon.n}")
        return t

    def update(self) -> None:
        now = time.monotonic()
        if now - self._last >= 1.0:
            self._rate = (self.mon.received - self._count) / (now - self._last)
            self._last, self._count = now, self.mon.received
        self.live.update(self._render())

    def close(self) -> None:
        self.live.stop()
