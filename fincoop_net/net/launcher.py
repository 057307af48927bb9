"""``fincoop run``: the whole swarm on this machine, one OS process per role, supervised.

The launcher holds the Zenoh **router** (a Python session in router mode on a free
loopback port, plus any ``--listen`` endpoint for outside sessions) and starts, as
children, ``python -m fincoop_net monitor``, ``... clock`` and N ``... robot`` processes
that connect to it as clients. Supervision rules (docs/runtime.md):

- the run succeeds when the monitor exits 0 (it has written summary.json) and every
  other child exits 0 after the clock's stop message;
- any child that dies (non-zero exit or a signal) fails the run: the launcher names it
  ("robot 3 (pid 1234) died: killed by SIGKILL"), lets the monitor record what it can,
  and stops the others;
- SIGINT/SIGTERM to the launcher stop every child: SIGTERM first (each role shuts down
  cleanly: the monitor writes its log end and a partial summary), SIGKILL after
  ``grace_s``;
- children ask Linux for SIGKILL when the launcher dies (PR_SET_PDEATHSIG), so even a
  SIGKILLed launcher leaves no orphan. Each child has its own process group, so a
  terminal's Ctrl-C reaches only the launcher, which then stops them in order.

Each child's stderr goes to ``<run dir>/processes/<role>.log``; ``processes.json`` records
pid, exit status and peak RSS of every child.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from fincoop_net.net import MODES, RoleResult
from fincoop_net.net import messages as m
from fincoop_net.net.session import PARENT_ENV, SessionError, open_local_router

EXIT_FAILED = 1
EXIT_USAGE = 2
POLL_S = 0.05


@dataclass
class Child:
    role: str  # "monitor" | "clock" | "robot"
    ident: int | None
    proc: subprocess.Popen
    log_path: Path
    rss_peak_kib: int = 0
    cpu_s: float = 0.0  # last sample while alive
    expected_exit: bool = False  # we asked it to stop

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
    scenario_arg: str
    robots: int | None
    duration: float | None
    mode: str
    swarm: str
    out_dir: Path
    listen: tuple[str, ...] = ()
    progress: bool | None = None
    extra_env: dict[str, str] = field(default_factory=dict)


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


def _rss_peak_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (/proc/<pid>/stat fields 14, 15)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        fields = stat[stat.rindex(")") + 2 :].split()
        return (int(fields[11]) + int(fields[12])) / _TICKS_PER_S
    except (OSError, ValueError, IndexError):
        return 0.0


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
) -> LaunchPlan:
    """Check the inputs (raises ValueError/ScenarioError with a one-line message)."""
    from fincoop_net.rundir import default_out_dir
    from fincoop_net.scenario import DEFAULT_SCENARIO, load, with_overrides

    if mode not in MODES:
        raise ValueError(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    scenario_arg = scenario or DEFAULT_SCENARIO
    scn = load(scenario_arg)
    if robots is not None or duration is not None:
        scn = with_overrides(scn, robots=robots, duration=duration)
    swarm = m.check_swarm(swarm or scn.name)
    out_dir = Path(out) if out else default_out_dir(scn.name)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise ValueError(f"--out {out_dir}: directory exists and is not empty")
    return LaunchPlan(scn, scenario_arg, robots, duration, mode, swarm, out_dir, tuple(listen), progress)


def _role_argv(plan: LaunchPlan, role: str, endpoint: str) -> list[str]:
    argv = [sys.executable, "-m", "fincoop_net", role, "--scenario", plan.scenario_arg, "--mode", plan.mode]
    argv += ["--swarm", plan.swarm, "--connect", endpoint]
    if plan.robots is not None:
        argv += ["--robots", str(plan.robots)]
    if plan.duration is not None:
        argv += ["--duration", repr(float(plan.duration))]
    return argv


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
    if start_timeout_s is None:
        start_timeout_s = 20.0 + 0.25 * plan.scn.n
    children: list[Child] = []
    with _Signals() as sig:
        try:
            router, endpoint = open_local_router(plan.listen)
        except SessionError as e:
            return RoleResult(EXIT_FAILED, str(e))
        with router:
            started = []
            clock_sub = router.declare_subscriber(
                m.clock_key(plan.swarm), lambda s: started.append(time.monotonic()) if not started else None
            )
            try:
                result = _launch_and_supervise(
                    plan, endpoint, launched_at, children, sig, started, clock_sub, start_timeout_s
                )
            finally:
                _stop_all(children, grace_s)
                _write_processes(out, children, endpoint)
    return result


def _spawn(plan: LaunchPlan, role: str, ident: int | None, argv: list[str], inherit_stdout: bool) -> Child:
    name = role if ident is None else f"{role}-{ident}"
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
    return Child(role, ident, proc, log_path)


def _launch_and_supervise(
    plan, endpoint, launched_at, children, sig, started, clock_sub, start_timeout_s
) -> RoleResult:
    scn = plan.scn
    mon_argv = _role_argv(plan, "monitor", endpoint) + ["--out", str(plan.out_dir), "--no-table"]
    mon_argv += ["--process", f"launcher={os.getpid()}", "--launched-at", repr(launched_at)]
    if plan.progress is not None:
        mon_argv.append("--progress" if plan.progress else "--no-progress")
    children.append(_spawn(plan, "monitor", None, mon_argv, inherit_stdout=True))
    children.append(_spawn(plan, "clock", None, _role_argv(plan, "clock", endpoint), False))
    for i in range(scn.n):
        argv = _role_argv(plan, "robot", endpoint) + ["--id", str(i)]
        children.append(_spawn(plan, "robot", i, argv, False))
    t_launch = time.monotonic()
    monitor = children[0]
    last_rss = 0.0
    while True:
        time.sleep(POLL_S)
        now = time.monotonic()
        if now - last_rss >= 1.0:
            for c in children:
                if c.proc.poll() is None:
                    c.rss_peak_kib = max(c.rss_peak_kib, _rss_peak_kib(c.proc.pid))
                    c.cpu_s = max(c.cpu_s, _cpu_s(c.proc.pid))
            last_rss = now
        if sig.signum is not None:
            name = signal.Signals(sig.signum).name
            return RoleResult(128 + sig.signum, f"interrupted by {name}; stopped every process")
        for c in children:
            rc = c.proc.poll()
            if rc is None or c is monitor:
                continue
            if rc != 0:
                why = last_line(c.log_path)
                reason = f"{c.name} (pid {c.proc.pid}) died: {describe_exit(rc)}"
                if rc > 0 and why:
                    reason += f": {why}"
                _let_monitor_record(monitor)
                return RoleResult(EXIT_FAILED, reason)
        rc = monitor.proc.poll()
        if rc is not None:
            if rc != 0:
                why = last_line(monitor.log_path)
                return RoleResult(EXIT_FAILED, f"monitor (pid {monitor.proc.pid}) {describe_exit(rc)}: {why}")
            return _finish(children, plan)
        if started and clock_sub is not None:
            clock_sub.undeclare()  # only the start was wanted: no Python callback per tick
            clock_sub = None
        if not started and now - t_launch > start_timeout_s:
            return RoleResult(EXIT_FAILED, f"the swarm did not start within {start_timeout_s:g} s")


def _let_monitor_record(monitor: Child, wait_s: float = 0.5) -> None:
    """Give the monitor a moment to log the death (liveliness 'left' event) before stopping."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and monitor.proc.poll() is None:
        time.sleep(POLL_S)


