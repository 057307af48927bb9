"""The math of docs/model.md §2-4 against its own identities and finite differences (no network)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from fincoop_net.core import barrier, graphs, metrics
from fincoop_net.core import trajectories as tr
from fincoop_net.core.geometry import World, clearance, halfplanes, halfplanes_paper, slack_at_robot
from fincoop_net.core.neurodynamics import (
    HEAD_ON,
    NUDGE,
    LawInput,
    consensus_term,
    finite_time_term,
    step,
    tie_break,
)
from fincoop_net.core.params import LawParams

BOX = [((1.0, 0.0), 3.0), ((-1.0, 0.0), 3.0), ((0.0, 1.0), 3.0), ((0.0, -1.0), 3.0)]


def random_world(rng: np.random.Generator, m: int, r: float = 0.1) -> World:
    """m disjoint obstacles in [-2.5, 2.5]^2 (rejection sampling)."""
    obs: list[tuple[tuple[float, float], float]] = []
    while len(obs) < m:
        c = tuple(rng.uniform(-2.5, 2.5, 2))
        rho = float(rng.uniform(0.05, 0.4))
        if all(math.dist(c, o) > rho + ro + 0.05 for o, ro in obs):
            obs.append((c, rho))
    return World.build(r, obs, BOX)


def free_point(rng: np.random.Generator, world: World) -> np.ndarray:
    while True:
        p = rng.uniform(-2.8, 2.8, 2)
        if np.all(slack_at_robot(p, world) > 1e-3):
            return p


seeds = st.integers(0, 2**32 - 1)


@settings(max_examples=examples(60), deadline=None)
@given(seeds, st.integers(1, 8))
def test_cell_rows_match_the_paper_theta_form(seed, m):
    rng = np.random.default_rng(seed)
    world = random_world(rng, m)
    p = free_point(rng, world)
    A, b = halfplanes(p, world)
    Ap, bp = halfplanes_paper(p, world)
    np.testing.assert_allclose(A[:m], Ap, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b[:m], bp, rtol=1e-9, atol=1e-9)


@settings(max_examples=examples(60), deadline=None)
@given(seeds, st.integers(1, 8))
def test_slack_identity_at_the_robot(seed, m):
    """b_k - a_k^T p = ((||o_k - p|| - r)^2 - rho_k^2) / 2, > 0 exactly when clear (docs/model.md §2)."""
    rng = np.random.default_rng(seed)
    world = random_world(rng, m)
    p = rng.uniform(-2.8, 2.8, 2)
    A, b = halfplanes(p, world)
    s_direct = (b - A @ p)[:m]
    np.testing.assert_allclose(s_direct, slack_at_robot(p, world)[:m], rtol=1e-9, atol=1e-9)
    touching = np.linalg.norm(world.obs_c - p, axis=1) - world.obs_r - world.radius
    assert np.all((s_direct > 0) == (touching > 0))


@settings(max_examples=examples(30), deadline=None)
@given(seeds, st.integers(1, 10))
def test_every_point_of_the_cell_is_collision_free(seed, m):
    rng = np.random.default_rng(seed)
    world = random_world(rng, m)
    p = free_point(rng, world)
    A, b = halfplanes(p, world)
    # Points around p (an interior point), many of them in the cell, some on its boundary.
    pts = np.vstack([p + rng.normal(scale=0.6, size=(3000, 2)), rng.uniform(-3, 3, (1000, 2))])
    inside = np.all(pts @ A.T <= b, axis=1)
    assert inside.sum() > 0
    for x in pts[inside]:
        assert clearance(x, world) >= -1e-9
        assert np.all(np.abs(x) <= 3 - world.radius + 1e-9)


def fd_setup(seed, m=4):
    rng = np.random.default_rng(seed)
    world = random_world(rng, m)
    p = free_point(rng, world)
    A, b = halfplanes(p, world)
    # A point strictly inside the cell, near p.
    x = p + rng.normal(scale=1e-3, size=2)
    while np.any(b - A @ x <= 0):
        x = p + (x - p) / 2
    d = rng.normal(scale=0.2, size=2)
    U = rng.uniform(-2, 2, 2)
    return rng, world, p, A, b, x, d, U


@settings(max_examples=examples(40), deadline=None)
@given(seeds, st.floats(1.0, 1e3))
def test_gradient_and_hessian_against_finite_differences(seed, c):
    _, world, p, A, b, x, d, U = fd_setup(seed)
    q = 1.3
    h = 1e-6
    g = barrier.gradient(x, A, b, d, U, c, q)
    H = barrier.hessian(x, A, b, c, q)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        fd_g = (barrier.cost(x + e, A, b, d, U, c, q) - barrier.cost(x - e, A, b, d, U, c, q)) / (2 * h)
        assert fd_g == pytest.approx(g[i], rel=1e-5, abs=1e-6)
        fd_H = (barrier.gradient(x + e, A, b, d, U, c, q) - barrier.gradient(x - e, A, b, d, U, c, q)) / (
            2 * h
        )
        np.testing.assert_allclose(fd_H, H[:, i], rtol=1e-5, atol=1e-5)


@settings(max_examples=examples(40), deadline=None)
@given(seeds)
def test_time_derivative_against_finite_differences(seed):
    """d/dt grad L at fixed x, with the target moving, c(t) growing and the cell moving
    with the robot (p(t) = p0 + t v)."""
    rng, world, p0, _, _, x, d, _ = fd_setup(seed)
    params = LawParams(c0=5.0, c_growth=0.7, c_max=1e6)
    traj = tr.Circle((0.3, -0.2), 1.1, 0.9, 0.4)
    v = rng.normal(scale=0.3, size=2)
    q = params.q

    def grad_at(t):
        p = p0 + t * v
        A, b = halfplanes(p, world)
        c, _ = barrier.barrier_c(t, params)
        return barrier.gradient(x, A, b, d, np.array(traj.at(t)[0]), c, q)

    t0, h = 0.8, 1e-6
    fd = (grad_at(t0 + h) - grad_at(t0 - h)) / (2 * h)
    p = p0 + t0 * v
    A, b = halfplanes(p, world)
    adot, bdot = barrier.halfplane_rates(p, v, world)
    c, c_dot = barrier.barrier_c(t0, params)
    U_dot = np.array(traj.at(t0)[1])
    got = barrier.gradient_rate(x, A, b, adot, bdot, U_dot, c, c_dot, q)
    np.testing.assert_allclose(got, fd, rtol=1e-4, atol=1e-5)


@settings(max_examples=examples(60), deadline=None)
@given(seeds, st.integers(0, 6), st.sampled_from([0.0, 0.05]))
def test_fused_step_equals_the_reference_formulas(seed, m, phi):
    """The per-tick step (plain floats, one pass) computes eq. (5) from barrier.py's forms."""
    rng = np.random.default_rng(seed)
    world = random_world(rng, m)
    p = free_point(rng, world)
    v_prev = rng.normal(scale=0.5, size=2)
    d = rng.normal(scale=0.2, size=2)
    U, dU = rng.uniform(-2, 2, 2), rng.normal(size=2)
    nbr = [tuple(p - d + rng.normal(scale=0.3, size=2)) for _ in range(3)]
    ref = [tuple(p - d)] * 3
    params = LawParams(c0=3.0, c_growth=0.5, c_max=1e4, max_speed=None, eta="tanh")  # eq. (5) as printed
    t, dt = 1.7, 1e-9  # tiny dt: the fraction-to-boundary rule does not bind

    res = step(
        LawInput(tuple(p), tuple(v_prev), tuple(d), ref, nbr, tuple(U), tuple(dU), t, dt, world, phi), params
    )

    A, b = halfplanes(p, world)
    c, c_dot = barrier.barrier_c(t, params)
    g = barrier.gradient(p, A, b, d, U, c, params.q)
    H = barrier.hessian(p, A, b, c, params.q)
    adot, bdot = barrier.halfplane_rates(p, v_prev, world)
    g_t = barrier.gradient_rate(p, A, b, adot, bdot, dU, c, c_dot, params.q)
    e = np.array(ref) - np.array(nbr)
    u = np.sign(e) if phi == 0 else np.clip(e / phi, -1, 1)
    ng = np.linalg.norm(g)
    eta = params.xi2 * np.tanh(g) * np.abs(g) ** params.kappa / ng ** (1 - params.kappa)
    xdot = -np.linalg.solve(H, params.xi1 * u.sum(axis=0) + eta + g_t)
    np.testing.assert_allclose(res.grad, g, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.v, xdot, rtol=1e-8, atol=1e-9)
    assert res.alpha == 1.0


