"""The live view: a read-only role that joins a running swarm over Zenoh, like the monitor, and
serves what it hears to Foxglove over the Foxglove WebSocket protocol (foxglove-sdk's server).

    fincoop view [-s SCENARIO] [-e tcp/HOST:7447] [--swarm NAME] [--ws HOST:PORT]
    fincoop run --view [HOST:PORT]                 (the launcher starts one beside the monitor)

then open https://app.foxglove.dev/ -> "Open connection" -> ws://localhost:8765 (the default).
The channels are those of the MCAP export's Foxglove side (fincoop_net/foxglove.py):
``/fincoop/scene/world`` (workspace, obstacles, target path; sent again every WORLD_EVERY_S
and whenever a client subscribes), ``/fincoop/scene`` (robot disks, the target),
``/fincoop/robots/poses``, ``/tf``.

It subscribes to ``fincoop/<swarm>/clock`` and ``fincoop/<swarm>/robot/*/state`` (and, when a
world role publishes them, ``fincoop/<swarm>/robot/*/pose`` with x, y, heading); it declares no
liveliness token and publishes nothing on Zenoh, so the swarm neither waits for it nor hears it.

A viewer never slows the swarm: the Zenoh callbacks only put (key, bytes) on a queue; one loop
decodes, keeps the newest state per robot and, at most ``fps`` times a second, builds one frame
from the newest states and logs it on the SDK's channels. The SDK hands each message to every
client's bounded queue (``backlog`` messages) and drops the oldest when a client does not read:
a slow or stuck client loses frames, the loop and the Zenoh callbacks never wait for it.
Frames are built only while a client is subscribed. The view ends at the clock's stop message
(or SIGTERM/SIGINT) and prints one line: frames sent, states heard, rejected messages.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from fincoop_net.net import RoleResult, role_config, role_entry
from fincoop_net.net import messages as m
from fincoop_net.net.session import StopSignals, open_session

__all__ = ["DEFAULT_WS", "ViewStats", "main", "parse_ws", "run_view"]

DEFAULT_WS = "127.0.0.1:8765"
WORLD_EVERY_S = 2.0  # the static scene again, for clients that joined since
BACKLOG = 64  # messages queued per client before the oldest is dropped (SDK default: 1024)
_WAKE = ("wake", b"")
_SUBSCRIBED = ("subscribed", b"")


def parse_ws(text: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT``, ``PORT`` or ``HOST`` -> (host, port); default 127.0.0.1:8765."""
    if not text:
        text = DEFAULT_WS
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = (text, "8765") if not text.isdigit() else ("127.0.0.1", text)
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"--ws {text!r}: want HOST:PORT with a port 0..65535")
    return host, int(port)


@dataclass
class ViewStats:
    frames: int = 0
    states: int = 0
    poses: int = 0
    rejected: int = 0
    first_tick: int = -1  # the view joins when it is up: the swarm does not wait for it
    newest_tick: int = -1
    url: str = ""
    reason: str = ""


@dataclass
class _Robot:
    k: int
    t: float
    x: float
    y: float
    heading: float = math.nan


@dataclass
class _Swarm:
    """What the view knows: newest state (or world pose) per robot, newest tick of the clock."""

    n: int
    robots: dict[int, _Robot] = field(default_factory=dict)
    poses: dict[int, _Robot] = field(default_factory=dict)
    tick_k: int = -1
    tick_t: float = 0.0
    target: tuple[float, float] | None = None
    changed: bool = False
    stopped: str | None = None


def _decode_pose(payload: bytes, rid: int, swarm: str | None = None) -> _Robot:
    """A plant's pose message (docs/plant.md; net/messages.decode_pose validates it): the body
    centre and heading of robot ``rid`` at tick k."""
    p = m.decode_pose(payload, rid, swarm)
    return _Robot(p.k, p.t, p.pose[0], p.pose[1], p.pose[2])


def handle(sw: _Swarm, swarm: str, key: str, payload: bytes, stats: ViewStats) -> None:
    """One message heard on Zenoh, decoded into ``sw`` (BadMessage counts as rejected)."""
    try:
        if key == m.clock_key(swarm):
            msg = m.decode_clock(payload, swarm)
            if isinstance(msg, m.StopMsg):
                sw.stopped = msg.reason
            elif msg.k >= sw.tick_k:
                sw.tick_k, sw.tick_t, sw.target = msg.k, msg.t, msg.U
                stats.newest_tick = msg.k
                if stats.first_tick < 0:
                    stats.first_tick = msg.k
                sw.changed = True
            return
        parts = key.split("/")
        if len(parts) == 5 and parts[4] == "pose":
            rid = m.parse_state_key("/".join([*parts[:4], "state"]), swarm)
            if rid < sw.n:
                sw.poses[rid] = _decode_pose(payload, rid, swarm)
                stats.poses += 1
                sw.changed = True
            return
        rid = m.parse_state_key(key, swarm)
        if rid >= sw.n:
            raise m.BadMessage(f"robot id {rid} outside 0..{sw.n - 1}")
        msg = m.decode_state(payload, rid, swarm)
        if isinstance(msg, m.StatsMsg):
            return
        old = sw.robots.get(rid)
        if old is None or msg.k >= old.k:
            heading = getattr(msg, "heading", None)
            h = float(heading) if isinstance(heading, int | float) else math.nan
            sw.robots[rid] = _Robot(msg.k, msg.t, msg.pos[0], msg.pos[1], h)
            sw.changed = True
        stats.states += 1
    except m.BadMessage:
        stats.rejected += 1


