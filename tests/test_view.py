"""The live view (fincoop_net/view.py) against a real swarm, read by a Foxglove WebSocket client
(scripts/foxglove_client.py: the protocol by hand, not foxglove-sdk). The robots it receives
must be where the monitor's log says they were at the tick each robot entity names.
"""

from __future__ import annotations

import base64
import contextlib
import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import load_file

from fincoop_net.net.session import free_port, loopback_endpoint

try:
    from fincoop_net.rundata import load_run
except ImportError:
    from fincoop_net.replay import load_run

pytestmark = pytest.mark.net
_client = load_file("scripts/foxglove_client.py")
FoxgloveClient, SUBPROTOCOLS = _client.FoxgloveClient, _client.SUBPROTOCOLS


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fincoop_net", *args]


def _popen(argv: list[str], out: Path | None, err: Path) -> subprocess.Popen:
    """A child with stdout/stderr in files (the child holds its own descriptors)."""
    with open(err, "wb") as e, open(out or err.with_suffix(".out"), "wb") as o:
        return subprocess.Popen(argv, stdout=o if out else subprocess.DEVNULL, stderr=e)


class StuckClient:
    """A client that does the WebSocket handshake by hand on a socket with a tiny receive buffer,
    reads the advertise message, subscribes to every channel and then never reads again."""

    def __init__(self, port: int) -> None:
        import os

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connect: a tiny window
        self.sock.settimeout(10)
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n"
            ).encode()
        )
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self._read()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head[:100]
        channels = None
        while channels is None:
            opcode, payload = self._frame()
            if opcode == 1 and json.loads(payload).get("op") == "advertise":
                channels = json.loads(payload)["channels"]
        subs = [{"id": j + 1, "channelId": c["id"]} for j, c in enumerate(channels)]
        self._send_text(json.dumps({"op": "subscribe", "subscriptions": subs}).encode())

    def _read(self) -> bytes:
        chunk = self.sock.recv(4096)
        assert chunk, "closed during the handshake"
        return chunk

    def _need(self, n: int) -> bytes:
        while len(self.buf) < n:
            self.buf += self._read()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _frame(self) -> tuple[int, bytes]:
        b0, b1 = self._need(2)
        n = b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", self._need(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", self._need(8))
        return b0 & 0x0F, self._need(n)

    def _send_text(self, data: bytes) -> None:
        import os

        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def unread_bytes(self) -> int:
        """What reached this socket and was never read (the rest the server dropped or holds)."""
        self.sock.setblocking(False)
        total = 0
        with contextlib.suppress(BlockingIOError, ConnectionError):
            while chunk := self.sock.recv(1 << 16):
                total += len(chunk)
        return total

    def close(self) -> None:
        self.sock.close()


def _wait_file(path: Path, proc: subprocess.Popen, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file() and path.read_text().strip():
            return path.read_text().strip()
        assert proc.poll() is None, f"view exited early: {proc.returncode}"
        time.sleep(0.05)
    raise AssertionError(f"{path} never written")


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=10)
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.timeout(180)
@pytest.mark.realtime  # the view keeps up with the run to its end (a tick of its last second)
def test_view_shows_the_robots_where_the_log_has_them(tmp_path) -> None:
    ep = loopback_endpoint(free_port())
    ws_port = free_port()
    out = tmp_path / "run"
    common = ["--mode", "realtime", "--duration", "5"]
    run = _popen(
        _cmd("run", "paper-ring5", *common, "-l", ep, "--out", str(out), "--no-plot", "--no-progress"),
        None,
        tmp_path / "run.err",
    )
    ws = ["--ws", f"127.0.0.1:{ws_port}", "--ready-file", str(tmp_path / "url")]
    view = _popen(
        _cmd("view", "-s", "paper-ring5", "-e", ep, *ws), tmp_path / "view.out", tmp_path / "view.err"
    )
    try:
        url = _wait_file(tmp_path / "url", view)
        assert url == f"ws://localhost:{ws_port}"
        client = FoxgloveClient(f"ws://127.0.0.1:{ws_port}")
        assert {t: c["schemaName"] for t, c in client.channels.items()} == {
            "/fincoop/scene/world": "foxglove.SceneUpdate",
            "/fincoop/scene": "foxglove.SceneUpdate",
            "/fincoop/robots/poses": "foxglove.PosesInFrame",
            "/tf": "foxglove.FrameTransforms",
        }
        client.subscribe("/fincoop/scene", "/fincoop/scene/world", "/tf")
        got = list(client.messages(timeout=60))  # until the view stops with the run
        client.close()
        assert run.wait(timeout=60) == 0
        assert view.wait(timeout=20) == 0
    finally:
        _stop(run, view)
    log = load_run(out)
    row_of = {int(k): r for r, k in enumerate(log.ks)}
    scenes = [m for t, _, m in got if t == "/fincoop/scene"]
    assert len(scenes) >= 30, f"only {len(scenes)} frames"
    checked = 0
    ticks = set()
    for s in scenes:
        robots = [e for e in s.entities if e.id.startswith("robot/")]
        for e in robots:
            i = int(e.id.split("/")[1])
            meta = {kv.key: kv.value for kv in e.metadata}
            k = int(meta["k"])
            p = log.positions[row_of[k], i]
            if np.isnan(p).any():
                continue  # the monitor did not get this state in time (a realtime 'missing')
            (c,) = e.cylinders
            assert (c.pose.position.x, c.pose.position.y) == tuple(p), (i, k)
            assert c.size.x == 2 * log.scenario.radius
            checked += 1
            ticks.add(k)
    assert checked >= 5 * 30 and len(ticks) >= 30
    assert max(ticks) >= 400  # it followed the run to its end (5 s at 100 Hz: tick 500)
    world = [m for t, _, m in got if t == "/fincoop/scene/world"]
    assert world, "the static scene is sent on subscribe"
    obstacles = {e.id: e for e in world[0].entities}["obstacles"].cylinders
    assert [(c.pose.position.x, c.pose.position.y, c.size.x / 2) for c in obstacles] == [
        (*o.center, o.radius) for o in log.scenario.obstacles
    ]
    tfs = [m for t, _, m in got if t == "/tf"]
    assert tfs and {tr.child_frame_id for tr in tfs[-1].transforms} == {f"robot_{i}" for i in range(log.n)}
    assert "frames" in (tmp_path / "view.out").read_text()


