"""Pre-forked role processes: the interpreter and its imports, paid once (docs/runtime.md,
"Supervision"; the start-up it saves: "Performance", item 5).

Before it opens its router the launcher forks one child per robot (``prefork_robots``) and
one each for the monitor, the clock and the world (``Prefork.fork``). A child is an
ordinary OS process that opens its own Zenoh session after the fork, waits on a pipe for
its command line (``Prefork.release``: each child its own, e.g. a robot's shaper endpoint
under ``--fault``), runs it through ``run`` (the CLI's entry, handed over: this module
imports no CLI) and ends with ``os._exit``. To the launcher it looks like a
``subprocess.Popen`` (``ForkedProcess``). Only where it is safe (``can_prefork``); else, or
with ``FINCOOP_PREFORK=0``, the roles are exec'd. ``Zygote`` forks the roles that are
started again while the run goes on (``--restart robots``, a ``--fault`` restart), from a
process made before the router.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import NoReturn

from fincoop_net.net.session import zenoh_opened

PREFORK_ENV = "FINCOOP_PREFORK"  # "0": exec every robot (the fallback, and for comparisons)
ENDPOINT_SLOT = "\0endpoint\0"  # in a child's argv: replaced by the router's endpoint
_ZENOH_POOLS = ("app-", "acc-", "rx-", "tx-", "net-")  # Zenoh's thread names (zenoh-runtime)
_PR_SET_NAME = 15


def zenoh_threads() -> list[str]:
    """Names of this process's Zenoh runtime threads (none before the first session opens)."""
    names = []
    try:
        for tid in os.listdir("/proc/self/task"):
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            if name.startswith(_ZENOH_POOLS):
                names.append(name)
    except OSError:
        return ["unknown"]  # cannot tell: assume the worst
    return names


def can_prefork() -> bool:
    """Forking is possible and safe here: Linux, and this process has opened no Zenoh session
    (``session.zenoh_open``), runs no Zenoh thread (of a session other code opened) and no
    other Python thread (a fork copies one thread; a lock another thread held would stay
    locked in the child). ``FINCOOP_PREFORK=0`` turns it off."""
    if os.environ.get(PREFORK_ENV, "1").strip() == "0":
        return False
    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return False
    return threading.active_count() == 1 and not zenoh_opened() and not zenoh_threads()


