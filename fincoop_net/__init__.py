"""fincoop-net: distributed cooperative target tracking by finite-time neurodynamics."""

__version__ = "0.1.0"
