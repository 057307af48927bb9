"""Fixtures shared by several test modules (plain helpers: helpers.py), the Hypothesis profiles,
and the suite's time budget.

Budget (CI: a clean clone on 2 cores, README's test command, ``-n 4 --realtime-apart``, below):
- the whole suite in ~6 minutes: the timed lane (realtime, paced and netns tests, one at a
  time at normal priority) takes ~290 s of it and sets the floor; every other test runs beside
  it at idle priority, in the CPU the timed runs leave. Every swarm start costs seconds of wall
  time, a realtime run its ``--duration`` on top: a new timed test lengthens the run by its
  whole wall time. An exec'd role costs ~1 CPU s to start (``fincoop run`` forks its roles
  from a warm launcher, ``--fault`` runs too; a role started by hand, or with
  FINCOOP_PREFORK=0, is exec'd): share a run.
- the quick inner loop, ``-m "not net and not netns"`` on both cores (``-n 2``): under 90 s,
  aimed at 70 s -- about 140 CPU seconds in all. A test here should cost well under a second;
  one that needs more than ~2 s CPU says why in its docstring.
- a test with a wall-clock bound (missed ticks, latency, a realtime run's tracking, a deadline
  of seconds) is ``@pytest.mark.realtime``; one that runs a realtime swarm to its end without
  such a bound is ``@pytest.mark.paced`` (a starved clock ends its run as overrun). Under
  ``--realtime-apart`` both run in one lane, one at a time: each costs its full wall time.

Keeping a new test cheap:
- Property tests: ``@settings(max_examples=examples(n))`` (helpers.examples), n sized so the
  test costs about a second; the cases that must always run get ``@example(...)``.
  HYPOTHESIS_PROFILE=deep runs every property test on ten times its examples; under CI both
  profiles take Hypothesis's own "ci" settings (derandomized: the same examples every run).
- Simulations: share a run between the tests that check it -- a module-scoped fixture or a
  ``functools.cache`` keyed once (test_bodies_sim's ``run``); several assertions on one run
  rather than one run per assertion. Run as long as the behaviour checked needs (a swarm that
  settles in 10 s needs no 60 s run), unless the check is over the whole run.
- A subprocess of ``python -m fincoop_net`` costs ~1 CPU second before it does anything (the
  interpreter, numpy, scipy, the scenario): one per distinct path, not one per variant.
- Realtime and multi-process tests: wait for an observable condition (a counter, a file, a
  message) with a deadline, never a fixed sleep; a timing flake is fixed at its cause, never
  retried. A test that starts Zenoh sessions or swarms is ``@pytest.mark.net``; one that does
  not belongs in the quick tier (a module's ``pytestmark = pytest.mark.net`` marks all of it).
- Measure before landing: ``python -m pytest -q -n 2 -m "not net and not netns" --durations=15``.
"""

from __future__ import annotations

import contextlib
import os

import pytest
from helpers import EXAMPLES_SCALE, HYPOTHESIS_PROFILE, LoopbackServer
from hypothesis import settings

REALTIME_GROUP = "realtime"

if HYPOTHESIS_PROFILE not in EXAMPLES_SCALE:
    raise pytest.UsageError(f"HYPOTHESIS_PROFILE={HYPOTHESIS_PROFILE!r}: not one of {sorted(EXAMPLES_SCALE)}")
# Under CI (the CI variable set) both keep Hypothesis's own "ci" settings: the same examples on
# every run (derandomized), no example database.
_parent = settings.get_profile("ci") if os.environ.get("CI") else settings.get_profile("default")
settings.register_profile("quick", _parent, deadline=None)
settings.register_profile("deep", _parent, deadline=None, max_examples=10 * _parent.max_examples)
settings.load_profile(HYPOTHESIS_PROFILE)


@pytest.fixture
def echo():
    """A loopback TCP server that sends back what it reads."""
    s = LoopbackServer(echo=True)
    yield s
    s.close()


@pytest.fixture
def sink():
    """A loopback TCP server that records (arrival time, bytes) of every read."""
    s = LoopbackServer(echo=False)
    yield s
    s.close()


# ---------------------------------------------------------------- --realtime-apart
# The whole suite in one call on both cores, in two lanes by priority. The tests with a
# wall-clock bound (marker ``realtime``), those that run a realtime swarm to its end with no
# bound of their own (marker ``paced``: a clock starved for seconds still ends the run as
# overrun) and the netns ones run one at a time on one worker at normal priority; every other
# test on the other workers at idle priority (SCHED_IDLE: the kernel runs them only when no
# other task wants the core, and a waking role of a timed run preempts them at once). A
# niced neighbour is not preempted at every wake-up (only an idle-priority one is), so the
# paced tests share the realtime lane rather than run beside it at a lower nice level.

TIMED_GROUP = REALTIME_GROUP  # the one lane: realtime, paced and netns tests, one at a time
_TIMED_MARKERS = ("realtime", "paced", "netns")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--realtime-apart",
        action="store_true",
        help="with -n 4: the realtime, paced and netns tests one at a time at normal priority, every "
        "other test at idle priority (Linux SCHED_IDLE)",
    )


def _apart(config: pytest.Config) -> bool:
    return bool(config.getoption("realtime_apart", False))


def _group(item: pytest.Item) -> str | None:
    """The xdist group of ``item`` under --realtime-apart: the timed tests one group (netns
    ones too: namespaces are made and torn down by the kernel's own threads, at normal
    priority, never beside a realtime test); a net module's other tests one group per module
    (its module fixtures set up once); a quick test none (spread one by one)."""
    if any(item.get_closest_marker(m) for m in _TIMED_MARKERS):
        return TIMED_GROUP
    if item.get_closest_marker("net"):
        return item.nodeid.split("::", 1)[0]
    return None


def _order(item: pytest.Item) -> int:
    """The timed lane first (one worker takes it and starts it at once), then the net
    modules (the longest units), then the quick tests that fill the tail."""
    g = _group(item)
    return 0 if g == TIMED_GROUP else 1 if g is not None else 2


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not _apart(config):
        return
    items.sort(key=_order)
    for it in items:
        if (g := _group(it)) is not None:
            it.add_marker(pytest.mark.xdist_group(g))
    # a worker sends these groups only under --dist loadgroup (xdist reads this option of the
    # worker's own command line, where addopts says worksteal)
    config.option.loadgroup = True


@pytest.hookimpl(tryfirst=True)  # before xdist's own (--dist from addopts)
def pytest_xdist_make_scheduler(config: pytest.Config, log):
    if not _apart(config):
        return None
    from xdist.scheduler import LoadGroupScheduling

    config.option.loadscopereorder = False  # keep the order above: the timed lane first
    return LoadGroupScheduling(config, log)


_lowered: list[bool] = []  # this worker went to idle priority (it never comes back)


def _to_idle() -> None:
    """Every thread of this process (children inherit it) to SCHED_IDLE. Without privilege a
    process can only lower its priority, so a worker goes down once, when it first runs an
    untimed test, and the timed lane comes first."""
    for tid in map(int, os.listdir("/proc/self/task")):
        with contextlib.suppress(ProcessLookupError):  # a thread that just ended
            os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    if not _apart(item.config) or not hasattr(os, "SCHED_IDLE"):
        return
    timed = _group(item) == TIMED_GROUP
    if timed and _lowered:
        pytest.fail("--realtime-apart: a timed test on an idle-priority worker (the timed lane comes first)")
    if not timed and not _lowered:
        _to_idle()
        _lowered.append(True)
