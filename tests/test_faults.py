"""The link shaper on loopback (plain sockets and real Zenoh), the --fault grammar, the plan."""

from __future__ import annotations

import contextlib
import re
import socket
import statistics
import struct
import subprocess
import sys
import textwrap
import time

import pytest
from helpers import LoopbackServer, examples, fincoop_in_process, world_stops
from hypothesis import given, settings
from hypothesis import strategies as st

from fincoop_net.net.faults.inject import FaultInjector, shaped_network
from fincoop_net.net.faults.plan import (
    FaultError,
    FaultPlan,
    LinkFault,
    ProcessFault,
    ShapeFault,
    parse_fault,
)
from fincoop_net.net.faults.shaper import CLEAR, LinkShaper, Shape

# ---------------------------------------------------------------- plain-socket helpers


def _client(sh: LinkShaper, timeout: float = 2.0) -> socket.socket:
    c = socket.create_connection(sh.address, timeout=timeout)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return c


def _recv_exact(c: socket.socket, n: int) -> bytes:
    got = b""
    while len(got) < n:
        d = c.recv(n - len(got))
        if not d:
            raise EOFError("closed")
        got += d
    return got


def _least_rtt(c: socket.socket, count: int = 15) -> float:
    """The least of ``count`` round trips: a busy host only ever adds to a round trip (the
    shaper's thread or the echo server waiting for a core), so the least is the link's own;
    a median took that wait in (115.9 ms measured for 100 asked, at a load of 47)."""
    _recv_exact_roundtrip(c)  # warm up: the first chunk also waits for the upstream connect
    rtts = []
    for _ in range(count):
        t = time.perf_counter()
        _recv_exact_roundtrip(c)
        rtts.append(time.perf_counter() - t)
    return min(rtts)


def _recv_exact_roundtrip(c: socket.socket) -> None:
    c.sendall(b"p" * 64)
    _recv_exact(c, 64)


# ---------------------------------------------------------------- the shaper


def test_no_shape_forwards_both_ways_and_counts(echo):
    with LinkShaper(upstream=("127.0.0.1", echo.port), name="t") as sh, _client(sh) as c:
        payload = bytes(range(256)) * 40
        c.sendall(payload)
        assert _recv_exact(c, len(payload)) == payload
        st_ = sh.stats()
    assert st_["up"]["bytes_in"] == st_["up"]["bytes_out"] == len(payload)
    assert st_["down"]["bytes_in"] == len(payload)
    assert st_["accepted"] == 1


@pytest.mark.parametrize(
    ("delay", "direction", "added"),
    [(0.05, "up", 0.05), (0.1, "down", 0.1), (0.05, "both", 0.1)],
)
@pytest.mark.realtime
def test_delay_is_added_within_15ms(echo, delay, direction, added):
    with LinkShaper(upstream=("127.0.0.1", echo.port)) as sh, _client(sh) as c:
        base = _least_rtt(c)
        sh.set(delay=delay, direction=direction)
        shaped = _least_rtt(c)
    measured = shaped - base
    assert abs(measured - added) <= 0.015, f"asked {added * 1e3:.0f} ms, measured {measured * 1e3:.1f} ms"


def _one_way(sh: LinkShaper, sink: LoopbackServer, count: int, gap_s: float) -> list[tuple[int, float]]:
    """Send ``count`` framed sequence numbers with their send time; return (seq, latency)."""
    sent: dict[int, float] = {}
    with _client(sh) as c:
        for i in range(count):
            sent[i] = time.monotonic()
            c.sendall(struct.pack("!I", i))
            time.sleep(gap_s)
        deadline = time.monotonic() + 3
        while sum(len(d) for _, d in sink.reads) < 4 * count and time.monotonic() < deadline:
            time.sleep(0.01)
    out, buf = [], b""
    for t, d in sink.reads:
        buf += d
        while len(buf) >= 4:
            (seq,) = struct.unpack("!I", buf[:4])
            buf = buf[4:]
            out.append((seq, t - sent[seq]))
    return out


@pytest.mark.realtime
def test_jitter_keeps_order_and_spreads_latency(sink):
    with LinkShaper(upstream=("127.0.0.1", sink.port), up=Shape(0.03, 0.02), seed=7) as sh:
        got = _one_way(sh, sink, 120, 0.004)
    seqs = [s for s, _ in got]
    lat = [x for _, x in got]
    assert seqs == list(range(120)), "jitter reordered or lost bytes"
    assert min(lat) >= 0.0095  # never earlier than delay - jitter
    # never later than delay + jitter, up to scheduling noise. The 75th percentile, not the
    # maximum: a stall of the host (tens of ms, docs/runtime.md "The VM's floor") holds back
    # every chunk in flight, and the half second of sending can see two of them.
    assert sorted(lat)[int(0.75 * len(lat))] <= 0.030 + 0.020 + 0.030
    assert statistics.pstdev(lat) > 0.003, "no jitter was applied"
    # order-preserving: later chunks wait for earlier ones, so the release times never decrease
    assert all(
        b >= a - 1e-9
        for a, b in zip([t for t, _ in sink.reads], [t for t, _ in sink.reads][1:], strict=False)
    )


