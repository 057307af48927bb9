"""Pre-forked robots (net/spawner.py) and the lean Zenoh runtime of a client (net/session.py).

The fork tests run in a fresh interpreter (a subprocess): pytest may run threads of its own,
and a fork is only safe from a process with one thread (spawner.can_prefork).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import textwrap

import pytest

from fincoop_net.net import spawner
from fincoop_net.net.session import LEAN_RUNTIME, RUNTIME_ENV, make_config

pytestmark = pytest.mark.net


def _py(code: str, env: dict[str, str] | None = None, timeout: float = 60) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line, returned here."""
    full_env = {**os.environ, **(env or {})}
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_forked_child_waits_shows_its_command_line_and_reports_its_exit(tmp_path):
    out = _py(
        f"""
        import json, os, signal, time
        from pathlib import Path
        from fincoop_net.net import spawner
        tmp = Path({str(tmp_path)!r})
        from fincoop_net.cli import run_args
        assert spawner.can_prefork()
        pre = spawner.Prefork(run_args)
        argv = ["python", "-m", "fincoop_net", "robot", "--connect", spawner.ENDPOINT_SLOT, "--id", "7"]
        env = {{**os.environ, "FINCOOP_PARENT_PID": str(os.getpid())}}
        ok = pre.fork(7, argv, tmp / "robot-7.log", env)
        killed = pre.fork(8, argv[:-1] + ["8"], tmp / "robot-8.log", env)
        own = pre.fork(9, argv[:-1] + ["9"], tmp / "robot-9.log", env)
        def read_cmdline():
            return Path(f"/proc/{{ok.pid}}/cmdline").read_bytes().decode().rstrip("\\0").split("\\0")

        deadline = time.monotonic() + 20  # the child sets its command line a moment after the fork
        while read_cmdline()[0] != "fincoop" and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)  # ... and then keeps waiting for the endpoint
        waiting = [ok.poll(), killed.poll()]
        cmdline = read_cmdline()
        pgid = os.getpgid(ok.pid)
        killed.send_signal(signal.SIGKILL)
        # robot 7 gets a malformed endpoint in its slot: the CLI's own one-line error, exit 2,
        # naming it; robot 9 gets a command line of its own (as a robot behind its shaper does)
        own_argv = argv[:3] + ["robot", "--connect", "bogus-nine", "--id", "9"]
        pre.release("bogus-endpoint", {{("robot", 9): own_argv}})
        rc = [ok.wait(timeout=40), killed.wait(timeout=10), own.wait(timeout=40)]
        print(json.dumps(dict(waiting=waiting, cmdline=cmdline, pgid=pgid, pid=ok.pid, rc=rc)))
        """,
        timeout=120,
    )
    assert out["waiting"] == [None, None]  # both wait for the endpoint
    assert out["cmdline"][:2] == ["fincoop", "robot"] and out["cmdline"][-2:] == ["--id", "7"]
    assert out["pgid"] == out["pid"]  # its own process group, like Popen(process_group=0)
    assert out["rc"] == [2, -9, 2]
    log = (tmp_path / "robot-7.log").read_text().strip().splitlines()
    assert log and log[-1].startswith("fincoop: error: robot 7: ") and "bogus-endpoint" in log[-1]
    log = (tmp_path / "robot-9.log").read_text().strip().splitlines()
    assert log and log[-1].startswith("fincoop: error: robot 9: ") and "bogus-nine" in log[-1], log


def test_aborted_children_exit_without_running(tmp_path):
    out = _py(
        f"""
        import json, os
        from pathlib import Path
        from fincoop_net.net import spawner
        from fincoop_net.cli import run_args
        pre = spawner.Prefork(run_args)
        argv = ["python", "-m", "fincoop_net", "scenarios"]
        tmp = Path({str(tmp_path)!r})
        procs = [pre.fork(i, argv, tmp / f"r{{i}}.log", dict(os.environ)) for i in range(3)]
        pre.abort()
        print(json.dumps([p.returncode for p in procs]))
        """
    )
    assert out == [1, 1, 1]
    assert all((tmp_path / f"r{i}.log").read_text() == "" for i in range(3))  # nothing ran


def test_no_fork_once_zenoh_runs():
    """A session opened by the roles' own helper forbids forking at once; one opened by other
    code, once its threads have named themselves (a thread does that when it first runs: on a
    loaded host, after zenoh.open returned)."""
    out = _py(
        """
        import json, time, zenoh
        from fincoop_net.net import spawner
        from fincoop_net.net import session
        from fincoop_net.net.session import make_config, open_session
        before = spawner.can_prefork()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf):
            deadline = time.monotonic() + 10
            while not spawner.zenoh_threads() and time.monotonic() < deadline:
                time.sleep(0.01)
            foreign = spawner.can_prefork()
        flag_foreign = session.zenoh_opened()  # a foreign session is seen by its threads alone
        with open_session(make_config("peer")):
            ours = spawner.can_prefork()
            flag_ours = session.zenoh_opened()  # ours at once, whatever its threads have done
        print(json.dumps([before, foreign, ours, flag_foreign, flag_ours]))
        """
    )
    assert out == [True, False, False, False, True]


