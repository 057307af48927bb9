"""Fault injection on the real links and processes of a run (docs/faults.md).

Two halves:

- ``LinkShaper``: a user-space TCP proxy in its own thread, modelled on toxiproxy's toxics.
  Bytes are forwarded both ways through one timed queue per direction. A chunk that
  arrives at time a is released at

      r = max(r_prev_end, a + delay + U(-jitter, jitter))        (order-preserving jitter)

  and, with a bandwidth cap B (bytes/s), it is serialised after the previous one:
  r_end = max(r, r_prev_end) + len / B. Runtime controls: ``set`` (delay, jitter,
  bandwidth per direction), ``cut`` (blackhole: connections stay open, bytes are held --
  as TCP retransmission would deliver them after the outage -- or dropped), ``heal``,
  ``reset`` (every connection closed with RST). A full queue stops reading, so the
  sender feels TCP back-pressure as on a real slow link.
- The ``--fault SPEC`` grammar (``parse_fault``), the pure schedule of a run's faults
  (``FaultPlan``), the shaped topology of a local run (``shaped_network``) and the
  executor the launcher polls (``FaultInjector``).
- The fault records on the wire (``fault_key``, ``encode_fault_event``,
  ``decode_fault_event``: JSON objects numbered by ``seq``) and in ``faults.jsonl``, and
  ``recovery_report``: detection, rejoin and re-convergence times measured from a run log.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import math
import random
import re
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

UP, DOWN = "up", "down"  # client -> upstream, upstream -> client
DIRECTIONS = (UP, DOWN)
CHUNK = 65536
RESET = object()  # queued in place of data: the sender reset after what is queued before it
CLOSE_DRAIN_S = 5.0  # close() first delivers what is queued, for at most this long
MAX_PIECE = 16384  # bandwidth-capped chunks are cut into pieces of at most this many bytes


@dataclass(frozen=True)
class Shape:
    """What one direction of a link does to bytes: one-way delay, jitter, bandwidth cap."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    bandwidth_Bps: float | None = None  # bytes per second; None: unlimited

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        b = self.bandwidth_Bps
        if b is not None and not (isinstance(b, int | float) and math.isfinite(b) and b > 0):
            raise ValueError(f"bandwidth_Bps must be a finite number > 0 or None, got {b!r}")

    @property
    def is_clear(self) -> bool:
        return self.delay_s == 0 and self.jitter_s == 0 and self.bandwidth_Bps is None

    def plus(self, other: Shape) -> Shape:
        """Two shapes on one link at once: delays and jitters add, the tighter cap wins."""
        caps = [b for b in (self.bandwidth_Bps, other.bandwidth_Bps) if b is not None]
        return Shape(
            self.delay_s + other.delay_s, self.jitter_s + other.jitter_s, min(caps) if caps else None
        )


CLEAR = Shape()
_KEEP = object()


# ====================================================================== the link shaper


class _Counters:
    __slots__ = ("bytes_in", "bytes_out", "chunks_in", "chunks_out", "dropped_bytes")

    def __init__(self) -> None:
        self.bytes_in = self.bytes_out = self.chunks_in = self.chunks_out = self.dropped_bytes = 0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__}


class _Pipe:
    """One direction of one proxied connection: a reader that stamps release times and a
    writer that waits for them (and for the link to be healed)."""

    def __init__(self, shaper: LinkShaper, direction: str, reader, writer) -> None:
        self.shaper, self.direction = shaper, direction
        self.reader, self.writer = reader, writer
        self.queue: deque[tuple[float, bytes | None]] = deque()  # (release time, data | None = EOF)
        self.queued = 0
        self.last_release = 0.0
        self.ready = asyncio.Event()  # queue not empty
        self.room = asyncio.Event()  # queued bytes below the limit
        self.room.set()

    async def read_loop(self) -> None:
        sh = self.shaper
        ctr = sh._ctr[self.direction]
        while True:
            await self.room.wait()
            try:
                data = await self.reader.read(CHUNK)
            except OSError:
                # the sender reset (a process that exits with unread input does): what it
                # sent before is still delivered, on time, then the reset is passed on
                self._push(time.monotonic(), RESET, sh._shape[self.direction])
                return
            now = time.monotonic()
            if not data:
                self._push(now, None, sh._shape[self.direction])
                return
            ctr.bytes_in += len(data)
            ctr.chunks_in += 1
            if sh._cut == "drop":
                ctr.dropped_bytes += len(data)
                continue
            shape = sh._shape[self.direction]
            if shape.bandwidth_Bps is None:
                self._push(now, data, shape)
            else:
                piece = max(256, min(MAX_PIECE, int(shape.bandwidth_Bps * 0.01)))  # ~10 ms of bytes
                for i in range(0, len(data), piece):
                    self._push(now, data[i : i + piece], shape)

    def _push(self, arrival: float, data: bytes | None, shape: Shape) -> None:
        jit = self.shaper._rng.uniform(-shape.jitter_s, shape.jitter_s) if shape.jitter_s else 0.0
        ready = max(arrival, arrival + shape.delay_s + jit)
        release = max(ready, self.last_release)
        if data is not None and shape.bandwidth_Bps is not None:
            release += len(data) / shape.bandwidth_Bps
        self.last_release = release
        self.queue.append((release, data))
        if isinstance(data, bytes):
            self.queued += len(data)
            if self.queued >= self.shaper.queue_limit:
                self.room.clear()
        self.ready.set()

    async def write_loop(self) -> None:
        sh = self.shaper
        ctr = sh._ctr[self.direction]
        while True:
            if not self.queue:
                self.ready.clear()
                await self.ready.wait()
                continue
            if sh._cut is not None:
                await sh._healed.wait()
                continue
            release, data = self.queue[0]
            wait = release - time.monotonic()
            if wait > 0:
                # sleep until the release time, but wake at once if the link is cut meanwhile
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(sh._cut_event.wait(), wait)
                continue
            self.queue.popleft()
            if data is RESET:
                raise ConnectionResetError(f"{sh.name}: the {self.direction} sender reset")
            if data is None:
                with contextlib.suppress(OSError, RuntimeError):
                    if self.writer.can_write_eof():
                        self.writer.write_eof()
                return
            self.queued -= len(data)
            if self.queued < sh.queue_limit:
                self.room.set()
            self.writer.write(data)
            ctr.bytes_out += len(data)
            ctr.chunks_out += 1
            await self.writer.drain()

    def drop_queued(self) -> None:
        """A cut in drop mode: throw away what is queued (keep an EOF, so a close still passes)."""
        ctr = self.shaper._ctr[self.direction]
        kept = [(r, d) for r, d in self.queue if not isinstance(d, bytes)]
        ctr.dropped_bytes += self.queued
        self.queue = deque(kept)
        self.queued = 0
        self.room.set()


