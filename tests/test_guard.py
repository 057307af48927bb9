"""The plant enforces the bodies' limits and judges from its own bodies; the summary's verdict.

No network: the plant's guard and judge, the judge message's codec, and the one composer
of summary.json with the verdict it derives (docs/plant.md, docs/summary.md).
"""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fincoop_net.engine import make_plant
from fincoop_net.net import messages as m
from fincoop_net.plant import BuiltinPlant
from fincoop_net.scenario import load
from fincoop_net.summary import Judge, read_summary, update_summary
from fincoop_net.verdict import judge_run


def _poses(plant) -> np.ndarray:
    return plant.poses().copy()


def test_a_command_beyond_the_speed_limit_is_clamped_and_counted():
    scn = load("paper-ring5")
    vmax = scn.params.max_speed
    plant = BuiltinPlant(scn)
    before = _poses(plant)
    cmds = np.zeros((scn.n, 2))
    cmds[3] = (0.0, -5.0)  # ten times the limit
    cmds[1] = (0.3, 0.4)  # exactly the limit: applied as sent
    plant.apply(cmds, scn.dt)
    assert plant.applied[3].tolist() == pytest.approx([0.0, -vmax])
    assert plant.applied[1].tolist() == [0.3, 0.4]
    moved = np.hypot(*(plant.poses()[:, :2] - before[:, :2]).T) / scn.dt
    assert moved[3] == pytest.approx(vmax) and moved.max() <= vmax * (1 + 1e-9)
    counts = plant.guard.counts.figures()
    assert counts["commands_clamped"] == {"total": 1, "by_reason": {"speed": 1}, "by_robot": {"3": 1}}
    assert counts["commands_refused"]["total"] == 0


def test_a_unicycle_command_is_scaled_to_both_limits_by_one_factor():
    scn = load("unicycle-ring5")
    plant = make_plant(scn)
    cmds = np.zeros((scn.n, 2))
    cmds[0] = (0.2, 30.0)  # only the turn rate is over (3 rad/s): both scale by 1/10
    cmds[2] = (-4.0, 0.0)
    plant.apply(cmds, scn.dt)
    assert plant.applied[0].tolist() == pytest.approx([0.02, 3.0])
    assert plant.applied[2].tolist() == pytest.approx([-0.5, 0.0])
    c = plant.guard.counts.figures()["commands_clamped"]
    assert c["by_reason"] == {"speed": 1, "turn_rate": 1} and c["by_robot"] == {"0": 1, "2": 1}


def test_a_non_finite_command_is_refused_and_the_body_stays():
    scn = load("paper-ring5")
    plant = BuiltinPlant(scn)
    before = _poses(plant)
    cmds = np.zeros((scn.n, 2))
    cmds[2] = (math.nan, 0.1)
    cmds[4] = (math.inf, 0.0)
    plant.apply(cmds, scn.dt)
    assert np.array_equal(plant.poses()[[2, 4]], before[[2, 4]])
    assert plant.guard.counts.figures()["commands_refused"]["by_reason"] == {"non_finite": 2}


def test_a_step_into_an_obstacle_or_out_of_the_workspace_stops_the_body():
    scn = load("paper-ring5")
    plant = BuiltinPlant(scn)
    (ox, oy), rho = scn.obstacles[0].center, scn.obstacles[0].radius
    x0 = scn.workspace.max[0] - scn.radius - 1e-3
    # put two bodies where one step at the limit crosses: beside an obstacle, at the wall
    plant._c[0] = (ox + rho + scn.radius + 1e-3, oy)
    plant._c[1] = (x0, 0.5)
    before = _poses(plant)
    cmds = np.zeros((scn.n, 2))
    cmds[0] = (-0.5, 0.0)  # into the obstacle
    cmds[1] = (0.5, 0.0)  # across the wall
    cmds[2] = (0.1, 0.0)  # harmless: it moves
    plant.apply(cmds, scn.dt)
    after = plant.poses()
    assert np.array_equal(after[[0, 1]], before[[0, 1]])
    assert after[2, 0] > before[2, 0]
    assert plant.applied[[0, 1]].tolist() == [[0.0, 0.0], [0.0, 0.0]]
    assert plant.guard.counts.figures()["commands_refused"] == {
        "total": 2,
        "by_reason": {"contact": 2},
        "by_robot": {"0": 1, "1": 1},
    }