def test_prefork_can_be_turned_off():
    assert _py("import json; from fincoop_net.net import spawner; print(json.dumps(spawner.can_prefork()))",
               env={"FINCOOP_PREFORK": "0"}) is False  # fmt: skip


@pytest.mark.parametrize(
    "preset, mode, want_env, want_threads",
    [
        (None, "client", LEAN_RUNTIME, {"app"}),  # one pool (a worker, maybe a blocking thread)
        ("(rx: (worker_threads: 1))", "client", "(rx: (worker_threads: 1))", None),  # the user's wins
        ("", "client", LEAN_RUNTIME, {"app"}),  # empty would make Zenoh panic: replaced
        (None, "router", None, None),  # a router keeps its pools (forwarding needs them)
    ],
)
def test_lean_runtime_only_for_clients(preset, mode, want_env, want_threads):
    env = {k: v for k, v in os.environ.items() if k != RUNTIME_ENV}
    if preset is not None:
        env[RUNTIME_ENV] = preset
    code = f"""
        import json, os, time, zenoh
        from fincoop_net.net.session import make_config, open_local_router, use_lean_runtime, free_port
        ep = f"tcp/127.0.0.1:{{free_port()}}"
        conf = make_config({mode!r}, connect=[] if {mode!r} == "router" else [ep])
        asked = use_lean_runtime(conf)
        if {mode!r} == "client":
            router = zenoh.open(make_config("peer", listen=[ep]))  # something to connect to ...
        threads = None
        if {mode!r} == "client":
            with zenoh.open(conf):
                time.sleep(0.2)
                tasks = os.listdir("/proc/self/task")
                names = {{open(f"/proc/self/task/{{t}}/comm").read().strip() for t in tasks}}
                threads = sorted(n for n in names if n.split("-")[0] in ("app", "acc", "rx", "tx", "net"))
            router.close()
        print(json.dumps(dict(asked=asked, env=os.environ.get("ZENOH_RUNTIME"), threads=threads)))
        """
    # ... which is a peer in another interpreter would be cleaner, but then the lean env would
    # reach it too: a peer session in the same process shares (and so shows) the lean runtime.
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env,
                       timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["env"] == want_env
    assert out["asked"] == (want_env == LEAN_RUNTIME)
    if want_threads is not None:
        assert {n.split("-")[0] for n in out["threads"]} == want_threads  # no rx, tx, acc, net pools


def test_configs_built_here_turn_shared_memory_off(tmp_path):
    assert make_config("client").get_json("transport/shared_memory/enabled") == "false"
    conf_file = tmp_path / "z.json5"
    conf_file.write_text('{ mode: "client" }')
    # a -c file decides for itself (Zenoh's default: on)
    assert make_config(config_file=conf_file).get_json("transport/shared_memory/enabled") == "true"


def _children_cmdlines(pid: int) -> dict[int, list[str]]:
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{t}/children") as f:
            for c in f.read().split():
                with open(f"/proc/{c}/cmdline", "rb") as g:
                    out[int(c)] = [a for a in g.read().decode().split("\0") if a]
    return out


def _roles(kids: dict[int, list[str]], forked: bool) -> dict[str, list[int]]:
    """The launcher's children by role: a forked one shows ``fincoop ROLE``, an exec'd one
    ``python -m fincoop_net ROLE`` (a child between its fork and its exec shows the
    launcher's own command line, ``run``)."""
    roles: dict[str, list[int]] = {}
    for pid, argv in kids.items():
        if forked:
            role = argv[1] if argv[:1] == ["fincoop"] else "?"
        else:
            role = argv[3] if argv[1:3] == ["-m", "fincoop_net"] else "?"
        roles.setdefault(role, []).append(pid)
    return roles


