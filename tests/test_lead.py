"""Commands planned ahead over a slow link (docs/model.md §10, "Command lead"): the robot
predicts its own pose at the tick its command will be applied, the plant applies each
command only at its tick and only where it was planned for, the robot rows come from the
sensed snapshot's pair of positions. Unit tests without the network, the deterministic
delayed-link model (sim.DelayedSwarm), and one realtime run over shaped links."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fincoop_net.core import bodies
from fincoop_net.core.agent import tick_of
from fincoop_net.core.controller import PREDICTION_TOL_OF_R, Command, Controller, same_pose
from fincoop_net.net import messages as m
from fincoop_net.net.launcher import command_lead_ticks
from fincoop_net.plant import BuiltinPlant, count_contacts
from fincoop_net.scenario import ScenarioError, load, with_overrides, with_settings
from fincoop_net.sim import DelayedSwarm, simulate
from fincoop_net.summary import summarize

UNICYCLE = ("robots.kinematics=unicycle", "robots.max_turn_rate=3.0")


@pytest.mark.parametrize("settings", [(), UNICYCLE])
def test_prediction_is_what_the_plant_does(settings):
    """predict() moves the pose with the commands sent, exactly as the plant will (the same
    floats), and skips a command planned for another pose (the plant stops the body)."""
    scn = with_settings(load("paper-ring5"), ["world.command_lead_ticks=4", *settings])
    ctrl = Controller.from_scenario(scn, 0, lead_ticks=4)
    plant = BuiltinPlant(scn)
    pose0 = plant.pose(0)
    p = pose0
    for k, (a, b) in enumerate([(0.3, 0.1), (0.2, -0.4), (0.5, 0.0), (-0.1, 0.2)]):
        ctrl.sent[k] = Command(k, a, b, p)
        p = bodies.advance(p, a, b, scn.dt, ctrl.body.kinematics == "unicycle")
    cmds = np.zeros((scn.n, 2))
    for k in range(4):
        cmds[0] = (ctrl.sent[k].a, ctrl.sent[k].b)
        plant.apply(cmds, scn.dt)
    assert ctrl.predict(pose0, 0) == plant.pose(0)
    # a command planned for a pose the body is not at: the plant stops it, and so does predict
    ctrl.sent[1] = Command(1, 0.2, -0.4, (9.0, 9.0, 0.0))
    moved = bodies.advance(pose0, 0.3, 0.1, scn.dt, ctrl.body.kinematics == "unicycle")
    # ... and the commands after it were planned for a chain the body is no longer on
    assert ctrl.predict(pose0, 0) == moved


def test_same_pose_tolerance():
    scn = with_settings(load("unicycle-ring5"), [])
    body = Controller.from_scenario(scn, 0).body
    tol = PREDICTION_TOL_OF_R * body.radius
    p = (1.0, 2.0, 0.5)
    assert same_pose(body, p, p)
    assert same_pose(body, p, (1.0 + 0.9 * tol, 2.0, 0.5))
    assert not same_pose(body, p, (1.0 + 1.1 * tol, 2.0, 0.5))
    # a heading off by d moves the control point by about l d
    d = 1.1 * tol / body.l
    assert not same_pose(body, p, (1.0, 2.0, 0.5 + d))
    assert same_pose(body, (0, 0, math.pi - 1e-9), (0, 0, -math.pi + 1e-9))  # wrapped


def test_a_command_carries_the_pose_it_was_planned_for():
    scn = with_settings(load("paper-ring5"), ["world.command_lead_ticks=3"])
    ctrl = Controller.from_scenario(scn, 1, lead_ticks=3)
    pose = (float(scn.initial[1][0]), float(scn.initial[1][1]), 0.0)
    cmd, _ = ctrl.command(tick_of(scn, 3), {}, pose, 0)
    assert cmd.k == 3 and cmd.at == pose  # nothing sent before: the body stays put until tick 3
    assert ctrl.sent[3] is cmd
    wire = m.decode_cmd(m.encode_cmd(m.CmdMsg("s", 1, cmd.k, cmd.a, cmd.b, cmd.at)), 1, "s")
    assert wire.at == cmd.at and wire.k == 3
    plain = m.decode_cmd(m.encode_cmd(m.CmdMsg("s", 1, 0, 0.1, 0.2)), 1, "s")
    assert plain.at is None


@pytest.mark.parametrize("bad", [[1.0, 2.0], "xy", [1.0, float("nan"), 0.0], [1.0, 2.0, None]])
def test_a_malformed_at_is_rejected(bad):
    import msgpack

    d = {"v": m.SCHEMA_VERSION, "type": "cmd", "swarm": "s", "id": 0, "k": 1, "a": 0.0, "b": 0.0, "at": bad}
    with pytest.raises(m.BadMessage):
        m.decode_cmd(msgpack.packb(d), 0, "s")


def test_lead_and_hold_do_not_mix():
    with pytest.raises(ScenarioError, match="world.command_lead_ticks"):
        with_settings(load("paper-ring5"), ["world.command_lead_ticks=3", "world.max_command_age_ticks=2"])


def _delayed(name: str, delay_s: float, drop: frozenset = frozenset(), settings=()):
    base = with_settings(load(name), list(settings))
    d = round(delay_s * base.rate)
    lead = math.ceil((2 * delay_s + 0.02) * base.rate) + 1
    scn = with_settings(base, [f"world.command_lead_ticks={lead}"])
    sw = DelayedSwarm(scn, d, lead, drop)
    res = simulate(scn, swarm=sw)
    s = summarize(scn, res.times, res.positions, res.targets, "simulate", headings=res.headings)
    return scn, sw, res, s


@pytest.mark.parametrize("name", ["paper-ring5", "static-complete6", "formation-square4"])
def test_100ms_links_are_safe_and_settle(name):
    """The model of `--fault delay=100ms`: no contact, every command applied where planned
    (no misprediction without losses), and the swarm settles (with the lead's buffers the
    hold of the same delay left static-complete6 and formation-square4 stuck)."""
    scn, sw, _, s = _delayed(name, 0.1)
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["min_separation"] >= 0.0
    assert sw.mispredicted == 0 and sw.stopped == 0
    assert s["settling_time_s"] is not None and s["settling_time_s"] < scn.duration


def test_lost_commands_stop_the_robot_and_the_prediction_recovers():
    """Commands lost on the way: the plant stops the robot at their ticks and refuses the
    ones planned on top of them (mispredicted), the robot re-plans from the poses it then
    gets -- at most one lead of refusals per loss -- and nothing touches."""
    lead = math.ceil((2 * 0.1 + 0.02) * 100) + 1
    drop = frozenset((i, k) for i in range(5) for k in range(300 + 37 * i, 2500, 401))
    scn, sw, _, s = _delayed("paper-ring5", 0.1, drop)
    assert sw.stopped >= len(drop)
    assert 0 < sw.mispredicted <= lead * len(drop)
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["min_separation"] >= 0.0
    assert s["tracking_error"]["final"] < 0.01


def test_the_delayed_model_without_delay_is_the_swarm():
    """DelayedSwarm with no delay and a one-tick lead is a plain closed loop: it tracks as
    simulate does (the same law, one tick of planning ahead). 15 s of the scenario's 40: the
    swarm has settled by ~8 s, and tracking at the end is what is compared (2.4e-5 both)."""
    scn = with_overrides(load("paper-ring5"), duration=15.0)
    plain = simulate(scn)
    scn1 = with_settings(scn, ["world.command_lead_ticks=1"])
    sw = DelayedSwarm(scn1, 0, 1)
    res = simulate(scn1, swarm=sw)
    assert res.tracking_error[-1] < 1e-3 and plain.tracking_error[-1] < 1e-3
    assert count_contacts(res.positions, scn1)["robot_robot"] == 0


@pytest.mark.net
@pytest.mark.realtime
def test_realtime_100ms_delay_plans_ahead(tmp_path):
    """`fincoop run --fault delay=100ms` on the default scenario: the launcher sets the lead,
    the world applies planned commands, nothing touches, and the swarm gets through the
    obstacles (with the hold it stayed stuck below them, tracking error ~1.2 m)."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "fincoop_net", "run", "paper-ring5", "--duration", "14",
           "--fault", "delay=100ms", "--out", str(out), "--no-plot"]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-2000:]
    scn = load(str(out / "scenario.toml"))
    assert scn.command_lead_ticks == command_lead_ticks(0.1, scn.rate)
    s = json.loads((out / "summary.json").read_text())
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["min_separation"] >= 0.0
    ticks = s["ticks"] * s["robots"]
    assert s["world"]["stopped"] < 0.2 * ticks, s["world"]
    assert s["tracking_error"]["final"] < 0.1, s["tracking_error"]
    # a plan's state may be far from the one before it, never "unreachable": nothing rejected
    assert s["messages"]["rejected"] == 0, s["messages"]