class ForkedProcess:
    """The part of ``subprocess.Popen`` the launcher uses, for a child made by ``os.fork``."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: nothing more to learn
                self.returncode = 255
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)  # -N when killed by signal N
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"robot pid {self.pid}", timeout)
            time.sleep(0.01)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:  # never signal a pid that was reaped (it may be a stranger's now)
            os.kill(self.pid, signum)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Prefork:
    """Children forked before the router exists, each waiting for ``release``."""

    def __init__(self, run: Callable[[list[str]], int]) -> None:
        """``run(args)``: run ``fincoop ARGS`` in this process, return its exit code."""
        self.run = run
        # (role, ident) -> the child and its log: ("robot", i), or (role, None) for the others
        self.children: dict[tuple[str, int | None], tuple[ForkedProcess, Path]] = {}
        # (role, ident) -> the write end of the child's pipe and the argv it was forked with
        self._pipes: dict[tuple[str, int | None], tuple[int, list[str]]] = {}

    def fork(
        self,
        ident: int | None,
        argv: Sequence[str],
        log_path: Path,
        env: dict[str, str],
        role: str = "robot",
        keep_stdout: bool = False,
    ) -> ForkedProcess:
        """Fork the child that will run ``argv`` (``[python, -m, fincoop_net, ROLE, ...]``,
        with ENDPOINT_SLOT where the endpoint goes), or the argv ``release`` gives it, with
        ``env``, stderr to ``log_path``; stdout to /dev/null unless ``keep_stdout`` (the
        monitor's progress panel). It is ``children[(role, ident)]``."""
        name = role if ident is None else f"{role}-{ident}"
        rfd, wfd = os.pipe()
        log_fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        for stream in (sys.stdout, sys.stderr):  # else the child would repeat buffered output
            stream.flush()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            _child(rfd, wfd, log_fd, list(argv), env, name, keep_stdout, self.run)
        os.close(rfd)
        os.close(log_fd)
        with contextlib.suppress(OSError):
            os.setpgid(pid, pid)  # also done in the child: whichever runs first
        proc = ForkedProcess(pid)
        self.children[(role, ident)] = (proc, log_path)
        self._pipes[(role, ident)] = (wfd, list(argv))
        return proc

    def release(self, endpoint: str, argvs: Mapping[tuple[str, int | None], Sequence[str]] | None = None):
        """Every waiting child starts now: the one of ``(role, ident)`` runs ``argvs[(role,
        ident)]`` if given (its own command line, ``[python, -m, fincoop_net, ROLE, ...]``:
        the exec'd one), else the argv it was forked with, ENDPOINT_SLOT replaced by
        ``endpoint``."""
        for key, (wfd, forked_argv) in self._pipes.items():
            argv = argvs[key] if argvs is not None and key in argvs else forked_argv
            args = [endpoint if a == ENDPOINT_SLOT else a for a in argv[3:]]
            with contextlib.suppress(OSError):  # a child that is gone: the launcher sees its exit
                _write_all(wfd, (json.dumps(args) + "\n").encode())
            os.close(wfd)
        self._pipes.clear()

    def cancel(self) -> None:
        """Children still waiting read end-of-file and exit 1 (no-op once released)."""
        for wfd, _ in self._pipes.values():
            os.close(wfd)
        self._pipes.clear()

    def abort(self) -> None:
        """No router after all: the waiting children read end-of-file and exit 1."""
        self.cancel()
        for proc, _ in self.children.values():
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _become_role(log_fd: int, keep: int, env: dict[str, str], name: str, keep_stdout: bool) -> None:
    """In a freshly forked child: its own process group, default signal handlers, stdin (and
    stdout unless ``keep_stdout``) on /dev/null, stderr on ``log_fd``, no other descriptor of
    the launcher but ``keep`` (-1: none), ``env``, and ``name`` for ``top``."""
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)  # its own process group, as Popen(process_group=0) gives
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
        signal.signal(s, signal.SIG_DFL)  # the launcher's handlers are not ours
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(null, 0)
    if not keep_stdout:
        os.dup2(null, 1)
    os.dup2(log_fd, 2)
    if keep < 0:
        os.closerange(3, _max_fd())
    else:
        os.closerange(3, keep)  # the launcher's other descriptors (pipes of other robots, ...)
        os.closerange(keep + 1, _max_fd())
    os.environ.clear()
    os.environ.update(env)
    gc.freeze()  # the launcher's objects: never scanned here, so their pages stay shared
    _set_name(name)


def _report_death(name: str, e: BaseException) -> None:
    """A forked child's last word on stderr, as a dying process would say it."""
    with contextlib.suppress(OSError):
        label = name.replace("-", " ")  # "robot 7", "monitor"
        os.write(2, f"fincoop: error: {label}: {type(e).__name__}: {e}\n".encode())


