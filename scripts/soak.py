"""A soak of the distributed runtime (not a test: prints numbers and a verdict).

    python scripts/soak.py --minutes 30                  # 20 robots at 20 Hz, a fault every 30 s
    python scripts/soak.py --minutes 0.5 --every 5 --robots 5   # every fault once, quickly

``fincoop run --restart robots`` of paper-ring5 with ``--robots N --set rate=R``, and a fault
every ``--every`` seconds of run time, in turn:

1. **kill**: SIGKILL one robot process (the next id each time); the launcher restarts it and
   it rejoins (docs/runtime.md, "Restarts");
2. **world-stop**: SIGSTOP the world for 2 s, then SIGCONT (every body stands still, every
   robot hears no pose);
3. **delay**: delay spikes on every link: the router -- the launcher's process, which every
   message of the run crosses -- is SIGSTOPped for 150 ms five times in 2 s, so whatever is in
   flight then waits up to 150 ms in the sockets. (``--fault delay=...`` shapes links in a
   finer way, docs/faults.md; this soak's spikes need no shaper between the roles and the
   router.)
4. **forge**: a burst of forged commands for 1 s from an outside session on ``--listen``:
   every tick, robot j's command key gets {a: 0, b: -5} (ten times a paper robot's speed
   limit) for three robots; the world clamps or refuses them (docs/plant.md).

Every ``--every`` seconds it samples the resident memory (VmRSS) of every role's process --
the launcher, monitor, clock, world, each robot -- and prints one line. At the end, a
verdict from summary.json and the samples:

- RSS growth per role after the warm-up (the first ``--warmup`` s of each process's life,
  default one interval) at most ``--rss-mb`` (5 MB);
- every planned tick recorded (``recorded_ticks`` = ``planned_ticks`` + 1);
- every kill restarted, and every restart rejoined within ``--rejoin-s`` (2 s);
- 0 contacts (the world's judgement).

Exit 0 when every check holds, 1 otherwise. The machine is whatever it is: on a shared host
the rejoin times and missed ticks carry the others' load, and each line shows the load
average.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from fincoop_net.net import keys
from fincoop_net.net import messages as m
from fincoop_net.net.plant_messages import CmdMsg, encode_cmd
from fincoop_net.net.session import free_port, loopback_endpoint, make_config, open_session
from fincoop_net.summary import read_summary

FAULTS = ("kill", "world-stop", "delay", "forge")
SCENARIO = "paper-ring5"
WORLD_STOP_S = 2.0
SPIKE_S = 0.15
SPIKES = 5
DELAY_S = 2.0
FORGE_S = 1.0
FORGE_ROBOTS = 3
FORGED_SPEED = -5.0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="run length (default 30)")
    p.add_argument("--every", type=float, default=30.0, help="s of run time between faults (default 30)")
    p.add_argument("--robots", type=int, default=20)
    p.add_argument("--rate", type=float, default=20.0, help="Hz")
    p.add_argument("--warmup", type=float, default=None, help="s of each process's life before RSS counts")
    p.add_argument("--rss-mb", type=float, default=5.0, help="largest RSS growth after warm-up")
    p.add_argument("--rejoin-s", type=float, default=2.0, help="longest time to rejoin")
    p.add_argument("--out", type=Path, default=None, help="run directory (default: a new temporary one)")
    a = p.parse_args(argv)
    if a.minutes <= 0 or a.every <= 0 or a.robots < 2:
        p.error("--minutes and --every must be > 0, --robots at least 2")
    if a.warmup is None:
        a.warmup = a.every
    return a


def schedule(duration: float, every: float) -> list[tuple[float, str]]:
    """(run time, fault) pairs: one every ``every`` s from t = every, in the order of FAULTS,
    leaving the last interval free so that the last fault's effect is seen."""
    out, k = [], 1
    while k * every + every <= duration + 1e-9:
        out.append((k * every, FAULTS[(k - 1) % len(FAULTS)]))
        k += 1
    return out


# ---------------------------------------------------------------- processes


def _children(pid: int) -> dict[int, list[str]]:
    """pid -> argv of every child of ``pid``."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().decode(errors="replace").rstrip("\0").split("\0")
        except OSError:
            continue
        if int(stat[stat.rindex(")") + 2 :].split()[1]) == pid:
            out[int(d.name)] = argv
    return out


def role_of(argv: list[str]) -> str | None:
    """'monitor', 'clock', 'world', 'robot/3' from a role's command line (forked: ``fincoop
    ROLE ...``; exec'd: ``python -m fincoop_net ROLE ...``), else None (the zygote)."""
    words = argv[:4]
    for role in ("monitor", "clock", "world"):
        if role in words:
            return role
    if "robot" in words and len(argv) >= 2 and argv[-2] == "--id":
        return f"robot/{argv[-1]}"
    return None


