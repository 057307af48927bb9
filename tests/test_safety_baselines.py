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


def _arena(seed: int, duration: float):
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.scenario import from_dict

    return with_overrides(from_dict(layout(seed), f"arena{seed}.toml"), duration=duration)


def test_unicycle_baselines_drive_the_bodies_within_their_limits() -> None:
    """On unicycles ORCA and BC-QP steer the control point l ahead through eq. (9.2): each
    tick turns at most omega_max dt, the axle moves at most v_max dt, and the swarm closes on
    its slots."""
    scn = _arena(2, 3.0)  # 5 unicycles, no obstacles
    assert scn.kinematics == "unicycle"
    dt, ell = scn.dt, scn.control_offset
    vmax, wmax = scn.params.max_speed, scn.max_turn_rate
    for m in ("orca", "bc-qp"):
        times, pos, head, tgt, per = sb.simulate_unicycle_baseline(scn, m)
        assert pos.shape == (scn.ticks + 1, scn.n, 2) and head.shape == (scn.ticks + 1, scn.n) and per > 0
        turn = np.abs(np.remainder(np.diff(head, axis=0) + np.pi, 2 * np.pi) - np.pi)
        assert turn.max() <= wmax * dt * (1 + 1e-9), m
        centres = pos - ell * np.stack([np.cos(head), np.sin(head)], axis=-1)
        step = np.linalg.norm(np.diff(centres, axis=0), axis=-1)
        assert step.max() <= vmax * dt * (1 + 1e-9), m
        assert np.allclose(centres[0], np.asarray(scn.initial).reshape(-1, 2))
        slots = tgt[:, None, :] + np.asarray(scn.formation).reshape(1, -1, 2)
        gap = np.linalg.norm(pos - slots, axis=-1).mean(axis=1)
        assert gap[-1] < gap[0] - 0.2, (m, gap[0], gap[-1])  # 3 s at 0.15 m/s: most of 0.45 m


def test_goal_velocities_follow_a_trailing_formation() -> None:
    """A trail's slot i is U(t + tau_i): a robot on it is given the slot's own velocity."""
    scn = load("unicycle-ring5")
    assert scn.formation_kind == "trail"
    t = 4.0
    at = [scn.target.at(t + lag) for lag in scn.formation_lags]
    x = np.array([a[0] for a in at], dtype=float)
    U, dU = scn.target.at(t)
    u = sb._goal_velocities(x, scn, np.asarray(U, float), np.asarray(dU, float), t)
    assert np.allclose(u, [a[1] for a in at], atol=1e-12)


def test_stress_set_section_and_its_tables() -> None:
    res = {"stress_set": sb.bench_stress_set((1,), duration=1.0)}
    runs = res["stress_set"]["runs"]
    assert [r["method"] for r in runs] == list(sb.METHODS)
    assert all(r["seed"] == 1 and r["robots"] == 8 and r["kinematics"] == "single-integrator" for r in runs)
    assert all(r["settling_time_s"] is None and r["settle_ratio"] is None for r in runs)  # 1 s is too short
    (t1, _, rows, note), (t2, _, dist, _) = sb.stress_tables(res)
    assert rows[0][:4] == ["arena1", "8", "single-integrator", "fincoop"] and "seeds 1-1" in note
    assert [d[:3] for d in dist] == [[m, "1", "1"] for m in sb.METHODS]


def test_stress_distribution_quantiles() -> None:
    runs = [
        {"method": "orca", "settling_time_s": s, "settle_ratio": r, "robot_robot": c, "robot_obstacle": 0}
        for s, r, c in ((10.0, 1.0, 0), (20.0, 2.0, 3), (None, None, 0), (30.0, 3.0, 0))
    ]
    d = sb.stress_distribution(runs, "orca")
    assert (d["runs"], d["never_settled"], d["contacts"], d["runs_with_contacts"]) == (4, 1, 3, 1)
    assert d["settle_ratio"]["median"] == 2.0 and d["settle_ratio"]["worst"] == 3.0


def test_parse_seeds() -> None:
    import pytest

    from fincoop_net.bench.stress_set import parse_seeds

    assert parse_seeds("0-3,7") == (0, 1, 2, 3, 7)
    for bad in ("x", "3-1", "-2"):
        with pytest.raises(ValueError):
            parse_seeds(bad)