def _exit_flushed(code: int) -> NoReturn:
    """Leave a forked child without running the parent's atexit handlers, its output flushed."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def _child(
    rfd: int,
    wfd: int,
    log_fd: int,
    argv: list[str],
    env: dict[str, str],
    name: str,
    keep_stdout: bool,
    run: Callable,
) -> None:
    code = 1
    try:
        os.close(wfd)
        _become_role(log_fd, rfd, env, name, keep_stdout)
        set_cmdline(["fincoop", *("?" if a == ENDPOINT_SLOT else a for a in argv[3:])])
        line = _read_line(rfd)  # its command line (JSON), once the router is up
        os.close(rfd)
        if not line:
            code = 1  # the launcher gave up (no router): leave quietly
        else:
            args = [str(a) for a in json.loads(line)]
            set_cmdline(["fincoop", *args])
            code = run(args)
    except BaseException as e:  # noqa: BLE001 -- report it like a dying process would, then exit
        _report_death(name, e)
    finally:
        _exit_flushed(code)


def _read_line(fd: int) -> str:
    data = b""
    while not data.endswith(b"\n"):
        chunk = os.read(fd, 4096)
        if not chunk:
            return ""
        data += chunk
    return data.decode().strip()


def _write_all(fd: int, data: bytes) -> None:
    """All of ``data`` to ``fd`` (a pipe takes a long command line in more than one write)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _max_fd() -> int:
    try:
        return os.sysconf("SC_OPEN_MAX")
    except (ValueError, OSError):
        return 65536


def set_cmdline(args: Sequence[str]) -> bool:
    """Show ``args`` as this process's ``/proc/<pid>/cmdline`` (what ``ps`` prints), as
    setproctitle does: the original argv area is overwritten, NUL-padded, never overrun. A
    title longer than the area keeps its first two words (``fincoop ROLE``) and as much of
    its tail (``--id N``) as fits, whole words only. False if it could not be done."""
    try:
        with open("/proc/self/stat") as f:
            stat = f.read()
        fields = stat[stat.rindex(")") + 2 :].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (stat fields 48, 49)
    except (OSError, ValueError, IndexError):
        return False
    size = end - start
    if size <= 1:
        return False
    text = _fit(b"\0".join(a.encode() for a in args[:2]), b"\0".join(a.encode() for a in args[2:]), size - 1)
    buf = text + b"\0" * (size - len(text))
    ctypes.memmove(start, buf, size)
    return True


def _fit(head: bytes, tail: bytes, room: int) -> bytes:
    """``head`` NUL ``tail`` in ``room`` bytes: all of it, or the head and the end of the tail
    from a whole word on, or as much of the head as fits."""
    if not tail:
        return head[:room]
    whole = head + b"\0" + tail
    if len(whole) <= room:
        return whole
    left = room - len(head) - 1
    if left <= 0:
        return head[:room]
    cut = tail[-left:]  # left < len(tail) here
    if tail[-left - 1] != 0:  # the cut is inside a word: start at the next whole one
        cut = cut[cut.find(b"\0") + 1 :] if b"\0" in cut else b""
    return head + b"\0" + cut if cut else head