@pytest.mark.realtime
def test_bandwidth_cap_within_20_percent(sink):
    rate = 200e3
    total = 240_000
    with LinkShaper(upstream=("127.0.0.1", sink.port), up=Shape(bandwidth_Bps=rate)) as sh, _client(sh) as c:
        c.sendall(b"b" * total)
        deadline = time.monotonic() + 5
        while sum(len(d) for _, d in sink.reads) < total and time.monotonic() < deadline:
            time.sleep(0.01)
        t_first = sh_first = sink.reads[0][0]
        t_last = sink.reads[-1][0]
    received = sum(len(d) for _, d in sink.reads)
    assert received == total
    first_len = len(sink.reads[0][1])
    measured = (received - first_len) / (t_last - t_first)
    assert abs(measured - rate) / rate <= 0.20, f"cap {rate:.0f} B/s, measured {measured:.0f} B/s"
    assert sh_first == t_first


def test_cut_blocks_and_heal_resumes(echo):
    with LinkShaper(upstream=("127.0.0.1", echo.port)) as sh, _client(sh, timeout=10.0) as c:
        _recv_exact_roundtrip(c)  # (the first one also waits for the upstream connect)
        sh.cut()
        assert sh.is_cut
        c.sendall(b"held")
        c.settimeout(0.4)
        with pytest.raises(TimeoutError):
            c.recv(16)
        sh.heal()
        c.settimeout(10.0)
        assert _recv_exact(c, 4) == b"held"  # hold mode: nothing lost, the connection stayed open
        assert sh.stats()["open"] == 1


def test_cut_in_drop_mode_discards(echo):
    with LinkShaper(upstream=("127.0.0.1", echo.port)) as sh, _client(sh, timeout=10.0) as c:
        _recv_exact_roundtrip(c)
        sh.cut("drop")
        c.sendall(b"lost")
        c.settimeout(0.4)
        with pytest.raises(TimeoutError):
            c.recv(16)
        sh.heal()
        c.sendall(b"kept")
        c.settimeout(10.0)
        assert _recv_exact(c, 4) == b"kept"
        assert sh.stats()["up"]["dropped_bytes"] == 4


def test_reset_closes_client_with_rst_and_accepts_again(echo):
    with LinkShaper(upstream=("127.0.0.1", echo.port)) as sh:
        c = _client(sh)
        _recv_exact_roundtrip(c)
        assert sh.reset() == 1
        with pytest.raises(ConnectionResetError):
            for _ in range(50):  # the RST may land after a first read returns nothing yet
                c.sendall(b"x")
                if not c.recv(16):
                    break
                time.sleep(0.01)
        c.close()
        with _client(sh) as c2:
            _recv_exact_roundtrip(c2)
        assert sh.stats()["resets"] == 1 and sh.stats()["accepted"] == 2


def test_upstream_down_resets_the_client_and_is_counted():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = s.getsockname()[1]  # closed again: nothing listens there
    with LinkShaper(upstream=("127.0.0.1", dead)) as sh:
        # The reset may reach the client while its connect() is still returning (loopback is
        # that fast: seen once in CI) or on its first read; either way it was reset.
        with pytest.raises((ConnectionResetError, EOFError)), _client(sh) as c:
            _recv_exact(c, 1)
        deadline = time.monotonic() + 5
        while sh.stats()["upstream_failures"] < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sh.stats()["upstream_failures"] == 1 and sh.stats()["open"] == 0


def test_close_joins_thread_and_bad_listen_is_clear(echo):
    sh = LinkShaper(upstream=("127.0.0.1", echo.port))
    thread = sh._thread
    sh.close()
    assert not thread.is_alive()
    with pytest.raises(OSError, match="cannot listen"):
        LinkShaper(listen=("127.0.0.1", echo.port), upstream=("127.0.0.1", echo.port))


# ---------------------------------------------------------------- real Zenoh through the shaper

_ECHO_ROUTER = textwrap.dedent(
    """
    import json, socket, sys, zenoh
    for _ in range(10):
        s = socket.socket(); s.bind(("127.0.0.1", 0)); port = s.getsockname()[1]; s.close()
        c = zenoh.Config()
        c.insert_json5("mode", '"router"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        try:
            session = zenoh.open(c)
            break
        except Exception:
            continue
    with session:
        pub = session.declare_publisher("faults/pong", express=True)
        sub = session.declare_subscriber("faults/ping")  # FIFO: handled on this thread
        print(port, flush=True)
        for sample in sub:
            if sample.payload.to_bytes() == b"quit":
                break
            pub.put(sample.payload.to_bytes())
        sub.undeclare()
        pub.undeclare()
    """
)


