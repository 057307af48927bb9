"""Foxglove-native messages of a run: what Foxglove's 3D panel draws (docs/replay.md).

Built with foxglove-sdk's well-known message classes (``foxglove.messages``), encoded as
protobuf with the schemas the SDK ships. The same builders serve the MCAP export
(fincoop_net/export.py, one message per tick) and the live view (fincoop_net/view.py, over
the Foxglove WebSocket protocol); docs/replay.md, "Foxglove, rosbag2 and the live view",
lists the topics (frame ``world``, metres). Every robot position given to these builders is
its **body centre** (docs/plant.md, ``rundata.RunData.centres``); a robot without a heading
is an unoriented disk.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from foxglove import messages as fm

__all__ = [
    "FRAME",
    "TOPIC_POSES",
    "TOPIC_SCENE",
    "TOPIC_TF",
    "TOPIC_WORLD",
    "TOPICS",
    "disk_radius",
    "poses_msg",
    "robot_colors",
    "robot_rgb",
    "stamp",
    "swarm_update",
    "transforms_msg",
    "world_update",
]

FRAME = "world"
TOPIC_WORLD = "/fincoop/scene/world"
TOPIC_SCENE = "/fincoop/scene"
TOPIC_POSES = "/fincoop/robots/poses"
TOPIC_TF = "/tf"
# topic -> message class: the MCAP export registers these schemas, the live view these channels
TOPICS: dict[str, type] = {
    TOPIC_WORLD: fm.SceneUpdate,
    TOPIC_SCENE: fm.SceneUpdate,
    TOPIC_POSES: fm.PosesInFrame,
    TOPIC_TF: fm.FrameTransforms,
}

_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_WALL = fm.Color(r=0.1, g=0.1, b=0.1, a=1.0)
_OBSTACLE = fm.Color(r=0.45, g=0.45, b=0.45, a=0.9)
_TARGET = fm.Color(r=0.85, g=0.1, b=0.1, a=1.0)
_TARGET_PATH = fm.Color(r=0.85, g=0.1, b=0.1, a=0.5)


def stamp(ns: int) -> fm.Timestamp:
    """A foxglove Timestamp from integer nanoseconds."""
    ns = max(0, int(ns))
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _quat(heading: float | None) -> fm.Quaternion:
    if heading is None or not math.isfinite(heading):
        x, y, z, w = _IDENTITY
    else:
        x, y, z, w = 0.0, 0.0, math.sin(heading / 2.0), math.cos(heading / 2.0)
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _pose(x: float, y: float, z: float = 0.0, heading: float | None = None) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)), orientation=_quat(heading))


# matplotlib's tab10, and viridis at 17 evenly spaced stops: the figures' colours without
# importing matplotlib in an export or a live view
_TAB10 = (
    (0.1216, 0.4667, 0.7059), (1.0, 0.498, 0.0549), (0.1725, 0.6275, 0.1725), (0.8392, 0.1529, 0.1569),
    (0.5804, 0.4039, 0.7412), (0.549, 0.3373, 0.2941), (0.8902, 0.4667, 0.7608), (0.498, 0.498, 0.498),
    (0.7373, 0.7412, 0.1333), (0.0902, 0.7451, 0.8118),
)  # fmt: skip
_VIRIDIS = (
    (0.267, 0.0049, 0.3294), (0.2823, 0.095, 0.4173), (0.2788, 0.1755, 0.4834), (0.259, 0.2515, 0.5247),
    (0.2297, 0.3224, 0.5457), (0.1994, 0.3876, 0.5546), (0.1727, 0.4488, 0.5579), (0.149, 0.5081, 0.5573),
    (0.1276, 0.5669, 0.5506), (0.1206, 0.6258, 0.5335), (0.1579, 0.6838, 0.5017), (0.2461, 0.7389, 0.452),
    (0.3692, 0.7889, 0.3829), (0.516, 0.8312, 0.2943), (0.6785, 0.8637, 0.1895), (0.8456, 0.8873, 0.0997),
    (0.9932, 0.9062, 0.1439),
)  # fmt: skip


def robot_rgb(n: int) -> np.ndarray:
    """(n, 3) RGB in [0, 1], one per robot, as the replay figures pick them: tab10 up to 10
    robots, viridis from robot 0 to robot n-1 beyond (interpolated between 17 stops)."""
    if n <= 10:
        return np.array(_TAB10[:n], dtype=float).reshape(n, 3)
    stops = np.array(_VIRIDIS)
    x = np.linspace(0.0, 1.0, n)
    grid = np.linspace(0.0, 1.0, len(stops))
    return np.stack([np.interp(x, grid, stops[:, c]) for c in range(3)], axis=1)


def robot_colors(n: int) -> list[fm.Color]:
    """One colour per robot (robot_rgb), 0.9 opaque."""
    return [fm.Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=0.9) for c in robot_rgb(n)]


def disk_radius(scn) -> float:
    """Drawn robot radius: the scenario's r; a point robot (r = 0) or an unknown scenario gets a
    visible dot (1 % of the workspace diagonal, or 0.05 m)."""
    if scn is None:
        return 0.05
    r = float(scn.radius)
    if r > 0:
        return r
    ws = scn.workspace
    return 0.01 * math.hypot(ws.max[0] - ws.min[0], ws.max[1] - ws.min[1])


def world_update(scn, target_path: np.ndarray | None, ns: int) -> fm.SceneUpdate:
    """The static scene: workspace box, obstacles (cylinders of their radius), the target's path.
    ``scn`` may be None (unknown scenario): only the path is drawn."""
    ts = stamp(ns)
    entities = []
    if scn is not None:
        (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
        box = [fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        entities.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="workspace",
                frame_locked=True,
                lines=[
                    fm.LinePrimitive(
                        type=fm.LinePrimitiveLineType.LineLoop,
                        pose=_pose(0.0, 0.0),
                        thickness=2.0,
                        scale_invariant=True,
                        points=box,
                        color=_WALL,
                    )
                ],
            )
        )
        h = _height(scn)
        entities.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="obstacles",
                frame_locked=True,
                cylinders=[
                    fm.CylinderPrimitive(
                        pose=_pose(o.center[0], o.center[1], h),
                        size=fm.Vector3(x=2 * o.radius, y=2 * o.radius, z=2 * h),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_OBSTACLE,
                    )
                    for o in scn.obstacles
                ],
            )
        )
    if target_path is not None:
        pts = np.asarray(target_path, dtype=float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) > 2000:  # a path is a line: 2000 vertices draw it as well as 100 000
            pts = pts[np.linspace(0, len(pts) - 1, 2000).round().astype(int)]
        entities.append(
            fm.SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="target_path",
                frame_locked=True,
                lines=[
                    fm.LinePrimitive(
                        type=fm.LinePrimitiveLineType.LineStrip,
                        pose=_pose(0.0, 0.0),
                        thickness=1.5,
                        scale_invariant=True,
                        points=[fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in pts],
                        color=_TARGET_PATH,
                    )
                ],
            )
        )
    return fm.SceneUpdate(entities=entities)


def _height(scn) -> float:
    """Half height of the drawn disks: thin against the robot (0.1 r), never zero."""
    return 0.1 * disk_radius(scn)


def swarm_update(
    ns: int,
    ids: Sequence[int],
    positions: np.ndarray,
    *,
    radius: float,
    colors: Sequence[fm.Color],
    ks: Sequence[int],
    ts: Sequence[float],
    headings: np.ndarray | None = None,
    target: Sequence[float] | None = None,
    robot_ns: Sequence[int] | None = None,
) -> fm.SceneUpdate:
    """One frame: robot ``ids[j]`` at ``positions[j]`` (a disk of ``radius``; oriented by
    ``headings[j]`` when given and finite), its tick ``ks[j]`` and time ``ts[j]`` in the entity's
    metadata, and the target at ``target`` (skipped when None or NaN)."""
    h = 0.1 * radius
    size = fm.Vector3(x=2 * radius, y=2 * radius, z=2 * h)
    frame_ts = stamp(ns)
    entities = []
    for j, i in enumerate(ids):
        x, y = float(positions[j][0]), float(positions[j][1])
        heading = None if headings is None else float(headings[j])
        oriented = heading is not None and math.isfinite(heading)
        pose = _pose(x, y, h, heading)
        arrows = (
            [
                fm.ArrowPrimitive(
                    pose=_pose(x, y, 2 * h + 0.01 * radius, heading),
                    shaft_length=0.9 * radius,
                    shaft_diameter=0.15 * radius,
                    head_length=0.5 * radius,
                    head_diameter=0.4 * radius,
                    color=_WALL,
                )
            ]
            if oriented
            else None
        )
        entities.append(
            fm.SceneEntity(
                timestamp=frame_ts if robot_ns is None else stamp(robot_ns[j]),
                frame_id=FRAME,
                id=f"robot/{int(i)}",
                frame_locked=True,
                metadata=[
                    fm.KeyValuePair(key="robot", value=str(int(i))),
                    fm.KeyValuePair(key="k", value=str(int(ks[j]))),
                    fm.KeyValuePair(key="t", value=repr(float(ts[j]))),
                ],
                cylinders=[
                    fm.CylinderPrimitive(
                        pose=pose,
                        size=size,
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=colors[int(i) % len(colors)],
                    )
                ],
                arrows=arrows,
            )
        )
    if target is not None and all(math.isfinite(float(v)) for v in target):
        r = 0.6 * radius
        entities.append(
            fm.SceneEntity(
                timestamp=frame_ts,
                frame_id=FRAME,
                id="target",
                frame_locked=True,
                spheres=[
                    fm.SpherePrimitive(
                        pose=_pose(target[0], target[1], r),
                        size=fm.Vector3(x=2 * r, y=2 * r, z=2 * r),
                        color=_TARGET,
                    )
                ],
            )
        )
    return fm.SceneUpdate(entities=entities)


def poses_msg(ns: int, positions: np.ndarray, headings: np.ndarray | None = None) -> fm.PosesInFrame:
    """The given robots' poses (rows of ``positions``), in that order."""
    return fm.PosesInFrame(
        timestamp=stamp(ns),
        frame_id=FRAME,
        poses=[
            _pose(p[0], p[1], 0.0, None if headings is None else float(headings[j]))
            for j, p in enumerate(positions)
        ],
    )


def transforms_msg(
    ns: int, ids: Sequence[int], positions: np.ndarray, headings: np.ndarray | None = None
) -> fm.FrameTransforms:
    """world -> robot_<i> for each given robot: a frame that follows it (a camera can follow it)."""
    ts = stamp(ns)
    return fm.FrameTransforms(
        transforms=[
            fm.FrameTransform(
                timestamp=ts,
                parent_frame_id=FRAME,
                child_frame_id=f"robot_{int(i)}",
                translation=fm.Vector3(x=float(positions[j][0]), y=float(positions[j][1]), z=0.0),
                rotation=_quat(None if headings is None else float(headings[j])),
            )
            for j, i in enumerate(ids)
        ]
    )
