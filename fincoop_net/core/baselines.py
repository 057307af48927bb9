"""The comparison laws of docs/benchmarks.md ("The laws compared": each law's x_dot and why
its gains are what they are): each takes what neurodynamics.step takes,
``law(inp: LawInput, params: LawParams) -> StepResult``, and ends with eq. (5)'s speed limit
and fraction-to-boundary rule, so every law is collision-free and they differ only in the
velocity they ask for. ``dgd``, ``rahili-ren`` and ``projected-goal`` are per-robot laws
(``LawParams.controller``); ``centralised`` is the whole-swarm reference fincoop_net.batch runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fincoop_net.core.barrier import barrier_c
from fincoop_net.core.geometry import World, halfplanes, sensed_rows
from fincoop_net.core.neurodynamics import (
    CellTerms,
    LawInput,
    StepResult,
    cell_terms,
    consensus_term,
    finish,
    newton_velocity,
)
from fincoop_net.core.params import LawParams

Vec = tuple[float, float]
Row = tuple[float, float, float]  # (a_x, a_y, b) of a half-plane a^T x <= b

PER_ROBOT = ("dgd", "rahili-ren", "projected-goal")
GOAL_MARGIN = 1e-6  # m: the projected goal stays this far inside the cell (floating point)


# ---------------------------------------------------------------------------------------------
# Projection onto the intersection of half-planes (exact, 2-D)


def project(y: Vec, rows: Sequence[Row], tol: float = 1e-12) -> Vec | None:
    """Euclidean projection of y onto P = {x : a^T x <= b for every row}; None when P is empty.

    Exact in 2-D: if y is outside P, the projection x* lies on the line of some row that y
    violates (KKT: y - x* = sum lam_j a_j over rows active at x*, so sum lam_j (a_j^T y - b_j)
    = ||y - x*||^2 > 0). On each such line the problem is 1-D: project y onto the line and
    clamp to the interval the other rows leave. The nearest of these candidates is x*.
    O(v m) for v violated rows out of m.
    """
    yx, yy = y
    violated = [(ax, ay, b) for ax, ay, b in rows if ax * yx + ay * yy - b > tol * (1.0 + abs(b))]
    if not violated:
        return y
    best: Vec | None = None
    best_d2 = math.inf
    for ax, ay, b in violated:
        na = math.hypot(ax, ay)
        if na == 0.0:
            return None  # 0^T x <= b < 0: empty
        lam = (ax * yx + ay * yy - b) / (na * na)
        x0x, x0y = yx - lam * ax, yy - lam * ay  # projection of y onto the line a^T x = b
        ux, uy = -ay / na, ax / na  # unit direction along the line
        lo, hi = -math.inf, math.inf
        for cx, cy, cb in rows:
            cu = cx * ux + cy * uy
            slack = cb - (cx * x0x + cy * x0y)
            if abs(cu) <= 1e-15 * (abs(cx) + abs(cy)):
                if slack < -tol * (1.0 + abs(cb)):  # parallel and violated along the whole line
                    lo, hi = math.inf, -math.inf
                    break
                continue
            bound = slack / cu
            if cu > 0.0:
                hi = min(hi, bound)
            else:
                lo = max(lo, bound)
        if lo > hi + tol * (1.0 + abs(lo) + abs(hi)):
            continue  # this line misses P
        s = (lo + hi) / 2.0 if lo > hi else min(max(0.0, lo), hi)
        px, py = x0x + s * ux, x0y + s * uy
        d2 = (px - yx) ** 2 + (py - yy) ** 2
        if d2 < best_d2:
            best, best_d2 = (px, py), d2
    return best


def cell_rows(p: Vec, world: World) -> list[Row]:
    """LF(p) as rows (a_x, a_y, b): obstacles (docs/model.md §2, b = a^T p + s_k) then walls."""
    px, py = p
    r = world.radius
    obstacles, walls = world.rows
    out = []
    for ox, oy, rho2 in obstacles:
        ax, ay = ox - px, oy - py
        s = 0.5 * ((math.sqrt(ax * ax + ay * ay) - r) ** 2 - rho2)
        out.append((ax, ay, ax * px + ay * py + s))
    out.extend(walls)
    return out


# ---------------------------------------------------------------------------------------------
# Per-robot laws


def _with_sensed(p: Vec, rows: list, sensed: Sequence[tuple[float, float, float]]) -> list:
    """The cell rows plus the buffered Voronoi rows of the robots sensed (docs/model.md §8):
    in the step rule only, so a comparison law keeps disk bodies apart the way eq. (5) does
    with ``robot_rows = "step"``; with nothing sensed, the very rows of before."""
    return list(rows) + sensed_rows(p, sensed) if sensed else rows


def _grad(p: Vec, d: Vec, U: Vec, cell: CellTerms, q: float, inv_c: float) -> Vec:
    return 2.0 * q * (p[0] - d[0] - U[0]) + cell.sx * inv_c, 2.0 * q * (p[1] - d[1] - U[1]) + cell.sy * inv_c


def dgd_step(inp: LawInput, params: LawParams) -> StepResult:
    """x_dot = -alpha grad L_i - beta sum_j (z_i - z_j), alpha = xi2 / (2q), beta = xi1."""
    p = inp.p
    c, _ = barrier_c(inp.t, params)
    cell = cell_terms(p, inp.v_prev, inp.world)
    gx, gy = _grad(p, inp.d, inp.U, cell, params.q, 1.0 / c)
    ex = ey = 0.0
    for (rx, ry), (zx, zy) in zip(inp.ref, inp.nbr_z, strict=True):
        ex += rx - zx
        ey += ry - zy
    alpha, beta = params.xi2 / (2.0 * params.q), params.xi1
    rows = _with_sensed(p, cell.rows, inp.sensed)
    xdx, xdy = -alpha * gx - beta * ex, -alpha * gy - beta * ey
    return finish(p, xdx, xdy, rows, inp.dt, params, (gx, gy), inp.horizon)


def rahili_ren_step(inp: LawInput, params: LawParams) -> StepResult:
    """x_dot = -H^-1 [ xi1 sum_j sign(z_i - z_j) + xi2 grad L_i + d/dt grad L_i ]."""
    q, p, dU = params.q, inp.p, inp.dU
    c, c_dot = barrier_c(inp.t, params)
    inv_c = 1.0 / c
    cell = cell_terms(p, inp.v_prev, inp.world)
    gx, gy = _grad(p, inp.d, inp.U, cell, q, inv_c)
    kc = c_dot * inv_c * inv_c
    gtx = -2.0 * q * dU[0] - kc * cell.sx - cell.rx * inv_c
    gty = -2.0 * q * dU[1] - kc * cell.sy - cell.ry * inv_c
    cx, cy = consensus_term(inp.ref, inp.nbr_z, params.xi1, inp.phi)
    xdx, xdy = newton_velocity(cell, q, inv_c, cx + params.xi2 * gx + gtx, cy + params.xi2 * gy + gty)
    return finish(p, xdx, xdy, _with_sensed(p, cell.rows, inp.sensed), inp.dt, params, (gx, gy), inp.horizon)


def projected_goal_step(inp: LawInput, params: LawParams) -> StepResult:
    """x_dot = -K (x - Pi_LF(p)(U + d_i)); ignores the neighbours (independent robots)."""
    p, d, U = inp.p, inp.d, inp.U
    c, _ = barrier_c(inp.t, params)
    cell = cell_terms(p, inp.v_prev, inp.world)
    rows = cell.rows
    grad = _grad(p, d, U, cell, params.q, 1.0 / c)
    goal = (U[0] + d[0], U[1] + d[1])
    # Project onto the cell shrunk by GOAL_MARGIN: pressed against an obstacle the gap would
    # otherwise shrink by (1 - K dt) every tick until the slack rounds to zero. The shrunk
    # cell still holds p (its slack is far larger); keep p if rounding ever says otherwise.
    shrunk = [(ax, ay, ax * p[0] + ay * p[1] + s - GOAL_MARGIN * math.hypot(ax, ay)) for ax, ay, s in rows]
    pi = project(goal, shrunk) or p
    K = params.K
    rows = _with_sensed(p, rows, inp.sensed)
    return finish(p, -K * (p[0] - pi[0]), -K * (p[1] - pi[1]), rows, inp.dt, params, grad, inp.horizon)


STEPS = {"dgd": dgd_step, "rahili-ren": rahili_ren_step, "projected-goal": projected_goal_step}


def baseline_step(controller: str, inp: LawInput, params: LawParams) -> StepResult:
    """One step of the per-robot law named ``controller``, taking what neurodynamics.step takes."""
    try:
        law = STEPS[controller]
    except KeyError:
        raise ValueError(
            f"controller {controller!r} is not a per-robot law (per-robot: fincoop, {', '.join(PER_ROBOT)}; "
            "'centralised' is a whole-swarm reference run by fincoop_net.batch.simulate_centralised)"
        ) from None
    return law(inp, params)


# ---------------------------------------------------------------------------------------------
# The centralised reference


def barrier_argmin(
    A: np.ndarray, b: np.ndarray, y: np.ndarray, weight: float, c: float, z0: np.ndarray, max_iter: int = 200
) -> np.ndarray:
    """argmin_z weight ||z - y||^2 - (1/c) sum_k log(b_k - a_k^T z) by damped Newton from a
    strictly feasible z0. c * cost is self-concordant, so its Newton decrement lam^2 =
    c g^T H^-1 g is the scale-free measure: backtracking (feasibility, then Armijo) while
    lam^2 >= 0.25, full steps inside the quadratic region; stop at lam^2 < 1e-24, or once
    lam^2 stops shrinking there (the rounding floor)."""
    z = np.array(z0, dtype=float)
    eye = np.eye(2)

    def cost(x: np.ndarray) -> float:
        s = b - A @ x
        if s.min() <= 0:
            return math.inf
        e = x - y
        return weight * float(e @ e) - float(np.log(s).sum()) / c

    f = cost(z)
    last = math.inf
    for _ in range(max_iter):
        s = b - A @ z
        As = A / s[:, None]
        g = 2.0 * weight * (z - y) + As.sum(axis=0) / c
        H = 2.0 * weight * eye + As.T @ As / c
        dz = -np.linalg.solve(H, g)
        lam2 = -c * float(g @ dz)
        if lam2 < 1e-24 or (lam2 < 0.25 and lam2 >= 0.5 * last):
            break
        last = lam2
        step = 1.0
        if lam2 < 0.25:  # quadratic region: the full step is feasible and converges
            trial = z + dz
            if (b - A @ trial).min() <= 0:  # cannot happen in exact arithmetic; be safe
                break
            ft = cost(trial)
        else:
            while True:
                trial = z + step * dz
                ft = cost(trial)
                if ft <= f - 0.25 * step * lam2 / c:
                    break
                step *= 0.5
                if step < 1e-12:
                    return z
        z, f = trial, ft
    return z


def stacked_cells(positions: np.ndarray, offsets: np.ndarray, world: World) -> tuple[np.ndarray, np.ndarray]:
    """Rows of { z : z + d_i in LF(p_i) for every i }: A_i z <= b_i - A_i d_i, stacked."""
    As, bs = [], []
    for p, d in zip(positions, offsets, strict=True):
        A, b = halfplanes(p, world)
        As.append(A)
        bs.append(b - A @ d)
    return np.vstack(As), np.concatenate(bs)


def common_start(A: np.ndarray, b: np.ndarray, guess: np.ndarray, margin: float = 1e-6) -> np.ndarray | None:
    """A strictly feasible point of {A z <= b}: the projection of ``guess`` onto the set
    shrunk by ``margin`` (in metres along each row's normal); None when that set is empty."""
    na = np.linalg.norm(A, axis=1)
    rows = [(float(a[0]), float(a[1]), float(bb - margin * n)) for a, bb, n in zip(A, b, na, strict=True)]
    z = project((float(guess[0]), float(guess[1])), rows)
    return None if z is None else np.array(z)


def centralised_goals(
    positions: np.ndarray,
    offsets: np.ndarray,
    world: World,
    U: Vec,
    t: float,
    params: LawParams,
    z_prev: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Goal of every robot for this tick (docs/benchmarks.md, "centralised"): z* + d_i when the cells have a
    common point (returns z* too), else each robot's own cell optimum (returns None for z*).
    U and t are those of the problem solved (the next tick's)."""
    c, _ = barrier_c(t, params)
    q = params.q
    n = len(positions)
    Uv = np.asarray(U, dtype=float)
    A, b = stacked_cells(positions, offsets, world)
    z0 = None
    if z_prev is not None and np.all(b - A @ z_prev > 0):
        z0 = np.asarray(z_prev, dtype=float)
    else:
        z0 = common_start(A, b, (positions - offsets).mean(axis=0))
    if z0 is not None:
        z = barrier_argmin(A, b, Uv, n * q, c, z0)
        return z[None, :] + offsets, z
    goals = np.empty_like(positions, dtype=float)
    for i, (p, d) in enumerate(zip(positions, offsets, strict=True)):
        Ai, bi = halfplanes(p, world)
        goals[i] = barrier_argmin(Ai, bi, Uv + d, q, c, np.asarray(p, dtype=float))
    return goals, None


def move_towards(
    positions: np.ndarray, goals: np.ndarray, world: World, dt: float, params: LawParams
) -> tuple[np.ndarray, np.ndarray]:
    """x+ = p + alpha (goal - p) per robot, with the speed limit and fraction-to-boundary rule
    of eq. (5) on the velocity (goal - p) / dt. Returns (new positions, applied velocities)."""
    new = np.empty_like(positions, dtype=float)
    vel = np.empty_like(positions, dtype=float)
    for i, (p, g) in enumerate(zip(positions, goals, strict=True)):
        A, b = halfplanes(p, world)
        rows = [(float(a[0]), float(a[1]), float(s)) for a, s in zip(A, b - A @ p, strict=True)]
        res = finish((float(p[0]), float(p[1])), *((g - p) / dt), rows, dt, params, (0.0, 0.0))
        new[i], vel[i] = res.x, res.v
    return new, vel
