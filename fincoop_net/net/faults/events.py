"""The fault records on the wire (``fault_key``, ``encode_fault_event``, ``decode_fault_event``:
JSON objects numbered by ``seq``) and in ``faults.jsonl`` (``read_fault_file``).
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

# The launcher publishes each fault record on ``fincoop/<swarm>/fault`` (JSON, one object)
# for the monitor to write into the run log, and appends it to ``<run>/faults.jsonl`` as the
# durable copy that a restarted monitor reads back. ``seq`` numbers them from 0.
FAULTS_FILE = "faults.jsonl"
MAX_EVENT_BYTES = 4096
_EVENT_STR = ("fault", "action", "target")
_EVENT_NUM = ("t", "at", "wall", "delay_s", "jitter_s", "bandwidth_Bps")


def fault_key(swarm: str) -> str:
    return f"fincoop/{swarm}/fault"


def encode_fault_event(ev: dict) -> bytes:
    """One fault record as compact JSON (ValueError if it is not JSON-able or too long)."""
    out = json.dumps(ev, sort_keys=True, allow_nan=False, separators=(",", ":")).encode()
    if len(out) > MAX_EVENT_BYTES:
        raise ValueError(f"fault record of {len(out)} bytes exceeds {MAX_EVENT_BYTES}")
    return out


def decode_fault_event(payload: bytes) -> dict:
    """A fault record from the wire or from faults.jsonl; ValueError (one line) for anything
    else: not UTF-8 JSON, not an object, no int ``seq``, a wrong-typed known field."""
    if len(payload) > MAX_EVENT_BYTES:
        raise ValueError(f"fault record of {len(payload)} bytes exceeds {MAX_EVENT_BYTES}")
    try:
        ev = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ValueError("fault record is not UTF-8 JSON") from None
    if not isinstance(ev, dict):
        raise ValueError("fault record is not a JSON object")
    seq = ev.get("seq")
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        raise ValueError("fault record has no sequence number")
    for k in _EVENT_STR:
        if not isinstance(ev.get(k), str):
            raise ValueError(f"fault record field {k!r} is not text")
    for k in _EVENT_NUM:
        v = ev.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)):
            raise ValueError(f"fault record field {k!r} is not a finite number")
    return ev


def read_fault_file(path) -> list[dict]:
    """Every intact record of a faults.jsonl (a torn or junk line is skipped)."""
    out = []
    try:
        lines = Path(path).read_bytes().splitlines()
    except OSError:
        return out
    for line in lines:
        with contextlib.suppress(ValueError):
            out.append(decode_fault_event(line))
    return out


class PlannedFaults:
    """The fault records a run's plan can produce (``FaultPlan.describe``), each once: the
    launcher publishes exactly these. Anyone who may publish on the fault key could write
    a record into the run log; where the network does not keep them out (the shipped ACL
    gives the key to the injector alone, docs/deploy.md), the monitor takes a record only
    if ``take`` finds it in the plan, and counts any other as rejected."""

    def __init__(self, plan=None) -> None:
        self.left: dict[tuple, int] = {}
        for ev in plan.describe() if plan is not None else ():
            key = self._key(ev)
            self.left[key] = self.left.get(key, 0) + 1

    @staticmethod
    def _key(ev: dict) -> tuple:
        return (float(ev["t"]), ev["fault"], ev["action"], ev["target"])

    def take(self, ev: dict) -> None:
        """Consume the planned entry ``ev`` is (ValueError, one line, if there is none left)."""
        t = ev.get("t")
        if isinstance(t, bool) or not isinstance(t, int | float):
            raise ValueError("fault record without its planned time")
        key = self._key(ev)
        if not self.left.get(key):
            what = f"{ev['action']} {ev['target']} ({ev['fault']}) at {float(t):g} s"
            raise ValueError(f"fault record not in the run's plan: {what[:120]}")
        self.left[key] -= 1
