"""``fincoop run``: the whole swarm on this machine, one OS process per role, supervised.

The launcher plans the run (the scenario resolved once into the run directory's
scenario.toml), holds the Zenoh router, starts the monitor, clock, world and N robots as its
clients (forked, net/spawner.py, or exec'd), supervises them and wires in ``--fault``. What
ends a run, how a signal stops every child and why none is left behind: docs/runtime.md,
"Supervision"; faults: docs/faults.md, "How `fincoop run` wires them".
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fincoop_net.net import MODES, RoleResult, host, preload_role_scenario, spawner
from fincoop_net.net import messages as m
from fincoop_net.net.faults.events import FAULTS_FILE, encode_fault_event, fault_key
from fincoop_net.net.faults.inject import FaultInjector, ShapedNetwork, shaped_network
from fincoop_net.net.faults.plan import Action, FaultPlan
from fincoop_net.net.faults.recovery import recovery_report
from fincoop_net.net.options import ClockOptions, MonitorOptions, RobotOptions, RoleOptions, WorldOptions
from fincoop_net.net.session import (
    PARENT_ENV,
    TX_QUEUE_DATA,
    SessionError,
    make_config,
    open_local_router,
    open_session,
)

EXIT_FAILED = 1
EXIT_USAGE = 2
POLL_S = 0.05
FAULT_LEASE_MS = 2000  # with faults: a silent peer is declared gone after 2 s (docs/faults.md)
# with faults the monitor and the world wait this long for a restarted clock (seconds on a loaded host)
FAULT_CLOCK_GRACE_S = 30.0
# Realtime: a run still going this long after its duration is stopped (SIGTERM, a partial
# summary). It covers the clock's overrun (clock.OVERRUN_S) and the monitor's waits for late
# states after the stop (at most a minute, monitor.LAG_WAIT_MAX_S): a bound, not a schedule.
RUN_BACKSTOP_S = 90.0
CLIENT_CONF = "zenoh-client.json5"
PROCESSES_NAME = "processes.json"


@dataclass
class Child:
    role: str  # "monitor" | "clock" | "robot"
    ident: int | None
    proc: subprocess.Popen
    log_path: Path
    rss_peak_kib: int = 0
    cpu_s: float = 0.0  # last sample while alive
    expected_exit: bool = False  # we asked it to stop
    fault_killed: bool = False  # killed by a --fault: its death does not fail the run
    died_at: float = 0.0  # monotonic time of that kill
    paused: bool = False
    life: int = 0  # 0 for the first process of this role, 1 after a restart, ...

    @property
    def name(self) -> str:
        return self.role if self.ident is None else f"{self.role} {self.ident}"

    @property
    def key(self) -> str:
        return self.role if self.ident is None else f"{self.role}/{self.ident}"


@dataclass
class LaunchPlan:
    """Everything needed to start the children (built before any process exists)."""

    scn: object
    scenario_arg: str  # the run directory's scenario.toml: ``scn`` resolved, what every process loads
    robots: int | None  # None: the resolved file already holds the --robots/--duration overrides
    duration: float | None
    mode: str
    swarm: str
    out_dir: Path
    listen: tuple[str, ...] = ()
    progress: bool | None = None
    extra_env: dict[str, str] = field(default_factory=dict)
    faults: FaultPlan | None = None
    restart: tuple[str, ...] = ()  # roles restarted when they die (``--restart robots``)
    # ``fincoop ARGS`` run in this process (the CLI's entry): lets robots be pre-forked
    # (net/spawner.py); None: every robot is exec'd
    run_args: Callable[[list[str]], int] | None = None
    # join an existing Zenoh network instead of opening a router here (run -e / -c)
    connect: tuple[str, ...] = ()
    config: str | None = None
    # who moves the bodies (docs/plant.md): "world" the world role spawned here; "external" an
    # outside plant -- a bridge to real robots, another simulator -- that joins on ``listen``;
    # "self": no plant, every robot moves itself as a point (the plant-less runtime)
    plant: str = "world"
    # ROS 2 (docs/ros2.md): options every role gets (--ros2, --ros-distro, ...), and the
    # bridge's (--cmd-topic, ...) when ROS 2 robots are the plant (plant "ros2")
    ros: dict = field(default_factory=dict)
    ros_plant: dict = field(default_factory=dict)

    @property
    def world(self) -> bool:
        return self.plant in ("world", "ros2")  # the bridge to ROS 2 robots is the world role

    def options(self, cls: type[RoleOptions], endpoint: str, **kw) -> RoleOptions:
        """The options of a role process of this run (``cls``: RobotOptions, ...), joined to
        ``endpoint`` (the launcher's router), or to ``connect`` / ``config`` when given."""
        connect = self.connect or ((endpoint,) if endpoint else ())
        if self.config is not None:
            kw["config"] = self.config
        if cls is RobotOptions and self.plant == "self":
            kw["plant"] = "self"
        kw = {**self.ros, **kw}
        if cls is WorldOptions and self.plant == "ros2":
            kw.update(self.ros_plant, ros2_plant=True)
        return cls(scenario=self.scenario_arg, mode=self.mode, swarm=self.swarm, connect=connect, **kw)


def describe_exit(rc: int) -> str:
    """'exited with code 3' or 'killed by SIGKILL'."""
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exited with code {rc}"


def last_line(path: Path, limit: int = 200) -> str:
    """The last non-empty line of a child's log (its own one-line reason), shortened."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 4096))
            lines = [ln.strip() for ln in f.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][:limit] if lines else ""


# The lead covers the round trip plus this much jitter (and one tick): a command that reaches
# the plant after its tick stops the robot for it, and the ones planned on top of it too.
LEAD_JITTER_S = 0.02


def command_lead_ticks(delay_s: float, rate: float) -> int:
    """The command lead for links of ``delay_s`` each way (docs/plant.md): the pose goes out
    and the command comes back over the delayed link, so it lands 2 delay_s after its pose."""
    return math.ceil((2.0 * delay_s + LEAD_JITTER_S) * rate) + 1


def plan_run(
    scenario: str | None,
    *,
    robots: int | None = None,
    duration: float | None = None,
    mode: str = "realtime",
    out: str | Path | None = None,
    listen: tuple[str, ...] | list[str] = (),
    swarm: str | None = None,
    progress: bool | None = None,
    faults: tuple[str, ...] | list[str] = (),
    settings: tuple[str, ...] | list[str] = (),
    run_args: Callable[[list[str]], int] | None = None,
    connect: tuple[str, ...] | list[str] = (),
    config: str | None = None,
    plant: str = "world",
    force: bool = False,
    ros: dict | None = None,
    ros_plant: dict | None = None,
    restart: tuple[str, ...] | list[str] = (),
) -> LaunchPlan:
    """Check the inputs (raises ValueError/ScenarioError/FaultError with a one-line message),
    resolve the scenario once (file, --set, --robots, --duration) and write it into the run
    directory as ``scenario.toml``, the file every process of the run loads."""
    from fincoop_net.rundir import default_out_dir, prepare_out_dir, write_error_line
    from fincoop_net.scenario import ScenarioError, resolve, to_toml, with_lead
    from fincoop_net.summary import write_atomic

    if mode not in MODES:
        raise ValueError(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    for what in restart:
        if what not in RESTARTABLE:
            raise ValueError(f"--restart must be one of {', '.join(RESTARTABLE)}, got {what!r}")
    scn = resolve(scenario, robots=robots, duration=duration, settings=settings)
    swarm = m.check_swarm(swarm or scn.name)
    plan = FaultPlan.for_scenario(list(faults), scn) if faults else None
    world_keys = scn.raw.get("world", {})
    if (
        plan is not None
        and mode == "realtime"
        and "max_command_age_ticks" not in world_keys
        and "command_lead_ticks" not in world_keys
        and plan.max_added_delay_s() > 0
    ):
        # Commands cross a shaped link twice (pose out, command back): the robots plan each
        # one for the tick it will reach the plant by, from their predicted pose (docs/plant.md).
        lead = command_lead_ticks(plan.max_added_delay_s(), scn.rate)
        try:
            scn = with_lead(scn, lead)
        except ScenarioError as e:
            delay = plan.max_added_delay_s()
            why = f"{scn.label}: --fault: links of {delay:g} s need a command lead of {lead} ticks"
            raise ScenarioError([*e.errors, why]) from None
        plan = FaultPlan.for_scenario(list(faults), scn)
    if plan is not None:
        plan.check_mode(mode)
        if mode == "realtime":
            plan.check_schedule(scn.duration)
        if connect or config:
            raise ValueError("--fault needs the launcher's own router: not with --connect or --config")
    if config is not None and not Path(config).is_file():
        raise ValueError(f"--config {config}: no such file")
    # a malformed endpoint is the user's input (ConfigError, one line), found before anything
    # is created; one that parses but cannot be bound is found when the router opens
    for flag, eps in (("--listen", listen), ("--connect", connect)):
        for ep in eps:
            proto, _, addr = str(ep).partition("/")
            if not proto or not addr or not proto.isalnum() or any(ch.isspace() for ch in str(ep)):
                raise ValueError(
                    f"{flag} {ep!r}: a Zenoh endpoint is <protocol>/<address>, e.g. tcp/0.0.0.0:7447"
                )
    make_config("router", connect=list(connect), listen=list(listen))
    forked = plan is None and run_args is not None and os.environ.get(spawner.PREFORK_ENV, "1").strip() != "0"
    if plant not in PLANTS:
        raise ValueError(f"--plant must be one of {', '.join(PLANTS)}, got {plant!r}")
    ros, ros_plant = ros or {}, ros_plant or {}
    if plant == "ros2" or ros or ros_plant:
        from fincoop_net.net.ros2_plant import check_plan

        check_plan(scn, mode, plant, ros, ros_plant)  # one-line errors before anything starts
    # what the machine cannot hold at all (memory, tasks) before what it cannot serve in time
    problem = host.capacity_problem(
        scn.n, 3 if plant in ("world", "ros2") else 2, forked, host.measure_capacity()
    ) or host.rate_problem(scn.n, scn.rate, mode, host.machine_cores())
    if problem is not None:
        if not force:
            raise ValueError(problem)
        shown = problem.rsplit(" (", 1)[0]  # without the advice
        print(f"fincoop: warning: {shown} (--force: starting anyway)", file=sys.stderr)
    out_dir = prepare_out_dir(out if out else default_out_dir(scn.name))  # OutDirError: one line
    resolved = out_dir / SCENARIO_NAME
    try:
        write_atomic(resolved, to_toml(scn.raw, origin=scn.label))
    except OSError as e:
        raise ValueError(write_error_line(e, SCENARIO_NAME)) from None
    return LaunchPlan(
        scn, str(resolved), None, None, mode, swarm, out_dir, tuple(listen), progress, faults=plan,
        run_args=run_args, connect=tuple(connect), config=config, plant=plant, ros=ros, ros_plant=ros_plant,
        restart=tuple(restart),
    )  # fmt: skip


SCENARIO_NAME = "scenario.toml"
PLANTS = ("world", "external", "self", "ros2")
RESTARTABLE = ("robots",)
# --restart robots: a robot that dies is started again, at most this many times per robot
# (a robot that cannot live -- a bad host, a law that overflows -- fails the run as before)
MAX_RESTARTS = 20
# lockstep cannot go on without a robot: the clock waits this long for a restarted one
RESTART_REJOIN_WAIT_S = 15.0


def exec_argv(opts: RoleOptions) -> list[str]:
    """The command line that starts a role process with ``opts``."""
    return [sys.executable, "-m", "fincoop_net", *opts.to_argv()]


class _Signals:
    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, object] = {}

    def __enter__(self) -> _Signals:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handler)
        return self

    def _handler(self, signum: int, _frame: object) -> None:
        self.signum = signum

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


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


def run_swarm(plan: LaunchPlan, *, start_timeout_s: float | None = None, grace_s: float = 3.0) -> RoleResult:
    """Start router, monitor, clock and robots for ``plan``; supervise until the end."""
    out = plan.out_dir
    (out / "processes").mkdir(parents=True, exist_ok=True)
    launched_at = time.time()
    if start_timeout_s is None:
        start_timeout_s = 20.0 + 0.25 * plan.scn.n
    with _Signals() as sig:
        try:
            pre = _prefork(plan, launched_at)  # before the router: no Zenoh thread may exist at a fork
            zygote = _zygote(plan)
        except spawner.SpawnError as e:
            _undo_start(plan)
            return RoleResult(EXIT_FAILED, str(e))
        try:
            if plan.connect or plan.config:  # join the given network: no router of our own
                conf = make_config("client", plan.connect, plan.listen, config_file=plan.config)
                router, endpoint = open_session(conf, timeout_s=start_timeout_s), ""
            else:
                lease = FAULT_LEASE_MS if plan.faults else None
                router, endpoint = open_local_router(plan.listen, lease_ms=lease)
        except (SessionError, ValueError) as e:  # ValueError: a bad -c config (session.ConfigError)
            if pre is not None:
                pre.abort()
            if zygote is not None:
                zygote.close()
            _undo_start(plan)
            return RoleResult(EXIT_FAILED, str(e))
        with router:
            sup = _Supervisor(plan, router, endpoint, launched_at, sig, start_timeout_s)
            sup.prefork = pre  # released by sup.run once the other roles are spawned
            sup.zygote = zygote
            try:
                result = sup.run()
            finally:
                if pre is not None:
                    pre.cancel()  # never released (a failed start): the waiting robots exit
                sup.shutdown(grace_s)
                if not sup.children and not sup.retired:
                    _undo_start(plan)
    if result.code == 0 and sup.write_error:
        return RoleResult(EXIT_FAILED, sup.write_error)
    if result.code != 0:
        _name_first_failure(plan.out_dir, result.reason)
        if plan.restart:
            from fincoop_net.summary import update_summary

            with contextlib.suppress(OSError, ValueError):
                update_summary(plan.out_dir, restarts=sup.restarts)
        return result
    return _judged(plan.out_dir, result)


def _judged(out: Path, result: RoleResult) -> RoleResult:
    """A run that ran to its end but the summary's verdict calls failed (a contact, a body
    outside the workspace) exits non-zero, with the verdict's reasons as its line."""
    from fincoop_net.summary import read_summary

    s = read_summary(out) or {}
    if s.get("verdict") == "failed":
        return RoleResult(EXIT_FAILED, "run failed: " + "; ".join(s.get("verdict_reasons", [])))
    return result


