"""Zenoh configuration and opening, for a run on this machine and for a LAN.

Topology (docs/runtime.md): ``fincoop run`` holds one Python Zenoh session in **router**
mode on a free loopback TCP port; every role connects to it as a **client**. Peers do not
relay for each other (docs/runtime.md, "Zenoh behaviour"), so a star through one router is the simplest layout
in which everyone hears exactly the keys they subscribe to. Multicast scouting is off
unless a ``-c`` config file turns it on.
"""

from __future__ import annotations

import ctypes
import json
import os
import queue
import signal
import socket
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh


class SessionError(RuntimeError):
    """Zenoh could not be opened (no router, port taken); the message is one line for the user."""


class ConfigError(ValueError):
    """A bad Zenoh setting or config file: the user's input, reported in one line."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (bind to port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def loopback_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def _insert(conf: zenoh.Config, key: str, value) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except Exception as e:  # noqa: BLE001 -- zenoh raises ZError/ValueError for a bad value
        raise ConfigError(f"bad Zenoh setting {key} = {value!r}: {_one_line(e)}") from None


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    # Zenoh appends " at /root/.cargo/...rs:NN." source locations: useless to a user.
    return text.split(" at /")[0]


# Set in every config built here (not in a ``-c`` file's). Zenoh's shared-memory support
# keeps a watchdog that wakes periodically in every process, even if no buffer is ever
# shared, and our messages (< 1 KiB) never use it: turning it off cuts an idle process's CPU
# several times (measured in docs/runtime.md, "Performance").
#
# Each link's transmit queue holds Zenoh's maximum of 16 batches of data, not its default 2.
# Express messages are not held back to be batched with later ones, so a burst (the world's
# N poses, the router's fan-out of a tick) fills 2 at once, and under congestion control
# BLOCK the sender -- or the router's forwarding from the whole incoming link -- waits for
# the writer thread: a loaded swarm can fall behind for good (docs/runtime.md,
# "Performance"). Batches are allocated when used.
TX_QUEUE_DATA = 16
TRANSPORT_DEFAULTS: dict[str, object] = {
    "transport/shared_memory/enabled": False,
    "transport/link/tx/queue/size/data": TX_QUEUE_DATA,
}

# A role with one message loop needs no pool of Zenoh threads. Default pools: app 1, acc 1,
# rx 2, tx 1, net 1 worker(s); this hands every pool over to one worker thread. Only for a
# *client*: a router forwards between links inside its receive task and blocks (congestion
# control BLOCK) until a transmit task runs; with one worker that task never runs -- a
# deadlock (seen: with a one-worker router no tick reached the robots; links closed 5 s later).
LEAN_RUNTIME = (
    "(app: (worker_threads: 1), rx: (handover: app), tx: (handover: app), "
    "acc: (handover: app), net: (handover: app))"
)
RUNTIME_ENV = "ZENOH_RUNTIME"


def use_lean_runtime(conf: zenoh.Config) -> bool:
    """Ask Zenoh for LEAN_RUNTIME in this process if ``conf`` is a client's and the user did
    not set ``ZENOH_RUNTIME`` (an empty value would make Zenoh panic: it is replaced). Zenoh
    reads the variable once, when it starts its first thread pool: call this before the first
    session of the process is opened. Returns whether the lean runtime was requested."""
    if os.environ.get(RUNTIME_ENV, "").strip() or config_mode(conf) != "client":
        return False
    os.environ[RUNTIME_ENV] = LEAN_RUNTIME
    return True


def config_mode(conf: zenoh.Config) -> str:
    """The ``mode`` of a config: "client", "peer" (also Zenoh's default when unset), "router"."""
    try:
        mode = json.loads(conf.get_json("mode"))
    except Exception:  # noqa: BLE001 -- a config without the key
        mode = None
    return mode if isinstance(mode, str) else "peer"


def make_config(
    mode: str = "client",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """The config of one role, zenoh-tool style: ``-c`` file first, then ``-e``/``-l``.

    Without a file: the given mode, multicast scouting off, gossip off. With a file the
    file decides everything except the endpoints given on the command line."""
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ConfigError(f"Zenoh config file {str(path)!r} does not exist")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as e:  # noqa: BLE001
            raise ConfigError(f"cannot read Zenoh config {str(path)!r}: {_one_line(e)}") from None
    else:
        conf = zenoh.Config()
        _insert(conf, "mode", mode)
        _insert(conf, "scouting/multicast/enabled", False)
        _insert(conf, "scouting/gossip/enabled", False)
        for key, value in TRANSPORT_DEFAULTS.items():
            _insert(conf, key, value)
    if connect:
        _insert(conf, "connect/endpoints", list(connect))
    if listen:
        _insert(conf, "listen/endpoints", list(listen))
    if lease_ms is not None:
        _insert(conf, "transport/link/tx/lease", int(lease_ms))
    return conf


_opened = False


def zenoh_open(conf: zenoh.Config) -> zenoh.Session:
    """``zenoh.open``, remembered: from the first session on, Zenoh's runtime threads run in
    this process and forking it is unsafe (spawner.can_prefork). Every role opens its sessions
    here. (A thread names itself only once it first runs -- on a loaded host that can be after
    ``zenoh.open`` returned -- so their names alone cannot tell in time.)"""
    global _opened
    _opened = True
    return zenoh.open(conf)


def zenoh_opened() -> bool:
    """Whether this process has opened a Zenoh session (``zenoh_open``)."""
    return _opened


def open_session(conf: zenoh.Config, timeout_s: float = 0.0) -> zenoh.Session:
    """``zenoh.open`` that retries (every 0.2 s) for up to ``timeout_s`` while the router is
    not up yet, e.g. a LAN robot started before ``fincoop run``. Use it in ``with``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh_open(conf)
        except Exception as e:  # noqa: BLE001
            if time.monotonic() >= deadline:
                raise SessionError(f"cannot open Zenoh session: {_one_line(e)}") from None
            time.sleep(0.2)


def open_local_router(
    listen: Sequence[str] = (), attempts: int = 8, lease_ms: int | None = None
) -> tuple[zenoh.Session, str]:
    """A router session on a free loopback port (plus ``listen``); returns (session, endpoint).
    ``lease_ms``: its own lease, which decides how soon a silent client is declared gone.

    The free port can be taken by someone else between probe and bind: retry on a new one."""
    last = ""
    for _ in range(attempts):
        ep = loopback_endpoint(free_port())
        conf = make_config("router", listen=[ep, *listen], lease_ms=lease_ms)
        try:
            return zenoh_open(conf), ep
        except Exception as e:  # noqa: BLE001
            last = _one_line(e)
            if any(ep2 in last for ep2 in listen):  # the user's endpoint is the problem
                break
    raise SessionError(f"cannot start the local Zenoh router: {last}")


# ---------------------------------------------------------------- process plumbing of a role

PARENT_ENV = "FINCOOP_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """When started by ``fincoop run`` (``FINCOOP_PARENT_PID`` set), ask Linux to SIGKILL this
    process if the launcher dies, even by SIGKILL: no orphan outlives it. Done in the child
    itself, not in ``preexec_fn`` (unsafe: the launcher runs Zenoh threads)."""
    parent = os.environ.get(PARENT_ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != parent:  # the launcher died before prctl took effect
        os._exit(1)


class StopSignals:
    """SIGTERM/SIGINT set ``signum`` and wake the role's loop by putting ``wake`` on its queue
    (``queue.SimpleQueue.put`` is safe in a signal handler). Restores the old handlers on exit."""

    def __init__(self, q: queue.SimpleQueue, wake: object) -> None:
        self.q, self.wake = q, wake
        self.signum: int | None = None
        self._old: dict[int, object] = {}

    def _handler(self, signum: int, _frame: object) -> None:
        self.signum = signum
        self.q.put(self.wake)

    def __enter__(self) -> StopSignals:
        for s in (signal.SIGTERM, signal.SIGINT):
            self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
