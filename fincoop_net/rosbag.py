"""Export a recorded run as a rosbag2 directory (metadata.yaml + MCAP storage) for ROS 2 tools.

Written with ``rosbags`` (pure Python; messages are CDR of the standard ROS 2 Jazzy types of its
type store; bag format version 9). Topics, frame ``world`` (docs/replay.md):

    /fincoop/robots         geometry_msgs/msg/PoseArray          the robots that reported, in id
                                                                 order, at their body centres
                                                                 (oriented when the log has
                                                                 headings), one per tick
    /fincoop/target         geometry_msgs/msg/PointStamped       the target U(t_k), one per tick
    /fincoop/obstacles      visualization_msgs/msg/MarkerArray   obstacles (cylinders of their
                                                                 radius), workspace box, target
                                                                 path; once, at the first tick
    /fincoop/robot_markers  visualization_msgs/msg/MarkerArray   a disk per robot (ns "robots",
                                                                 id = robot id), one per tick

Robots are placed at their body centres (rundata.RunData.centres: a unicycle's is l =
control_offset behind the control point the law steers; a single integrator's is the point).
Every stamp (header and bag timestamp) is the run clock's: the log header's ``started_unix`` plus
t_k, in nanoseconds, as in the MCAP export. The directory is written aside and renamed into place.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fincoop_net.export import log_time_ns, run_headings
from fincoop_net.rundata import ReplayError, RunData, load_run

__all__ = ["BAG_DIR", "FRAME", "TOPICS", "RosbagResult", "export_rosbag2"]

BAG_DIR = "rosbag2"
FRAME = "world"
TOPICS = {
    "/fincoop/robots": "geometry_msgs/msg/PoseArray",
    "/fincoop/target": "geometry_msgs/msg/PointStamped",
    "/fincoop/obstacles": "visualization_msgs/msg/MarkerArray",
    "/fincoop/robot_markers": "visualization_msgs/msg/MarkerArray",
}


@dataclass
class RosbagResult:
    path: Path
    messages: int
    run: RunData


class _Types:
    """The message classes of the type store, with the constructors this export needs."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_JAZZY)
        t = self.store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.Header = t["std_msgs/msg/Header"]
        self.ColorRGBA = t["std_msgs/msg/ColorRGBA"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.PointStamped = t["geometry_msgs/msg/PointStamped"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseArray = t["geometry_msgs/msg/PoseArray"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Marker = t["visualization_msgs/msg/Marker"]
        self.MarkerArray = t["visualization_msgs/msg/MarkerArray"]
        self.MeshFile = t["visualization_msgs/msg/MeshFile"]
        self.CompressedImage = t["sensor_msgs/msg/CompressedImage"]
        self.identity = self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def header(self, ns: int) -> object:
        return self.Header(
            stamp=self.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=FRAME
        )

    def quat(self, heading: float | None) -> object:
        if heading is None or not math.isfinite(heading):
            return self.identity
        return self.Quaternion(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))

    def pose(self, x: float, y: float, z: float = 0.0, heading: float | None = None) -> object:
        return self.Pose(
            position=self.Point(x=float(x), y=float(y), z=float(z)), orientation=self.quat(heading)
        )

    def color(self, r: float, g: float, b: float, a: float = 1.0) -> object:
        return self.ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))

    def marker(self, header, ns: str, ident: int, kind: int, pose, scale, color, points=()) -> object:
        return self.Marker(
            header=header,
            ns=ns,
            id=int(ident),
            type=kind,
            action=self.Marker.ADD,
            pose=pose,
            scale=self.Vector3(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            color=color,
            lifetime=self.Duration(sec=0, nanosec=0),  # for ever
            frame_locked=False,
            points=list(points),
            colors=[],
            texture_resource="",
            texture=self.CompressedImage(header=header, format="", data=np.zeros(0, dtype=np.uint8)),
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=self.MeshFile(filename="", data=np.zeros(0, dtype=np.uint8)),
            mesh_use_embedded_materials=False,
        )


def _world_markers(ty: _Types, run: RunData, ns: int) -> object:
    from fincoop_net.foxglove import disk_radius

    header = ty.header(ns)
    markers = []
    scn = run.scenario
    if scn is not None:
        h = 0.2 * disk_radius(scn)
        grey = ty.color(0.45, 0.45, 0.45, 0.9)
        for j, o in enumerate(scn.obstacles):
            d = 2 * o.radius
            markers.append(
                ty.marker(
                    header, "obstacles", j, ty.Marker.CYLINDER, ty.pose(*o.center, h / 2), (d, d, h), grey
                )
            )
        (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        markers.append(
            ty.marker(
                header,
                "workspace",
                0,
                ty.Marker.LINE_STRIP,
                ty.pose(0.0, 0.0),
                (0.02, 0.0, 0.0),
                ty.color(0.1, 0.1, 0.1),
                [ty.Point(x=float(x), y=float(y), z=0.0) for x, y in corners],
            )
        )
    pts = run.targets[np.isfinite(run.targets).all(axis=1)]
    if len(pts) > 2000:
        pts = pts[np.linspace(0, len(pts) - 1, 2000).round().astype(int)]
    if len(pts) >= 2:
        markers.append(
            ty.marker(
                header,
                "target_path",
                0,
                ty.Marker.LINE_STRIP,
                ty.pose(0.0, 0.0),
                (0.01, 0.0, 0.0),
                ty.color(0.85, 0.1, 0.1, 0.5),
                [ty.Point(x=float(x), y=float(y), z=0.0) for x, y in pts],
            )
        )
    return ty.MarkerArray(markers=markers)


def export_rosbag2(path: str | Path | RunData, out: str | Path | None = None) -> RosbagResult:
    """Write the run at ``path`` (run dir, log, or RunData) as a rosbag2 directory ``out``
    (default <run dir>/rosbag2). ``out`` must not exist yet (rosbag2's own rule)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError

    from fincoop_net.foxglove import disk_radius, robot_rgb

    run = path if isinstance(path, RunData) else load_run(path)
    if run.k_count == 0:
        raise ReplayError(f"{run.log_path}: no tick record survived, nothing to export")
    dest = Path(out) if out is not None else run.run_dir / BAG_DIR
    if dest.exists():
        raise ReplayError(f"{dest}: already exists; rosbag2 writes a new directory (remove it or give --out)")
    ty = _Types()
    ser = ty.store.serialize_cdr
    start = run.header.get("started_unix")
    headings = run_headings(run)
    radius = disk_radius(run.scenario)
    colors = [ty.color(*c, 0.9) for c in robot_rgb(max(1, run.n))]
    h = 0.2 * radius
    centres = run.centres  # the bodies: a unicycle's disk is l = control_offset behind its control point
    reported = np.isfinite(centres).all(axis=2)
    # rosbags names the storage file after the directory: write <stage>/<dest.name>, then move it
    stage = dest.with_name(f".{dest.name}.tmp{os.getpid()}")
    shutil.rmtree(stage, ignore_errors=True)
    count = 0
    try:
        stage.mkdir(parents=True)
        with Writer(stage / dest.name, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {
                topic: w.add_connection(topic, msgtype, typestore=ty.store)
                for topic, msgtype in TOPICS.items()
            }

            def put(topic: str, ns: int, msg) -> None:
                nonlocal count
                w.write(conns[topic], ns, ser(msg, TOPICS[topic]))
                count += 1

            put("/fincoop/obstacles", log_time_ns(start, float(run.times[0])), _world_markers(ty, run, 0))
            for row in range(run.k_count):
                ns = log_time_ns(start, float(run.times[row]))
                header = ty.header(ns)
                ids = np.flatnonzero(reported[row])
                head = [None] * len(ids) if headings is None else headings[row, ids].tolist()
                xy = centres[row, ids].tolist()
                put(
                    "/fincoop/robots",
                    ns,
                    ty.PoseArray(
                        header=header,
                        poses=[ty.pose(x, y, 0.0, hd) for (x, y), hd in zip(xy, head, strict=True)],
                    ),
                )
                U = run.targets[row]
                put(
                    "/fincoop/target",
                    ns,
                    ty.PointStamped(header=header, point=ty.Point(x=float(U[0]), y=float(U[1]), z=0.0)),
                )
                d = 2 * radius
                put(
                    "/fincoop/robot_markers",
                    ns,
                    ty.MarkerArray(
                        markers=[
                            ty.marker(
                                header,
                                "robots",
                                i,
                                ty.Marker.CYLINDER,
                                ty.pose(x, y, h / 2, hd),
                                (d, d, h),
                                colors[i],
                            )
                            for i, (x, y), hd in zip(ids.tolist(), xy, head, strict=True)
                        ]
                    ),
                )
        (stage / dest.name).replace(dest)
        stage.rmdir()
    except (OSError, WriterError) as e:
        shutil.rmtree(stage, ignore_errors=True)
        raise ReplayError(f"{dest}: cannot write rosbag2: {getattr(e, 'strerror', None) or e}") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return RosbagResult(path=dest, messages=count, run=run)