def _run_realtime(
    tmp_path: Path, name: str, *extra: str, stuck_port: int | None = None
) -> tuple[dict, str, int | None]:
    """A realtime paper-ring5 run (``fincoop run``); with ``stuck_port``, a client that connects to
    its live view, subscribes to every channel and then never reads. Returns (summary, view log,
    bytes that reached the stuck client: what the kernel buffers held, read after the run)."""
    out = tmp_path / name
    argv = _cmd("run", "paper-ring5", "--mode", "realtime", "--duration", str(STUCK_S), "--out", str(out))
    run = _popen([*argv, "--no-plot", "--no-progress", *extra], None, tmp_path / f"{name}.err")
    client, got = None, None
    try:
        if stuck_port is not None:
            deadline = time.monotonic() + 30
            while client is None:
                try:
                    client = StuckClient(stuck_port)  # subscribes to every channel, never reads again
                except (OSError, AssertionError):
                    assert time.monotonic() < deadline and run.poll() is None, "the live view never came up"
                    time.sleep(0.1)
        assert run.wait(timeout=90) == 0, (tmp_path / f"{name}.err").read_text()[-2000:]
        if client is not None:
            got = client.unread_bytes()
    finally:
        _stop(run)
        if client is not None:
            client.close()
    view_log = out / "processes" / "view.log"
    text = view_log.read_text() if view_log.is_file() else ""
    return json.loads((out / "summary.json").read_text()), text, got


STUCK_S = 5  # each run's duration: the view joins within its first second, at 30 frames a second