@pytest.mark.net
@pytest.mark.realtime
def test_zenoh_pubsub_round_trip_carries_the_delay():
    import json
    import queue

    import zenoh

    proc = subprocess.Popen([sys.executable, "-c", _ECHO_ROUTER], stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        with LinkShaper(upstream=("127.0.0.1", port), name="zenoh") as sh:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("scouting/gossip/enabled", "false")
            conf.insert_json5("connect/endpoints", json.dumps([sh.endpoint]))
            with zenoh.open(conf) as session:
                q: queue.SimpleQueue = queue.SimpleQueue()
                sub = session.declare_subscriber("faults/pong", lambda s: q.put(time.perf_counter()))
                pub = session.declare_publisher("faults/ping", express=True)

                def rtt(count: int = 12) -> float:
                    out = []
                    for i in range(count + 1):
                        t = time.perf_counter()
                        pub.put(str(i).encode())
                        out.append(q.get(timeout=5) - t)
                        time.sleep(0.01)
                    return statistics.median(out[1:])

                # the subscription reaches the router once the client is connected: wait for it
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    pub.put(b"warm")
                    with contextlib.suppress(queue.Empty):
                        q.get(timeout=0.2)
                        break
                base = rtt()
                sh.set(delay=0.05, direction="up")
                up_only = rtt()
                sh.set(delay=0.05, direction="both")
                both = rtt()
                pub.put(b"quit")
                assert proc.wait(timeout=5) == 0  # before the shaper closes: "quit" is delayed too
                sub.undeclare()
                pub.undeclare()
        ms = [round(x * 1e3, 2) for x in (base, up_only, both)]
        print(f"zenoh rtt (ms): base {ms[0]}, +50 ms up {ms[1]}, +50 ms both ways {ms[2]}")
        assert abs((up_only - base) - 0.05) <= 0.015, f"50 ms one way: +{(up_only - base) * 1e3:.1f} ms"
        assert abs((both - base) - 0.10) <= 0.015, f"50 ms each way: +{(both - base) * 1e3:.1f} ms"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------- the grammar

EXAMPLES = {
    "delay=100ms,jitter=20ms": ShapeFault("delay=100ms,jitter=20ms", Shape(0.1, 0.02)),
    "delay=200ms,link=1-2": ShapeFault("delay=200ms,link=1-2", Shape(0.2), link=(1, 2)),
    "bandwidth=10kB/s": ShapeFault("bandwidth=10kB/s", Shape(bandwidth_Bps=10e3)),
    "delay=50ms,robot=4@2s+1.5s": ShapeFault("delay=50ms,robot=4@2s+1.5s", Shape(0.05), 4, None, 2.0, 1.5),
    "cut=2-3@5s+3s": LinkFault("cut=2-3@5s+3s", "cut", None, (2, 3), 5.0, 3.0),
    "cut=3-2@5s,mode=drop": LinkFault("cut=3-2@5s,mode=drop", "cut", None, (2, 3), 5.0, None, "drop"),
    "cut=1@500ms+2s": LinkFault("cut=1@500ms+2s", "cut", 1, None, 0.5, 2.0),
    "reset=2-3@5s": LinkFault("reset=2-3@5s", "reset", None, (2, 3), 5.0),
    "kill=3@4s": ProcessFault("kill=3@4s", "kill", 3, 4.0),
    "restart=3@7s": ProcessFault("restart=3@7s", "restart", 3, 7.0),
    "pause=1@3s+2s": ProcessFault("pause=1@3s+2s", "pause", 1, 3.0, 2.0),
    "clock-restart@6s": ProcessFault("clock-restart@6s", "clock-restart", None, 6.0),
    "monitor-restart@6s": ProcessFault("monitor-restart@6s", "monitor-restart", None, 6.0),
    " Delay = 1.5s , bandwidth=2MB/s ": ShapeFault(" Delay = 1.5s , bandwidth=2MB/s ", Shape(1.5, 0, 2e6)),
}


@pytest.mark.parametrize("spec", list(EXAMPLES))
def test_every_example_parses(spec):
    assert parse_fault(spec) == EXAMPLES[spec]


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("", "empty"),
        ("delay=100", "needs a unit"),
        ("delay=fast", "not a duration"),
        ("delay=-5ms", "not a duration"),
        ("bandwidth=10kb/s", "units"),
        ("bandwidth=0kB/s", "> 0"),
        ("delay=100ms,link=1-1", "itself"),
        ("delay=100ms,link=a-b", "graph edge"),
        ("delay=100ms,robot=1,link=1-2", "not both"),
        ("cut=2-3", "needs a time"),
        ("kill=3", "needs a time"),
        ("kill=3@4s+2s", "instantaneous"),
        ("reset=1-2@4s+1s", "instantaneous"),
        ("pause=1@3s", "needs a duration"),
        ("pause=1@3s+0s", "> 0"),
        ("kill=3@4s,restart=3@5s", "one fault per spec"),
        ("delay=1ms,kill=3@4s", "cannot be combined"),
        ("teleport=3", "unknown key 'teleport'"),
        ("delay=1ms,delay=2ms", "twice"),
        ("delay=1ms@1s,jitter=1ms@2s", "only one @time"),
        ("cut=1-2@1s,link=1-2", "only goes with"),
        ("delay=1ms,mode=drop", "only goes with cut"),
        ("cut=1-2@1s,mode=soft", "mode=hold or mode=drop"),
        ("clock-restart=2@1s", "takes no value"),
        ("kill=@4s", "needs a value"),
        ("delay=1ms,,jitter=1ms", "empty item"),
        ("delay=5ms+1s", "must follow an '@time'"),
        ("delay=61s", "at most"),
        ("link=1-2", "no fault given"),
    ],
)
def test_bad_specs_say_what_is_wrong(spec, says):
    with pytest.raises(FaultError) as e:
        parse_fault(spec)
    msg = str(e.value)
    assert msg.startswith(f"--fault {spec!r}: ") and says in msg, msg
    assert "\n" not in msg


