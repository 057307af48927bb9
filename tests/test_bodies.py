"""core/bodies.py: single-integrator and unicycle bodies, near-identity map (docs/model.md §9)."""

from __future__ import annotations

import math

import pytest
from helpers import examples
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fincoop_net.core import bodies
from fincoop_net.core.bodies import (
    arc_margin,
    control_point,
    control_point_velocity,
    heading_of,
    integrate_single,
    integrate_unicycle,
    limit,
    si_to_unicycle,
)

coord = st.floats(-10.0, 10.0)
angle = st.floats(-4 * math.pi, 4 * math.pi)
speed = st.floats(-3.0, 3.0)
lengths = st.floats(0.01, 0.5)
dts = st.floats(1e-3, 0.5)
limits = st.floats(0.05, 5.0)


def ang_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


def rk4_unicycle(c, theta, v, omega, dt, steps=1000):
    """Reference: classical RK4 on (x, y, theta)' = (v cos theta, v sin theta, omega)."""

    def f(s):
        return (v * math.cos(s[2]), v * math.sin(s[2]), omega)

    s = (c[0], c[1], theta)
    h = dt / steps
    for _ in range(steps):
        k1 = f(s)
        k2 = f(tuple(a + 0.5 * h * k for a, k in zip(s, k1, strict=True)))
        k3 = f(tuple(a + 0.5 * h * k for a, k in zip(s, k2, strict=True)))
        k4 = f(tuple(a + h * k for a, k in zip(s, k3, strict=True)))
        s = tuple(
            a + h / 6.0 * (q1 + 2 * q2 + 2 * q3 + q4)
            for a, q1, q2, q3, q4 in zip(s, k1, k2, k3, k4, strict=True)
        )
    return (s[0], s[1]), s[2]


def exact_point(c, theta, v, omega, dt, l):
    c1, th1 = integrate_unicycle(c, theta, v, omega, dt)
    return control_point(c1, th1, l)


def test_control_point():
    assert control_point((1.0, 2.0), 0.0, 0.1) == (1.1, 2.0)
    px, py = control_point((1.0, 2.0), math.pi / 2, 0.1)
    assert px == pytest.approx(1.0, abs=1e-15) and py == pytest.approx(2.1, abs=1e-15)


@settings(max_examples=examples(300), deadline=None)
@given(coord, coord, angle, lengths)
def test_si_to_unicycle_inverts_the_near_identity_map(ux, uy, theta, l):
    """(9.2) then (9.1) gives u back: p' = R(theta) diag(1, l) (v, omega) = u."""
    v, omega = si_to_unicycle((ux, uy), theta, l)
    px, py = control_point_velocity(v, omega, theta, l)
    assert px == pytest.approx(ux, abs=1e-12 * (1 + abs(ux) + abs(uy)))
    assert py == pytest.approx(uy, abs=1e-12 * (1 + abs(ux) + abs(uy)))
    # and the other way round: (9.1) then (9.2) gives (v, omega) back
    v2, w2 = si_to_unicycle(control_point_velocity(v, omega, theta, l), theta, l)
    assert v2 == pytest.approx(v, abs=1e-12 * (1 + abs(v) + l * abs(omega)))
    assert w2 == pytest.approx(omega, abs=1e-12 * (1 + abs(v) / l + abs(omega)))


@settings(max_examples=examples(200), deadline=None)
@given(coord, coord, angle, lengths)
def test_si_to_unicycle_matches_finite_differences_of_the_pose(ux, uy, theta, l):
    """Following (v, omega) for a tiny h moves the control point by h u (to O(h^2))."""
    v, omega = si_to_unicycle((ux, uy), theta, l)
    h = 1e-6
    p0 = control_point((0.3, -0.2), theta, l)
    p1 = exact_point((0.3, -0.2), theta, v, omega, h, l)
    scale = math.hypot(ux, uy)
    assert (p1[0] - p0[0]) / h == pytest.approx(ux, abs=1e-4 * (1 + scale) * (1 + abs(omega)))
    assert (p1[1] - p0[1]) / h == pytest.approx(uy, abs=1e-4 * (1 + scale) * (1 + abs(omega)))