class _Conn:
    def __init__(self, client: tuple, upstream: tuple) -> None:
        self.client_reader, self.client_writer = client
        self.up_reader, self.up_writer = upstream
        self.pipes: list[_Pipe] = []
        self.tasks: list[asyncio.Task] = []

    def writers(self):
        return (self.client_writer, self.up_writer)


def _rst(writer) -> None:
    """Close a stream with RST instead of FIN: SO_LINGER on, timeout 0, then abort."""
    sock = writer.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    writer.transport.abort()


def _nodelay(writer) -> None:
    sock = writer.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class LinkShaper:
    """A TCP proxy ``listen`` -> ``upstream`` that shapes the bytes it forwards.

    ``up`` shapes client -> upstream, ``down`` upstream -> client. Runs an asyncio loop in
    its own thread from construction until ``close()``; every control is thread-safe and
    takes effect before it returns. Use it as a context manager."""

    def __init__(
        self,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        upstream: tuple[str, int] = ("127.0.0.1", 7447),
        *,
        up: Shape = CLEAR,
        down: Shape = CLEAR,
        queue_limit: int = 1 << 20,
        seed: int | None = None,
        name: str = "link",
        connect_timeout_s: float = 5.0,
    ) -> None:
        self.name = name
        self.upstream = (str(upstream[0]), int(upstream[1]))
        self.queue_limit = int(queue_limit)
        self.connect_timeout_s = connect_timeout_s
        self._shape = {UP: up, DOWN: down}
        self._ctr = {UP: _Counters(), DOWN: _Counters()}
        self._rng = random.Random(seed)
        self._cut: str | None = None  # None | "hold" | "drop"
        self.accepted = self.resets = self.upstream_failures = 0
        self._conns: set[_Conn] = set()
        self._handlers: set[asyncio.Task] = set()
        self._loop = asyncio.new_event_loop()
        self._started = concurrent.futures.Future()
        self._thread = threading.Thread(
            target=self._thread_main, args=(listen,), name=f"shaper-{name}", daemon=True
        )
        self._thread.start()
        try:
            self.address: tuple[str, int] = self._started.result(timeout=10)
        except BaseException:
            self._thread.join(timeout=5)
            raise

    # ------------------------------------------------------------ loop thread

    def _thread_main(self, listen: tuple[str, int]) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve(listen))
        except BaseException as e:  # noqa: BLE001 -- hand bind errors to the constructor
            if not self._started.done():
                self._started.set_exception(e)
        finally:
            with contextlib.suppress(Exception):
                self._loop.run_until_complete(self._loop.shutdown_asyncgens())
            self._loop.close()

    async def _serve(self, listen: tuple[str, int]) -> None:
        self._healed = asyncio.Event()
        self._healed.set()
        self._cut_event = asyncio.Event()
        self._closing = asyncio.Event()
        try:
            server = await asyncio.start_server(self._on_client, listen[0], int(listen[1]))
        except OSError as e:
            raise OSError(f"link shaper {self.name}: cannot listen on {listen[0]}:{listen[1]}: {e}") from None
        host, port = server.sockets[0].getsockname()[:2]
        self._started.set_result((host, port))
        try:
            await self._closing.wait()
            # What is in the delay queues was sent before the close: deliver it (a run's last
            # states and stats are in there), unless the link is cut.
            end = time.monotonic() + CLOSE_DRAIN_S
            while self._cut is None and time.monotonic() < end and self._queued_data():
                await asyncio.sleep(0.01)
        finally:
            server.close()
            conns = list(self._conns)
            for c in conns:
                self._drop_conn(c, rst=False)
            for t in self._handlers:
                t.cancel()
            pending = [t for c in conns for t in c.tasks] + list(self._handlers)
            await asyncio.gather(*pending, return_exceptions=True)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 2.0)

    def _queued_data(self) -> bool:
        return any(isinstance(d, bytes) for c in self._conns for p in c.pipes for _, d in p.queue)

    async def _on_client(self, reader, writer) -> None:
        me = asyncio.current_task()
        self._handlers.add(me)
        try:
            await self._proxy(reader, writer)
        finally:
            self._handlers.discard(me)

    async def _proxy(self, reader, writer) -> None:
        self.accepted += 1
        _nodelay(writer)
        try:
            up = await asyncio.wait_for(asyncio.open_connection(*self.upstream), self.connect_timeout_s)
        except (TimeoutError, OSError):
            self.upstream_failures += 1
            _rst(writer)
            return
        _nodelay(up[1])
        conn = _Conn((reader, writer), up)
        conn.pipes = [_Pipe(self, UP, reader, up[1]), _Pipe(self, DOWN, up[0], writer)]
        self._conns.add(conn)
        loop = asyncio.get_running_loop()
        conn.tasks = [loop.create_task(p.read_loop()) for p in conn.pipes]
        conn.tasks += [loop.create_task(p.write_loop()) for p in conn.pipes]
        try:
            done, _ = await asyncio.wait(conn.tasks, return_when=asyncio.FIRST_EXCEPTION)
            failed = any(t.exception() is not None for t in done if not t.cancelled())
            if failed:
                await self._deliver_queued(conn)
            else:
                await asyncio.gather(*conn.tasks, return_exceptions=True)
                failed = any(not t.cancelled() and t.exception() is not None for t in conn.tasks)
            # one side reset (or failed): pass the reset on; else both directions ended with FIN
            self._drop_conn(conn, rst=failed)
        except asyncio.CancelledError:
            self._drop_conn(conn, rst=False)

    async def _deliver_queued(self, conn: _Conn) -> None:
        """One direction failed (its receiver is gone): the other still delivers what it
        holds, on time, before the reset. The queue is all the sender can no longer resend."""
        waits = []
        for pipe, reader, writer in zip(conn.pipes, conn.tasks[:2], conn.tasks[2:], strict=True):
            if writer.done() or not any(isinstance(d, bytes) for _, d in pipe.queue):
                continue
            if not reader.done():
                reader.cancel()
                pipe.queue.append((pipe.last_release, RESET))
                pipe.ready.set()
            waits.append(writer)
        if waits:
            await asyncio.wait(waits, timeout=CLOSE_DRAIN_S)

    def _drop_conn(self, conn: _Conn, rst: bool) -> None:
        self._conns.discard(conn)
        for t in conn.tasks:
            t.cancel()
        for w in conn.writers():
            if rst:
                _rst(w)
            else:
                with contextlib.suppress(Exception):
                    w.close()

    def _call(self, fn: Callable[[], object]) -> object:
        """Run ``fn`` on the loop thread and wait for it (controls take effect on return)."""
        if not self._thread.is_alive():
            raise RuntimeError(f"link shaper {self.name} is closed")

        async def run():
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout=10)

    # ------------------------------------------------------------ public controls

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def endpoint(self) -> str:
        """The Zenoh endpoint of the shaper's listening side."""
        return f"tcp/{self.address[0]}:{self.address[1]}"

    @property
    def is_cut(self) -> bool:
        return self._cut is not None

    def shape(self, direction: str) -> Shape:
        return self._shape[_check_dir(direction)]

    def set(
        self,
        delay: float | object = _KEEP,
        jitter: float | object = _KEEP,
        bandwidth: float | None | object = _KEEP,
        direction: str = "both",
    ) -> None:
        """Change delay/jitter (s) and bandwidth (bytes/s, None = unlimited) of ``direction``
        ("up", "down" or "both"); unnamed ones keep their value. Applies to bytes arriving
        from now on (earlier ones keep their release time: order is never broken)."""
        dirs = DIRECTIONS if direction == "both" else (_check_dir(direction),)
        new = {}
        for d in dirs:
            s = self._shape[d]
            new[d] = Shape(
                s.delay_s if delay is _KEEP else float(delay),
                s.jitter_s if jitter is _KEEP else float(jitter),
                s.bandwidth_Bps if bandwidth is _KEEP else bandwidth,
            )
        self._call(lambda: self._shape.update(new))

    def set_shape(self, shape: Shape, direction: str = "both") -> None:
        self.set(shape.delay_s, shape.jitter_s, shape.bandwidth_Bps, direction)

    def cut(self, mode: str = "hold") -> None:
        """Blackhole the link: no byte passes either way, connections stay open (and new
        ones are accepted but hear nothing). ``hold`` keeps the bytes for ``heal``; ``drop``
        discards them (the streams are then corrupt, as after toxiproxy's timeout toxic)."""
        if mode not in ("hold", "drop"):
            raise ValueError(f"cut mode must be 'hold' or 'drop', got {mode!r}")

        def go():
            self._cut = mode
            self._healed.clear()
            self._cut_event.set()
            if mode == "drop":
                for c in self._conns:
                    for p in c.pipes:
                        p.drop_queued()

        self._call(go)

    def heal(self) -> None:
        """End a cut: held bytes flow again, in order."""

        def go():
            self._cut = None
            self._cut_event.clear()
            self._healed.set()

        self._call(go)

    def reset(self) -> int:
        """Close every open connection on both sides with RST; returns how many. New
        connections are accepted as before (a Zenoh client reconnects through the shaper)."""

        def go():
            conns = list(self._conns)
            for c in conns:
                self._drop_conn(c, rst=True)
            self.resets += len(conns)
            return len(conns)

        return int(self._call(go))

    def stats(self) -> dict:
        """Counters: bytes/chunks in and out per direction, dropped bytes, connections."""
        return {
            UP: self._ctr[UP].as_dict(),
            DOWN: self._ctr[DOWN].as_dict(),
            "accepted": self.accepted,
            "open": len(self._conns),
            "resets": self.resets,
            "upstream_failures": self.upstream_failures,
            "cut": self._cut,
        }

    def close(self) -> None:
        """Stop listening, close every connection, join the thread. Idempotent."""
        if self._thread.is_alive():
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._closing.set)
            self._thread.join(timeout=10)

    def __enter__(self) -> LinkShaper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"LinkShaper({self.name}: {self.endpoint} -> {self.upstream[0]}:{self.upstream[1]})"