def test_a_robot_counts_as_skipped_only_the_ticks_it_could_have_planned():
    """With a command lead L a robot's first command is for tick L (from pose 0): the ticks
    before it are no skip, whichever pose it first acts on. A robot that first acted on pose
    1 (a loaded host) was counted L + 1 skipped ticks, where its records miss one: the delay
    run's missed_ticks exceeded its records' missing by 23 = L."""
    from fincoop_net.net.robot_step import ticks_skipped

    lead = command_lead_ticks(0.2, 100.0)
    assert [ticks_skipped(0, lead + j, lead) for j in range(3)] == [0, 1, 2]  # first act on pose j
    assert ticks_skipped(0, 3, 0) == 3 and ticks_skipped(0, 0, 0) == 0  # no lead: from tick 0
    assert ticks_skipped(40, 40, lead) == 0 and ticks_skipped(40, 43, lead) == 3  # later: the gap
    assert ticks_skipped(501, 943, lead) == 442  # a robot restarted at tick 501


def test_fincoop_run_plans_for_one_crossing_of_the_shaped_link():
    """`--fault delay=D` shapes what a robot sends, not the poses: a command lands D after
    its pose (the lead is D + 20 ms of jitter, and one tick), whatever the rate's rounding."""
    assert command_lead_ticks(0.1, 100.0) == 13
    assert command_lead_ticks(0.1, 50.0) == 7  # (0.1 + 0.02) * 50 = 6.000000000000001
    assert command_lead_ticks(0.1, 20.0) == 4
    assert command_lead_ticks(0.0, 100.0) == 3


def _slot_gap(scn) -> float:
    d = np.array(scn.formation)
    return float(min(np.linalg.norm(a - b) for i, a in enumerate(d) for b in d[i + 1 :]))


def test_a_delayed_run_keeps_the_automatic_formation_where_it_holds_the_snapshot_rows():
    """The snapshot's rows on slots moving at the target's speed fit in half the pass room:
    the formation is the one of the run without delay (widening it by v_max L dt had the
    search find other slots: stress seed 1 settled at 39.6 s against 9.15 s). Where they do
    not (lemniscate-ring8's target at 0.47 m/s), the slots are wider apart."""
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.scenario import from_dict

    cases = ((load("paper-ring5"), True), (from_dict(layout(1)), True), (load("lemniscate-ring8"), False))
    for base, same in cases:
        scn = with_settings(base, [f"world.command_lead_ticks={command_lead_ticks(0.1, base.rate)}"])
        if same:
            assert scn.formation == base.formation, base.name
        else:
            assert _slot_gap(scn) > _slot_gap(base) + 0.05, base.name
