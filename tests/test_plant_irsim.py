"""IrsimPlant: the bodies in IR-SIM, held against the exact kinematics and its own collision flags.

Tolerances
    single-integrator: IR-SIM's omni step is exact for a constant velocity: 1e-9 m.
    unicycle: IR-SIM's diff step is explicit Euler (moves along the tick's initial heading). The
    heading is exact (1e-9 rad). The position is checked twice: against Euler's closed form
    (1e-9 m: IR-SIM does what the module docstring says), and against the exact arc within
    |v| dt, the bound of Euler's error for constant (v, omega) over any number of ticks:
    displacement ratio (a / sin a) e^{-ia} with a = omega dt / 2, |ratio - 1| <= a (1 + a^2),
    times the exact chord, at most 2 |v| / |omega|.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest

from fincoop_net.core import bodies
from fincoop_net.plant_irsim import IrsimPlant
from fincoop_net.scenario import load


def _scn(
    initial,
    *,
    kinematics="unicycle",
    headings=None,
    obstacles=(),
    rate=50.0,
    max_speed=1.0,
    max_turn_rate=3.0,
    radius=0.1,
    box=3.0,
):
    """A scenario as the plant reads it (the attributes of scenario.Scenario it uses)."""
    return SimpleNamespace(
        n=len(initial),
        initial=tuple(tuple(map(float, p)) for p in initial),
        headings=tuple(headings) if headings is not None else tuple(0.0 for _ in initial),
        radius=radius,
        body="disk",
        kinematics=kinematics,
        obstacles=tuple(SimpleNamespace(center=tuple(c), radius=r) for c, r in obstacles),
        workspace=SimpleNamespace(min=(-box, -box), max=(box, box)),
        rate=rate,
        dt=1.0 / rate,
        params=SimpleNamespace(max_speed=max_speed),
        max_turn_rate=max_turn_rate if kinematics == "unicycle" else None,
    )


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


CASES = [(0.5, 0.0, 0.3), (0.8, 1.2, -2.0), (-0.3, -0.7, 1.0), (0.0, 2.5, 3.0), (1.0, 3.0, 0.0)]


def test_unicycle_matches_exact_solution_within_euler_bound():
    dt_rate, steps = 50.0, 200
    dt = 1 / dt_rate
    starts = [(-2.0 + i, 0.5 * i - 1.0) for i in range(len(CASES))]
    scn = _scn(starts, headings=[c[2] for c in CASES], rate=dt_rate, box=20.0)
    cmds = np.array([[v, w] for v, w, _ in CASES])
    with IrsimPlant(scn) as plant:
        start_poses = [[*p, c[2]] for p, c in zip(starts, CASES, strict=True)]
        assert plant.poses() == pytest.approx(np.array(start_poses))
        for _ in range(steps):
            plant.apply(cmds, dt)
        got = plant.poses()
        assert not plant.collisions().any()
    T = steps * dt
    for i, ((x0, y0), (v, w, th0)) in enumerate(zip(starts, CASES, strict=True)):
        th = th0 + w * T
        if w == 0:
            exact = np.array([x0 + v * T * math.cos(th0), y0 + v * T * math.sin(th0)])
        else:
            exact = np.array(
                [x0 + v / w * (math.sin(th) - math.sin(th0)), y0 - v / w * (math.cos(th) - math.cos(th0))]
            )
        ks = th0 + w * dt * np.arange(steps)
        euler = np.array([x0 + v * dt * np.cos(ks).sum(), y0 + v * dt * np.sin(ks).sum()])
        assert abs(_wrap(got[i, 2] - th)) < 1e-9
        assert np.linalg.norm(got[i, :2] - euler) < 1e-9
        assert np.linalg.norm(got[i, :2] - exact) <= abs(v) * dt * 1.01 + 1e-12
        # the builtin plant's integrator (the exact arc, tick by tick) lands on the same pose
        c, h = (x0, y0), th0
        for _ in range(steps):
            c, h = bodies.integrate_unicycle(c, h, v, w, dt)
        assert np.linalg.norm(np.array(c) - exact) < 1e-9 and abs(_wrap(h - th)) < 1e-9


def test_single_integrator_is_exact():
    rate, steps = 100.0, 150
    dt = 1 / rate
    starts = [(-1.0, -1.0), (1.0, -1.0), (0.0, 1.0)]
    headings = [0.4, -2.0, 3.0]
    vel = np.array([[0.3, 0.4], [-0.5, 0.0], [0.1, -0.6]])
    scn = _scn(starts, kinematics="single-integrator", headings=headings, rate=rate, max_speed=0.7)
    with IrsimPlant(scn) as plant:
        for _ in range(steps):
            plant.apply(vel, dt)
        got = plant.poses()
        assert not plant.collisions().any()
    exact = np.array(starts) + vel * steps * dt
    assert np.abs(got[:, :2] - exact).max() < 1e-9
    assert np.abs(_wrap(got[:, 2] - np.array(headings))).max() < 1e-12  # omni keeps its heading


def test_driving_into_an_obstacle_is_flagged_by_irsim():
    # robot r = 0.1 at the origin facing +y; obstacle rho = 0.3 at (0, 1): contact once y > 0.6
    scn = _scn(
        [(0.0, 0.0), (2.0, 0.0)],
        headings=[math.pi / 2, 0.0],
        obstacles=[((0.0, 1.0), 0.3)],
        rate=50.0,
        max_speed=0.5,
    )
    first = None
    with IrsimPlant(scn, guarded=False) as plant:
        for k in range(100):
            plant.apply(np.array([[0.5, 0.0], [0.0, 0.0]]), scn.dt)
            flags = plant.collisions()
            assert not flags[1]
            if flags[0] and first is None:
                first = k
                y = plant.poses()[0, 1]
                assert plant.partners()[0] == ["obstacle 0"]
        assert first is not None, "IR-SIM never flagged the robot driven into the obstacle"
        # the 64-gon circles lag the true disks by ~0.0012 r: contact within one tick of y = 0.6
        assert 0.6 - 1e-3 <= y <= 0.6 + 0.5 * scn.dt + 1e-3
        assert plant.collisions()[0]  # "unobstructed": flagged and driven on, never stopped
        assert plant.poses()[0, 1] > 1.0


def test_two_robots_driven_into_each_other_are_flagged():
    scn = _scn([(-1.0, 0.0), (1.0, 0.0)], headings=[0.0, math.pi], rate=50.0, max_speed=0.5)
    with IrsimPlant(scn, guarded=False) as plant:
        for _ in range(150):
            plant.apply(np.array([[0.5, 0.0], [0.5, 0.0]]), scn.dt)
            if plant.collisions().any():
                break
        assert plant.collisions().all()
        assert plant.partners() == [["robot 1"], ["robot 0"]]
        gap = np.linalg.norm(plant.poses()[0, :2] - plant.poses()[1, :2])
        assert 2 * scn.radius - 2 * 0.5 * scn.dt - 1e-3 <= gap <= 2 * scn.radius + 1e-3


def test_a_body_past_the_wall_stays_flagged():
    scn = _scn([(0.0, 2.5)], kinematics="single-integrator", rate=50.0, max_speed=0.5)
    with IrsimPlant(scn, guarded=False) as plant:
        flags = []
        for _ in range(150):  # 3 s at 0.5 m/s: touches at y = 2.9 (0.8 s), fully out past y = 3.1 (1.2 s)
            plant.apply(np.array([[0.0, 0.5]]), scn.dt)
            flags.append(bool(plant.collisions()[0]))
        assert plant.poses()[0, 1] == pytest.approx(4.0)
        first = flags.index(True)
        assert 39 <= first <= 41 and all(flags[first:])  # from t = 0.8 s on
        assert plant.partners() == [["wall"]]


def test_point_bodies_judge_obstacles_with_r_and_ignore_each_other():
    scn = _scn(
        [(-0.5, 0.0), (0.5, 0.0)],
        kinematics="single-integrator",
        obstacles=[((0.0, 1.0), 0.3)],
        rate=50.0,
        max_speed=0.5,
    )
    scn.body = "point"
    with IrsimPlant(scn, guarded=False) as plant:
        for _ in range(50):  # t = 1 s: the two meet at the origin
            plant.apply(np.array([[0.5, 0.0], [-0.5, 0.0]]), scn.dt)
        assert not plant.collisions().any() and plant.partners() == [[], []]
        for _ in range(70):  # both go up to y = 0.7: within r + rho = 0.4 of the obstacle
            plant.apply(np.array([[0.0, 0.5], [0.0, 0.5]]), scn.dt)
        assert plant.collisions().all()
        assert plant.partners() == [["obstacle 0"], ["obstacle 0"]]


def test_single_integrator_robots_collide_and_hit_the_wall():
    scn = _scn(
        [(-0.5, 0.0), (0.5, 0.0), (0.0, 2.6)], kinematics="single-integrator", rate=50.0, max_speed=0.5
    )
    with IrsimPlant(scn, guarded=False) as plant:
        cmds = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5]])
        for _ in range(45):  # t = 0.9 s: the pair overlaps (gap 0.1 < 2r), robot 2 spans the wall
            plant.apply(cmds, scn.dt)
        assert plant.collisions().all()
        assert plant.partners() == [["robot 1"], ["robot 0"], ["wall"]]


def test_limits_never_clip_silently():
    scn = _scn([(0.0, 0.0)], headings=[0.0], max_speed=0.5, max_turn_rate=1.0)
    with IrsimPlant(scn, guarded=False) as plant:
        plant.apply(np.array([[0.5, 1.0]]), scn.dt)  # exactly at both limits: applied as given
        assert plant.poses()[0] == pytest.approx([0.5 * scn.dt, 0.0, 1.0 * scn.dt], abs=1e-12)
        with pytest.raises(ValueError, match="limits"):
            plant.apply(np.array([[0.51, 0.0]]), scn.dt)
        with pytest.raises(ValueError, match="dt"):
            plant.apply(np.array([[0.1, 0.0]]), scn.dt / 2)
    with IrsimPlant(scn) as plant:  # a run's plant: our guard clamps first, and counts it
        plant.apply(np.array([[0.51, 0.0]]), scn.dt)
        assert plant.applied.tolist() == [[0.5, 0.0]]
        assert plant.guard.counts.figures()["commands_clamped"]["by_reason"] == {"speed": 1}
    si = _scn([(0.0, 0.0)], kinematics="single-integrator", headings=[0.7], max_speed=0.5)
    with IrsimPlant(si) as plant:  # the norm bound, whatever the heading
        u = 0.5 * np.array([math.cos(2.0), math.sin(2.0)])
        plant.apply(u[None, :], si.dt)
        assert plant.poses()[0, :2] == pytest.approx(u * si.dt, abs=1e-12)


def test_builtin_scenario_starts_clear_and_no_leftovers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # a temporary directory of this test's own: the suite's other workers make theirs in the
    # machine's at the same time (an IR-SIM plant of another test is a fincoop-irsim-* too)
    own_tmp = tmp_path.parent / f"{tmp_path.name}-tmp"
    own_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(own_tmp))
    backend = matplotlib.get_backend()
    import matplotlib.pyplot as plt

    scn = load("paper-ring5")
    plant = IrsimPlant(scn)
    assert plant.n == scn.n and plant.poses().shape == (scn.n, 3) and plant.poses().dtype == np.float64
    assert plant.poses()[:, :2] == pytest.approx(np.array(scn.initial))
    assert plant.poses()[:, 2] == pytest.approx(np.array(scn.headings))
    plant.apply(np.zeros((scn.n, 2)), scn.dt)
    assert plant.collisions().shape == (scn.n,) and not plant.collisions().any()
    plant.close()
    plant.close()  # idempotent
    assert os.listdir(tmp_path) == []
    assert os.listdir(own_tmp) == []  # the plant's world file and its directory are gone
    assert plt.get_fignums() == []
    assert matplotlib.get_backend().lower() == backend.lower()  # names are case-blind: "Agg" is "agg"


@pytest.mark.parametrize("kinematics", ["unicycle", "single-integrator"])
def test_time_per_step(kinematics, capsys):
    obstacles = [((-1.35, -1.5), 0.3), ((-0.35, -1.55), 0.25), ((0.7, -1.6), 0.3)]  # paper-ring5's
    for n in (5, 30):
        starts = [(-2.5 + 0.5 * (i % 10), 0.5 * (i // 10)) for i in range(n)]
        scn = _scn(starts, kinematics=kinematics, obstacles=obstacles, rate=100.0, max_speed=0.5)
        with IrsimPlant(scn) as plant:
            cmds = np.tile([0.05, 0.0], (n, 1))
            plant.apply(cmds, scn.dt)
            steps = 300
            t0 = time.perf_counter()
            for _ in range(steps):
                plant.apply(cmds, scn.dt)
            per = (time.perf_counter() - t0) / steps
            assert not plant.collisions().any()
            # every step applied the command: each body moved 301 steps of 0.05 m/s along x
            moved = plant.poses()[:, 0] - np.array([p[0] for p in starts])
            assert moved == pytest.approx(np.full(n, 301 * 0.05 * scn.dt), rel=1e-6)
        with capsys.disabled():
            print(
                f"\nIrsimPlant {kinematics}: {n} robots, {len(obstacles)} obstacles + walls: "
                f"{per * 1e3:.3f} ms per step"
            )
