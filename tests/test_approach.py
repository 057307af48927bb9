"""core/approach.py: the synchronized approach as a time-varying formation (docs/model.md §8)."""

from __future__ import annotations

import math

import numpy as np

from fincoop_net.core.agent import offset_schedule
from fincoop_net.core.approach import plan
from fincoop_net.scenario import load, with_settings


def test_slots_start_at_the_robots_and_arrive_together_at_the_slowest_ones_pace():
    starts = np.array([[0.0, 0.0], [3.0, 0.0]])
    final = np.array([[1.0, 0.0], [-1.0, 0.0]])
    ap = plan(starts, (1.0, 0.0), final, max_speed=1.0, target_speed=0.0)
    assert ap is not None
    # a_i = x_i(0) - U(0); the farther robot (3 m from its slot) sets T at 0.9 v_max
    assert ap.start == ((-1.0, 0.0), (2.0, 0.0))
    assert math.isclose(ap.arrival, 3.0 / 0.9)
    assert ap.at(0, 0.0, (1.0, 0.0)) == (-1.0, 0.0)
    assert ap.at(1, ap.arrival, (-1.0, 0.0)) == (-1.0, 0.0)
    mid = ap.at(1, ap.arrival / 2, (-1.0, 0.0))
    assert math.isclose(mid[0], 0.5) and mid[1] == 0.0  # straight, at constant speed
    # a target that leaves too little of v_max: no approach, constant offsets
    assert plan(starts, (1.0, 0.0), final, max_speed=1.0, target_speed=0.8) is None


def test_a_unicycles_slot_waits_for_its_first_turn():
    ap = plan(np.array([[0.0, 0.0]]), (0.0, 0.0), np.array([[0.0, 1.0]]), 1.0, 0.0, np.array([0.0]), 2.0)
    assert math.isclose(ap.delay[0], (math.pi / 2) / 2.0)
    assert ap.at(0, ap.delay[0], (0.0, 1.0)) == (0.0, 0.0)


def test_synchronized_scenario_drives_the_agents_but_not_the_errors_and_never_point_bodies():
    scn = with_settings(load("paper-ring5"), ["robots.approach=synchronized"])
    assert scn.approach_plan is not None
    d0 = offset_schedule(scn, 2)(0.0)
    U0 = scn.target.at(0.0)[0]
    assert np.allclose(np.add(d0, U0), scn.initial[2])  # its slot starts where it is
    assert offset_schedule(scn, 2)(scn.approach_plan.arrival + 1.0) == tuple(scn.formation[2])
    point = with_settings(load("paper-ring5"), ["robots.approach=synchronized", "robots.body=point"])
    assert point.approach_plan is None and offset_schedule(point, 2) is None
    assert load("paper-ring5").approach_plan is None