def test_two_disk_bodies_driven_into_each_other_stop_short():
    scn = load("paper-ring5")
    assert scn.body == "disk"
    plant = BuiltinPlant(scn)
    r = scn.radius
    plant._c[0], plant._c[1] = (-1.0, 2.0), (-1.0 + 2 * r + 0.006, 2.0)  # one step each would overlap
    cmds = np.zeros((scn.n, 2))
    cmds[0], cmds[1] = (0.5, 0.0), (-0.5, 0.0)
    plant.apply(cmds, scn.dt)
    p = plant.poses()
    assert np.hypot(*(p[0, :2] - p[1, :2])) >= 2 * r
    assert plant.guard.counts.figures()["commands_refused"]["by_reason"] == {"contact": 1}


def test_the_judge_counts_from_the_bodies_and_a_body_outside_is_a_wall_contact():
    scn = load("paper-ring5")
    judge = Judge(scn)
    plant = BuiltinPlant(scn)
    p = plant.poses()
    judge.add(0, p)
    out = p.copy()
    out[3, :2] = (0.43, scn.workspace.min[1] - 0.5)  # far outside
    judge.add(1, out, np.array([[0.0, 0.0]] * 4 + [[0.0, -0.5]]))
    f = judge.figures()
    assert f["judged_ticks"] == 1
    assert f["outside_workspace"] == 1
    assert f["contacts"]["wall"] == 1 and f["contacts"]["robot_obstacle"] == 0
    assert f["min_clearance"] > 0 and f["peak_speed"] == 0.5


def test_the_judge_agrees_with_summarize_over_a_simulated_run():
    from fincoop_net.scenario import with_overrides
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = with_overrides(load("paper-ring5"), duration=3.0)
    res = simulate(scn)
    s = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities[:-1])
    judge = Judge(scn)  # the same bodies (single integrators: centre = control point), tick by tick
    for k in range(scn.ticks + 1):
        poses = np.concatenate([res.positions[k], res.headings[k][:, None]], axis=1)
        judge.add(k, poses, None if k == 0 else res.velocities[k - 1])
    f = judge.figures()
    assert f["judged_ticks"] == scn.ticks
    assert f["contacts"] == s["contacts"] and f["collisions"] == s["collisions"]
    assert f["outside_workspace"] == s["outside_workspace"] == 0
    assert f["min_clearance"] == s["min_clearance"]
    assert f["min_separation"] == s["min_separation"]
    assert f["peak_speed"] == s["peak_speed"]


def test_the_judge_message_round_trips_and_junk_is_rejected():
    j = m.JudgeMsg(
        "sw", 600, True, (0, 1, 2), 3, 4, 0.01, None, 0.5, None,
        {"speed": 5}, {3: 5}, {"conflict": 7, "contact": 1}, {3: 8},
    )  # fmt: skip
    assert m.decode_judge(m.encode_judge(j), "sw", 5) == j
    good = msgpack.unpackb(m.encode_judge(j))
    for bad, why in (
        ({"clamped": {"warp": 1}}, "unknown reason"),
        ({"refused_by": {"9": 1}}, "outside 0..4"),
        ({"contacts": [0, -1, 0]}, "contacts"),
        ({"final": 1}, "final"),
        ({"min_clearance": float("nan")}, "not finite"),
        ({"k": -3}, "k:"),
    ):
        with pytest.raises(m.BadMessage, match=why):
            m.decode_judge(msgpack.packb(good | bad), "sw", 5)
    with pytest.raises(m.BadMessage):
        m.decode_judge(b"\x00junk", "sw", 5)


