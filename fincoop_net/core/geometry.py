"""The local free workspace of a disk robot (paper section 3; docs/model.md §2).

The cell of a robot of radius r at p is the power-diagram cell of Arslan and Koditschek
intersected with the workspace shrunk by r:

    LF(p) = { x : a_k(p)^T x <= b_k(p) for every obstacle k,  n_w^T x <= h_w - r ||n_w|| }
    a_k(p) = o_k - p
    b_k(p) = a_k^T p + ||a_k||^2 / 2 - (rho_k^2 - r^2) / 2 - r ||a_k||

Every point of LF(p) is at least rho_k + r from every o_k, so a step that stays inside the
current cell cannot collide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class World:
    """Static geometry seen by one robot: its radius, the obstacles and the walls.

    ``wall_n`` holds unit outward normals and ``wall_h`` the offsets of the walls already
    shrunk by the robot radius (n^T x <= h - r ||n||), so they are used as they are.
    """

    radius: float
    obs_c: np.ndarray  # (m, 2) obstacle centres o_k
    obs_r: np.ndarray  # (m,) obstacle radii rho_k
    wall_n: np.ndarray  # (w, 2) unit normals
    wall_h: np.ndarray  # (w,) shrunk offsets

    @property
    def m(self) -> int:
        return len(self.obs_r)

    @property
    def rows(self) -> tuple[tuple[tuple[float, float, float], ...], tuple[tuple[float, float, float], ...]]:
        """Plain-float copies for the per-tick step: obstacles (ox, oy, rho^2), walls (nx, ny, h)."""
        cached = self.__dict__.get("_rows")
        if cached is None:
            obs = tuple(
                (float(c[0]), float(c[1]), float(r) ** 2) for c, r in zip(self.obs_c, self.obs_r, strict=True)
            )
            walls = tuple(
                (float(n[0]), float(n[1]), float(h)) for n, h in zip(self.wall_n, self.wall_h, strict=True)
            )
            cached = (obs, walls)
            object.__setattr__(self, "_rows", cached)
        return cached

    def relieved(self, obstacles: tuple[float, ...], walls: tuple[float, ...]) -> World:
        """This world with obstacle k's radius less ``obstacles[k]`` (not below 0) and wall w
        moved out by ``walls[w]`` (m, >= 0): the cell of a control point that starts outside
        its own (a unicycle beside something, core/controller.py ``Controller.relief``)."""
        rho = np.maximum(self.obs_r - np.asarray(obstacles, dtype=float).reshape(-1), 0.0)
        h = self.wall_h + np.asarray(walls, dtype=float).reshape(-1)
        for a in (rho, h):
            a.setflags(write=False)
        return World(self.radius, self.obs_c, rho, self.wall_n, h)

    @classmethod
    def build(
        cls,
        radius: float,
        obstacles: list[tuple[tuple[float, float], float]],
        walls: list[tuple[tuple[float, float], float]],
    ) -> World:
        """From ``[(centre, radius)]`` obstacles and ``[(normal, h)]`` walls n^T x <= h."""
        oc = np.array([c for c, _ in obstacles], dtype=float).reshape(-1, 2)
        orad = np.array([r for _, r in obstacles], dtype=float).reshape(-1)
        wn = np.array([n for n, _ in walls], dtype=float).reshape(-1, 2)
        wh = np.array([h for _, h in walls], dtype=float).reshape(-1)
        norms = np.linalg.norm(wn, axis=1) if len(wn) else np.zeros(0)
        if np.any(norms == 0):
            raise ValueError("a wall normal is zero")
        # Normalise so the shrink r ||n|| is just r, and 1/s has the same scale per wall.
        wn = wn / norms[:, None] if len(wn) else wn
        wh = wh / norms - radius if len(wh) else wh
        for a in (oc, orad, wn, wh):
            a.setflags(write=False)
        return cls(float(radius), oc, orad, wn, wh)

    @classmethod
    def from_scenario(cls, scn) -> World:
        """Duck-typed on Scenario (radius, obstacles, workspace.halfplanes())."""
        return cls.build(
            scn.radius,
            [(o.center, o.radius) for o in scn.obstacles],
            scn.workspace.halfplanes(),
        )


def halfplanes(p: np.ndarray, world: World) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of LF(p): rows a_k(p)^T x <= b_k(p) for obstacles, then the walls (docs/model.md §2)."""
    a = world.obs_c - p
    na = np.sqrt((a * a).sum(axis=1))
    rho2_r2 = world.obs_r**2 - world.radius**2
    b_obs = a @ p + 0.5 * na**2 - 0.5 * rho2_r2 - world.radius * na
    return np.vstack([a, world.wall_n]), np.concatenate([b_obs, world.wall_h])


def halfplanes_paper(p: np.ndarray, world: World) -> tuple[np.ndarray, np.ndarray]:
    """The same obstacle rows written as the paper writes them (theta form), for tests.

    theta_k = 1/2 - (rho_k^2 - r^2) / (2 ||o_k - p||^2)
    b_k     = a_k^T (theta_k o_k + (1 - theta_k) p + r (p - o_k) / ||p - o_k||)
    """
    a = world.obs_c - p
    na = np.linalg.norm(a, axis=1)
    theta = 0.5 - (world.obs_r**2 - world.radius**2) / (2 * na**2)
    pts = theta[:, None] * world.obs_c + (1 - theta)[:, None] * p + world.radius * (-a) / na[:, None]
    return a, (a * pts).sum(axis=1)


def slack_at_robot(p: np.ndarray, world: World) -> np.ndarray:
    """s_k = b_k(p) - a_k(p)^T p in closed form: ((||o_k - p|| - r)^2 - rho_k^2) / 2 for
    obstacles, h_w - n_w^T p for walls. Positive exactly when the robot is clear."""
    na = np.sqrt(((world.obs_c - p) ** 2).sum(axis=1))
    s_obs = 0.5 * ((na - world.radius) ** 2 - world.obs_r**2)
    return np.concatenate([s_obs, world.wall_h - world.wall_n @ p])


def clearance(p: np.ndarray, world: World) -> float:
    """min_k ||p - o_k|| - rho_k - r (inf with no obstacles); < 0 is a collision."""
    if world.m == 0:
        return float("inf")
    return float((np.linalg.norm(world.obs_c - p, axis=1) - world.obs_r - world.radius).min())


def sensed_rows(p: tuple[float, float], sensed) -> list[tuple[float, float, float]]:
    """Buffered Voronoi half-planes of the robots robot i senses (docs/model.md §8).

    Robot j sensed at q_j, with buffer beta_j (r, grown by the staleness of q_j), enters
    LF(p) as the bisector of p and q_j pushed back by beta_j towards p:

        a_j = q_j - p,   a_j^T x <= a_j^T (p + q_j) / 2 - beta_j ||a_j||

    returned as (a_x, a_y, s_j) with the slack at x = p, s_j = ||a_j||^2 / 2 - beta_j ||a_j||:
    positive exactly when ||p - q_j|| > 2 beta_j. Two robots that each stay in their own row
    (computed from the same two positions) keep ||x_i - x_j|| >= 2 beta.
    ``sensed``: (q_x, q_y, beta) per robot."""
    px, py = p
    out = []
    for qx, qy, beta in sensed:
        ax, ay = qx - px, qy - py
        na = math.sqrt(ax * ax + ay * ay)
        out.append((ax, ay, 0.5 * na * na - beta * na))
    return out
