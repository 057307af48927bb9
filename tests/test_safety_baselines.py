"""The inter-robot safety baselines of fincoop bench (fincoop_net/bench/safety.py)."""

from __future__ import annotations

import numpy as np

from fincoop_net.bench import safety as sb
from fincoop_net.scenario import load, with_overrides


def test_disk_polygon_circumscribes_the_disk() -> None:
    poly = np.array(sb._disk_polygon((1.0, -2.0), 0.3))
    mids = (poly + np.roll(poly, -1, axis=0)) / 2
    assert np.allclose(np.linalg.norm(mids - (1.0, -2.0), axis=1), 0.3)


def test_bc_filter_keeps_two_robots_apart_and_passes_safe_commands() -> None:
    scn = load("stress-swap8")
    x = np.array([[-0.25, 0.0], [0.25, 0.0]])
    scn2 = with_overrides(scn, robots=2)
    u = sb.bc_filter(x, np.array([[1.0, 0.0], [-1.0, 0.0]]), scn2)
    e = x[0] - x[1]
    h = e @ e - (2 * scn2.radius) ** 2
    assert -2 * e @ (u[0] - u[1]) <= sb.BC_GAIN * h + 1e-6
    far = sb.bc_filter(x, np.array([[-0.1, 0.0], [0.1, 0.0]]), scn2)  # moving apart: untouched
    assert np.allclose(far, [[-0.1, 0.0], [0.1, 0.0]], atol=1e-6)


def test_each_method_runs_a_stress_layout_without_contact() -> None:
    scn = with_overrides(load("stress-swap8"), duration=2.0)
    for m in sb.METHODS:
        row = sb.run_one(scn, m)
        assert row["robot_robot"] == 0 and row["robot_obstacle"] == 0, row
        assert row["sim_us_per_robot_step"] > 0


def test_step_cost_times_all_three() -> None:
    cost = sb.step_cost(number=20, repeat=1)
    assert set(cost) == set(sb.METHODS) and all(v > 0 for v in cost.values())


def test_tables_render() -> None:
    scn = with_overrides(load("stress-gap3"), duration=1.0)
    res = {"safety": {"runs": [sb.run_one(scn, "orca")], "step_us": {"orca": 1.0}, "goal_gain": 2.0}}
    (t1, _, rows, _), (t2, _, cost, _) = sb.tables(res)
    assert rows[0][:2] == ["stress-gap3", "orca"] and cost == [["orca", "1"]]
