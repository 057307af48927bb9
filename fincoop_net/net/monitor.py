"""The monitor process: hears the whole swarm, writes the run log and summary.json.

It subscribes to ``fincoop/<swarm>/**`` and to the liveliness tokens, assembles per-tick
records (record k holds every robot's x(t_k) and the velocity applied from t_k, which
arrives with state k+1, as ``simulate`` records it) and writes them in tick order to
``run.fclog`` (fincoop_net.runlog). Robots joining and leaving become ``event`` records.
It declares its own liveliness token only once it holds every robot's state 0: the clock
waits for that token, so the monitor never misses the start.

Realtime measures (docs/runtime.md):
- latency of robot i at tick k: wall time state k+1 of i reached the monitor minus the
  wall time the clock published tick k (the tick's ``sent``; same host or synced clocks);
- a *missed tick* is a robot-tick whose state k+1 did not reach the monitor within one
  period dt of the tick's publication (late or never). Records are written once complete
  or ``window`` ticks later, with the missing robots listed and their last position held.

At the end (the clock's stop message, the clock leaving, or SIGTERM) it waits briefly
for every robot's final stats message, writes the ``end`` record and summary.json with
the keys of a ``run`` (docs/summary.md): processes, messages, latency_ms, missed_ticks.

Faults and recovery (docs/faults.md):
- fault records published by the launcher on ``fincoop/<swarm>/fault`` become ``event``
  records (event ``fault``, detail = the record); event records carry ``wall``, the wall
  time the monitor heard of them, so detection times can be measured from the log;
- a clock that leaves without a stop message is waited for ``clock_grace_s`` (a restarted
  clock takes over) before the run is declared over;
- ``resume=True`` (a restarted monitor) appends to the run log of ``out_dir``: it reloads
  the tick records already there (the summary covers the whole run), copies in the fault
  records it missed (from ``faults.jsonl``), and writes a ``monitor_gap`` event for the
  ticks that went unrecorded while no monitor ran; their records are absent, not invented.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import struct
import sys
import time
from collections import OrderedDict
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from fincoop_net.core import metrics
from fincoop_net.core.agent import tick_of
from fincoop_net.core.controller import Body, initial_pose
from fincoop_net.core.geometry import World
from fincoop_net.net import MODES, RoleResult, drain, load_role_scenario, role_config, role_entry
from fincoop_net.net import messages as m
from fincoop_net.net.faults import events as fl
from fincoop_net.net.options import MonitorOptions
from fincoop_net.net.session import StopSignals, open_session
from fincoop_net.rundata import load_run
from fincoop_net.rundir import run_header, tick_record, write_error_line
from fincoop_net.runlog import LOG_NAME, RunLogWriter
from fincoop_net.summary import SUMMARY_NAME, Quantiles, SummaryStream, missed_ticks, update_summary

_DATA, _ALIVE, _WAKE = "data", "alive", "wake"
OVERLAP_S = 2.0  # after the subscriptions' swap: how long a sample may still come twice
OVERLAP_KEPT = 4096  # accepted messages remembered meanwhile (bounded)
PROBE_EVERY_S = 0.02  # round-trip probe period (50 Hz: well below the swarm's own traffic)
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
    q: queue.SimpleQueue = queue.SimpleQueue()
    log_path = out / LOG_NAME
    resumed = resume and log_path.is_file()
    last_write = log_path.stat().st_mtime if resumed else None  # ~ when the old monitor died
    writing = LOG_NAME  # the file a failed write (a full disk) was for: the one line names it
    try:
        with (
            open_session(conf, connect_timeout_s) as session,
            StopSignals(q, (_WAKE,)) as sig,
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
            summary = mon.summary(reason, launched_at)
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


class _Monitor:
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
        self.lead = int(getattr(scn, "command_lead_ticks", 0)) if mode == "realtime" else 0
        self.world = World.from_scenario(scn)
        self.bounds = m.StateBounds.for_scenario(scn)
        self.reach = m.Reach.for_scenario(scn, realtime=mode == "realtime")  # None: no speed limit
        self.pose_reach = m.Reach.for_scenario(scn, pose=True)
        self.planned = fl.PlannedFaults()  # no --fault: no fault record is genuine
        self.offsets = np.array(scn.formation, dtype=float).reshape(self.n, 2)
        self.window = max(3, int(round(window_s / self.dt)))
        self.clock_grace_s = clock_grace_s
        self.clock_gone_at: float | None = None
        self.clock_gone_wall: float | None = None  # when its token went, as received (wall)
        self.fault_key = fl.fault_key(swarm)
        self.fault_seqs: set[int] = set()
        self.faults_heard = 0
        self.gap: dict | None = None  # resumed: the gap to record when the first state arrives
        self.seen: set[int] = set()  # robots whose state arrived (a resumed monitor has no state 0)
        # The summary's figures are folded in as records are written (SummaryStream): what the
        # monitor holds does not grow with the run's length
        self.figures = SummaryStream(scn, mode)
        self.records = self.complete_records = 0
        self.last_k = -1  # the newest record's tick
        self.received = 0
        self.rejected = 0
        self.rejects = m.Rejects(log)
        # a forged far-future tick or state is refused before it counts (TickOrder)
        # (with a command lead the robots' states are plans that many ticks ahead of the clock)
        self.order = m.TickOrder(
            self.K,
            slack=2 if mode == "lockstep" else 10 + self.lead,
            dt=self.dt if mode == "realtime" else None,
        )
        self.states: dict[int, dict[int, m.StateMsg]] = {}  # k -> robot -> state
        # (robot, k) -> wall time at the monitor, and tick k -> the clock's publish wall time:
        # both only for the ticks not yet accounted (``_account``), so a long run's memory is flat
        self.arrival: dict[tuple[int, int], float] = {}
        self.sent: dict[int, float] = {}
        self.sent0: float | None = None  # tick 0's, kept for startup_s
        self.acct_k = 1  # the next tick whose states' arrivals go into the figures below
        self.lat_ms = Quantiles()  # tick-to-state latencies of the accounted ticks
        self.late_states = 0
        self.lost_by_robot: dict[int, int] = {}
        self.peak_held = {"arrival": 0, "sent": 0, "states": 0}  # summary.json: memory stays flat
        self.newest_k = -1
        self.framed_k = -1  # the newest tick of the world's frames (every robot's pose)
        self.next_k = 0  # next record to write
        # the plant's side (docs/plant.md): poses and commands by tick, once a world is heard
        self.body = Body.from_scenario(scn)
        self.with_world = False
        self.world_key = f"{m.PREFIX}/{swarm}/world/stats"
        self.judge_key = m.judge_key(swarm)
        self.judge: m.JudgeMsg | None = None  # the world's newest judgement of its bodies
        self.clock_key = m.clock_key(swarm)
        self.state_ids = {m.state_key(swarm, i): i for i in range(self.n)}
        self.world_stats: dict | None = None
        self.world_pid: int | None = None
        self.poses: dict[int, dict[int, tuple[float, float, float]]] = {}
        self.cmds: dict[int, dict[int, tuple[float, float]]] = {}
        starts = [initial_pose(scn, i) for i in range(self.n)]
        self.last_head = np.array([p[2] for p in starts], dtype=float)
        self.last_pos = np.array([self.body.point(p) for p in starts], dtype=float).reshape(self.n, 2)
        self.missing_total = 0
        self.stats: dict[int, m.StatsMsg] = {}
        self.pids: dict[int, int] = {}
        self.alive: set[int] = set()
        self.died: set[int] = set()
        self.clock_alive = False
        self.clock_seen = False
        self.stop: m.StopMsg | None = None
        # a stop is obeyed only when plausible, or when no tick of the clock follows it (StopGuard)
        self.stop_guard = m.StopGuard(self.K, max(m.STOP_CONFIRM_S, 3 * self.dt))
        self.processes: dict[str, int] = {}
        self.have0: set[int] = set()
        self.token = None
        self.t_now = 0.0
        self.summary_dict: dict | None = None

        def data(s):
            q.put((_DATA, str(s.key_expr), s.payload.to_bytes(), time.time()))

        self.data = data
        # Everything under the swarm, until the world's first frame (``_narrow``): from then on
        # every key but the per-robot pose and cmd streams, which the frames replace.
        self.subs = [session.declare_subscriber(m.swarm_pattern(swarm), data)]
        self.frame_key = m.frame_key(swarm)
        self.framed = False
        self.overlap_until = 0.0  # until then the accepted messages are remembered (_narrow)
        # oldest first, dropped from the front in O(1) (a dict's front is found by a scan)
        self.overlap_seen: OrderedDict[tuple[str, bytes], None] = OrderedDict()
        # Raw round trip beside the swarm's traffic: monitor -> router -> clock -> router -> monitor,
        # the same two hops as tick -> robot -> state at the monitor, minus the robot's work.
        self.rtts = Quantiles()
        self.probe_prefix = m.probe_key(swarm, "")
        # REMOTE: the ping is for the clock; delivered to this session's own subscriber on the
        # swarm's keys it would only wake the loop to be dropped there
        self.ping = session.declare_publisher(
            m.probe_key(swarm, "ping"),
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
            allowed_destination=zenoh.Locality.REMOTE,
        )
        rtts = self.rtts
        # Only an echo of a ping this monitor sent (each once) is a round trip; anything else
        # on the pong key is forged or stale and counted as rejected.
        self.pings_out: dict[bytes, None] = {}
        self.pong_rejected = 0
        pings_out = self.pings_out

        def pong(sample) -> None:
            payload = sample.payload.to_bytes()
            if pings_out.pop(payload, False) is None:
                rtts.add((time.perf_counter() - struct.unpack("<d", payload)[0]) * 1e3)
            else:
                self.pong_rejected += 1

        self.pong_sub = session.declare_subscriber(m.probe_key(swarm, "pong"), pong)
        self.next_ping = 0.0
        # The newest accepted state of each robot, as it came (bytes), answered to a query on
        # its state key: how a robot restarted on its own rejoins from where it was
        # (robot.last_state_in_swarm). Written by the loop, read on Zenoh's thread: one dict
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

    def _event(self, event: str, wall: float | None = None, **detail) -> None:
        rec = {"kind": "event", "t": self.t_now, "event": event, "detail": detail}
        rec["wall"] = time.time() if wall is None else wall
        self.writer.write(rec)

    def _fault(self, ev: dict, t: float | None = None) -> None:
        """One fault record into the log, once (the launcher's seq numbers dedupe)."""
        if ev["seq"] in self.fault_seqs:
            return
        self.fault_seqs.add(ev["seq"])
        self.faults_heard += 1
        rec = {"kind": "event", "t": self.t_now if t is None else t, "event": "fault", "detail": ev}
        rec["wall"] = ev.get("wall", time.time())
        self.writer.write(rec)
        self.log.info("fault: %s %s (%s)", ev["action"], ev["target"], ev["fault"])

    def restore(self, old, last_write: float | None, faults_file: Path) -> None:
        """A resumed monitor: take over the tick records and fault events already logged,
        copy in the fault records missed while no monitor ran, and arm the gap record.
        ``old`` is the log as arrays (rundata.load_run(..., held=True))."""
        for row in range(old.k_count):
            k = int(old.ks[row])
            if k < self.next_k:
                continue
            pos = old.held_positions[row].reshape(self.n, 2).copy()  # as recorded, held values too
            head = cmd = None
            if old.headings is not None:  # the plant's headings (a run with a world role)
                head = np.where(np.isfinite(old.headings[row]), old.headings[row], self.last_head)
                cmd = old.velocities[row]  # the body commands (NaN: missing)
                self.last_head = head
            self._recorded(k, pos, np.isfinite(old.positions[row]).all(), head, cmd)
            self.next_k = k + 1
            self.t_now = max(self.t_now, float(old.times[row]))
        for ev in old.events:
            seq = ev["detail"].get("seq") if ev["event"] == "fault" else None
            if isinstance(seq, int):
                self.fault_seqs.add(seq)
                with contextlib.suppress(ValueError, KeyError):  # logged: its planned entry is used
                    self.planned.take(ev["detail"])
        for ev in fl.read_fault_file(faults_file):
            if ev["seq"] not in self.fault_seqs:
                with contextlib.suppress(ValueError):
                    self.planned.take(ev)
            # realtime: run time since the first tick is the simulated time; lockstep: unknown
            self._fault(ev, t=float(ev.get("at", self.t_now)) if self.mode == "realtime" else None)
        self.gap = {"from_k": self.next_k, "from_t": self.t_now, "last_write_wall": last_write}
        self.order.advance(self.next_k)
        self.log.info("resumed the run log after tick %d (%d records)", self.next_k - 1, self.records)

    def _gap_closes(self, final: bool) -> bool:
        """A resumed monitor starts recording at the first tick it holds complete (every
        robot's state; the states of the ticks before may be gone for good), or, realtime,
        at the oldest tick it heard once that is overdue, or at the end."""
        ks = sorted(k for k in self.states if k >= self.gap["from_k"])
        if not ks:
            return False
        first = next((k for k in ks if self._complete(k)), None)
        if first is None and (final or (self.mode == "realtime" and self.newest_k - ks[0] > self.window)):
            first = ks[0]
        if first is None:
            return False
        self._close_gap(first)
        return True

    def _close_gap(self, k: int) -> None:
        """Record the ticks a resumed monitor did not record as a monitor_gap event."""
        g, self.gap = self.gap, None
        to_k = max(k, g["from_k"])
        now = time.time()
        down = None if g["last_write_wall"] is None else now - g["last_write_wall"]
        self.next_k = to_k
        self.states = {kk: v for kk, v in self.states.items() if kk >= to_k}
        self._event(
            "monitor_gap",
            from_k=g["from_k"],
            to_k=to_k,
            lost_ticks=to_k - g["from_k"],
            from_t=g["from_t"],
            to_t=tick_of(self.scn, to_k).t,
            down_s=down,
        )
        self.log.warning("monitor gap: ticks %d..%d not recorded", g["from_k"], to_k - 1)

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == _WAKE:
            return
        if kind == _ALIVE:
            try:
                role, ident = m.parse_alive_key(item[1], self.swarm)
            except m.BadMessage:
                return
            up = item[2]
            if role == "robot" and ident.isdigit():
                i = int(ident)
                (self.alive.add if up else self.alive.discard)(i)
                if not up and self.stop is None and self.stop_guard.pending is None:
                    self.died.add(i)  # left before the end: no final stats will come
                if up:
                    self.died.discard(i)  # back (restarted, or its link healed)
            if role == "clock":
                self.clock_alive = up
                self.clock_seen = self.clock_seen or up
                self.clock_gone_at = None if up else time.monotonic()
                self.clock_gone_wall = None if up else item[3]
            if role != "monitor":
                self._event("joined" if up else "left", wall=item[3], role=role, id=ident)
                self.log.info("%s %s %s", role, ident, "joined" if up else "left")
            return
        key, payload, at = item[1], item[2], item[3]
        # the N state keys, most of the traffic, by a lookup (no other check matches them)
        rid = self.state_ids.get(key)
        if rid is None and key.startswith(self.probe_prefix):
            return  # the round-trip probe, measured by its own subscriber
        self.received += 1
        # while ``_narrow`` swaps subscriptions one sample may come through both, on two
        # callback threads and so in either order: the second copy of an accepted message
        # is no junk (a tick would read as "went backwards")
        sig = None
        if self.overlap_until:
            if time.monotonic() < self.overlap_until:
                sig = (key, payload)
            else:  # the swap is long over: nothing is remembered any more
                self.overlap_until = 0.0
                self.overlap_seen.clear()
        failed = False
        try:
            if rid is None:
                if key == self.clock_key:
                    self._clock(m.decode_clock(payload, self.swarm))
                    return
                if key == self.fault_key:
                    try:
                        ev = fl.decode_fault_event(payload)
                        if ev["seq"] not in self.fault_seqs:  # a repeat is dropped by _fault
                            self.planned.take(ev)
                        self._fault(ev)
                    except ValueError as e:
                        raise m.BadMessage(str(e)) from None
                    return
                if key.endswith(("/pose", "/cmd")) or key in (self.world_key, self.frame_key, self.judge_key):
                    self._plant(key, payload)
                    return
                rid = m.parse_state_key(key, self.swarm)  # anything else under the swarm is junk
                if rid >= self.n:
                    raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
            msg = m.decode_state(payload, rid, self.swarm)
            if isinstance(msg, m.StatsMsg):
                self.stats[rid] = msg
                self.pids[rid] = msg.pid
                return
            self.bounds.check(msg.pos)  # a forged position is never recorded
            if self.reach is not None:
                self.reach.check(rid, msg.k, msg.pos)
            if msg.k == self.order.newest.get(rid, -2) - 1:
                # a lockstep catch-up re-send for a neighbour (robot.py): not news, not junk
                if msg.k >= self.next_k:
                    self.states.setdefault(msg.k, {}).setdefault(rid, msg)
                return
            if not self.order.accept(rid, msg.k):
                return
        except m.BadMessage as e:
            failed = True
            if sig is not None and sig in self.overlap_seen:
                self.received -= 1
                return
            self.rejected += 1
            self.rejects.reject(key, e)
            return
        finally:
            if sig is not None and not failed:
                self.overlap_seen[sig] = None
                if len(self.overlap_seen) > OVERLAP_KEPT:
                    self.overlap_seen.popitem(last=False)
        if self.reach is not None:
            self.reach.accept(rid, msg.k, msg.pos)
        if msg.pid is not None:
            self.pids[rid] = msg.pid
        if msg.k == 0:
            self.have0.add(rid)
        self.seen.add(rid)
        self.latest[rid] = payload
        if msg.k >= self.next_k:
            self.states.setdefault(msg.k, {})[rid] = msg
        if msg.k >= self.acct_k:  # an older tick's figures are final: a straggler is not kept
            self.arrival[(rid, msg.k)] = at
        self.newest_k = max(self.newest_k, msg.k)

    def _plant(self, key: str, payload: bytes) -> None:
        """The world's poses (the truth the record keeps), the robots' commands, the world's
        final counters (docs/plant.md). Raises BadMessage for anything malformed."""
        if key == self.world_key:
            try:
                d = msgpack.unpackb(payload, raw=False)
            except Exception:  # noqa: BLE001 -- any msgpack failure is junk
                raise m.BadMessage("world stats: not msgpack") from None
            if not isinstance(d, dict) or d.get("type") != "world":
                raise m.BadMessage("world stats: not a world map")
            names = ("held", "stopped", "mispredicted", "rejected", "published", "received", "engine",
                     "engine_collisions", "all_commands_ms")  # fmt: skip
            self.world_stats = {k: d[k] for k in names if k in d}
            pid = d.get("pid")
            self.world_pid = pid if type(pid) is int and 0 < pid < 2**31 else None
            return
        if key == self.frame_key:
            self._frame(m.decode_frame(payload, self.swarm, self.n))
            return
        if key == self.judge_key:
            j = m.decode_judge(payload, self.swarm, self.n)
            if j.k > self.K:
                raise m.BadMessage(f"judgement of tick {j.k} outside the run 0..{self.K}")
            old = self.judge
            if old is None or (j.k, j.final) >= (old.k, old.final):
                self.judge = j  # the newest, the final one of a tick over a periodic one
            return
        if self.framed:
            return  # the frames hold the same poses, and the commands as the world applied them
        if key.endswith("/pose"):
            rid = m.parse_robot_key(key, self.swarm, "pose")
            if rid >= self.n:
                raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
            pose = m.decode_pose(payload, rid, self.swarm, self.n, sensed=False)
            self.bounds.check(pose.pose[:2])
            if pose.k > self.K:
                raise m.BadMessage(f"pose of tick {pose.k} outside the run 0..{self.K}")
            if self.pose_reach is not None:
                self.pose_reach.check(rid, pose.k, pose.pose[:2])
                self.pose_reach.accept(rid, pose.k, pose.pose[:2])
            self.with_world = True
            if pose.k >= self.next_k:
                self.poses.setdefault(pose.k, {})[rid] = pose.pose
            return
        rid = m.parse_robot_key(key, self.swarm, "cmd")
        if rid >= self.n:
            raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
        cmd = m.decode_cmd(payload, rid, self.swarm)
        if cmd.k > self.K:
            raise m.BadMessage(f"command of tick {cmd.k} outside the run 0..{self.K}")
        if cmd.k >= self.next_k:
            self.cmds.setdefault(cmd.k, {})[rid] = (cmd.a, cmd.b)

    def _frame(self, f: m.FrameMsg) -> None:
        """The world's frame of tick k: poses of tick k, the commands applied over [t_k-1, t_k]."""
        if f.k > self.K:
            raise m.BadMessage(f"frame of tick {f.k} outside the run 0..{self.K}")
        ids = range(f.i0, f.i0 + len(f.poses))
        xys = [p[:2] for p in f.poses]
        check = self.bounds.check
        for xy in xys:
            check(xy)  # a forged position is never recorded
        reach = self.pose_reach
        if reach is not None:  # every body within reach first: a bad frame records nothing
            for i, xy in zip(ids, xys, strict=True):
                reach.check(i, f.k, xy)
            for i, xy in zip(ids, xys, strict=True):
                reach.accept(i, f.k, xy)
        self.with_world = True
        if not self.framed:
            self._narrow()
        if f.k >= self.next_k:
            self.poses.setdefault(f.k, {}).update(zip(ids, f.poses, strict=True))
            if f.i0 + len(f.poses) == self.n:  # a tick's last part (the frames come in order)
                self.framed_k = max(self.framed_k, f.k)
        if f.applied is not None and f.k >= 1 and f.k - 1 >= self.next_k:
            self.cmds.setdefault(f.k - 1, {}).update(zip(ids, f.applied, strict=True))

    def _narrow(self) -> None:
        """The world sends frames: hear every key under the swarm except the per-robot pose and
        cmd streams (2N messages a tick this monitor would only have to take and drop; under
        congestion control BLOCK a slow taker holds the router's forwarding for everyone).
        Key expressions cannot exclude, so the rest is covered by chunk count: one, two, four
        or more chunks under the swarm, and of three the state and liveliness keys."""
        self.framed = True
        self.overlap_until = time.monotonic() + OVERLAP_S
        p = f"{m.PREFIX}/{self.swarm}"
        keys = (f"{p}/*", f"{p}/*/*", f"{p}/robot/*/state", f"{p}/alive/*/*", f"{p}/*/*/*/*/**")
        wide = self.subs
        self.subs = [self.session.declare_subscriber(k, self.data) for k in keys]
        for s in wide:  # after: for a moment a sample may come twice, but none is missed
            s.undeclare()

    def _clock(self, msg: m.TickMsg | m.StopMsg) -> None:
        if isinstance(msg, m.StopMsg):
            self.stop_guard.offer(msg, self.order.newest.get("clock"))
            return
        fresh = self.order.accept("clock", msg.k)
        for _ in range(self.stop_guard.ticked()):
            self.rejected += 1
            why = m.BadMessage("stop withdrawn: the clock ticked on after it")
            self.rejects.reject(self.clock_key, why)
        if not fresh:
            return
        if msg.k >= self.acct_k - 1:
            self.sent[msg.k] = msg.sent
        if msg.k == 0:
            self.sent0 = msg.sent
        self.t_now = msg.t

    # ------------------------------------------------------------ records

    def _lag_note(self) -> str:
        """Why a clock may seem to leave early: this monitor heard its newest tick long after
        it was sent (a link too slow for the swarm's traffic; its backlog died with the run)."""
        if self.stop is not None or not self.sent or self.clock_gone_wall is None:
            return ""
        k = max(self.sent)
        lag = self.clock_gone_wall - self.sent[k]
        if lag < 1.0:
            return ""
        return f" (this monitor was {lag:.1f} s behind the clock, at tick {k}: its link is too slow)"

    def _unplanned(self, k: int) -> bool:
        """With a command lead L no robot plans ticks 1..L (its first command is for tick L,
        from pose 0): no state of them is ever sent, the plant's poses are the record."""
        return self.with_world and 0 < k <= self.lead

    def _complete(self, k: int) -> bool:
        if len(self.states.get(k, ())) < self.n and not self._unplanned(k):
            return False
        if self.with_world and len(self.poses.get(k, ())) < self.n:
            return False
        if self.framed and k < self.K and len(self.cmds.get(k, ())) < self.n:
            return False  # the commands applied from tick k come with frame k+1
        return k == self.K or len(self.states.get(k + 1, ())) == self.n or self._unplanned(k + 1)

    def _flush(self, final: bool = False) -> None:
        """Write every record that is complete (or overdue in realtime, or all at the end)."""
        if self.gap is not None and not self._gap_closes(final):
            return
        # never past the newest tick any state came for: a record of a tick nobody reached
        # would be all held positions (a forged or early stop "done"); at the end of a run,
        # up to the world's newest frame too: its poses are the bodies', not held ones
        newest = max(self.newest_k, self.framed_k) if final else self.newest_k
        last = min(self.K, newest)
        while self.next_k <= last:
            k = self.next_k
            overdue = self.mode == "realtime" and self.newest_k - k > self.window
            if not (self._complete(k) or overdue or final):
                return
            self._write(k)
            self.next_k += 1

    def _write(self, k: int) -> None:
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
            have = set(poses) if self._unplanned(k) else have & set(poses)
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
        self._account(k - self.window)
        peak = self.peak_held
        for name, held in (("arrival", self.arrival), ("sent", self.sent), ("states", self.states)):
            peak[name] = max(peak[name], len(held))
        world = self.with_world
        self._recorded(k, pos, not missing, self.last_head if world else None, vel if world else None, tk.U)
        self.t_now = max(self.t_now, tk.t)

    def _recorded(self, k: int, pos: np.ndarray, complete: bool, head, cmd, target=None) -> None:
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

    def _account(self, upto: int) -> None:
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

    # ------------------------------------------------------------ main loop

    def _pump(self, timeout: float) -> None:
        drain(self.q, self._handle, timeout)

    def run(self, sig: StopSignals, progress: bool, stop_grace_s: float) -> str:
        view = _Progress(self) if progress else None
        reason = ""
        try:
            while True:
                self._pump(0.25)
                if self.token is None and len(self.have0) == self.n:
                    # every state 0 is here: now the clock may start
                    self.token = self.session.liveliness().declare_token(
                        m.alive_key(self.swarm, "monitor", 0)
                    )
                    self.log.info("all %d robots seen; monitor ready", self.n)
                self._flush()
                self._probe()
                if view:
                    view.update()
                if sig.signum is not None:
                    reason = f"monitor stopped by signal {sig.signum}"
                    break
                self.stop = self.stop_guard.due(self.clock_gone_at is not None)
                if self.stop is not None:
                    reason = self.stop.reason
                    break
                # The clock's token went without a stop message: the stop may still be queued
                # behind the token, or a restarted clock may take over. Wait for either.
                gone = self.clock_gone_at
                if gone is not None and time.monotonic() - gone > max(0.3, self.clock_grace_s):
                    self._pump(0.05)
                    self.stop = self.stop_guard.due(clock_gone=True)
                    reason = self.stop.reason if self.stop else "the clock left without a stop message"
                    reason += self._lag_note()
                    break
            self._event("stop", reason=reason)
            # Stragglers: late states and every live robot's final stats.
            # States still in flight take the run's own latency to arrive: wait that long too
            deadline = time.monotonic() + stop_grace_s + self._in_flight_s()
            while time.monotonic() < deadline and sig.signum is None:
                if self._all_in(reason):
                    break
                self._pump(0.05)
            # "done" is the clock's word for a run that reached tick K; the states say whether
            # it did (realtime may lose the very last ones: a window's worth is allowed). An
            # overloaded machine delivers them seconds after the stop: wait while they still come.
            short = self.K - (self.window if self.mode == "realtime" else 0)
            progress_at, seen_k, give_up = time.monotonic(), self.newest_k, time.monotonic() + LAG_WAIT_MAX_S
            while reason == "done" and self.newest_k < short and sig.signum is None:
                now = time.monotonic()
                if now - progress_at > LAG_WAIT_S or now > give_up:
                    break
                self._pump(0.05)
                if self.newest_k > seen_k:
                    progress_at, seen_k = time.monotonic(), self.newest_k
            # The clock publishes every tick before its stop (one publisher: in order), so a
            # genuine "done" comes after tick K-1; a lagging swarm's states may not have.
            clock_k = self.order.newest.get("clock", -1)
            if reason == "done" and clock_k < self.K - 1 and self.newest_k < short:
                reason = (
                    f"a stop 'done' came at tick {max(clock_k, self.newest_k)} of {self.K}: the run did "
                    "not reach its end (a forged or early stop)"
                )
            self._flush(final=reason == "done")
            if reason != "done":  # write what we have up to the newest state
                while self.next_k <= self.newest_k:
                    self._write(self.next_k)
                    self.next_k += 1
            self.writer.write(
                {"kind": "end", "t": self.t_now, "ticks": max(0, self.next_k - 1), "reason": reason}
            )
        finally:
            if view:
                view.close()
        return reason

    def _probe(self) -> None:
        """While ticks flow, send a round-trip probe every PROBE_EVERY_S."""
        now = time.perf_counter()
        if self.sent and self.stop is None and now >= self.next_ping:
            payload = struct.pack("<d", now)
            self.pings_out[payload] = None
            # unanswered pings: forget the oldest (the pong callback pops on its own thread)
            with contextlib.suppress(StopIteration, RuntimeError):
                while len(self.pings_out) > 256:
                    self.pings_out.pop(next(iter(self.pings_out)), None)
            self.ping.put(payload)
            self.next_ping = now + PROBE_EVERY_S

    def _all_in(self, reason: str) -> bool:
        """Every live robot's final stats are in and, after a clean stop, every state K."""
        # The token's DELETE may overtake the stats message: wait for every robot that did
        # not leave before the stop, gone or not.
        if not all(i in self.stats for i in (self.have0 | self.seen) - self.died):
            return False
        if self.with_world and reason == "done" and (self.world_stats is None or not self._judged()):
            return False  # the world's last poses, judgement and counters come once it has stopped
        return reason != "done" or self.next_k > self.K or len(self.states.get(self.K, ())) == self.n

    def _judged(self) -> bool:
        return self.judge is not None and self.judge.final

    def close(self) -> None:
        for ent in (*self.subs, self.queryable, self.alive_sub, self.pong_sub, self.ping, self.token):
            if ent is not None:
                ent.undeclare()
        self.rejected += self.pong_rejected
        if self.pong_rejected:
            self.rejects.by_reason["forged or stale pong"] = self.pong_rejected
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

    def _in_flight_s(self, cap_s: float = 10.0) -> float:
        """How long the newest states take to get here: the worst tick-to-state latency
        of the last ticks heard (twice it, at most ``cap_s``)."""
        worst = 0.0
        for (_i, k), at in list(self.arrival.items())[-4 * self.n :]:
            sent = self.sent.get(k - 1)
            if sent is not None:
                worst = max(worst, at - sent)
        return min(cap_s, 2 * worst)

    def summary(self, reason: str, launched_at: float | None) -> dict | None:
        # No figure from a held position: only the records that hold every robot's state
        # (_recorded), at times k / rate as simulate computes them
        s = self.figures.result()
        if s is None:
            return None
        if self.world_stats is not None:
            s["world"] = self.world_stats
        # the log's records, complete or not (recorded_ticks_complete counts the others)
        s["ticks"] = int(self.last_k)
        s["recorded_ticks"] = int(self.records)
        s["swarm"] = self.swarm
        s["stop_reason"] = reason  # ``completed`` and the verdict: summary.judge_run
        s["judged_by"] = "records"  # unless the world's judgement came (below)
        if self.judge is not None:
            s |= judgement_keys(self.judge, self.scn)
        procs = dict(self.processes)
        if self.stop is not None and self.stop.pid is not None:
            procs["clock"] = self.stop.pid
        if self.world_pid is not None:
            procs["world"] = self.world_pid
        for i in sorted(self.pids):
            procs[f"robot/{i}"] = self.pids[i]
        s["processes"] = procs
        pub = sum(st.published for st in self.stats.values())
        rec = self.received + sum(st.received for st in self.stats.values())
        rej = self.rejected + sum(st.rejected for st in self.stats.values())
        if self.stop is not None:
            pub += self.stop.published or 0
            rec += self.stop.received or 0
            rej += self.stop.rejected or 0
        by = {"monitor": self.rejected}
        if self.stop is not None and self.stop.rejected is not None:
            by["clock"] = self.stop.rejected
        w = self.world_stats or {}
        if all(type(w.get(k)) is int for k in ("published", "received", "rejected")):
            pub, rec, rej = pub + w["published"], rec + w["received"], rej + w["rejected"]
            by["world"] = w["rejected"]
        by |= {f"robot/{i}": st.rejected for i, st in sorted(self.stats.items())}
        s["messages"] = {
            "published": pub,
            "received": rec,
            "rejected": rej,
            "rejected_by": by,
            "monitor_rejected_reasons": dict(self.rejects.by_reason),
            "robots_reporting": len(self.stats),
        }
        s["robot_stats"] = {
            str(i): {
                "pid": st.pid,
                "published": st.published,
                "received": st.received,
                "rejected": st.rejected,
                "skipped_ticks": st.skipped,
                "cpu_s": st.cpu_s,
                "per_sender": st.per_sender,
            }
            for i, st in sorted(self.stats.items())
        }
        self._account(min(self.K, self.next_k - 1))
        arr = {
            "latency_ms": self.lat_ms.figures(),
            "late_states": self.late_states,
            "lost_states": sum(self.lost_by_robot.values()),
            "lost_by_robot": self.lost_by_robot,
        }
        # In lockstep the same number is the time one step round takes, not a deadline.
        s["latency_ms" if self.mode == "realtime" else "step_latency_ms"] = arr["latency_ms"]
        s["recorded_ticks_complete"] = int(self.complete_records)
        s["monitor_held_peak"] = dict(self.peak_held)  # entries of its per-tick maps, at most
        if self.mode == "realtime":
            # a tick a robot did not act on (its own count) is not a state that came late
            skipped = {i: st.skipped for i, st in self.stats.items()}
            s["missed_ticks"] = missed_ticks(skipped, arr["lost_by_robot"], self.n)
            s["late_states"] = arr["late_states"]
            s["lost_states"] = arr["lost_states"]
            s["missing_in_records"] = int(self.missing_total)
        if self.rtts.samples:
            r = self.rtts.figures()
            s["zenoh_rtt_ms"] = {"p50": r["p50"], "p99": r["p99"], "samples": r["samples"]}
        if launched_at is not None and self.sent0 is not None:
            s["startup_s"] = self.sent0 - launched_at
        return s


def judgement_keys(j: m.JudgeMsg, scn) -> dict:
    """summary.json's keys of the world's judgement: contacts, clearance, separation and
    speeds of its own bodies (they replace the figures of the records), and the commands its
    guard clamped and refused."""
    out = {
        "judged_by": "world",
        "judged_ticks": j.k,
        "contacts": dict(zip(("robot_obstacle", "robot_robot", "wall"), j.contacts, strict=True)),
        "outside_workspace": j.outside,
        "collisions": j.collisions,
    }
    if j.min_clearance is not None:
        out["min_clearance"] = j.min_clearance
    if j.min_separation is not None:
        out["min_separation"] = j.min_separation
    for name in ("peak_speed", "peak_turn_rate"):
        if getattr(j, name) is not None:
            out[name] = getattr(j, name)
    for name, by_reason, by_robot in (
        ("clamped", j.clamped, j.clamped_by),
        ("refused", j.refused, j.refused_by),
    ):
        out[f"commands_{name}"] = {
            "total": sum(by_reason.values()),
            "by_reason": dict(sorted(by_reason.items())),
            "by_robot": {str(i): n for i, n in sorted(by_robot.items())},
        }
    return out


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
        k = mon.next_k - 1
        t.add_row("tick", f"{max(k, 0)} / {mon.K}")
        if mon.records:
            p = mon.last_pos[None]
            tgt = np.array([tick_of(mon.scn, k).U])
            t.add_row("tracking error", f"{metrics.tracking_error(p, mon.offsets, tgt)[0]:.4f}")
            t.add_row("consensus error", f"{metrics.consensus_error(p, mon.offsets)[0]:.4f}")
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