def _check_dir(direction: str) -> str:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be 'up', 'down' or 'both', got {direction!r}")
    return direction


# ====================================================================== the fault grammar


class FaultError(ValueError):
    """A ``--fault`` spec that does not parse or does not fit the scenario (one line)."""


Edge = tuple[int, int]  # an undirected graph edge, i < j


@dataclass(frozen=True)
class ShapeFault:
    """delay / jitter / bandwidth on every robot's link (``robot`` and ``link`` None), on one
    robot's link, or on one graph edge; from ``at_s`` for ``for_s`` seconds (None: to the end)."""

    kind = "shape"  # a class constant, not a field: every fault has a kind
    spec: str
    shape: Shape
    robot: int | None = None
    link: Edge | None = None
    at_s: float = 0.0
    for_s: float | None = None


@dataclass(frozen=True)
class LinkFault:
    """``cut`` (for ``for_s``, None: to the end) or ``reset`` of one robot's link or one edge."""

    spec: str
    kind: str  # "cut" | "reset"
    robot: int | None = None
    link: Edge | None = None
    at_s: float = 0.0
    for_s: float | None = None
    mode: str = "hold"


@dataclass(frozen=True)
class ProcessFault:
    """``kill`` (SIGKILL), ``restart`` (start again; SIGKILL first if still running),
    ``pause`` (SIGSTOP for ``for_s``, then SIGCONT) of robot ``robot``; ``clock-restart``
    and ``monitor-restart`` (SIGKILL and start again at once)."""

    spec: str
    kind: str  # "kill" | "restart" | "pause" | "clock-restart" | "monitor-restart"
    robot: int | None = None
    at_s: float = 0.0
    for_s: float | None = None


