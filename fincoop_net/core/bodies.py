"""Robot bodies: single integrators and unicycles through the near-identity map
(docs/model.md §9 derives it and says why safety carries over).

A unicycle has pose (c, theta), inputs v (m/s) and omega (rad/s): c' = v (cos theta,
sin theta), theta' = omega. The law runs on the control point p = c + l (cos theta, sin theta):

    p' = R(theta) diag(1, l) (v, omega)                                          (9.1)
    v = cos theta u_x + sin theta u_y,    omega = (-sin theta u_x + cos theta u_y) / l.  (9.2)

The body disk (radius r around c) lies in the disk of radius r + l around p; over a tick the
exact arc of p departs from the Euler step by at most ``arc_margin``. Plain floats in and out:
for 2-vectors numpy's per-call overhead costs more than the arithmetic (docs/benchmarks.md).
"""

from __future__ import annotations

import math

Vec = tuple[float, float]

# Below this |h|, sin(h) / h is replaced by its series (the next term, h^4 / 120, is below
# 1e-18): removes the 0 / 0 at h = 0 without a jump at the switch.
_SINC_SERIES = 1e-4
# Below this speed a velocity has no meaningful direction (for heading_of).
_STILL = 1e-9


def _sinc(h: float) -> float:
    """sin(h) / h, 1 at h = 0."""
    if abs(h) < _SINC_SERIES:
        return 1.0 - h * h / 6.0
    return math.sin(h) / h


def control_point(c: Vec, theta: float, l: float) -> Vec:
    """p = c + l (cos theta, sin theta), the point the law steers (§9)."""
    return c[0] + l * math.cos(theta), c[1] + l * math.sin(theta)


def control_point_velocity(v: float, omega: float, theta: float, l: float) -> Vec:
    """p' = R(theta) diag(1, l) (v, omega), eq. (9.1): the velocity of the control point
    that the inputs (v, omega) produce at heading theta."""
    co, si = math.cos(theta), math.sin(theta)
    lw = l * omega
    return co * v - si * lw, si * v + co * lw


def si_to_unicycle(u: Vec, theta: float, l: float) -> tuple[float, float]:
    """(v, omega) with p' = u exactly, eq. (9.2): the inverse of (9.1), R(theta)^T u scaled
    by diag(1, 1 / l). Needs l > 0 (at l = 0 the axle point cannot move sideways)."""
    if not l > 0.0:
        raise ValueError(f"l must be > 0, got {l}")
    co, si = math.cos(theta), math.sin(theta)
    ux, uy = u
    return co * ux + si * uy, (co * uy - si * ux) / l


def limit(
    v: float, omega: float, max_speed: float | None, max_turn_rate: float | None
) -> tuple[float, float]:
    """(s v, s omega) with s = min(1, v_max / |v|, omega_max / |omega|) (None: no limit).

    One common factor, not a clip per input: p' is linear in (v, omega) by (9.1), so
    scaling both scales p' without turning it, and a step along p' that the
    fraction-to-boundary rule accepted stays inside the cell (§9)."""
    s = 1.0
    if max_speed is not None and abs(v) > max_speed:
        s = max_speed / abs(v)
    if max_turn_rate is not None and abs(omega) * s > max_turn_rate:
        s = max_turn_rate / abs(omega)
    if s == 1.0:
        return v, omega
    return v * s, omega * s


def integrate_unicycle(c: Vec, theta: float, v: float, omega: float, dt: float) -> tuple[Vec, float]:
    """The exact pose after dt of constant (v, omega): an arc of angle phi = omega dt.

        c(dt) = c + v dt sinc(phi / 2) (cos(theta + phi / 2), sin(theta + phi / 2))

    which is the chord form of (sin(theta + phi) - sin theta) / omega, ... with the
    difference of sines folded into a product, so it needs no division by omega and tends
    to the straight line c + v dt (cos theta, sin theta) as omega -> 0. The returned
    heading is wrapped to [-pi, pi] (an unbounded angle would lose precision)."""
    phi = omega * dt
    half = 0.5 * phi
    a = theta + half
    d = v * dt * _sinc(half)
    return (c[0] + d * math.cos(a), c[1] + d * math.sin(a)), math.remainder(theta + phi, math.tau)


def integrate_single(c: Vec, u: Vec, dt: float) -> Vec:
    """c + dt u: the exact step of a single-integrator body (constant u over the tick)."""
    return c[0] + dt * u[0], c[1] + dt * u[1]


def advance(pose: tuple[float, float, float], a: float, b: float, dt: float, unicycle: bool):
    """The pose after dt of the constant command (a, b): (v, omega) of a unicycle (the exact
    arc), (vx, vy) of a single integrator (its heading follows the velocity). The plant
    moves its bodies with this, and a robot that plans ahead (a command lead) predicts its
    own pose with it: the same floats."""
    c = (pose[0], pose[1])
    if unicycle:
        c, th = integrate_unicycle(c, pose[2], a, b, dt)
    else:
        c, th = integrate_single(c, (a, b), dt), heading_of(a, b, pose[2])
    return (c[0], c[1], th)


