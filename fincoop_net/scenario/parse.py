"""The scenario built from its TOML dict: every section read, then the cross-key checks."""

from __future__ import annotations

import math
from dataclasses import fields
from types import SimpleNamespace
from typing import Any

import numpy as np

from fincoop_net.core import graphs
from fincoop_net.core.params import LawParams, validate_params
from fincoop_net.core.trajectories import KIND_KEYS, KINDS, Static, Trajectory, sample_path
from fincoop_net.scenario.checks import (
    _check_formation,
    _check_obstacles,
    _check_sensing_range,
    _check_starts,
    _check_target_path,
    _check_target_speed,
)
from fincoop_net.scenario.model import (
    FORMATION_PATH_SAMPLES,
    MAX_NESTING,
    MAX_TICKS,
    Obstacle,
    Scenario,
    Workspace,
)
from fincoop_net.scenario.values import (
    _default_name,
    _Errors,
    _face_target,
    _fmt,
    _kind,
    _label,
    _plain,
    _read_table,
    _show,
    _table,
)


def _parse_params(alg: dict | None, max_speed: float | None, errs: _Errors) -> LawParams | None:
    """[algorithm] onto LawParams fields, plus robots.max_speed; validate_params on the result."""
    n_before = len(errs.items)
    kw: dict[str, Any] = {}
    if alg is not None:
        alg = dict(alg)
        if "max_speed" in alg:
            errs.add("algorithm.max_speed", "belongs in [robots] (robots.max_speed), not [algorithm]")
            del alg["max_speed"]
        if alg.get("controller") == "centralised":
            errs.add(
                "algorithm.controller",
                "'centralised' is a whole-swarm reference solver for `fincoop bench`, "
                "not a law robots can run",
            )
            del alg["controller"]
        values = _read_table(alg, "algorithm", errs)
        kw = {k: v for k, v in values.items() if k in alg and v is not None}
    if max_speed is not None:
        kw["max_speed"] = max_speed
    # validate_params only reads attributes: check a stand-in holding the well-typed values
    # (defaults for the rest), so its "field: msg" lines map onto our keys one by one (its
    # cross-field rules, and any rule SPEC would have missed).
    trial = SimpleNamespace(**{f.name: f.default for f in fields(LawParams)} | kw)
    for p in validate_params(trial):  # type: ignore[arg-type]
        fname, _, msg = p.partition(": ")
        key = "robots.max_speed" if fname == "max_speed" else f"algorithm.{fname}"
        errs.add(key, msg or p)
    if len(errs.items) > n_before:
        return None
    try:
        return LawParams(**kw)
    except (ValueError, TypeError) as e:  # a rule validate_params did not report
        errs.add("algorithm", str(e))
        return None


def _parse_target(tgt: dict | None, errs: _Errors) -> Trajectory | None:
    if tgt is None:
        return None
    kind = _read_table(tgt, "target", errs, only=("kind",), check=False) if "kind" in tgt else None
    if kind is None:
        errs.add("target.kind", f"missing (one of: {', '.join(KINDS)})")
        return None
    kind = kind["kind"]
    if kind is None:
        return None
    required, optional = KIND_KEYS[kind]
    n_before = len(errs.items)
    kw = _read_table(tgt, "target", errs, only=("kind", *required, *optional))
    del kw["kind"]
    for k in required:
        if k not in tgt:
            errs.add(f"target.{k}", f"missing (a {kind} target needs: {', '.join(required)})")
    if kind == "waypoints" and kw.get("points") is not None and kw.get("times") is not None:
        pts, ts = kw["points"], kw["times"]
        if len(pts) != len(ts):
            errs.add("target.times", f"has {len(ts)} entries for {len(pts)} points (need one time per point)")
        for i in range(1, len(ts)):
            if not ts[i] > ts[i - 1]:
                errs.add(
                    f"target.times[{i}]",
                    f"times must increase strictly, got {_fmt(ts[i - 1])} then {_fmt(ts[i])}",
                )
                break
    if len(errs.items) > n_before:
        return None
    for k, default in optional.items():
        if kw.get(k) is None:
            kw[k] = default
    return KINDS[kind](**kw)


