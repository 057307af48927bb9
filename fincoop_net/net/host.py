"""What this machine can hold and what a process uses, read from /proc: peak RSS, CPU time,
free memory and tasks, and the up-front load, rate and capacity checks of ``fincoop run``."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass


def rss_peak_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (/proc/<pid>/stat fields 14, 15)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        fields = stat[stat.rindex(")") + 2 :].split()
        return (int(fields[11]) + int(fields[12])) / _TICKS_PER_S
    except (OSError, ValueError, IndexError):
        return 0.0


# CPU one robot process spends per realtime tick, and the fixed cost of the router, clock
# and monitor per tick and robot: estimates rounded up from the measurements in
# docs/runtime.md ("The floor of Zenoh itself"); Zenoh's messaging, not the law, dominates them.
CPU_PER_ROBOT_TICK_S = 0.6e-3
CPU_SHARED_PER_ROBOT_TICK_S = 0.15e-3
BUSY_FRACTION = 0.7  # beyond this share of the cores, stalls of the machine become misses


def load_warning(n: int, rate: float, mode: str, cores: int | None) -> str | None:
    """A one-line warning when a realtime run of ``n`` robot processes at ``rate`` Hz will
    likely not keep up on ``cores`` cores (a lockstep run only takes longer: None)."""
    if mode != "realtime" or not cores:
        return None
    need = n * rate * (CPU_PER_ROBOT_TICK_S + CPU_SHARED_PER_ROBOT_TICK_S)
    if need <= BUSY_FRACTION * cores:
        return None
    return (
        f"{n} robot processes at {rate:g} Hz need about {need:.1f} CPU-seconds per second "
        f"(~{1e3 * CPU_PER_ROBOT_TICK_S:.1f} ms per robot-tick, the project's estimate); this machine "
        f"has {cores} cores: expect missed ticks (a lower rate, fewer robots, or --mode lockstep)"
    )


# A realtime run is refused (one line, exit 2; --force runs it anyway) when the machine cannot
# serve its clock at all: one robot process alone needs more than a core (its robot-tick costs
# more than the period), or the swarm needs more than this many times the cores. Beyond that
# nearly every tick is missed, and the run only piles up backlogs until its overrun stops it.
REFUSE_FACTOR = 10.0


def rate_problem(n: int, rate: float, mode: str, cores: int | None) -> str | None:
    """One line when a realtime run of ``n`` robots at ``rate`` Hz is beyond what ``cores``
    cores can serve (``load_warning``'s estimate, far past its threshold); else None."""
    if mode != "realtime":
        return None
    per_robot = rate * CPU_PER_ROBOT_TICK_S
    need = n * rate * (CPU_PER_ROBOT_TICK_S + CPU_SHARED_PER_ROBOT_TICK_S)
    if per_robot < 1.0 and (not cores or need <= REFUSE_FACTOR * cores):
        return None
    why = (
        f"each robot process needs ~{per_robot:.3g} CPU-seconds per second "
        f"(~{1e3 * CPU_PER_ROBOT_TICK_S:.1f} ms per tick, the project's estimate), more than one core"
        if per_robot >= 1.0
        else f"{n} robot processes need about {need:.1f} CPU-seconds per second, {need / cores:.0f}x this "
        f"machine's {cores} cores"
    )
    return (
        f"a realtime clock at {rate:g} Hz is more than this machine can serve: {why} "
        "(a lower rate, fewer robots, --mode lockstep, or --force)"
    )


def machine_cores() -> int | None:
    """The cores this process may run on (its affinity), or None when it cannot tell."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count()


# Memory and tasks one process of a run needs, for the up-front check (``capacity_problem``).
# A forked robot shares the launcher's imported pages and owns what it writes after the fork:
# 14.6-14.8 MB private memory and 2 threads per robot of ``fincoop run paper-ring5`` (realtime,
# 20 Hz), read with ``grep -E 'Private_Dirty' /proc/<pid>/smaps_rollup`` and the ``Threads:``
# line of ``/proc/<pid>/status``. An exec'd role (monitor, clock, world, an exec'd robot) costs
# the launcher's own private memory, measured at start, plus its Zenoh session's runtime:
# 53-57 MB private and 10-12 threads for the monitor, clock and world of the same run.
FORKED_ROBOT_KIB = 16 * 1024
FORKED_ROBOT_TASKS = 3
SESSION_KIB = 32 * 1024
EXEC_TASKS = 12
LAUNCHER_TASKS = 16  # its own threads plus the router's
MEMORY_SHARE = 0.9  # of MemAvailable: the rest is left to the machine's other users
FD_PER_ROBOT = 2  # the router's socket to it, and the pipe of a forked robot until it starts


@dataclass(frozen=True)
class Capacity:
    """What this machine can hold now, read at start (None: no limit, or cannot tell)."""

    mem_available_kib: int | None  # /proc/meminfo MemAvailable
    tasks_free: int | None  # min(pid_max, threads-max) minus the tasks that exist now
    nproc_free: int | None  # RLIMIT_NPROC minus this user's tasks (None for root: not enforced)
    nofile: int | None  # RLIMIT_NOFILE (soft, after raising it to the hard limit)
    own_private_kib: int  # this process's private memory (the base of an exec'd role)


def _read_int(path: str) -> int | None:
    try:
        with open(path) as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _meminfo_kib(key: str) -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def _own_private_kib() -> int:
    total = 0
    try:
        with open("/proc/self/smaps_rollup") as f:
            for line in f:
                if line.startswith(("Private_Dirty:", "Private_Clean:")):
                    total += int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return 0
    return total


def _user_tasks(uid: int) -> int:
    """Threads of every process of ``uid`` (what RLIMIT_NPROC counts)."""
    count = 0
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/status") as f:
                fields = dict(line.split(":", 1) for line in f if ":" in line)
            if int(fields["Uid"].split()[0]) == uid:
                count += int(fields["Threads"])
        except (OSError, ValueError, KeyError):
            continue
    return count


def measure_capacity() -> Capacity:
    import resource

    limits = [v for v in map(_read_int, ("/proc/sys/kernel/pid_max", "/proc/sys/kernel/threads-max")) if v]
    tasks_now = None
    try:
        with open("/proc/loadavg") as f:
            tasks_now = int(f.read().split()[3].split("/")[1])  # "running/total" scheduling entities
    except (OSError, ValueError, IndexError):
        pass
    tasks_free = min(limits) - tasks_now if limits and tasks_now is not None else None
    nproc_free = None
    soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
    if os.geteuid() != 0 and soft != resource.RLIM_INFINITY:
        nproc_free = soft - _user_tasks(os.getuid())
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != hard:  # sockets and pipes of a big swarm: take what the limit allows
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
    nofile = None if soft == resource.RLIM_INFINITY else soft
    return Capacity(_meminfo_kib("MemAvailable"), tasks_free, nproc_free, nofile, _own_private_kib())


def _gb(kib: float) -> str:
    b = kib * 1024
    return f"{b / 1e9:.1f} GB" if b >= 1e9 else f"{b / 1e6:.0f} MB"


def capacity_problem(n: int, others: int, forked: bool, cap: Capacity) -> str | None:
    """One line when ``n`` robots (forked or exec'd) and ``others`` exec'd roles will not fit
    in ``cap``; None when they will (or the machine does not tell)."""
    exec_kib = cap.own_private_kib + SESSION_KIB
    robot_kib, robot_tasks = (FORKED_ROBOT_KIB, FORKED_ROBOT_TASKS) if forked else (exec_kib, EXEC_TASKS)
    problems = []
    mem = n * robot_kib + others * exec_kib
    if cap.mem_available_kib is not None and mem > MEMORY_SHARE * cap.mem_available_kib:
        problems.append(
            f"about {_gb(mem)} of memory needed ({_gb(robot_kib)} per robot, {_gb(exec_kib)} per other "
            f"role), {_gb(cap.mem_available_kib)} available"
        )
    tasks = n * robot_tasks + others * EXEC_TASKS + LAUNCHER_TASKS
    limits = ((cap.tasks_free, "the kernel's pid_max/threads-max"), (cap.nproc_free, "RLIMIT_NPROC"))
    for free, what in limits:
        if free is not None and tasks > free:
            problems.append(f"about {tasks} processes and threads needed, {what} leaves {max(free, 0)}")
    fds = n * FD_PER_ROBOT + 64
    if cap.nofile is not None and fds > cap.nofile:
        problems.append(f"about {fds} open files needed, RLIMIT_NOFILE is {cap.nofile}")
    if not problems:
        return None
    return f"this machine cannot hold {n} robot processes: {'; '.join(problems)} (run fewer, or --force)"
