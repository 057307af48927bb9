"""The `fincoop` command line: parse, call one function, print. Nothing else lives here.

``app`` (cli/app.py) is the entry point (pyproject's ``fincoop``); the commands register on it
in the order ``fincoop --help`` lists them: cli/offline.py (simulate, scenarios, validate),
cli/swarm.py (run and the roles), cli/tools.py (view, replay, export, bench). Keep each
command thin: parse, call, print.
"""

from __future__ import annotations

from fincoop_net.cli import offline, swarm, tools  # noqa: F401 -- each registers its commands, in this order
from fincoop_net.cli.app import app, fail, fail_scenario, run_args, warn_scenario

__all__ = ["app", "fail", "fail_scenario", "run_args", "warn_scenario"]