def _name_first_failure(out: Path, reason: str) -> None:
    """summary.json's ``stop_reason`` is the launcher's: it saw the first failure (a child
    that died, a signal to the launcher) before it stopped the others, whose own reasons --
    the monitor's "stopped by signal 15" -- are the consequence. The monitor's stays beside it."""
    from fincoop_net.summary import read_summary, update_summary

    with contextlib.suppress(OSError, ValueError):
        s = read_summary(out)
        if s is not None and s.get("stop_reason") != reason:
            update_summary(out, stop_reason=reason, monitor_stop_reason=s.get("stop_reason"))


def _undo_start(plan: LaunchPlan) -> None:
    """A run that never started a process leaves nothing behind but the directory itself, so
    the same ``--out`` can be used again once the cause is fixed."""
    import shutil

    out = plan.out_dir
    shutil.rmtree(out / "processes", ignore_errors=True)
    for name in (SCENARIO_NAME, CLIENT_CONF, FAULTS_FILE, PROCESSES_NAME):
        with contextlib.suppress(OSError):
            (out / name).unlink()


def _prefork(plan: LaunchPlan, launched_at: float) -> spawner.Prefork | None:
    """The monitor, clock, world and robots forked from this process, already imported
    (net/spawner.py: no interpreter start and no imports per child, docs/runtime.md
    "Performance"), or None: then they are exec'd. Not with faults: their endpoints
    are the shapers', known only later. Their argvs are the exec'd ones without faults."""
    if plan.faults is not None or plan.run_args is None:
        return None
    env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1", **plan.extra_env}
    preload_role_scenario(plan.scenario_arg)  # once here, not once in every forked process
    if plan.ros.get("ros2") or plan.plant == "ros2":  # the ROS 2 types too (net/ros2_live.py)
        from fincoop_net.net.ros2_live import warm

        warm(plan.ros.get("ros_distro", "jazzy"), plan.ros.get("ros_domain", 0))
    slot = spawner.ENDPOINT_SLOT
    pre = spawner.prefork_robots(
        plan.scn.n,
        lambda i: exec_argv(plan.options(RobotOptions, slot, robot_id=i)),
        lambda i: plan.out_dir / "processes" / f"robot-{i}.log",
        env,
        plan.run_args,
    )
    if pre is None:
        return None
    roles = [
        ("monitor", _monitor_options(plan, slot, None, launched_at)),
        ("clock", _clock_options(plan, slot, None)),
    ]
    if plan.world:
        roles.append(("world", _world_options(plan, slot, None)))
    try:
        for role, opts in roles:
            log = plan.out_dir / "processes" / f"{role}.log"
            pre.fork(None, exec_argv(opts), log, env, role=role, keep_stdout=role == "monitor")
    except OSError as e:
        pre.abort()
        raise spawner.SpawnError(
            f"cannot start the {role}: {e.strerror or e} (every forked process stopped)"
        ) from None
    return pre


