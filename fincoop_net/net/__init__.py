"""The distributed runtime: robot, clock, monitor and world processes over Eclipse Zenoh
(docs/runtime.md). The package's face: what every role shares lives in ``net/role.py``."""

from fincoop_net.net.role import (
    DEFAULT_ENDPOINT,
    DRAIN_BUDGET_S,
    MODES,
    RoleResult,
    drain,
    load_role_scenario,
    preload_role_scenario,
    role_config,
    role_entry,
    role_main,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "DRAIN_BUDGET_S",
    "MODES",
    "RoleResult",
    "drain",
    "load_role_scenario",
    "preload_role_scenario",
    "role_config",
    "role_entry",
    "role_main",
]
