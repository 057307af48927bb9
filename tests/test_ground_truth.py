"""The world is ground truth: a forged command burst into a live run (issue 23).

A plain Zenoh session joins ``fincoop run paper-ring5 --listen`` and publishes, for 2 s, the
command ``{type: "cmd", id: 3, k: <current tick>, a: 0, b: -5}`` on robot 3's cmd key: ten
times the robot's speed limit, straight at an obstacle. The world clamps it to the limit,
refuses the second command of a tick, judges contacts from its own bodies, and the summary's
verdict names what happened.
"""

from __future__ import annotations

import contextlib
import json
import math
import subprocess
import sys
import time

import msgpack
import pytest
import zenoh

from fincoop_net.net import messages as m
from fincoop_net.net.session import free_port, loopback_endpoint, make_config, open_session
from fincoop_net.scenario import load

pytestmark = pytest.mark.net

SW = "paper-ring5"


class _Live:
    """``fincoop run`` on its own router port, and a plain session of our own on it."""

    def __init__(self, tmp_path, duration: float, *extra: str) -> None:
        self.port = free_port()
        self.out = tmp_path / "run"
        args = [SW, "--duration", str(duration), "--out", str(self.out), "--no-plot", "--no-progress"]
        args += ["--listen", loopback_endpoint(self.port), *extra]
        cmd = [sys.executable, "-m", "fincoop_net", "run", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.newest = -1

    def __enter__(self):
        self.session = open_session(make_config("client", connect=[loopback_endpoint(self.port)]), 20)
        s = self.session.__enter__()

        def on_tick(sample):
            with contextlib.suppress(m.BadMessage):
                self.newest = max(self.newest, m.decode_tick(sample.payload.to_bytes(), SW).k)

        self.sub = s.declare_subscriber(m.clock_key(SW), on_tick, allowed_origin=zenoh.Locality.REMOTE)
        return self

    def wait_tick(self, k: int, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while self.newest < k:
            assert time.monotonic() < deadline and self.proc.poll() is None, "the run did not get there"
            time.sleep(0.002)

    def finish(self, timeout: float = 90) -> tuple[int, dict, str]:
        self.sub.undeclare()
        _, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, json.loads((self.out / "summary.json").read_text()), err.decode()

    def __exit__(self, *exc):
        with contextlib.suppress(Exception):
            self.session.__exit__(None, None, None)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _burst(live: _Live, seconds: float) -> int:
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
    live.session.put(key, msgpack.packb(nan), congestion_control=zenoh.CongestionControl.BLOCK)
    end, sent = time.monotonic() + seconds, 1
    while time.monotonic() < end:
        d = {"v": m.SCHEMA_VERSION, "type": "cmd", "swarm": SW, "id": 3, "k": live.newest, "a": 0, "b": -5}
        live.session.put(key, msgpack.packb(d), congestion_control=zenoh.CongestionControl.BLOCK)
        sent += 1
        time.sleep(0.001)
    return sent


def test_a_forged_command_burst_is_clamped_refused_and_judged_by_the_world(tmp_path):
    limit = load(SW).params.max_speed
    with _Live(tmp_path, 6.0) as live:
        live.wait_tick(100)
        sent = _burst(live, 2.0)
        rc, s, err = live.finish()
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
