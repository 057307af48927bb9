"""The runtime's refusals that start no Zenoh session: bad input to ``fincoop run`` and the
role commands is one line on stderr and exit 2; a robot refuses a start it could not move
from before any network; the load warning names the cost only when realtime will not keep
up. (The runs that do start swarms are tests/test_runtime.py, in the net tier.)"""

from __future__ import annotations

import subprocess
import sys

import pytest
from helpers import fincoop_in_process


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fincoop_net", *args]


@pytest.mark.parametrize(
    "args, words",
    [
        (["run", "no-such-scenario"], "no-such-scenario"),
        (["run", "--mode", "fast"], "--mode"),
        (["run", "--fault", "drop:0.1"], "unknown key"),
        (["robot", "--id", "9"], "outside 0..4"),
        (["clock", "--swarm", "a/b"], "swarm name"),
        (["robot", "--id", "0", "-c", "/nonexistent.json5"], "does not exist"),
    ],
)
def test_bad_input_is_one_line(tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    # refused before anything starts: `run`'s refusals by the app in this process, the role
    # commands' by a real process, as a role is started
    r = (
        fincoop_in_process(*args)
        if args[0] == "run"
        else subprocess.run(_cmd(*args), capture_output=True, text=True, timeout=30)
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr


def test_load_warning_names_the_cost_only_when_realtime_will_not_keep_up():
    from fincoop_net.net.host import load_warning

    assert load_warning(5, 100.0, "realtime", 2) is None  # the paper's swarm: ~0.4 of 2 cores
    assert load_warning(50, 20.0, "realtime", 2) is None
    w = load_warning(100, 20.0, "realtime", 2)  # misses ticks on 2 cores (docs/runtime.md, Performance)
    assert w is not None and "100 robot processes at 20 Hz" in w and "2 cores" in w and "1.5 CPU" in w
    assert load_warning(100, 100.0, "lockstep", 2) is None  # lockstep only takes longer
    assert load_warning(100, 20.0, "realtime", 8) is None
    assert load_warning(100, 20.0, "realtime", None) is None  # unknown core count: no guess


@pytest.mark.parametrize(
    ("start", "word"), [("-1.35,-1.5", "inside obstacle 0"), ("5.0,0.0", "outside the workspace")]
)
def test_robot_refuses_a_start_it_could_not_move_from(start, word):
    """--start inside an obstacle or outside the workspace: exit 2, one line, before any network."""
    r = subprocess.run(
        _cmd("robot", "--id", "0", "--mode", "realtime", "--start", start, "-e", "tcp/127.0.0.1:9"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and word in lines[0] and "--start" in lines[0], r.stderr
