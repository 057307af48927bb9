"""Feasibility geometry of a scenario: starts, obstacles, formation, the target's path and
speed, the sensing range (docs/model.md §2, §6, §8)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from fincoop_net.core.trajectories import Trajectory, sample_path
from fincoop_net.scenario.model import MAX_PATH_SAMPLES, Obstacle, Vec, Workspace
from fincoop_net.scenario.values import _Errors, _fmt


def _check_obstacles(ws: Workspace, obs: tuple[Obstacle, ...], errs: _Errors, r: float | None = None) -> bool:
    """Inside the workspace and disjoint (errors); a gap a robot of radius r cannot pass
    (a warning: two such disks act as one wall, and a pocket between them can trap a robot)."""
    ok = True
    for k, o in enumerate(obs):
        (x, y), rho = o.center, o.radius
        if x - rho < ws.min[0] or x + rho > ws.max[0] or y - rho < ws.min[1] or y + rho > ws.max[1]:
            errs.add(
                f"obstacles[{k}]",
                f"is not inside the workspace (center {list(o.center)}, radius {_fmt(rho)})",
            )
            ok = False
        for j in range(k):
            gap = math.dist(o.center, obs[j].center) - rho - obs[j].radius
            if gap <= 0:
                errs.add(
                    f"obstacles[{k}]", f"overlaps obstacle {j} (gap {_fmt(gap)}); obstacles must be disjoint"
                )
                ok = False
            elif r is not None and gap <= 2 * r:
                errs.warn(
                    f"obstacles[{k}]",
                    f"gap {_fmt(gap)} to obstacle {j} is no wider than a robot (2 radius = {_fmt(2 * r)}): "
                    "robots cannot pass between them",
                )
    return ok


def position_problems(r: float, p: Vec, ws: Workspace, obs: tuple[Obstacle | None, ...]) -> list[str]:
    """Why a robot of radius ``r`` cannot be at ``p``: outside the workspace shrunk by r, or
    inside / touching an obstacle (the barrier needs a positive slack). Empty if it can."""
    (x, y), out = p, []
    lo = (ws.min[0] + r, ws.min[1] + r)
    hi = (ws.max[0] - r, ws.max[1] - r)
    if not (lo[0] < x < hi[0] and lo[1] < y < hi[1]):
        out.append(
            f"starts at {[x, y]}, outside the workspace shrunk by the radius "
            f"(x in ({_fmt(lo[0])}, {_fmt(hi[0])}), y in ({_fmt(lo[1])}, {_fmt(hi[1])}))"
        )
    for k, o in enumerate(obs):
        if o is None:  # a malformed obstacle (its own error is reported)
            continue
        c = math.dist((x, y), o.center) - o.radius - r
        if c < 0:
            out.append(f"starts inside obstacle {k} (clearance {_fmt(c)})")
        elif c == 0:
            out.append(f"touches obstacle {k} (clearance 0)")
    return out


class _PointGrid:
    """Points by grid cell of side ``side``: ``near(q)`` yields every point that can be less
    than ``side`` from q (those of the 3 x 3 cells around q's), so that checking thousands of
    robots needs no N x N comparison. A point whose cell index overflows goes to a list that
    every query yields too; so does every point for a side below 1e-150, where a distance's
    square underflows and points far apart in cells compute as close (as the matrix did)."""

    def __init__(self, side: float) -> None:
        self.side = side * (1.0 + 1e-9)  # a pair just under ``side`` apart never rounds 2 cells apart
        self.tiny = not side >= 1e-150
        self.cells: dict[tuple[int, int], list[tuple[int, Vec]]] = {}
        self.odd: list[tuple[int, Vec]] = []

    def _cell(self, q: Vec) -> tuple[int, int] | None:
        if self.tiny:
            return None
        fx, fy = q[0] / self.side, q[1] / self.side
        return (math.floor(fx), math.floor(fy)) if math.isfinite(fx) and math.isfinite(fy) else None

    def add(self, q: Vec, i: int = -1) -> None:
        """Point q, with its index i (for the caller; -1: none)."""
        c = self._cell(q)
        (self.odd if c is None else self.cells.setdefault(c, [])).append((i, q))

    def near(self, q: Vec) -> Iterator[tuple[int, Vec]]:
        c = self._cell(q)
        if c is None:
            for members in self.cells.values():
                yield from members
        else:
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    yield from self.cells.get((c[0] + dx, c[1] + dy), ())
        yield from self.odd


def _close_pairs(pts: tuple[Vec, ...], limit: float) -> list[tuple[int, int, float]]:
    """Every pair i < j of points less than ``limit`` apart, with their distance, in (i, j)
    order (a non-finite point is near nothing)."""
    grid, out = _PointGrid(limit), []
    for j, (x, y) in enumerate(pts):
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        for i, (xi, yi) in grid.near((x, y)):
            ex, ey = xi - x, yi - y
            d = math.sqrt(ex * ex + ey * ey)
            if d < limit:
                out.append((i, j, d))
        grid.add((x, y), j)
    out.sort()
    return out


def _check_starts(
    r: float, xs: tuple[Vec, ...], ws: Workspace, obs: tuple[Obstacle | None, ...], errs: _Errors
) -> None:
    for i, x in enumerate(xs):
        for what in position_problems(r, x, ws, obs):
            errs.add(f"robots.initial[{i}]", what)
    for i, j, d in _close_pairs(xs, 2 * r):
        errs.add(
            f"robots.initial[{j}]",
            f"overlaps robot {i} (centres {_fmt(d)} apart, need >= 2 radius = {_fmt(2 * r)})",
        )


def _check_formation(r: float, ds: tuple[Vec, ...], errs: _Errors) -> None:
    for i, j, d in _close_pairs(ds, 2 * r):
        errs.warn(
            f"robots.formation[{j}]",
            f"offset is {_fmt(d)} from offset {i}; robots at their spots would overlap "
            f"(>= 2 radius = {_fmt(2 * r)} keeps them apart; the law has no robot-robot constraint)",
        )


def _check_target_path(
    traj: Trajectory,
    duration: float,
    ticks: int,
    r: float,
    offsets: tuple[Vec, ...],
    ws: Workspace,
    obs: tuple[Obstacle, ...],
    errs: _Errors,
    lags: tuple[float, ...] = (),
    lanes: tuple[float, ...] = (),
    shift=None,
) -> None:
    """Warn where a spot U(t) + d_i a robot is sent to is not collision-free for radius r
    (``lags``: a trail, d_i(t) = U(t + lags_i) - U(t); ``lanes``: beside the path,
    + w_i n(t + lags_i), core/formation.py).

    Not an error: the barrier keeps the robot clear whatever the target does, so such a
    run is safe; the swarm only lags while the spot is out of reach (and may settle after)."""
    n = max(2, min(ticks + 1, MAX_PATH_SAMPLES))
    try:
        path = np.asarray(sample_path(traj, duration, n), dtype=float)
    except (ValueError, OverflowError, ArithmeticError) as e:
        errs.add("target", f"path cannot be evaluated over the {_fmt(duration)} s run: {e}")
        return
    ts = np.linspace(0.0, duration, n)
    uniq = sorted(set(offsets))
    lo = np.array([ws.min[0] + r, ws.min[1] + r])
    hi = np.array([ws.max[0] - r, ws.max[1] - r])
    with np.errstate(all="ignore"):
        for d in uniq:
            what = "path" if d == (0.0, 0.0) else f"path + formation[{offsets.index(d)}]"
            q = path + np.asarray(d)
            if lags:
                i = offsets.index(d)
                if lanes:
                    from fincoop_net.core.lanes import lane_offset

                    a, w = lags[i], lanes[i]
                    q = path + np.array([lane_offset(traj.at, a, w, float(t), shift) for t in ts])
                else:
                    q = np.array([traj.at(float(t) + lags[i])[0] for t in ts], dtype=float)
            if not np.isfinite(q).all():
                errs.add("target", f"{what} leaves the range of finite numbers during the run")
                continue
            slack = np.minimum(q - lo, hi - q).min(axis=1)
            t_bad = int(np.argmin(slack))
            if slack[t_bad] <= 0:
                errs.warn(
                    "target",
                    f"{what} leaves the workspace shrunk by the radius (at t = {_fmt(ts[t_bad])} s it is at "
                    f"[{_fmt(q[t_bad, 0])}, {_fmt(q[t_bad, 1])}])",
                )
            for k, o in enumerate(obs):
                gap = np.hypot(q[:, 0] - o.center[0], q[:, 1] - o.center[1]) - o.radius
                i = int(np.argmin(gap))
                if gap[i] < 0:
                    errs.warn(
                        "target",
                        f"{what} goes through obstacle {k} (at t = {_fmt(ts[i])} s it is {_fmt(-gap[i])} m "
                        f"inside it); a robot of radius {_fmt(r)} stays clear and lags there",
                    )
                elif gap[i] <= r:
                    errs.warn(
                        "target",
                        f"{what} comes within {_fmt(gap[i])} m of obstacle {k} (at t = {_fmt(ts[i])} s); "
                        f"a robot of radius {_fmt(r)} needs more than {_fmt(r)} m: it stays clear and "
                        "lags there",
                    )


def _check_target_speed(traj: Trajectory, duration: float, ticks: int, vmax: float, errs: _Errors) -> None:
    """Warn when the target moves at least as fast as the robots may: every robot tracks
    U(t) + d_i, so it needs the target's speed, and where the target is as fast as the limit
    the swarm falls behind (a run that ends so never settles). Sampled at the ticks (at
    most MAX_PATH_SAMPLES)."""
    n = max(2, min(ticks + 1, MAX_PATH_SAMPLES))
    ts = np.linspace(0.0, duration, n)
    with np.errstate(all="ignore"):
        try:
            speed = np.array([math.hypot(*traj.at(float(t))[1]) for t in ts])
        except (ValueError, OverflowError, ArithmeticError):
            return  # _check_target_path reports a path that cannot be evaluated
    k = int(np.argmax(speed))
    if speed[k] >= vmax:
        errs.warn(
            "robots.max_speed",
            f"{_fmt(vmax)} m/s, but the target moves at up to {_fmt(speed[k])} m/s (at t = {_fmt(ts[k])} s): "
            "the robots fall behind wherever it is that fast, and a run that ends so never settles",
        )


def _check_sensing_range(rv: dict, radius: float, vmax: float | None, rate: float, world: dict, errs) -> None:
    """Warn when a robot could come inside another's buffer before either senses it: the
    range must exceed both buffers plus what two robots close in a tick -- or, with a command
    lead of L ticks, since the snapshot the rows come from (docs/model.md §8)."""
    if vmax is None or rv["sensing_range"] is None or rv["control_offset"] is None or errs.items:
        return  # no speed bound (nothing to compare the range with), or the keys are already wrong
    from fincoop_net.core.controller import DRIFT_TICKS, ROW_GAP_OF_R

    hold, lead = world["max_command_age_ticks"] or 0, world["command_lead_ticks"] or 0
    l = rv["control_offset"] if rv["kinematics"] == "unicycle" else 0.0
    buffer = radius + l + ROW_GAP_OF_R * radius
    if lead:  # the snapshot rows' drift (controller.snapshot_buffer)
        buffer += DRIFT_TICKS * math.hypot(vmax, l * (rv["max_turn_rate"] or 0.0)) / rate
    else:
        buffer += vmax * hold / rate
    need = 2.0 * buffer + 2.0 * vmax * (1 + hold + lead) / rate
    if rv["sensing_range"] <= need:
        errs.warn(
            "robots.sensing_range",
            f"{_fmt(rv['sensing_range'])} m is not more than two robots' buffers plus what they close in "
            f"a tick ({_fmt(need)} m): a robot may be inside another's buffer before it is sensed",
        )