def _zygote(plan: LaunchPlan) -> spawner.Zygote | None:
    """With --restart robots, the zygote that forks restarted robots once this process runs
    Zenoh threads (net/spawner.py), made before the router; None where forking is not safe
    (they are exec'd then)."""
    if not plan.restart or plan.run_args is None or not spawner.can_prefork():
        return None
    preload_role_scenario(plan.scenario_arg)  # resolved once, here, for every restarted robot
    try:
        return spawner.Zygote(plan.run_args, lambda: _warm_robot(plan.scn))
    except OSError as e:
        raise spawner.SpawnError(f"cannot start the zygote: {e.strerror or e}") from None


def _warm_robot(scn) -> None:
    """In the zygote: the robot role's modules imported and one throw-away step taken, as
    every robot process does at its start (robot.run_robot), so the robots it forks skip it."""
    import copy

    from fincoop_net.core.agent import tick_of
    from fincoop_net.core.controller import Controller
    from fincoop_net.net import robot  # noqa: F401 -- imported for the forked robots

    copy.deepcopy(Controller.from_scenario(scn, 0).agent).act(tick_of(scn, 0), {})


def _monitor_options(
    plan: LaunchPlan, endpoint: str, config: str | None, launched_at: float, resume: bool = False
) -> MonitorOptions:
    """The monitor's options for this run, forked or exec'd (``resume``: a restarted one)."""
    kw: dict = {}
    if plan.faults is not None:
        # records wait for states as late as the planned delay; a restarted clock is waited for
        kw = {"window": max(0.5, plan.faults.max_added_delay_s() + 0.5), "clock_grace": FAULT_CLOCK_GRACE_S}
        kw["faults"] = tuple(f.spec for f in plan.faults.faults)  # what its fault records can be
    return plan.options(
        MonitorOptions, endpoint, config=config, out=str(plan.out_dir), table=False,
        processes=(f"launcher={os.getpid()}",), launched_at=launched_at, progress=plan.progress,
        resume=resume, **kw,
    )  # fmt: skip