def test_finite_time_term_is_zero_at_zero_and_odd():
    assert finite_time_term(0.0, 0.0, 3.0, 0.8) == (0.0, 0.0)
    a = finite_time_term(0.3, -1.2, 3.0, 0.8)
    b = finite_time_term(-0.3, 1.2, 3.0, 0.8)
    assert a == pytest.approx((-b[0], -b[1]))
    assert a[0] > 0 > a[1]


@settings(max_examples=examples(50), deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=2, max_size=8),
    st.sampled_from([0.0, 0.3]),
)
def test_consensus_terms_cancel_over_an_undirected_graph(zs, phi):
    """sum_i sum_j a_ij sign(z_i - z_j) = 0: the step Theorem 1's proof relies on."""
    g = graphs.ring(len(zs))
    total = np.zeros(2)
    for i, nbrs in enumerate(g):
        total += consensus_term([zs[i]] * len(nbrs), [zs[j] for j in nbrs], 2.0, phi)
    np.testing.assert_allclose(total, 0.0, atol=1e-9)


def test_step_moves_towards_the_target_and_respects_the_speed_limit():
    world = World.build(0.1, [], BOX)
    params = LawParams(max_speed=0.5)
    res = step(
        LawInput((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), [], [], (2.0, 1.0), (0.0, 0.0), 100.0, 0.01, world),
        params,
    )
    assert math.hypot(*res.v) == pytest.approx(0.5)
    assert res.v[0] > 0 and res.v[1] > 0