Fault = ShapeFault | LinkFault | ProcessFault

_NUM = r"(\d+(?:\.\d*)?|\.\d+)"
_TIME_RE = re.compile(_NUM + r"\s*(ms|s)$")
_RATE_RE = re.compile(_NUM + r"\s*([A-Za-z]+/s)$")
_WINDOW_RE = re.compile(r"^(.*?)@([^@+]*)(?:\+([^@+]*))?$")
RATE_UNITS = {
    "B/s": 1.0,
    "kB/s": 1e3,
    "KB/s": 1e3,
    "MB/s": 1e6,
    "KiB/s": 1024.0,
    "MiB/s": 1024.0**2,
    "kbit/s": 125.0,
    "Mbit/s": 125e3,
}
MAX_DELAY_S = 60.0
MAX_TIME_S = 1e6
_SHAPE_KEYS = ("delay", "jitter", "bandwidth")
_EVENT_KEYS = ("cut", "reset", "kill", "restart", "pause", "clock-restart", "monitor-restart")
_MODIFIERS = {"link": "shape", "robot": "shape", "mode": "cut"}
_KNOWN = (*_SHAPE_KEYS, "link", "robot", *_EVENT_KEYS, "mode")


def parse_time(text: str, what: str = "time") -> float:
    """``"250ms"`` -> 0.25, ``"5s"`` -> 5.0. A unit is required."""
    t = text.strip()
    m = _TIME_RE.match(t)
    if not m:
        if re.match(_NUM + "$", t):
            raise ValueError(f"{what} {t!r} needs a unit: ms or s (e.g. {t}ms)")
        raise ValueError(f"{what} {t!r} is not a duration like 100ms or 5s")
    value = float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)
    if value > MAX_TIME_S:
        raise ValueError(f"{what} {t!r} is longer than {MAX_TIME_S:g} s")
    return value


def parse_rate(text: str) -> float:
    """``"10kB/s"`` -> 10000.0 bytes/s (kB = 1000 B, KiB = 1024 B, kbit = 125 B)."""
    t = text.strip()
    m = _RATE_RE.match(t)
    if not m or m.group(2) not in RATE_UNITS:
        raise ValueError(f"bandwidth {t!r} is not a rate like 10kB/s (units: {', '.join(RATE_UNITS)})")
    value = float(m.group(1)) * RATE_UNITS[m.group(2)]
    if value <= 0:
        raise ValueError(f"bandwidth {t!r} must be > 0")
    return value


def _parse_robot(text: str, what: str) -> int:
    t = text.strip()
    if not re.fullmatch(r"\d{1,6}", t):
        raise ValueError(f"{what} {t!r} is not a robot id (0, 1, 2, ...)")
    return int(t)


def _parse_edge(text: str) -> Edge:
    t = text.strip()
    m = re.fullmatch(r"(\d{1,6})-(\d{1,6})", t)
    if not m:
        raise ValueError(f"link {t!r} is not a graph edge like 1-2")
    i, j = int(m.group(1)), int(m.group(2))
    if i == j:
        raise ValueError(f"link {t!r} joins robot {i} to itself")
    return (min(i, j), max(i, j))


def _parse_target(text: str) -> tuple[int | None, Edge | None]:
    """``"2-3"`` -> the edge (2, 3); ``"3"`` -> robot 3's own link."""
    if "-" in text:
        return None, _parse_edge(text)
    return _parse_robot(text, "link target"), None


def parse_fault(spec: str) -> Fault:
    """Parse one ``--fault`` SPEC (grammar in docs/faults.md). Raises FaultError naming the
    spec and what is wrong, and nothing else, whatever the text."""
    try:
        return _parse_fault(spec)
    except FaultError:
        raise
    except ValueError as e:
        raise FaultError(f"--fault {spec!r}: {e}") from None


def _parse_fault(spec: str) -> Fault:
    if not isinstance(spec, str):
        raise FaultError(f"--fault {spec!r}: a fault spec must be text")
    if not spec.strip():
        raise ValueError("empty fault spec (e.g. delay=100ms or kill=3@4s)")
    items: dict[str, str | None] = {}
    windows: list[tuple[str, str | None]] = []
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            raise ValueError("empty item between commas")
        w = _WINDOW_RE.match(item)
        if w:
            item = w.group(1).strip()
            windows.append((w.group(2).strip(), w.group(3)))
        elif "+" in item:
            raise ValueError(f"{item!r}: a '+duration' must follow an '@time' (e.g. @5s+3s)")
        key, eq, value = item.partition("=")
        key = key.strip().lower()
        if key not in _KNOWN:
            raise ValueError(f"unknown key {key!r} (known: {', '.join(_KNOWN)})")
        if key in items:
            raise ValueError(f"{key!r} is given twice")
        if key in ("clock-restart", "monitor-restart"):
            if eq:
                raise ValueError(f"{key} takes no value (write {key}@6s)")
        elif not eq or not value.strip():
            raise ValueError(f"{key!r} needs a value ({key}=...)")
        items[key] = value.strip() if eq else None
    events = [k for k in items if k in _EVENT_KEYS]
    shapes = [k for k in items if k in _SHAPE_KEYS]
    if len(events) > 1:
        raise ValueError(f"one fault per spec: {' and '.join(events)} given (use --fault twice)")
    if events and shapes:
        raise ValueError(f"{events[0]} cannot be combined with {shapes[0]} (use --fault twice)")
    if not events and not shapes:
        raise ValueError("no fault given: say delay=, jitter=, bandwidth=, cut=, reset=, kill=, ...")
    if len(windows) > 1:
        raise ValueError("only one @time window is allowed per fault")
    window = windows[0] if windows else None
    kind = events[0] if events else "shape"
    for k in items:
        need = _MODIFIERS.get(k)
        if need is not None and need != kind:
            raise ValueError(f"{k}= only goes with {'delay/jitter/bandwidth' if need == 'shape' else need}=")
    at_s, for_s = 0.0, None
    if window is not None:
        at_s = parse_time(window[0], "start time")
        if window[1] is not None:
            for_s = parse_time(window[1], "duration")
            if for_s <= 0:
                raise ValueError(f"duration +{window[1].strip()} must be > 0")

    if kind == "shape":
        delay = parse_time(items["delay"], "delay") if "delay" in items else 0.0
        jitter = parse_time(items["jitter"], "jitter") if "jitter" in items else 0.0
        bw = parse_rate(items["bandwidth"]) if "bandwidth" in items else None
        if delay > MAX_DELAY_S or jitter > MAX_DELAY_S:
            raise ValueError(f"delay and jitter must be at most {MAX_DELAY_S:g} s")
        if "link" in items and "robot" in items:
            raise ValueError("give link=i-j or robot=i, not both")
        link = _parse_edge(items["link"]) if "link" in items else None
        robot = _parse_robot(items["robot"], "robot") if "robot" in items else None
        return ShapeFault(spec, Shape(delay, jitter, bw), robot, link, at_s, for_s)

    if window is None:
        raise ValueError(f"{kind} needs a time: {kind}{'' if items[kind] is None else '=' + items[kind]}@5s")
    if kind in ("cut", "reset"):
        robot, link = _parse_target(items[kind])
        mode = (items.get("mode") or "hold").lower()
        if mode not in ("hold", "drop"):
            raise ValueError(f"mode={mode!r}: a cut is mode=hold or mode=drop")
        if kind == "reset" and for_s is not None:
            raise ValueError("a reset is instantaneous: no +duration (use cut=...@T+D for an outage)")
        return LinkFault(spec, kind, robot, link, at_s, for_s, mode)
    if kind == "pause":
        if for_s is None:
            raise ValueError("pause needs a duration: pause=1@3s+2s")
    elif for_s is not None:
        raise ValueError(f"{kind} is instantaneous: no +duration")
    robot = None if items[kind] is None else _parse_robot(items[kind], kind)
    return ProcessFault(spec, kind, robot, at_s, for_s)


