"""``world.pose_noise``: a measured plant's pose error (ROS 2 robots' odometry, motion capture).

No network: the scenario key's bounds, the receivers' reach for poses, and the tolerance of a
planned command (docs/scenarios.md, docs/ros2.md)."""

from __future__ import annotations

import pytest

from fincoop_net.core.controller import POSE_NOISE_OF_R, PREDICTION_TOL_OF_R, same_pose
from fincoop_net.net import messages as m
from fincoop_net.scenario import ScenarioError, resolve


def test_the_key_is_bounded_by_half_the_gap_and_needs_disk_bodies():
    assert resolve("paper-ring5").pose_noise == 0.0  # the built-in world's poses are exact
    scn = resolve("paper-ring5", settings=["world.pose_noise=0.002"])
    assert scn.pose_noise == 0.002 and scn.body_model.pose_noise == 0.002
    limit = POSE_NOISE_OF_R * scn.radius
    assert resolve("paper-ring5", settings=[f"world.pose_noise={limit}"]).pose_noise == limit
    with pytest.raises(ScenarioError, match=r"world\.pose_noise: 0\.003 m is more than 0\.025 r"):
        resolve("paper-ring5", settings=["world.pose_noise=0.003"])
    with pytest.raises(ScenarioError, match=r"world\.pose_noise.*point bodies"):
        resolve("paper-points5", settings=["world.pose_noise=0.001"])
    with pytest.raises(ScenarioError, match=r"world\.pose_noise"):
        resolve("paper-ring5", settings=["world.pose_noise=-0.001"])


def test_a_noisy_pose_is_within_reach_only_with_the_noise_declared():
    exact = m.Reach.for_scenario(resolve("paper-ring5", settings=["rate=20"]), pose=True)
    noisy = m.Reach.for_scenario(
        resolve("paper-ring5", settings=["rate=20", "world.pose_noise=0.002"]), pose=True
    )
    step = 0.5 / 20  # a tick at max_speed
    for r in (exact, noisy):
        r.accept(1, 10, (0.0, 0.0))
    # at full speed, 3 mm farther than a tick allows: the two poses each 1.5 mm off
    with pytest.raises(m.BadMessage, match="unreachable"):
        exact.check(1, 11, (step + 0.003, 0.0))
    noisy.check(1, 11, (step + 0.003, 0.0))
    with pytest.raises(m.BadMessage, match="unreachable"):
        noisy.check(1, 11, (step + 0.0045, 0.0))  # more than twice the noise: still refused


def test_a_planned_command_is_applied_up_to_the_noise_farther_off():
    exact = resolve("paper-ring5").body_model
    noisy = resolve("paper-ring5", settings=["world.pose_noise=0.002"]).body_model
    tol = PREDICTION_TOL_OF_R * exact.radius
    planned, off = (1.0, 2.0, 0.0), (1.0 + tol + 0.0015, 2.0, 0.0)
    assert not same_pose(exact, planned, off)
    assert same_pose(noisy, planned, off)
    assert not same_pose(noisy, planned, (1.0 + tol + 0.0025, 2.0, 0.0))
