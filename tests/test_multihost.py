"""A swarm across three "hosts": network namespaces on a bridge, Zenoh over real veth links.

Layout (docs/deploy.md, "Testing a LAN on one machine"), all names unique to this test run
(pid + random tag) and every address inside the namespaces only, from 198.18.0.0/24 (the
RFC 2544 benchmarking range): nothing is added to or changed in the root namespace.

    <tag>-br   a bridge br0 and one veth end per host (v1, v2, v3; fincoop_net/bench/netns.py)
    <tag>-h1   198.18.0.1: router (deploy/fincoop-router.py), clock, world, monitor
    <tag>-h2   198.18.0.2: robots 0, 1, 2
    <tag>-h3   198.18.0.3: robots 3, 4

The lockstep result must equal the single-host ``simulate``. The test skips only when it
cannot run (not root, no ``ip``, namespaces refused); with FINCOOP_REQUIRE_NETNS=1 (set by
.ci/run, which runs as root) that skip is a failure.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import RoleProcesses

from fincoop_net.bench.netns import NetnsUnavailable, bridged_hosts
from fincoop_net.runlog import read_log
from fincoop_net.scenario import load, with_overrides
from fincoop_net.sim import simulate

pytestmark = [pytest.mark.net, pytest.mark.netns]

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
SW = "paper-ring5"
NET = "198.18.0"  # RFC 2544 benchmarking range; only ever configured inside our namespaces
PORT = 7447  # the namespaces are private: a fixed port cannot meet another run
HOSTS = {"h1": (1, "router clock monitor"), "h2": (2, [0, 1, 2]), "h3": (3, [3, 4])}


def _cannot(why: str) -> None:
    if os.environ.get("FINCOOP_REQUIRE_NETNS") == "1":
        pytest.fail(f"multi-host test cannot run, and FINCOOP_REQUIRE_NETNS=1: {why}")
    pytest.skip(why)


@pytest.fixture
def lan():
    """Three namespaces on a bridge; yields {host: (netns name, address)}; removes them all."""
    if os.geteuid() != 0:
        _cannot("needs root (ip netns)")
    if shutil.which("ip") is None:
        _cannot("needs the ip command (iproute2)")
    tag = f"fc{os.getpid()}{secrets.token_hex(2)}"
    with contextlib.ExitStack() as stack:
        try:
            hosts = stack.enter_context(bridged_hosts(tag, {h: o for h, (o, _) in HOSTS.items()}, NET))
        except NetnsUnavailable as e:
            _cannot(f"network namespaces are not available here: {e}")
        yield hosts


def _pids_in(ns: str) -> set[int]:
    r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True, timeout=20)
    return {int(p) for p in r.stdout.split()}


def _all_in(pids: set[int], ns: str, timeout: float = 20.0) -> bool:
    """Whether every pid shows up in ``ns`` within ``timeout``: a just-started ``ip netns
    exec`` enters its namespace a moment after Popen returns (on a busy machine, later)."""
    deadline = time.monotonic() + timeout
    while not pids <= _pids_in(ns):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_lockstep_across_three_namespaces_equals_simulate(lan, tmp_path):
    duration = 1.0
    router_ep = f"tcp/{lan['h1'][1]}:{PORT}"
    common = ["--scenario", SW, "--mode", "lockstep", "--duration", repr(duration), "-e", router_ep]
    fincoop = [sys.executable, "-m", "fincoop_net"]
    with RoleProcesses(tmp_path) as roles:

        def start(host: str, name: str, argv: list[str]) -> subprocess.Popen:
            stdout = subprocess.PIPE if name == "router" else subprocess.DEVNULL
            return roles.start(name, ["ip", "netns", "exec", lan[host][0], *argv], stdout, cwd=tmp_path)

        router = start(
            "h1",
            "router",
            [
                sys.executable,
                str(DEPLOY / "fincoop-router.py"),
                "-c",
                str(DEPLOY / "zenoh/router.json5"),
                "-l",
                router_ep,
            ],
        )
        assert b"up" in router.stdout.readline(), (tmp_path / "router.log").read_text()
        robots = {}
        for host in ("h2", "h3"):
            for i in HOSTS[host][1]:
                robots[i] = start(host, f"robot{i}", [*fincoop, "robot", "--id", str(i), *common])
        start("h1", "clock", [*fincoop, "clock", *common])
        start("h1", "world", [*fincoop, "world", *common])  # the plant, beside the clock
        mon_argv = [
            *fincoop,
            "monitor",
            *common,
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
            "--no-table",
        ]
        monitor = start("h1", "monitor", mon_argv)
        # every role really runs in its host's namespace
        assert _all_in({robots[i].pid for i in (0, 1, 2)}, lan["h2"][0])
        assert _all_in({robots[i].pid for i in (3, 4)}, lan["h3"][0])
        assert _all_in({monitor.pid}, lan["h1"][0])
        assert monitor.wait(timeout=90) == 0, (tmp_path / "monitor.log").read_text()[-2000:]
        roles.wait_ok(skip=(router,))
    run = tmp_path / "run"
    s = json.loads((run / "summary.json").read_text())
    assert s["completed"] and s["messages"]["rejected"] == 0
    ticks = [r for r in read_log(run / "run.fclog").records if r["kind"] == "tick"]
    pos = np.array([r["pos"] for r in ticks])
    ref = simulate(with_overrides(load(SW), duration=duration))
    assert pos.shape == ref.positions.shape
    assert np.abs(pos - ref.positions).max() <= 1e-9
    # the robots' states crossed the bridge: robot 0 (h2) heard robot 4 (h3), and vice versa
    assert s["robot_stats"]["0"]["per_sender"]["4"] >= 100
    assert s["robot_stats"]["4"]["per_sender"]["0"] >= 100
