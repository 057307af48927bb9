"""The comparison laws: exact projection, safety on random worlds, an untouched fincoop path."""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import typing

import numpy as np
import pytest

from fincoop_net.batch import simulate_centralised
from fincoop_net.core import baselines
from fincoop_net.core.agent import Agent, tick_of
from fincoop_net.core.barrier import barrier_c
from fincoop_net.core.geometry import World, halfplanes
from fincoop_net.core.neurodynamics import LawInput, step
from fincoop_net.core.params import LawParams
from fincoop_net.scenario import ScenarioError, from_dict, load, with_overrides
from fincoop_net.sim import simulate

# ---------------------------------------------------------------------------------------------
# Projection onto an intersection of half-planes


def brute_projection(y, rows, tol=1e-9):
    """Every candidate a 2-D projection can be (y, the foot on each line, each pair's vertex);
    the nearest feasible one is the projection, None if none is feasible (P empty)."""
    A = np.array([r[:2] for r in rows], dtype=float)
    b = np.array([r[2] for r in rows], dtype=float)
    y = np.asarray(y, dtype=float)
    cands = [y]
    for a, bb in zip(A, b, strict=True):
        cands.append(y - (a @ y - bb) / (a @ a) * a)
    for i, j in itertools.combinations(range(len(rows)), 2):
        M = A[[i, j]]
        if abs(np.linalg.det(M)) > 1e-12:
            cands.append(np.linalg.solve(M, b[[i, j]]))
    feas = [c for c in cands if np.all(A @ c - b <= tol * (1 + np.abs(b)))]
    if not feas:
        return None
    return min(feas, key=lambda c: float(np.sum((c - y) ** 2)))


def random_rows(rng, m, feasible=True):
    """m half-planes; with ``feasible`` all hold a random point strictly."""
    x0 = rng.uniform(-1, 1, 2)
    rows = []
    for _ in range(m):
        a = rng.normal(size=2)
        b = float(a @ x0 + rng.uniform(0.05, 1.5)) if feasible else float(rng.normal())
        rows.append((float(a[0]), float(a[1]), b))
    return rows


@pytest.mark.parametrize("seed", range(40))
def test_projection_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    rows = random_rows(rng, int(rng.integers(1, 12)), feasible=seed % 4 != 0)
    for _ in range(10):
        y = tuple(rng.uniform(-4, 4, 2))
        got = baselines.project(y, rows)
        want = brute_projection(y, rows)
        if want is None:
            assert got is None
            continue
        assert got is not None
        assert np.allclose(got, want, atol=1e-8), (got, want)
        A = np.array([r[:2] for r in rows])
        b = np.array([r[2] for r in rows])
        assert np.all(A @ np.array(got) - b <= 1e-9 * (1 + np.abs(b)))


def test_projection_is_nearest_of_sampled_points():
    """Independent of the candidate argument: no feasible sample is closer than the answer."""
    rng = np.random.default_rng(7)
    rows = random_rows(rng, 8)
    A = np.array([r[:2] for r in rows])
    b = np.array([r[2] for r in rows])
    pts = rng.uniform(-6, 6, (200_000, 2))
    pts = pts[np.all(pts @ A.T <= b, axis=1)]
    assert len(pts) > 100
    for _ in range(5):
        y = rng.uniform(-5, 5, 2)
        got = np.array(baselines.project(tuple(y), rows))
        assert np.linalg.norm(got - y) <= np.linalg.norm(pts - y, axis=1).min() + 1e-12


def test_projection_inside_returns_point_and_empty_returns_none():
    rows = [(1.0, 0.0, 1.0), (-1.0, 0.0, 1.0), (0.0, 1.0, 1.0), (0.0, -1.0, 1.0)]
    assert baselines.project((0.3, -0.2), rows) == (0.3, -0.2)
    assert baselines.project((3.0, 3.0), rows) == pytest.approx((1.0, 1.0))
    assert baselines.project((3.0, 0.5), rows) == pytest.approx((1.0, 0.5))
    assert baselines.project((0.0, 0.0), [(1.0, 0.0, -1.0), (-1.0, 0.0, -1.0)]) is None


# ---------------------------------------------------------------------------------------------
# Every law is safe