def frame(sw: _Swarm, radius: float, colors, ns: int) -> tuple:
    """(SceneUpdate, PosesInFrame, FrameTransforms) of the newest state of every robot heard;
    a world pose, when one came for a robot, wins over its state (it is the plant's truth)."""
    from fincoop_net import foxglove as fx

    ids = sorted(set(sw.robots) | set(sw.poses))
    rows = [sw.poses.get(i) or sw.robots[i] for i in ids]
    pos = np.array([(r.x, r.y) for r in rows], dtype=float).reshape(len(rows), 2)
    head = np.array([r.heading for r in rows], dtype=float)
    headings = head if np.isfinite(head).any() else None
    scene = fx.swarm_update(
        ns,
        ids,
        pos,
        radius=radius,
        colors=colors,
        ks=[r.k for r in rows],
        ts=[r.t for r in rows],
        headings=headings,
        target=sw.target,
    )
    return scene, fx.poses_msg(ns, pos, headings), fx.transforms_msg(ns, ids, pos, headings)


def _listener(q: queue.SimpleQueue):
    """A foxglove-sdk ServerListener (its other callbacks: the protocol's no-op defaults): a
    subscription only wakes the loop, which sends the static scene again."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:
            q.put(_SUBSCRIBED)

    return Listener()


@contextlib.contextmanager
def foxglove_server(host: str, port: int, name: str, q: queue.SimpleQueue, backlog: int):
    """A foxglove-sdk WebSocket server on its own Context with the view's channels; stopped on exit."""
    import foxglove
    from foxglove import channels as fc

    from fincoop_net import foxglove as fx

    ctx = foxglove.Context()
    chans = {
        fx.TOPIC_WORLD: fc.SceneUpdateChannel(fx.TOPIC_WORLD, context=ctx),
        fx.TOPIC_SCENE: fc.SceneUpdateChannel(fx.TOPIC_SCENE, context=ctx),
        fx.TOPIC_POSES: fc.PosesInFrameChannel(fx.TOPIC_POSES, context=ctx),
        fx.TOPIC_TF: fc.FrameTransformsChannel(fx.TOPIC_TF, context=ctx),
    }
    try:
        server = foxglove.start_server(
            name=name,
            host=host,
            port=port,
            context=ctx,
            server_listener=_listener(q),
            message_backlog_size=backlog,
        )
    except Exception as e:  # noqa: BLE001 - the SDK raises RuntimeError for a taken port
        for ch in chans.values():
            ch.close()
        raise ValueError(f"cannot serve Foxglove WebSocket on {host}:{port}: {e}") from None
    try:
        yield server, chans
    finally:
        server.stop()
        for ch in chans.values():
            ch.close()