def test_fraction_to_boundary_stops_short_of_the_obstacle():
    """A huge step straight at an obstacle ends inside the cell, at a fraction tau of the slack."""
    world = World.build(0.1, [((1.0, 0.0), 0.3)], BOX)
    params = LawParams(c0=1e4, c_max=1e4, tau=0.9)
    p = (0.45, 0.0)
    res = step(
        LawInput(p, (0.0, 0.0), (0.0, 0.0), [], [], (3.0, 0.0), (50.0, 0.0), 100.0, 1.0, world), params
    )
    assert res.alpha < 1.0
    s0 = slack_at_robot(np.array(p), world)[0]
    A, b = halfplanes(np.array(p), world)
    s_new = b[0] - A[0] @ np.array(res.x)
    assert s_new == pytest.approx((1 - 0.9) * s0, rel=1e-6)
    assert clearance(np.array(res.x), world) > 0


@pytest.mark.parametrize(
    "traj",
    [
        tr.Static((0.5, -1.0)),
        tr.Line((0.0, 1.0), (0.3, -0.2)),
        tr.Circle((0.1, 0.2), 1.5, 0.4, 0.3),
        tr.Lemniscate((0.0, 0.0), 2.0, 0.3, 1.0),
        tr.Waypoints(((0.0, 0.0), (1.0, 0.0), (1.0, 2.0)), (1.0, 3.0, 4.0)),
    ],
)
def test_trajectory_velocities_are_exact(traj):
    h = 1e-6
    for t in np.linspace(0.05, 6.0, 37):
        if isinstance(traj, tr.Waypoints) and any(abs(t - tk) < 1e-3 for tk in traj.times):
            continue
        fd = (np.array(traj.at(t + h)[0]) - np.array(traj.at(t - h)[0])) / (2 * h)
        np.testing.assert_allclose(traj.at(t)[1], fd, rtol=1e-5, atol=1e-6)


def test_graphs_and_connectivity():
    assert graphs.ring(5) == ((1, 4), (0, 2), (1, 3), (2, 4), (0, 3))
    assert graphs.path(3) == ((1,), (0, 2), (1,))
    assert graphs.complete(3) == ((1, 2), (0, 2), (0, 1))
    assert graphs.is_connected(graphs.ring(7))
    assert not graphs.is_connected(graphs.from_edges(4, [(0, 1), (2, 3)]))
    with pytest.raises(ValueError, match="outside"):
        graphs.from_edges(3, [(0, 5)])


def test_settling_index():
    e_t = np.array([1.0, 0.005, 0.02, 0.005, 0.004])
    e_c = np.array([1.0, 0.01, 0.01, 0.01, 0.01])
    assert metrics.settling_index(e_t, e_c) == 3
    assert metrics.settling_index(e_t[:3], e_c[:3]) is None
    assert metrics.settling_index(np.zeros(3), np.zeros(3)) == 0


def test_barrier_schedule_grows_then_caps():
    p = LawParams(c0=10.0, c_growth=1.0, c_max=1e3)
    c0, d0 = barrier.barrier_c(0.0, p)
    assert (c0, d0) == (10.0, 10.0)
    c1, d1 = barrier.barrier_c(100.0, p)
    assert (c1, d1) == (1e3, 0.0)
    assert barrier.barrier_c(1e6, p) == (1e3, 0.0)  # hours of running: no overflow


