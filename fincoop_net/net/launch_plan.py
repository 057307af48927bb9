"""The plan of a ``fincoop run`` (``plan_run``): every input checked, the scenario resolved once
into the run directory's scenario.toml, the command lead a ``--fault`` delay needs, and the
options each role process gets -- all before any process exists.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fincoop_net.net import MODES, host, spawner
from fincoop_net.net import messages as m
from fincoop_net.net.faults.plan import FaultPlan
from fincoop_net.net.options import ClockOptions, MonitorOptions, RobotOptions, RoleOptions, WorldOptions
from fincoop_net.net.session import make_config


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


# The lead covers the round trip plus this much jitter (and one tick): a command that reaches
# the plant after its tick stops the robot for it, and the ones planned on top of it too.
LEAD_JITTER_S = 0.02


def command_lead_ticks(delay_s: float, rate: float) -> int:
    """The command lead of a run whose robots' links add ``delay_s`` to what they send
    (docs/faults.md): the pose reaches a robot at once and its command crosses the shaped
    link once, so it lands delay_s after its pose. Links delayed both ways (a real network)
    need the round trip instead: ``world.command_lead_ticks`` from the measured one
    (docs/model.md §10)."""
    return math.ceil(round((delay_s + LEAD_JITTER_S) * rate, 9)) + 1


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
        # Commands cross a shaped link (a robot's own, up): the robots plan each one for the
        # tick it will reach the plant by, from their predicted pose (docs/plant.md).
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
    forked = run_args is not None and os.environ.get(spawner.PREFORK_ENV, "1").strip() != "0"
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
# with faults the monitor and the world wait this long for a restarted clock (seconds on a loaded host)
FAULT_CLOCK_GRACE_S = 30.0
# lockstep cannot go on without a robot: the clock waits this long for a restarted one
RESTART_REJOIN_WAIT_S = 15.0


def exec_argv(opts: RoleOptions) -> list[str]:
    """The command line that starts a role process with ``opts``."""
    return [sys.executable, "-m", "fincoop_net", *opts.to_argv()]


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