@settings(max_examples=examples(150), deadline=None)
@given(
    st.text(alphabet=st.sampled_from(list("delay=jitr,@+-0123456789.mskB/cuopkMbwnh ")), max_size=40)
    | st.text()
)
def test_random_specs_raise_only_value_errors(spec):
    try:
        f = parse_fault(spec)
    except FaultError as e:
        assert repr(spec) in str(e)
    else:
        assert isinstance(f, ShapeFault | LinkFault | ProcessFault)


# ---------------------------------------------------------------- the plan

RING5 = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 4)]


def test_plan_checks_ids_and_edges():
    with pytest.raises(FaultError, match="outside 0..4"):
        FaultPlan.from_specs(["kill=5@1s"], 5, RING5)
    with pytest.raises(FaultError, match="not an edge of the graph"):
        FaultPlan.from_specs(["cut=0-2@1s"], 5, RING5)
    assert FaultPlan.from_specs(["cut=0-2@1s"], 5).links() == ["edge/0-2"]  # no graph given: not checked


def test_plan_for_a_loaded_scenario_uses_its_graph():
    from fincoop_net.scenario import load

    scn = load("paper-ring5")
    plan = FaultPlan.for_scenario(["delay=200ms,link=4-0", "kill=4@1s"], scn)
    assert plan.n == 5 and plan.links() == ["edge/0-4"]
    with pytest.raises(FaultError, match="not an edge"):
        FaultPlan.for_scenario(["cut=0-2@1s"], scn)


def test_plan_links_and_composed_shapes():
    plan = FaultPlan.from_specs(
        [
            "delay=100ms,jitter=20ms",
            "delay=50ms,robot=2@5s+3s",
            "bandwidth=1MB/s,robot=2",
            "delay=200ms,link=1-2",
        ],
        5,
        RING5,
    )
    assert plan.links() == [f"access/{i}" for i in range(5)] + ["edge/1-2"]

    def same(a: Shape, b: Shape) -> bool:
        return (a.delay_s, a.jitter_s) == pytest.approx(
            (b.delay_s, b.jitter_s)
        ) and a.bandwidth_Bps == b.bandwidth_Bps

    assert same(plan.shape_at("access/2", 0), Shape(0.1, 0.02, 1e6))
    assert same(plan.shape_at("access/2", 6), Shape(0.15, 0.02, 1e6))
    assert same(plan.shape_at("access/2", 8), Shape(0.1, 0.02, 1e6))  # the window is [5, 8)
    assert same(plan.shape_at("access/3", 6), Shape(0.1, 0.02))
    assert same(plan.shape_at("edge/1-2", 0), Shape(0.2))
    sched = plan.schedule()
    assert [(a.t, a.kind, a.target, a.spec) for a in sched] == [
        (5.0, "shape", "access/2", "delay=50ms,robot=2@5s+3s"),
        (8.0, "shape", "access/2", "delay=50ms,robot=2@5s+3s"),
    ]
    assert same(sched[0].shape, Shape(0.15, 0.02, 1e6)) and same(sched[1].shape, Shape(0.1, 0.02, 1e6))


