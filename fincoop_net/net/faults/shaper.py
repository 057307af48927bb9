"""The link shaper (docs/faults.md): ``LinkShaper``, a user-space TCP proxy in its own thread,
modelled on toxiproxy's toxics.

Bytes are forwarded both ways through one timed queue per direction. A chunk that arrives
at time a is released at

    r = max(r_prev_end, a + delay + U(-jitter, jitter))        (order-preserving jitter)

and, with a bandwidth cap B (bytes/s), it is serialised after the previous one:
r_end = max(r, r_prev_end) + len / B. Runtime controls: ``set`` (delay, jitter, bandwidth per
direction), ``cut`` (blackhole: connections stay open, bytes are held -- as TCP
retransmission would deliver them after the outage -- or dropped), ``heal``, ``reset``
(every connection closed with RST). A full queue stops reading, so the sender feels TCP
back-pressure as on a real slow link.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import math
import random
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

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