_GOOD_JUDGE = msgpack.unpackb(
    m.encode_judge(m.JudgeMsg("sw", 9, False, (0, 0, 0), 0, 0, 0.1, 0.2, 0.5, None, {"speed": 1}, {3: 1}))
)


def _clean_run() -> dict:
    return {
        "mode": "lockstep",
        "robots": 5,
        "ticks": 600,
        "planned_ticks": 600,
        "recorded_ticks": 601,
        "stop_reason": "done",
        "contacts": {"robot_obstacle": 0, "robot_robot": 0, "wall": 0},
        "collisions": 0,
        "outside_workspace": 0,
        "judged_by": "world",
        "judged_ticks": 600,
        "commands_clamped": {"total": 0, "by_reason": {}, "by_robot": {}},
        "commands_refused": {"total": 0, "by_reason": {}, "by_robot": {}},
        "messages": {"robots_reporting": 5},
        "world": {"stopped": 0, "published": 10},
    }


@pytest.mark.parametrize(
    ("change", "verdict", "completed", "words"),
    [
        ({}, "clean", True, None),
        ({"stop_reason": "robot 3 (pid 9) died"}, "failed", False, "did not reach its end"),
        ({"recorded_ticks": 590, "ticks": 600}, "degraded", False, "11 of 601 ticks not recorded"),
        ({"judged_ticks": 300}, "degraded", False, "judged ticks 0..300"),
        ({"outside_workspace": 92}, "failed", True, "outside the workspace"),
        ({"contacts": {"robot_obstacle": 4, "robot_robot": 0, "wall": 0}}, "failed", True, "4 robot-ticks"),
        (
            {"commands_refused": {"total": 3, "by_reason": {"conflict": 3}, "by_robot": {"3": 3}}},
            "degraded",
            True,
            "robot 3: 3",
        ),
        ({"missing_in_records": 7}, "degraded", True, "without the robot's state"),
        ({"missed_ticks": 2}, "degraded", True, "did not act on"),
        ({"world": {"stopped": 5, "published": 1}}, "degraded", True, "stopped a body"),
        ({"messages": {"robots_reporting": 4}}, "degraded", True, "1 of 5 robots"),
        ({"stop_reason": None}, "failed", False, "its monitor wrote no summary"),
        ({"judged_by": "records"}, "degraded", True, "judgement did not reach"),
    ],
)
def test_the_verdict_names_what_went_wrong(change, verdict, completed, words):
    v = judge_run(_clean_run() | change)
    assert v["verdict"] == verdict and v["completed"] is completed, v
    if words is None:
        assert v["verdict_reasons"] == []
    else:
        assert any(words in r for r in v["verdict_reasons"]), v["verdict_reasons"]


def test_the_composer_merges_and_derives_the_verdict_again(tmp_path):
    s = update_summary(tmp_path, **_clean_run())
    assert s["verdict"] == "clean" and s["completed"] is True
    # the launcher names the first failure: completed and the verdict follow
    s = update_summary(tmp_path, stop_reason="clock (pid 7) died: killed by SIGKILL")
    assert s["completed"] is False and s["verdict"] == "failed"
    assert read_summary(tmp_path) == s and s["planned_ticks"] == 600


def test_fincoop_run_fails_on_a_failed_verdict(tmp_path):
    from fincoop_net.net import RoleResult
    from fincoop_net.net.launcher import _judged

    update_summary(tmp_path, **_clean_run())
    ok = RoleResult(0, "run complete")
    assert _judged(tmp_path, ok) is ok
    update_summary(tmp_path, outside_workspace=92)
    r = _judged(tmp_path, ok)
    assert r.code != 0 and r.reason.startswith("run failed: 92 robot-ticks with a body outside")


def _contacts_by_hand(c: np.ndarray, scn) -> tuple[int, int, int]:
    """One instant's contacts as a plain loop over bodies judges them."""
    r, ob, rb, wa = scn.radius, 0, 0, 0
    lo, hi = scn.workspace.min, scn.workspace.max
    for i, (x, y) in enumerate(c):
        ob += any(math.hypot(x - o.center[0], y - o.center[1]) - o.radius - r < 0 for o in scn.obstacles)
        rb += scn.body == "disk" and any(
            j != i and math.hypot(x - c[j][0], y - c[j][1]) < 2 * r for j in range(len(c))
        )
        wa += x - r < lo[0] or y - r < lo[1] or x + r > hi[0] or y + r > hi[1]
    return ob, rb, wa


