"""The TOML scenario: load, validate, resolve, built-ins (the format: docs/scenarios.md).

``resolve`` is the one way a command turns what the user gave (a file or built-in, ``--set``,
``--robots``, ``--duration``) into a ``Scenario``. Loading is all or nothing: every problem is
reported at once, one line each, and no partial Scenario escapes. The modules, bottom up:
model (the data), spec (every key, and the JSON Schema), values (typed readers), checks
(feasibility geometry), parse (the build), resize (``--robots``/``--duration``) and io
(built-ins, files, ``--set``, ``resolve``, the TOML writer).
"""

from fincoop_net.scenario.checks import position_problems
from fincoop_net.scenario.io import (
    builtin_names,
    describe_builtins,
    load,
    resolve,
    to_toml,
    with_lead,
    with_settings,
)
from fincoop_net.scenario.model import (
    DEFAULT_DURATION,
    DEFAULT_RATE,
    DEFAULT_SCENARIO,
    FORMATION_PATH_SAMPLES,
    MAX_PATH_SAMPLES,
    MAX_TICKS,
    Obstacle,
    Scenario,
    ScenarioError,
    Vec,
    Workspace,
)
from fincoop_net.scenario.parse import from_dict
from fincoop_net.scenario.resize import with_overrides
from fincoop_net.scenario.spec import KEYS, SPEC, TABLES, Key, Table, schema, table_keys

__all__ = [
    "DEFAULT_DURATION",
    "DEFAULT_RATE",
    "DEFAULT_SCENARIO",
    "FORMATION_PATH_SAMPLES",
    "KEYS",
    "MAX_PATH_SAMPLES",
    "MAX_TICKS",
    "SPEC",
    "TABLES",
    "Key",
    "Obstacle",
    "Scenario",
    "ScenarioError",
    "Table",
    "Vec",
    "Workspace",
    "builtin_names",
    "describe_builtins",
    "from_dict",
    "load",
    "position_problems",
    "resolve",
    "schema",
    "table_keys",
    "to_toml",
    "with_lead",
    "with_overrides",
    "with_settings",
]