def test_si_to_unicycle_forward_and_sideways():
    assert si_to_unicycle((1.0, 0.0), 0.0, 0.1) == (1.0, 0.0)
    v, omega = si_to_unicycle((0.0, 1.0), 0.0, 0.1)
    assert v == 0.0 and omega == pytest.approx(10.0)
    with pytest.raises(ValueError):
        si_to_unicycle((1.0, 0.0), 0.0, 0.0)


optional_limit = st.none() | limits


@settings(max_examples=examples(300), deadline=None)
@given(speed, st.floats(-20.0, 20.0), optional_limit, optional_limit)
def test_limit_keeps_direction_and_respects_both_limits(v, omega, vmax, wmax):
    lv, lw = limit(v, omega, vmax, wmax)
    if vmax is not None:
        assert abs(lv) <= vmax * (1 + 1e-15)
    if wmax is not None:
        assert abs(lw) <= wmax * (1 + 1e-15)
    # one common factor s in [0, 1]: same direction of (v, omega), hence of p'
    assert lv * omega - lw * v == pytest.approx(0.0, abs=1e-12 * (abs(v) + abs(omega)) ** 2)
    assert lv * v >= 0.0 and lw * omega >= 0.0
    assert abs(lv) <= abs(v) and abs(lw) <= abs(omega)
    # and the largest such factor: one of the limits is reached unless nothing was cut
    if (lv, lw) != (v, omega):
        hit_v = vmax is not None and abs(lv) == pytest.approx(vmax, rel=1e-12)
        hit_w = wmax is not None and abs(lw) == pytest.approx(wmax, rel=1e-12)
        assert hit_v or hit_w
    else:
        assert (vmax is None or abs(v) <= vmax) and (wmax is None or abs(omega) <= wmax)


def test_limit_examples():
    assert limit(2.0, 1.0, None, None) == (2.0, 1.0)
    assert limit(2.0, 1.0, 1.0, None) == (1.0, 0.5)
    assert limit(2.0, 1.0, None, 0.25) == (0.5, 0.25)
    assert limit(2.0, 1.0, 1.0, 0.25) == (0.5, 0.25)  # the tighter limit wins
    assert limit(-2.0, -4.0, 1.0, 1.0) == (-0.5, -1.0)
    assert limit(0.0, 0.0, 1.0, 1.0) == (0.0, 0.0)


@settings(max_examples=examples(60), deadline=None)
@given(coord, coord, angle, speed, st.floats(-6.0, 6.0), st.floats(1e-3, 1.0))
def test_integrate_unicycle_matches_rk4(cx, cy, theta, v, omega, dt):
    (x, y), th = integrate_unicycle((cx, cy), theta, v, omega, dt)
    (rx, ry), rth = rk4_unicycle((cx, cy), theta, v, omega, dt)
    assert abs(x - rx) <= 1e-9 and abs(y - ry) <= 1e-9
    assert ang_diff(th, rth) <= 1e-9
    assert -math.pi <= th <= math.pi


def test_integrate_unicycle_examples():
    # straight line
    (x, y), th = integrate_unicycle((1.0, 2.0), 0.0, 2.0, 0.0, 0.5)
    assert (x, y, th) == (2.0, 2.0, 0.0)
    # a quarter circle of radius R = v / omega = 1 from (0, 0) heading +x ends at (1, 1)
    (x, y), th = integrate_unicycle((0.0, 0.0), 0.0, 1.0, 1.0, math.pi / 2)
    assert x == pytest.approx(1.0, abs=1e-15) and y == pytest.approx(1.0, abs=1e-15)
    assert th == pytest.approx(math.pi / 2, abs=1e-15)
    # turning on the spot
    (x, y), th = integrate_unicycle((0.5, 0.5), 3.0, 0.0, 2.0, 0.1)
    assert (x, y) == (0.5, 0.5) and th == pytest.approx(3.2 - math.tau, abs=1e-15)


