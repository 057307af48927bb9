"""The robot-tick profile of ``fincoop bench --profile`` (fincoop_net/bench/profile.py).

Not a speed test: it checks that the in-process profile drives the real robot and world
loops through every message of a tick (the same floats as ``simulate``), counts the
messages, and that the live profile reads every role's threads from /proc.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from fincoop_net.bench.profile import live_profile, split_profile, tick_profile
from fincoop_net.cli import app
from fincoop_net.scenario import load, with_overrides
from fincoop_net.sim import Swarm


def test_in_process_ticks_are_simulate_bit_for_bit():
    """Each robot acts on pose k with its neighbours' states of tick k (the newest <= k), as
    lockstep does: after the ticks the world's bodies are where simulate puts them."""
    scn = with_overrides(load("lemniscate-ring8"), robots=12, duration=1.0)
    res = tick_profile(scn, ticks=6, warm=3, profile=False)
    assert res["rejected"] == 0
    swarm = Swarm(scn)
    # the world applies tick k's commands at the clock's tick k+1: after 9 ticks, 8 applied
    for _ in range(res["world_k"]):
        swarm.step()
    assert res["world_k"] == 8
    assert np.array_equal(np.array(res["poses"]), swarm.poses)


def test_in_process_counts_one_pose_command_and_state_per_robot_tick():
    scn = with_overrides(load("lemniscate-ring8"), robots=10, duration=1.0)
    res = tick_profile(scn, ticks=5, warm=2, profile=False)
    msgs = res["messages"]
    for kind in ("pose", "cmd", "state"):
        assert msgs[kind]["per_robot_tick"] == pytest.approx(1.0)
        assert msgs[kind]["mean_bytes"] > 20
    assert msgs["frame"]["per_robot_tick"] == pytest.approx(1 / 10)  # one frame a tick for all
    assert res["us_per_robot_tick"]["robot"] > 0 and res["us_per_robot_tick"]["world"] > 0


def test_split_sums_to_the_unprofiled_total():
    scn = with_overrides(load("lemniscate-ring8"), robots=8, duration=1.0)
    res = split_profile(scn, ticks=4, warm=2)
    for side in ("robot", "world"):
        cats = res[f"{side}_categories_us"]
        assert "bus (not in a run)" not in cats
        assert sum(cats.values()) == pytest.approx(res["us_per_robot_tick"][side])
    assert res["robot_categories_us"]["law"] > 0  # the law is found by its files


def test_bench_profile_prints_the_split_and_the_messages():
    r = CliRunner().invoke(app, ["bench", "--profile", "--no-runtime", "-n", "8"])
    assert r.exit_code == 0, r.output
    assert "CPU per robot-tick" in r.output
    assert "pose   1.000" in r.output and "state  1.000" in r.output


@pytest.mark.net
@pytest.mark.paced
def test_live_profile_reads_every_role(tmp_path):
    res = live_profile("paper-ring5", 3, 20.0, 3.0, tmp_path / "run")
    assert "error" not in res, res
    roles = res["per_robot_tick"]
    assert set(roles) == {"launcher", "robot", "world", "monitor", "clock"}
    assert res["processes"]["robot"] == 3
    assert roles["robot"]["cpu_us"] > 0 and roles["robot"]["python_wakeups"] > 0
    assert res["cpu_us_per_robot_tick"] == pytest.approx(sum(d["cpu_us"] for d in roles.values()))
