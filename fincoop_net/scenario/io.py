"""Scenarios in and out: built-ins, files, ``--set``, ``resolve`` (the one entry point) and
the TOML writer."""

from __future__ import annotations

import json
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from fincoop_net.scenario.model import DEFAULT_SCENARIO, Scenario, ScenarioError
from fincoop_net.scenario.parse import _build
from fincoop_net.scenario.resize import with_overrides
from fincoop_net.scenario.values import _label, _plain


def _builtin_dir() -> Any:
    return resources.files("fincoop_net").joinpath("scenarios")


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in fincoop_net/scenarios/*.toml, sorted."""
    return sorted(p.name[: -len(".toml")] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def describe_builtins() -> list[tuple[str, str]]:
    """(name, one-line description) of every built-in, each fully validated."""
    out = []
    for n in builtin_names():
        lines = load(n).description.splitlines()
        out.append((n, lines[0] if lines else ""))
    return out


# The first line ``to_toml`` writes when it is given the scenario's origin: a run directory's
# scenario.toml then reports problems under the name of the file the user gave.
ORIGIN = "# fincoop-net: resolved from "


def _parse_text(text: str, source: str) -> Scenario:
    first = text.split("\n", 1)[0]
    label = first[len(ORIGIN) :].strip() or None if first.startswith(ORIGIN) else None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"at line (\d+)", str(e))
        where = f"line {m.group(1)}" if m else "(syntax)"
        raise ScenarioError(f"{_label(source)}: {where}: invalid TOML: {e}") from None
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise ScenarioError(
            f"{_label(source)}: (top level): invalid TOML: nested deeper than the TOML parser can read "
            "(no scenario key nests deeper than 4)"
        ) from None
    return _build(d, source, label)


def load(name_or_path: str | Path | None = None) -> Scenario:
    """A built-in by name (``paper-ring5``, or ``builtin:paper-ring5``) or a ``.toml`` file path.

    None means the default, ``paper-ring5``. A bare name that is a built-in wins over a file
    of that name in the working directory; write ``./name`` to force the file.
    """
    if name_or_path is None:
        name_or_path = DEFAULT_SCENARIO
    if isinstance(name_or_path, str):
        tag = name_or_path.removeprefix("builtin:")
        if tag in builtin_names() and (name_or_path.startswith("builtin:") or "/" not in tag):
            text = _builtin_dir().joinpath(f"{tag}.toml").read_text(encoding="utf-8")
            return _parse_text(text, f"builtin:{tag}")
        if name_or_path.startswith("builtin:"):
            raise ScenarioError(
                f"{name_or_path}: no such built-in scenario (built-ins: {', '.join(builtin_names())})"
            )
    path = Path(name_or_path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(
            f"{path}: no such file, and not a built-in scenario (built-ins: {', '.join(builtin_names())})"
        ) from None
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path.name}: byte {e.start}: not UTF-8 text (TOML files are UTF-8)") from None
    return _parse_text(text, str(path))


def with_settings(s: Scenario, settings: list[str] | tuple[str, ...]) -> Scenario:
    """The scenario with ``KEY=VALUE`` settings applied (``--set algorithm.consensus=sign``),
    re-validated. KEY is a dotted path into the TOML tables; VALUE is read as a TOML value
    (``2.5``, ``"sign"``, ``[1, 2]``), or taken as a bare string when it is not one."""
    if not settings:
        return s
    label = s.label
    raw = _plain(s.raw)
    for item in settings:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key or any(not part for part in key.split(".")):
            raise ScenarioError(f"{label}: --set {item}: expected KEY=VALUE, e.g. algorithm.xi1=2.5")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except RecursionError:
            raise ScenarioError(f"{label}: --set {key}: the value nests deeper than TOML can read") from None
        except tomllib.TOMLDecodeError:
            value = text.strip()
        *tables, leaf = key.split(".")
        node = raw
        for t in tables:
            child = node.setdefault(t, {})
            if not isinstance(child, dict):
                raise ScenarioError(f"{label}: --set {item}: {t} is not a table")
            node = child
        node[leaf] = value
    return _build(raw, s.source, s.label)


def with_lead(s: Scenario, ticks: int) -> Scenario:
    """The scenario with ``world.command_lead_ticks`` = ``ticks``, re-validated: the typed
    override for the lead ``fincoop run`` chooses for delayed links (docs/plant.md)."""
    raw = _plain(s.raw)
    raw.setdefault("world", {})["command_lead_ticks"] = int(ticks)
    return _build(raw, s.source, s.label)


# ---------------------------------------------------------------------------------------------
# One resolved scenario per run, and the TOML that carries it to every process


def resolve(
    scenario: str | Path | None,
    *,
    robots: int | None = None,
    duration: float | None = None,
    settings: list[str] | tuple[str, ...] = (),
) -> Scenario:
    """The one way a command turns what the user gave into a Scenario: the file or built-in,
    then ``--set`` settings, then ``--robots``/``--duration`` (raises ScenarioError)."""
    scn = with_settings(load(scenario), list(settings))
    if robots is not None or duration is not None:
        scn = with_overrides(scn, robots=robots, duration=duration)
    return scn


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest repr: reads back to the same double (nan, inf are TOML too)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(raw: dict, origin: str | None = None) -> str:
    """A scenario dict (``Scenario.raw``) as TOML: top-level keys, tables, [[obstacles]].
    ``load`` of the text gives back the same scenario, bit for bit; with ``origin`` (the
    scenario's ``label``) its messages keep naming the file the user gave."""
    out = [f"{ORIGIN}{origin}"] if origin else []
    out += [f"{k} = {_toml_value(v)}" for k, v in raw.items() if not isinstance(v, dict) and k != "obstacles"]
    for k, v in raw.items():
        if isinstance(v, dict):
            out.append(f"\n[{k}]")
            out.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
    for o in raw.get("obstacles", []):
        out.append("\n[[obstacles]]")
        out.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in o.items())
    return "\n".join(out) + "\n"
