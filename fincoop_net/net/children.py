"""The launcher's child processes: how one is started (its own process group, its log),
signalled, stopped in order (the clock first) and recorded in processes.json
(docs/runtime.md, "Supervision").
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from fincoop_net.net.launch_plan import LaunchPlan
from fincoop_net.net.session import PARENT_ENV

POLL_S = 0.05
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
