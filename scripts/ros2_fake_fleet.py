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
    cmd = [(0.0, 0.0, 0.0, 0.0) for _ in range(n)]  # vx, vy, wz (body frame), when it came (monotonic)
    got: list[list[tuple[float, float, float, float]]] = [[] for _ in range(n)]
    lock = threading.Lock()
    stop, moving = threading.Event(), threading.Event()

    def on_cmd(i: int):
        def cb(msg) -> None:
            with lock:
                cmd[i] = (msg.linear.x, msg.linear.y, msg.angular.z, time.monotonic())
                got[i].append((time.time(), msg.linear.x, msg.linear.y, msg.angular.z))
                if not moving.is_set() and (msg.linear.x or msg.linear.y or msg.angular.z):
                    moving.set()
                    print("moving", flush=True)  # the first command that moves a robot

        return cb

    common = {"router_ip": host, "router_port": int(port), "domain_id": args.domain}
    subs = [
        ROS2Subscriber(
            args.cmd_topic.format(i=i), "geometry_msgs/msg/Twist", on_cmd(i), node_name=f"robot{i}", **common
        )
        for i in range(n)
    ]
    pubs = [
        ROS2Publisher(args.odom_topic.format(i=i), "nav_msgs/msg/Odometry", node_name=f"robot{i}", **common)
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
        step, last = now - last, now  # the time that passed: a real base moves in real time
        with lock:
            c = list(cmd)
        for i in range(n):
            vx, vy, wz, at = c[i]
            if now - at > args.cmd_timeout:
                vx = vy = wz = 0.0  # the base driver's own cmd_vel timeout
            x, y, th = pose[i]
            mid = th + 0.5 * wz * step  # the heading halfway through the step
            co, si = math.cos(mid), math.sin(mid)
            x += (co * vx - si * vy) * step
            y += (si * vx + co * vy) * step
            th = math.atan2(math.sin(th + wz * step), math.cos(th + wz * step))
            pose[i] = [x, y, th]
            if args.odom_at_zero:  # in the frame the robot started in
                sx, sy, sth = starts[i]
                dx, dy = x - sx, y - sy
                cs, ss = math.cos(sth), math.sin(sth)
                ox, oy, oth = cs * dx + ss * dy, -ss * dx + cs * dy, th - sth
            else:
                ox, oy, oth = x, y, th
            stamp = T["builtin_interfaces/msg/Time"](sec=wall // 10**9, nanosec=wall % 10**9)
            pubs[i].publish(
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=ox, y=oy, z=0.0),
                        orientation=T["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=math.sin(oth / 2), w=math.cos(oth / 2)
                        ),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=T["geometry_msgs/msg/Vector3"](x=vx, y=vy, z=0.0),
                        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=wz),
                    ),
                    covariance=np.zeros(36),
                ),
            )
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


if __name__ == "__main__":
    sys.exit(main())
