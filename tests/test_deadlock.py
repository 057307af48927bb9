"""Deadlock stress built-ins (docs/model.md §8, "Deadlock"): each settles with no contact
with the stall remedy, and the layouts that stall without it still fail to settle."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fincoop_net.core import neurodynamics as nd
from fincoop_net.core.params import LawParams
from fincoop_net.scenario import load
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize

STRESS = ["stress-swap8", "stress-rotate6", "stress-ring12", "stress-gap3", "stress-dense30"]
# Robots that are mirror images of each other: without the slide they stop at each
# other's buffer for good (measured: the others settle either way).
STALLS = {"stress-swap8", "stress-rotate6", "stress-gap3"}


def _run(scn) -> dict:
    r = simulate(scn)
    return summarize(scn, r.times, r.positions, r.targets, "simulate", r.headings, r.velocities)


def _without_remedy(scn):
    return dataclasses.replace(scn, params=dataclasses.replace(scn.params, stall_remedy="none"))


@pytest.mark.parametrize("name", STRESS)
def test_stress_settles_without_contact(name: str) -> None:
    scn = load(name)
    assert scn.params.stall_remedy == "slide" and scn.body == "disk"  # the default
    sm = _run(scn)
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert sm["min_separation"] >= 0.0 and sm["min_clearance"] >= 0.0
    assert sm["settling_time_s"] is not None, name
    # the slide's right-hand turn adds speed; the limit still holds
    assert sm["peak_speed"] <= scn.params.max_speed * (1 + 1e-12), sm["peak_speed"]


@pytest.mark.parametrize("name", ["stress-rotate6", "stress-ring12"])
def test_stress_under_100ms_links(name: str) -> None:
    """Over robot links of 100 ms (the model of `fincoop run --fault delay=100ms`, sim.DelayedSwarm):
    stress-rotate6 jammed for good with right_hand = 0.3, stress-ring12 on its enclosed
    centre slot."""
    from fincoop_net.net.launcher import command_lead_ticks
    from fincoop_net.scenario import with_settings
    from fincoop_net.sim import DelayedSwarm

    base = load(name)
    lead = command_lead_ticks(0.1, base.rate)
    scn = with_settings(base, [f"world.command_lead_ticks={lead}"])
    r = simulate(scn, swarm=DelayedSwarm(scn, round(0.1 * scn.rate), lead, pose_delay=0))
    sm = summarize(scn, r.times, r.positions, r.targets, "simulate", r.headings, r.velocities)
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert sm["settling_time_s"] is not None, name


@pytest.mark.parametrize("name", sorted(STALLS))
def test_stalling_layouts_fail_without_the_remedy(name: str) -> None:
    sm = _run(_without_remedy(load(name)))
    assert sm["contacts"]["robot_robot"] == 0  # stalled, not crashed
    assert sm["settling_time_s"] is None, name


def test_slide_is_the_default_and_validated() -> None:
    assert LawParams().stall_remedy == "slide"
    with pytest.raises(ValueError, match="stall_remedy"):
        LawParams(stall_remedy="left-hand")


def test_slide_drops_the_part_into_the_row_and_turns_right() -> None:
    row = (1.0, 0.0, 1e-9)  # a robot straight ahead (+x), at its buffer
    sx, sy = nd.slide(2.0, 0.0, row, 0.3)
    # right of +x is -y
    assert sx == pytest.approx(0.0, abs=1e-15) and sy == pytest.approx(-2.0 * math.sin(0.3))


def _cut_step(remedy: str):
    p = (0.0, 0.0)
    world_rows = [(0.0, 1.0, 5.0), (0.0, -1.0, 5.0), (1.0, 0.0, 5.0), (-1.0, 0.0, 5.0)]  # far walls
    robot = [(0.3, 0.0, 1e-6)]  # a robot ahead, its buffer nearly reached
    params = LawParams(stall_remedy=remedy)
    return nd.finish(p, 1.0, 0.0, world_rows + robot, 0.02, params, (0.0, 0.0), 1.0, 1)


def test_finish_slides_only_when_on() -> None:
    off, on = _cut_step("none"), _cut_step("right-hand")
    assert off.alpha < nd.STALL_ALPHA and abs(off.v[1]) <= 2e-9 * abs(off.v[0])  # the head-on nudge only
    assert on.v[1] < 0.0 and on.alpha > off.alpha
    ax, ay, s = 0.3, 0.0, 1e-6
    assert ax * (on.x[0]) + ay * on.x[1] < s  # still inside the robot's row


def test_finish_unchanged_when_not_stalled() -> None:
    """A robot row that cuts the step by less than STALL_ALPHA leaves it bit for bit."""
    rows = [(0.0, 1.0, 5.0), (1.0, 0.0, 0.01)]
    a = nd.finish((0.0, 0.0), 1.0, 0.2, rows, 0.02, LawParams(stall_remedy="right-hand"), (0.0, 0.0), 1.0, 1)
    b = nd.finish((0.0, 0.0), 1.0, 0.2, rows, 0.02, LawParams(stall_remedy="none"), (0.0, 0.0), 1.0, 1)
    assert a == b and a.alpha > nd.STALL_ALPHA


# docs/model.md §8, "Room to pass": three robots arriving in a diagonal chain, the middle
# one's slot the far one of the triangle, between the other two. With slots packed only as
# close as the rows allow, its slide was cancelled by the right-hand turn and all three
# stopped off their goals for good.
CHAIN3 = {
    "duration": 60.0,
    "rate": 50.0,
    "robots": {
        "radius": 0.1,
        "initial": [[-2.35, -2.42], [-2.042, -2.432], [-1.641, -2.358]],
        "graph": "path",
        "max_speed": 0.5,
    },
    "target": {"kind": "static", "point": [-0.46, 0.26]},
    "workspace": {"min": [-3.0, -3.0], "max": [3.0, 3.0]},
}


def test_three_robots_in_a_chain_get_past_each_other_to_their_slots() -> None:
    """The automatic formation leaves room to pass (PASS_ROOM_OF_R_EFF): the late robot slides
    between the two already on their slots, safely, and the swarm settles."""
    from fincoop_net.core.controller import PASS_ROOM_OF_R_EFF
    from fincoop_net.scenario import from_dict

    scn = from_dict(CHAIN3, "chain3.toml")
    sm = _run(scn)
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert sm["min_separation"] >= 0.0
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 20.0
    assert sm["tracking_error"]["final"] < 0.01
    # the room is in the slots: every pair at least 2 r + PASS_ROOM_OF_R_EFF r apart
    d = np.array(scn.formation)
    gaps = [np.linalg.norm(d[i] - d[j]) for i in range(3) for j in range(i + 1, 3)]
    assert min(gaps) >= (2.0 + PASS_ROOM_OF_R_EFF) * CHAIN3["robots"]["radius"]


def test_the_dense_crossing_layouts_load_clean() -> None:
    """scripts/dense_crossings.py (docs/model.md §8, "Dense crossings"): every layout is a valid
    scenario with no warning (starts apart and inside, slots reachable), each robot's offset
    across the arena for the given formations."""
    from fincoop_net.scenario import from_dict
    from tests.helpers import load_file

    dense = load_file("scripts/dense_crossings.py")
    for kind, n, uni in dense.LAYOUTS:
        d = dense.layout(kind, n, uni)
        scn = from_dict(d, d["name"] + ".toml")
        assert scn.n == n and not scn.warnings, (d["name"], scn.warnings)
        assert scn.kinematics == ("unicycle" if uni else "single-integrator")
        if kind != "close":
            moves = np.hypot(*(np.array(scn.formation) - np.array(scn.initial)).T)
            assert moves.min() > 1.0, d["name"]  # every robot crosses
