"""With mTLS + user/password + the ACL on (deploy/make-configs.py, deploy/fincoop-router.py),
nobody can inject state into a running swarm: a session without credentials, or with
another robot's, is refused at the door or its puts are dropped by the router. The swarm's
lockstep result stays exactly ``simulate``'s, and the refused attempts are visible: the
open fails, or a spy with the monitor's credentials counts zero forged samples while it
hears the genuine ones, and no role rejected anything (nothing forged reached them).
"""

from __future__ import annotations

import json
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from fincoop_net.net import messages as m
from fincoop_net.rundir import simulate_to_dir
from fincoop_net.scenario import load, with_overrides

pytestmark = pytest.mark.net

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
SW = "paper-ring5"
FORGED = (9.0, 9.0)  # a position no robot of the run comes near: easy to spot
FORGED_PONG_AGE_S = 59.0  # a forged probe pong's timestamp: a minute-old "round trip"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """Certificates, configs for 5 robots of paper-ring5 (mTLS + passwords + ACL), a router."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    d = tmp_path_factory.mktemp("sec")
    certs, cfg, port = d / "certs", d / "site", _free_port()
    r = subprocess.run(
        ["bash", str(DEPLOY / "make-test-ca.sh"), str(certs), "5"], capture_output=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [
            sys.executable,
            str(DEPLOY / "make-configs.py"),
            "--robots",
            "5",
            "--swarm",
            SW,
            "--router",
            "localhost",
        ]
        + ["--port", str(port), "--certs", str(certs), "--users", str(cfg / "users.txt"), "--out", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    router = subprocess.Popen(
        [sys.executable, str(DEPLOY / "fincoop-router.py"), "-c", str(cfg / "router.json5")]
        + ["-l", f"tls/127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert "up" in router.stdout.readline(), router.stderr.read()
        passwords = dict(ln.split(":", 1) for ln in (cfg / "users.txt").read_text().split())
        yield cfg, f"tls/localhost:{port}", passwords
    finally:
        router.terminate()
        try:
            router.wait(timeout=5)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()


def _conf(cfg: Path, role: str, endpoint: str, **override) -> zenoh.Config:
    c = zenoh.Config.from_file(str(cfg / f"{role}.json5"))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    for key, value in override.items():
        c.insert_json5(key, json.dumps(value))
    return c


def _refused(conf: zenoh.Config) -> bool:
    try:
        session = zenoh.open(conf)
    except Exception:  # noqa: BLE001 -- zenoh raises its own error type
        return True
    session.close()
    return False


def _fault_record(seq: int) -> bytes:
    from fincoop_net.net.faults.events import encode_fault_event

    ev = dict(seq=seq, t=0.5, at=0.5, wall=time.time(), fault="kill=2@0.5s", action="kill", target="robot/2")
    return encode_fault_event(ev)


def _forgeries() -> list[tuple[str, bytes]]:
    """Well-formed messages a receiver would accept if they reached it: robot 2's states
    (state 0 'ready' and ticks ahead) at a far-away position, clock ticks, robot 2's body
    commands (full speed away) and poses of robots 1 and 2 at the far-away position (only the
    world may publish a pose); stops of the clock, a fault record, probe pongs."""
    from fincoop_net.net.faults.events import fault_key

    out = [
        (m.clock_key(SW), m.encode_stop(m.StopMsg(SW, 100, 1.0, "done"))),  # the run's last tick
        (m.clock_key(SW), m.encode_stop(m.StopMsg(SW, 40, 0.4, "interrupted"))),
        (fault_key(SW), _fault_record(7)),
        (m.probe_key(SW, "pong"), struct.pack("<d", time.perf_counter() - FORGED_PONG_AGE_S)),
    ]
    for k in (0, 3, 10, 40, 80):
        s = m.StateMsg(SW, 2, k, k * 0.01, FORGED, (0.0, 0.0), FORGED, ready=k == 0)
        out.append((m.state_key(SW, 2), m.encode_state(s)))
        tick = m.TickMsg(SW, k, k * 0.01, 0.01, FORGED, (0.0, 0.0), time.time())
        out.append((m.clock_key(SW), m.encode_tick(tick)))
        out.append((m.cmd_key(SW, 2), m.encode_cmd(m.CmdMsg(SW, 2, k, 9.0, 9.0))))
        for i in (1, 2):
            pose = m.PoseMsg(SW, i, k, k * 0.01, (*FORGED, 0.0), k)
            out.append((m.pose_key(SW, i), m.encode_pose(pose)))
    return out


def test_forged_state_cannot_reach_a_secured_swarm(site, tmp_path):
    cfg, ep, passwords = site
    # 1. no credentials at all, and robot 1's certificate with robot 2's password: refused
    bare = zenoh.Config()
    bare.insert_json5("mode", '"client"')
    bare.insert_json5("scouting/multicast/enabled", "false")
    bare.insert_json5("connect/endpoints", json.dumps([ep]))
    assert _refused(bare)
    assert _refused(_conf(cfg, "robot1", ep, **{"transport/auth/usrpwd/password": passwords["robot2"]}))
    no_cert = {"transport/link/tls/connect_certificate": None, "transport/link/tls/connect_private_key": None}
    assert _refused(_conf(cfg, "robot1", ep, **no_cert))

    # 2. a real swarm, while an attacker holding robot 1's full credentials floods forgeries
    duration = 1.0
    common = ["--scenario", SW, "--mode", "lockstep", "--duration", repr(duration), "-e", ep]
    fincoop = [sys.executable, "-m", "fincoop_net"]
    procs: list[tuple[subprocess.Popen, Path]] = []
    heard: list[tuple[str, bytes]] = []
    sent = [0]
    stop = threading.Event()

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        log = tmp_path / f"{name}.log"
        with open(log, "wb") as err:
            p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err)
        procs.append((p, log))
        return p

    with (
        zenoh.open(_conf(cfg, "monitor", ep)) as spy,
        zenoh.open(_conf(cfg, "robot1", ep)) as attacker,
    ):
        sub = spy.declare_subscriber(
            f"fincoop/{SW}/**", lambda smp: heard.append((str(smp.key_expr), smp.payload.to_bytes()))
        )
        forgeries = _forgeries()

        def flood() -> None:
            while not stop.is_set():
                for key, payload in forgeries:
                    attacker.put(key, payload)
                    sent[0] += 1
                time.sleep(0.002)

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()  # before the robots: their very first neighbour state could be forged
        try:
            time.sleep(0.3)
            for i in range(5):
                start(
                    f"robot{i}",
                    [*fincoop, "robot", "--id", str(i), *common, "-c", str(cfg / f"robot{i}.json5")],
                )
            start("clock", [*fincoop, "clock", *common, "-c", str(cfg / "clock.json5")])
            start("world", [*fincoop, "world", *common, "-c", str(cfg / "world.json5")])
            mon = start(
                "monitor",
                [
                    *fincoop,
                    "monitor",
                    *common,
                    "-c",
                    str(cfg / "monitor.json5"),
                    "--out",
                    str(tmp_path / "run"),
                ]
                + ["--no-progress", "--no-table"],
            )
            assert mon.wait(timeout=90) == 0, (tmp_path / "monitor.log").read_text()[-2000:]
            for p, log in procs:
                assert p.wait(timeout=20) == 0, log.read_text()[-2000:]
        finally:
            stop.set()
            flooder.join(timeout=5)
            sub.undeclare()
            for p, _ in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    run = json.loads((tmp_path / "run" / "summary.json").read_text())
    sim = simulate_to_dir(with_overrides(load(SW), duration=duration), tmp_path / "sim")
    assert run["final_positions"] == sim["final_positions"]  # the swarm's result is unchanged
    assert run["completed"] and run["messages"]["rejected"] == 0  # nothing forged reached a role
    # the probe's legs are allowed to the monitor (ping) and the clock (pong): a round trip;
    # the forged pong (59 s old) never made one. The bound is half the forgery's age, not a
    # wall-clock bound: a starved host (at idle priority) reads round trips of seconds here
    rtt = run["zenoh_rtt_ms"]
    assert rtt["samples"] > 0 and rtt["p99"] < FORGED_PONG_AGE_S * 1e3 / 2, rtt
    assert sent[0] > 500  # the attacker really tried, all along the run
    forged = {p for _, p in forgeries}
    genuine = [p for k, p in heard if k == m.state_key(SW, 2) and p not in forged]
    assert len(genuine) >= 100  # the spy hears robot 2's real states ...
    assert [k for k, p in heard if p in forged] == []  # ... and none of the forged ones


def test_rejoin_query_is_answered_only_by_the_monitor_and_only_for_ones_own_key(site):
    """The ACL lets robot i query its own state key (rejoining after a restart) and only the
    monitor answer it: a queryable of robot 1 offering robot 2 a forged last state is never
    reached, and robot 1 cannot ask for robot 2's state."""
    import logging

    from fincoop_net.net.rejoin import last_state_in_swarm

    cfg, ep, _ = site
    genuine = m.encode_state(m.StateMsg(SW, 2, 42, 0.42, (0.5, -1.0), (0.1, 0.0), (0.5, -1.0)))
    forged = m.encode_state(m.StateMsg(SW, 2, 999, 9.99, FORGED, (0.0, 0.0), FORGED))
    asked: list[str] = []

    def answer(payload: bytes, who: str):
        def reply(query) -> None:
            with query:
                asked.append(who)
                query.reply(query.key_expr, payload)

        return reply

    log = logging.getLogger("test.rejoin")
    with (
        zenoh.open(_conf(cfg, "monitor", ep)) as monitor,
        zenoh.open(_conf(cfg, "robot1", ep)) as attacker,
        zenoh.open(_conf(cfg, "robot2", ep)) as robot2,
        zenoh.open(_conf(cfg, "robot1", ep)) as robot1,
    ):
        qs = [
            monitor.declare_queryable(f"fincoop/{SW}/robot/*/state", answer(genuine, "monitor")),
            attacker.declare_queryable(m.state_key(SW, 2), answer(forged, "robot1")),
        ]
        time.sleep(0.5)  # declarations reach the router
        got = last_state_in_swarm(robot2, SW, 2, 2.0, log)
        assert got is not None and (got.k, got.pos) == (42, (0.5, -1.0)), got
        assert asked == ["monitor"]  # the attacker's queryable never saw the query
        assert last_state_in_swarm(robot1, SW, 2, 1.0, log) is None  # not its own key: denied
        assert asked == ["monitor"]
        for q in qs:
            q.undeclare()


def test_only_the_owner_of_a_key_may_put_on_it(site):
    """The clock key (ticks and the stop) is the clock's, the fault key the injector's, the
    probe's ping the monitor's and its pong the clock's: a stop, a fault record and a pong put
    by every other role (robot 1, the world, the monitor, the injector) are dropped by the
    router; the owner's arrive. Heard by a session with the monitor's credentials."""
    from fincoop_net.net.faults.events import fault_key

    cfg, ep, _ = site
    stop = m.encode_stop(m.StopMsg(SW, 40, 0.4, "interrupted"))
    pong = struct.pack("<d", 1.0)
    keys = {m.clock_key(SW): "clock", fault_key(SW): "injector", m.probe_key(SW, "pong"): "clock",
            m.probe_key(SW, "ping"): "monitor"}  # fmt: skip
    heard: list[tuple[str, bytes]] = []
    roles = ("robot1", "world", "monitor", "injector", "clock")
    sessions = {r: zenoh.open(_conf(cfg, r, ep)) for r in roles}
    spy = zenoh.open(_conf(cfg, "monitor", ep))
    try:
        subs = [
            spy.declare_subscriber(key, lambda smp: heard.append((str(smp.key_expr), smp.payload.to_bytes())))
            for key in keys
        ]
        time.sleep(0.5)  # the spy's declarations reach every role (a publisher puts only then)
        for role, session in sessions.items():
            tag = role.encode()
            session.put(m.clock_key(SW), stop + tag)  # a trailing tag: who put it
            session.put(fault_key(SW), _fault_record(len(heard)) + tag)
            session.put(m.probe_key(SW, "pong"), pong + tag)
            session.put(m.probe_key(SW, "ping"), pong + tag)
        deadline = time.monotonic() + 5
        while len(heard) < len(keys) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # anything the router let through has arrived by now
        for s in subs:
            s.undeclare()
    finally:
        spy.close()
        for session in sessions.values():
            session.close()
    got = sorted((key, next(r for r in roles if p.endswith(r.encode()))) for key, p in heard)
    assert got == sorted(keys.items()), got