# ====================================================================== the schedule

# Link ids: "access/<i>" is robot i's link to the router, "edge/<i>-<j>" the dedicated path
# that carries the states of graph edge i-j. Process ids: "robot/<i>", "clock", "monitor".


def access_link(i: int) -> str:
    return f"access/{i}"


def edge_link(e: Edge) -> str:
    return f"edge/{e[0]}-{e[1]}"


@dataclass(frozen=True)
class Action:
    """One thing to do at run time ``t`` (seconds after the first tick).

    kind: "shape" (set the link to ``shape``), "cut", "heal", "reset" on a link id;
    "kill", "restart", "pause", "resume", "clock-restart", "monitor-restart" on a process."""

    t: float
    kind: str
    target: str
    spec: str
    shape: Shape | None = None
    mode: str | None = None

    def event(self) -> dict:
        """The run-log record of this action."""
        ev = {"t": self.t, "fault": self.spec, "action": self.kind, "target": self.target}
        if self.shape is not None:
            ev.update(
                delay_s=self.shape.delay_s,
                jitter_s=self.shape.jitter_s,
                bandwidth_Bps=self.shape.bandwidth_Bps,
            )
        if self.mode is not None:
            ev["mode"] = self.mode
        return ev


@dataclass
class FaultPlan:
    """The faults of one run, checked against the swarm (``n`` robots, graph ``edges``)."""

    faults: tuple[Fault, ...]
    n: int
    edges: frozenset[Edge] | None = None

    @classmethod
    def from_specs(
        cls, specs: Iterable[str], n: int, edges: Iterable[Sequence[int]] | None = None
    ) -> FaultPlan:
        return cls(tuple(parse_fault(s) for s in specs), n, _edges(edges))

    @classmethod
    def for_scenario(cls, specs: Iterable[str], scn) -> FaultPlan:
        """The plan of ``specs`` for a loaded scenario (its ``n`` and adjacency ``graph``)."""
        edges = [(i, j) for i, nbrs in enumerate(scn.graph) for j in nbrs]
        return cls.from_specs(specs, scn.n, edges)

    def __post_init__(self) -> None:
        self.edges = _edges(self.edges)
        for f in self.faults:
            robot = getattr(f, "robot", None)
            if robot is not None and not 0 <= robot < self.n:
                raise FaultError(f"--fault {f.spec!r}: robot {robot} is outside 0..{self.n - 1}")
            link = getattr(f, "link", None)
            if link is not None:
                if not all(0 <= i < self.n for i in link):
                    raise FaultError(
                        f"--fault {f.spec!r}: link {link[0]}-{link[1]} names a robot outside 0..{self.n - 1}"
                    )
                if self.edges is not None and link not in self.edges:
                    raise FaultError(f"--fault {f.spec!r}: {link[0]}-{link[1]} is not an edge of the graph")

    # ---- which links need a shaper

    def _link_ids(self, f: ShapeFault | LinkFault) -> list[str]:
        if f.link is not None:
            return [edge_link(f.link)]
        if f.robot is not None:
            return [access_link(f.robot)]
        return [access_link(i) for i in range(self.n)]

    def links(self) -> list[str]:
        """Every link that some fault touches (each needs a shaper), sorted."""
        out: set[str] = set()
        for f in self.faults:
            if isinstance(f, ShapeFault | LinkFault):
                out.update(self._link_ids(f))
        return sorted(out, key=_link_sort_key)

    def shaped_edges(self) -> list[Edge]:
        return [tuple(map(int, lk[5:].split("-"))) for lk in self.links() if lk.startswith("edge/")]

    def shape_at(self, link: str, t: float) -> Shape:
        """The link's shape at run time ``t``: every active shape fault on it, added up."""
        s = CLEAR
        for f in self.faults:
            if isinstance(f, ShapeFault) and link in self._link_ids(f) and _active(f.at_s, f.for_s, t):
                s = s.plus(f.shape)
        return s

    def cut_at(self, link: str, t: float) -> LinkFault | None:
        for f in self.faults:
            cut = isinstance(f, LinkFault) and f.kind == "cut" and link in self._link_ids(f)
            if cut and _active(f.at_s, f.for_s, t):
                return f
        return None

    def schedule(self) -> list[Action]:
        """Every timed action, in time order; within one instant, in the order of the specs.

        Shapes and cuts that hold from t = 0 are not actions: the shapers start with them
        (``shape_at(link, 0)``, ``cut_at(link, 0)``), so the first tick already sees them.
        Overlapping cuts of one link make one outage (one cut, one heal)."""
        acts: list[tuple[float, int, int, Action]] = []

        def add(a: Action, idx: int) -> None:
            acts.append((a.t, idx, len(acts), a))

        index = {id(f): k for k, f in enumerate(self.faults)}
        for link in self.links():
            times = sorted(
                {
                    t
                    for f in self.faults
                    if f.kind in ("shape", "cut") and link in self._link_ids(f)
                    for t in _edges_of_window(f.at_s, f.for_s)
                    if t > 0
                }
            )
            prev_shape, prev_cut = self.shape_at(link, 0.0), self.cut_at(link, 0.0)
            for t in times:
                s, c = self.shape_at(link, t), self.cut_at(link, t)
                if s != prev_shape:
                    causes = self._causes(link, t)
                    add(
                        Action(t, "shape", link, "; ".join(f.spec for f in causes), shape=s),
                        index[id(causes[0])],
                    )
                if c is not None and prev_cut is None:
                    add(Action(t, "cut", link, c.spec, mode=c.mode), index[id(c)])
                elif c is None and prev_cut is not None:
                    add(Action(t, "heal", link, prev_cut.spec), index[id(prev_cut)])
                prev_shape, prev_cut = s, c
        for k, f in enumerate(self.faults):
            if f.kind == "reset":
                for link in self._link_ids(f):
                    add(Action(f.at_s, "reset", link, f.spec), k)
            elif isinstance(f, ProcessFault):
                if f.robot is None:  # clock-restart / monitor-restart
                    target, kind = f.kind.removesuffix("-restart"), "restart"
                else:
                    target, kind = f"robot/{f.robot}", f.kind
                add(Action(f.at_s, kind, target, f.spec), k)
                if f.kind == "pause":
                    add(Action(f.at_s + f.for_s, "resume", target, f.spec), k)
        return [a for *_, a in sorted(acts, key=lambda x: x[:3])]

    def _causes(self, link: str, t: float) -> list[ShapeFault]:
        """The shape faults whose window opens or closes on ``link`` at ``t`` (at t = 0:
        every one active), for the log."""
        mine = [f for f in self.faults if isinstance(f, ShapeFault) and link in self._link_ids(f)]
        edge = [f for f in mine if t in _edges_of_window(f.at_s, f.for_s)]
        return edge or [f for f in mine if _active(f.at_s, f.for_s, t)]

    def describe(self) -> list[dict]:
        """The plan as run-log records (static shapes at t = 0, then the schedule)."""
        out = []
        for link in self.links():
            s, c = self.shape_at(link, 0.0), self.cut_at(link, 0.0)
            if not s.is_clear:
                cause = "; ".join(f.spec for f in self._causes(link, 0.0))
                out.append(Action(0.0, "shape", link, cause, s).event())
            if c is not None:
                out.append(Action(0.0, "cut", link, c.spec, mode=c.mode).event())
        return out + [a.event() for a in self.schedule()]

    # ---- what the launcher must prepare for

    def kinds(self) -> set[str]:
        return {f.kind for f in self.faults}

    def restarted_robots(self) -> set[int]:
        """Robots that a ``restart`` fault starts again (the launcher keeps their last state)."""
        return {f.robot for f in self.faults if f.kind == "restart" and f.robot is not None}

    def max_added_delay_s(self) -> float:
        """An upper bound of the delay any state can pick up: every shape's delay + jitter
        added together (a path crosses at most an access link and an edge link)."""
        return sum(f.shape.delay_s + f.shape.jitter_s for f in self.faults if isinstance(f, ShapeFault))

    def _revival(self, kill: ProcessFault) -> float | None:
        """When a killed robot is started again (the first restart of it after the kill)."""
        later = [f.at_s for f in self.faults if f.kind == "restart" and f.robot == kill.robot]
        later = [t for t in later if t >= kill.at_s]
        return min(later) if later else None

    def longest_outage_s(self) -> float:
        """The longest time a process may be cut off, stopped or dead (``inf``: to the end of
        the run); 0 without cuts, pauses and kills."""
        out = 0.0
        for f in self.faults:
            if f.kind in ("cut", "pause"):
                out = max(out, math.inf if f.for_s is None else f.for_s)
            elif f.kind == "kill":
                back = self._revival(f)
                out = max(out, math.inf if back is None else back - f.at_s)
        return out

    def check_mode(self, mode: str) -> None:
        """Lockstep cannot finish without every robot: a killed robot must be restarted."""
        if mode != "lockstep":
            return
        for f in self.faults:
            if f.kind == "kill" and self._revival(f) is None:
                raise FaultError(
                    f"--fault {f.spec!r}: lockstep cannot finish without robot {f.robot}: add "
                    f"--fault restart={f.robot}@... or use --mode realtime"
                )

    def check_schedule(self, duration_s: float) -> None:
        """A fault that would start at or after the end of a realtime run never happens: say
        so at start instead of running without it. (Lockstep's run time is wall time, which
        the scenario's duration does not bound, so it is not checked there.)"""
        for f in self.faults:
            if f.at_s >= duration_s:
                raise FaultError(
                    f"--fault {f.spec!r}: starts at {f.at_s:g} s, at or after the end of the run "
                    f"({duration_s:g} s): it would never happen"
                )