def test_schedule_is_time_ordered_with_cuts_merged():
    specs = [
        "restart=3@7s",
        "kill=3@4s",
        "cut=2-3@5s+3s",
        "cut=2-3@6s+4s",  # overlaps: one outage from 5 to 10
        "pause=1@3s+2s",
        "reset=2-3@5s",
        "clock-restart@6s",
        "monitor-restart@6s",
    ]
    sched = FaultPlan.from_specs(specs, 5, RING5).schedule()
    got = [(a.t, a.kind, a.target) for a in sched]
    assert got == [
        (3.0, "pause", "robot/1"),
        (4.0, "kill", "robot/3"),
        (5.0, "cut", "edge/2-3"),
        (5.0, "resume", "robot/1"),
        (5.0, "reset", "edge/2-3"),
        (6.0, "restart", "clock"),
        (6.0, "restart", "monitor"),
        (7.0, "restart", "robot/3"),
        (10.0, "heal", "edge/2-3"),
    ]
    assert sched[2].spec == "cut=2-3@5s+3s" and sched[-1].spec == "cut=2-3@6s+4s"
    ev = sched[2].event()
    assert ev == {"t": 5.0, "fault": "cut=2-3@5s+3s", "action": "cut", "target": "edge/2-3", "mode": "hold"}


def test_injector_applies_link_actions_and_hands_process_actions_over(echo):
    plan = FaultPlan.from_specs(["delay=20ms@1s+1s,link=0-1", "cut=0-1@1.5s+1s", "kill=1@1.2s"], 2, [(0, 1)])
    with shaped_network(plan, echo.port) as net:
        assert net.robot_endpoint == [f"tcp/127.0.0.1:{echo.port}"] * 2  # no access link touched
        assert net.via[0][1] == net.via[1][0] == net.shapers["edge/0-1"].endpoint
        sh = net.shapers["edge/0-1"]
        assert sh.shape("down") == CLEAR
        procs, events = [], []
        inj = FaultInjector(plan, net, procs.append, events.append)
        assert inj.poll(0.5) == []
        inj.poll(1.3)
        assert sh.shape("down") == Shape(0.02) and sh.shape("up") == CLEAR
        assert [(a.kind, a.target) for a in procs] == [("kill", "robot/1")]
        inj.poll(2.0)
        assert sh.is_cut and sh.shape("down") == CLEAR
        inj.poll(10)
        assert not sh.is_cut
    assert [e["action"] for e in events] == ["shape", "kill", "cut", "shape", "heal"]
    assert all("error" not in e for e in events)


def test_shaped_network_starts_with_static_shapes_and_cuts(echo):
    plan = FaultPlan.from_specs(["delay=30ms", "cut=1@0s+1s"], 2)
    with shaped_network(plan, echo.port) as net:
        assert set(net.shapers) == {"access/0", "access/1"}
        assert net.shapers["access/0"].shape("up") == Shape(0.03)
        assert net.shapers["access/0"].shape("down") == CLEAR
        assert net.shapers["access/1"].is_cut and not net.shapers["access/0"].is_cut
        assert net.robot_endpoint[0] == net.shapers["access/0"].endpoint
        assert [e["action"] for e in plan.describe()] == ["shape", "shape", "cut", "heal"]


# ---------------------------------------------------------------- fincoop run --fault, end to end

SW = "paper-ring5"