@pytest.mark.parametrize("omega", [0.0, 5e-324, 1e-300, 1e-15, 1e-12, 1e-9, 1e-6, 1.99e-3, 2.01e-3, 1e-2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_integrate_unicycle_small_omega_is_continuous(omega, sign):
    """No blow-up as omega -> 0, and the arc tends to the straight line: the deviation is
    v omega dt^2 / 2 to first order, also across the switch to the series at |omega dt / 2|
    = 1e-4 (omega = 2e-3 here)."""
    omega *= sign
    c, theta, v, dt = (0.3, -0.7), 0.4, 1.5, 0.1
    (x, y), th = integrate_unicycle(c, theta, v, omega, dt)
    assert all(math.isfinite(q) for q in (x, y, th))
    sx, sy = c[0] + v * dt * math.cos(theta), c[1] + v * dt * math.sin(theta)
    dev = math.hypot(x - sx, y - sy)
    assert dev <= 0.5 * abs(v * omega) * dt * dt * (1 + 1e-6) + 1e-15  # + rounding of ~0.5
    if abs(omega) >= 1e-6:
        assert dev == pytest.approx(0.5 * abs(v * omega) * dt * dt, rel=1e-3)
    (rx, ry), _ = rk4_unicycle(c, theta, v, omega, dt, steps=50)
    assert abs(x - rx) <= 1e-14 and abs(y - ry) <= 1e-14


def test_integrate_unicycle_is_smooth_across_the_series_switch():
    """At the switch |h| = 1e-4 the series and sin(h) / h agree to rounding, and the
    positions on either side differ only by the Lipschitz change d c / d omega ~ v dt^2 / 2."""
    for h in (1e-4 * (1 - 1e-12), 1e-4, 1e-4 * (1 + 1e-12)):
        assert bodies._sinc(h) == pytest.approx(math.sin(h) / h, rel=2e-16)
        assert bodies._sinc(-h) == bodies._sinc(h)
    dt, v = 0.1, 2.0
    w_lo, w_hi = 2e-3 * (1 - 1e-9), 2e-3 * (1 + 1e-9)
    lo = integrate_unicycle((0.0, 0.0), 1.0, v, w_lo, dt)[0]
    hi = integrate_unicycle((0.0, 0.0), 1.0, v, w_hi, dt)[0]
    assert math.dist(lo, hi) <= v * dt * dt / 2 * (w_hi - w_lo) * (1 + 1e-3) + 1e-15


def test_integrate_single():
    assert integrate_single((1.0, 2.0), (0.5, -1.0), 0.2) == (1.1, 1.8)


@settings(max_examples=examples(200), deadline=None)
@given(coord, coord, angle, lengths, dts, limits, limits)
def test_arc_margin_bounds_the_deviation_from_the_euler_step(ux, uy, theta, l, dt, vmax, wmax):
    """A desired u, mapped by (9.2) and limited, then followed exactly over dt: the control
    point ends within arc_margin of the Euler step along the applied velocity."""
    v, omega = limit(*si_to_unicycle((ux, uy), theta, l), vmax, wmax)
    ax, ay = control_point_velocity(v, omega, theta, l)  # the applied p'(0)
    c = (0.2, -0.1)
    p0 = control_point(c, theta, l)
    p1 = exact_point(c, theta, v, omega, dt, l)
    dev = math.hypot(p1[0] - (p0[0] + dt * ax), p1[1] - (p0[1] + dt * ay))
    bound = arc_margin(vmax, wmax, l, dt)
    assert dev <= bound + 1e-12
    # the brief form (|v| + l |omega|) |omega| dt^2 / 2 with the actual inputs bounds it too
    assert dev <= (abs(v) + l * abs(omega)) * abs(omega) * dt * dt / 2 + 1e-12


@settings(max_examples=examples(200), deadline=None)
@given(angle, lengths, st.floats(1e-3, 5.0), limits, limits, st.floats(0.0, 2 * math.pi))
def test_arc_margin_holds_for_large_turns(theta, l, dt, vmax, wmax, direction):
    """Also when omega dt is large (the 2 |u| dt cap of the bound applies)."""
    v, omega = vmax * math.cos(direction), wmax * math.sin(direction)
    ax, ay = control_point_velocity(v, omega, theta, l)
    p0 = control_point((0.0, 0.0), theta, l)
    p1 = exact_point((0.0, 0.0), theta, v, omega, dt, l)
    dev = math.hypot(p1[0] - (p0[0] + dt * ax), p1[1] - (p0[1] + dt * ay))
    assert dev <= arc_margin(vmax, wmax, l, dt) * (1 + 1e-12) + 1e-12


def measured_ratio(vmax: float, wmax: float, l: float, dt: float) -> float:
    """arc_margin over the deviation when both limits are reached (v = v_max, omega = omega_max)."""
    theta = 0.3
    ax, ay = control_point_velocity(vmax, wmax, theta, l)
    p0 = control_point((0.0, 0.0), theta, l)
    p1 = exact_point((0.0, 0.0), theta, vmax, wmax, dt, l)
    dev = math.hypot(p1[0] - (p0[0] + dt * ax), p1[1] - (p0[1] + dt * ay))
    return arc_margin(vmax, wmax, l, dt) / dev


@pytest.mark.parametrize(
    ("vmax", "wmax", "l", "dt"),
    [(0.2, 3.6, 0.05, 0.033), (0.5, 2.0, 0.1, 0.05), (1.0, 1.0, 0.2, 0.1), (0.3, 6.0, 0.03, 0.2)],
)
def test_arc_margin_is_tight(vmax, wmax, l, dt):
    """With both limits reached the bound is within a factor 2 of the true deviation (it is
    exact to first order in omega dt: 1 + (omega dt)^2 / 36 + ...)."""
    r = measured_ratio(vmax, wmax, l, dt)
    assert 1.0 <= r <= 2.0
    assert r <= 1.0 + (wmax * dt) ** 2 / 12


def test_arc_margin_without_limits_is_inf():
    assert arc_margin(None, 1.0, 0.1, 0.1) == math.inf
    assert arc_margin(1.0, None, 0.1, 0.1) == math.inf
    assert arc_margin(None, None, 0.1, 0.1) == math.inf
    assert arc_margin(0.2, 3.6, 0.05, 0.0) == 0.0
    assert arc_margin(0.2, 0.0, 0.05, 0.1) == 0.0  # no turning: the point moves straight


def test_heading_of():
    assert heading_of(1.0, 1.0, 2.0) == pytest.approx(math.pi / 4)
    assert heading_of(0.0, -1.0, 0.0) == pytest.approx(-math.pi / 2)
    assert heading_of(0.0, 0.0, 1.25) == 1.25
    assert heading_of(1e-10, -1e-10, -0.5) == -0.5
    assert heading_of(2e-9, 0.0, 3.0) == 0.0


@settings(max_examples=examples(100), deadline=None)
@given(coord, coord, angle)
def test_heading_of_is_the_direction_of_motion(vx, vy, prev):
    assume(math.hypot(vx, vy) >= 1e-6)
    h = heading_of(vx, vy, prev)
    s = math.hypot(vx, vy)
    assert math.cos(h) == pytest.approx(vx / s, abs=1e-12)
    assert math.sin(h) == pytest.approx(vy / s, abs=1e-12)


def _beside(heading: float, target) -> dict:
    """A GRITSbot-sized unicycle whose body starts 0.01 m from an obstacle: its control point
    (0.05 m ahead) is then inside r + l of it, outside the law's cell."""
    return {
        "name": "beside", "duration": 6.0, "rate": 20.0,
        "robots": {"radius": 0.055, "initial": [[0.265, 0.0]], "headings": [heading],
                   "kinematics": "unicycle", "max_speed": 0.15, "max_turn_rate": 0.9},
        "target": {"kind": "static", "point": list(target)},
        "workspace": {"min": [-1.6, -1.0], "max": [1.6, 1.0]},
        "obstacles": [{"center": [0.0, 0.0], "radius": 0.2}],
    }  # fmt: skip


@pytest.mark.parametrize("heading", [2.0, math.pi, 4.0])
def test_a_unicycle_starting_beside_an_obstacle_never_needs_the_plant_to_stop_it(heading):
    """Its control point starts inside r_eff of the obstacle, so the cell keeps the point from
    closing in but not the body l behind it, which swung into the obstacle as the robot
    turned at its limit (the plant's guard then stopped it every tick: pinned for good).
    The controller's body guard (Controller._body_guards, bodies.body_scale) keeps the body's
    own gap from closing: no command the plant refuses, and the robot gets away."""
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import Swarm, simulate

    scn = from_dict(_beside(heading, (-1.0, 0.0)), "beside.toml")
    swarm = Swarm(scn)
    res = simulate(scn, swarm=swarm)
    assert swarm.plant.guard.counts.refused == {}
    p = res.positions[:, 0]
    assert math.hypot(*(p[-1] - p[0])) > 0.3  # it moved on round the obstacle


def _summary_of(d: dict) -> dict:
    """summary.json's figures of simulating the scenario table ``d``."""
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(d, f"{d['name']}.toml")
    res = simulate(scn)
    return summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)


def test_a_control_point_that_starts_outside_its_cell_leaves_instead_of_circling():
    """Stress seed 20's robot 0: a GRITSbot whose body starts 0.08 m from an obstacle, its
    control point 0.02 m inside r_eff of it, the target beyond. With that row's slack floored
    the barrier pinned the point's motion along the normal and the element-wise finite-time
    term drove it round the obstacle at full speed: one whole orbit (never settled in 16 s).
    The relieved row (Controller.relief) pushes it out: settled near the bound, no contact."""
    d = {
        "name": "orbit", "duration": 16.0, "rate": 20.0,
        "robots": {"radius": 0.055, "initial": [[-1.265, -0.54]], "headings": [0.32],
                   "kinematics": "unicycle", "max_speed": 0.15, "max_turn_rate": 0.9},
        "target": {"kind": "static", "point": [0.34, 0.02]},
        "workspace": {"min": [-1.6, -1.0], "max": [1.6, 1.0]},
        "obstacles": [{"center": [-1.02, -0.525], "radius": 0.111}],
    }  # fmt: skip
    sm = _summary_of(d)
    assert sum(sm["contacts"].values()) == 0
    assert sm["settling_time_s"] is not None and sm["settle_ratio"] < 1.3


def test_a_control_point_pressed_against_an_obstacle_row_slides_off_it():
    """unicycle-ring5's robot 3 at 0.45 s: its control point 0.7 mm inside an obstacle's row
    (r = 0.1 m, l = 0.1 m), the target past the obstacle. The law skims the row: each tick
    steered in halves the slack (the fraction-to-boundary rule) down to the floor, where the
    robot stood (1.5 s in unicycle-ring5; here settled 4.82 s against a bound of 2.11). A
    point within PIN_OF_R r of a row gets it relieved as one that starts outside it
    (Controller.relief): settled at 2.71 s, no contact."""
    d = {
        "name": "pin", "duration": 6.0, "rate": 100.0,
        "robots": {"radius": 0.1, "initial": [[-0.44, -2.042]], "headings": [2.41], "control_offset": 0.1,
                   "kinematics": "unicycle", "max_speed": 0.5, "max_turn_rate": 3.0},
        "target": {"kind": "static", "point": [-1.5, -2.0]},
        "workspace": {"min": [-3.0, -3.0], "max": [3.0, 3.0]},
        "obstacles": [{"center": [-0.35, -1.55], "radius": 0.25}],
    }  # fmt: skip
    sm = _summary_of(d)
    assert sum(sm["contacts"].values()) == 0
    assert sm["settling_time_s"] is not None and sm["settle_ratio"] < 1.5


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.0, math.tau), st.floats(-0.15, 0.15), st.floats(-0.9, 0.9), st.floats(0.0, 0.01),
    st.floats(0.0, math.tau),
)  # fmt: skip
def test_body_scale_never_lets_a_guarded_gap_close(theta, v, omega, gap, side):
    """bodies.body_scale: the scaled command's exact arc closes no guarded gap by more than
    it allows, so a body beside an obstacle never reaches it."""
    rho, r = 0.2, 0.055
    c = ((rho + r + gap) * math.cos(side), (rho + r + gap) * math.sin(side))
    n = (math.cos(side), math.sin(side))
    allow = 0.5 * max(gap - 0.025 * r, 0.0)
    f = bodies.body_scale((c[0], c[1], theta), v, omega, 0.05, [(n[0], n[1], allow)])
    assert 0.0 <= f <= 1.0
    e, _ = integrate_unicycle(c, theta, f * v, f * omega, 0.05)
    assert (e[0] - c[0]) * n[0] + (e[1] - c[1]) * n[1] >= -allow - 1e-15
    assert math.hypot(*e) - rho - r >= gap - allow - 1e-12 >= -1e-12


