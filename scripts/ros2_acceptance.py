"""Measure ROS 2 against the built-in world (docs/ros2.md): prints one table of numbers.

    python scripts/ros2_acceptance.py settle [--rate 20] [--set K=V] [--fleet=ARGS] [--no-world] [SCENARIO..]
    python scripts/ros2_acceptance.py cpu     [--rate 20] [-n 20] [--duration 20] [--repeat 2] [--mode M]

``settle``: each scenario run twice in realtime at the same rate -- with the built-in world, and
with ``--plant ros2`` and scripts/ros2_fake_fleet.py (zenoh-ros2-sdk) as the robots -- and for
each: settling time, contacts, missed ticks, the robots' last command (from the fleet's
record), and the bridge's pose -> command p50/p99 (native: the command back on the swarm's
key; ROS 2: its Twist out on cmd_vel). ``--set`` goes to both runs, ``--fleet`` to the fake fleet
(a less ideal robot: ``--fleet="--cmd-delay 0.02 --cmd-jitter 0.01 --odom-noise 0.0005"``);
the robots' and the monitor's refused messages are counted too (a noisy pose out of reach).

``cpu``: a swarm of n robots with and without ``--ros2``, alternately, ``--repeat`` times each;
the CPU time (user + sys) of the whole process tree of each run (the launcher's children
included), and missed ticks. On a shared host compare runs made back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(args: list[str], out: Path) -> tuple[int, float]:
    """``fincoop run ARGS -o OUT``; (exit code, CPU s of it and its children)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    rc = subprocess.call(
        [sys.executable, "-m", "fincoop_net", "run", *args, "-o", str(out), "--no-plot", "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return rc, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def _row(*cells) -> None:
    print("| " + " | ".join(str(c) for c in cells) + " |")


def _ms(p: dict) -> str:
    return f"{p.get('p50', 0):.1f}/{p.get('p99', 0):.1f}"


def settle(
    scenarios: list[str], rate: float, tmp: Path, sets: list[str], fleet_args: list[str], world: bool = True
) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    fleet_py = str(ROOT / "scripts" / "ros2_fake_fleet.py")
    given = [a for kv in [f"rate={rate:g}", *sets] for a in ("--set", kv)]
    _row("scenario", "plant", "settling s", "contacts", "missed ticks", "refused", "last commands zero",
         "pose->cmd p50/p99 ms", "pose->cmd_vel p50/p99 ms")  # fmt: skip
    _row(*["---"] * 9)
    for scn in scenarios:
        if world:
            out = tmp / f"{scn}-world"
            _run([scn, *given], out)
            s = _summary(out)
            _row(scn, "world", s.get("settling_time_s"), sum(s["contacts"].values()), s.get("missed_ticks"),
                 s["messages"]["rejected"], "-", "-", "-")  # fmt: skip
        port = _free_port()
        rec = tmp / f"{scn}-fleet.json"
        argv = [
            sys.executable,
            fleet_py,
            scn,
            "--router",
            f"127.0.0.1:{port}",
            "--record",
            str(rec),
            "--max-s",
            "400",
            *fleet_args,
        ]
        fleet = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        out = tmp / f"{scn}-ros2"
        _run([scn, "--plant", "ros2", *given, "-l", f"tcp/127.0.0.1:{port}"], out)
        fleet.send_signal(signal.SIGINT)
        fleet.wait(timeout=30)
        s = _summary(out)
        robots = json.loads(rec.read_text())["robots"]
        zero = sum(1 for r in robots if r["commands"] and not any(r["commands"][-1][1:]))
        r2 = s["world"].get("ros2", {})
        lat = _ms(r2.get("pose_to_cmd_ms", {})), _ms(r2.get("pose_to_cmd_vel_ms", {}))
        contacts = sum(s["contacts"].values())
        _row(
            scn,
            "ros2 (fake fleet)",
            s.get("settling_time_s"),
            contacts,
            s.get("missed_ticks"),
            s["messages"]["rejected"],
            f"{zero}/{len(robots)}",
            *lat,
        )


def cpu(n: int, rate: float, duration: float, repeat: int, tmp: Path, mode: str = "realtime") -> None:
    _row("run", "--ros2", "CPU s (tree)", "missed ticks", "completed")
    _row(*["---"] * 5)
    for r in range(repeat):
        for ros in (False, True):
            out = tmp / f"cpu-{r}-{int(ros)}"
            args = [
                "paper-ring5",
                "-n",
                str(n),
                "--set",
                f"rate={rate:g}",
                "--duration",
                str(duration),
                "-m",
                mode,
            ]
            rc, cpu_s = _run(args + (["--ros2"] if ros else []), out)
            if not (out / "summary.json").exists():
                _row(r, "yes" if ros else "no", f"failed (exit {rc})", "-", "-")
                continue
            s = _summary(out)
            _row(r, "yes" if ros else "no", f"{cpu_s:.1f}", s.get("missed_ticks"), s.get("completed"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("settle", "cpu"))
    ap.add_argument("scenarios", nargs="*", default=["paper-ring5", "unicycle-ring5"])
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("-n", type=int, default=20)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument(
        "--mode", default="realtime", help="cpu: lockstep acts on every tick (no misses to skew it)"
    )
    ap.add_argument("--set", dest="sets", action="append", default=[], help="settle: KEY=VALUE, both runs")
    ap.add_argument("--fleet", default="", help="settle: more arguments for scripts/ros2_fake_fleet.py")
    ap.add_argument("--no-world", action="store_true", help="settle: only the ROS 2 plant's runs")
    args = ap.parse_intermixed_args()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="ros2-acceptance-") as d:
        if args.what == "settle":
            settle(args.scenarios, args.rate, Path(d), args.sets, args.fleet.split(), not args.no_world)
        else:
            cpu(args.n, args.rate, args.duration, args.repeat, Path(d), args.mode)
    print(f"({time.monotonic() - t0:.0f} s wall; load average {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