def run_view(
    scn,
    conf: zenoh.Config,
    *,
    swarm: str | None = None,
    ws: str | None = None,
    fps: float = 30.0,
    backlog: int = BACKLOG,
    connect_timeout_s: float = 10.0,
    ready_file: str | None = None,
) -> RoleResult:
    """Serve the swarm of ``scn`` live until its clock stops or a signal comes.
    ``ready_file``: written with the WebSocket URL once the server listens (for tests, scripts)."""
    from fincoop_net import foxglove as fx

    swarm = m.check_swarm(swarm or scn.name)
    host, port = parse_ws(ws)
    if not (isinstance(fps, int | float) and 0 < fps <= 1000):
        raise ValueError(f"--fps must be in (0, 1000], got {fps!r}")
    log = logging.getLogger("fincoop.view")
    q: queue.SimpleQueue = queue.SimpleQueue()
    stats = ViewStats()
    sw = _Swarm(scn.n)
    radius = fx.disk_radius(scn)
    colors = fx.robot_colors(scn.n)
    from fincoop_net.core.agent import tick_of

    path = np.array([tick_of(scn, k).U for k in range(0, scn.ticks + 1, max(1, scn.ticks // 2000))])

    def data(sample) -> None:  # Zenoh's thread: enqueue, nothing else
        q.put((str(sample.key_expr), sample.payload.to_bytes()))

    with (
        open_session(conf, connect_timeout_s) as session,
        StopSignals(q, _WAKE) as sig,
        foxglove_server(host, port, f"fincoop {swarm}", q, backlog) as (server, chans),
    ):
        subs = [
            session.declare_subscriber(m.clock_key(swarm), data),
            session.declare_subscriber(m.states_pattern(swarm), data),
            session.declare_subscriber(f"{m.PREFIX}/{swarm}/robot/*/pose", data),
        ]
        stats.url = f"ws://{'localhost' if host in ('127.0.0.1', '0.0.0.0') else host}:{server.port}"
        log.info("serving swarm %s at %s (open it in Foxglove)", swarm, stats.url)
        if ready_file:
            with open(ready_file, "w") as fh:
                fh.write(stats.url + "\n")
        period = 1.0 / fps
        next_frame = next_world = 0.0
        try:
            while sig.signum is None and sw.stopped is None:
                try:
                    item = q.get(timeout=min(0.1, period))
                except queue.Empty:
                    item = None
                resend = False
                while item is not None:
                    if item is _SUBSCRIBED:
                        resend = True
                    elif item is not _WAKE:
                        handle(sw, swarm, item[0], item[1], stats)
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        item = None
                now = time.monotonic()
                ns = time.time_ns()
                if resend or now >= next_world:
                    chans[fx.TOPIC_WORLD].log(fx.world_update(scn, path, ns), log_time=ns)
                    next_world = now + WORLD_EVERY_S
                if now >= next_frame and sw.changed and (sw.robots or sw.poses):
                    if chans[fx.TOPIC_SCENE].has_sinks() or chans[fx.TOPIC_TF].has_sinks():
                        scene, poses, tfs = frame(sw, radius, colors, ns)
                        chans[fx.TOPIC_SCENE].log(scene, log_time=ns)
                        chans[fx.TOPIC_POSES].log(poses, log_time=ns)
                        chans[fx.TOPIC_TF].log(tfs, log_time=ns)
                        stats.frames += 1
                    sw.changed = False
                    next_frame = now + period
            if sw.stopped is not None and sw.changed and (sw.robots or sw.poses):
                ns = time.time_ns()  # the final states, after the stop message
                scene, poses, tfs = frame(sw, radius, colors, ns)
                chans[fx.TOPIC_SCENE].log(scene, log_time=ns)
                stats.frames += 1
        finally:
            for s in subs:
                s.undeclare()
    stats.reason = sw.stopped if sw.stopped is not None else f"stopped by signal {sig.signum}"
    line = (
        f"view: {stats.frames} frames, {stats.states} states heard "
        f"(first tick {stats.first_tick}, newest tick {stats.newest_tick}), "
        f"{stats.rejected} rejected; {stats.reason}"
    )
    print(line, flush=True)
    return RoleResult(0, line)


def _scenario(scenario: str | None, robots: int | None, duration: float | None):
    """The scenario as every role of the run loads it (raises ScenarioError)."""
    from fincoop_net import scenario as sc

    if hasattr(sc, "resolve"):
        return sc.resolve(scenario, robots=robots, duration=duration)
    scn = sc.load(scenario)
    return sc.with_overrides(scn, robots=robots, duration=duration) if robots or duration else scn


def main(
    scenario: str | None,
    *,
    swarm: str | None = None,
    robots: int | None = None,
    duration: float | None = None,
    connect: tuple[str, ...] = (),
    listen: tuple[str, ...] = (),
    config: str | None = None,
    ws: str | None = None,
    fps: float = 30.0,
    backlog: int = BACKLOG,
    ready_file: str | None = None,
) -> RoleResult:
    """``fincoop view``: load the scenario, build the Zenoh config, serve the swarm live."""

    def body() -> RoleResult:
        scn = _scenario(scenario, robots, duration)
        conf = role_config(connect, listen, config)
        return run_view(scn, conf, swarm=swarm, ws=ws, fps=fps, backlog=backlog, ready_file=ready_file)

    return role_entry("view", body)


# ---------------------------------------------------------------- fincoop run --view


@contextlib.contextmanager
def view_beside(plan, endpoint: str, ws: str | None):
    """``fincoop run --view``: a ``fincoop view`` process joined to the run's router at
    ``endpoint`` (an extra listen endpoint of the run), its output in processes/view.log.
    It ends by itself at the clock's stop message; on exit it is waited for briefly, then
    stopped (SIGTERM, then SIGKILL)."""
    import os
    import subprocess
    import sys

    from fincoop_net.net.session import PARENT_ENV

    argv = [sys.executable, "-m", "fincoop_net", "view", "--scenario", plan.scenario_arg]
    argv += ["--swarm", plan.swarm, "--connect", endpoint, "--ws", ws or DEFAULT_WS]
    if plan.robots is not None:
        argv += ["--robots", str(plan.robots)]
    if plan.duration is not None:
        argv += ["--duration", repr(float(plan.duration))]
    procs = plan.out_dir / "processes"
    procs.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1"}
    with open(procs / "view.log", "wb") as out:
        proc = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env, process_group=0, close_fds=True
        )
    try:
        yield proc
    finally:
        for sig_wait in ((None, 3.0), ("term", 3.0), ("kill", 3.0)):
            if sig_wait[0] == "term":
                proc.terminate()
            elif sig_wait[0] == "kill":
                proc.kill()
            try:
                proc.wait(timeout=sig_wait[1])
                break
            except subprocess.TimeoutExpired:
                continue


def ws_url(ws: str | None) -> str:
    """The URL a Foxglove client opens for ``--ws``/``--view`` HOST:PORT."""
    host, port = parse_ws(ws)
    return f"ws://{'localhost' if host in ('127.0.0.1', '0.0.0.0', '') else host}:{port}"