def _set_name(name: str) -> None:
    """The thread name ``top`` shows (15 bytes at most)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def prefork_robots(
    n: int,
    argv_of: Callable[[int], list[str]],
    log_path_of: Callable[[int], Path],
    env: dict[str, str],
    run: Callable[[list[str]], int],
) -> Prefork | None:
    """Fork robots 0..n-1 (``argv_of(i)``, ``log_path_of(i)``, each run by ``run``) if
    ``can_prefork()``, else None. A failed fork stops the ones made and raises SpawnError."""
    if not can_prefork():
        return None
    pre = Prefork(run)
    i = 0
    try:
        for i in range(n):
            pre.fork(i, argv_of(i), log_path_of(i), env)
    except OSError as e:  # no fork (EAGAIN: process limit), no pipe or file: the run cannot start
        pre.abort()
        raise SpawnError(
            f"cannot start robot {i}: {e.strerror or e} ({i} of {n} robot processes were forked; all stopped)"
        ) from None
    return pre


# ---------------------------------------------------------------- restarts after the router is up

_PR_SET_CHILD_SUBREAPER = 36
REPARENT_WAIT_S = 5.0  # a grandchild waits this long to become the launcher's child


class Zygote:
    """A process forked before the router (no thread yet) that forks role processes on request
    later, when the launcher runs Zenoh threads and may not fork itself (``--restart robots``):
    a restarted robot then starts in milliseconds, imported, instead of the seconds an exec'd
    interpreter takes on a loaded host.

    Each request is served by a double fork: the zygote forks, that child forks the role
    process and exits, and the role process -- an orphan -- is adopted by the launcher, a
    child subreaper (``PR_SET_CHILD_SUBREAPER``), so the launcher waits for it as for any
    child of its own (``ForkedProcess``). The role process starts only once adopted (its
    parent is the launcher), so its PR_SET_PDEATHSIG is tied to the launcher."""

    def __init__(self, run: Callable[[list[str]], int], warm: Callable[[], None] | None = None) -> None:
        """Fork the zygote (``can_prefork()`` must hold). ``run(args)``: ``fincoop ARGS``.
        ``warm()``: run once in the zygote before it serves anyone (imports, a first step):
        every process it forks then starts with that work done. On a loaded host each
        CPU-millisecond of a start costs many in wall time (the new process waits its turn
        among all runnable tasks), so what is done once here shortens every restart."""
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "PR_SET_CHILD_SUBREAPER failed")
        req_r, self._req = os.pipe()
        self._resp, resp_w = os.pipe()
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                os.close(self._req)
                os.close(self._resp)
                _zygote(req_r, resp_w, run, os.getppid(), warm)
            except BaseException:  # noqa: BLE001 -- never back into the launcher's code
                code = 1
            finally:
                os._exit(code)
        os.close(req_r)
        os.close(resp_w)
        self.pid = pid
        with contextlib.suppress(OSError):
            os.setpgid(pid, pid)
        self._buf = b""

    def spawn(
        self, argv: Sequence[str], log_path: Path, env: dict[str, str], name: str, keep_stdout: bool = False
    ) -> ForkedProcess:
        """A role process running ``argv`` (``[python, -m, fincoop_net, ROLE, ...]``), stderr to
        ``log_path``, stdout to /dev/null unless ``keep_stdout`` (a monitor's progress panel);
        raises OSError if the zygote cannot make one."""
        import select

        req = {"args": list(argv[3:]), "log": str(log_path), "env": env, "name": name, "stdout": keep_stdout}
        os.write(self._req, (json.dumps(req) + "\n").encode())
        deadline = time.monotonic() + 10.0
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._resp], [], [], left)[0]:
                raise OSError(f"the zygote (pid {self.pid}) did not answer")
            chunk = os.read(self._resp, 4096)
            if not chunk:
                raise OSError(f"the zygote (pid {self.pid}) is gone")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        answer = json.loads(line)
        if "error" in answer:
            raise OSError(answer["error"])
        return ForkedProcess(int(answer["pid"]))

    def close(self) -> None:
        """The zygote reads end-of-file and exits, its spare too; both reaped here (the spare
        is this process's child: adopted)."""
        import select

        with contextlib.suppress(OSError):
            os.close(self._req)
        spare = None
        with contextlib.suppress(OSError, ValueError):
            deadline = time.monotonic() + 2.0
            while b"\n" not in self._buf and (left := deadline - time.monotonic()) > 0:
                if not select.select([self._resp], [], [], left)[0]:
                    break
                chunk = os.read(self._resp, 4096)
                if not chunk:
                    break
                self._buf += chunk
            line = self._buf.partition(b"\n")[0]
            spare = json.loads(line).get("spare") if line else None
        with contextlib.suppress(OSError):
            os.close(self._resp)
        with contextlib.suppress(ChildProcessError, OSError):
            os.waitpid(self.pid, 0)
        if spare is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                ForkedProcess(int(spare)).wait(timeout=2.0)


def _zygote(req_r: int, resp_w: int, run: Callable, launcher: int, warm: Callable[[], None] | None) -> None:
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(15, b"fincoop-zygote", 0, 0, 0)
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != launcher:
        return
    set_cmdline(["fincoop", "zygote"])
    lo, hi = sorted((req_r, resp_w))
    os.closerange(3, lo)  # the launcher's other descriptors: the forked robots' pipes above all
    os.closerange(lo + 1, hi)
    os.closerange(hi + 1, _max_fd())
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)  # the launcher ends it (its pipe closes, or PDEATHSIG)
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)  # a spare that died: EPIPE, not death
    if warm is not None:
        with contextlib.suppress(Exception):  # a cold start is slower, not wrong
            warm()
    gc.freeze()
    pipes = (req_r, resp_w)
    spare = _spare(run, launcher, pipes)
    buf = b""
    while True:
        chunk = os.read(req_r, 65536)
        if not chunk:  # the launcher is done: the spare reads end-of-file and exits
            if spare is not None:
                os.close(spare[1])
                with contextlib.suppress(OSError):
                    os.write(resp_w, (json.dumps({"spare": spare[0]}) + "\n").encode())
            return
        buf += chunk
        while b"\n" in buf:
            line, _, buf = buf.partition(b"\n")
            req = json.loads(line)
            answer = None
            for _ in range(2):  # the spare, or if it is gone a new one
                try:
                    pid, qw = spare if spare is not None else _fork_waiting(run, launcher, pipes)
                    spare = None
                    try:
                        os.write(qw, (json.dumps(req) + "\n").encode())
                    finally:
                        os.close(qw)
                    answer = {"pid": pid}
                    break
                except OSError as e:
                    spare = None
                    answer = {"error": f"cannot start {req['name']}: {e.strerror or e}"}
            os.write(resp_w, (json.dumps(answer) + "\n").encode())
            spare = _spare(run, launcher, pipes)  # the next one, off the restart's path