@pytest.mark.parametrize("name", ["paper-ring5", "stress-dense30", "paper-points5"])
def test_the_vectorised_contact_judge_is_the_plain_one(name):
    from fincoop_net.plant import count_contacts

    scn = load(name)
    rng = np.random.default_rng(7)
    lo, hi = np.array(scn.workspace.min) - 0.3, np.array(scn.workspace.max) + 0.3
    frames = rng.uniform(lo, hi, size=(60, scn.n, 2))
    frames[rng.uniform(size=frames.shape[:2]) < 0.05] = np.nan  # no pose: skipped
    want = np.zeros(3, dtype=int)
    for f in frames:
        want += _contacts_by_hand(f[np.isfinite(f).all(axis=1)], scn)
    got = count_contacts(frames, scn)
    assert (got["robot_obstacle"], got["robot_robot"], got["wall"]) == tuple(want)
    assert want[2] > 0 and (want[0] > 0 or not scn.obstacles) and (want[1] > 0 or scn.body != "disk")


def test_the_guard_judges_a_few_bodies_in_floats_as_it_judges_many_in_arrays(monkeypatch):
    import fincoop_net.plant as plant_mod
    from fincoop_net.plant import Guard

    scn = load("paper-ring5")
    rng = np.random.default_rng(3)
    lo, hi = np.array(scn.workspace.min) - 0.2, np.array(scn.workspace.max) + 0.2
    results = {}
    for small in (True, False):
        monkeypatch.setattr(plant_mod, "SMALL_N", 10**6 if small else 0)
        guard, got = Guard(scn), []
        rng = np.random.default_rng(3)
        for _ in range(300):
            before = np.concatenate([rng.uniform(lo, hi, (scn.n, 2)), np.zeros((scn.n, 1))], axis=1)
            after = before + np.concatenate([rng.normal(0, 0.15, (scn.n, 2)), np.zeros((scn.n, 1))], axis=1)
            got.append(guard.unsafe(before.tolist(), after.tolist()))
        results[small] = got
    assert results[True] == results[False]
    assert sum(map(len, results[True])) > 50  # the trials did refuse steps


_ANY = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(), st.text(max_size=20),
    st.lists(st.integers(-5, 5), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(-(2**63), 2**64 - 1), max_size=3),
)  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=200), st.dictionaries(st.sampled_from(sorted(_GOOD_JUDGE)), _ANY, max_size=4))
def test_the_judge_decoder_raises_bad_message_and_nothing_else(junk, change):
    for payload in (junk, msgpack.packb(_GOOD_JUDGE | change)):
        try:
            j = m.decode_judge(payload, "sw", 5)
        except m.BadMessage:
            continue
        assert j.k >= 0 and all(c >= 0 for c in j.contacts)


def test_a_plants_judge_message_carries_its_figures_and_counts():
    scn = load("paper-ring5")
    plant = BuiltinPlant(scn)
    judge = Judge(scn)
    judge.add(0, plant.poses())
    cmds = np.zeros((scn.n, 2))
    cmds[2] = (0.0, -5.0)
    plant.apply(cmds, scn.dt)
    judge.add(1, plant.poses(), plant.applied)
    j = m.judge_message("sw", 1, True, judge.figures(), plant.guard.counts.figures(), scn.n)
    assert m.decode_judge(m.encode_judge(j), "sw", scn.n) == j
    assert (j.k, j.final, j.contacts, j.outside) == (1, True, (0, 0, 0), 0)
    assert j.peak_speed == pytest.approx(scn.params.max_speed)
    assert (j.clamped, j.clamped_by, j.refused) == ({"speed": 1}, {2: 1}, {})
