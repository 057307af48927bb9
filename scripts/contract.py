"""Checks a run directory's summary.json against the keys scripts rely on (docs/summary.md).

A module for the tests (tests/helpers.load_file) and scripts/runtime_sweep.py:

    assert_contract(run_dir)            # AssertionError listing every problem
    problems(run_dir)                   # [] when the run directory is fine

Per mode (``simulate`` | ``lockstep`` | ``realtime``), the required keys must be present with
the right JSON types; ``final_positions`` must hold one finite [x, y] per robot; the log the
summary names must exist in the run directory. Keys that only some runs carry (``contacts``,
``formation`` / ``formation_auto``) are checked when present.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

MODES = ("simulate", "lockstep", "realtime")

NUMBER = "number"
NUMBER_OR_NULL = "number or null"
_KINDS: dict[str, tuple[type, ...]] = {
    "string": (str,),
    "int": (int,),
    NUMBER: (int, float),
    "object": (dict,),
    "array": (list,),
}

# key -> JSON kind, for every mode
COMMON: dict[str, str] = {
    "scenario": "string",
    "mode": "string",
    "robots": "int",
    "duration_s": NUMBER,
    "ticks": "int",
    "settling_time_s": NUMBER_OR_NULL,
    "tracking_error": "object",
    "consensus_error": "object",
    "min_clearance": NUMBER,
    "min_separation": NUMBER,
    "collisions": "int",
    "final_positions": "array",
    "log": "string",
}
# object key -> its required members (values: numbers, or null before settling)
MEMBERS: dict[str, tuple[str, ...]] = {
    "tracking_error": ("final", "max_after_settling", "rms_after_settling"),
    "consensus_error": ("final", "max_after_settling"),
}
RUN: dict[str, str] = {"processes": "object", "messages": "object"}  # lockstep and realtime
RUN_MEMBERS: dict[str, tuple[str, ...]] = {"messages": ("published", "received", "rejected")}
REALTIME: dict[str, str] = {"latency_ms": "object", "missed_ticks": "int"}
REALTIME_MEMBERS: dict[str, tuple[str, ...]] = {"latency_ms": ("p50", "p99")}
CONTACT_KINDS = ("robot_obstacle", "robot_robot", "wall")


def _is(value: Any, kind: str) -> bool:
    """JSON type test; a boolean is never a number (Python's bool is an int)."""
    if kind == NUMBER_OR_NULL:
        return value is None or _is(value, NUMBER)
    if isinstance(value, bool):
        return False
    return isinstance(value, _KINDS[kind])


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _finite_pair(p: Any) -> bool:
    return isinstance(p, list) and len(p) == 2 and all(_is(v, NUMBER) and math.isfinite(v) for v in p)


def required_keys(mode: str) -> dict[str, str]:
    """Every key a summary of ``mode`` must have, with its JSON kind."""
    want = dict(COMMON)
    if mode in ("lockstep", "realtime"):
        want |= RUN
    if mode == "realtime":
        want |= REALTIME
    return want


def check_summary(s: Any, run_dir: Path | None = None) -> list[str]:
    """Problems of one summary (a parsed summary.json); ``run_dir`` to check its log exists."""
    if not isinstance(s, dict):
        return [f"summary is {type(s).__name__}, want a JSON object"]
    mode = s.get("mode")
    if mode not in MODES:
        return [f"mode is {mode!r}, want one of {', '.join(MODES)}"]
    out: list[str] = []
    want = required_keys(mode)
    for key, kind in want.items():
        if key not in s:
            out.append(f"missing key {key!r}")
        elif not _is(s[key], kind):
            out.append(f"{key!r} is {type(s[key]).__name__}, want {kind}")
    members = dict(MEMBERS)
    if mode != "simulate":
        members |= RUN_MEMBERS
    if mode == "realtime":
        members |= REALTIME_MEMBERS
    for key, subs in members.items():
        obj = s.get(key)
        if not isinstance(obj, dict):
            continue
        for sub in subs:
            if sub not in obj:
                out.append(f"missing key {key}.{sub}")
            elif key == "messages" and not _is_int(obj[sub]):
                out.append(f"{key}.{sub} is {type(obj[sub]).__name__}, want int")
            elif key != "messages" and not _is(obj[sub], NUMBER_OR_NULL):
                out.append(f"{key}.{sub} is {type(obj[sub]).__name__}, want number or null")
    n = s.get("robots")
    fp = s.get("final_positions")
    if _is_int(n) and isinstance(fp, list) and (len(fp) != n or not all(_finite_pair(p) for p in fp)):
        out.append(f"final_positions is not {n} finite [x, y] pairs")
    if "contacts" in s:
        c = s["contacts"]
        if not isinstance(c, dict) or not all(_is_int(c.get(k)) for k in CONTACT_KINDS):
            out.append(f"contacts must hold integer {', '.join(CONTACT_KINDS)}")
    if "formation" in s:
        f = s["formation"]
        # Length checked against an integer robot count only (a bad count is its own problem).
        if not isinstance(f, list) or (_is_int(n) and len(f) != n) or not all(_finite_pair(p) for p in f):
            out.append("formation is not one finite [x, y] offset per robot")
        if not isinstance(s.get("formation_auto"), bool):
            out.append("formation_auto (true | false) missing beside formation")
    elif "formation_auto" in s:
        out.append("formation_auto without formation")
    if run_dir is not None and isinstance(s.get("log"), str) and not (Path(run_dir) / s["log"]).is_file():
        out.append(f"log {s['log']!r} does not exist in the run directory")
    return out


def problems(run_dir: str | Path) -> list[str]:
    """Problems of ``run_dir``/summary.json, each prefixed with the file; [] when fine."""
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        return [f"{run_dir}: no summary.json"]
    try:
        s = json.loads(path.read_text())
    except ValueError as e:
        return [f"{path}: not JSON ({e})"]
    return [f"{path}: {p}" for p in check_summary(s, Path(run_dir))]


def assert_contract(run_dir: str | Path) -> None:
    found = problems(run_dir)
    assert not found, "\n".join(found)