def _finish(children: list[Child], plan: LaunchPlan, wait_s: float = 5.0) -> RoleResult:
    """The monitor is done: the others have had the stop message and should exit 0."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and any(c.proc.poll() is None for c in children):
        time.sleep(POLL_S)
    for c in children:
        rc = c.proc.poll()
        if rc is not None and rc != 0:
            return RoleResult(
                EXIT_FAILED, f"{c.name} (pid {c.proc.pid}) {describe_exit(rc)}: {last_line(c.log_path)}"
            )
    return RoleResult(0, f"run complete: {plan.out_dir}")


def _stop_all(children: list[Child], grace_s: float) -> None:
    """SIGTERM the clock first (its stop message ends everyone cleanly), then the rest, then
    SIGKILL whatever is left after ``grace_s``; reap every child."""
    live = [c for c in children if c.proc.poll() is None]
    if not live:
        return
    order = sorted(live, key=lambda c: {"clock": 0, "robot": 1, "monitor": 2}[c.role])
    for c in order:
        if c.role == "clock":
            _signal(c, signal.SIGTERM)
    _wait(live, min(1.0, grace_s))
    for c in order:
        if c.proc.poll() is None:
            _signal(c, signal.SIGTERM)
    _wait(live, grace_s)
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


def _write_processes(out: Path, children: list[Child], endpoint: str) -> None:
    info = {
        "router": {"pid": os.getpid(), "endpoint": endpoint},
        **{
            c.key: {
                "pid": c.proc.pid,
                "exit": c.proc.returncode,
                "stopped_by_launcher": c.expected_exit,
                "rss_peak_mib": round(c.rss_peak_kib / 1024, 1),
                "cpu_s_sampled": round(c.cpu_s, 2),
            }
            for c in children
        },
    }
    with contextlib.suppress(OSError):
        (out / "processes.json").write_text(json.dumps(info, indent=2) + "\n")