def _spare(run: Callable, launcher: int, pipes: tuple[int, int]) -> tuple[int, int] | None:
    with contextlib.suppress(OSError):
        return _fork_waiting(run, launcher, pipes)
    return None


def _fork_waiting(run: Callable, launcher: int, pipes: tuple[int, int]) -> tuple[int, int]:
    """A process the launcher adopts (a double fork: the intermediate exits at once), waiting
    on a pipe for the request it is to run: (its pid, the pipe's write end). The zygote keeps
    one such spare ready, so a restart costs one wake-up, not two forks and their scheduling."""
    r, w = os.pipe()  # the intermediate reports the pid on it
    qr, qw = os.pipe()  # the request
    middle = os.fork()
    if middle == 0:
        try:
            os.close(r)
            os.close(qw)
            pid = os.fork()
            if pid == 0:
                os.close(w)
                _adopted(qr, run, launcher, pipes)
            os.write(w, f"{pid}\n".encode())
        finally:
            os._exit(0)
    os.close(w)
    os.close(qr)
    line = _read_line(r)
    os.close(r)
    os.waitpid(middle, 0)  # once it is reaped, its child is the launcher's
    if not line:
        os.close(qw)
        raise OSError("the intermediate process died")
    return int(line), qw


def _adopted(qr: int, run: Callable, launcher: int, pipes: tuple[int, int]) -> None:
    code = 1
    name = "robot"
    try:
        for fd in pipes:
            os.close(fd)
        set_cmdline(["fincoop", "spare"])  # until it is told which role to be
        deadline = time.monotonic() + REPARENT_WAIT_S
        while os.getppid() != launcher:  # the intermediate process has not exited yet
            if time.monotonic() > deadline:
                raise RuntimeError("not adopted by the launcher")
            time.sleep(0.001)
        line = _read_line(qr)
        os.close(qr)
        if not line:  # no request came: the zygote is done
            code = 0
            return
        req = json.loads(line)
        name = req["name"]
        log_fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        _become_role(log_fd, -1, req["env"], name, bool(req.get("stdout")))
        set_cmdline(["fincoop", *req["args"]])
        code = run(req["args"])
    except BaseException as e:  # noqa: BLE001 -- report it like a dying process would, then exit
        _report_death(name, e)
    finally:
        _exit_flushed(code)


class SpawnError(RuntimeError):
    """A child process could not be forked; the message is one line for the user."""
