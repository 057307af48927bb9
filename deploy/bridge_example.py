#!/usr/bin/env python3
"""An example plant bridge: a motion-capture stream in, differential-drive motor commands out.

Written from docs/plant.md alone (the wire format is spelled out here with msgpack, not taken
from the package), so it is a template for a bridge to real robots. Replace ``Mocap.poses``
with your localisation (e.g. a VRPN / OptiTrack client) and ``Driver.drive`` with your robot
driver's velocity call (e.g. a TurtleBot's cmd_vel, a GRITSbot's wheel speeds).

    fincoop run my.toml --plant external -l tcp/0.0.0.0:7448        # the swarm, waiting for a plant
    python deploy/bridge_example.py my.toml -e tcp/HOST:7448   # this bridge
    python deploy/bridge_example.py my.toml -c /etc/fincoop/world.json5   # ... under the ACL

Per clock tick k it publishes every robot's pose (with the robots within sensing range); each
command is driven as it arrives (the robot's driver holds it), and at each tick a robot whose
newest command was computed from a pose older than ``max_command_age_ticks`` is stopped.
Whatever a command says, the bridge enforces the limits first (docs/plant.md, "The world is
ground truth"): a non-finite one is refused, one beyond the speed or turn-rate limit is
scaled to it, a second different command for a tick stops the robot; all of it is counted.
At the clock's stop (tick K) it drives the last commands and publishes pose K, the run's
last record, then stops every robot.
"""

from __future__ import annotations

import argparse
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence

import msgpack
import zenoh

Pose = tuple[float, float, float]  # body centre x, y (m) and heading (rad)
FINAL_CMDS_S = 0.5  # after the clock's stop, how long the last commands are waited for


class Mocap:
    """Where the robots are. A real bridge asks its motion-capture system."""

    def poses(self) -> list[Pose]:
        raise NotImplementedError


class Driver:
    """How robots are moved. A real bridge calls its robot's velocity interface."""

    def drive(self, robot: int, v: float, omega: float) -> None:
        raise NotImplementedError


def sensed(poses: Sequence[Pose], i: int, sensing_range: float) -> list:
    """The flat [id, x, y, heading, ...] list of robots within range of robot i."""
    xi, yi, _ = poses[i]
    out: list = []
    for j, (x, y, th) in enumerate(poses):
        if j != i and math.hypot(x - xi, y - yi) <= sensing_range:
            out += [j, float(x), float(y), float(th)]
    return out


def limit(
    v: float, omega: float, max_speed: float | None, max_turn_rate: float | None
) -> tuple[float, float]:
    """(s v, s omega) with one factor s = min(1, max_speed / |v|, max_turn_rate / |omega|):
    within both limits, the direction of motion kept (None: no limit)."""
    s = 1.0
    if max_speed is not None and abs(v) > max_speed:
        s = max_speed / abs(v)
    if max_turn_rate is not None and abs(omega) * s > max_turn_rate:
        s = max_turn_rate / abs(omega)
    return v * s, omega * s