def rss_kib(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


class Samples:
    """RSS samples per process: (role, pid) -> [(run time, KiB)]."""

    def __init__(self) -> None:
        self.by_proc: dict[tuple[str, int], list[tuple[float, int]]] = {}

    def take(self, t: float, launcher: int) -> dict[str, int]:
        """Sample every role now; {role: KiB} of this sample."""
        now = {"launcher": launcher}
        for pid, argv in _children(launcher).items():
            role = role_of(argv)
            if role is not None:
                now[role] = pid
        got = {}
        for role, pid in now.items():
            kib = rss_kib(pid)
            if kib is not None:
                self.by_proc.setdefault((role, pid), []).append((t, kib))
                got[role] = kib
        return got

    def growth_mb(self, warmup_s: float) -> dict[str, float]:
        """The largest RSS growth of each role's processes after their warm-up, MB: last
        sample minus the first sample at least ``warmup_s`` into the process's life (a process
        with fewer than two such samples does not count). Robots as one role: the worst."""
        out: dict[str, float] = {}
        for (role, _pid), s in self.by_proc.items():
            start = s[0][0] + warmup_s
            after = [kib for t, kib in s if t >= start]
            if len(after) < 2:
                continue
            g = (after[-1] - after[0]) / 1024
            name = "robots" if role.startswith("robot/") else role
            out[name] = max(out.get(name, g), g)
        return out


# ---------------------------------------------------------------- the outside session


class Outside:
    """A Zenoh session on the run's --listen endpoint: hears the clock (the run time), forges."""

    def __init__(self, endpoint: str, swarm: str, rate: float) -> None:
        self.swarm, self.rate = swarm, rate
        self.session = open_session(make_config("client", connect=[endpoint]), timeout_s=30.0)
        self.k: int | None = None
        self.first_at: float | None = None  # monotonic time tick 0 was heard
        self.sub = self.session.declare_subscriber(keys.clock_key(swarm), self._on_clock)
        self.forged = 0

    def _on_clock(self, sample) -> None:
        with contextlib.suppress(m.BadMessage):
            msg = m.decode_clock(sample.payload.to_bytes(), self.swarm)
            if isinstance(msg, m.TickMsg):
                if self.first_at is None:
                    self.first_at = time.monotonic() - msg.k / self.rate
                self.k = max(self.k or 0, msg.k)

    def run_time(self) -> float | None:
        return None if self.first_at is None else time.monotonic() - self.first_at

    def forge(self, robots: list[int], seconds: float) -> int:
        """Every tick for ``seconds``, a command of the current tick at FORGED_SPEED for each
        of ``robots``; the number sent."""
        pubs = {j: self.session.declare_publisher(keys.cmd_key(self.swarm, j)) for j in robots}
        sent, end, last_k = 0, time.monotonic() + seconds, None
        try:
            while time.monotonic() < end:
                k = self.k
                if k is not None and k != last_k:
                    for j, pub in pubs.items():
                        pub.put(encode_cmd(CmdMsg(self.swarm, j, k, 0.0, FORGED_SPEED)))
                        sent += 1
                    last_k = k
                time.sleep(0.2 / self.rate)
        finally:
            for pub in pubs.values():
                pub.undeclare()
        self.forged += sent
        return sent

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.sub.undeclare()
        self.session.close()


# ---------------------------------------------------------------- the soak


def _load() -> str:
    with contextlib.suppress(OSError):
        return Path("/proc/loadavg").read_text().split()[0]
    return "?"


def _line(t: float, fault: str, rss: dict[str, int], restarts: int) -> str:
    mb = {k: v / 1024 for k, v in rss.items()}
    robots = [v for k, v in mb.items() if k.startswith("robot/")]
    parts = [f"{r} {mb[r]:.1f}" for r in ("launcher", "monitor", "clock", "world") if r in mb]
    if robots:
        parts.append(f"robots {min(robots):.1f}..{max(robots):.1f} ({len(robots)})")
    return f"[{t:7.1f} s] {fault:<28} | RSS MB: {', '.join(parts)} | restarts {restarts} | load {_load()}"


def soak(a: argparse.Namespace) -> int:
    duration = a.minutes * 60.0
    plan = schedule(duration, a.every)
    out = a.out or Path(tempfile.mkdtemp(prefix="fincoop-soak-")) / "run"
    port = free_port()
    endpoint = loopback_endpoint(port)
    cmd = [sys.executable, "-m", "fincoop_net", "run", SCENARIO, "--robots", str(a.robots),
           "--set", f"rate={a.rate:g}", "--duration", f"{duration:g}", "--restart", "robots",
           "--listen", endpoint, "--no-plot", "--no-progress", "--out", str(out)]  # fmt: skip
    print(f"soak: {a.robots} robots at {a.rate:g} Hz for {duration:g} s, {len(plan)} faults, out {out}")
    print(f"soak: faults at {', '.join(f'{t:g} s {f}' for t, f in plan)}")
    launcher = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    errors: list[str] = []

    def read_errors() -> None:
        errors.extend(launcher.stderr.read().decode().splitlines())

    threading.Thread(target=read_errors, daemon=True).start()
    samples = Samples()
    kills: list[int] = []
    victim = 0
    outside = None
    try:
        outside = Outside(endpoint, SCENARIO, a.rate)
        while outside.run_time() is None:
            if launcher.poll() is not None:
                raise RuntimeError(f"the run ended before it started: {errors[-1:] or launcher.returncode}")
            time.sleep(0.1)
        samples.take(0.0, launcher.pid)
        todo = list(plan)
        next_sample = a.every
        while launcher.poll() is None:
            t = outside.run_time()
            if todo and t >= todo[0][0]:
                _, fault = todo.pop(0)
                label = _inject(fault, launcher.pid, outside, a, victim)
                if fault == "kill":
                    kills.append(victim)
                    victim = (victim + 1) % a.robots
                print(_line(t, label, samples.take(t, launcher.pid), len(kills)), flush=True)
                next_sample = max(next_sample, t + a.every / 2)
            elif t >= next_sample:
                print(_line(t, "-", samples.take(t, launcher.pid), len(kills)), flush=True)
                next_sample += a.every
            time.sleep(0.05)
    finally:
        if outside is not None:
            outside.close()
        if launcher.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(launcher.pid, signal.SIGTERM)
        try:
            launcher.wait(timeout=60)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    return verdict(a, out, launcher.returncode, samples, kills, errors, outside.forged if outside else 0)


def _inject(fault: str, launcher: int, outside: Outside, a: argparse.Namespace, victim: int) -> str:
    kids = {role_of(argv): pid for pid, argv in _children(launcher).items()}
    if fault == "kill":
        pid = kids.get(f"robot/{victim}")
        if pid is None:
            return f"kill robot {victim}: not running"
        os.kill(pid, signal.SIGKILL)
        return f"kill robot {victim} (pid {pid})"
    if fault == "world-stop":
        pid = kids.get("world")
        if pid is None:
            return "world-stop: no world"
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(WORLD_STOP_S)
        finally:
            os.kill(pid, signal.SIGCONT)
        return f"world SIGSTOP {WORLD_STOP_S:g} s"
    if fault == "delay":
        gap = (DELAY_S - SPIKES * SPIKE_S) / SPIKES
        for _ in range(SPIKES):
            os.kill(launcher, signal.SIGSTOP)
            try:
                time.sleep(SPIKE_S)
            finally:
                os.kill(launcher, signal.SIGCONT)
            time.sleep(gap)
        return f"delay spikes {SPIKES} x {1e3 * SPIKE_S:g} ms (router stopped)"
    robots = [(victim + 1 + j) % a.robots for j in range(FORGE_ROBOTS)]
    sent = outside.forge(robots, FORGE_S)
    return f"forge {sent} cmds robots {robots}"


def verdict(a, out: Path, rc: int, samples: Samples, kills: list[int], errors: list[str], forged: int) -> int:
    s = read_summary(out) or {}
    growth = samples.growth_mb(a.warmup)
    restarts = s.get("restarts") or []
    rejoin = [r.get("rejoined_s") for r in restarts]
    planned, recorded = s.get("planned_ticks"), s.get("recorded_ticks")
    contacts = s.get("contacts") or {}
    refused, clamped = (s.get(k) or {} for k in ("commands_refused", "commands_clamped"))
    reasons = "; ".join(s.get("verdict_reasons", []))
    print(f"soak: run exit {rc}; summary verdict {s.get('verdict')}: {reasons}")
    grown = ", ".join(f"{k} {v:+.2f}" for k, v in sorted(growth.items()))
    print(f"soak: RSS growth after warm-up, MB: {grown}")
    total = None if planned is None else planned + 1
    print(f"soak: ticks recorded {recorded} of {total} planned; complete {s.get('recorded_ticks_complete')}; "
          f"missed robot-ticks {s.get('missed_ticks')}")  # fmt: skip
    print(f"soak: kills {len(kills)}, restarts {len(restarts)}, rejoined in s: {rejoin}")
    print(f"soak: contacts {contacts}; forged commands sent {forged}, the plant refused "
          f"{refused.get('total', 0)}, clamped {clamped.get('total', 0)}")  # fmt: skip
    fails = []
    if not s:
        fails.append("no summary.json")
    over = {k: v for k, v in growth.items() if v > a.rss_mb}
    if over:
        fails.append(f"RSS grew more than {a.rss_mb:g} MB: {over}")
    if not (isinstance(planned, int) and recorded == planned + 1):
        fails.append(f"ticks recorded {recorded} of {None if planned is None else planned + 1}")
    if len(restarts) < len(kills):
        fails.append(f"{len(kills)} kills, {len(restarts)} restarts")
    slow = [r for r in rejoin if r is None or r > a.rejoin_s]
    if slow:
        fails.append(f"rejoins over {a.rejoin_s:g} s (or never): {slow}")
    if any(v for v in contacts.values() if isinstance(v, int)) or not contacts:
        fails.append(f"contacts {contacts}")
    if s.get("stop_reason") != "done":
        fails.append(f"the run did not reach its end: {s.get('stop_reason')}; {errors[-1:]}")
    print("soak: verdict " + ("PASS" if not fails else "FAIL: " + "; ".join(fails)))
    return 0 if not fails else 1


def main(argv: list[str] | None = None) -> int:
    return soak(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
