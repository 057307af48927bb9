"""Fixtures shared by several test modules (plain helpers: helpers.py)."""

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
