"""One robot's step of the finite-time neurodynamic law, paper eq. (5) (docs/model.md §4).

    x_dot = -H^{-1} [ xi1 sum_j a_ij sign(z_i - z_j) + eta_i + d/dt grad L_i ]
    eta_i = xi2 tanh(g) * |g|^kappa / ||g||^(1 - kappa),   g = grad L_i   (0 where g = 0)
    x+ = x + alpha dt x_dot,  alpha = min(1, tau min_{k: a_k^T x_dot > 0} s_k / (dt a_k^T x_dot))

explicit Euler with a fraction-to-boundary rule: every step ends strictly inside the cell
LF(p), hence collision-free. Evaluated at x = p with the closed-form slacks of
geometry.slack_at_robot; the moving half-planes enter d/dt grad L_i through the previous
applied velocity (docs/model.md: why it lags one tick). The only implementation of the law
(simulator and robot process both call it: bit for bit), on plain floats; its per-tick
input is one ``LawInput``, as every comparison law of baselines.py: ``step(inp, params)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from fincoop_net.core.barrier import barrier_c
from fincoop_net.core.geometry import World, sensed_rows
from fincoop_net.core.params import LawParams

Vec = tuple[float, float]


class StepResult(NamedTuple):
    x: Vec  # position after the step, x(t_{k+1})
    v: Vec  # applied velocity alpha * x_dot (what the robot really moved with)
    alpha: float  # fraction-to-boundary scale in (0, 1]
    grad: Vec  # grad L_i at the start of the step


class LawInput(NamedTuple):
    """What robot i knows at tick k: the input of ``step`` and of every law in baselines.py.

    p, v_prev, d: own position x(t_k), last applied velocity, formation offset d_i.
    ref, nbr_z:   own reference z and neighbour z_j, one pair per neighbour heard (ref is
                  z_i itself for the paper's law, or z_i at the neighbour's tick for the
                  time-aligned law).
    U, dU:        target at t_k and the target velocity of the prediction term.
    t, dt:        t_k and the tick length.
    world:        the obstacles and walls of the cell LF(p), for the radius the robot plans with.
    phi:          consensus boundary-layer width (0 = the paper's sign).
    sensed:       (q_x, q_y, buffer) of each robot sensed nearby: one buffered Voronoi row
                  each (geometry.sensed_rows, docs/model.md §8).
    horizon:      ticks the velocity must stay inside the cell (``finish``).
    deadbeat:     cap the finite-time term at DEADBEAT_SHARE ||g|| / dt, a share of the step
                  to the zero of g Newton predicts (unicycles, docs/model.md §9 "At the slot").

    Agent.act builds one a tick, positionally (cheaper than by keyword).
    """

    p: Vec
    v_prev: Vec
    d: Vec
    ref: Sequence[Vec]
    nbr_z: Sequence[Vec]
    U: Vec
    dU: Vec
    t: float
    dt: float
    world: World
    phi: float = 0.0
    sensed: Sequence[tuple[float, float, float]] = ()
    horizon: float = 1.0
    deadbeat: bool = False


# The share of a full Newton step (to the zero of g) a tick's finite-time term may take when
# LawInput.deadbeat is set (docs/model.md §9, "At the slot"): with a full step the consensus
# term's own step on top still overshoots, so the point keeps chattering; three quarters of one
# contract (g by 1/4 a tick) while costing the approach at most a tick or two (half of one cost more).
DEADBEAT_SHARE = 0.75


def _sgn(e: float) -> float:
    return 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)


def consensus_term(ref: Sequence[Vec], nbr_z: Sequence[Vec], xi1: float, phi: float) -> Vec:
    """xi1 sum_j sign(e_ij) (phi = 0, the paper's) or xi1 sum_j sat(e_ij / phi) (boundary
    layer), e_ij = ref_j - z_j element-wise, summed in neighbour order."""
    ux = uy = 0.0
    for (rx, ry), (zx, zy) in zip(ref, nbr_z, strict=True):
        ex, ey = rx - zx, ry - zy
        if phi <= 0.0:
            ux += _sgn(ex)
            uy += _sgn(ey)
        else:
            ux += min(1.0, max(-1.0, ex / phi))
            uy += min(1.0, max(-1.0, ey / phi))
    return xi1 * ux, xi1 * uy


def finite_time_term(gx: float, gy: float, xi2: float, kappa: float, eta: str = "tanh") -> Vec:
    """eta_i of eq. (5): xi2 tanh(g) |g|^kappa / ||g||^(1-kappa), element-wise; 0 at g = 0.

    ``eta = "sign"`` uses sign(g) for tanh(g). Near g = 0, tanh(g) ~ g makes the printed
    term O(||g||^(2 kappa)), superlinear for kappa > 1/2, so convergence is only polynomial;
    with sign it is O(||g||^(2 kappa - 1)) and Theorem 1's finite-time bound holds."""
    ng = math.hypot(gx, gy)
    if ng == 0.0:
        return 0.0, 0.0
    f = xi2 / ng ** (1.0 - kappa)
    if eta == "sign":
        return f * _sgn(gx) * abs(gx) ** kappa, f * _sgn(gy) * abs(gy) ** kappa
    return f * math.tanh(gx) * abs(gx) ** kappa, f * math.tanh(gy) * abs(gy) ** kappa


Row = tuple[float, float, float]  # (a_x, a_y, s_k): a cell row and its slack at x = p


# Not frozen: it is built once or twice in every step, on the per-tick path, and a frozen
# dataclass's __init__ sets each field through object.__setattr__, several times slower than
# a plain one's. Nothing changes one after it is built.
@dataclass(slots=True)
class CellTerms:
    """LF(p)'s rows at x = p and the sums eq. (5) needs (docs/model.md §2-3):
    S = sum_k a_k / s_k, H_b = sum_k a_k a_k^T / s_k^2, and
    R = sum_obs [ p' / s_k + r a_k (a_k^T p') / (||a_k|| s_k^2) ] (moving half-planes, from
    a'_k = -p' and b'_k - a'_k^T p = r a_k^T p' / ||a_k||; walls are static)."""

    rows: list[Row]
    sx: float
    sy: float
    hxx: float
    hxy: float
    hyy: float
    rx: float
    ry: float


# A unicycle's control point may end a tick a rounding or an arc's margin past a row of
# the radius it plans with (its body is still clear: docs/model.md §9); the slack is then
# floored so the barrier pushes it back instead of dividing by zero or changing sign.
SLACK_FLOOR = 1e-12


def cell_terms(p: Vec, v_prev: Vec, world: World) -> CellTerms:
    """One pass over the cell rows at x = p: obstacles first, then walls."""
    r = world.radius
    px, py = p
    vx, vy = v_prev
    obstacles, walls = world.rows
    rows: list[Row] = []
    sx = sy = hxx = hxy = hyy = rx = ry = 0.0
    for ox, oy, rho2 in obstacles:
        ax, ay = ox - px, oy - py
        na = math.sqrt(ax * ax + ay * ay)
        s = max(0.5 * ((na - r) ** 2 - rho2), SLACK_FLOOR)
        w = 1.0 / s
        wx, wy = ax * w, ay * w
        sx += wx
        sy += wy
        hxx += wx * wx
        hxy += wx * wy
        hyy += wy * wy
        pr = r * (ax * vx + ay * vy) * w * w / na
        rx += vx * w + ax * pr
        ry += vy * w + ay * pr
        rows.append((ax, ay, s))
    for nx, ny, h in walls:
        s = max(h - (nx * px + ny * py), SLACK_FLOOR)
        wx, wy = nx / s, ny / s
        sx += wx
        sy += wy
        hxx += wx * wx
        hxy += wx * wy
        hyy += wy * wy
        rows.append((nx, ny, s))
    return CellTerms(rows, sx, sy, hxx, hxy, hyy, rx, ry)


def with_robot_rows(cell: CellTerms, rows: list[Row], barrier: bool, turn: float) -> CellTerms:
    """``cell`` plus the buffered Voronoi rows of the sensed robots (docs/model.md §8).

    The exact rows always join the fraction-to-boundary rule: that is the safety argument.
    With ``barrier`` they also enter L_i's log barrier (its gradient and Hessian), so a robot
    that meets another slides along the bisector instead of stopping at it; their motion
    terms are left out (a sensed robot's velocity is not known). ``turn`` (rad) turns each
    row's normal counter-clockwise in the barrier only: two robots meeting head on both lean
    to their right and pass, where the exact mirror image of each other would stall."""
    if not rows:
        return cell
    if not barrier:
        return CellTerms(cell.rows + rows, cell.sx, cell.sy, cell.hxx, cell.hxy, cell.hyy, cell.rx, cell.ry)
    sx, sy, hxx, hxy, hyy = cell.sx, cell.sy, cell.hxx, cell.hxy, cell.hyy
    ct, st = math.cos(turn), math.sin(turn)
    for ax, ay, s in rows:
        if s <= 0.0:
            continue  # already inside the buffer (a stale sensing): the step rule stops the approach
        bx, by = ct * ax - st * ay, st * ax + ct * ay
        w = 1.0 / s
        wx, wy = bx * w, by * w
        sx += wx
        sy += wy
        hxx += wx * wx
        hxy += wx * wy
        hyy += wy * wy
    return CellTerms(cell.rows + rows, sx, sy, hxx, hxy, hyy, cell.rx, cell.ry)


def newton_velocity(cell: CellTerms, q: float, inv_c: float, bx: float, by: float) -> Vec:
    """Solve H x_dot = -b in closed form, H = 2q I + H_b / c (symmetric positive definite)."""
    h00 = 2.0 * q + cell.hxx * inv_c
    h01 = cell.hxy * inv_c
    h11 = 2.0 * q + cell.hyy * inv_c
    det = h00 * h11 - h01 * h01
    # One row far stiffer than the rest (a slack near 0) cancels h00 h11 - h01^2 to nothing;
    # exactly, det >= 4q^2 + 2q tr(H_b) / c (the Gram term H_b's determinant is >= 0).
    det = max(det, 2.0 * q * (2.0 * q + (cell.hxx + cell.hyy) * inv_c))
    return -(h11 * bx - h01 * by) / det, -(h00 * by - h01 * bx) / det


# Head-on tie-break (docs/model.md, "Symmetric deadlock"): a robot moving exactly into a
# row -- |sin| of the angle between x_dot and a_k below HEAD_ON -- gets NUDGE of its speed
# sideways, counter-clockwise about a_k. Exact mirror symmetry (robot, obstacle and target
# on one line) is kept by floating point for ever, and the robot parks on the saddle in
# front of the obstacle; any asymmetry, even 1e-12 m, grows until it goes round. Elsewhere
# the nudge is never applied, and where it is, it moves the robot by ~1e-9 of a step.
HEAD_ON = 1e-12
NUDGE = 1e-9


def _alpha(xdx: float, xdy: float, rows: list[Row], dt: float, tau: float) -> tuple[float, Row | None]:
    """The fraction-to-boundary scale, and the first row x_dot runs exactly head-on into (one
    pass: the head-on test costs one more product on the rows the step moves towards)."""
    alpha, head_on = 1.0, None
    for row in rows:
        ax, ay, s = row
        ad = ax * xdx + ay * xdy
        if ad > 0.0:
            if head_on is None and abs(ax * xdy - ay * xdx) <= HEAD_ON * ad:
                head_on = row
            alpha = min(alpha, tau * s / (dt * ad))
    return alpha, head_on


def _nudge(xdx: float, xdy: float, row: Row) -> Vec:
    """NUDGE of the speed along a_k, turned counter-clockwise, added to x_dot."""
    ax, ay, _ = row
    f = NUDGE * (ax * xdx + ay * xdy) / (ax * ax + ay * ay)
    return xdx - f * ay, xdy + f * ax


def tie_break(xdx: float, xdy: float, rows: list[Row]) -> Vec:
    """x_dot with the head-on nudge of the first row it runs exactly into (else unchanged)."""
    _, hit = _alpha(xdx, xdy, rows, 1.0, 1.0)
    return (xdx, xdy) if hit is None else _nudge(xdx, xdy, hit)


# Stall remedy (docs/model.md §8, "Deadlock"; off unless ``stall_remedy = "right-hand"``).
# In the step rule alone a robot pressing against another one's buffer approaches that
# row geometrically and stops there; robots that are mirror images of each other (a swap,
# a formation turning through itself) stop for good. A stall is a robot row cutting the
# step below STALL_ALPHA of its length. Then the step slides: its part into that row is
# dropped and sin(right_hand) of the speed is added along the row, to the right of a_j,
# so that all robots go round each other the same way. The exact rows cut the slide as
# before (safety is the fraction-to-boundary rule's, unchanged). The slide is only taken
# away from static geometry (no obstacle or wall row cuts the step or the slide), so it
# never presses a robot into an obstacle, and only if it still moves (a row whose slack
# rounded to <= 0 would turn it backwards). Anywhere else the step is the plain one.
STALL_ALPHA = 0.05


def _stall_row(xdx: float, xdy: float, robot_rows: list[Row], dt: float, tau: float) -> Row | None:
    """The robot row that cuts the step most, if it cuts it below STALL_ALPHA (else None)."""
    worst, hit = STALL_ALPHA, None
    for row in robot_rows:
        ax, ay, s = row
        ad = ax * xdx + ay * xdy
        if ad > 0.0 and tau * s < worst * dt * ad:
            worst, hit = tau * s / (dt * ad), row
    return hit


def slide(xdx: float, xdy: float, row: Row, turn: float) -> Vec:
    """x_dot without its part into ``row``, plus sin(turn) of its speed along the row to the
    right of a_j (clockwise from a_j)."""
    ax, ay, _ = row
    na = math.hypot(ax, ay)
    ux, uy = ax / na, ay / na
    into = ux * xdx + uy * xdy
    bias = math.sin(turn) * math.hypot(xdx, xdy)
    return xdx - into * ux + bias * uy, xdy - into * uy - bias * ux


def project_on_rows(xdx: float, xdy: float, rows: list[Row], step: float, tau: float) -> Vec:
    """The velocity closest to x_dot whose step of length ``step`` (dt times the horizon)
    uses at most a fraction tau of every row's slack: a_j^T v <= tau s_j / step for each
    row (a 2-D quadratic program: x_dot itself, its projection on one row, or the corner of
    two). Stopping is always feasible when the slacks are >= 0."""
    # A row can bind only a velocity no faster than x_dot if |a| |x_dot| > its limit: the
    # others (robots farther than a step away) are left out of the program; the
    # fraction-to-boundary rule still cuts the result by every row.
    sp = math.hypot(xdx, xdy)
    cons = [(ax, ay, c) for ax, ay, s in rows if (c := tau * s / step) < sp * math.hypot(ax, ay)]

    def ok(vx: float, vy: float) -> bool:
        return all(ax * vx + ay * vy <= c + 1e-12 * (abs(c) + 1.0) for ax, ay, c in cons)

    if ok(xdx, xdy):
        return xdx, xdy
    best, cost = (0.0, 0.0), math.inf
    for ax, ay, c in cons:
        n2 = ax * ax + ay * ay
        f = (ax * xdx + ay * xdy - c) / n2
        if f > 0.0:
            vx, vy = xdx - f * ax, xdy - f * ay
            d = (vx - xdx) ** 2 + (vy - xdy) ** 2
            if d < cost and ok(vx, vy):
                best, cost = (vx, vy), d
    for i in range(len(cons)):
        a1, b1, c1 = cons[i]
        for j in range(i + 1, len(cons)):
            a2, b2, c2 = cons[j]
            det = a1 * b2 - a2 * b1
            if abs(det) < 1e-12 * (a1 * a1 + b1 * b1 + a2 * a2 + b2 * b2):
                continue
            vx, vy = (c1 * b2 - c2 * b1) / det, (a1 * c2 - a2 * c1) / det
            d = (vx - xdx) ** 2 + (vy - xdy) ** 2
            if d < cost and ok(vx, vy):
                best, cost = (vx, vy), d
    return best


def slide_past(xdx: float, xdy: float, robot_rows: list[Row], step: float, tau: float, turn: float) -> Vec:
    """``stall_remedy = "slide"``: a step that runs into sensed robots' rows slides along
    them (``project_on_rows``) instead of stopping; when that leaves less than half its
    speed (a robot nearly head on), sin(turn) of the speed is added to the right of the
    row that cuts it most, so robots meeting head on pass each other on their right."""
    sx, sy = project_on_rows(xdx, xdy, robot_rows, step, tau)
    if (sx, sy) == (xdx, xdy):
        return sx, sy
    sp = math.hypot(xdx, xdy)
    if math.hypot(sx, sy) < 0.5 * sp and turn != 0.0:
        worst = max(robot_rows, key=lambda r: (r[0] * xdx + r[1] * xdy) / max(r[2], 1e-300))
        na = math.hypot(worst[0], worst[1])
        ux, uy = worst[0] / na, worst[1] / na
        b = math.sin(turn) * sp
        sx, sy = project_on_rows(sx + b * uy, sy - b * ux, robot_rows, step, tau)
    return sx, sy


def finish(
    p: Vec,
    xdx: float,
    xdy: float,
    rows: list[Row],
    dt: float,
    params: LawParams,
    grad: Vec,
    horizon: float = 1.0,
    n_robot_rows: int = 0,
) -> StepResult:
    """Speed limit, head-on tie-break, then the fraction-to-boundary rule: stop a factor tau
    short of every row the step moves towards, so the step ends strictly inside LF(p).
    ``horizon`` > 1 keeps the cell for that many ticks of the same velocity: a plant that
    holds a late command for a tick more must still not leave the cell. The last
    ``n_robot_rows`` rows are sensed robots': a stall against one of them turns the step
    into a slide (``stall_remedy = "right-hand"``)."""
    if params.max_speed is not None:
        sp = math.hypot(xdx, xdy)
        if sp > params.max_speed:
            xdx, xdy = xdx * params.max_speed / sp, xdy * params.max_speed / sp
    alpha, hit = _alpha(xdx, xdy, rows, dt * horizon, params.tau)
    if hit is not None:  # rare: exactly head-on into a row; nudge, then alpha again
        xdx, xdy = _nudge(xdx, xdy, hit)
        alpha, _ = _alpha(xdx, xdy, rows, dt * horizon, params.tau)
    if n_robot_rows and alpha < 1.0 and params.stall_remedy == "slide":
        robot_rows = rows[-n_robot_rows:]
        if _alpha(xdx, xdy, robot_rows, dt * horizon, params.tau)[0] < 1.0:
            xdx, xdy = slide_past(xdx, xdy, robot_rows, dt * horizon, params.tau, params.right_hand)
            if params.max_speed is not None:  # the right-hand turn adds speed: the limit again
                sp = math.hypot(xdx, xdy)
                if sp > params.max_speed:
                    xdx, xdy = xdx * params.max_speed / sp, xdy * params.max_speed / sp
            alpha, _ = _alpha(xdx, xdy, rows, dt * horizon, params.tau)
    if n_robot_rows and alpha < STALL_ALPHA and params.stall_remedy == "right-hand":
        stall = _stall_row(xdx, xdy, rows[-n_robot_rows:], dt * horizon, params.tau)
        if stall is not None:
            sx, sy = slide(xdx, xdy, stall, params.right_hand)
            a2, _ = _alpha(sx, sy, rows, dt * horizon, params.tau)
            # a2 <= 0: the slide runs along a row whose slack rounded to <= 0 (it would step back)
            static = rows[:-n_robot_rows]
            if (
                a2 > 0.0
                and _alpha(xdx, xdy, static, dt * horizon, params.tau)[0] == 1.0
                and _alpha(sx, sy, static, dt * horizon, params.tau)[0] == 1.0
            ):
                xdx, xdy, alpha = sx, sy, a2
    vx, vy = alpha * xdx, alpha * xdy
    return StepResult((p[0] + dt * vx, p[1] + dt * vy), (vx, vy), alpha, grad)


def step(inp: LawInput, params: LawParams) -> StepResult:
    """Advance robot i by one tick of eq. (5) from what it knows (``LawInput``)."""
    q = params.q
    p, d, U, dU = inp.p, inp.d, inp.U, inp.dU
    c, c_dot = barrier_c(inp.t, params)
    cell = cell_terms(p, inp.v_prev, inp.world)
    rows: list[Row] = []
    if inp.sensed:
        rows = sensed_rows(p, inp.sensed)
        cell = with_robot_rows(cell, rows, params.robot_rows == "barrier", params.right_hand)
    inv_c = 1.0 / c
    gx = 2.0 * q * (p[0] - d[0] - U[0]) + cell.sx * inv_c
    gy = 2.0 * q * (p[1] - d[1] - U[1]) + cell.sy * inv_c
    # d/dt grad L at fixed x = p: target motion, growth of c, moving half-planes.
    kc = c_dot * inv_c * inv_c
    gtx = -2.0 * q * dU[0] - kc * cell.sx - cell.rx * inv_c
    gty = -2.0 * q * dU[1] - kc * cell.sy - cell.ry * inv_c

    cx, cy = consensus_term(inp.ref, inp.nbr_z, params.xi1, inp.phi)
    ex, ey = finite_time_term(gx, gy, params.xi2, params.kappa, params.eta)
    if inp.deadbeat:
        # xi2 ||g||^(2 kappa - 1) outgrows ||g|| / dt near g = 0: uncapped, a tick steps past
        # the zero and back, a limit cycle that the unicycle map turns into +-v and
        # +-omega = lateral / l. Capped at DEADBEAT_SHARE of a Newton step, g contracts
        # inside the ball ||g|| < (xi2 dt / share)^(1 / (2 - 2 kappa)) with room for the consensus
        # term's own step; outside it the cap never binds (the paper's term and Theorem 1).
        ne = math.hypot(ex, ey)
        cap = DEADBEAT_SHARE * math.hypot(gx, gy) / inp.dt
        if ne > cap:
            ex, ey = ex * (cap / ne), ey * (cap / ne)
    xdx, xdy = newton_velocity(cell, q, inv_c, cx + ex + gtx, cy + ey + gty)
    return finish(p, xdx, xdy, cell.rows, inp.dt, params, (gx, gy), inp.horizon, len(rows))
