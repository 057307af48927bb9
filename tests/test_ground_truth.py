"""The world is ground truth: a forged command burst into a live run (issue 23).

A plain Zenoh session joins ``fincoop run paper-ring5 --listen`` and publishes, for 2 s, the
command ``{type: "cmd", id: 3, k: <current tick>, a: 0, b: -5}`` on robot 3's cmd key: ten
times the robot's speed limit, straight at an obstacle. The world clamps it to the limit,
refuses the second command of a tick, judges contacts from its own bodies, and the summary's
verdict names what happened.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import msgpack
import pytest
from helpers import LiveRun

from fincoop_net.net import messages as m
from fincoop_net.scenario import load

pytestmark = pytest.mark.net

SW = "paper-ring5"


def _burst(live: LiveRun, seconds: float) -> int:
    """The issue's forged commands on robot 3's cmd key, every millisecond, after one NaN
    command: the message as a hand-written msgpack map (ints for the velocity, as a plain
    script would send it)."""
    key = m.cmd_key(SW, 3)
    nan = {
        "v": m.SCHEMA_VERSION,
        "type": "cmd",
        "swarm": SW,
        "id": 3,
        "k": live.newest,
        "a": math.nan,
        "b": 0.0,
    }
    live.put(key, msgpack.packb(nan))
    end, sent = time.monotonic() + seconds, 1
    while time.monotonic() < end:
        d = {"v": m.SCHEMA_VERSION, "type": "cmd", "swarm": SW, "id": 3, "k": live.newest, "a": 0, "b": -5}
        live.put(key, msgpack.packb(d))
        sent += 1
        time.sleep(0.001)
    return sent


@pytest.mark.paced
def test_a_forged_command_burst_is_clamped_refused_and_judged_by_the_world(tmp_path):
    limit = load(SW).params.max_speed
    with LiveRun(tmp_path, "--duration", "6.0") as live:
        live.wait_tick(100)
        sent = _burst(live, 2.0)
        rc, err = live.finish()
    s = live.summary()
    assert sent > 100
    # the world's own bodies: no contact, nobody outside the workspace, no body faster than its limit
    assert s["judged_by"] == "world", s.get("judged_by")
    assert s["judged_ticks"] == s["ticks"] == 600
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert s["outside_workspace"] == 0
    assert s["collisions"] == 0
    assert s["peak_speed"] <= limit * (1 + 1e-9), s["peak_speed"]
    # what it did with the forged commands, counted for robot 3 alone
    clamped, refused = s["commands_clamped"], s["commands_refused"]
    assert clamped["total"] + refused["total"] > 0, (clamped, refused)
    assert set(clamped["by_robot"]) | set(refused["by_robot"]) == {"3"}
    assert sum(refused["by_reason"].values()) == refused["total"]
    assert refused["by_reason"].get("non_finite") == 1  # the one NaN command
    assert sum(clamped["by_reason"].values()) == clamped["total"]
    # the run ran every tick; the verdict names the forged commands
    assert s["completed"] is True and s["recorded_ticks"] == 601
    assert s["verdict"] == "degraded", (s["verdict"], s["verdict_reasons"])
    assert any("commands" in r and "robot 3" in r for r in s["verdict_reasons"]), s["verdict_reasons"]
    assert rc == 0, err[-2000:]


def test_a_lockstep_run_is_clean_judged_by_the_world_and_keeps_the_contract(tmp_path):
    from helpers import load_file

    problems = load_file("scripts/contract.py").problems
    out = tmp_path / "run"
    args = [SW, "--mode", "lockstep", "--duration", "2", "--out", str(out), "--no-plot", "--no-progress"]
    p = subprocess.run([sys.executable, "-m", "fincoop_net", "run", *args], capture_output=True, timeout=120)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert problems(out) == []
    assert (s["verdict"], s["verdict_reasons"], s["completed"]) == ("clean", [], True)
    assert s["judged_by"] == "world" and s["judged_ticks"] == s["planned_ticks"] == 200
    assert s["commands_clamped"]["total"] == s["commands_refused"]["total"] == 0
    assert "verdict" in p.stdout.decode()  # the run table shows it