def _edges(edges) -> frozenset[Edge] | None:
    if edges is None:
        return None
    return frozenset((min(int(a), int(b)), max(int(a), int(b))) for a, b in edges)


def _link_sort_key(link: str):
    kind, _, rest = link.partition("/")
    return (kind, tuple(int(x) for x in rest.split("-")))


def _active(at_s: float, for_s: float | None, t: float) -> bool:
    return at_s <= t and (for_s is None or t < at_s + for_s)


def _edges_of_window(at_s: float, for_s: float | None) -> tuple[float, ...]:
    return (at_s,) if for_s is None else (at_s, at_s + for_s)


# ====================================================================== the shaped topology


@dataclass
class ShapedNetwork:
    """Where each robot connects when a run has link faults (docs/faults.md, "Wiring").

    ``robot_endpoint[i]``: robot i's main session (through ``access/i`` when shaped).
    ``via[i][j]``: the endpoint of robot i's extra session that subscribes to neighbour j's
    state (and liveliness) through ``edge/i-j``; absent for unshaped edges."""

    robot_endpoint: list[str]
    via: dict[int, dict[int, str]]
    shapers: dict[str, LinkShaper]

    def close(self) -> None:
        for s in self.shapers.values():
            s.close()

    def __enter__(self) -> ShapedNetwork:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, dict]:
        return {k: s.stats() for k, s in self.shapers.items()}


