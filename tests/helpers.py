"""Helpers shared by several test modules (their fixtures are in conftest.py)."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]

# Hypothesis profiles (loaded in conftest.py): "quick", the default, sized for the quick tier's
# budget; "deep" runs every property test on ten times its examples (HYPOTHESIS_PROFILE=deep).
HYPOTHESIS_PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "quick")
EXAMPLES_SCALE = {"quick": 1, "deep": 10}


def examples(n: int) -> int:
    """``max_examples`` of a property test: ``n`` in the quick profile, more in the deep one.
    Give every ``@settings`` its count through this, so the deep profile reaches it."""
    return n * EXAMPLES_SCALE.get(HYPOTHESIS_PROFILE, 1)


def fincoop_in_process(*args: str) -> subprocess.CompletedProcess:
    """``fincoop ARGS`` run by the app itself in this process (typer's CliRunner), as a
    finished process: exit code, stdout, stderr. An exception that escapes the app is put on
    stderr as the traceback a process would print. For a refusal that starts nothing, where the
    message is the case: a ``python -m fincoop_net`` process costs a second of imports first."""
    import traceback

    from typer.testing import CliRunner

    from fincoop_net.cli import app

    r = CliRunner().invoke(app, list(args), prog_name="fincoop")
    err = r.stderr
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        err += "".join(traceback.format_exception(r.exception))
    return subprocess.CompletedProcess(list(args), r.exit_code, r.stdout, err)


def load_file(relpath: str) -> ModuleType:
    """A script of the repository (``scripts/...``, ``deploy/...``) imported as a module."""
    path = ROOT / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class LoopbackServer:
    """A loopback TCP server in a thread: ``echo`` sends back what it reads; else it records
    (arrival time, bytes) of every read."""

    def __init__(self, echo: bool) -> None:
        self.echo = echo
        self.reads: list[tuple[float, bytes]] = []
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.port = self.sock.getsockname()[1]
        self.conns: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.conns.append(c)
            threading.Thread(target=self._serve, args=(c,), daemon=True).start()

    def _serve(self, c: socket.socket) -> None:
        with c:
            while True:
                try:
                    d = c.recv(65536)
                except OSError:
                    return
                if not d:
                    return
                if self.echo:
                    c.sendall(d)
                else:
                    self.reads.append((time.monotonic(), d))

    def received(self) -> bytes:
        """Every byte read so far, in order (one connection at a time)."""
        return b"".join(d for _, d in self.reads)

    def close(self) -> None:
        self.sock.close()
        for c in self.conns:
            with contextlib.suppress(OSError):
                c.close()


class RoleProcesses:
    """Role processes started by hand (one per ``start``), each with its stderr in
    ``<log_dir>/<name>.log``. Leaving the ``with`` block kills the ones still running."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, name: str, argv: list[str], stdout=subprocess.DEVNULL, cwd=None) -> subprocess.Popen:
        log = self.log_dir / f"{name}.log"
        with open(log, "wb") as err:  # a file, not a pipe: a full pipe would block the role
            p = subprocess.Popen(argv, stdout=stdout, stderr=err, cwd=cwd)
        self.procs.append((p, log))
        return p

    def wait_ok(self, timeout: float = 20.0, skip: tuple[subprocess.Popen, ...] = ()) -> None:
        """Every process but ``skip`` exits 0 (else: the tail of its log)."""
        for p, log in self.procs:
            if p not in skip:
                assert p.wait(timeout=timeout) == 0, log.read_text()[-2000:]

    def kill(self) -> None:
        for p, _ in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()

    def __enter__(self) -> RoleProcesses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()


def world_stops(records: list[dict]) -> list[tuple[float, list[int]]]:
    """(t, robots) of every tick record on which the world stopped live robots: their
    applied velocity is exactly zero, which the law never commands while it moves (a command
    that came too late, docs/plant.md). A stall of the host shows as such ticks (docs/runtime.md,
    "The VM's floor"). The last tick record is left out: nothing is applied after it."""
    ticks = [r for r in records if r["kind"] == "tick"][:-1]
    out = []
    for r in ticks:
        idle = [i for i, v in enumerate(r["vel"]) if i not in r["missing"] and v is not None and not any(v)]
        if idle:
            out.append((r["t"], idle))
    return out


class LiveRun:
    """``fincoop run`` of ``swarm`` on its own router port (``--listen``), and a plain client
    session of our own on it that follows the clock's newest tick: for tests that put forged
    or extra messages on a running swarm. ``args``: the run's own options (mode, duration...)."""

    def __init__(self, tmp_path: Path, *args: str, swarm: str = "paper-ring5") -> None:
        from fincoop_net.net.session import free_port, loopback_endpoint

        self.swarm, self.port = swarm, free_port()
        self.endpoint = loopback_endpoint(self.port)
        self.out = Path(tmp_path) / "run"
        argv = [sys.executable, "-m", "fincoop_net", "run", swarm, *args, "--out", str(self.out)]
        argv += ["--no-plot", "--no-progress", "--listen", self.endpoint]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.newest = -1

    def __enter__(self) -> LiveRun:
        import zenoh

        from fincoop_net.net import messages as m
        from fincoop_net.net.session import make_config, open_session

        self.session = open_session(make_config("client", connect=[self.endpoint]), 20)
        s = self.session.__enter__()

        def on_tick(sample) -> None:
            with contextlib.suppress(m.BadMessage):
                self.newest = max(self.newest, m.decode_tick(sample.payload.to_bytes(), self.swarm).k)

        key = m.clock_key(self.swarm)
        self.sub = s.declare_subscriber(key, on_tick, allowed_origin=zenoh.Locality.REMOTE)
        return self

    def wait_tick(self, k: int, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while self.newest < k:
            assert time.monotonic() < deadline and self.proc.poll() is None, "the run did not get there"
            time.sleep(0.002)

    def put(self, key: str, payload: bytes) -> None:
        import zenoh

        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def finish(self, timeout: float = 90) -> tuple[int, str]:
        """Waits for the run to end: (its exit code, the tail of its stderr)."""
        self.sub.undeclare()
        _, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, err.decode()[-2000:]

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(Exception):
            self.session.__exit__(None, None, None)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