def run_bridge(
    conf: zenoh.Config,
    swarm: str,
    n: int,
    sensing_range: float,
    max_age: int,
    mocap: Mocap,
    driver: Driver,
    stop: threading.Event | None = None,
    on_stop: Callable[[str], None] | None = None,
    max_speed: float | None = None,
    max_turn_rate: float | None = None,
) -> dict[str, dict[str, int]]:
    """Serve the plant boundary of ``swarm`` until the clock's stop message (or ``stop``).
    Returns the commands it clamped and refused, by reason."""
    stop = stop or threading.Event()
    counts: dict[str, dict[str, int]] = {"clamped": {}, "refused": {}}

    def count(what: str, why: str) -> None:
        counts[what][why] = counts[what].get(why, 0) + 1

    q: queue.SimpleQueue = queue.SimpleQueue()
    newest: dict[int, tuple[int, float, float]] = {}  # robot -> (k, v, omega) driven
    sent: dict[int, tuple[int, float, float]] = {}  # robot -> its newest command as it came
    with zenoh.open(conf) as session:
        pubs = [session.declare_publisher(f"fincoop/{swarm}/robot/{i}/pose") for i in range(n)]

        # Zenoh's threads only enqueue: the driver is called from this loop, never from theirs
        def on_cmd(sample: zenoh.Sample) -> None:
            q.put(("cmd", str(sample.key_expr), sample.payload.to_bytes()))

        def on_clock(sample: zenoh.Sample) -> None:
            q.put(("clock", "", sample.payload.to_bytes()))

        def command(key: str, payload: bytes) -> None:
            try:
                d = msgpack.unpackb(payload, raw=False)
                i, k, a, b = int(d["id"]), int(d["k"]), float(d["a"]), float(d["b"])
            except Exception:  # noqa: BLE001 -- a malformed command is not driven
                return
            if d.get("type") != "cmd" or not 0 <= i < n or not key.endswith(f"/{i}/cmd"):
                return
            if not (math.isfinite(a) and math.isfinite(b)):
                return count("refused", "non_finite")
            old = sent.get(i, (-1, 0.0, 0.0))
            if k < old[0]:
                return count("refused", "outside_window")
            if k == old[0]:
                # one command a robot and tick: a different second one is someone else on
                # its key, and which is genuine is not known -- the robot stops for the tick
                if (a, b) != old[1:]:
                    count("refused", "conflict")
                    newest[i] = (k, 0.0, 0.0)
                    driver.drive(i, 0.0, 0.0)
                return
            sent[i] = (k, a, b)
            la, lb = limit(a, b, max_speed, max_turn_rate)
            if (la, lb) != (a, b):
                count("clamped", "speed" if max_speed is not None and abs(a) > max_speed else "turn_rate")
            newest[i] = (k, la, lb)
            driver.drive(i, la, lb)

        subs = [
            session.declare_subscriber(f"fincoop/{swarm}/robot/*/cmd", on_cmd),
            session.declare_subscriber(f"fincoop/{swarm}/clock", on_clock),
        ]
        token = session.liveliness().declare_token(f"fincoop/{swarm}/alive/world/0")

        def publish(k: int, t: float) -> None:
            poses = mocap.poses()
            for i, (x, y, th) in enumerate(poses):
                msg = {
                    "v": 1, "type": "pose", "swarm": swarm, "id": i, "k": k, "t": t,
                    "pose": [float(x), float(y), float(th)], "ks": k,
                    "sensed": sensed(poses, i, sensing_range),
                }  # fmt: skip
                pubs[i].put(msgpack.packb(msg, use_bin_type=True))

        def finish(last: int, t: float) -> None:
            """After the clock's stop at tick K: drive the commands of tick K-1 still in
            flight (up to FINAL_CMDS_S for them), then publish pose K, the run's last record."""
            deadline = time.monotonic() + FINAL_CMDS_S
            while time.monotonic() < deadline and any(newest.get(i, (-1,))[0] < last - 1 for i in range(n)):
                try:
                    kind, key, payload = q.get(timeout=0.01)
                except queue.Empty:
                    continue
                if kind == "cmd":
                    command(key, payload)
            publish(last, t)

        started, k = False, -1
        try:
            while not stop.is_set():
                try:
                    kind, key, payload = q.get(timeout=0.05)
                except queue.Empty:
                    if not started:
                        publish(0, 0.0)  # robots are ready once they have pose 0
                    continue
                if kind == "cmd":
                    command(key, payload)
                    continue
                try:
                    d = msgpack.unpackb(payload, raw=False)
                except Exception:  # noqa: BLE001 -- not a clock message
                    continue
                if d.get("type") == "stop":
                    last = int(d.get("k", -1))
                    if started and last > k:  # the run's last pose, K (docs/plant.md)
                        finish(last, float(d.get("t", 0.0)))
                    if on_stop:
                        on_stop(str(d.get("reason")))
                    break
                if d.get("type") != "tick":
                    continue
                started, k = True, int(d["k"])
                for i in range(n):  # a command from a pose too old is not driven on
                    c = newest.get(i)
                    if c is not None and k - 1 - c[0] > max_age and (c[1], c[2]) != (0.0, 0.0):
                        newest[i] = (c[0], 0.0, 0.0)
                        driver.drive(i, 0.0, 0.0)
                publish(k, float(d["t"]))
        finally:
            for i in range(n):
                driver.drive(i, 0.0, 0.0)  # never leave a robot driving on its last command
            for s in subs:
                s.undeclare()
            token.undeclare()
    return counts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scenario", help="the run's scenario (for N, the swarm name, sensing range)")
    p.add_argument("-e", "--connect", action="append", default=[], help="Zenoh endpoint")
    p.add_argument("-c", "--config", help="Zenoh JSON5 config, e.g. the world's under the ACL (world.json5)")
    args = p.parse_args()
    from fincoop_net.scenario import load

    scn = load(args.scenario)
    if scn.command_lead_ticks:
        # commands planned for a later tick must wait for it (docs/plant.md); this bridge
        # drives each one as it arrives
        raise SystemExit(f"{args.scenario}: this bridge needs world.command_lead_ticks = 0")
    # under the ACL a bridge holds the world's credentials: it is the plant (docs/plant.md)
    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    if args.connect:
        conf.insert_json5("connect/endpoints", str(args.connect).replace("'", '"'))
    raise SystemExit(
        "connect Mocap and Driver to your system first: subclass them and call run_bridge("
        f"conf, {scn.name!r}, {scn.n}, {scn.sensing_range}, {scn.max_command_age_ticks}, mocap, driver, "
        f"max_speed={scn.params.max_speed}, max_turn_rate={scn.max_turn_rate})"
    )


if __name__ == "__main__":
    main()
