"""The CPU floor of a robot's Zenoh traffic, without any of our code (docs/runtime.md).

A script, not a test: ``python scripts/zenoh_floor.py [N] [RATE] [TICKS] [PATTERN]`` (default
20 robots, 20 Hz, 200 ticks, ``robot``). It starts a Zenoh router, N stand-in robots and a
stand-in clock, each its own process on loopback. A stand-in robot does exactly a robot's
message pattern and nothing else, on the same lean one-worker Zenoh runtime, shared memory
off. PATTERN ``robot``: the clock's tick through the queue's C ``put`` callback, its two ring
neighbours' states through ring channels, one 120-byte state out per tick. ``controller``
(the world role's robots): its pose through the C ``put`` callback (the stand-in clock
publishes N poses after each tick, as the world does), the tick and the two states through
ring channels, a command and a state out, none of them express. ``controller-no-tick``: the
same without the tick. ``controller-relay``: the pose alone in (540 bytes: as if the plant put
the two neighbours' states into it), a command and a state out (the stand-in clock takes
every state, as a monitor does). It prints the mean CPU time per tick of the stand-ins
(``time.process_time``, the whole process), to set beside a real robot's
``robot_stats[i].cpu_s / ticks`` in summary.json.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import time

from fincoop_net.net.session import LEAN_RUNTIME, free_port, loopback_endpoint

PATTERNS = ("robot", "controller", "controller-no-tick", "controller-relay")


def _config(role: str, endpoint: str):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"' if role == "router" else '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    key = "listen/endpoints" if role == "router" else "connect/endpoints"
    conf.insert_json5(key, f'["{endpoint}"]')
    return conf


def stand_in(role: str, endpoint: str, i: int, n: int, rate: float, ticks: int, pattern: str) -> None:
    """One process of the experiment: "router", "clock" or "robot" number i of n."""
    if role != "router":
        os.environ["ZENOH_RUNTIME"] = LEAN_RUNTIME  # before the first session, as robot.py does
    import zenoh

    block = zenoh.CongestionControl.BLOCK
    with zenoh.open(_config(role, endpoint)) as s:
        if role == "router":
            time.sleep(ticks / rate + 10)
            return
        if role == "clock":
            time.sleep(3.0)  # every robot is connected by then
            pub = s.declare_publisher("floor/clock", express=True, congestion_control=block)
            poses = []
            if pattern != "robot":
                poses = [
                    s.declare_publisher(f"floor/pose/{j}", express=False, congestion_control=block)
                    for j in range(n)
                ]
            # the states must leave the stand-ins (a publisher with no matching subscriber
            # sends nothing): here a ring that is never read takes them, as the plant would
            hear = s.declare_subscriber("floor/state/*", zenoh.handlers.RingChannel(8 * n))
            t0 = time.monotonic()
            for k in range(ticks + 1):
                if (d := t0 + k / rate - time.monotonic()) > 0:
                    time.sleep(d)
                pub.put(b"t" * 80)
                for p in poses:
                    p.put(b"p" * (540 if pattern == "controller-relay" else 300))
            time.sleep(0.5)
            for ent in (pub, *poses, hear):
                ent.undeclare()
            return
        q: queue.SimpleQueue = queue.SimpleQueue()
        wake = "floor/clock" if pattern == "robot" else f"floor/pose/{i}"
        sub = s.declare_subscriber(wake, zenoh.handlers.Callback(q.put, indirect=False))
        nbrs = ((i - 1) % n, (i + 1) % n) if pattern != "controller-relay" else ()
        rings = [s.declare_subscriber(f"floor/state/{j}", zenoh.handlers.RingChannel(8)) for j in nbrs]
        if pattern == "controller":
            rings.append(s.declare_subscriber("floor/clock", zenoh.handlers.RingChannel(8)))
        pub = s.declare_publisher(f"floor/state/{i}", express=False, congestion_control=block)
        cmd = None
        if pattern != "robot":
            cmd = s.declare_publisher(f"floor/cmd/{i}", express=False, congestion_control=block)
        got, cpu0 = 0, None
        while got < ticks:
            try:
                sample = q.get(timeout=10)
            except queue.Empty:
                break
            if cpu0 is None:
                cpu0 = time.process_time()  # from the first tick: start-up excluded
            sample.payload.to_bytes()
            for r in rings:
                while (x := r.try_recv()) is not None:
                    x.payload.to_bytes()
            if cmd is not None:
                cmd.put(b"c" * 60)
            pub.put(b"s" * 120)
            got += 1
        cpu = time.process_time() - (cpu0 or time.process_time())
        print(f"{i} {got} {cpu / max(1, got - 1) * 1e3:.4f}", flush=True)
        for ent in (sub, pub, *rings, *([cmd] if cmd is not None else [])):
            ent.undeclare()


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--role":
        role, endpoint, i, n, rate, ticks, pattern = argv[1:8]
        stand_in(role, endpoint, int(i), int(n), float(rate), int(ticks), pattern)
        return 0
    n = int(argv[0]) if argv else 20
    rate = float(argv[1]) if len(argv) > 1 else 20.0
    ticks = int(argv[2]) if len(argv) > 2 else 200
    pattern = argv[3] if len(argv) > 3 else "robot"
    if pattern not in PATTERNS:
        print(f"pattern {pattern!r}: want one of {', '.join(PATTERNS)}", file=sys.stderr)
        return 2
    endpoint = loopback_endpoint(free_port())

    def start(role: str, i: int = 0, **kw) -> subprocess.Popen:
        args = [
            sys.executable,
            __file__,
            "--role",
            role,
            endpoint,
            str(i),
            str(n),
            str(rate),
            str(ticks),
            pattern,
        ]
        return subprocess.Popen(args, text=True, **kw)

    router = start("router")
    try:
        time.sleep(1.0)
        robots = [start("robot", i, stdout=subprocess.PIPE) for i in range(n)]
        start("clock").wait(timeout=ticks / rate + 30)
        per_tick = []
        for p in robots:
            out, _ = p.communicate(timeout=30)
            if out.split():
                per_tick.append(float(out.split()[2]))
    finally:
        router.terminate()
        router.wait(timeout=10)
    if not per_tick:
        print("no stand-in robot reported", file=sys.stderr)
        return 1
    print(
        f"{len(per_tick)} stand-in {pattern}s at {rate:g} Hz, {ticks} ticks: "
        f"mean CPU per tick {sum(per_tick) / len(per_tick):.3f} ms "
        f"(min {min(per_tick):.3f}, max {max(per_tick):.3f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
