"""The live half of the robot-tick profile (``fincoop bench --profile``): one ``fincoop run``,
every process's and thread's user+sys CPU time read from ``/proc`` over the ticks only, per
robot-tick per role (docs/scaling.md).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _task_stats(pid: int) -> dict[str, tuple[float, int, int]]:
    """Per thread of a process, by its name: (user + sys CPU seconds, voluntary, involuntary
    context switches), summed over threads of one name (``/proc/<pid>/task/*``)."""
    out: dict[str, tuple[float, int, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        base = f"/proc/{pid}/task/{tid}"
        try:
            stat = Path(f"{base}/stat").read_text()
            status = Path(f"{base}/status").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        f = stat[stat.rindex(")") + 2 :].split()  # from the 3rd field (state) on
        cpu = (int(f[11]) + int(f[12])) / _CLK_TCK
        vol = invol = 0
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches"):
                vol = int(line.split()[1])
            elif line.startswith("nonvoluntary_ctxt_switches"):
                invol = int(line.split()[1])
        old = out.get(name, (0.0, 0, 0))
        out[name] = (old[0] + cpu, old[1] + vol, old[2] + invol)
    return out


def _thread_kind(role: str, name: str) -> str:
    """A thread's part: the role's own Python thread ("python"), or Zenoh's (its runtime
    threads: app, rx, tx, acc, net)."""
    if name.startswith(("app-", "rx-", "tx-", "acc-", "net-")):
        return "zenoh"
    return "python"


def _role_of(cmdline: str) -> str | None:
    words = f" {cmdline} "
    for role in ("robot", "world", "monitor", "clock"):
        if f" {role} " in words:
            return role
    return None


def _snapshot(launcher: int, roles: dict[int, str | None]) -> dict[int, dict[str, tuple[float, int, int]]]:
    """Every role process's thread statistics now (``roles`` learns the new ones)."""
    from fincoop_net.bench.runtime import _descendants

    snap = {}
    for pid in [launcher, *_descendants(launcher)]:
        if pid not in roles or roles[pid] is None:
            try:
                c = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            roles[pid] = "launcher" if pid == launcher else _role_of(c)
        if roles.get(pid):
            st = _task_stats(pid)
            if st:
                snap[pid] = st
    return snap


def live_profile(
    scenario: str,
    robots: int,
    rate: float,
    duration: float,
    out_dir: Path,
    mode: str = "realtime",
    extra: tuple[str, ...] = (),
    timeout_s: float | None = None,
) -> dict[str, Any]:
    """One ``fincoop run`` of ``scenario`` with ``robots`` robots at ``rate`` Hz, every role
    process's threads read from ``/proc`` at two instants inside the ticks: 1 s after the
    clock starts and 0.5 s before its last tick (lockstep: the last reading, once a second,
    before the first process exits). Per robot-tick and per role (the robots' sum, so their
    mean, and the world's, monitor's, clock's and launcher's -- it holds the router -- share):
    CPU µs of its Python thread and of its Zenoh threads, and thread wake-ups (voluntary
    context switches: each is a sleep, so a wake-up) and preemptions. A robot-tick is one
    robot's tick of the clock: in realtime the clock's rate times the window, in lockstep
    the ticks the run made over it (from the monitor's records)."""
    from fincoop_net.bench.runtime import _fincoop_cmd

    cmd = [
        *_fincoop_cmd(),
        "run",
        scenario,
        "--robots",
        str(robots),
        "--mode",
        mode,
        "--set",
        f"rate={rate:g}",
    ]
    cmd += ["--duration", f"{duration:g}", "--out", str(out_dir), "--no-progress", "--no-plot", *extra]
    row: dict[str, Any] = {"scenario": scenario, "robots": robots, "rate_hz": rate, "mode": mode,
                           "duration_s": duration, "load_before": os.getloadavg()[0]}  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    roles: dict[int, str | None] = {}
    clock_log = Path(out_dir) / "processes" / "clock.log"
    t_end = time.monotonic() + (timeout_s if timeout_s is not None else 120 + 4 * duration + robots)
    started: float | None = None
    first = last = None  # (time, snapshot)
    try:
        while proc.poll() is None and time.monotonic() < t_end:
            now = time.monotonic()
            if started is None:
                try:
                    if "; starting" in clock_log.read_text(errors="replace"):
                        started = now
                except OSError:
                    pass
                time.sleep(0.05)
                continue
            if first is None and now >= started + 1.0:
                first = (now, _snapshot(proc.pid, roles))
            elif first is not None and mode == "realtime" and now >= started + duration - 0.5:
                last = (now, _snapshot(proc.pid, roles))
                break
            elif first is not None and mode == "lockstep":
                snap = _snapshot(proc.pid, roles)
                if last is not None and len(snap) < len(last[1]):
                    break  # a process has exited: the run is ending
                last = (now, snap)
                time.sleep(1.0)
                continue
            time.sleep(0.02)
        stdout, stderr = proc.communicate(timeout=120 + robots)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    row["load_after"] = os.getloadavg()[0]
    summ = Path(out_dir) / "summary.json"
    if proc.returncode != 0 or not summ.exists():
        tail = (stderr or stdout or "").strip().splitlines()[-1:] or [""]
        row["error"] = f"exit {proc.returncode}: {tail[0][:200]}"
        return row
    if first is None or last is None or last[0] <= first[0]:
        row["error"] = "no two readings inside the ticks: a longer --duration"
        return row
    s = json.loads(summ.read_text())
    window = last[0] - first[0]
    if mode == "realtime":
        ticks = rate * window
    else:  # the run's own pace: its ticks over the time from the start to the last reading
        ticks = s["ticks"] * window / max(1e-9, (time.monotonic() - started))
    robot_ticks = robots * ticks
    per: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    counts: Counter = Counter()
    for pid, threads in last[1].items():
        before = first[1].get(pid)
        role = roles.get(pid)
        if before is None or not role:
            continue
        counts[role] += 1
        for name, (cpu, vol, invol) in threads.items():
            b = before.get(name, (0.0, 0, 0))
            kind = _thread_kind(role, name)
            per[role][f"{kind}_us"] += (cpu - b[0]) / robot_ticks * 1e6
            per[role][f"{kind}_wakeups"] += (vol - b[1]) / robot_ticks
            per[role]["preempted"] += (invol - b[2]) / robot_ticks
    by_role = {}
    for role, d in per.items():
        d = dict(d)
        d["cpu_us"] = d.get("python_us", 0.0) + d.get("zenoh_us", 0.0)
        if role == "robot":  # one robot's, not the sum over the robots
            d = {k: v * robots / max(1, counts[role]) for k, v in d.items()}
        by_role[role] = d
    # the robots' figure is one robot's per robot-tick; the others' their share per robot-tick
    total = sum(d["cpu_us"] for d in by_role.values())
    # On a loaded host robots skip ticks (realtime catches up to the newest): the CPU of the
    # ticks a robot did act on, from its own stats (tick 0 to the stop), is the robust figure
    acted = [
        st["cpu_s"] / (s["ticks"] - st.get("skipped_ticks", 0))
        for st in (s.get("robot_stats") or {}).values()
        if st.get("cpu_s") and s.get("ticks", 0) > st.get("skipped_ticks", 0)
    ]
    row["robot_cpu_us_per_acted_tick"] = sum(acted) / len(acted) * 1e6 if acted else None
    row.update(
        {
            "window_s": window,
            "processes": dict(counts),
            "per_robot_tick": by_role,
            "cpu_us_per_robot_tick": total,
            **run_figures(s, robots),
            "world_held": (s.get("world") or {}).get("held"),
        }
    )
    return row


def run_figures(s: dict, robots: int) -> dict:
    """A live run's figures from its summary.json ``s``: missed and run robot-ticks, latency
    and Zenoh round trip (p50, p99, ms), and what the world stopped."""
    lat, rtt = s.get("latency_ms") or {}, s.get("zenoh_rtt_ms") or {}
    return {
        "missed_ticks": s.get("missed_ticks"),
        "robot_ticks_run": robots * s.get("ticks", 0),
        "latency_p50_ms": lat.get("p50"),
        "latency_p99_ms": lat.get("p99"),
        "rtt_p50_ms": rtt.get("p50"),
        "rtt_p99_ms": rtt.get("p99"),
        "world_stopped": (s.get("world") or {}).get("stopped"),
    }
