"""deploy/: the Zenoh configs parse, the ACL snippet is the generated one, the test CA works,
and a TLS router with mTLS + passwords + ACL lets each robot put only its own state."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from helpers import RoleProcesses

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
MAKE_CONFIGS = DEPLOY / "make-configs.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _conf_json(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


@pytest.mark.parametrize("path", sorted((DEPLOY / "zenoh").glob("*.json5")), ids=lambda p: p.name)
def test_plain_configs_parse_with_discovery_off(path):
    conf = zenoh.Config.from_file(str(path))
    assert _conf_json(conf, "mode") == ("router" if path.stem == "router" else "client")
    assert _conf_json(conf, "scouting/multicast/enabled") is False
    assert _conf_json(conf, "scouting/gossip/enabled") is False
    assert _conf_json(conf, "transport/link/tx/lease") == 2000
    eps = _conf_json(conf, "listen/endpoints" if path.stem == "router" else "connect/endpoints")
    assert eps and all(e.startswith("tcp/") for e in eps)


def _make_configs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(MAKE_CONFIGS), *args], capture_output=True, text=True, timeout=30
    )


def test_acl_snippet_is_the_generated_one_and_parses():
    snippet = DEPLOY / "acl" / "fincoop-acl.json5"
    first = snippet.read_text().splitlines()[1]
    args = first.split("make-configs.py", 1)[1].split()
    out = _make_configs(*args)
    assert out.returncode == 0, out.stderr
    assert out.stdout == snippet.read_text(), (
        "deploy/acl is stale: regenerate it with the command in its header"
    )
    acl = _conf_json(zenoh.Config.from_json5(snippet.read_text()), "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    for i in range(5):
        own = rules[f"robot{i}-own"]
        assert own["flows"] == ["ingress"] and set(own["messages"]) == {"put", "liveliness_token"}
        assert own["key_exprs"] == [
            f"fincoop/paper-ring5/robot/{i}/state",
            f"fincoop/paper-ring5/robot/{i}/cmd",
            f"fincoop/paper-ring5/alive/robot/{i}",
        ]
        # robot i hears the clock, the states, liveliness and its own pose: no other pose, no cmd
        for rid in (f"robot{i}-subscribe", f"robot{i}-deliver"):
            keys = rules[rid]["key_exprs"]
            assert [k for k in keys if k.endswith("/pose")] == [f"fincoop/paper-ring5/robot/{i}/pose"]
            assert not any(k.endswith("/cmd") or k.endswith("/**") and "alive" not in k for k in keys)
    world = rules["world-publish"]
    assert world["flows"] == ["ingress"] and set(world["messages"]) == {"put", "liveliness_token"}
    assert world["key_exprs"] == [
        "fincoop/paper-ring5/robot/*/pose",
        "fincoop/paper-ring5/world/frame",
        "fincoop/paper-ring5/world/stats",
        "fincoop/paper-ring5/alive/world/*",
    ]
    assert rules["world-subscribe"]["key_exprs"] == [
        "fincoop/paper-ring5/robot/*/cmd",
        "fincoop/paper-ring5/clock",
        "fincoop/paper-ring5/alive/**",
    ]
    subjects = {s["id"]: s for s in acl["subjects"]}
    robot3 = {k: v for k, v in subjects["robot3"].items() if v is not None}  # zenoh fills in the rest
    assert robot3 == {"id": "robot3", "usernames": ["robot3"], "cert_common_names": ["robot3"]}
    # no rule lets anyone put on a state or command key with a wildcard; only the world's rule
    # has one, on the poses (it is the plant of every robot) and its own liveliness token
    for r in acl["rules"]:
        if "ingress" in r["flows"] and "put" in r["messages"] and r["id"] != "world-publish":
            assert all("*" not in k for k in r["key_exprs"]), r
    policies = {p["id"]: p["rules"] for p in acl["policies"]}
    assert [p for p, rs in policies.items() if "world-publish" in rs] == ["world"]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--robots", "0", "--acl-only"], "--robots must be"),
        (["--robots", "2", "--swarm", "a/b", "--acl-only"], "--swarm"),
        (["--robots", "2", "--router", "bad host", "--out", "x"], "--router"),
        (["--robots", "2"], "--out DIR is required"),
        (["--robots", "2", "--peer-router", "beta:7443", "--acl-only"], "--peer-router"),
    ],
)
def test_make_configs_rejects_bad_input_in_one_line(args, says):
    out = _make_configs(*args)
    assert out.returncode == 2
    assert says in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr


# ---------------------------------------------------------------- TLS + auth + ACL on loopback


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    d = tmp_path_factory.mktemp("certs")
    out = subprocess.run(
        ["bash", str(DEPLOY / "make-test-ca.sh"), str(d), "5"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    return d


def test_test_ca_makes_verifiable_certs_with_robot_cns(certs):
    for name in ("router", "robot0", "robot4", "clock", "monitor", "world"):
        assert (certs / f"{name}.key").stat().st_mode & 0o077 == 0, f"{name}.key is readable by others"
        v = subprocess.run(
            ["openssl", "verify", "-CAfile", str(certs / "ca.crt"), str(certs / f"{name}.crt")],
            capture_output=True,
            text=True,
        )
        assert v.returncode == 0, v.stderr
        subj = subprocess.run(
            ["openssl", "x509", "-in", str(certs / f"{name}.crt"), "-noout", "-subject"],
            capture_output=True,
            text=True,
        ).stdout
        assert re.search(rf"CN\s*=\s*{name}\b", subj), subj
    bad = subprocess.run(
        ["bash", str(DEPLOY / "make-test-ca.sh"), str(certs / "x"), "zero"], capture_output=True
    )
    assert bad.returncode == 2


class _Site:
    """Configs from make-configs.py and a router from fincoop-router.py (its own process)."""

    def __init__(
        self, tmp: Path, certs: Path, auth: str, name: str = "site", port: int | None = None, extra=()
    ) -> None:
        self.dir = tmp / name
        self.port = port or _free_port()
        out = _make_configs(
            "--robots",
            "3",
            "--swarm",
            "sec",
            "--router",
            "localhost",
            "--port",
            str(self.port),
            "--auth",
            auth,
            "--certs",
            str(certs),
            "--users",
            str(self.dir / "users.txt"),
            "--out",
            str(self.dir),
            *extra,
        )  # fmt: skip  (a later --robots/--swarm in extra wins)
        assert out.returncode == 0, out.stderr
        self.proto = "tcp" if auth == "usrpwd" else "tls"
        self.passwords = {}
        if (self.dir / "users.txt").exists():
            self.passwords = dict(ln.split(":", 1) for ln in (self.dir / "users.txt").read_text().split())
        for f in self.dir.glob("*.json5"):
            if f.name != "acl.json5":
                zenoh.Config.from_file(str(f))  # every generated file parses
        listen = f"{self.proto}/127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [
                sys.executable,
                str(DEPLOY / "fincoop-router.py"),
                "-c",
                str(self.dir / "router.json5"),
                "-l",
                listen,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = self.proc.stdout.readline()
        assert "up" in line, self.proc.stderr.read()

    def client(self, name: str, **override) -> zenoh.Config:
        c = zenoh.Config.from_file(str(self.dir / f"{name}.json5"))
        c.insert_json5("connect/endpoints", json.dumps([f"{self.proto}/localhost:{self.port}"]))
        for key, value in override.items():
            c.insert_json5(key, json.dumps(value))
        return c

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def site(request, tmp_path, certs):
    s = _Site(tmp_path, certs, request.param)
    yield s
    s.close()


def _refused(conf: zenoh.Config) -> bool:
    try:
        session = zenoh.open(conf)
    except Exception:  # noqa: BLE001 -- zenoh raises ZError
        return True
    session.close()
    return False


def _heard_by_monitor(site: _Site, robot: str, puts: list[tuple[str, bytes]], robot_conf=None) -> list:
    """Open the monitor and ``robot``; the robot puts its own state until the monitor hears it,
    then ``puts``, then a final own-state marker; return what the monitor heard (key, payload)."""
    got: list[tuple[str, bytes]] = []
    own = f"fincoop/sec/robot/{robot.removeprefix('robot')}/state"
    with zenoh.open(site.client("monitor")) as mon, zenoh.open(robot_conf or site.client(robot)) as rob:
        sub = mon.declare_subscriber(
            "fincoop/sec/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
        )
        deadline = time.monotonic() + 20  # the loop ends as soon as the path is up (~ms)
        while not got and time.monotonic() < deadline:
            rob.put(own, b"hello")
            time.sleep(0.05)
        for key, payload in puts:
            rob.put(key, payload)
        rob.put(own, b"marker")  # same session, same order: anything allowed before it is here
        deadline = time.monotonic() + 10
        while (own, b"marker") not in got and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    return got


@pytest.mark.net
@pytest.mark.parametrize("site", ["mtls+usrpwd"], indirect=True)
def test_tls_router_mtls_passwords_and_acl(site):
    forged = [("fincoop/sec/robot/2/state", b"forged"), ("fincoop/sec/clock", b"forged tick")]
    got = _heard_by_monitor(site, "robot1", forged)
    assert ("fincoop/sec/robot/1/state", b"marker") in got, got
    assert not any(p in (b"forged", b"forged tick") for _, p in got), got
    # another robot's password with one's own certificate: refused at connect
    assert _refused(site.client("robot1", **{"transport/auth/usrpwd/password": site.passwords["robot2"]}))
    assert _refused(site.client("robot1", **{"transport/auth/usrpwd/password": "wrong"}))
    no_cert = {"transport/link/tls/connect_certificate": None, "transport/link/tls/connect_private_key": None}
    assert _refused(site.client("robot1", **no_cert))
    # robot1's certificate with robot2's user and password: connects, but matches no subject
    mixed = site.client(
        "robot1",
        **{
            "transport/auth/usrpwd/user": "robot2",
            "transport/auth/usrpwd/password": site.passwords["robot2"],
        },
    )
    with zenoh.open(site.client("monitor")) as mon, zenoh.open(mixed) as m:
        heard = []
        sub = mon.declare_subscriber("fincoop/sec/**", lambda s: heard.append(str(s.key_expr)))
        for _ in range(10):
            m.put("fincoop/sec/robot/2/state", b"mixed")
            m.put("fincoop/sec/robot/1/state", b"mixed")
            time.sleep(0.05)
        time.sleep(0.3)
        sub.undeclare()
    assert heard == [], heard


@pytest.mark.net
@pytest.mark.parametrize("site", ["mtls+usrpwd"], indirect=True)
def test_acl_keeps_the_plant_keys_apart(site):
    """The world's keys under the ACL: robot 1 may put its own command, not robot 2's, and
    no pose or world stats (only the world moves bodies); the world may put every robot's
    pose, and robot 1 receives its own pose only."""
    forged = [
        ("fincoop/sec/robot/2/cmd", b"forged cmd"),
        ("fincoop/sec/robot/1/pose", b"forged pose"),
        ("fincoop/sec/robot/2/pose", b"forged pose"),
        ("fincoop/sec/world/stats", b"forged stats"),
    ]
    own = [("fincoop/sec/robot/1/cmd", b"own cmd")]
    got = _heard_by_monitor(site, "robot1", [*forged, *own])
    assert ("fincoop/sec/robot/1/state", b"marker") in got, got
    assert ("fincoop/sec/robot/1/cmd", b"own cmd") in got, got
    assert not any(p.startswith(b"forged") for _, p in got), got
    heard: dict[str, list[bytes]] = {"1": [], "2": [], "monitor": []}
    with (
        zenoh.open(site.client("world")) as world,
        zenoh.open(site.client("robot1")) as rob,
        zenoh.open(site.client("monitor")) as mon,
    ):
        subs = [
            rob.declare_subscriber(
                "fincoop/sec/robot/1/pose", lambda s: heard["1"].append(s.payload.to_bytes())
            ),
            rob.declare_subscriber(
                "fincoop/sec/robot/2/pose", lambda s: heard["2"].append(s.payload.to_bytes())
            ),
            mon.declare_subscriber(
                "fincoop/sec/robot/*/pose", lambda s: heard["monitor"].append(s.payload.to_bytes())
            ),
        ]
        deadline = time.monotonic() + 20
        while not (heard["1"] and len(heard["monitor"]) >= 4) and time.monotonic() < deadline:
            world.put("fincoop/sec/robot/1/pose", b"pose 1")
            world.put("fincoop/sec/robot/2/pose", b"pose 2")
            time.sleep(0.05)
        world.put("fincoop/sec/robot/1/pose", b"last")  # same session, same order: 2's is through
        deadline = time.monotonic() + 10
        while b"last" not in heard["1"] and time.monotonic() < deadline:
            time.sleep(0.02)
        for s in subs:
            s.undeclare()
    assert heard["1"] and set(heard["1"]) <= {b"pose 1", b"last"}, heard
    assert heard["2"] == [], "robot 1 received robot 2's pose"
    assert {b"pose 1", b"pose 2"} <= set(heard["monitor"]), heard


@pytest.mark.net
@pytest.mark.parametrize("site", ["usrpwd", "mtls"], indirect=True)
def test_single_factor_sites_enforce_the_acl(site):
    got = _heard_by_monitor(site, "robot2", [("fincoop/sec/robot/0/state", b"forged")])
    assert ("fincoop/sec/robot/2/state", b"marker") in got and (b"forged" not in [p for _, p in got]), got
    if site.proto == "tcp":
        assert _refused(site.client("robot2", **{"transport/auth/usrpwd/password": "wrong"}))
    else:
        assert _refused(site.client("robot2", **{"transport/link/tls/connect_certificate": None}))


@pytest.mark.net
def test_two_sites_relay_each_others_robots_and_each_enforces_its_acl(tmp_path, certs):
    pa, pb = _free_port(), _free_port()
    a = _Site(tmp_path, certs, "mtls+usrpwd", "a", pa, ["--peer-router", f"tls/localhost:{pb}"])
    try:
        users = str(a.dir / "users.txt")
        b = _Site(
            tmp_path,
            certs,
            "mtls+usrpwd",
            "b",
            pb,
            ["--peer-router", f"tls/localhost:{pa}", "--users-from", users],
        )
        try:
            got: list[tuple[str, bytes]] = []
            with zenoh.open(a.client("monitor")) as mon, zenoh.open(b.client("robot1")) as rob:
                sub = mon.declare_subscriber(
                    "fincoop/sec/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
                )
                deadline = time.monotonic() + 20  # the routers link up first
                while not got and time.monotonic() < deadline:
                    rob.put("fincoop/sec/robot/1/state", b"hello")
                    time.sleep(0.05)
                rob.put("fincoop/sec/robot/2/state", b"forged")
                rob.put("fincoop/sec/robot/1/state", b"marker")
                deadline = time.monotonic() + 10
                while ("fincoop/sec/robot/1/state", b"marker") not in got and time.monotonic() < deadline:
                    time.sleep(0.02)
                sub.undeclare()
            assert ("fincoop/sec/robot/1/state", b"marker") in got, "site b's robot was not heard at site a"
            assert b"forged" not in [p for _, p in got]
        finally:
            b.close()
    finally:
        a.close()
    refused = _make_configs("--robots", "2", "--auth", "usrpwd", "--peer-router", "tcp/b:7447", "--acl-only")
    assert refused.returncode == 2 and "--peer-router needs certificates" in refused.stderr


@pytest.mark.net
def test_secured_swarm_of_real_roles_equals_simulate(tmp_path, certs):
    """The ACL lets through everything the real roles use (robots, world, clock, monitor): a
    lockstep run over mTLS + passwords + ACL ends exactly where ``simulate`` does."""
    from fincoop_net.rundir import simulate_to_dir
    from fincoop_net.scenario import load, with_overrides

    site = _Site(tmp_path, certs, "mtls+usrpwd", extra=["--robots", "5", "--swarm", "paper-ring5"])
    ep = f"tls/localhost:{site.port}"
    fincoop = [sys.executable, "-m", "fincoop_net"]
    common = ["--mode", "lockstep", "--duration", "0.5", "-e", ep]
    try:
        with RoleProcesses(tmp_path) as roles:
            for i in range(5):
                roles.start(
                    f"robot{i}",
                    [*fincoop, "robot", "--id", str(i), *common, "-c", str(site.dir / f"robot{i}.json5")],
                )
            roles.start("clock", [*fincoop, "clock", *common, "-c", str(site.dir / "clock.json5")])
            roles.start("world", [*fincoop, "world", *common, "-c", str(site.dir / "world.json5")])
            monitor = [
                *fincoop,
                "monitor",
                *common,
                "-c",
                str(site.dir / "monitor.json5"),
                "--out",
                str(tmp_path / "run"),
            ]
            mon = subprocess.run(
                [*monitor, "--no-progress", "--no-table"], capture_output=True, text=True, timeout=60
            )
            assert mon.returncode == 0, mon.stderr[-2000:]
            roles.wait_ok()
    finally:
        site.close()
    run = json.loads((tmp_path / "run" / "summary.json").read_text())
    scn = with_overrides(load("paper-ring5"), duration=0.5)
    sim = simulate_to_dir(scn, tmp_path / "sim")
    assert run["final_positions"] == sim["final_positions"]
    assert run["messages"]["rejected"] == 0


def test_router_script_reports_a_bad_config(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "router", listen: { endpoints: 3 } }')
    out = subprocess.run(
        [sys.executable, str(DEPLOY / "fincoop-router.py"), "-c", str(bad)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2 and out.stderr.startswith("fincoop-router: bad config"), out.stderr


# ---------------------------------------------------------------- systemd units

UNITS = sorted((DEPLOY / "systemd").glob("*.service"))


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_unit_execstart_uses_real_flags(unit):
    from typer.testing import CliRunner

    from fincoop_net.cli import app

    text = unit.read_text()
    assert "[Unit]" in text and "[Service]" in text and "[Install]" in text
    exec_start = next(ln.split("=", 1)[1] for ln in text.splitlines() if ln.startswith("ExecStart="))
    words = exec_start.split()
    flags = [w for w in words if w.startswith("--")]
    if words[0].endswith("/fincoop"):
        role = words[1]
        help_text = CliRunner().invoke(app, [role, "--help"], env={"COLUMNS": "200", "TERM": "dumb"}).output
    else:
        assert words[1].endswith("deploy/fincoop-router.py")
        help_text = subprocess.run(
            [sys.executable, str(DEPLOY / "fincoop-router.py"), "--help"], capture_output=True, text=True
        ).stdout
    for flag in flags:
        assert flag.split("=")[0] in help_text, f"{unit.name}: {flag} is not an option of {words[:2]}"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_units_pass_systemd_analyze(tmp_path):
    for unit in UNITS:  # an instance name for the template
        name = unit.name.replace("@.service", "@3.service")
        shutil.copy(unit, tmp_path / name)
    files = [str(p) for p in sorted(tmp_path.glob("*.service"))]
    env = {**os.environ, "SYSTEMD_LOG_LEVEL": "notice"}
    out = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", *files], capture_output=True, text=True, timeout=60, env=env
    )
    problems = [
        ln for ln in (out.stdout + out.stderr).splitlines() if ln.strip() and "is not executable" not in ln
    ]
    assert not problems, problems
