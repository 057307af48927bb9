"""The example hardware bridge (deploy/bridge_example.py) against a fake fleet.

`fincoop run --plant external` starts the clock, the monitor and the robot processes with no
plant; the bridge joins on the run's --listen endpoint, reads poses from a fake motion-
capture system and drives fake differential-drive robots that move in real time under the
commands they are given (and record them). The swarm must track the target through it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest
from helpers import load_file

from fincoop_net.core.bodies import integrate_unicycle
from fincoop_net.net.session import free_port, loopback_endpoint, make_config

pytestmark = pytest.mark.net

SCENARIO = """
name = "bridge3"
duration = 6.0
rate = 20.0
[robots]
radius = 0.1
initial = [[-1.0, -1.0], [-1.3, -0.6], [-0.6, -1.3]]
graph = "ring"
kinematics = "unicycle"
max_speed = 0.5
max_turn_rate = 3.0
control_offset = 0.05
[target]
kind = "static"
point = [0.5, 0.5]
[workspace]
min = [-2.0, -2.0]
max = [2.0, 2.0]
[[obstacles]]
center = [1.2, -0.9]
radius = 0.2
"""


def _bridge_module():
    return load_file("deploy/bridge_example.py")


class FakeFleet:
    """Unicycles that move in wall-clock time under the newest command each was given."""

    def __init__(self, poses) -> None:
        self.lock = threading.Lock()
        self.poses_ = [tuple(p) for p in poses]
        self.cmd = [(0.0, 0.0)] * len(poses)
        self.t = time.monotonic()
        self.log: list[tuple[int, float, float]] = []

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self.t = now - self.t, now
        for i, ((x, y, th), (v, w)) in enumerate(zip(self.poses_, self.cmd, strict=True)):
            (x, y), th = integrate_unicycle((x, y), th, v, w, dt)
            self.poses_[i] = (x, y, th)

    def poses(self):
        with self.lock:
            self._advance()
            return list(self.poses_)

    def drive(self, robot: int, v: float, omega: float) -> None:
        with self.lock:
            self._advance()
            self.cmd[robot] = (v, omega)
            self.log.append((robot, v, omega))


@pytest.mark.realtime
def test_the_example_bridge_drives_a_fake_fleet_to_the_target(tmp_path):
    from fincoop_net.core.controller import initial_pose
    from fincoop_net.scenario import load

    path = tmp_path / "bridge3.toml"
    path.write_text(SCENARIO)
    scn = load(path)
    fleet = FakeFleet([initial_pose(scn, i) for i in range(scn.n)])
    ep = loopback_endpoint(free_port())
    out = tmp_path / "run"
    run = subprocess.Popen(
        [sys.executable, "-m", "fincoop_net", "run", str(path), "--plant", "external", "-l", ep, "--no-plot",
         "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    bridge = _bridge_module()
    stop = threading.Event()
    reasons: list[str] = []
    counts: dict = {}
    conf = make_config("client", connect=[ep])

    def serve() -> None:
        deadline = time.monotonic() + 20
        while not stop.is_set() and time.monotonic() < deadline:
            try:  # the run's router may not listen yet
                limits = {"max_speed": scn.params.max_speed, "max_turn_rate": scn.max_turn_rate}
                counts.update(bridge.run_bridge(conf, scn.name, scn.n, scn.sensing_range,
                                                scn.max_command_age_ticks, fleet, fleet, stop, reasons.append,
                                                **limits))  # fmt: skip
                return
            except Exception:  # noqa: BLE001 -- not up yet: try again
                time.sleep(0.2)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        stdout, stderr = run.communicate(timeout=90)
    finally:
        stop.set()
        if run.poll() is None:
            run.kill()
        th.join(10)
    assert run.returncode == 0, stderr[-2000:]
    assert reasons == ["done"]
    assert counts == {"clamped": {}, "refused": {}}  # the law kept its limits: nothing to enforce
    # the launcher said it waits for a plant, where, before the table
    wait = (
        f"fincoop: --plant external: waiting for a plant to join on {ep} and publish fincoop/bridge3/robot/"
    )
    assert wait in stdout and stdout.index(wait) < stdout.index("bridge3 (realtime)"), stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["kinematics"] == "unicycle"
    assert s["ticks"] == scn.ticks and s["duration_s"] == pytest.approx(scn.duration), (s["ticks"], scn.ticks)
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    per_robot = [[c for c in fleet.log if c[0] == i] for i in range(scn.n)]
    assert all(len(c) > scn.ticks // 2 for c in per_robot), [len(c) for c in per_robot]
    assert all(abs(v) <= 0.5 + 1e-9 and abs(w) <= 3.0 + 1e-9 for _, v, w in fleet.log)
    assert all(c[-1][1:] == (0.0, 0.0) for c in per_robot)  # stopped at the end
    # the fleet's own final poses (the truth here) around the target
    final = fleet.poses()
    cx = sum(p[0] for p in final) / scn.n
    cy = sum(p[1] for p in final) / scn.n
    assert abs(cx - 0.5) < 0.15 and abs(cy - 0.5) < 0.15, (cx, cy, fleet.log[::25])


def test_the_example_bridge_enforces_the_limits_by_one_factor():
    limit = _bridge_module().limit
    assert limit(5.0, 0.0, 0.5, 3.0) == (0.5, 0.0)
    assert limit(0.2, 30.0, 0.5, 3.0) == pytest.approx((0.02, 3.0))
    assert limit(0.3, -1.0, 0.5, 3.0) == (0.3, -1.0)  # within both: as it came
    assert limit(-4.0, 1.0, None, None) == (-4.0, 1.0)
