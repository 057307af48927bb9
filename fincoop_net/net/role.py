"""What every role process shares: its end (``RoleResult``), its scenario and Zenoh config,
``role_entry``'s one-line errors, its session, queue and signals (``role_session``), and
``drain``, the loops' queue reader (docs/runtime.md). The loop of a role that follows the
clock is ``Follower`` (net/follower.py).

It imports nothing heavy (the session opens lazily), so ``import fincoop_net.net`` stays cheap.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

MODES = ("lockstep", "realtime")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # zenoh's default port, as its own tools use


@dataclass(frozen=True)
class RoleResult:
    """How a role (or a whole run) ended: process exit code and a one-line reason."""

    code: int
    reason: str


# Scenarios resolved before this process forked its robots: (path, the file's text) -> the
# resolved scenario. Each forked robot would otherwise resolve the same file again (~0.1 s
# of CPU each, cold: 100 robots spent seconds of the two cores' start-up on it).
_PRELOADED: dict[tuple[str, str], object] = {}


def preload_role_scenario(path: str) -> None:
    """Resolve ``path`` here, as ``load_role_scenario`` would with no overrides, for the
    processes forked from this one (net/spawner.py)."""
    from pathlib import Path

    from fincoop_net.scenario import resolve

    _PRELOADED.clear()  # only the run about to fork its robots (a process may launch many)
    with contextlib.suppress(Exception):  # each robot then resolves it and reports what is wrong
        _PRELOADED[(path, Path(path).read_text())] = resolve(path)


def load_role_scenario(opts):
    """A role's scenario (``opts``: its RoleOptions). Started by ``fincoop run`` it is the
    run directory's scenario.toml, resolved once by the launcher, with no overrides left;
    started by hand, the same ``scenario.resolve`` as every command (raises ScenarioError).
    A forked robot takes the launcher's resolution of the file if the file still reads the
    same (the same text resolves to the same scenario)."""
    from fincoop_net.scenario import resolve

    if _PRELOADED and opts.robots is None and opts.duration is None and not opts.settings:
        from pathlib import Path

        try:
            text = Path(opts.scenario).read_text()
        except (OSError, TypeError, ValueError):
            text = None
        scn = _PRELOADED.get((opts.scenario, text))
        if scn is not None:
            return scn
    return resolve(opts.scenario, robots=opts.robots, duration=opts.duration, settings=opts.settings)


def role_config(connect: Sequence[str], listen: Sequence[str], config: str | None):
    """Zenoh config of a standalone role: a client of ``connect`` (default the local
    router on 7447); given ``--listen`` it becomes a router others can join."""
    from fincoop_net.net.session import make_config

    mode = "router" if listen and not config else "client"
    if not connect and not listen and not config:
        connect = [DEFAULT_ENDPOINT]
    return make_config(mode, connect=connect, listen=listen, config_file=config)


def role_entry(name: str, body: Callable[[], RoleResult]) -> RoleResult:
    """Run one role's ``body``: tie it to the launcher's life, log to stderr, and map
    bad input to exit 2 and network trouble to exit 1, each with a one-line reason."""
    from fincoop_net.net.session import SessionError, die_with_parent

    die_with_parent()
    logging.basicConfig(
        stream=sys.stderr, level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        return body()
    except SessionError as e:
        return RoleResult(1, f"{name}: {e}")
    except ValueError as e:  # ScenarioError is a ValueError: bad scenario, id, mode, swarm
        return RoleResult(2, f"{name}: {e}")


def role_main(name: str, opts, run: Callable[[object, object], RoleResult]) -> RoleResult:
    """A role's entry from its options: the scenario (``load_role_scenario``), the Zenoh config
    (``role_config``), then ``run(scenario, config)``, with ``role_entry``'s one-line errors."""

    def body() -> RoleResult:
        return run(load_role_scenario(opts), role_config(opts.connect, opts.listen, opts.config))

    return role_entry(name, body)


# A role's loop checks its signals and deadlines between drains: a queue that fills as fast
# as it is emptied (an overloaded machine, a flood) must not hold it longer than this.
DRAIN_BUDGET_S = 0.1


def drain(q, handle: Callable[[object], None], timeout: float, budget_s: float = DRAIN_BUDGET_S) -> None:
    """Wait up to ``timeout`` s for the first queued item, then handle it and the items
    queued behind it, for at most ``budget_s`` s (the roles' loops: zenoh callbacks only
    enqueue; what is left is taken on the next call)."""
    try:
        item = q.get(timeout=max(0.0, timeout))
    except queue.Empty:
        return
    until = time.monotonic() + budget_s
    n = 0
    while True:
        handle(item)
        n += 1
        if n % 64 == 0 and time.monotonic() > until:  # a clock read every 64 items: cheap
            return
        try:
            item = q.get_nowait()
        except queue.Empty:
            return


WAKE = "wake"  # what a signal puts on a role's queue: its loop wakes and sees ``sig.signum``
CLOCK, ALIVE = "clock", "alive"  # the queue items of the clock's key and its token (``_hear_clock``)


@contextlib.contextmanager
def role_session(conf, connect_timeout_s: float) -> Iterator[tuple[object, queue.SimpleQueue, object]]:
    """A role's Zenoh session, the queue its callbacks fill and its loop drains, and the
    SIGTERM/SIGINT handling that wakes that loop (``sig.signum``): ``(session, q, sig)``."""
    from fincoop_net.net.session import StopSignals, open_session

    q: queue.SimpleQueue = queue.SimpleQueue()
    with open_session(conf, connect_timeout_s) as session, StopSignals(q, (WAKE,)) as sig:
        yield session, q, sig