def random_world(seed: int, n: int = 4, m: int = 4) -> dict:
    rng = np.random.default_rng(seed)
    r = 0.1
    obs: list[tuple[np.ndarray, float]] = []
    while len(obs) < m:
        c, rho = rng.uniform(-2.2, 2.2, 2), float(rng.uniform(0.15, 0.45))
        if all(np.linalg.norm(c - o) > rho + ro + 0.5 for o, ro in obs):
            obs.append((c, rho))
    starts: list[np.ndarray] = []
    while len(starts) < n:
        x = rng.uniform(-2.7, 2.7, 2)
        if all(np.linalg.norm(x - o) > ro + 2 * r for o, ro in obs) and all(
            np.linalg.norm(x - s) > 3 * r for s in starts
        ):
            starts.append(x)
    return {
        "name": f"random-{seed}",
        "duration": 2.0,
        "rate": 50.0,
        "robots": {"radius": r, "initial": [s.tolist() for s in starts], "graph": "ring"},
        "target": {"kind": "circle", "center": [0.0, 0.0], "radius": 1.2, "omega": 0.5},
        "workspace": {"min": [-3.0, -3.0], "max": [3.0, 3.0]},
        "obstacles": [{"center": c.tolist(), "radius": rho} for c, rho in obs],
    }


def _clearances(scn, positions):
    world = World.from_scenario(scn)
    d = np.linalg.norm(positions[:, :, None, :] - world.obs_c[None, None], axis=3)
    clear = (d - world.obs_r - scn.radius).min(axis=2)
    walls = (world.wall_h[None, None, :] - positions @ world.wall_n.T).min(axis=2)
    return clear, walls


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize(
    "controller,K", [("dgd", None), ("rahili-ren", None), ("projected-goal", 0.05), ("projected-goal", 40.0)]
)
def test_every_per_robot_law_is_collision_free(seed, controller, K):
    d = random_world(seed)
    d["algorithm"] = {"controller": controller} | ({"K": K} if K else {})
    scn = from_dict(d)
    res = simulate(scn)
    clear, walls = _clearances(scn, res.positions)
    assert clear.min() > 0 and walls.min() > 0
    assert np.isfinite(res.positions).all()
    assert np.abs(res.positions[-1] - res.positions[0]).max() > 0.01  # it did move


@pytest.mark.parametrize("seed", [1, 2])
def test_centralised_reference_is_collision_free(seed):
    scn = from_dict(random_world(seed))
    res = simulate_centralised(scn)
    clear, walls = _clearances(scn, res.positions)
    assert clear.min() > 0 and walls.min() > 0


# ---------------------------------------------------------------------------------------------
# The fincoop path is untouched by the dispatch


def test_dispatch_keeps_fincoop_bit_identical():
    """simulate() of paper-ring5 for 200 ticks against a loop that calls neurodynamics.step
    directly with the inputs eq. (5) takes: the same floats, to the last bit. Disk bodies:
    the robots within sensing_range enter as (x_j, buffer r + ROW_GAP_OF_R r), fresh."""
    from fincoop_net.core.controller import ROW_GAP_OF_R

    scn = with_overrides(load("paper-ring5"), duration=2.0)
    assert scn.body == "disk" and scn.kinematics == "single-integrator"
    buffer = scn.radius + ROW_GAP_OF_R * scn.radius
    got = simulate(scn).positions
    p = scn.params
    x = [tuple(map(float, x0)) for x0 in scn.initial]
    v = [(0.0, 0.0)] * scn.n
    d = [tuple(map(float, di)) for di in scn.formation]
    from fincoop_net.core.controller import Body, agent_world

    world = agent_world(scn, Body.from_scenario(scn))  # obstacles and walls for r plus the gap
    want = [list(x)]
    for k in range(scn.ticks):
        tick = tick_of(scn, k)
        z = [(xi[0] - di[0], xi[1] - di[1]) for xi, di in zip(x, d, strict=True)]
        new = []
        for i in range(scn.n):
            nb = scn.graph[i]
            phi = p.xi1 * len(nb) / (scn.rate * p.q)
            sensed = [
                (x[j][0], x[j][1], buffer)
                for j in range(scn.n)
                if j != i and (x[j][0] - x[i][0]) ** 2 + (x[j][1] - x[i][1]) ** 2 <= scn.sensing_range**2
            ]
            inp = LawInput(
                x[i], v[i], d[i], [z[i]] * len(nb), [z[j] for j in nb], tick.U, tick.feedforward(),
                tick.t, tick.dt, world, phi, sensed,
            )  # fmt: skip
            res = step(inp, p)
            new.append(res)
        x = [r.x for r in new]
        v = [r.v for r in new]
        want.append(list(x))
    assert np.array_equal(got, np.array(want))


def test_baseline_controllers_change_the_trajectory():
    scn = with_overrides(load("paper-ring5"), duration=0.5)
    ours = simulate(scn).positions
    for c in baselines.PER_ROBOT:
        other = simulate(dataclasses.replace(scn, params=dataclasses.replace(scn.params, controller=c)))
        assert not np.allclose(other.positions[-1], ours[-1])


# ---------------------------------------------------------------------------------------------
# Laws and parameters