def _parse_workspace(ws: dict | None, errs: _Errors) -> Workspace | None:
    if ws is None:
        return None
    v = _read_table(ws, "workspace", errs)
    lo, hi = v["min"], v["max"]
    if lo is None or hi is None:
        return None
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        errs.add("workspace", f"min must be < max in both coordinates, got min {list(lo)} max {list(hi)}")
        return None
    return Workspace(lo, hi)


def _parse_obstacles(d: dict, errs: _Errors) -> tuple[Obstacle | None, ...] | None:
    """The obstacles, None for each one that is malformed (its error recorded); None when
    ``obstacles`` is no array."""
    if "obstacles" not in d:
        return ()
    obs = d["obstacles"]
    if not isinstance(obs, list | tuple):
        errs.add("obstacles", f"expected an array of tables [[obstacles]], got {_kind(obs)} {_show(obs)}")
        return None
    out: list[Obstacle | None] = []
    for k, o in enumerate(obs):
        key = f"obstacles[{k}]"
        if not isinstance(o, dict):
            errs.add(key, f"expected a table with center and radius, got {_kind(o)} {_show(o)}")
            out.append(None)
            continue
        v = _read_table(o, "obstacles", errs, prefix=key)
        c, r = v["center"], v["radius"]
        out.append(Obstacle(c, r) if c is not None and r is not None else None)
    return tuple(out)


def _parse_graph(
    robots: dict, v: dict[str, Any], n: int | None, errs: _Errors
) -> tuple[tuple[int, ...], ...] | None:
    if "graph" in robots and "edges" in robots:
        errs.add(
            "robots.graph", 'give either graph = "ring|path|complete" or edges = [[i, j], ...], not both'
        )
        return None
    if "edges" in robots:
        key = "robots.edges"
        if v["edges"] is None or n is None:
            return None
        try:
            g = graphs.from_edges(n, [list(e) for e in v["edges"]])
        except ValueError as e:
            errs.add(key, str(e))
            return None
    else:
        key = "robots.graph"
        if v["graph"] is None or n is None:
            return None
        g = graphs.NAMED[v["graph"]](n)
    lost = graphs.unreachable(g)
    if lost:
        errs.add(key, f"the graph is not connected: robot(s) {lost[:10]} cannot be reached from robot 0")
        return None
    return g


def _depth(d: Any) -> int:
    """How deep tables and arrays nest in ``d`` (a scalar: 0), without recursion."""
    deepest, stack = 0, [(d, 1)]
    while stack:
        v, level = stack.pop()
        items = v.values() if isinstance(v, dict) else v if isinstance(v, list | tuple) else None
        if items is None:
            continue
        deepest = max(deepest, level)
        if level <= MAX_NESTING:  # past the limit the answer is "too deep" already
            stack.extend((x, level + 1) for x in items)
    return deepest


