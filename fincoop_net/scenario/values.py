"""Error collection and the typed readers that check one value against its ``Key``."""

from __future__ import annotations

import copy
import difflib
import math
import re
from pathlib import Path
from typing import Any

from fincoop_net.core.trajectories import Trajectory
from fincoop_net.scenario.model import ScenarioError, Vec
from fincoop_net.scenario.spec import SPEC, Key, table_keys

# ---------------------------------------------------------------------------------------------
# Error collection and typed readers. Each reader returns None after recording an error, so
# later checks that depend on the value can skip quietly instead of piling up noise.


class _Errors:
    def __init__(self, label: str) -> None:
        self.label = label
        self.items: list[str] = []
        self.warnings: list[str] = []

    def add(self, key: str, what: str) -> None:
        self.items.append(f"{self.label}: {key}: {what}")

    def warn(self, key: str, what: str) -> None:
        """A scenario that runs safely but cannot be followed exactly: kept, and said."""
        self.warnings.append(f"{self.label}: {key}: {what}")

    def raise_if_any(self) -> None:
        if self.items:
            raise ScenarioError(self.items)


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list | tuple):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return f"a {type(v).__name__}"


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _num(v: Any, key: str, errs: _Errors) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        errs.add(key, f"expected a number, got {_kind(v)} {_show(v)}")
        return None
    try:
        f = float(v)
    except OverflowError:
        errs.add(key, f"number out of range: {_show(v)}")
        return None
    if not math.isfinite(f):
        errs.add(key, f"must be a finite number, got {f!r}")
        return None
    return f


def _positive(v: Any, key: str, errs: _Errors) -> float | None:
    f = _num(v, key, errs)
    if f is not None and not f > 0:
        errs.add(key, f"must be > 0, got {_fmt(f)}")
        return None
    return f


def _pair(v: Any, key: str, errs: _Errors) -> Vec | None:
    if not isinstance(v, list | tuple) or len(v) != 2:
        errs.add(key, f"expected an [x, y] pair of numbers, got {_kind(v)} {_show(v)}")
        return None
    sub = _Errors(errs.label)
    xy = [_num(c, key, sub) for c in v]
    if sub.items:
        errs.add(key, f"expected an [x, y] pair of finite numbers, got {_show(v)}")
        return None
    return (xy[0], xy[1])  # type: ignore[return-value]


def _pairs(v: Any, key: str, errs: _Errors, *, nonempty: bool) -> tuple[Vec, ...] | None:
    if not isinstance(v, list | tuple):
        errs.add(key, f"expected an array of [x, y] pairs, got {_kind(v)} {_show(v)}")
        return None
    if nonempty and not v:
        errs.add(key, "must not be empty")
        return None
    out = [_pair(p, f"{key}[{i}]", errs) for i, p in enumerate(v)]
    if any(p is None for p in out):
        return None
    return tuple(out)  # type: ignore[arg-type]


def _table(d: dict, key: str, errs: _Errors, *, required: bool) -> dict | None:
    if key not in d:
        if required:
            errs.add(key, f"missing table [{key}]")
        return None
    v = d[key]
    if not isinstance(v, dict):
        errs.add(key, f"expected a table [{key}], got {_kind(v)} {_show(v)}")
        return None
    return v


def _check_keys(table: dict, allowed: tuple[str, ...], prefix: str, errs: _Errors) -> None:
    """Typo protection: every key must be one we know."""
    for k in table:
        if k in allowed:
            continue
        name = str(k)
        full = f"{prefix}.{name}" if prefix else name
        hint = difflib.get_close_matches(name, allowed, n=1)
        more = f"; did you mean {hint[0]}?" if hint else ""
        errs.add(full, f"unknown key {full} (expected one of: {', '.join(allowed)}{more})")


def _plain(v: Any) -> Any:
    """Deep copy into plain dict/list/scalars, so ``raw`` serialises to JSON and msgpack."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return copy.copy(v)


def _label(source: str) -> str:
    """What error messages call the scenario: the file name, or the built-in's tag."""
    if source.startswith("builtin:") or source.startswith("<"):
        return source
    return Path(source).name


def _default_name(source: str) -> str:
    if source.startswith("builtin:"):
        return source[len("builtin:") :]
    if source.startswith("<"):
        return "scenario"
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "-", Path(source).stem).strip("-.")
    return stem[:64] or "scenario"


def _interval(k: Key) -> str:
    lo = "" if k.gt is None and k.ge is None else ("(" if k.gt is not None else "[")
    lo_v = k.gt if k.gt is not None else k.ge
    if k.lt is not None and lo:
        return f"in {lo}{_fmt(lo_v)}, {_fmt(k.lt)})"
    if k.lt is not None:
        return f"< {_fmt(k.lt)}"
    return f"> {_fmt(k.gt)}" if k.gt is not None else f">= {_fmt(k.ge)}"