def test_projected_goal_in_open_space_is_proportional_control():
    world = World.build(
        0.1, [], [((1.0, 0.0), 5.0), ((-1.0, 0.0), 5.0), ((0.0, 1.0), 5.0), ((0.0, -1.0), 5.0)]
    )
    params = LawParams(controller="projected-goal", K=2.0)
    inp = LawInput((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), [], [], (1.0, -0.5), (0.0, 0.0), 0.0, 0.01, world)
    res = baselines.projected_goal_step(inp, params)
    assert res.v == pytest.approx((2.0, -1.0))


def test_projected_goal_stops_at_the_cell_boundary():
    """Target behind an obstacle: the goal is the projection onto the separating half-plane."""
    world = World.build(0.1, [((1.0, 0.0), 0.3)], [((1.0, 0.0), 5.0), ((-1.0, 0.0), 5.0)])
    p = (0.0, 0.0)
    rows = baselines.cell_rows(p, world)
    goal = baselines.project((2.0, 0.0), rows)
    A, b = halfplanes(np.array(p), world)
    assert goal[0] == pytest.approx(b[0] / A[0, 0])  # on the obstacle's half-plane
    assert goal[0] < 1.0 - 0.3 - 0.1  # and clear of the obstacle


def test_dgd_is_gradient_plus_linear_consensus():
    world = World.build(0.1, [], [((1.0, 0.0), 50.0), ((-1.0, 0.0), 50.0)])
    params = LawParams(controller="dgd", c0=1e4, c_max=1e4)
    zero = (0.0, 0.0)
    inp = LawInput((1.0, 0.0), zero, zero, [(1.0, 0.0)], [(0.0, 1.0)], zero, zero, 0.0, 0.01, world)
    res = baselines.dgd_step(inp, params)
    c, _ = barrier_c(0.0, params)
    s1, s2 = 50.0 - 0.1 - 1.0, 50.0 - 0.1 + 1.0
    gx = 2.0 * 1.0 + (1.0 / s1 - 1.0 / s2) / c
    alpha, beta = params.xi2 / 2.0, params.xi1
    assert res.v == pytest.approx((-alpha * gx - beta * 1.0, -beta * -1.0))


def test_barrier_argmin_is_stationary_and_feasible():
    world = World.from_scenario(load("paper-ring5"))
    p = np.array([-0.4, -2.1])
    A, b = halfplanes(p, world)
    y = np.array([0.5, 1.0])  # outside the cell: the optimum sits near its boundary
    z = baselines.barrier_argmin(A, b, y, 1.0, 1e3, p)
    s = b - A @ z
    assert s.min() > 0
    g = 2.0 * (z - y) + (A / s[:, None]).sum(axis=0) / 1e3
    assert np.linalg.norm(g) < 1e-8
    assert np.linalg.norm(z - y) < np.linalg.norm(p - y)


def test_centralised_goals_lie_in_every_cell():
    scn = load("paper-ring5")
    world = World.from_scenario(scn)
    P = np.array(scn.initial, dtype=float)
    D = np.zeros_like(P)
    goals, z = baselines.centralised_goals(P, D, world, (0.0, -1.0), 0.0, scn.params)
    assert z is not None
    for p, g in zip(P, goals, strict=True):
        A, b = halfplanes(p, world)
        assert np.all(A @ g < b)


def test_params_and_scenario_keys():
    assert LawParams().controller == "fincoop" and LawParams().K == 0.05
    with pytest.raises(ValueError, match="controller"):
        LawParams(controller="pid")
    with pytest.raises(ValueError, match="K: must be > 0"):
        LawParams(K=0.0)
    d = random_world(1)
    d["algorithm"] = {"controller": "projected-goal", "K": 3.0}
    assert from_dict(d).params.K == 3.0
    d["algorithm"] = {"controller": "nope"}
    with pytest.raises(ScenarioError, match="algorithm.controller"):
        from_dict(d)


def test_centralised_is_refused_per_robot():
    scn = load("paper-ring5")
    params = dataclasses.replace(scn.params, controller="centralised")
    with pytest.raises(ValueError, match="whole-swarm reference"):
        Agent(0, (0.0, 0.0), (0.0, 0.0), (1,), params, World.from_scenario(scn), scn.rate)
    zero = (0.0, 0.0)
    inp = LawInput(zero, zero, zero, [], [], zero, zero, 0.0, 0.01, World.from_scenario(scn))
    with pytest.raises(ValueError, match="not a per-robot law"):
        baselines.baseline_step("centralised", inp, params)


def test_every_law_takes_the_inputs_of_step():
    want = typing.get_type_hints(step)
    assert want == {"inp": LawInput, "params": LawParams, "return": baselines.StepResult}
    assert list(inspect.signature(step).parameters) == ["inp", "params"]
    for law in baselines.STEPS.values():
        assert list(inspect.signature(law).parameters) == ["inp", "params"]
        assert typing.get_type_hints(law) == want
