"""Export a recorded run as a rosbag2 directory (metadata.yaml + MCAP storage) for ROS 2 tools.

The topics and types of the live stream (``fincoop run --ros2``, net/ros2_live.py), built by
the same functions, in frame ``map`` under ``/fincoop``; written with ``rosbags`` (default
Jazzy, bag format 9), stamped with the run clock, aside and renamed into place.
docs/replay.md, "Foxglove, rosbag2 and the live view", lists the topics; docs/ros2.md the wire.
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

__all__ = ["BAG_DIR", "FRAME", "RosbagResult", "bag_topics", "export_rosbag2"]

BAG_DIR = "rosbag2"
FRAME = "map"
NAMESPACE = "/fincoop"


def bag_topics(n: int, namespace: str = NAMESPACE) -> dict[str, str]:
    """Topic -> type of a bag of n robots: the live stream's (net/ros2_live.py ``topics``)."""
    from fincoop_net.net.ros2_live import topics

    return topics(namespace, n)


@dataclass
class RosbagResult:
    path: Path
    messages: int
    run: RunData


def _twist(kinematics: str, l: float, vel, heading: float) -> tuple[float, float, float]:
    """The body-frame twist (forward, sideways, turn) of a recorded control-point velocity:
    for a single integrator the velocity turned into the body frame; for a unicycle (v, omega)
    by eq. (9.2) (docs/model.md §9), the control point's velocity being R(theta) (v, l omega)."""
    if not (np.isfinite(vel).all() and math.isfinite(heading)):
        return 0.0, 0.0, 0.0
    c, s = math.cos(heading), math.sin(heading)
    bx, by = c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1]
    if kinematics == "unicycle" and l > 0:
        return bx, 0.0, by / l
    return bx, by, 0.0


def _distro_metadata(w, distro: str) -> None:
    """rosbags writes ``ros_distro: rosbags`` into the bag's metadata (the MCAP's copy and
    metadata.yaml): name the distro whose types the bag holds instead."""
    storage = w.storage
    close = storage.close

    def named(version: int, metadata: str) -> None:
        close(version, metadata.replace("ros_distro: rosbags", f"ros_distro: {distro}"))

    storage.close = named


def export_rosbag2(
    path: str | Path | RunData, out: str | Path | None = None, distro: str = "jazzy"
) -> RosbagResult:
    """Write the run at ``path`` (run dir, log, or RunData) as a rosbag2 directory ``out``
    (default <run dir>/rosbag2). ``out`` must not exist yet (rosbag2's own rule)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError

    from fincoop_net.foxglove import disk_radius
    from fincoop_net.net.ros2 import Ros2Wire
    from fincoop_net.net.ros2_live import (
        child_frame,
        robot_markers,
        static_markers,
        target_heading,
        target_markers,
    )

    run = path if isinstance(path, RunData) else load_run(path)
    if run.k_count == 0:
        raise ReplayError(f"{run.log_path}: no tick record survived, nothing to export")
    dest = Path(out) if out is not None else run.run_dir / BAG_DIR
    if dest.exists():
        raise ReplayError(f"{dest}: already exists; rosbag2 writes a new directory (remove it or give --out)")
    wire = Ros2Wire(distro)
    b = wire.build
    start = run.header.get("started_unix")
    headings = run_headings(run)
    radius = disk_radius(run.scenario)
    scn = run.scenario
    formation = [tuple(d) for d in run.offsets] if scn is not None else []
    l = run.control_offset if run.kinematics == "unicycle" else 0.0
    centres = run.centres  # the bodies: a unicycle's disk is l = control_offset behind its control point
    reported = np.isfinite(centres).all(axis=2)
    topics = bag_topics(run.n)
    odom_topic = [f"{NAMESPACE}/robot{i}/odom" for i in range(run.n)]
    stage = dest.with_name(f".{dest.name}.tmp{os.getpid()}")
    shutil.rmtree(stage, ignore_errors=True)
    count = 0
    try:
        stage.mkdir(parents=True)
        with Writer(stage / dest.name, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            _distro_metadata(w, distro)
            conns = {t: w.add_connection(t, typ, typestore=wire.store) for t, typ in topics.items()}

            def put(topic: str, ns: int, msg) -> None:
                nonlocal count
                w.write(conns[topic], ns, wire.serialize(msg, topics[topic]))
                count += 1

            ns0 = log_time_ns(start, float(run.times[0]))
            if scn is not None:
                put(f"{NAMESPACE}/markers", ns0, b.marker_array(static_markers(b, b.header(ns0, FRAME), scn)))
            for row in range(run.k_count):
                ns = log_time_ns(start, float(run.times[row]))
                header = b.header(ns, FRAME)
                put("/clock", ns, b.clock(ns))
                transforms, markers = [], []
                for i in np.flatnonzero(reported[row]).tolist():
                    x, y = centres[row, i].tolist()
                    hd = float(headings[row, i]) if headings is not None else math.nan
                    th = hd if math.isfinite(hd) else 0.0
                    v, vy, wz = _twist(run.kinematics, l, run.velocities[row, i], hd)
                    put(odom_topic[i], ns, b.odometry(ns, FRAME, child_frame(i), x, y, th, v, wz, vy))
                    transforms.append(b.transform(ns, FRAME, child_frame(i), x, y, th))
                    markers += robot_markers(b, header, i, run.n, (x, y, th), radius)
                put("/tf", ns, b.tf(transforms))
                U, dU = run.targets[row].tolist(), run.target_vel[row].tolist()
                if all(map(math.isfinite, U)):
                    th_u = target_heading(dU) if all(map(math.isfinite, dU)) else 0.0
                    put(f"{NAMESPACE}/target", ns, b.pose_stamped(ns, FRAME, U[0], U[1], th_u))
                    slots = [(U[0] + d[0], U[1] + d[1]) for d in formation]
                    markers += target_markers(b, header, U, slots, radius)
                put(f"{NAMESPACE}/markers", ns, b.marker_array(markers))
        meta = stage / dest.name / "metadata.yaml"
        meta.write_text(meta.read_text().replace("ros_distro: rosbags", f"ros_distro: {distro}"))
        (stage / dest.name).replace(dest)
        stage.rmdir()
    except (OSError, WriterError) as e:
        shutil.rmtree(stage, ignore_errors=True)
        raise ReplayError(f"{dest}: cannot write rosbag2: {getattr(e, 'strerror', None) or e}") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return RosbagResult(path=dest, messages=count, run=run)
