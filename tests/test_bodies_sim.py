"""The simulator with bodies on the built-ins (docs/model.md §8, §9): no contacts, no
overlap, the speed limit kept, settling; the point-body replication of the paper; the
automatic formation. Numbers: docs/model.md §8, "Bodies on the built-ins"
(scripts/bodies_table.py)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from fincoop_net.scenario import from_dict, load, with_settings
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

# The shipped built-ins with a target to follow (the stress-* deadlock cases have their own).
BUILTINS = (
    "paper-ring5",
    "paper-points5",
    "unicycle-ring5",
    "formation-square4",
    "lemniscate-ring8",
    "static-complete6",
    "waypoints-path5",
)
OBSTACLE_BUILTINS = (
    "paper-ring5",
    "formation-square4",
    "lemniscate-ring8",
    "static-complete6",
    "waypoints-path5",
)
UNICYCLE = ("robots.kinematics=unicycle", "robots.max_turn_rate=3.0")


def run(name: str, settings: tuple[str, ...] = ()) -> tuple[object, object, dict]:
    """The run of a built-in with settings: simulated once per process, shared by the tests."""
    return _run(name, tuple(settings))


@functools.cache
def _run(name: str, settings: tuple[str, ...]) -> tuple[object, object, dict]:
    scn = with_settings(load(name), list(settings))
    res = simulate(scn)
    s = summarize(
        scn, res.times, res.positions, res.targets, "simulate", headings=res.headings, commands=res.velocities
    )
    return scn, res, s


def _settles(name: str, settings: tuple[str, ...]) -> None:
    scn, _, s = run(name, settings)
    assert s["settling_time_s"] is not None and s["settling_time_s"] < scn.duration, s["settling_time_s"]


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_bodies_never_touch_and_keep_the_limit(name):
    scn, _, s = run(name)
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["collisions"] == 0
    if scn.body == "disk":
        assert s["min_separation"] >= 0.0
    if scn.params.max_speed is not None:
        assert s["peak_speed"] <= scn.params.max_speed + 1e-9


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_settles_within_its_duration(name):
    _settles(name, ())


@pytest.mark.parametrize("name", OBSTACLE_BUILTINS)
def test_unicycle_variant_has_no_contacts_and_settles(name):
    scn, _, s = run(name, UNICYCLE)
    assert scn.kinematics == "unicycle"
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["min_separation"] >= 0.0
    assert s["peak_speed"] <= scn.params.max_speed + 1e-9
    assert s["peak_turn_rate"] <= 3.0 + 1e-9
    _settles(name, UNICYCLE)


def test_point_replication_meets_at_the_target():
    """paper-points5 is the paper's behaviour: d_i = 0, every robot on U(t) (the disks
    overlap completely, min_separation = -2r), no automatic formation, no speed limit."""
    scn, res, s = run("paper-points5")
    assert (s["body"], s["formation_auto"], scn.params.max_speed) == ("point", False, None)
    assert s["formation"] == [[0.0, 0.0]] * scn.n
    final = res.positions[-1]
    assert np.abs(final - res.targets[-1]).max() < 5e-3
    assert s["min_separation"] == pytest.approx(-2 * scn.radius, abs=1e-6)
    assert s["settling_time_s"] is not None and s["settling_time_s"] < 15.0


def test_point_replication_equals_point_bodies_of_the_default():
    """--set robots.body=point on paper-ring5 without its speed limit is paper-points5."""
    raw = load("paper-ring5").raw
    robots = {k: v for k, v in raw["robots"].items() if k != "max_speed"}
    alg = {**raw.get("algorithm", {}), "eta": "tanh"}  # the replication's printed finite-time term
    a = from_dict({**raw, "robots": {**robots, "body": "point"}, "algorithm": alg}, "x")
    b = load("paper-points5")
    assert (a.formation, a.params, a.initial, a.target, a.obstacles) == (
        b.formation,
        b.params,
        b.initial,
        b.target,
        b.obstacles,
    )


def test_disk_scenario_without_formation_gets_one_with_mean_zero():
    scn, res, s = run("paper-ring5")
    assert s["body"] == "disk" and s["formation_auto"] is True
    d = np.array(s["formation"])
    assert d.shape == (scn.n, 2) and np.abs(d.mean(axis=0)).max() < 1e-12
    gaps = np.linalg.norm(d[:, None] - d[None], axis=2) + np.eye(scn.n) * 9
    assert gaps.min() >= 2 * scn.radius  # the offsets themselves keep the disks apart
    _, _, given = run("formation-square4")
    assert given["formation_auto"] is False


@pytest.mark.parametrize("name", ["paper-ring5", "unicycle-ring5", "static-complete6", "waypoints-path5"])
def test_irsim_judges_the_built_ins_collision_free(name):
    """The same runs with IR-SIM moving the bodies: its own collision detection (robot-
    obstacle, robot-robot, walls) flags nothing, and neither does ours (first 8 s)."""
    from fincoop_net.scenario import with_overrides, with_settings
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = with_overrides(with_settings(load(name), ["world.engine=irsim"]), duration=8.0)
    res = simulate(scn)
    s = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities[:-1])
    assert res.plant_collisions == 0
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["min_separation"] >= 0.0 and s["min_clearance"] >= 0.0
    assert np.isfinite(res.positions).all()