def test_sign_eta_is_stronger_than_tanh_near_the_optimum():
    """Near g = 0 the printed term is O(||g||^(2 kappa)); the sign form O(||g||^(2 kappa - 1))."""
    for scale in (1e-2, 1e-4):
        g = (0.6 * scale, -0.8 * scale)
        t = finite_time_term(*g, 3.0, 0.8, "tanh")
        s = finite_time_term(*g, 3.0, 0.8, "sign")
        for tc, sc, gc in zip(t, s, g, strict=True):  # tanh(g) ~ g: a factor |g_c| weaker
            assert tc == pytest.approx(sc * abs(gc), rel=1e-3)
    assert finite_time_term(0.0, 0.0, 3.0, 0.8, "sign") == (0.0, 0.0)


def test_agent_resume_continues_like_the_original():
    """A rejoining robot given its last state steps exactly as the robot that never stopped."""
    from fincoop_net.core.agent import Agent, tick_of
    from fincoop_net.scenario import load

    scn = load("paper-ring5")
    a = Agent.from_scenario(scn, 0)
    for k in range(50):
        a.act(tick_of(scn, k), {})
    b = Agent.from_scenario(scn, 0)
    b.resume(a.x, a.k, a.v)
    for k in range(50, 60):
        ra, rb = a.act(tick_of(scn, k), {}), b.act(tick_of(scn, k), {})
        assert ra.x == rb.x
    assert b.own_z_at(55) == a.own_z_at(55)


def test_tie_break_nudges_only_exactly_head_on_motion_counter_clockwise():
    rows = [(0.0, 2.0, 0.5), (1.0, 0.0, 1.0)]  # an obstacle straight ahead (+y), a wall at +x
    vx, vy = tie_break(0.0, 3.0, rows)  # exactly into row 0: nudged towards -x (ccw about +y)
    assert vy == 3.0 and vx < 0.0 and math.isclose(-vx, NUDGE * 3.0, rel_tol=1e-12)
    assert tie_break(1e-6, 3.0, rows) == (1e-6, 3.0)  # already sideways: untouched
    assert tie_break(0.0, -3.0, rows) == (0.0, -3.0)  # moving away: untouched
    assert tie_break(0.0, 0.0, rows) == (0.0, 0.0)  # at rest: untouched
    assert HEAD_ON < NUDGE  # one nudge leaves the head-on cone: no nudge on the next step


def _mirror_symmetric(duration: float = 20.0, case: str = "row") -> dict:
    """Swarms laid out mirror-symmetrically about x = 0, with their target straight behind a
    disk on that line (each parked for ever in front of the disk without the tie-break).
    Point bodies: the tie-break is a property of the obstacle rows; disk bodies would add
    robot rows and automatic offsets that break the mirror symmetry by themselves."""
    initial, target, obstacles, graph = {
        "row": ([[-1.0, -2.0], [0.0, -2.0], [1.0, -2.0]], {"kind": "static", "point": [0.0, 1.0]},
                [([0.0, -0.5], 0.3)], "complete"),
        "column": ([[0.0, -2.6], [0.0, -2.2], [0.0, -1.8], [0.0, -1.4], [0.0, -1.0]],
                   {"kind": "static", "point": [0.0, 1.5]}, [([0.0, 0.0], 0.4)], "path"),
        "two-disks": ([[-1.0, -2.0], [0.0, -2.0], [1.0, -2.0]], {"kind": "static", "point": [0.0, 2.0]},
                      [([0.0, -0.9], 0.3), ([0.0, 0.6], 0.3)], "complete"),
        "moving": ([[-1.0, -2.0], [0.0, -2.0], [1.0, -2.0]],
                   {"kind": "line", "start": [0.0, 0.5], "velocity": [0.0, 0.03]},
                   [([0.0, -0.8], 0.4)], "ring"),
    }[case]  # fmt: skip
    return {
        "name": f"mirror-{case}",
        "duration": duration,
        "rate": 50.0,
        "robots": {"radius": 0.1, "initial": initial, "graph": graph, "body": "point"},
        "target": target,
        "workspace": {"min": [-3.0, -3.0], "max": [3.0, 3.0]},
        "obstacles": [{"center": c, "radius": r} for c, r in obstacles],
    }


@pytest.mark.parametrize("case", ["row", "column", "two-disks", "moving"])
def test_mirror_symmetric_swarm_does_not_park_behind_the_obstacle(case):
    """Without the tie-break a robot on the line parks on the saddle in front of the disk
    (exact mirror symmetry survives floating point) and the swarm stays: tracking error
    1.4-2.7 after 20-30 s (measured on the commit before it)."""
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    s = from_dict(_mirror_symmetric(duration=25.0, case=case))
    res = simulate(s)
    sm = summarize(s, res.times, res.positions, res.targets, "simulate")
    assert sm["collisions"] == 0
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 15.0, sm["settling_time_s"]
    assert s.warnings == ()  # a scenario that can be followed: the deadlock was the law's
