"""Fixtures shared by several test modules (plain helpers: helpers.py), the Hypothesis profiles,
and the suite's time budget.

Budget (CI: a clean clone on 2 cores, README's test command):
- the quick tier, ``-m "not net and not netns"`` on both cores (``-n 2``): under 90 s, aimed at
  70 s -- about 140 CPU seconds in all. A test here should cost well under a second; one that
  needs more than ~2 s CPU says why in its docstring.
- the net tier, ``-m "net or netns"``, one test at a time: the rest of ~6 minutes. Every swarm
  start costs seconds of wall time, a realtime run its ``--duration`` on top. The tier is
  CPU-bound (~500 CPU s on a quiet host): on both cores it ends only 1.7x sooner and its
  realtime timing checks fail, so it runs serially. An exec'd role costs ~1 CPU s to start
  (``--fault`` runs exec every role; other runs fork them from a warm launcher): share a run.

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
# The whole suite in one call on both cores: the tests with a wall-clock bound (marker
# ``realtime``) run one at a time on one worker at normal priority, every other test on the
# other workers at idle priority (SCHED_IDLE: the kernel runs them only when no normal task
# wants the core, and a waking realtime role preempts them at once). The realtime runs then see
# a nearly quiet machine while the CPU-bound rest fills what they leave.


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--realtime-apart",
        action="store_true",
        help="with -n: the realtime-marked tests one at a time on one worker at normal priority, "
        "every other test at idle priority on the others (Linux SCHED_IDLE)",
    )


def _apart(config: pytest.Config) -> bool:
    return bool(config.getoption("realtime_apart", False))


def _group(item: pytest.Item) -> str | None:
    """The xdist group of ``item`` under --realtime-apart: the realtime tests one group; a
    net module's other tests one group per module (its module fixtures set up once); a quick
    test none (spread one by one)."""
    if item.get_closest_marker("realtime"):
        return REALTIME_GROUP
    if item.get_closest_marker("net") or item.get_closest_marker("netns"):
        return item.nodeid.split("::", 1)[0]
    return None


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not _apart(config):
        return
    # Realtime first (the first unit, so the first worker takes it and starts it at once), then
    # the net modules (the longest units), then the quick tests that fill the tail.
    rank = {REALTIME_GROUP: 0}
    items.sort(key=lambda it: 2 if (g := _group(it)) is None else rank.get(g, 1))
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

    config.option.loadscopereorder = False  # keep the order above: realtime first
    return LoadGroupScheduling(config, log)


_worker_priority: list[str] = []  # "normal" or "idle", decided by the worker's first test


def _set_idle() -> None:
    """Every thread of this process to SCHED_IDLE (children inherit it). Irreversible without
    privilege, so a worker only does it before its first test that is not realtime."""
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(ProcessLookupError):  # a thread that just ended
            os.sched_setscheduler(int(tid), os.SCHED_IDLE, os.sched_param(0))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    if not _apart(item.config) or not hasattr(os, "SCHED_IDLE"):
        return
    realtime = item.get_closest_marker("realtime") is not None
    if not _worker_priority:
        _worker_priority.append("normal" if realtime else "idle")
        if not realtime:
            _set_idle()
    elif realtime and _worker_priority[0] == "idle":
        pytest.fail("--realtime-apart: a realtime test on an idle-priority worker (realtime must come first)")