def shaped_network(
    plan: FaultPlan, router_port: int, host: str = "127.0.0.1", seed: int | None = None
) -> ShapedNetwork:
    """Start one ``LinkShaper`` per link of ``plan`` in front of the router at
    ``host:router_port``, set to the plan's shape and cut at t = 0.

    An access shaper shapes ``up`` (robot -> router: everything the robot sends reaches
    everyone ``delay`` later); an edge shaper shapes ``down`` (router -> the receiving robot's
    edge session: only the states crossing that edge). A cut blackholes both directions."""
    direct = f"tcp/{host}:{router_port}"
    shapers: dict[str, LinkShaper] = {}
    try:
        for k, link in enumerate(plan.links()):
            shape = plan.shape_at(link, 0.0)
            up, down = (shape, CLEAR) if link.startswith("access/") else (CLEAR, shape)
            sh = LinkShaper(
                (host, 0),
                (host, router_port),
                up=up,
                down=down,
                name=link,
                seed=None if seed is None else seed + k,
            )
            shapers[link] = sh
            cut = plan.cut_at(link, 0.0)
            if cut is not None:
                sh.cut(cut.mode)
    except BaseException:
        for s in shapers.values():
            s.close()
        raise
    robot_ep = [
        shapers[access_link(i)].endpoint if access_link(i) in shapers else direct for i in range(plan.n)
    ]
    via: dict[int, dict[int, str]] = {}
    for i, j in plan.shaped_edges():
        ep = shapers[edge_link((i, j))].endpoint
        via.setdefault(i, {})[j] = ep
        via.setdefault(j, {})[i] = ep
    return ShapedNetwork(robot_ep, via, shapers)


def shaped_endpoints(n: int, router_port: int, faults: Sequence[str] | Sequence[Fault]):
    """Brief-style shortcut: (endpoint per robot, list of shapers) for ``faults`` on ``n``
    robots; edge paths are in ``shaped_network(...).via``."""
    parsed = tuple(parse_fault(f) if isinstance(f, str) else f for f in faults)
    net = shaped_network(FaultPlan(parsed, n), router_port)
    return net.robot_endpoint, list(net.shapers.values())


# ====================================================================== the executor


class FaultInjector:
    """Runs a plan's schedule: link actions on the shapers, process actions through
    ``on_process(action)`` (the launcher owns the processes), every action reported to
    ``on_event(record)``. Call ``poll(t)`` with the run time (s since the first tick)
    from the supervision loop; it does what is due and returns it."""

    def __init__(
        self,
        plan: FaultPlan,
        net: ShapedNetwork,
        on_process: Callable[[Action], None],
        on_event: Callable[[dict], None] = lambda ev: None,
    ) -> None:
        self.net, self.on_process, self.on_event = net, on_process, on_event
        self.pending = deque(plan.schedule())
        self.done: list[Action] = []

    def poll(self, t: float) -> list[Action]:
        due = []
        while self.pending and self.pending[0].t <= t:
            a = self.pending.popleft()
            ev = a.event()
            ev["at"] = t
            ev["wall"] = time.time()  # when it was done (detection times are measured from here)
            try:
                ev.update(self._apply(a) or {})
            except Exception as e:  # noqa: BLE001 -- a failed fault is recorded, never fatal
                ev["error"] = str(e) or type(e).__name__
            self.on_event(ev)
            self.done.append(a)
            due.append(a)
        return due

    def _apply(self, a: Action) -> dict | None:
        """Do ``a``; a process action may return details for its log record (pids, ...)."""
        if a.target.startswith(("access/", "edge/")):
            sh = self.net.shapers[a.target]
            direction = UP if a.target.startswith("access/") else DOWN
            if a.kind == "shape":
                sh.set_shape(a.shape, direction)
            elif a.kind == "cut":
                sh.cut(a.mode or "hold")
            elif a.kind == "heal":
                sh.heal()
            elif a.kind == "reset":
                sh.reset()
            else:
                raise ValueError(f"unknown link action {a.kind!r}")
            return None
        extra = self.on_process(a)
        return extra if isinstance(extra, dict) else None


# ====================================================================== fault events on the wire

# The launcher publishes each fault record on ``fincoop/<swarm>/fault`` (JSON, one object)
# for the monitor to write into the run log, and appends it to ``<run>/faults.jsonl`` as the
# durable copy that a restarted monitor reads back. ``seq`` numbers them from 0.
FAULTS_FILE = "faults.jsonl"
MAX_EVENT_BYTES = 4096
_EVENT_STR = ("fault", "action", "target")
_EVENT_NUM = ("t", "at", "wall", "delay_s", "jitter_s", "bandwidth_Bps")


def fault_key(swarm: str) -> str:
    return f"fincoop/{swarm}/fault"


def encode_fault_event(ev: dict) -> bytes:
    """One fault record as compact JSON (ValueError if it is not JSON-able or too long)."""
    out = json.dumps(ev, sort_keys=True, allow_nan=False, separators=(",", ":")).encode()
    if len(out) > MAX_EVENT_BYTES:
        raise ValueError(f"fault record of {len(out)} bytes exceeds {MAX_EVENT_BYTES}")
    return out


