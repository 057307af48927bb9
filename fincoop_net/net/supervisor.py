"""The loop that watches the children of one ``fincoop run`` until the run ends: a child
that dies, a signal, a swarm that does not start, a realtime run past its backstop
(docs/runtime.md, "Supervision"). ``--restart robots`` is net/supervisor_restarts.py's,
the ``--fault`` wiring net/supervisor_faults.py's.
"""

from __future__ import annotations

import contextlib
import json
import signal
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

from fincoop_net.net import RoleResult, host, spawner
from fincoop_net.net import messages as m
from fincoop_net.net.children import (
    POLL_S,
    Child,
    _group_signal,
    _let_monitor_record,
    _spawn,
    _stop_all,
    _write_processes,
    describe_exit,
    last_line,
)
from fincoop_net.net.faults.events import fault_key
from fincoop_net.net.faults.inject import FaultInjector, ShapedNetwork, shaped_network
from fincoop_net.net.faults.recovery import recovery_report
from fincoop_net.net.launch_plan import (
    LaunchPlan,
    _clock_options,
    _monitor_options,
    _world_options,
    exec_argv,
)
from fincoop_net.net.options import RobotOptions, RoleOptions
from fincoop_net.net.session import TX_QUEUE_DATA
from fincoop_net.net.supervisor_faults import SupervisorFaults
from fincoop_net.net.supervisor_restarts import SupervisorRestarts, _Rejoin

EXIT_FAILED = 1
FAULT_LEASE_MS = 2000  # with faults: a silent peer is declared gone after 2 s (docs/faults.md)
# Realtime: a run still going this long after its duration is stopped (SIGTERM, a partial
# summary). It covers the clock's overrun (clock.OVERRUN_S) and the monitor's waits for late
# states after the stop (at most a minute, monitor.LAG_WAIT_MAX_S): a bound, not a schedule.
RUN_BACKSTOP_S = 90.0
CLIENT_CONF = "zenoh-client.json5"


def _client_conf_text(lease_ms: int) -> str:
    """The children's Zenoh config under faults: clients, no discovery, the short lease (and
    no shared memory and the deeper transmit queue, as the configs built in session.py)."""
    return (
        json.dumps(
            {
                "mode": "client",
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                "transport": {
                    "link": {"tx": {"lease": lease_ms, "queue": {"size": {"data": TX_QUEUE_DATA}}}},
                    "shared_memory": {"enabled": False},
                },
            },
            indent=2,
        )
        + "\n"
    )