def arc_margin(max_speed: float | None, max_turn_rate: float | None, l: float, dt: float) -> float:
    """An upper bound of || p(dt) - (p(0) + dt u) || for a unicycle with |v| <= v_max,
    |omega| <= omega_max held constant over dt, u = p'(0) the applied control-point velocity.

    By (9.1), p'(t) = R(omega t) u: p' keeps its length |u| = sqrt(v^2 + l^2 omega^2) and
    turns at rate omega, so || p'(t) - u || = 2 |u| |sin(omega t / 2)| <= |u| |omega| t and

        || p(dt) - p(0) - dt u || <= integral_0^dt || p'(t) - u || dt
                                   <= sqrt(v_max^2 + l^2 omega_max^2) omega_max dt^2 / 2,

    (at most (v_max + l omega_max) omega_max dt^2 / 2), tight to first order in omega dt
    when both limits are reached. The deviation is also at most 2 |u| dt (the integrand is
    at most 2 |u|); the smaller bound is returned. Without a limit on either input there is
    no bound: inf."""
    if max_speed is None or max_turn_rate is None:
        return math.inf
    speed = math.hypot(max_speed, l * max_turn_rate)  # the largest |u| the limits allow
    return speed * dt * min(0.5 * max_turn_rate * dt, 2.0)


def heading_of(vx: float, vy: float, previous: float) -> float:
    """atan2 of the velocity; the previous heading when the body is (nearly) still, where
    the direction is noise (headings of single-integrator bodies, for display)."""
    if math.hypot(vx, vy) < _STILL:
        return previous
    return math.atan2(vy, vx)


# A body whose control point is outside its cell may close at most this share of its gap (to
# the floor below) per tick; robots close on each other from both sides, so half that each.
BODY_APPROACH_SHARE = 0.5
# Halvings of a command before it is dropped to (0, 0) (turning on the spot never moves c).
_BODY_HALVINGS = 30


Guard = tuple[float, float, float]  # n_x, n_y (unit, from what is beside to the body), allow (m)


Pose = tuple[float, float, float]


def body_scale(pose: Pose, v: float, omega: float, dt: float, guards: list[Guard]) -> float:
    """The largest f in {1, f_lin, f_lin / 2, ..., 0} with which the command (f v, f omega)
    keeps a unicycle's body centre c from closing on any guard by more than it may:

        (c(dt) - c) . n >= -allow       for every guard (n_x, n_y, allow), |n| = 1,

    n pointing from the obstacle, wall or other body to c, c(dt) the exact arc
    (integrate_unicycle). Since ||c(dt) - o|| >= (c(dt) - o) . n = ||c - o|| + (c(dt) - c) . n,
    a gap g that may shrink by at most allow < g stays positive. This covers what the law's
    cell cannot: a control point that is already inside r + l of an obstacle (a start
    beside it) leaves the body room to swing into it as the robot turns (docs/model.md §9).
    Turning on the spot (v = 0) never moves c, so f = 0 always passes."""
    if not guards:
        return 1.0
    c = (pose[0], pose[1])

    def worst(f: float) -> float:  # the largest excess of the closing over what is allowed
        e, _ = integrate_unicycle(c, pose[2], f * v, f * omega, dt)
        dx, dy = e[0] - c[0], e[1] - c[1]
        return max(-(dx * nx + dy * ny) - allow for nx, ny, allow in guards)

    if worst(1.0) <= 0.0:
        return 1.0
    e, _ = integrate_unicycle(c, pose[2], v, omega, dt)
    dx, dy = e[0] - c[0], e[1] - c[1]
    f = min(
        (allow / close for nx, ny, allow in guards if (close := -(dx * nx + dy * ny)) > allow),
        default=1.0,
    )
    for _ in range(_BODY_HALVINGS):
        if worst(f) <= 0.0:
            return f
        f *= 0.5
    return 0.0


def turn_towards(theta: float, u: Vec, max_turn_rate: float | None, dt: float) -> float:
    """The turn rate that brings the heading theta onto the line of u within a tick, forwards
    or backwards, whichever is the smaller turn (limited to max_turn_rate); 0 when u has no
    direction. A unicycle that turns on the spot keeps its body centre where it is."""
    if math.hypot(u[0], u[1]) < _STILL:
        return 0.0
    d = math.remainder(math.atan2(u[1], u[0]) - theta, math.tau)
    if abs(d) > 0.5 * math.pi:
        d = math.remainder(d + math.pi, math.tau)
    w = d / dt
    if max_turn_rate is not None:
        w = max(-max_turn_rate, min(max_turn_rate, w))
    return w


def along(u: Vec, guards: list[Guard]) -> Vec:
    """u without its components into the guards' normals (each n with u . n < 0, in turn): the
    way along what a body is beside, which its centre can drive without closing in."""
    ux, uy = u
    for nx, ny, _ in guards:
        dot = ux * nx + uy * ny
        if dot < 0.0:
            ux, uy = ux - dot * nx, uy - dot * ny
    return (ux, uy)