def _world_options(plan: LaunchPlan, endpoint: str, config: str | None) -> WorldOptions:
    """The world's options for this run, forked or exec'd: with faults, a restarted clock is
    waited for as the monitor waits for it."""
    kw = {"clock_grace": FAULT_CLOCK_GRACE_S} if plan.faults is not None else {}
    return plan.options(WorldOptions, endpoint, config=config, **kw)


def _clock_options(plan: LaunchPlan, endpoint: str, config: str | None, **kw) -> ClockOptions:
    """The clock's options for this run, forked or exec'd."""
    fp = plan.faults
    if fp is not None and plan.mode == "lockstep":
        kw["rejoin_wait"] = min(1e5, max(10.0, fp.longest_outage_s() + 10.0))
    if "robots" in plan.restart and plan.mode == "lockstep":
        kw["rejoin_wait"] = max(kw.get("rejoin_wait", 0.0), RESTART_REJOIN_WAIT_S)
    return plan.options(ClockOptions, endpoint, config=config, **kw)


def _spawn(
    plan: LaunchPlan, role: str, ident: int | None, argv: list[str], inherit_stdout: bool, life: int = 0
) -> Child:
    name = role if ident is None else f"{role}-{ident}"
    if life:
        name += f".{life}"  # a restarted process keeps its predecessor's log
    log_path = plan.out_dir / "processes" / f"{name}.log"
    env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1", **plan.extra_env}
    with open(log_path, "wb") as err:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=None if inherit_stdout else subprocess.DEVNULL,
            stderr=err,
            env=env,
            process_group=0,  # our own Ctrl-C handling decides the shutdown order
            close_fds=True,
        )
    return Child(role, ident, proc, log_path, life=life)


