"""A fake fleet of ROS 2 robots, written with zenoh-ros2-sdk (an rmw_zenoh implementation
not written here): each robot i subscribes to ``/robot{i}/cmd_vel`` (geometry_msgs/Twist),
integrates it, and publishes ``/robot{i}/odom`` (nav_msgs/Odometry) -- what a Gazebo
diff-drive robot or a TurtleBot does, with nothing from ROS installed.

    python scripts/ros2_fake_fleet.py unicycle-ring5 --router 127.0.0.1:7447

It stands in for the robots of docs/ros2.md's walkthrough (``fincoop run ... --plant ros2``)
and closes the loop in tests/test_ros2_live.py. A robot turns its body-frame Twist
(linear.x forward, linear.y sideways, angular.z turn) into motion each period; like a real
base driver it stops by itself when no cmd_vel has come for ``--cmd-timeout`` s. The robots
start where the scenario starts them, and publish their odometry in the scenario frame
(``--odom-at-zero``: from zero, as a real robot's odometry starts; give fincoop each robot's
origin with --odom-origin then). ``--record FILE`` keeps, per robot, the commands received
(wall time, vx, vy, wz), written on exit (SIGINT, SIGTERM, or after ``--max-s``).

A real base is not ideal, and the fleet can say so: ``--cmd-delay S`` and ``--cmd-jitter S``
make each command take effect that long after it came (a Wi-Fi hop, a driver's control
period: the delay plus a uniform 0..jitter), ``--odom-noise M`` adds Gaussian noise of that
standard deviation (m) to the published position. Between two odometry samples the motion
is integrated piecewise: the command in effect until the instant the next takes over, as a
base's wheels move (not the newest command back over the whole period). ``--twist stamped``
subscribes to geometry_msgs/TwistStamped (Jazzy's diff_drive_controller) instead of Twist;
``--pose-type pose`` publishes geometry_msgs/PoseStamped (as motion capture does) instead of
Odometry, on ``--odom-topic``.

The message definitions come from the .msg files the ros-jazzy-*-msgs wheels install under
<prefix>/share (the SDK would otherwise fetch them at run time).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="built-in name or .toml: where the robots start, how many")
    ap.add_argument("--router", default="127.0.0.1:7447", help="HOST:PORT of the Zenoh router")
    ap.add_argument("-n", "--robots", type=int, default=None, help="override the scenario's robot count")
    ap.add_argument("--rate", type=float, default=100.0, help="integration and odom rate (Hz)")
    ap.add_argument("--cmd-topic", default="/robot{i}/cmd_vel")
    ap.add_argument("--odom-topic", default="/robot{i}/odom")
    ap.add_argument("--cmd-timeout", type=float, default=0.5, help="stop after this long without cmd_vel (s)")
    ap.add_argument(
        "--odom-at-zero", action="store_true", help="odometry from zero, not in the scenario frame"
    )
    ap.add_argument("--record", default=None, help="write the received commands here (JSON) on exit")
    ap.add_argument("--max-s", type=float, default=120.0, help="stop by itself after this long (s)")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--twist", choices=("plain", "stamped"), default="plain", help="cmd_vel's type")
    ap.add_argument(
        "--pose-type", choices=("odom", "pose"), default="odom", help="odom: Odometry; pose: PoseStamped"
    )
    ap.add_argument("--cmd-delay", type=float, default=0.0, help="a command takes effect this late (s)")
    ap.add_argument("--cmd-jitter", type=float, default=0.0, help="plus a uniform 0..this (s)")
    ap.add_argument("--odom-noise", type=float, default=0.0, help="std. dev. of the odometry position (m)")
    ap.add_argument("--seed", type=int, default=0, help="of the jitter and the noise")
    args = ap.parse_args(argv)

    import numpy as np
    from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, get_registry

    from fincoop_net.core.controller import initial_pose
    from fincoop_net.scenario import resolve

    get_registry(str(Path(sys.prefix) / "share"))  # the wheels' .msg files: offline
    scn = resolve(args.scenario, robots=args.robots)
    host, _, port = args.router.rpartition(":")
    n = scn.n
    starts = [initial_pose(scn, i) for i in range(n)]
    pose = [list(p) for p in starts]  # x, y, heading in the scenario frame
    rng = np.random.default_rng(args.seed)
    # per robot: the command in effect (vx, vy, wz in the body frame, since when: monotonic),
    # and the ones received that take effect later (their instant, vx, vy, wz)
    cmd = [(0.0, 0.0, 0.0, 0.0) for _ in range(n)]
    pending: list[list[tuple[float, float, float, float]]] = [[] for _ in range(n)]
    got: list[list[tuple[float, float, float, float]]] = [[] for _ in range(n)]
    lock = threading.Lock()
    stop, moving = threading.Event(), threading.Event()
    twist_type = "geometry_msgs/msg/TwistStamped" if args.twist == "stamped" else "geometry_msgs/msg/Twist"
    pose_type = "geometry_msgs/msg/PoseStamped" if args.pose_type == "pose" else "nav_msgs/msg/Odometry"

    def on_cmd(i: int):
        def cb(msg) -> None:
            if args.twist == "stamped":
                msg = msg.twist
            with lock:
                late = args.cmd_delay + (rng.uniform(0.0, args.cmd_jitter) if args.cmd_jitter else 0.0)
                at = time.monotonic() + late
                if pending[i]:
                    at = max(at, pending[i][-1][0])  # in the order they came, as a link delivers them
                pending[i].append((at, msg.linear.x, msg.linear.y, msg.angular.z))
                got[i].append((time.time(), msg.linear.x, msg.linear.y, msg.angular.z))
                if not moving.is_set() and (msg.linear.x or msg.linear.y or msg.angular.z):
                    moving.set()
                    print("moving", flush=True)  # the first command that moves a robot

        return cb

    common = {"router_ip": host, "router_port": int(port), "domain_id": args.domain}
    subs = [
        ROS2Subscriber(args.cmd_topic.format(i=i), twist_type, on_cmd(i), node_name=f"robot{i}", **common)
        for i in range(n)
    ]
    pubs = [
        ROS2Publisher(args.odom_topic.format(i=i), pose_type, node_name=f"robot{i}", **common)
        for i in range(n)
    ]
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    print("up", flush=True)
    store = pubs[0].session_mgr.store
    T = store.types
    period = 1.0 / args.rate
    t_end = time.monotonic() + args.max_s
    nxt = last = time.monotonic()
    while not stop.is_set() and time.monotonic() < t_end:
        now, wall = time.monotonic(), time.time_ns()  # the poses below are of this instant
        with lock:
            segments = []
            for i in range(n):
                due = [c for c in pending[i] if c[0] <= now]
                pending[i] = [c for c in pending[i] if c[0] > now]
                segments.append(due)
        for i in range(n):
            t, (x, y, th) = last, pose[i]
            for at, *new in [*segments[i], (now, None, None, None)]:
                vx, vy, wz, since = cmd[i]
                if t - since > args.cmd_timeout:
                    vx = vy = wz = 0.0  # the base driver's own cmd_vel timeout
                x, y, th = _advance(x, y, th, vx, vy, wz, max(0.0, min(at, now) - t))
                t = max(t, min(at, now))
                if new[0] is not None:
                    cmd[i] = (*new, at)
            pose[i] = [x, y, th]
            vx, vy, wz, since = cmd[i]
            if now - since > args.cmd_timeout:
                vx = vy = wz = 0.0
            if args.odom_noise:
                x, y = x + rng.normal(0.0, args.odom_noise), y + rng.normal(0.0, args.odom_noise)
            if args.odom_at_zero:  # in the frame the robot started in
                sx, sy, sth = starts[i]
                dx, dy = x - sx, y - sy
                cs, ss = math.cos(sth), math.sin(sth)
                ox, oy, oth = cs * dx + ss * dy, -ss * dx + cs * dy, th - sth
            else:
                ox, oy, oth = x, y, th
            stamp = T["builtin_interfaces/msg/Time"](sec=wall // 10**9, nanosec=wall % 10**9)
            header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom")
            where = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=ox, y=oy, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(oth / 2), w=math.cos(oth / 2)
                ),
            )
            if args.pose_type == "pose":
                pubs[i].publish(header=header, pose=where)
                continue
            pubs[i].publish(
                header=header,
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=where, covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=T["geometry_msgs/msg/Vector3"](x=vx, y=vy, z=0.0),
                        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=wz),
                    ),
                    covariance=np.zeros(36),
                ),
            )
        last = now
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
        if time.monotonic() > nxt:
            nxt = time.monotonic()  # behind (a loaded host): the next period starts now
    if args.record:
        with lock:
            rec = {"robots": [{"commands": got[i], "pose": pose[i]} for i in range(n)]}
        Path(args.record).write_text(json.dumps(rec))
    for x in (*subs, *pubs):
        x.close()
    return 0


def _advance(x: float, y: float, th: float, vx: float, vy: float, wz: float, h: float):
    """A body-frame twist held for h s: the heading halfway through the step sets the motion."""
    mid = th + 0.5 * wz * h
    co, si = math.cos(mid), math.sin(mid)
    x += (co * vx - si * vy) * h
    y += (si * vx + co * vy) * h
    return x, y, math.atan2(math.sin(th + wz * h), math.cos(th + wz * h))


if __name__ == "__main__":
    sys.exit(main())
