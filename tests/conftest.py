"""Fixtures shared by several test modules (plain helpers: helpers.py)."""

from __future__ import annotations

import pytest
from helpers import LoopbackServer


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
