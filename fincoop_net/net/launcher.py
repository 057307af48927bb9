"""``fincoop run``: the whole swarm on this machine, one OS process per role, supervised.

The launcher plans the run (net/launch_plan.py: the scenario resolved once into the run
directory's scenario.toml), holds the Zenoh router, starts the monitor, clock, world and N
robots as its clients (forked, net/spawner.py, or exec'd; net/children.py), supervises them
(net/supervisor.py, with its restarts and fault wiring) and wires in ``--fault``. What ends a
run, how a signal stops every child and why none is left behind: docs/runtime.md,
"Supervision"; faults: docs/faults.md, "How `fincoop run` wires them".
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

from fincoop_net.net import RoleResult, preload_role_scenario, spawner
from fincoop_net.net.children import PROCESSES_NAME
from fincoop_net.net.faults.events import FAULTS_FILE
from fincoop_net.net.launch_plan import (
    SCENARIO_NAME,
    LaunchPlan,
    _clock_options,
    _monitor_options,
    _world_options,
    command_lead_ticks,
    exec_argv,
    plan_run,
)
from fincoop_net.net.options import RobotOptions
from fincoop_net.net.session import PARENT_ENV, SessionError, make_config, open_local_router, open_session
from fincoop_net.net.supervisor import CLIENT_CONF, EXIT_FAILED, FAULT_LEASE_MS, _Supervisor

# the face of ``fincoop run``: plan, then run (what the CLI, scripts and tests import from here)
__all__ = [
    "EXIT_FAILED",
    "EXIT_USAGE",
    "SCENARIO_NAME",
    "LaunchPlan",
    "command_lead_ticks",
    "plan_run",
    "run_swarm",
]

EXIT_USAGE = 2
# the --fault kinds that start a role process again while the run goes on
RESTART_FAULTS = frozenset({"restart", "clock-restart", "monitor-restart"})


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


def run_swarm(plan: LaunchPlan, *, start_timeout_s: float | None = None, grace_s: float = 3.0) -> RoleResult:
    """Start router, monitor, clock and robots for ``plan``; supervise until the end."""
    out = plan.out_dir
    (out / "processes").mkdir(parents=True, exist_ok=True)
    launched_at = time.time()
    with _Signals() as sig:
        try:
            pre = _prefork(plan, launched_at)  # before the router: no Zenoh thread may exist at a fork
            zygote = _zygote(plan)
        except spawner.SpawnError as e:
            _undo_start(plan)
            return RoleResult(EXIT_FAILED, str(e))
        if start_timeout_s is None:
            start_timeout_s = start_window_s(plan.scn.n, forked=pre is not None)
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


def start_window_s(n_robots: int, *, forked: bool) -> float:
    """How long the launcher waits for the first tick. A forked robot is already imported;
    an exec'd one (``FINCOOP_PREFORK=0``, or a launcher that could not fork) starts an
    interpreter and imports numpy and Zenoh, about a CPU-second each, and the robots share
    the cores."""
    return 20.0 + (0.25 if forked else 1.5) * n_robots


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
    "Performance"), or None: then they are exec'd. The argvs they are forked with are what
    ``ps`` shows while they wait; each is released with its own exec'd command line
    (_Supervisor.run: under ``--fault`` a robot's endpoint is its shaper's, known only once
    the router is up)."""
    if plan.run_args is None:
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
    """With --restart robots or a --fault that starts a role again (restart, clock-restart,
    monitor-restart), the zygote that forks those roles once this process runs Zenoh threads
    (net/spawner.py), made before the router; None where forking is not safe (they are
    exec'd then)."""
    restarts = plan.faults is not None and bool(plan.faults.kinds() & RESTART_FAULTS)
    if not (plan.restart or restarts) or plan.run_args is None or not spawner.can_prefork():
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