class _Supervisor(SupervisorRestarts, SupervisorFaults):
    """The children of one run, the fault wiring, and the loop that watches them."""

    def __init__(self, plan: LaunchPlan, router, endpoint: str, launched_at: float, sig, start_timeout_s):
        self.plan, self.router, self.endpoint = plan, router, endpoint
        self.launched_at, self.sig, self.start_timeout_s = launched_at, sig, start_timeout_s
        self.children: list[Child] = []
        self.retired: list[Child] = []  # earlier lives of restarted children
        self.events: list[dict] = []
        self.first_tick: bytes | None = None
        self.last_tick: bytes | None = None
        self.t_first: float | None = None  # monotonic time the first tick was heard
        # the last few states each restartable robot sent: a lockstep robot also re-sends its
        # previous state (robot.py, catch-up), so the newest arrival is not always the newest tick
        self.last_state: dict[int, deque[bytes]] = {}
        self.net: ShapedNetwork | None = None
        self.injector: FaultInjector | None = None
        self.subs: list = []
        self.prefork: spawner.Prefork | None = None  # children forked before the router (run_swarm)
        self.zygote: spawner.Zygote | None = None  # forks restarted robots (--restart robots)
        self.client_conf: Path | None = None
        self.write_error: str | None = None  # processes.json could not be written (a full disk)
        self.end_by_s = plan.scn.duration + RUN_BACKSTOP_S  # realtime: since the first tick
        self.restarts: list[dict] = []  # --restart: one record per restart (summary.json)
        self._rejoining: dict[int, _Rejoin] = {}  # robot -> its restarted process, until it acts
        fp = plan.faults
        keep_ticks = fp is not None and "clock-restart" in fp.kinds()
        self._clock_sub = router.declare_subscriber(m.clock_key(plan.swarm), self._on_tick)
        self._keep_ticks = keep_ticks
        if fp is not None:
            for i in sorted(fp.restarted_robots()):
                self.subs.append(router.declare_subscriber(m.state_key(plan.swarm, i), self._state_cb(i)))
            self.fault_pub = router.declare_publisher(fault_key(plan.swarm))
            self.client_conf = plan.out_dir / CLIENT_CONF
            self.client_conf.write_text(_client_conf_text(FAULT_LEASE_MS))

    # ---- zenoh callbacks: keep them short (store bytes, decode when needed)

    def _on_tick(self, sample) -> None:
        payload = sample.payload.to_bytes()
        if self.t_first is None:
            self.t_first = time.monotonic()
            self.first_tick = payload
        self.last_tick = payload

    # ---- argv of each role

    def _options(self, cls: type[RoleOptions], endpoint: str | None = None, **kw) -> RoleOptions:
        return self.plan.options(cls, endpoint or self.endpoint, config=self._conf(), **kw)

    def _conf(self) -> str | None:
        """The client config file the children get (the fault runs'), or None."""
        return None if self.client_conf is None else str(self.client_conf)

    def _monitor_argv(self, resume: bool = False) -> list[str]:
        return exec_argv(_monitor_options(self.plan, self.endpoint, self._conf(), self.launched_at, resume))

    def _clock_argv(self, **kw) -> list[str]:
        return exec_argv(_clock_options(self.plan, self.endpoint, self._conf(), **kw))

    def _world_argv(self) -> list[str]:
        return exec_argv(_world_options(self.plan, self.endpoint, self._conf()))

    def _robot_argv(self, i: int, **kw) -> list[str]:
        net = self.net
        if net is not None:
            kw["via"] = tuple(f"{j}={ep}" for j, ep in sorted(net.via.get(i, {}).items()))
            # a robot cut off from the clock (or with the clock restarting) waits for it as long
            # as the run lasts; the launcher, not a timeout, ends the run
            wait = self.plan.scn.duration * (1 if self.plan.mode == "realtime" else 100) + 60
            kw["clock_grace"] = min(wait, 1e5)
        endpoint = net.robot_endpoint[i] if net else None
        return exec_argv(self._options(RobotOptions, endpoint, robot_id=i, **kw))

    # ---- the run

    def run(self) -> RoleResult:
        plan = self.plan
        fp = plan.faults
        if fp is not None:
            try:
                self.net = shaped_network(fp, int(self.endpoint.rsplit(":", 1)[1]))
            except OSError as e:
                return RoleResult(EXIT_FAILED, f"cannot start the link shapers: {e}")
            self.injector = FaultInjector(fp, self.net, self.on_process, self._record)
        forked = self.prefork.children if self.prefork is not None else {}
        argvs: dict[tuple[str, int | None], list[str]] = {}  # the forked children's command lines
        total = 2 + plan.world + plan.scn.n

        def start(role: str, ident: int | None, argv: Callable[[], list[str]], stdout: bool = False) -> None:
            """The forked child of this role, waiting for its command line, or one exec'd now:
            the same command line either way."""
            pf = forked.get((role, ident))
            if pf is not None:
                argvs[(role, ident)] = argv()
                self.children.append(Child(role, ident, *pf))
            else:
                self.children.append(_spawn(plan, role, ident, argv(), inherit_stdout=stdout))

        name = "monitor"
        try:
            start("monitor", None, self._monitor_argv, stdout=True)
            name = "clock"
            start("clock", None, self._clock_argv)
            if plan.world:
                name = "world"
                start("world", None, self._world_argv)
            for i in range(plan.scn.n):
                name = f"robot {i}"
                start("robot", i, lambda i=i: self._robot_argv(i))
            if self.prefork is not None:
                self.prefork.release(self.endpoint or "-", argvs)
        except OSError as e:  # EAGAIN/ENOMEM from fork (a process limit), EMFILE, ...: one line
            adopted = {(c.role, c.ident) for c in self.children}
            # the forked ones run already: shutdown() stops them with everyone else
            self.children += [Child(*key, *pf) for key, pf in forked.items() if key not in adopted]
            return RoleResult(
                EXIT_FAILED,
                f"cannot start {name}: {e.strerror or e} ({len(self.children)} of {total} processes "
                "were started; stopped them all)",
            )
        return self._supervise()

    def _child(self, key: str) -> Child:
        return next(c for c in self.children if c.key == key)

    def _supervise(self) -> RoleResult:
        t_launch = time.monotonic()
        last_rss = 0.0
        described = False
        while True:
            time.sleep(POLL_S)
            now = time.monotonic()
            if now - last_rss >= 1.0:
                for c in self.children:
                    if c.proc.poll() is None:
                        c.rss_peak_kib = max(c.rss_peak_kib, host.rss_peak_kib(c.proc.pid))
                        c.cpu_s = max(c.cpu_s, host.cpu_s(c.proc.pid))
                last_rss = now
            if self.sig.signum is not None:
                name = signal.Signals(self.sig.signum).name
                return RoleResult(128 + self.sig.signum, f"interrupted by {name}; stopped every process")
            started = self.t_first is not None
            if started and self.injector is not None:
                if not described:  # the shapes and cuts that hold from t = 0, once
                    described = True
                    for ev in self.plan.faults.describe():
                        if ev["t"] == 0 and ev["action"] in ("shape", "cut"):
                            self._record({**ev, "at": 0.0})
                self.injector.poll(time.monotonic() - self.t_first)
            monitor = self._child("monitor")
            for c in self.children:
                rc = c.proc.poll()
                if rc is None or c is monitor or c.fault_killed:
                    continue
                if rc != 0:
                    why = last_line(c.log_path)
                    reason = f"{c.name} (pid {c.proc.pid}) died: {describe_exit(rc)}"
                    if rc > 0 and why:
                        reason += f": {why}"
                    if self._may_restart(c):
                        self._restart(c, reason)
                        continue
                    _let_monitor_record(monitor)
                    return RoleResult(EXIT_FAILED, reason)
            rc = monitor.proc.poll()
            if rc is not None and not monitor.fault_killed:
                if rc != 0:
                    why = last_line(monitor.log_path)
                    return RoleResult(
                        EXIT_FAILED, f"monitor (pid {monitor.proc.pid}) {describe_exit(rc)}: {why}"
                    )
                return self._finish()
            if self._rejoining:
                self._rejoined()
            if started and self._clock_sub is not None and not self._keep_ticks:
                self._clock_sub.undeclare()  # only the start was wanted: no Python callback per tick
                self._clock_sub = None
            if not started and now - t_launch > self.start_timeout_s:
                return RoleResult(EXIT_FAILED, f"the swarm did not start within {self.start_timeout_s:g} s")
            if started and self.plan.mode == "realtime" and now - self.t_first > self.end_by_s:
                # a backstop: the clock's overrun and the monitor's waits end a run well before it
                return RoleResult(
                    EXIT_FAILED,
                    f"the run did not end within its {self.plan.scn.duration:g} s + {RUN_BACKSTOP_S:g} s; "
                    "stopped every process",
                )

    def _finish(self, wait_s: float = 5.0) -> RoleResult:
        """The monitor is done: the others have had the stop message and should exit 0."""
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in self.children):
            time.sleep(POLL_S)
        for c in self.children:
            rc = c.proc.poll()
            if rc is not None and rc != 0 and not c.fault_killed:
                return RoleResult(
                    EXIT_FAILED, f"{c.name} (pid {c.proc.pid}) {describe_exit(rc)}: {last_line(c.log_path)}"
                )
        if self.plan.faults is not None or self.plan.restart:
            self._add_to_summary()
        return RoleResult(0, f"run complete: {self.plan.out_dir}")

    # ---- summary.json: the faults' and restarts' keys

    def _add_to_summary(self) -> None:
        """summary.json += ``faults`` (records, link counters) and ``recovery`` (from the log)."""
        from fincoop_net.summary import update_summary

        extra: dict = {}
        if self.plan.restart:
            extra["restarts"] = self.restarts
        if self.plan.faults is not None:
            extra["faults"] = {
                "specs": [f.spec for f in self.plan.faults.faults],
                # the lead the robots planned with: the launcher's choice for a delay (docs/faults.md)
                "command_lead_ticks": self.plan.scn.command_lead(self.plan.mode),
                "events": self.events,
                "links": self.net.stats() if self.net is not None else {},
            }
            with contextlib.suppress(Exception):  # noqa: BLE001 -- a measurement must not fail the run
                extra["recovery"] = recovery_report(self.plan.out_dir, self.plan.scn)
        with contextlib.suppress(OSError):  # atomic: the monitor's summary stays whole if this fails
            update_summary(self.plan.out_dir, **extra)

    # ---- the end

    def shutdown(self, grace_s: float) -> None:
        for rj in self._rejoining.values():
            rj.close()
        if self.zygote is not None:
            self.zygote.close()  # no restart from now on
        for sub in [*self.subs, self._clock_sub]:
            if sub is not None:
                with contextlib.suppress(Exception):
                    sub.undeclare()
        for c in self.children:  # a stopped process would not act on SIGTERM
            if c.paused and c.proc.poll() is None:
                _group_signal(c, signal.SIGCONT)
        _stop_all(self.children, grace_s)
        if self.net is not None:
            self.net.close()
        if self.plan.faults is not None:
            with contextlib.suppress(Exception):
                self.fault_pub.undeclare()
        self.write_error = _write_processes(self.plan.out_dir, self.children, self.retired, self.endpoint)
