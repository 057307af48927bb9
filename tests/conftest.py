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

import os

import pytest
from helpers import EXAMPLES_SCALE, HYPOTHESIS_PROFILE, LoopbackServer
from hypothesis import settings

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