@pytest.mark.timeout(240)
@pytest.mark.realtime
def test_stuck_client_does_not_slow_the_swarm(tmp_path) -> None:
    port = free_port()
    base, _, _ = _run_realtime(tmp_path, "plain")
    stuck, view_log, got = _run_realtime(tmp_path, "stuck", "--view-at", f"127.0.0.1:{port}", stuck_port=port)
    ticks = STUCK_S * 100
    print("missed ticks: without view", base["missed_ticks"], "with a stuck client", stuck["missed_ticks"])
    # unchanged: both at the noise floor of this host (0 on a quiet one), 20 robot-ticks at most
    # (one stall of the host of ~40 ms skips 4 ticks of each robot; a blocked view, hundreds)
    assert stuck["missed_ticks"] <= base["missed_ticks"] + 20, (stuck["missed_ticks"], base["missed_ticks"])
    assert stuck["completed"] and stuck["ticks"] == ticks
    # the view kept up with the swarm the whole run: from the tick it joined at (the swarm does
    # not wait for it; it comes up within the first second), every state of every robot, up
    # to the last tick, and frames throughout -- but for the ticks a robot skipped (it sends no
    # state for those: missed_ticks) and the states a robot ahead of the others sent just
    # before the view's subscription was in place (one or two ticks of skew at the join)
    (line,) = [ln for ln in view_log.splitlines() if ln.startswith("view: ")]
    frames, states = int(line.split()[1]), int(line.split()[3])
    first = int(line.split("first tick ")[1].split(",")[0])
    assert f"newest tick {ticks - 1}" in line and 0 <= first < 100, line
    assert states >= 5 * (ticks - first) - stuck["missed_ticks"] - 2 * 5 and frames >= STUCK_S * 10, (
        line,
        stuck["missed_ticks"],
    )
    # (at 5 robots the whole run's frames may fit in the kernel's socket buffers: the drops
    # themselves are shown by test_stuck_client_drops_frames_without_blocking)
    print(f"the stuck client got {got} bytes; the view sent {frames} frames")


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_stuck_client_drops_frames_without_blocking() -> None:
    """The view's server (fincoop_net.view.foxglove_server) with a client that never reads: 100-robot
    frames logged as fast as they can be built never wait for it, and most of them never reach it."""
    import queue

    from fincoop_net import foxglove as fx
    from fincoop_net.view import foxglove_server

    n = 100
    pos = np.random.default_rng(1).uniform(-5, 5, (n, 2))
    scene = fx.swarm_update(
        0, list(range(n)), pos, radius=0.1, colors=fx.robot_colors(n), ks=[0] * n, ts=[0.0] * n
    )
    size = len(scene.encode())
    port = free_port()
    with foxglove_server("127.0.0.1", port, "test", queue.SimpleQueue(), backlog=8) as (_, chans):
        client = StuckClient(port)
        deadline = time.monotonic() + 5
        while not chans[fx.TOPIC_SCENE].has_sinks():  # the subscription is in
            assert time.monotonic() < deadline
            time.sleep(0.01)
        frames, slowest = 2000, 0.0
        for _ in range(frames):
            t0 = time.perf_counter()
            chans[fx.TOPIC_SCENE].log(scene)
            slowest = max(slowest, time.perf_counter() - t0)
        time.sleep(0.5)
        got = client.unread_bytes()
        client.close()
    sent = frames * size
    print(f"{frames} frames of {size} B: slowest log() {slowest * 1e3:.2f} ms, client got {got} of {sent} B")
    assert slowest < 0.05  # never waits for the client (a blocked send would stall for ever)
    assert got < sent / 2  # most frames were dropped for it


@pytest.mark.timeout(120)
def test_run_view_at_port_zero_serves_where_it_says(tmp_path) -> None:
    """``fincoop run --view-at 127.0.0.1:0``: the URL printed (before the swarm starts) is where
    the view serves -- a client connects there and gets every robot's frames to the run's end."""
    out = tmp_path / "run"
    argv = _cmd("run", "paper-ring5", "--mode", "lockstep", "--duration", "3", "--out", str(out))
    argv += ["--no-plot", "--no-progress", "--view-at", "127.0.0.1:0"]
    with open(tmp_path / "run.out", "wb") as o:
        run = subprocess.Popen(argv, stdout=o, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        lines = []
        while not (lines and lines[-1].startswith("fincoop: live view at ")):
            line = run.stderr.readline()
            assert line, f"no URL printed: {lines}"
            lines.append(line)
        port = int(lines[-1].split("ws://localhost:")[1].split()[0])
        assert port > 0
        client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        client.subscribe("/fincoop/scene")
        got = [m for t, _, m in client.messages(timeout=90) if t == "/fincoop/scene"]
        rest = run.stderr.read()
        assert run.wait(timeout=60) == 0, rest
    finally:
        if client is not None:
            client.close()
        _stop(run)
    stdout = (tmp_path / "run.out").read_text()
    start = f"fincoop: running paper-ring5: 5 robots, lockstep, 3 s at 100 Hz, into {out}"
    assert stdout.startswith(start) and "paper-ring5 (lockstep)" in stdout, stdout[:500]  # issue 27.8
    assert f"ws://localhost:{port}" in (out / "processes" / "view.log").read_text()
    robots = {e.id for s in got for e in s.entities if e.id.startswith("robot/")}
    assert robots == {f"robot/{i}" for i in range(5)} and len(got) >= 5, (len(got), robots)
    ticks = [int({kv.key: kv.value for kv in e.metadata}["k"]) for e in got[-1].entities if e.id == "robot/0"]
    assert ticks and ticks[0] >= 250, ticks  # it followed the run to (near) its end, tick 300
    # the view's closing line on the terminal, not only in processes/view.log
    (closing,) = [ln for ln in rest.splitlines() if ln.startswith("fincoop: view: ")]
    assert (
        "no client subscribed" not in closing
        and closing.removeprefix("fincoop: ") in (out / "processes" / "view.log").read_text()
    )
