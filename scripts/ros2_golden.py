"""Write tests/data/ros2_golden.json: CDR bytes of the ROS 2 messages fincoop sends, made by
ROS 2 Jazzy's own typesupport (rclpy.serialization), the reference tests/test_ros2.py checks
fincoop_net/net/ros2.py against.

It runs where rclpy runs, not in the project's environment (it imports nothing of fincoop):

    python -m venv /tmp/rosref
    /tmp/rosref/bin/pip install ros-jazzy-rclpy ros-jazzy-rmw-fastrtps-cpp \
        ros-jazzy-nav-msgs ros-jazzy-visualization-msgs ros-jazzy-rosgraph-msgs
    LD_LIBRARY_PATH=/tmp/rosref/lib /tmp/rosref/bin/python scripts/ros2_golden.py \
        > tests/data/ros2_golden.json

Each case is the message's field values (what the test builds with fincoop's builders) and
the hex of the bytes rclpy serialized them to.
"""

from __future__ import annotations

import json
import math
import sys

CASES = {
    "twist": {"type": "geometry_msgs/msg/Twist", "v": 0.25, "w": -0.5},
    "odometry": {
        "type": "nav_msgs/msg/Odometry", "sec": 1766640000, "nanosec": 123456789, "frame": "map",
        "child": "robot3/base_link", "x": 1.5, "y": -2.25, "heading": 0.7, "v": 0.3, "w": 0.1,
    },
    "pose_stamped": {
        "type": "geometry_msgs/msg/PoseStamped", "sec": 12, "nanosec": 500000000, "frame": "map",
        "x": -0.75, "y": 3.0, "heading": -2.0,
    },
    "marker_array": {
        "type": "visualization_msgs/msg/MarkerArray", "sec": 7, "nanosec": 1, "frame": "map",
        "markers": [
            {"ns": "robots", "id": 3, "kind": 3, "x": 1.0, "y": 2.0, "z": 0.05, "heading": 0.5,
             "scale": [0.3, 0.3, 0.1], "rgba": [0.2, 0.4, 0.6, 0.9], "points": []},
            {"ns": "workspace", "id": 0, "kind": 4, "x": 0.0, "y": 0.0, "z": 0.0, "heading": 0.0,
             "scale": [0.02, 0.0, 0.0], "rgba": [0.1, 0.1, 0.1, 1.0],
             "points": [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]},
        ],
    },
}  # fmt: skip


def _header(c):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    return Header(stamp=Time(sec=c["sec"], nanosec=c["nanosec"]), frame_id=c["frame"])


def _pose(x, y, heading, z=0.0):
    from geometry_msgs.msg import Point, Pose, Quaternion

    return Pose(
        position=Point(x=x, y=y, z=z),
        orientation=Quaternion(z=math.sin(heading / 2), w=math.cos(heading / 2)),
    )


def build(c):
    from geometry_msgs.msg import Point, PoseStamped, Twist, Vector3
    from nav_msgs.msg import Odometry
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    kind = c["type"]
    if kind.endswith("/Twist"):
        return Twist(linear=Vector3(x=c["v"]), angular=Vector3(z=c["w"]))
    if kind.endswith("/Odometry"):
        o = Odometry(header=_header(c), child_frame_id=c["child"])
        o.pose.pose = _pose(c["x"], c["y"], c["heading"])
        o.twist.twist = Twist(linear=Vector3(x=c["v"]), angular=Vector3(z=c["w"]))
        return o
    if kind.endswith("/PoseStamped"):
        return PoseStamped(header=_header(c), pose=_pose(c["x"], c["y"], c["heading"]))
    markers = []
    for mk in c["markers"]:
        m = Marker(header=_header(c), ns=mk["ns"], id=mk["id"], type=mk["kind"], action=Marker.ADD)
        m.pose = _pose(mk["x"], mk["y"], mk["heading"], mk["z"])
        m.scale = Vector3(x=mk["scale"][0], y=mk["scale"][1], z=mk["scale"][2])
        m.color = ColorRGBA(r=mk["rgba"][0], g=mk["rgba"][1], b=mk["rgba"][2], a=mk["rgba"][3])
        m.points = [Point(x=px, y=py) for px, py in mk["points"]]
        markers.append(m)
    return MarkerArray(markers=markers)


def main() -> None:
    from rclpy.serialization import serialize_message

    out = {name: {**c, "cdr": serialize_message(build(c)).hex()} for name, c in CASES.items()}
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