def decode_fault_event(payload: bytes) -> dict:
    """A fault record from the wire or from faults.jsonl; ValueError (one line) for anything
    else: not UTF-8 JSON, not an object, no int ``seq``, a wrong-typed known field."""
    if len(payload) > MAX_EVENT_BYTES:
        raise ValueError(f"fault record of {len(payload)} bytes exceeds {MAX_EVENT_BYTES}")
    try:
        ev = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ValueError("fault record is not UTF-8 JSON") from None
    if not isinstance(ev, dict):
        raise ValueError("fault record is not a JSON object")
    seq = ev.get("seq")
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        raise ValueError("fault record has no sequence number")
    for k in _EVENT_STR:
        if not isinstance(ev.get(k), str):
            raise ValueError(f"fault record field {k!r} is not text")
    for k in _EVENT_NUM:
        v = ev.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)):
            raise ValueError(f"fault record field {k!r} is not a finite number")
    return ev


def read_fault_file(path) -> list[dict]:
    """Every intact record of a faults.jsonl (a torn or junk line is skipped)."""
    out = []
    try:
        lines = Path(path).read_bytes().splitlines()
    except OSError:
        return out
    for line in lines:
        with contextlib.suppress(ValueError):
            out.append(decode_fault_event(line))
    return out


# ====================================================================== recovery, measured from the log


def _subject(target: str) -> tuple[str, str] | None:
    """The liveliness (role, id) a fault's target owns: robot/3 and access/3 -> ("robot", "3")."""
    if target.startswith(("robot/", "access/")):
        return ("robot", target.split("/", 1)[1])
    if target in ("clock", "monitor"):
        return (target, "0")
    return None  # an edge: no process goes away


REJOIN_TRACK = 0.01  # back on the no-fault run: tracking error within this of simulate's ...
REJOIN_CONS = 0.05  # ... and consensus error below this, for the rest of the run


def recovery_report(run_dir, scn) -> list[dict]:
    """Recovery of a run with faults, from its run log (and ``simulate`` of the same
    scenario as the no-fault reference; docs/faults.md). One entry per fault record, with
    where it applies:

    - ``detected_s``: wall time from the fault to the monitor hearing the process's
      liveliness token go (kill, pause, reset or cut of a robot's link, restart);
    - ``back_s``: from the fault to the token coming back (restart, resume, heal, reset);
    - ``reconverged_s``: simulated time from the fault until the swarm is back on the
      no-fault run for the rest of the run: tracking error within REJOIN_TRACK of
      simulate's at the same tick and consensus error below REJOIN_CONS; None if never;
    - ``lost_ticks``, ``down_s``: a monitor restart's gap (its ``monitor_gap`` event)."""
    from fincoop_net.core import metrics
    from fincoop_net.rundata import load_run
    from fincoop_net.sim import simulate

    run = load_run(run_dir, held=True)  # the one log reader: ticks by k, events with their wall
    events = run.events
    ts = run.times
    pos = run.held_positions.reshape(run.k_count, scn.n, 2)  # as recorded: a held state counts
    offsets = np.array(scn.formation, dtype=float).reshape(scn.n, 2)
    e_t = metrics.tracking_error(pos, offsets, run.targets)
    e_c = metrics.consensus_error(pos, offsets)
    ref = simulate(scn)
    ks = run.ks.astype(int)
    e_ref = metrics.tracking_error(ref.positions, offsets, ref.targets)[np.clip(ks, 0, len(ref.targets) - 1)]
    on_track = (np.abs(e_t - e_ref) <= REJOIN_TRACK) & (e_c < REJOIN_CONS)
    tokens = [
        (float(e.get("wall", 0.0)), e["event"], (e["detail"].get("role"), str(e["detail"].get("id"))))
        for e in events
        if e["event"] in ("joined", "left") and isinstance(e.get("detail"), dict)
    ]
    gaps = [e["detail"] for e in events if e["event"] == "monitor_gap"]
    out = []
    for f in (e for e in events if e["event"] == "fault" and isinstance(e.get("detail"), dict)):
        d = f["detail"]
        action, target, wall = d.get("action"), d.get("target", ""), float(d.get("wall", f.get("wall", 0)))
        entry = {"fault": d.get("fault"), "action": action, "target": target, "t": round(float(f["t"]), 3)}
        who = _subject(target)

        def after(kind: str, who=who, wall=wall) -> float | None:
            later = [w - wall for w, ev, sub in tokens if ev == kind and sub == who and w >= wall - 0.05]
            return round(min(later), 3) if later else None

        if who is not None and action in ("kill", "pause", "cut", "restart", "reset"):
            entry["detected_s"] = after("left")
        if who is not None and action in ("restart", "resume", "heal", "reset"):
            entry["back_s"] = after("joined")
        if action in ("restart", "resume", "heal", "reset") and len(ts):
            i0 = int(np.searchsorted(ts, float(f["t"])))
            bad = np.flatnonzero(~on_track[i0:])
            if i0 >= len(ts) or not on_track[-1]:
                entry["reconverged_s"] = None
            else:
                i1 = i0 if len(bad) == 0 else i0 + int(bad[-1]) + 1
                entry["reconverged_s"] = round(max(0.0, float(ts[i1] - f["t"])), 3)
        if target == "monitor" and action == "restart" and gaps:
            g = gaps.pop(0)
            entry["lost_ticks"] = g.get("lost_ticks")
            entry["down_s"] = None if g.get("down_s") is None else round(float(g["down_s"]), 3)
        out.append(entry)
    return out


__all__ = [
    "Action",
    "CLEAR",
    "DOWN",
    "FAULTS_FILE",
    "Fault",
    "FaultError",
    "FaultInjector",
    "FaultPlan",
    "LinkFault",
    "LinkShaper",
    "ProcessFault",
    "Shape",
    "ShapeFault",
    "ShapedNetwork",
    "UP",
    "access_link",
    "decode_fault_event",
    "edge_link",
    "encode_fault_event",
    "fault_key",
    "parse_fault",
    "parse_rate",
    "parse_time",
    "read_fault_file",
    "recovery_report",
    "shaped_endpoints",
    "shaped_network",
]