def _build(d: Any, source: str, label: str | None = None) -> Scenario:
    label = label or _label(source)
    errs = _Errors(label)
    if not isinstance(d, dict):
        errs.add("(top level)", f"expected a table, got {_kind(d)}")
        errs.raise_if_any()
    depth = _depth(d)
    if depth > MAX_NESTING:
        errs.add("(top level)", f"nested more than {MAX_NESTING} levels deep; no key nests deeper than 4")
        errs.raise_if_any()
    raw = _plain(d)
    if "name" not in raw:
        raw = {"name": _default_name(source), **raw}  # raw must rebuild the same scenario
    top = _read_table(raw, "", errs)
    name, description, duration, rate = (top[k] for k in ("name", "description", "duration", "rate"))
    ticks = None
    if duration is not None and rate is not None:
        prod = duration * rate
        if not prod >= 0.5:
            errs.add("duration", f"duration * rate = {_fmt(prod)} gives no clock tick")
        elif not prod <= MAX_TICKS:
            errs.add("duration", f"duration * rate = {_fmt(prod)} ticks, more than the limit {MAX_TICKS:.0e}")
        else:
            ticks = round(prod)

    robots = _table(raw, "robots", errs, required=True)
    rv = _read_table(robots, "robots", errs) if robots is not None else _read_table(None, "robots", errs)
    radius, initial = rv["radius"], rv["initial"]
    graph = formation = None
    n = None if initial is None else len(initial)
    if robots is not None:
        graph = _parse_graph(robots, rv, n, errs)
        formation = rv["formation"]
        if formation is not None and n is not None and len(formation) != n:
            errs.add("robots.formation", f"has {len(formation)} offsets for {n} robots (need one per robot)")
            formation = None
        elif formation is not None and radius is not None:
            _check_formation(radius, formation, errs)
        elif "formation" not in robots and n is not None:
            formation = tuple((0.0, 0.0) for _ in range(n))
    headings = rv["headings"]
    if headings is not None and n is not None and len(headings) != n:
        errs.add("robots.headings", f"has {len(headings)} headings for {n} robots (need one per robot)")
    formation_auto = rv["body"] == "disk" and robots is not None and "formation" not in robots
    formation_kind, formation_lags, formation_lanes, formation_shift = "rigid", (), (), None
    world = _read_table(_table(raw, "world", errs, required=False), "world", errs)

    params = _parse_params(_table(raw, "algorithm", errs, required=False), rv["max_speed"], errs)
    target = _parse_target(_table(raw, "target", errs, required=True), errs)
    workspace = _parse_workspace(_table(raw, "workspace", errs, required=True), errs)
    parsed = _parse_obstacles(raw, errs)
    obstacles = None if parsed is None or None in parsed else parsed
    if headings is None and initial is not None and target is not None:
        headings = _face_target(target, initial)
    if formation_auto and n is not None and radius is not None and target is not None and not errs.items:
        span = duration if ticks is not None else None
        formation, formation_kind, formation_lags, formation_lanes, formation_shift = _auto_formation(
            rv, radius, initial, headings, target, params, rate, world, obstacles, workspace, span
        )
    if rv["body"] == "disk" and radius is not None and rate is not None and params is not None:
        _check_sensing_range(rv, radius, params.max_speed, rate, world, errs)
    lead = world["command_lead_ticks"] or 0
    if ticks is not None and lead >= ticks:
        errs.add(
            "world.command_lead_ticks",
            f"{lead} ticks is not shorter than the run ({ticks} ticks): no command would ever be applied",
        )
    if lead > 0 and rv["body"] == "disk" and params is not None and params.max_speed is None:
        errs.warn(
            "world.command_lead_ticks",
            "robots.max_speed is not set: robots that plan ahead cannot bound how far the others "
            "move in the meantime, so their rows do not cover it",
        )
    from fincoop_net.core.controller import POSE_NOISE_OF_R

    noise = world["pose_noise"] or 0.0
    if noise > 0 and rv["body"] != "disk":
        errs.add(
            "world.pose_noise",
            'point bodies keep no gap around them to hold a pose error: use robots.body = "disk"',
        )
    elif radius is not None and noise > POSE_NOISE_OF_R * radius:
        errs.add(
            "world.pose_noise",
            f"{noise:g} m is more than {POSE_NOISE_OF_R:g} r = {POSE_NOISE_OF_R * radius:g} m, half the gap "
            "the law keeps around every body: a pose that far off could put a body in contact unseen",
        )
    if (world["max_command_age_ticks"] or 0) > 0 and lead > 0:
        errs.add(
            "world.command_lead_ticks",
            "cannot be combined with world.max_command_age_ticks > 0 (a held command is applied at a "
            "pose it was not planned for; with a lead a late command stops the robot)",
        )

    partial = obstacles is None and parsed is not None  # some obstacle is malformed
    if partial and workspace is not None and radius is not None and initial is not None:
        _check_starts(radius, initial, workspace, parsed, errs)  # every problem at once
    if workspace is not None and obstacles is not None:
        obs_ok = _check_obstacles(workspace, obstacles, errs, radius)
        if radius is not None and initial is not None:
            _check_starts(radius, initial, workspace, obstacles, errs)
        if (
            obs_ok
            and radius is not None
            and target is not None
            and formation is not None
            and ticks is not None
        ):
            _check_target_path(
                target,
                duration,
                ticks,
                radius,
                formation,
                workspace,
                obstacles,
                errs,
                formation_lags,
                formation_lanes,
                formation_shift,
            )
    if target is not None and ticks is not None and params is not None and params.max_speed is not None:
        _check_target_speed(target, duration, ticks, params.max_speed, errs)

    if headings is None and initial is not None:
        headings = _face_target(target, initial)
    errs.raise_if_any()
    return Scenario(
        name=name,
        description=description,
        duration=duration,
        rate=rate,
        radius=radius,
        initial=initial,
        graph=graph,
        formation=formation,
        params=params,
        target=target,
        workspace=workspace,
        obstacles=obstacles,
        body=rv["body"],
        kinematics=rv["kinematics"],
        max_turn_rate=rv["max_turn_rate"],
        control_offset=rv["control_offset"],
        headings=headings,
        sensing_range=rv["sensing_range"],
        formation_auto=formation_auto,
        formation_kind=formation_kind,
        formation_lags=formation_lags,
        formation_lanes=formation_lanes,
        formation_shift=formation_shift,
        approach=rv["approach"],
        world_engine=world["engine"],
        sensing_delay_ticks=world["sensing_delay_ticks"],
        max_command_age_ticks=world["max_command_age_ticks"],
        command_lead_ticks=world["command_lead_ticks"],
        pose_noise=float(world["pose_noise"] or 0.0),
        source=source,
        label=label,
        raw=raw,
        warnings=tuple(errs.warnings),
    )