@pytest.mark.parametrize(
    "prefork", [pytest.param("1", marks=pytest.mark.paced), pytest.param("0", id="0-lockstep")]
)
def test_every_role_is_forked_unless_turned_off(tmp_path, prefork):
    """fincoop run forks the monitor, clock, world and robots (each shows ``fincoop ROLE``),
    also under ``--fault``, where each robot is released with its own shaper's endpoint (a
    realtime run); with FINCOOP_PREFORK=0 each is exec'd as ``python -m fincoop_net ROLE``, and
    that lockstep run is still simulate's bit for bit. Either way the summary's processes
    are exactly the launcher's children, one per role."""
    import time

    import numpy as np

    from fincoop_net.runlog import read_log
    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate

    forked = prefork == "1"
    out = tmp_path / "run"
    mode, duration = ("realtime", "3") if forked else ("lockstep", "1")
    cmd = [sys.executable, "-m", "fincoop_net", "run", "paper-ring5", "--mode", mode, "--duration", duration]
    cmd += ["--out", str(out), "--no-plot", "--no-progress"]
    if forked:
        cmd += ["--fault", "delay=20ms"]  # every robot behind a shaper of its own
    p = subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "FINCOOP_PREFORK": prefork},
    )
    try:
        deadline = time.monotonic() + 60
        if forked:
            while not (out / "run.fclog").is_file() or (out / "run.fclog").stat().st_size < 2_000:
                assert time.monotonic() < deadline and p.poll() is None, "no ticks"
                time.sleep(0.05)
            kids = _children_cmdlines(p.pid)
        else:
            # a lockstep run ticks only once every robot is up, and every role stays to its
            # end: the children are all there, exec'd, before the first tick
            while True:
                assert time.monotonic() < deadline and p.poll() is None, "the roles never all started"
                with contextlib.suppress(OSError):  # a child that just ended or just forked
                    kids = _children_cmdlines(p.pid)
                    roles = _roles(kids, forked)
                    if len(roles.get("robot", ())) == 5 and len(kids) == 8 and "?" not in roles:
                        break
                time.sleep(0.05)
        _, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    roles = _roles(kids, forked)
    assert sorted(roles) == ["clock", "monitor", "robot", "world"] and len(roles["robot"]) == 5, (roles, kids)
    s = json.loads((out / "summary.json").read_text())
    procs = dict(s["processes"])
    assert procs.pop("launcher") == p.pid
    assert set(procs.values()) == set(kids)
    assert all(procs[r] == roles[r][0] for r in ("monitor", "clock", "world"))
    if forked:  # each robot's traffic crossed its own shaper: it had that endpoint
        links = s["faults"]["links"]
        assert all(links[f"access/{i}"]["up"]["bytes_out"] > 5000 for i in range(5)), links
    else:  # the exec fallback: every role exec'd, as before; the run is still simulate's
        ticks = [rec for rec in read_log(out / "run.fclog").records if rec["kind"] == "tick"]
        ref = simulate(with_overrides(load("paper-ring5"), duration=1.0))
        assert np.abs(np.array([t["pos"] for t in ticks]) - ref.positions).max() <= 1e-9


def test_forked_robots_take_the_launchers_resolution_of_an_unchanged_file(tmp_path, monkeypatch):
    """load_role_scenario reuses a preloaded scenario only for the same path and the same
    text, without overrides; anything else is resolved again."""
    import fincoop_net.net.role as net
    from fincoop_net.net.options import RobotOptions
    from fincoop_net.scenario import resolve, to_toml

    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(resolve("paper-ring5").raw))
    monkeypatch.setattr(net, "_PRELOADED", {})
    net.preload_role_scenario(str(path))
    pre = next(iter(net._PRELOADED.values()))
    opts = RobotOptions(scenario=str(path), robot_id=0)
    assert net.load_role_scenario(opts) is pre
    again = net.load_role_scenario(RobotOptions(scenario=str(path), robot_id=0, robots=7))
    assert again is not pre and again.n == 7  # an override: resolved here
    path.write_text(path.read_text().replace("paper-ring5", "paper-ring5-edited", 1))
    edited = net.load_role_scenario(opts)
    assert edited is not pre and edited.name != pre.name  # the file changed: resolved again


def test_a_long_command_line_keeps_its_role_and_its_tail():
    """What ``ps`` shows of a forked child whose command line is longer than the launcher's:
    ``fincoop ROLE`` and the whole words of the tail that fit."""
    head, tail = b"fincoop\0monitor", b"run.toml\0--out\0/tmp/x\0--id\x007"
    assert spawner._fit(head, tail, 100) == head + b"\0" + tail  # it fits: all of it
    assert spawner._fit(head, tail, len(head) + 8) == head + b"\0--id\x007"
    assert spawner._fit(head, tail, len(head) + 7) == head + b"\0--id\x007"
    assert spawner._fit(head, tail, len(head) + 6) == head + b"\x007"  # "--id" no longer fits
    assert spawner._fit(head, tail, len(head) + 1) == head
    assert spawner._fit(head, tail, 10) == b"fincoop\0mo"
    assert spawner._fit(head, b"", 100) == head