def _fincoop_run(out, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``fincoop run`` (its own router on a free port: runs never meet) into ``out``."""
    argv = [sys.executable, "-m", "fincoop_net", "run", SW, "--out", str(out), "--no-plot", "--no-progress"]
    return subprocess.run([*argv, *args], capture_output=True, text=True, timeout=timeout)


def _summary(out) -> dict:
    import json

    return json.loads((out / "summary.json").read_text())


def _records(out) -> list[dict]:
    from fincoop_net.runlog import read_log

    lg = read_log(out / "run.fclog")
    assert lg.header is not None and lg.skipped_records == 0
    return lg.records


def _fault_events(records: list[dict]) -> list[dict]:
    return [r["detail"] for r in records if r["kind"] == "event" and r["event"] == "fault"]


def _positions(records: list[dict]):
    import numpy as np

    ticks = [r for r in records if r["kind"] == "tick"]
    return [r["k"] for r in ticks], np.array([r["pos"] for r in ticks])


@pytest.mark.net
def test_lockstep_under_delay_and_jitter_equals_simulate(tmp_path):
    import numpy as np

    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate

    out = tmp_path / "run"
    r = _fincoop_run(out, "--mode", "lockstep", "--duration", "1", "--fault", "delay=30ms,jitter=10ms")
    assert r.returncode == 0, r.stderr
    records = _records(out)
    ks, pos = _positions(records)
    ref = simulate(with_overrides(load(SW), duration=1.0))
    assert ks == list(range(101))
    assert np.abs(pos - ref.positions).max() <= 1e-9
    s = _summary(out)
    assert s["completed"] and s["collisions"] == 0
    # the delay was really on the links: every step waited for states 30 +- 10 ms late
    assert s["step_latency_ms"]["p50"] >= 20.0, s["step_latency_ms"]
    for i in range(5):
        assert s["faults"]["links"][f"access/{i}"]["up"]["bytes_out"] > 5000
    evs = _fault_events(records)
    assert sorted(e["target"] for e in evs) == [f"access/{i}" for i in range(5)]
    assert all(e["fault"] == "delay=30ms,jitter=10ms" and e["delay_s"] == 0.03 for e in evs)
    # the run table names the fault (lockstep plans no command lead)
    assert "(lockstep; fault delay=30ms,jitter=10ms)" in r.stdout, r.stdout
    assert "command lead" not in r.stdout and s["faults"]["command_lead_ticks"] == 0


@pytest.mark.net
def test_lockstep_survives_cuts_pauses_and_restarts_exactly(tmp_path):
    """Lockstep under a cut and a pause longer than the lease (the sessions are dropped), a
    reset, a robot killed and restarted, a clock restart and a monitor restart: every
    recorded tick is still simulate's, bit for bit, and nothing was rejected."""
    import numpy as np

    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate

    out = tmp_path / "run"
    faults = ["delay=10ms", "cut=2-3@0.3s+2.2s", "pause=1@0.5s+2.2s", "reset=4@1s"]
    faults += ["kill=0@3s", "restart=0@3.6s", "clock-restart@4.2s", "monitor-restart@4.8s"]
    args = ["--mode", "lockstep", "--duration", "2"]
    r = _fincoop_run(out, *args, *(a for f in faults for a in ("--fault", f)), timeout=150)
    assert r.returncode == 0, r.stderr
    records = _records(out)
    ks, pos = _positions(records)
    ref = simulate(with_overrides(load(SW), duration=2.0))
    assert np.abs(pos - ref.positions[ks]).max() <= 1e-9
    s = _summary(out)
    assert s["stop_reason"] == "done" and s["collisions"] == 0 and s["ticks"] == 200
    assert s["messages"]["rejected"] == 0  # catch-up re-sends are not junk
    assert np.abs(np.array(s["final_positions"]) - ref.positions[-1]).max() <= 1e-9
    gap = [r["detail"] for r in records if r["kind"] == "event" and r["event"] == "monitor_gap"]
    assert len(gap) == 1 and len(ks) == 201 - gap[0]["lost_ticks"]
    # the monitor's gap is ticks not recorded: not completed, and the verdict says so
    assert s["completed"] is (gap[0]["lost_ticks"] == 0)
    assert s["verdict"] == "degraded" or not gap[0]["lost_ticks"], s["verdict_reasons"]
    actions = {(e["action"], e["target"]) for e in _fault_events(records)}
    want = {("cut", "edge/2-3"), ("heal", "edge/2-3"), ("pause", "robot/1"), ("resume", "robot/1")}
    want |= {("reset", "access/4"), ("kill", "robot/0"), ("restart", "robot/0")}
    want |= {("restart", "clock"), ("restart", "monitor")}
    assert want <= actions, want - actions
    assert all("error" not in e for e in _fault_events(records))


@pytest.fixture(scope="module")
def link_fault_run(tmp_path_factory):
    """One realtime run with a fault of every link kind, and a pause."""
    out = tmp_path_factory.mktemp("links") / "run"
    faults = [
        "delay=50ms,jitter=10ms,link=1-2",  # one edge only
        "bandwidth=20kB/s,robot=3",
        "cut=2-3@1.5s+3.5s",  # an edge, well past the 2 s lease (detected in 1.8-2.0 s)
        "cut=0@2s+1s,mode=drop",  # a robot's whole link, shorter than the lease
        "reset=4@2.5s",
        "pause=1@3s+2.5s",
    ]
    r = _fincoop_run(out, "--duration", "9", *(a for f in faults for a in ("--fault", f)))
    return out, r


@pytest.mark.net
@pytest.mark.realtime
def test_link_faults_realtime_run_completes_without_collision(link_fault_run):
    import json

    out, r = link_fault_run
    assert r.returncode == 0, r.stderr
    s = _summary(out)
    assert s["completed"] and s["collisions"] == 0 and s["ticks"] == 900
    procs = json.loads((out / "processes.json").read_text())
    assert all(v["exit"] == 0 for k, v in procs.items() if k != "router"), procs  # no crash
    records = _records(out)
    done = {(e["action"], e["target"]) for e in _fault_events(records)}
    assert done >= {
        ("shape", "edge/1-2"),
        ("shape", "access/3"),
        ("cut", "edge/2-3"),
        ("heal", "edge/2-3"),
        ("cut", "access/0"),
        ("heal", "access/0"),
        ("reset", "access/4"),
        ("pause", "robot/1"),
        ("resume", "robot/1"),
    }, done
    assert not [e for e in _fault_events(records) if "error" in e]
    links = s["faults"]["links"]
    assert links["edge/2-3"]["accepted"] >= 3  # the cut outlasted the lease: the edge sessions came back
    assert links["access/0"]["up"]["dropped_bytes"] > 0  # mode=drop threw bytes away
    assert links["access/4"]["resets"] >= 1 and links["access/4"]["accepted"] >= 2  # reset, reconnected
    assert links["edge/1-2"]["down"]["bytes_out"] > 10000  # robots 1 and 2 heard each other there
    # robots 1 and 2 hear each other on the edge session only, and still every tick or so
    per = s["robot_stats"]["2"]["per_sender"]
    assert per["1"] > 400, per


@pytest.mark.net
@pytest.mark.realtime
def test_paused_robot_is_detected_after_the_lease_and_comes_back(link_fault_run):
    out, r = link_fault_run
    assert r.returncode == 0, r.stderr
    rec = {(e["action"], e["target"]): e for e in _summary(out)["recovery"]}
    pause, resume = rec[("pause", "robot/1")], rec[("resume", "robot/1")]
    assert 1.0 <= pause["detected_s"] <= 3.0, pause  # liveliness lease: 2 s
    assert resume["back_s"] is not None and resume["back_s"] < 1.5, resume
    assert rec[("reset", "access/4")]["back_s"] < 1.0


@pytest.mark.net
@pytest.mark.realtime
def test_realtime_robust_law_under_100ms_delay_tracks_as_without(tmp_path):
    """docs/model.md §7: 100 ms on every link; the robust law's tracking error stays within 1.5x of
    the no-delay one (simulate's, over the same window), with 0 collisions. The consensus
    exchange under delay is measured here, on the paper's point robots moving themselves
    (--plant self): with a plant, the delay also reaches the control loop (a command lands
    100 ms after its pose), which the law must plan for and which makes it slower
    (docs/model.md §10) -- another experiment."""
    import numpy as np

    from fincoop_net.core import metrics
    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate

    out = tmp_path / "run"
    argv = [sys.executable, "-m", "fincoop_net", "run", "paper-points5", "--plant", "self", "--out", str(out)]
    argv += ["--no-plot", "--no-progress", "--duration", "12", "--fault", "delay=100ms"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = _summary(out)
    assert s["collisions"] == 0 and s["completed"]
    assert s["latency_ms"]["p50"] >= 95.0  # the delay was there
    # the run table: the fault, the lead the launcher chose for it (ceil((D + 0.02 s) rate) + 1)
    assert "(realtime; fault delay=100ms)" in r.stdout, r.stdout
    assert s["faults"]["command_lead_ticks"] == 13
    lead_row = r"command lead \(commands planned ahead\)\s*│\s*13 ticks \(0\.13 s\)"
    assert re.search(lead_row, r.stdout), r.stdout
    assert f"late states (robot-ticks) │ {s['late_states']}".replace(" ", "") in r.stdout.replace(" ", "")
    ks, pos = _positions(_records(out))
    ref = simulate(with_overrides(load("paper-points5"), duration=12.0))
    off = np.zeros((5, 2))
    ks = np.array(ks)
    window = ks >= 800
    e_run = metrics.tracking_error(pos[window], off, ref.targets[ks[window]]).mean()
    e_ref = metrics.tracking_error(ref.positions[800:], off, ref.targets[800:]).mean()
    print(f"tracking error over 8-12 s: {e_run:.4f} at 100 ms, {e_ref:.4f} without delay")
    assert e_run <= 1.5 * e_ref


def test_run_refuses_bad_faults_in_one_line(tmp_path):
    for args, says in [
        (["--fault", "delay=100"], "needs a unit"),
        (["--fault", "cut=0-2@1s"], "not an edge of the graph"),
        (["--mode", "lockstep", "--fault", "kill=1@1s"], "lockstep cannot finish without robot 1"),
    ]:
        # refused before anything starts: the app in this process says what the process would
        r = fincoop_in_process("run", SW, "--out", str(tmp_path / "x"), "--no-plot", "--no-progress", *args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and says in lines[0], r.stderr
        assert not (tmp_path / "x").exists()


def test_fault_records_round_trip_and_junk_is_refused(tmp_path):
    from fincoop_net.net.faults.events import decode_fault_event, encode_fault_event, read_fault_file

    ev = {
        "seq": 3,
        "t": 1.0,
        "at": 1.01,
        "wall": 1e9,
        "fault": "kill=1@1s",
        "action": "kill",
        "target": "robot/1",
    }
    assert decode_fault_event(encode_fault_event(ev)) == ev
    for junk in [b"", b"\xff\xfe", b"[1,2]", b'{"seq": "3"}', b'{"seq": 1, "fault": 1}', b"{" * 5000]:
        with pytest.raises(ValueError):
            decode_fault_event(junk)
    bad = dict(ev, t=float("nan"))
    with pytest.raises(ValueError):
        encode_fault_event(bad)
    f = tmp_path / "faults.jsonl"
    f.write_bytes(encode_fault_event(ev) + b"\n" + b'torn {"se' + b"\n" + encode_fault_event(dict(ev, seq=4)))
    assert [e["seq"] for e in read_fault_file(f)] == [3, 4]
    assert read_fault_file(tmp_path / "missing.jsonl") == []


@pytest.mark.net
@pytest.mark.realtime
def test_slow_monitor_link_does_not_slow_the_swarm(tmp_path):
    """A monitor behind a 20 kB/s link with a 64 kB queue (so TCP back-pressure reaches the
    router: the swarm sends it more than that) falls seconds behind, while a second
    monitor on a direct link sees the swarm as in a no-fault run: states are queued per
    link, never held up for everyone by the slowest subscriber."""
    import json

    from fincoop_net.net.session import free_port, loopback_endpoint
    from fincoop_net.runlog import read_log

    port = free_port()
    ep = loopback_endpoint(port)
    fincoop = [sys.executable, "-m", "fincoop_net"]
    common = ["--scenario", "paper-ring5", "--mode", "realtime", "--duration", "10"]
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        with open(tmp_path / f"{name}.log", "wb") as log:
            p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    try:
        start("clock", [*fincoop, "clock", *common, "-l", ep])  # the clock is the router here
        with LinkShaper(("127.0.0.1", 0), ("127.0.0.1", port), down=Shape(bandwidth_Bps=20e3),
                        queue_limit=65536, name="monitor-link") as sh:  # fmt: skip
            deadline = time.monotonic() + 20
            while True:  # the clock's router listens
                with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
                    break
                assert time.monotonic() < deadline, (tmp_path / "clock.log").read_text()
                time.sleep(0.1)
            mon = ["monitor", *common, "--no-progress", "--no-table", "--out"]
            lagging = start("slow", [*fincoop, *mon, str(tmp_path / "slow"), "-e", sh.endpoint])
            direct = start("direct", [*fincoop, *mon, str(tmp_path / "direct"), "-e", ep])
            start("world", [*fincoop, "world", *common, "-e", ep])  # the plant the robots answer
            robots = [
                start(f"robot{i}", [*fincoop, "robot", "--id", str(i), *common, "-e", ep]) for i in range(5)
            ]
            assert direct.wait(timeout=90) == 0, (tmp_path / "direct.log").read_text()[-2000:]
            for i, r in enumerate(robots):
                assert r.wait(timeout=30) == 0, (tmp_path / f"robot{i}.log").read_text()[-2000:]
            stats = sh.stats()["down"]
            lagging.wait(timeout=60)  # its link dies with the clock's router: it waits, then says why
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    fast = json.loads((tmp_path / "direct" / "summary.json").read_text())
    print("direct monitor:", fast["latency_ms"], "missed", fast["missed_ticks"], "shaper down", stats)
    assert stats["bytes_in"] > 150e3 and stats["bytes_out"] < 0.9 * stats["bytes_in"]  # it was slow
    assert fast["collisions"] == 0 and fast["ticks"] == 1000
    assert fast["missed_ticks"] < 0.05 * 5 * 1000, fast["missed_ticks"]
    if fast["settling_time_s"] is None:  # a host stall late in the run (test_runtime's settling test)
        records = read_log(tmp_path / "direct" / "run.fclog").records
        assert [t for t, idle in world_stops(records) if t >= 8.0 and len(idle) == 5], "did not settle"
    else:
        assert fast["tracking_error"]["final"] < 0.01
    slow = tmp_path / "slow" / "summary.json"
    if slow.exists():  # it may give up: the run ends while its link is seconds behind
        assert json.loads(slow.read_text())["latency_ms"]["p50"] > 1000
    log = (tmp_path / "slow.log").read_text()
    assert lagging.returncode == 1 and "s behind the clock" in log, log[-2000:]


def test_the_world_waits_for_a_restarted_clock_as_the_monitor_does(tmp_path):
    """A restarted clock comes back in seconds on a loaded host: in a run with faults the world
    gets the monitor's --clock-grace (its 2 s default once ended such a run: "the clock left
    without a stop message" 2 ms before the new clock was up), forked or exec'd alike."""
    from fincoop_net.net import launcher

    ep = "tcp/127.0.0.1:7447"
    plan = launcher.plan_run(SW, mode="lockstep", out=tmp_path / "a", faults=("clock-restart@1s",))
    world = launcher._world_options(plan, ep, None)
    assert world.clock_grace == launcher._monitor_options(plan, ep, None, 0.0).clock_grace == 30.0
    argv = launcher.exec_argv(world)
    assert argv[argv.index("--clock-grace") + 1] == "30.0"
    plain = launcher.plan_run(SW, mode="lockstep", out=tmp_path / "b")
    assert launcher._world_options(plain, ep, None).clock_grace == 2.0
