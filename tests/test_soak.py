"""scripts/soak.py, short: every fault of the soak once (robot kill and restart, world
SIGSTOP, delay spikes, a forged command burst) in a 15 s run of 5 robots at 20 Hz. The
30-minute soak is run by hand (docs/runtime.md, "Restarts"; the figures in its commit)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from helpers import ROOT, load_file

from fincoop_net.summary import read_summary


def test_schedule_gives_every_fault_once_and_keeps_the_last_interval_free():
    soak = load_file("scripts/soak.py")
    plan = soak.schedule(20.0, 4.0)
    assert [f for _, f in plan] == list(soak.FAULTS)
    assert [t for t, _ in plan] == [4.0, 8.0, 12.0, 16.0]


@pytest.mark.net
@pytest.mark.realtime
def test_a_short_soak_exercises_every_fault_and_passes(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "scripts" / "soak.py"), "--minutes", "0.25", "--every", "3",
           "--robots", "5", "--rejoin-s", "5", "--out", str(out)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    lines = r.stdout.splitlines()
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert lines[-1] == "soak: verdict PASS"
    faults = [ln.split("|")[0] for ln in lines if ln.startswith("[")]
    for word in ("kill robot 0", "world SIGSTOP", "delay spikes", "forge "):
        assert sum(word in f for f in faults) == 1, faults
    s = read_summary(out)
    [restart] = s["restarts"]
    assert restart["robot"] == 0 and restart["rejoined_s"] is not None
    assert s["commands_refused"]["total"] + s["commands_clamped"]["total"] > 0  # the forged burst
    assert s["recorded_ticks"] == s["planned_ticks"] + 1
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