def _turning_at_the_slot(monkeypatch, deadbeat: bool) -> tuple[float, int, float | None]:
    """One GRITSbot driving 0.4 m to a static target at 20 Hz: its turning sum |omega| dt (rad)
    and v's sign flips over the last 3 s (well after it arrives), and its settling time."""
    import numpy as np

    from fincoop_net.core import controller
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    monkeypatch.setattr(controller, "DEADBEAT", deadbeat)
    d = {
        "name": "slot", "duration": 8.0, "rate": 20.0,
        "robots": {"radius": 0.055, "initial": [[-0.2, 0.1]], "headings": [0.5],
                   "kinematics": "unicycle", "max_speed": 0.15, "max_turn_rate": 0.9},
        "target": {"kind": "static", "point": [0.2, 0.0]},
        "workspace": {"min": [-1.6, -1.0], "max": [1.6, 1.0]},
    }  # fmt: skip
    scn = from_dict(d, "slot.toml")
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    tail = res.velocities[-61:-1, 0]  # the commands of the last 3 s
    sv = np.sign(tail[:, 0])
    return float(np.abs(tail[:, 1]).sum() * scn.dt), int((sv[1:] * sv[:-1] < 0).sum()), sm["settling_time_s"]


def test_a_unicycle_on_its_slot_does_not_shake(monkeypatch):
    """At its slot the finite-time term xi2 ||g||^(2 kappa - 1) outgrows ||g|| / dt, so each
    tick stepped past the slot and back: the control point chattered about it and the unicycle
    map turned that into v and omega changing sign every tick (about 1 rad of turning a second
    here). Capped at 3/4 of a Newton step (neurodynamics.LawInput.deadbeat), the robot stands."""
    turn0, flips0, settled0 = _turning_at_the_slot(monkeypatch, False)
    turn, flips, settled = _turning_at_the_slot(monkeypatch, True)
    assert settled0 is not None and settled is not None and settled <= settled0 + 0.1
    assert turn0 > 0.5 and flips0 > 20  # the shake the cap removes
    assert turn < 0.01 and flips < flips0 / 5
