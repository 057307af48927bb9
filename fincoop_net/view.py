"""The live view: a read-only role that joins a running swarm over Zenoh, like the monitor, and
serves what it hears to Foxglove over the Foxglove WebSocket protocol (foxglove-sdk's server).

    fincoop view [-s SCENARIO] [-e tcp/HOST:7447] [--swarm NAME] [--ws HOST:PORT]
    fincoop run --view [--view-at HOST:PORT]      (the launcher starts one beside the monitor)

It has no liveliness token and publishes nothing on Zenoh, and never slows the swarm (the
callbacks only queue; a slow client loses frames). docs/replay.md, "Live view", says what it
subscribes to, serves and prints.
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

__all__ = ["DEFAULT_WS", "LiveView", "ViewError", "ViewStats", "main", "parse_ws", "run_view", "view_beside"]

DEFAULT_WS = "127.0.0.1:8765"
WORLD_EVERY_S = 2.0  # the static scene again, for clients that joined since
BACKLOG = 64  # messages queued per client before the oldest is dropped (SDK default: 1024)
# States in flight at the clock's stop (a lagging swarm's last ticks) still come: they are
# taken until every robot's is of the clock's newest tick, or none has come for
# STRAGGLER_GAP_S (STRAGGLER_MAX_S at most), so the final frame and the count hold them, as
# the monitor waits for them.
STRAGGLER_GAP_S = 0.5
STRAGGLER_MAX_S = 3.0
_WAKE = ("wake", b"")
_SUBSCRIBED = ("subscribed", b"")


def parse_ws(text: str | None, flag: str = "--ws") -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT``, ``PORT`` or ``HOST`` -> (host, port); default 127.0.0.1:8765.
    ``flag``: the option named in the error."""
    if not text:
        text = DEFAULT_WS
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = (text, "8765") if not text.isdigit() else ("127.0.0.1", text)
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"{flag} {text!r}: want HOST:PORT with a port 0..65535")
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
    ``ready_file``: written with the WebSocket URL (its real port) once the server listens,
    before the Zenoh session opens: ``fincoop run --view`` waits for it before the swarm starts."""
    from fincoop_net.core.agent import tick_of

    swarm = m.check_swarm(swarm or scn.name)
    host, port = parse_ws(ws)
    if not (isinstance(fps, int | float) and 0 < fps <= 1000):
        raise ValueError(f"--fps must be in (0, 1000], got {fps!r}")
    log = logging.getLogger("fincoop.view")
    q: queue.SimpleQueue = queue.SimpleQueue()
    stats = ViewStats()
    sw = _Swarm(scn.n)
    path = np.array([tick_of(scn, k).U for k in range(0, scn.ticks + 1, max(1, scn.ticks // 2000))])
    with (
        StopSignals(q, _WAKE) as sig,
        foxglove_server(host, port, f"fincoop {swarm}", q, backlog) as (server, chans),
    ):
        stats.url = ws_url(f"{host}:{server.port}")  # the port it got, when asked for port 0
        log.info("serving swarm %s at %s (open it in Foxglove)", swarm, stats.url)
        if ready_file:
            with open(ready_file, "w") as fh:
                fh.write(stats.url + "\n")
        with open_session(conf, connect_timeout_s) as session:
            _serve(session, sig, swarm, scn, q, chans, sw, stats, fps, path)
    stats.reason = sw.stopped if sw.stopped is not None else f"stopped by signal {sig.signum}"
    line = (
        f"view: {stats.frames} frames, {stats.states} states heard "
        f"(first tick {stats.first_tick}, newest tick {stats.newest_tick}), "
        f"{stats.rejected} rejected; {stats.reason}"
    )
    if stats.frames == 0:  # frames are built only for a subscribed client
        line += "; no client subscribed"
    print(line, flush=True)
    return RoleResult(0, line)


def _serve(session, sig, swarm: str, scn, q, chans, sw: _Swarm, stats: ViewStats, fps: float, path) -> None:
    """The view's loop: subscribe, then a frame at most ``fps`` times a second until the
    clock's stop message or a signal; ``path``: the target path's samples for the static scene."""
    from fincoop_net import foxglove as fx

    radius = fx.disk_radius(scn)
    colors = fx.robot_colors(scn.n)

    def data(sample) -> None:  # Zenoh's thread: enqueue, nothing else
        q.put((str(sample.key_expr), sample.payload.to_bytes()))

    subs = [
        session.declare_subscriber(m.clock_key(swarm), data),
        session.declare_subscriber(m.states_pattern(swarm), data),
        session.declare_subscriber(f"{m.PREFIX}/{swarm}/robot/*/pose", data),
    ]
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
        if sw.stopped is not None:
            _stragglers(sig, swarm, q, sw, stats)
        if sw.stopped is not None and sw.changed and (sw.robots or sw.poses):
            ns = time.time_ns()  # the final states, after the stop message
            scene, poses, tfs = frame(sw, radius, colors, ns)
            chans[fx.TOPIC_SCENE].log(scene, log_time=ns)
            stats.frames += 1
    finally:
        for s in subs:
            s.undeclare()


def _stragglers(sig, swarm: str, q, sw: _Swarm, stats: ViewStats) -> None:
    """After the stop: what is still coming, until every robot's newest state is of the
    clock's newest tick, no state has come for STRAGGLER_GAP_S (the clock's copies of its stop
    do not count) or STRAGGLER_MAX_S has passed."""

    def all_in() -> bool:
        return len(sw.robots) == sw.n and min(r.k for r in sw.robots.values()) >= sw.tick_k

    now = time.monotonic()
    end, quiet_at = now + STRAGGLER_MAX_S, now + STRAGGLER_GAP_S
    while sig.signum is None and not all_in() and (now := time.monotonic()) < min(end, quiet_at):
        try:
            item = q.get(timeout=min(end, quiet_at) - now)
        except queue.Empty:
            return
        if item is _WAKE or item is _SUBSCRIBED:
            continue
        handle(sw, swarm, item[0], item[1], stats)
        if item[0].endswith("/state"):
            quiet_at = time.monotonic() + STRAGGLER_GAP_S


def _scenario(scenario: str | None, robots: int | None, duration: float | None):
    """The scenario as every role of the run loads it (raises ScenarioError)."""
    from fincoop_net.scenario import resolve

    return resolve(scenario, robots=robots, duration=duration)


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
    connect_timeout_s: float = 10.0,
) -> RoleResult:
    """``fincoop view``: load the scenario, build the Zenoh config, serve the swarm live."""

    def body() -> RoleResult:
        scn = _scenario(scenario, robots, duration)
        conf = role_config(connect, listen, config)
        return run_view(
            scn,
            conf,
            swarm=swarm,
            ws=ws,
            fps=fps,
            backlog=backlog,
            ready_file=ready_file,
            connect_timeout_s=connect_timeout_s,
        )

    return role_entry("view", body)


# ---------------------------------------------------------------- fincoop run --view


class ViewError(Exception):
    """The live view beside a run could not start (one line: why)."""


@dataclass
class LiveView:
    """The view process beside a run: the URL it serves; its closing line once it ended."""

    proc: object
    url: str
    closing_line: str = ""


@contextlib.contextmanager
def view_beside(plan, endpoint: str, ws: str | None, ready_s: float = 60.0):
    """``fincoop run --view``: a ``fincoop view`` process joined to the run's router at
    ``endpoint`` (an extra listen endpoint of the run), its output in processes/view.log.

    It is up before the swarm starts: this waits until its WebSocket server listens and
    yields its real URL, or raises ViewError with the view's own error line (a host that
    is no address, a port in use) after removing what the run directory holds so far.
    The view ends by itself at the clock's stop message; on exit it is waited for
    briefly, then stopped (SIGTERM, then SIGKILL), and its closing line is read."""
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from fincoop_net.net.session import PARENT_ENV

    tmp = Path(tempfile.mkdtemp(prefix="fincoop-view-"))
    ready = tmp / "url"
    argv = [sys.executable, "-m", "fincoop_net", "view", "--scenario", plan.scenario_arg]
    argv += ["--swarm", plan.swarm, "--connect", endpoint, "--ws", ws or DEFAULT_WS]
    # the run's router opens after its robots are forked, which takes longer with many robots
    argv += ["--ready-file", str(ready), "--connect-timeout", "120"]
    if plan.robots is not None:
        argv += ["--robots", str(plan.robots)]
    if plan.duration is not None:
        argv += ["--duration", repr(float(plan.duration))]
    procs = plan.out_dir / "processes"
    made_procs = not procs.exists()
    procs.mkdir(parents=True, exist_ok=True)
    log_path = procs / "view.log"
    env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1"}
    with open(log_path, "wb") as out:
        proc = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env, process_group=0, close_fds=True
        )
    try:
        url = _wait_ready(ready, proc, log_path, ready_s)
    except ViewError:
        _stop_view(proc)
        log_path.unlink(missing_ok=True)  # nothing ran: leave the directory as it was made
        if made_procs:
            procs.rmdir()
        _remove_unrun(plan.out_dir)
        raise
    finally:
        ready.unlink(missing_ok=True)
        tmp.rmdir()
    live = LiveView(proc, url)
    try:
        yield live
    finally:
        _stop_view(proc)
        live.closing_line = _closing_line(log_path)


def _wait_ready(ready, proc, log_path, timeout_s: float) -> str:
    """The URL the view wrote once it listens; ViewError with its last line if it exited."""
    import time as _time

    deadline = _time.monotonic() + timeout_s
    while _time.monotonic() < deadline:
        if ready.is_file() and (url := ready.read_text().strip()):
            return url
        if proc.poll() is not None:
            raise ViewError(_error_line(log_path) or f"live view: exited with code {proc.returncode}")
        _time.sleep(0.05)
    raise ViewError(f"live view: not listening after {timeout_s:g} s (its log: {log_path})")


def _error_line(log_path) -> str:
    """The view's ``fincoop: error: view: ...`` line, as ``live view: ...``."""
    lines = [ln for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "error: view: " in ln:
            return "live view: " + ln.split("error: view: ", 1)[1]
    return lines[-1] if lines else ""


def _closing_line(log_path) -> str:
    """The view's last ``view: N frames ...`` line (or its error line), for the terminal."""
    if not log_path.is_file():
        return ""
    lines = log_path.read_text(errors="replace").splitlines()
    for ln in reversed(lines):
        if ln.startswith("view: "):
            return ln
    return _error_line(log_path)


def _stop_view(proc) -> None:
    import subprocess

    for action, wait_s in ((None, 3.0), ("term", 3.0), ("kill", 3.0)):
        if action == "term":
            proc.terminate()
        elif action == "kill":
            proc.kill()
        try:
            proc.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def _remove_unrun(out_dir) -> None:
    """Remove a run directory in which nothing ran (only its scenario.toml): the same --out
    works again once the view's address is fixed."""
    from fincoop_net.net.launcher import SCENARIO_NAME

    left = {p.name for p in out_dir.iterdir()}
    if left <= {SCENARIO_NAME}:
        (out_dir / SCENARIO_NAME).unlink(missing_ok=True)
        out_dir.rmdir()


def ws_url(ws: str | None) -> str:
    """The URL a Foxglove client opens for ``--ws``/``--view`` HOST:PORT."""
    host, port = parse_ws(ws)
    return f"ws://{'localhost' if host in ('127.0.0.1', '0.0.0.0', '') else host}:{port}"