def _in_bounds(k: Key, f: float, path: str, errs: _Errors) -> bool:
    ok = (k.gt is None or f > k.gt) and (k.ge is None or f >= k.ge) and (k.lt is None or f < k.lt)
    if not ok:
        errs.add(path, f"must be {_interval(k)}, got {_fmt(f)}")
    return ok


def _value(k: Key, v: Any, path: str, errs: _Errors) -> Any:
    """``v`` checked against ``k``'s type, choices and bounds; None after recording an error."""
    if k.type == "number":
        f = _num(v, path, errs)
        return f if f is not None and _in_bounds(k, f, path, errs) else None
    if k.type == "integer":
        if isinstance(v, bool) or not isinstance(v, int):
            errs.add(path, f"expected an integer, got {_kind(v)} {_show(v)}")
            return None
        return v if _in_bounds(k, v, path, errs) else None
    if k.type == "string":
        if not isinstance(v, str):
            errs.add(path, f"expected a string, got {_kind(v)} {_show(v)}")
            return None
        if k.choices and v not in k.choices:
            errs.add(path, f"must be one of {', '.join(k.choices)}, got {_show(v)}")
            return None
        if k.pattern and not re.match(k.pattern, v):
            errs.add(path, f"must be {k.constraint}, got {_show(v)}")
            return None
        return v
    if k.type == "pair":
        return _pair(v, path, errs)
    if k.type in ("pairs", "numbers", "edges"):
        what = {"pairs": "[x, y] pairs", "numbers": "numbers", "edges": "[i, j] robot pairs"}[k.type]
        if not isinstance(v, list | tuple):
            errs.add(path, f"expected an array of {what}, got {_kind(v)} {_show(v)}")
            return None
        if k.nonempty and not v:
            errs.add(path, "must not be empty")
            return None
        if k.type == "pairs":
            out = [_pair(p, f"{path}[{i}]", errs) for i, p in enumerate(v)]
        elif k.type == "numbers":
            out = [_num(x, f"{path}[{i}]", errs) for i, x in enumerate(v)]
        else:
            out = [_edge(e, f"{path}[{i}]", errs) for i, e in enumerate(v)]
        return None if any(x is None for x in out) else tuple(out)
    raise AssertionError(f"unknown key type {k.type!r}")  # pragma: no cover - a bug in SPEC


def _edge(e: Any, path: str, errs: _Errors) -> tuple[int, int] | None:
    if (
        not isinstance(e, list | tuple)
        or len(e) != 2
        or any(isinstance(x, bool) or not isinstance(x, int) for x in e)
    ):
        errs.add(path, f"expected an [i, j] pair of robot indices (integers), got {_show(e)}")
        return None
    return (e[0], e[1])


def _read_table(
    table: dict | None,
    name: str,
    errs: _Errors,
    *,
    prefix: str | None = None,
    only: tuple[str, ...] = (),
    check: bool = True,
) -> dict[str, Any]:
    """Every SPEC key of table ``name`` read from ``table``: {key: value}, the default when
    absent, None after an error (the error recorded) or when absent without a default.
    Unknown keys are errors unless ``check`` is off. ``only`` narrows the keys (a target
    kind's), ``prefix`` names the table in messages (``obstacles[2]``)."""
    prefix = name if prefix is None else prefix
    keys = [k for k in SPEC if k.table == name and (not only or k.name in only)]
    if table is None:
        return {k.name: (None if k.required else k.default) for k in keys}
    if check:
        allowed = tuple(k.name for k in keys) if only else table_keys(name)
        _check_keys(table, allowed, prefix, errs)
    out: dict[str, Any] = {}
    for k in keys:
        path = f"{prefix}.{k.name}" if prefix else k.name
        if k.name in table:
            out[k.name] = _value(k, table[k.name], path, errs)
        else:
            if k.required:
                errs.add(path, f"missing ({k.missing or k.doc})")
            out[k.name] = None if k.required else k.default
    return out


def _face_target(target: Trajectory | None, initial: tuple[Vec, ...]) -> tuple[float, ...] | None:
    """Each robot's heading towards U(0); 0.0 for a robot already there."""
    if target is None:
        return None
    try:
        (ux, uy), _ = target.at(0.0)
    except (ValueError, OverflowError, ArithmeticError):
        return None
    return tuple(0.0 if (ux, uy) == (x, y) else math.atan2(uy - y, ux - x) for x, y in initial)