def _auto_formation(
    rv: dict, radius: float, initial, headings, target, params, rate, world: dict, obstacles, ws, duration
) -> tuple:
    """Offsets packed around the target for a disk swarm given none (docs/model.md §8): the
    radius the law protects (a unicycle's r + l + margin), room for the rows' realtime
    buffers (controller.formation_margin), the control points at t = 0; no slot U(t) + d_i
    on an obstacle or at a wall over the run's ``duration`` (None: at t = 0 only), where a
    packing allows it. Returns fit_formation's (offsets, kind, lags, lanes, shift)."""
    from fincoop_net.core import bodies
    from fincoop_net.core.controller import Body, formation_margin
    from fincoop_net.core.formation import fit_formation

    vmax = params.max_speed if params is not None else None
    kin, l, wmax = rv["kinematics"], rv["control_offset"], rv["max_turn_rate"]
    body = Body.of(kin, radius, l, vmax, wmax, 1.0 / rate, disk=True)
    starts = list(initial)
    if rv["kinematics"] == "unicycle":
        starts = [bodies.control_point(c, th, body.l) for c, th in zip(initial, headings, strict=True)]
    U0, _ = target.at(0.0)
    hold, lag = (world["max_command_age_ticks"] or 0) / rate, (world["command_lead_ticks"] or 0) / rate
    slots = _slot_speed(target, duration, vmax) if lag else None
    margin = formation_margin(body, hold, lag, 1.0 / rate, slots)
    disks = tuple((o.center[0], o.center[1], o.radius) for o in obstacles)
    path = None
    if duration is not None and not isinstance(target, Static):
        try:
            with np.errstate(all="ignore"):
                path = np.asarray(sample_path(target, duration, FORMATION_PATH_SAMPLES), dtype=float)
        except (ValueError, OverflowError, ArithmeticError):
            path = None  # _check_target_path reports it, naming the key
        if path is not None and not np.isfinite(path).all():
            path = None
    target0 = (float(U0[0]), float(U0[1]))
    uni = rv["kinematics"] == "unicycle"
    return fit_formation(
        len(initial), body.r_eff, starts, target0, margin, disks, (ws.min, ws.max), path, duration, vmax,
        headings if uni else None, rv["max_turn_rate"] if uni else None, None,
        (lambda t: target.at(t)[0]) if path is not None else None,
        target.at if path is not None else None,
    )  # fmt: skip


def _slot_speed(target: Trajectory, duration: float | None, vmax: float | None) -> float | None:
    """The target's top speed over the run (at FORMATION_PATH_SAMPLES times), the most a slot
    U(t) + d_i moves (trail slots move along the same path), at most v_max. None (v_max)
    without a run's span or a finite speed."""
    if isinstance(target, Static):
        return 0.0
    if duration is None:
        return None
    n = FORMATION_PATH_SAMPLES
    try:
        with np.errstate(all="ignore"):
            top = max(math.hypot(*target.at(duration * i / (n - 1))[1]) for i in range(n))
    except (ValueError, OverflowError, ArithmeticError):
        return None
    if not math.isfinite(top):
        return None
    return top if vmax is None else min(top, vmax)


def from_dict(d: dict, source: str = "<dict>") -> Scenario:
    """Validate a scenario given as the dict TOML would load (docs/scenarios.md)."""
    return _build(d, source)
