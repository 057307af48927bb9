"""The Zenoh key expressions of a swarm (docs/runtime.md, docs/plant.md): build and parse."""

from __future__ import annotations

import re

from fincoop_net.net.wire import BadMessage

PREFIX = "fincoop"
_SWARM_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_swarm(swarm: str) -> str:
    """A swarm name must be one key chunk: letters, digits, ``_ . -`` (no ``/ * $ # ?``)."""
    if not isinstance(swarm, str) or not _SWARM_RE.match(swarm):
        raise ValueError(f"swarm name {swarm!r} must be 1-64 characters of letters, digits, '_', '.', '-'")
    return swarm


def clock_key(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/clock"


def state_key(swarm: str, robot: int) -> str:
    return f"{PREFIX}/{swarm}/robot/{robot}/state"


def states_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/robot/*/state"


def probe_key(swarm: str, leg: str) -> str:
    """``fincoop/<swarm>/probe/ping|pong``: the monitor's raw round-trip probe, echoed by the
    clock (8-byte payloads), measured beside the swarm's own traffic."""
    return f"{PREFIX}/{swarm}/probe/{leg}"


def alive_key(swarm: str, role: str, ident: int | str) -> str:
    return f"{PREFIX}/{swarm}/alive/{role}/{ident}"


def alive_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/alive/**"


def swarm_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/**"


def parse_state_key(key: str, swarm: str) -> int:
    """Robot id of ``fincoop/<swarm>/robot/<id>/state``; BadMessage for any other key."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != [PREFIX, swarm, "robot"] or parts[4] != "state":
        raise BadMessage(f"not a state key: {key[:80]!r}")
    ident = parts[3]
    if not ident.isdigit() or len(ident) > 7 or (len(ident) > 1 and ident[0] == "0"):
        raise BadMessage(f"bad robot id in key: {key[:80]!r}")
    return int(ident)


def parse_alive_key(key: str, swarm: str) -> tuple[str, str]:
    """(role, id) of ``fincoop/<swarm>/alive/<role>/<id>``; BadMessage otherwise."""
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != [PREFIX, swarm, "alive"]:
        raise BadMessage(f"not a liveliness key: {key[:80]!r}")
    return parts[3], parts[4]


def pose_key(swarm: str, robot: int) -> str:
    return f"{PREFIX}/{swarm}/robot/{robot}/pose"


def cmd_key(swarm: str, robot: int) -> str:
    return f"{PREFIX}/{swarm}/robot/{robot}/cmd"


def cmds_pattern(swarm: str) -> str:
    return f"{PREFIX}/{swarm}/robot/*/cmd"


def frame_key(swarm: str) -> str:
    """``fincoop/<swarm>/world/frame``: the world role's poses of every robot at one tick and the
    commands it applied up to that tick, for recorders (one message per tick, not 2N)."""
    return f"{PREFIX}/{swarm}/world/frame"


def judge_key(swarm: str) -> str:
    """``fincoop/<swarm>/world/judge``: the world's judgement of the run so far (docs/plant.md)."""
    return f"{PREFIX}/{swarm}/world/judge"


def world_stats_key(swarm: str) -> str:
    """``fincoop/<swarm>/world/stats``: the world role's (or a bridge's) counters, sent at its end."""
    return f"{PREFIX}/{swarm}/world/stats"


def parse_robot_key(key: str, swarm: str, leaf: str) -> int:
    """The robot id of ``fincoop/<swarm>/robot/<id>/<leaf>`` (BadMessage otherwise)."""
    prefix = f"{PREFIX}/{swarm}/robot/"
    if not key.startswith(prefix) or not key.endswith("/" + leaf):
        raise BadMessage(f"not a {leaf} key: {key[:80]!r}")
    ident = key[len(prefix) : -len(leaf) - 1]
    if not ident.isdigit() or len(ident) > 7:
        raise BadMessage(f"bad robot id in key: {ident[:20]!r}")
    return int(ident)