class _Supervisor:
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

    def _state_cb(self, i: int):
        ring = self.last_state.setdefault(i, deque(maxlen=4))

        def cb(sample) -> None:
            ring.append(sample.payload.to_bytes())

        return cb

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
        total = 2 + plan.world + plan.scn.n

        def start(role: str, ident: int | None, argv: Callable[[], list[str]], stdout: bool = False) -> None:
            """The forked child of this role, waiting for its endpoint, or one exec'd now."""
            pf = forked.get((role, ident))
            if pf is not None:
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
                self.prefork.release(self.endpoint or "-")  # "-": no slot to fill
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

    # ---- --restart robots

    def _may_restart(self, c: Child) -> bool:
        """A robot that died on its own is restarted while the run goes on (its clock is up)."""
        if c.role != "robot" or "robots" not in self.plan.restart or c.expected_exit:
            return False
        clock = self._child("clock")
        if clock.proc.poll() is not None or self.sig.signum is not None:
            return False  # the run is ending: its robots end too
        return sum(r["robot"] == c.ident for r in self.restarts) < MAX_RESTARTS

    def _restart(self, c: Child, reason: str) -> None:
        """Start robot ``c.ident`` again (exec'd: forking a process with Zenoh threads is not
        safe). It asks the swarm for its newest state and goes on from there (robot.py,
        ``rejoin.last_state_in_swarm``; docs/runtime.md, "Restarts"); the world holds its body still
        meanwhile (no command: stopped)."""
        now = time.monotonic()
        t_run = None if self.t_first is None else round(now - self.t_first, 3)
        rec = {"robot": c.ident, "old_pid": c.proc.pid, "died": reason, "at_s": t_run}
        old = self._rejoining.pop(c.ident, None)
        if old is not None:  # it died again before it rejoined
            old.close()
        zygote = self.zygote
        new = None
        if zygote is not None:
            log_path = self.plan.out_dir / "processes" / f"robot-{c.ident}.{c.life + 1}.log"
            env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1", **self.plan.extra_env}
            try:
                proc = zygote.spawn(self._robot_argv(c.ident), log_path, env, f"robot-{c.ident}")
                new = Child("robot", c.ident, proc, log_path, life=c.life + 1)
            except OSError as e:  # exec'd instead: slower, but the run goes on
                print(f"fincoop: warning: {e}; robot {c.ident} exec'd instead", file=sys.stderr)
        if new is None:
            new = _spawn(self.plan, "robot", c.ident, self._robot_argv(c.ident), False, life=c.life + 1)
        self.retired.append(c)
        self.children[self.children.index(c)] = new
        rec |= {"pid": new.proc.pid, "life": new.life, "rejoined_s": None, "rejoin_tick": None}
        self.restarts.append(rec)
        self._rejoining[c.ident] = _Rejoin(self.router, self.plan.swarm, c.ident, rec, now)
        print(f"fincoop: warning: {reason}; restarted it (pid {new.proc.pid})", file=sys.stderr)

    def _rejoined(self) -> None:
        for i, rj in list(self._rejoining.items()):
            if rj.acted_at is not None:
                rj.rec["rejoined_s"] = round(rj.acted_at - rj.died_at, 3)
                rj.rec["rejoin_tick"] = rj.acted_k
                rj.close()
                del self._rejoining[i]

    # ---- faults

    def _record(self, ev: dict) -> None:
        """One fault record: numbered, stamped, kept, written to faults.jsonl, published."""
        ev = {"wall": time.time(), **ev, "seq": len(self.events)}
        kind, _, rest = str(ev.get("target", "")).partition("/")
        if kind in ("robot", "access") and rest.isdigit():
            ev["robot"] = int(rest)  # replay labels the mark with it
        self.events.append(ev)
        try:
            payload = encode_fault_event(ev)
        except ValueError as e:
            keep = ("seq", "wall", "t", "at", "fault", "action", "target")
            ev = {k: ev[k] for k in keep} | {"error": str(e)}
            payload = encode_fault_event(ev)
        with contextlib.suppress(OSError), open(self.plan.out_dir / FAULTS_FILE, "ab") as f:
            f.write(payload + b"\n")
        with contextlib.suppress(Exception):  # noqa: BLE001 -- a lost record is in faults.jsonl
            self.fault_pub.put(payload)

    def on_process(self, a: Action) -> dict:
        """A process fault (called by the injector): returns details for its record."""
        c = self._child(a.target)
        if a.kind == "pause":
            _group_signal(c, signal.SIGSTOP)
            c.paused = True
            return {"pid": c.proc.pid}
        if a.kind == "resume":
            _group_signal(c, signal.SIGCONT)
            c.paused = False
            return {"pid": c.proc.pid}
        if a.kind == "kill":
            if c.proc.poll() is not None:
                raise RuntimeError(f"{c.name} is not running")
            self._kill(c)
            return {"pid": c.proc.pid}
        if a.kind != "restart":
            raise ValueError(f"unknown process action {a.kind!r}")
        old_pid = c.proc.pid
        if c.proc.poll() is None:
            self._kill(c)
        detail: dict = {"old_pid": old_pid}
        if c.role == "robot":
            # its last states may still be on their way through a shaper: let them arrive
            time.sleep(max(0.0, c.died_at + self.plan.faults.max_added_delay_s() + 0.1 - time.monotonic()))
            state = self._last_state(c.ident)
            kw = {}
            if state is not None:
                kw = {"start": f"{state.pos[0]!r},{state.pos[1]!r}", "start_tick": state.k}
                if self.plan.mode == "lockstep":  # the step's v_prev: lockstep goes on bit for bit
                    kw["start_vel"] = f"{state.vel[0]!r},{state.vel[1]!r}"
                detail |= {"start": list(state.pos), "start_tick": state.k}
            argv = self._robot_argv(c.ident, **kw)
            inherit = False
        elif c.role == "clock":
            tick = self._decode_tick(self.last_tick)
            first = self._decode_tick(self.first_tick)
            kw = {}
            if tick is not None:
                kw["resume_tick"] = tick.k
                detail["resume_after_tick"] = tick.k
            if first is not None:
                kw["t0_wall"] = first.sent
            argv = self._clock_argv(**kw)
            inherit = False
        else:
            argv = self._monitor_argv(resume=True)
            inherit = True
        new = _spawn(self.plan, c.role, c.ident, argv, inherit, life=c.life + 1)
        self.retired.append(c)
        self.children[self.children.index(c)] = new
        detail["pid"] = new.proc.pid
        return detail

    def _kill(self, c: Child) -> None:
        c.fault_killed = True
        c.expected_exit = True
        with contextlib.suppress(ProcessLookupError):
            c.proc.send_signal(signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.proc.wait(timeout=5)
        c.died_at = time.monotonic()

    def _last_state(self, i: int) -> m.StateMsg | None:
        """Robot i's state of the highest tick among the last ones it sent."""
        best = None
        for payload in list(self.last_state.get(i, ())):
            try:
                msg = m.decode_state(payload, i, self.plan.swarm)
            except m.BadMessage:
                continue
            if isinstance(msg, m.StateMsg) and (best is None or msg.k > best.k):
                best = msg
        return best

    def _decode_tick(self, payload: bytes | None) -> m.TickMsg | None:
        if payload is None:
            return None
        try:
            msg = m.decode_clock(payload, self.plan.swarm)
        except m.BadMessage:
            return None
        return msg if isinstance(msg, m.TickMsg) else None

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


class _Rejoin:
    """A restarted robot, until it acts again: its state key heard on the launcher's router
    (only for this long). Its first state is the one it resumed from; the first state of a
    later tick is the rejoin."""

    def __init__(self, router, swarm: str, i: int, rec: dict, died_at: float) -> None:
        self.rec, self.died_at = rec, died_at
        self.first_k: int | None = None
        self.acted_at: float | None = None
        self.acted_k: int | None = None
        self.swarm, self.i = swarm, i
        self.sub = router.declare_subscriber(m.state_key(swarm, i), self._on_state)

    def _on_state(self, sample) -> None:
        if self.acted_at is not None:
            return
        try:
            msg = m.decode_state(sample.payload.to_bytes(), self.i, self.swarm)
        except m.BadMessage:
            return
        if not isinstance(msg, m.StateMsg):
            return
        if self.first_k is None:
            self.first_k = msg.k
        elif msg.k > self.first_k:
            self.acted_k, self.acted_at = msg.k, time.monotonic()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.sub.undeclare()


def _group_signal(c: Child, signum: int) -> None:
    """Signal a child's process group (its pgid is its pid: ``process_group=0``)."""
    if c.proc.poll() is not None:
        raise RuntimeError(f"{c.name} is not running")
    os.killpg(c.proc.pid, signum)


def _let_monitor_record(monitor: Child, wait_s: float = 0.5) -> None:
    """Give the monitor a moment to log the death (liveliness 'left' event) before stopping."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and monitor.proc.poll() is None:
        time.sleep(POLL_S)


# After its SIGTERM the monitor may take longer than the others: it writes the records it
# holds and summary.json (an overloaded run's backlog, on a starved core), and that file is
# the run's result. Still bounded: SIGKILL after this.
MONITOR_GRACE_S = 10.0


def _stop_all(children: list[Child], grace_s: float) -> None:
    """SIGTERM the clock first (its stop message ends everyone cleanly), then the rest, then
    SIGKILL whatever is left after ``grace_s`` (the monitor: MONITOR_GRACE_S); reap every child."""
    live = [c for c in children if c.proc.poll() is None]
    if not live:
        return
    order = sorted(live, key=lambda c: {"clock": 0, "world": 1, "robot": 1, "monitor": 2}[c.role])
    for c in order:
        if c.role == "clock":
            _signal(c, signal.SIGTERM)
    _wait(live, min(1.0, grace_s))
    for c in order:
        if c.proc.poll() is None and c.role != "clock":  # the clock has had its SIGTERM
            _signal(c, signal.SIGTERM)
    _wait(live, grace_s)
    for c in live:
        if c.proc.poll() is None and c.role != "monitor":
            _signal(c, signal.SIGKILL)
    _wait(live, max(0.0, MONITOR_GRACE_S - grace_s))
    for c in live:
        if c.proc.poll() is None:
            _signal(c, signal.SIGKILL)
    for c in live:
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.proc.wait(timeout=5)


def _signal(c: Child, signum: int) -> None:
    c.expected_exit = True
    with contextlib.suppress(ProcessLookupError):
        c.proc.send_signal(signum)  # Popen checks the pid was not reaped: never a stranger


def _wait(children: list[Child], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(c.proc.poll() is None for c in children):
        time.sleep(POLL_S)


def _write_processes(out: Path, children: list[Child], retired: list[Child], endpoint: str) -> str | None:
    """processes.json, atomically (whole or absent); the one line if it could not be written."""
    info = {
        "router": {"pid": os.getpid(), "endpoint": endpoint},
        **{
            (c.key if c in children else f"{c.key}#{c.life}"): {
                "pid": c.proc.pid,
                "exit": c.proc.returncode,
                "stopped_by_launcher": c.expected_exit,
                "rss_peak_mib": round(c.rss_peak_kib / 1024, 1),
                "cpu_s_sampled": round(c.cpu_s, 2),
                **({"killed_by_fault": True} if c.fault_killed else {}),
            }
            for c in [*retired, *children]
        },
    }
    from fincoop_net.rundir import write_error_line
    from fincoop_net.summary import write_atomic

    try:
        write_atomic(out / PROCESSES_NAME, json.dumps(info, indent=2) + "\n")
    except OSError as e:
        return write_error_line(e, PROCESSES_NAME)
    return None
