"""A scenario with another robot count or duration (``--robots``, ``--duration``), re-validated."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fincoop_net.core.trajectories import sample_path
from fincoop_net.scenario.checks import _PointGrid
from fincoop_net.scenario.model import MAX_PATH_SAMPLES, Scenario, ScenarioError, Vec
from fincoop_net.scenario.parse import _build
from fincoop_net.scenario.values import _face_target, _fmt, _plain, _show

_MAX_CANDIDATES = 200_000


def _digits(step: float) -> int:
    """Decimals that keep placed coordinates readable yet exact to a millionth of ``step``."""
    return 6 - math.floor(math.log10(step))


def _grid_fill(
    centre: Vec, step: float, taken: list[Vec], k: int, fits: Any, max_layer: int
) -> list[Vec] | None:
    """k points of the grid centre + step * (i, j), visited ring by ring outwards (nearest
    first, ties by j then i), each >= step from ``taken`` and from each other and passing
    ``fits``; None when the grid runs out. Deterministic: same inputs, same points."""
    nd = _digits(step)
    placed = _PointGrid(step)
    for q in taken:
        placed.add(q)
    new: list[Vec] = []
    tried = 0
    for layer in range(max_layer + 1):
        if layer == 0:
            ring = [(0, 0)]
        else:
            ring = [(i, j) for i in range(-layer, layer + 1) for j in (-layer, layer)]
            ring += [(i, j) for i in (-layer, layer) for j in range(-layer + 1, layer)]
            ring.sort(key=lambda ij: (ij[0] ** 2 + ij[1] ** 2, ij[1], ij[0]))
        for i, j in ring:
            tried += 1
            if tried > _MAX_CANDIDATES:
                return None
            p = (round(centre[0] + i * step, nd), round(centre[1] + j * step, nd))
            if any(math.dist(p, q) < 0.999 * step for _, q in placed.near(p)):  # 0.999: grid neighbours pass
                continue
            if not fits(p):
                continue
            placed.add(p)
            new.append(p)
            if len(new) == k:
                return new
    return None


def _layers(s: Scenario, centre: Vec, step: float) -> int:
    ws = s.workspace
    reach = max(abs(centre[0] - ws.min[0]), abs(centre[0] - ws.max[0]))
    reach = max(reach, abs(centre[1] - ws.min[1]), abs(centre[1] - ws.max[1]))
    return min(math.ceil(reach / step) + 1, 10**6)


def _place_extra(s: Scenario, k: int) -> list[Vec] | None:
    """k more starts: a grid of spacing 3r centred on the starts' centroid, keeping spots
    >= 3r from every robot, clearance >= r from every obstacle and >= 2r inside the walls
    (margins so the new robots are not born boxed in)."""
    r = s.radius
    lo = (s.workspace.min[0] + 2 * r, s.workspace.min[1] + 2 * r)
    hi = (s.workspace.max[0] - 2 * r, s.workspace.max[1] - 2 * r)

    def fits(p: Vec) -> bool:
        if not (lo[0] < p[0] < hi[0] and lo[1] < p[1] < hi[1]):
            return False
        return all(math.dist(p, o.center) - o.radius - r >= r for o in s.obstacles)

    centre = (sum(p[0] for p in s.initial) / s.n, sum(p[1] for p in s.initial) / s.n)
    return _grid_fill(centre, 3.0 * r, list(s.initial), k, fits, _layers(s, centre, 3.0 * r))


def _extend_formation(s: Scenario, k: int) -> list[Vec] | None:
    """k more offsets d: a grid of spacing 3r around the formation centre (0, 0), >= 3r from
    the other offsets, and only where the spot U(t) + d stays >= 2r inside the walls and
    more than 2r from every obstacle over the whole run (a margin r over what validation
    demands). None when no such offsets exist."""
    r = s.radius
    n = max(2, min(s.ticks + 1, MAX_PATH_SAMPLES))
    path = np.asarray(sample_path(s.target, s.duration, n), dtype=float)
    lo = np.array([s.workspace.min[0] + 2 * r, s.workspace.min[1] + 2 * r])
    hi = np.array([s.workspace.max[0] - 2 * r, s.workspace.max[1] - 2 * r])
    oc = np.array([o.center for o in s.obstacles], dtype=float).reshape(-1, 2)
    orad = np.array([o.radius for o in s.obstacles], dtype=float)

    def fits(d: Vec) -> bool:
        q = path + np.asarray(d)
        if not ((q > lo).all() and (q < hi).all()):
            return False
        gaps = np.hypot(q[:, None, 0] - oc[None, :, 0], q[:, None, 1] - oc[None, :, 1]) - orad[None, :]
        return bool((gaps > 2 * r).all())

    return _grid_fill((0.0, 0.0), 3.0 * r, list(s.formation), k, fits, _layers(s, (0.0, 0.0), 3.0 * r))


def with_overrides(s: Scenario, *, robots: int | None = None, duration: float | None = None) -> Scenario:
    """The scenario with N robots and/or another duration, re-validated; ``raw`` shows the change.

    Fewer robots keep the first N starts, offsets and the edges among them. More robots get
    starts from ``_place_extra`` and offsets from ``_extend_formation`` (both: the nearest
    free spots of a grid of spacing 3r, searched outwards); an explicit edge
    list grows as a chain (new robot i links to i - 1) so the graph stays connected.
    """
    label = s.label
    if robots is None and duration is None:
        return s
    raw = _plain(s.raw)
    notes = []
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, int | float):
            raise ScenarioError(f"{label}: --duration: expected a number of seconds, got {_show(duration)}")
        raw["duration"] = float(duration)
        notes.append(f"--duration {duration}")
    if robots is not None:
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
            raise ScenarioError(f"{label}: --robots: expected an integer >= 1, got {_show(robots)}")
        notes.append(f"--robots {robots}")
        rob = raw["robots"]
        n0 = s.n
        if robots < n0:
            rob["initial"] = rob["initial"][:robots]
            if "formation" in rob:
                rob["formation"] = rob["formation"][:robots]
            if "edges" in rob:
                rob["edges"] = [e for e in rob["edges"] if e[0] < robots and e[1] < robots]
            if "headings" in rob:
                rob["headings"] = rob["headings"][:robots]
        elif robots > n0:
            extra = _place_extra(s, robots - n0)
            if extra is None:
                raise ScenarioError(
                    f"{label}: --robots: no collision-free room for {robots - n0} more robot(s) of radius "
                    f"{_fmt(s.radius)} in the workspace"
                )
            rob["initial"] = list(rob["initial"]) + [list(p) for p in extra]
            if "formation" in rob:
                offsets = _extend_formation(s, robots - n0)
                if offsets is None:
                    raise ScenarioError(
                        f"{label}: --robots: no room for {robots - n0} more formation offset(s): every "
                        "free spot near the formation brings U(t) + d_i near an obstacle or a wall"
                    )
                rob["formation"] = list(rob["formation"]) + [list(d) for d in offsets]
            if "edges" in rob:
                rob["edges"] = list(rob["edges"]) + [[i - 1, i] for i in range(n0, robots)]
            if "headings" in rob:  # the new robots face the target, as by default
                rob["headings"] = list(rob["headings"]) + list(_face_target(s.target, tuple(extra)) or ())
    try:
        return _build(raw, s.source, s.label)
    except ScenarioError as e:
        raise ScenarioError(
            [*e.errors, f"{label}: overrides: the problems above appear after {', '.join(notes)}"]
        ) from None
