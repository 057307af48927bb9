"""The plant: the robots' bodies, their sensors, and the judge of contacts (docs/plant.md).

The world role (net/world.py) and ``fincoop simulate`` (sim.py) run this same code, so a
lockstep run equals a simulation bit for bit. A plant owns each body's pose (x, y, heading
of the body centre), applies the robots' commands over a tick with the body's kinematics
(core/bodies.py), tells each robot which others it senses, and judges contacts from its own
poses -- never from what the controllers believe.

    plant = make_plant(scn)
    poses = plant.poses()                 # (N, 3)
    plant.apply(cmds, scn.dt)             # (N, 2): (vx, vy) or (v, omega) per robot
    judge = contacts(poses, scn)          # per-robot contact flags
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fincoop_net.core import bodies
from fincoop_net.core.controller import Body, initial_pose, same_pose

ENGINES = ("builtin", "irsim")


class Plant(Protocol):
    n: int

    def poses(self) -> np.ndarray:
        """(N, 3) float64: x, y, heading (rad) of each body centre."""
        ...

    def apply(self, cmds: np.ndarray, dt: float) -> None:
        """Advance every body by dt under ``cmds`` (N, 2), already within the limits."""
        ...

    def collisions(self) -> np.ndarray | None:
        """(N,) bool: the engine's own collision flags after the last ``apply`` (or None)."""
        ...

    def close(self) -> None: ...


class BuiltinPlant:
    """Exact integration of every body over a tick: c + dt u for a single integrator (the
    same floats as the law's own prediction), the arc of constant (v, omega) for a unicycle."""

    def __init__(self, scn) -> None:
        self.n = scn.n
        self.unicycle = getattr(scn, "kinematics", "single-integrator") == "unicycle"
        poses = [initial_pose(scn, i) for i in range(scn.n)]
        self._c = [(p[0], p[1]) for p in poses]
        self._th = [p[2] for p in poses]

    def poses(self) -> np.ndarray:
        return np.array([(c[0], c[1], th) for c, th in zip(self._c, self._th, strict=True)], dtype=float)

    def pose(self, i: int) -> tuple[float, float, float]:
        return (self._c[i][0], self._c[i][1], self._th[i])

    def apply(self, cmds, dt: float) -> None:
        for i in range(self.n):
            a, b = float(cmds[i][0]), float(cmds[i][1])
            x, y, th = bodies.advance(self.pose(i), a, b, dt, self.unicycle)
            self._c[i], self._th[i] = (x, y), th

    def collisions(self) -> np.ndarray | None:
        return None

    def close(self) -> None:
        pass


def make_plant(scn) -> Plant:
    """The plant of ``[world] engine``: ours, or IR-SIM as an independent judge."""
    engine = getattr(scn, "world_engine", "builtin")
    if engine == "irsim":
        from fincoop_net.plant_irsim import IrsimPlant

        return IrsimPlant(scn)
    return BuiltinPlant(scn)


def take_planned(ahead: dict, k: int, pose: tuple[float, float, float], body: Body) -> tuple[object, bool]:
    """A command lead's rule (docs/plant.md): the command planned for tick ``k`` taken out of
    ``ahead`` (tick -> command, older ones dropped too), and whether the plant applies it at
    ``pose`` -- only if it was planned for where the body is (``same_pose``). (None, False):
    no command for the tick; (cmd, False): planned for another pose. Either way the body
    stops for the tick. The world role and sim.DelayedSwarm both apply it."""
    cmd = ahead.pop(k, None)
    for old in [t for t in ahead if t < k]:
        del ahead[old]
    if cmd is None:
        return None, False
    return cmd, cmd.at is None or same_pose(body, cmd.at, pose)


# Robots reported per sensing: the nearest this many within range. In a packed swarm the
# nearest two rings of neighbours (18 in a hexagonal packing) are all a step can reach; more
# rows only cost every robot and the wire (docs/plant.md).
MAX_SENSED = 24


def sensed_by(poses: np.ndarray, sensing_range: float, most: int = MAX_SENSED) -> list[list[int]]:
    """For each robot, the others whose body centre is within ``sensing_range`` of its own --
    the ``most`` nearest of them (ties by robot number) -- in robot order (a range sensor:
    positions only, no communication)."""
    c = poses[:, :2]
    n = len(c)
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
    near = d2 <= sensing_range * sensing_range
    np.fill_diagonal(near, False)
    counts = near.sum(axis=1)
    if n and counts.max() > most:
        # whole-matrix operations, not a few numpy calls per robot (the world does this every
        # tick): each robot's rank of every other by distance, ties by robot number (a stable
        # sort puts out-of-range ones, at inf, last); keep the ``most`` nearest in range
        order = np.argsort(np.where(near, d2, np.inf), axis=1, kind="stable")
        rank = np.empty_like(order)
        rank[np.arange(n)[:, None], order] = np.arange(n)
        near &= rank < most
        counts = np.minimum(counts, most)
    cols = np.nonzero(near)[1]  # row by row, each row's in robot order
    return [part.tolist() for part in np.split(cols, np.cumsum(counts)[:-1])] if n else []


@dataclass(frozen=True)
class ContactFlags:
    obstacle: np.ndarray  # (N,) bool: the body overlaps an obstacle
    robot: np.ndarray  # (N,) bool: the body overlaps another body (disk bodies only)
    wall: np.ndarray  # (N,) bool: the body crosses the workspace boundary


def contacts(poses: np.ndarray, scn) -> ContactFlags:
    """Contacts of the body disks (radius r around each centre) at one instant."""
    c = poses[:, :2]
    r = scn.radius
    n = len(c)
    if scn.obstacles:
        oc = np.array([o.center for o in scn.obstacles], dtype=float)
        orad = np.array([o.radius for o in scn.obstacles], dtype=float)
        dist = np.linalg.norm(c[:, None, :] - oc[None, :, :], axis=2)
        obstacle = (dist - orad[None, :] - r < 0.0).any(axis=1)
    else:
        obstacle = np.zeros(n, dtype=bool)
    if getattr(scn, "body", "point") == "disk" and n > 1:
        d = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        robot = (d < 2.0 * r).any(axis=1)
    else:
        robot = np.zeros(n, dtype=bool)
    lo = np.array(scn.workspace.min, dtype=float)
    hi = np.array(scn.workspace.max, dtype=float)
    wall = ((c - r < lo) | (c + r > hi)).any(axis=1)
    return ContactFlags(obstacle, robot, wall)


def count_contacts(centres: np.ndarray, scn) -> dict[str, int]:
    """summary.json's ``contacts``: robot-ticks in contact over a run, from the body centres
    ``centres`` (K+1, N, 2) the plant recorded; NaN rows (no pose) are skipped."""
    out = {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    for frame in centres:
        ok = np.isfinite(frame).all(axis=1)
        if not ok.any():
            continue
        f = contacts(np.asarray(frame)[ok], scn)
        out["robot_obstacle"] += int(f.obstacle.sum())
        out["robot_robot"] += int(f.robot.sum())
        out["wall"] += int(f.wall.sum())
    return out
