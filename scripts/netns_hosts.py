"""One swarm on several "hosts" made of network namespaces, measured (docs/scaling.md).

A script, not a test; needs root (``ip netns``, veth, a bridge)::

    python scripts/netns_hosts.py --hosts 4 [--robots 100] [--rate 20] [--duration 20]
                                  [--scenario lemniscate-ring8] [--out DIR] [--json FILE]

Layout, every name unique to this run (``fcs<pid><random>``), every address inside the
namespaces only, from 198.18.1.0/24 (RFC 2544's benchmarking range): nothing is added to or
changed in the root namespace, and every namespace is deleted at the end, even on an error.

    <tag>-br   a bridge br0 and one veth end per host
    <tag>-p    198.18.1.1: the plant host -- a router (deploy/fincoop-router.py), the clock,
               the world, the monitor, each a client of its own host's router
    <tag>-rK   198.18.1.(10+K), K = 1..HOSTS: a robot host -- its own router, connected to
               the plant host's, and the robots of block K (ids contiguous: ring neighbours
               share a host but at the block's two ends), clients of their host's router

``--hosts 0`` is the single-host baseline: every role and all robots in the plant host,
clients of its one router (what ``fincoop run`` does on one machine). Robots are forked
from one warm process per host (net/spawner.py, as ``fincoop run`` forks them); the
clock, world and monitor are the ``fincoop clock|world|monitor`` commands of a LAN
deployment (docs/deploy.md).

It prints one JSON row: the monitor's missed robot-ticks and tick-to-state latency (the
state crosses from a robot host to the plant host), the raw Zenoh round trip, and the CPU
of every process over the ticks (from 1 s after the clock starts to 0.5 s before its end,
read from ``/proc``): per robot-tick for the robots, the world, the monitor, the clock and
the routers, and each router's share of a core.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fincoop_net.bench.live import run_figures
from fincoop_net.bench.netns import bridged_hosts

NET = "198.18.1"  # only ever configured inside the namespaces this script makes
PORT = 7447
LOCAL = f"tcp/127.0.0.1:{PORT}"  # every role is a client of its own host's router
REPO = Path(__file__).resolve().parents[1]
FINCOOP = [sys.executable, "-m", "fincoop_net"]
ROUTER = [
    sys.executable,
    str(REPO / "deploy" / "fincoop-router.py"),
    "-c",
    str(REPO / "deploy/zenoh/router.json5"),
]


@contextlib.contextmanager
def lan(names: list[str]):
    """A bridge namespace and one namespace per name (198.18.1.1, then .11, .12, ...);
    yields {name: (netns, address)}; deletes them all."""
    tag = f"fcs{os.getpid()}{secrets.token_hex(2)}"
    with bridged_hosts(tag, {name: 1 if k == 0 else 10 + k for k, name in enumerate(names)}, NET) as hosts:
        yield hosts


def robot_host(argv_file: str, log_dir: str, scenario: str) -> int:
    """Inside a robot host's namespace: fork its robots from this warm process (their
    command lines in ``argv_file``, JSON ``{id: argv}``), wait for them; a SIGTERM is
    passed on to each."""
    from fincoop_net.cli.app import run_args
    from fincoop_net.net import preload_role_scenario, spawner

    argvs = {int(k): v for k, v in json.loads(Path(argv_file).read_text()).items()}
    ids = sorted(argvs)
    preload_role_scenario(scenario)  # resolved once here, not once per forked robot
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    pre = spawner.Prefork(run_args)
    for i in ids:
        pre.fork(i, argvs[i], Path(log_dir) / f"robot-{i}.log", env)
    procs = [p for p, _ in pre.children.values()]

    def stop(*_: object) -> None:
        for p in procs:
            p.terminate()

    signal.signal(signal.SIGTERM, stop)
    pre.release(LOCAL)
    codes = [p.wait() for p in procs]
    return max((abs(c) for c in codes), default=0)


def _threads(pid: int) -> dict[str, tuple[float, int, int]]:
    from fincoop_net.bench.live import _task_stats

    return _task_stats(pid)


def _snapshot(pids: dict[int, str]) -> dict[int, float]:
    return {pid: sum(c for c, _, _ in _threads(pid).values()) for pid in pids}


def measure(args: argparse.Namespace) -> dict:
    from fincoop_net.bench.runtime import _descendants
    from fincoop_net.cli.app import run_args
    from fincoop_net.net.launch_plan import _clock_options, _world_options, plan_run
    from fincoop_net.net.options import MonitorOptions, RobotOptions

    out = Path(args.out or tempfile.mkdtemp(prefix="netns-hosts-"))
    plan = plan_run(
        args.scenario, robots=args.robots, duration=args.duration, mode="realtime", out=str(out),
        settings=[f"rate={args.rate:g}"], run_args=run_args, connect=[LOCAL], force=True, progress=False,
    )  # fmt: skip
    n, logs = plan.scn.n, out / "processes"
    logs.mkdir(exist_ok=True)
    k = args.hosts
    names = ["p"] + [f"r{j}" for j in range(1, k + 1)]
    blocks = [list(range(n))] if k == 0 else [list(range(j * n // k, (j + 1) * n // k)) for j in range(k)]
    procs: list[tuple[str, subprocess.Popen]] = []

    def start(ns: str, name: str, argv: list[str], stdout=subprocess.DEVNULL) -> subprocess.Popen:
        with open(logs / f"{name}.log", "wb") as err:
            p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=stdout, stderr=err, cwd=out)
        procs.append((name, p))
        return p

    def router(ns: str, name: str, connect: list[str]) -> None:
        argv = [*ROUTER, "-l", f"tcp/0.0.0.0:{PORT}", *(a for ep in connect for a in ("-e", ep))]
        p = start(ns, name, argv, stdout=subprocess.PIPE)
        line = p.stdout.readline()
        if b"up" not in line:
            raise RuntimeError(f"{name} did not start: {(logs / f'{name}.log').read_text()[-500:]}")

    row: dict = {"hosts": k, "robots": n, "rate_hz": plan.scn.rate, "duration_s": plan.scn.duration}
    with lan(names) as hosts:
        try:
            plant_ns, plant_ip = hosts["p"]
            router(plant_ns, "router-p", [])
            for j, block in enumerate(blocks):
                name = "p" if k == 0 else f"r{j + 1}"
                if k:
                    router(hosts[name][0], f"router-{name}", [f"tcp/{plant_ip}:{PORT}"])
                argvs = {i: [*FINCOOP, *plan.options(RobotOptions, LOCAL, robot_id=i).to_argv()]
                         for i in block}  # fmt: skip
                f = out / f"robots-{name}.json"
                f.write_text(json.dumps(argvs))
                start(
                    hosts[name][0],
                    f"robots-{name}",
                    [sys.executable, __file__, "_robots", str(f), str(logs), plan.scenario_arg],
                )
            mon = plan.options(MonitorOptions, LOCAL, out=str(out), table=False, progress=False)
            start(
                plant_ns,
                "world",
                [*FINCOOP, *_world_options(plan, LOCAL, None).to_argv()],
            )
            start(
                plant_ns,
                "clock",
                [*FINCOOP, *_clock_options(plan, LOCAL, None).to_argv()],
            )
            monitor = start(plant_ns, "monitor", [*FINCOOP, *mon.to_argv()])
            row.update(_window(procs, monitor, logs, plan.scn.duration, _descendants))
            code = monitor.wait(timeout=120 + n)
            if code != 0:
                raise RuntimeError(f"monitor exit {code}: {(logs / 'monitor.log').read_text()[-800:]}")
        finally:
            for _, p in procs:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for _, p in procs:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    s = json.loads((out / "summary.json").read_text())
    row.update(
        {
            "completed": s.get("completed"),
            **run_figures(s, n),
            "rejected": (s.get("messages") or {}).get("rejected"),
            "out": str(out),
        }
    )
    return row


def _window(procs, monitor, logs: Path, duration: float, descendants) -> dict:
    """CPU seconds of every process from 1 s after the clock starts to 0.5 s before its end."""
    clock_log = logs / "clock.log"
    t_end = time.monotonic() + 600
    started = None
    while started is None:
        if monitor.poll() is not None or time.monotonic() > t_end:
            raise RuntimeError(f"the clock never started: {clock_log.read_text(errors='replace')[-800:]}")
        with contextlib.suppress(OSError):
            if "; starting" in clock_log.read_text(errors="replace"):
                started = time.monotonic()
        time.sleep(0.05)
    kinds: dict[int, str] = {}
    for name, p in procs:
        if name.startswith("robots-"):
            for pid in descendants(p.pid):
                kinds[pid] = "robot"
        else:
            kinds[p.pid] = "router" if name.startswith("router") else name
    time.sleep(max(0.0, started + 1.0 - time.monotonic()))
    t0, a = time.monotonic(), _snapshot(kinds)
    time.sleep(max(0.0, started + duration - 0.5 - time.monotonic()))
    t1, b = time.monotonic(), _snapshot(kinds)
    window = t1 - t0
    per: dict[str, float] = {}
    routers: dict[int, float] = {}
    counts: dict[str, int] = {}
    for pid, kind in kinds.items():
        if pid in a and pid in b:
            d = b[pid] - a[pid]
            per[kind] = per.get(kind, 0.0) + d
            counts[kind] = counts.get(kind, 0) + 1
            if kind == "router":
                routers[pid] = d / window
    return {"window_s": window, "cpu_s": per, "processes": counts, "router_cores": sorted(routers.values())}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["_robots"]:
        return robot_host(argv[1], argv[2], argv[3])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hosts", type=int, default=4, help="robot hosts (0: all on one host)")
    p.add_argument("--robots", type=int, default=100)
    p.add_argument("--rate", type=float, default=20.0)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--scenario", default="lemniscate-ring8")
    p.add_argument("--out", default=None, help="run directory (default: a new temporary one)")
    p.add_argument("--json", default=None, help="also write the row to this file")
    args = p.parse_args(argv)
    if os.geteuid() != 0:
        print("netns_hosts: needs root (ip netns)", file=sys.stderr)
        return 2
    row = measure(args)
    robot_ticks = row["robots"] * row["rate_hz"] * row.pop("window_s")
    cpu = row.pop("cpu_s")
    row["cpu_us_per_robot_tick"] = {k: round(v / robot_ticks * 1e6, 1) for k, v in cpu.items()}
    row["cpu_us_per_robot_tick"]["all"] = round(sum(cpu.values()) / robot_ticks * 1e6, 1)
    row["router_cores"] = [round(c, 3) for c in row["router_cores"]]
    text = json.dumps(row)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
