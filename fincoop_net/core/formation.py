"""Automatic formation offsets for robots with bodies (docs/model.md §8).

With disk bodies, d_i = 0 for every robot has no feasible steady state: all robots cannot
sit on the target. When a scenario gives no formation we pick one:

    slots  = the n points of the triangular lattice of spacing s nearest to a lattice point,
             shifted so that sum_i slot_i = 0          (the centroid still tracks U)
    d      = slots permuted by  min_pi sum_i || x_i(0) - (U(0) + slot_pi(i)) ||^2
             (linear assignment, Hungarian method)

with s = 2 r + margin, so that two robots sitting on their slots never touch and a third
can pass between them (controller.formation_margin).
Everything here is deterministic: the same inputs give the same floats in every process,
which the robot processes rely on to agree on the offsets without exchanging them.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from fincoop_net.core.lanes import Motion, Shift, fit_lanes

_SQRT3_2 = math.sqrt(3.0) / 2.0


def _lattice_key(i: int, j: int) -> tuple[int, float]:
    """Sort key of the lattice point i e1 + j e2, e1 = (1, 0), e2 = (1/2, sqrt(3)/2).

    First its squared norm in lattice units, i^2 + i j + j^2, an exact integer (no float
    ties to break by accident); then its angle in [0, 2 pi). Equal-norm points lie on one
    circle, so their angles differ by far more than the rounding of atan2: the order is
    stable. Counter-clockwise from the +x axis makes n = 3 a triangle, not a line."""
    a = math.atan2(j * _SQRT3_2, i + 0.5 * j)
    return i * i + i * j + j * j, a + math.tau if a < 0.0 else a


_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, -1), (-1, 1))
# Above this many robots the access check (a search of the free lattice per slot) costs
# more than it is worth at load time: big swarms get the plain nearest points.
ACCESS_CHECK_MAX_N = 400


# The six lattice neighbours as a 3 x 3 structure over (i, j) (ndimage.label's connectivity).
_HEX = np.array([[0, 1, 1], [1, 1, 1], [1, 1, 0]], dtype=bool)


def _accessible(taken: set[tuple[int, int]], k: int) -> bool:
    """Every taken point of the box |i|, |j| <= k has a free neighbour from which free points
    lead to the box's border (its free points that are connected to the border: one
    connected-component labelling of the free lattice)."""
    from scipy import ndimage

    size = 2 * k + 1
    free = np.ones((size, size), dtype=bool)
    idx = np.array(list(taken), dtype=int).reshape(-1, 2) + k
    free[idx[:, 0], idx[:, 1]] = False
    labels, count = ndimage.label(free, structure=_HEX)
    to_border = np.zeros(count + 1, dtype=bool)  # per label: its component touches the border
    to_border[labels[0]] = to_border[labels[-1]] = to_border[labels[:, 0]] = to_border[labels[:, -1]] = True
    to_border[0] = False  # label 0: the taken points
    out = to_border[labels]
    near = np.zeros(len(idx), dtype=bool)
    for di, dj in _NEIGHBOURS:  # a taken point's neighbour (i + di, j + dj) leads out
        near |= out[(idx[:, 0] + di) % size, (idx[:, 1] + dj) % size]
    return bool(near.all())


# Rounds of "skip the slots that land on a keep-out" (packing's ``blocked``): each round
# skips at least one more lattice point; a few suffice for obstacles of a robot's size. A
# static target deep inside a disk of several spacings' radius needs ~100 (2 robots of
# r = 0.055 m at the centre of a disk of R = 0.5 m: 64 rounds left the pair 0.43 m inside
# it). Along a moving target's path the rounds rarely end clear (the lanes take over), and
# each costs a pass over the path: there the first bound.
KEEP_OUT_ROUNDS, KEEP_OUT_ROUNDS_STATIC = 64, 256


def packing(
    n: int,
    spacing: float,
    accessible: bool = True,
    blocked: Callable[[np.ndarray], np.ndarray] | None = None,
    rotation: float = 0.0,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    rounds_max: int = KEEP_OUT_ROUNDS,
) -> np.ndarray:
    """(n, 2) disk centres on the triangular (hexagonal) lattice of the given spacing,
    shifted so their mean is 0: the lattice points nearest to the origin lattice point (ties
    counter-clockwise from +x), skipping any that would leave a chosen point with no free
    neighbour connected to the outside (``accessible``; n <= ACCESS_CHECK_MAX_N). A slot
    surrounded by six others can only be reached by a robot that arrives before all six
    neighbours, which robots converging together rarely do: its robot stays outside (a
    deadlock). Pairwise distances are >= spacing; n = 2 is a pair, n = 3 a triangle;
    ``accessible=False``: the plain nearest points (n = 7, 19, 37 the centred hexagons).

    ``blocked``: (m, 2) centred slots -> (m,) mask of those no robot can sit on (an obstacle
    at a static target). Such lattice points are skipped and the rest re-centred, until no
    chosen slot is blocked (the centring moves the slots, so this repeats: at most
    ``rounds_max`` rounds, after which the last packing is returned as it is).

    ``rotation``: the lattice turned by this angle (rad) about the origin lattice point.
    ``box`` (lo, hi): the packing is moved by the smallest shift that puts every point inside
    lo <= p <= hi (per axis; where it is wider than the box, centred on it), before
    ``blocked`` judges it: its mean is then that shift, not 0 (a swarm beside a wall)."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if not spacing >= 0.0:
        raise ValueError(f"spacing must be >= 0, got {spacing}")
    if n == 0:
        return np.zeros((0, 2))
    skip: set[tuple[int, int]] = set()
    # The skipped points are first sought on the plain lattice (a sort a round; the access
    # rule's search costs ~n labellings), then the access rule is applied to what is left.
    access = accessible if blocked is None else False
    rounds = 0
    while True:
        ij = _lattice_points(n, access, skip)
        pts = np.empty((n, 2))
        pts[:, 0] = spacing * (ij[:, 0] + 0.5 * ij[:, 1])
        pts[:, 1] = spacing * (_SQRT3_2 * ij[:, 1])
        if rotation:
            c, s_ = math.cos(rotation), math.sin(rotation)
            pts = pts @ np.array([[c, s_], [-s_, c]])
        # Two passes: the second removes the rounding of the first, leaving a mean of O(eps^2).
        pts -= pts.mean(axis=0)
        pts -= pts.mean(axis=0)
        if box is not None:
            pts += box_shift(pts, box)
        if blocked is None:
            return pts
        bad = np.asarray(blocked(pts), dtype=bool)
        rounds += 1
        if not bad.any():
            if access == accessible:
                return pts
            access = accessible
            continue
        if rounds >= rounds_max:
            return pts
        skip |= {(int(i), int(j)) for i, j in ij[bad]}


def nearest_clear(
    n: int,
    spacing: float,
    blocked: Callable[[np.ndarray], np.ndarray],
    rotation: float,
    bounds: tuple[Sequence[float], Sequence[float]] | None,
) -> np.ndarray | None:
    """(n, 2) offsets from the target: the n points of the lattice through the target
    (turned by ``rotation``) nearest to it that are clear (not ``blocked``) and keep every
    chosen point accessible (``_accessible``), with no re-centring: their mean is a mean
    offset, the swarm's centroid then is not U. ``blocked`` judges a slot over the whole path
    of a moving target, so the slots are clear over the run. None if n such points do not
    exist.

    packing's skip-and-re-centre cannot settle where the target is nearer a wall than the
    swarm's radius and an obstacle is near: each round's centring moves the slots into new
    blocked points, and after KEEP_OUT_ROUNDS the packing is spread over metres. Here the
    lattice does not move, so the blocked points are known at once: every point of the box
    |i|, |j| <= k that covers the workspace (beyond it every point lies outside the walls)."""
    lo, hi = (np.array([-10.0, -10.0]), np.array([10.0, 10.0])) if bounds is None else bounds
    reach = float(np.max(np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)))
    k = int(math.ceil(2.0 * reach / max(spacing, 1e-9))) + 2
    if not math.isfinite(reach) or (2 * k + 1) ** 2 > 40000:
        return None
    keys = _box_order(k)
    ij = np.array([(i, j) for _, i, j in keys], dtype=float)
    pts = np.empty((len(ij), 2))
    pts[:, 0] = spacing * (ij[:, 0] + 0.5 * ij[:, 1])
    pts[:, 1] = spacing * (_SQRT3_2 * ij[:, 1])
    if rotation:
        c, s_ = math.cos(rotation), math.sin(rotation)
        pts = pts @ np.array([[c, s_], [-s_, c]])
    bad = np.asarray(blocked(pts), dtype=bool)
    free = [key for key, b in zip(keys, bad, strict=True) if not b]
    check = n <= ACCESS_CHECK_MAX_N
    chosen = _choose_accessible(free, n, k) if check else free[:n]
    if chosen is None or len(chosen) < n:
        return None
    where = {(i, j): m for m, (_, i, j) in enumerate(keys)}
    return pts[[where[(i, j)] for _, i, j in chosen]]


def box_shift(pts: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The smallest shift c (per axis) with lo <= pts + c <= hi; on an axis where the points
    span more than the box, the shift that centres them on it."""
    lo, hi = np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
    a, b = pts.min(axis=0), pts.max(axis=0)
    fits = (b - a) <= (hi - lo)
    c = np.where(fits, np.clip(0.0, lo - a, hi - b), 0.5 * (lo + hi) - 0.5 * (a + b))
    return np.where(np.isfinite(c), c, 0.0)


def _lattice_points(n: int, accessible: bool, skip: set[tuple[int, int]]) -> np.ndarray:
    """(n, 2) lattice coordinates (i, j) of packing's points, none of them in ``skip``."""
    check = accessible and n <= ACCESS_CHECK_MAX_N
    # The box |i|, |j| <= k holds every point of norm^2 < 3 (k + 1)^2 / 4, since
    # i^2 + i j + j^2 >= 3 max(i, j)^2 / 4; grow it until the n-th norm (and all its ties)
    # lies strictly inside that disk (with the access check: the n-th point chosen).
    k = math.isqrt(n) + 1
    while True:
        keys = (e for e in _box_order(k) if (e[1], e[2]) not in skip)  # still in lattice order
        chosen = list(itertools.islice(keys, n)) if not check else _choose_accessible(keys, n, k)
        if chosen is not None and len(chosen) == n and 4 * chosen[-1][0][0] < 3 * (k + 1) ** 2:
            break
        k *= 2
    return np.array([(i, j) for _, i, j in chosen], dtype=float)


@functools.lru_cache(maxsize=16)
def _box_order(k: int) -> tuple[tuple[tuple[int, float], int, int], ...]:
    """Every lattice point of the box |i|, |j| <= k as (_lattice_key, i, j), in lattice order.
    Cached: packing asks for the same box once per round of skipped points (and per try of
    an orientation), and dropping the skipped points from a sorted list keeps it sorted."""
    return tuple(sorted((_lattice_key(i, j), i, j) for i in range(-k, k + 1) for j in range(-k, k + 1)))


def _choose_accessible(keys: Iterable, n: int, k: int) -> list | None:
    """The first n of ``keys`` (lattice order) that keep every chosen point accessible, or
    None if the box runs out. The search box is two rings wider than the candidates'."""
    chosen: list = []
    taken: set[tuple[int, int]] = set()
    for key in keys:
        p = (key[1], key[2])
        taken.add(p)
        if _accessible(taken, k + 2):
            chosen.append(key)
            if len(chosen) == n:
                return chosen
        else:
            taken.discard(p)
    return None


def assign(slots: np.ndarray, starts: np.ndarray, target0: Sequence[float]) -> np.ndarray:
    """Row i of the result is the slot of robot i: the permutation pi minimising
    sum_i || starts_i - (target0 + slots_pi(i)) ||^2 (linear assignment; scipy's solver is
    deterministic, so every process gets the same permutation from the same floats)."""
    slots = np.asarray(slots, dtype=float).reshape(-1, 2)
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    if len(slots) != len(starts):
        raise ValueError(f"{len(slots)} slots for {len(starts)} robots")
    goals = slots + np.asarray(target0, dtype=float).reshape(2)
    diff = starts[:, None, :] - goals[None, :, :]
    cost = np.einsum("ijk,ijk->ij", diff, diff)
    rows, cols = linear_sum_assignment(cost)
    # rows is 0..n-1 in order for a square matrix; index by it anyway to be explicit.
    out = np.empty_like(slots)
    out[rows] = slots[cols]
    return out


def bottleneck_assignment(times: np.ndarray, sq: np.ndarray) -> np.ndarray:
    """cols with robot i on slot cols[i], minimising max_i times[i, cols[i]] (the bottleneck,
    T* of docs/model.md §6), ties broken by the least sum_i sq[i, cols[i]] (the paths of a
    least-squares assignment do not cross). The smallest threshold with a perfect matching
    among the pairs at or under it (bisection over the sorted times), then a linear
    assignment of sq with the pairs over it forbidden. Deterministic, as ``assign``."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_bipartite_matching

    n = len(times)
    levels = np.unique(times)
    lo, hi = 0, len(levels) - 1
    while lo < hi:  # the smallest level with a perfect matching (the largest always has one)
        mid = (lo + hi) // 2
        m = maximum_bipartite_matching(csr_matrix(times <= levels[mid]), perm_type="column")
        if (m >= 0).all():
            hi = mid
        else:
            lo = mid + 1
    allowed = times <= levels[lo]
    big = (float(sq.max()) + 1.0) * (n + 1)
    rows, cols = linear_sum_assignment(np.where(allowed, sq, big))
    out = np.empty(n, dtype=int)
    out[rows] = cols
    return out


def _pair_times(
    slots: np.ndarray,
    starts: np.ndarray,
    path: np.ndarray,
    times: np.ndarray,
    max_speed: float,
    headings: np.ndarray | None,
    max_turn_rate: float | None,
) -> np.ndarray:
    """(n, n): robot i's settle bound on slot j (metrics.settle_bound of every pair)."""
    from fincoop_net.core.metrics import settle_bound

    n = slots.shape[-2]
    # pair (i, j) at i n + j; (K, n, 2) slots: offsets that change along the run
    offsets = np.tile(slots, (n, 1)) if slots.ndim == 2 else np.tile(slots, (1, n, 1))
    st = np.repeat(starts, n, axis=0)
    hd = None if headings is None else np.repeat(np.asarray(headings, dtype=float), n)
    t = settle_bound(times, path, offsets, st, max_speed, hd, max_turn_rate)
    return np.asarray(t, dtype=float).reshape(n, n)


# Orientations of the lattice tried when the plain one has a blocked slot (it repeats every
# 60 degrees): rows along x, then turned.
ROTATIONS = (0.0, math.pi / 6, math.pi / 12, math.pi / 4)


class Fit(NamedTuple):
    """fit_formation's result: the offsets (d_i(0) of a trail), "rigid" or "trail", a
    trail's lags tau_i (s; () for a rigid formation) and its lanes w_i (m, beside the
    target's path, left of its heading; (): every slot on the path itself)."""

    offsets: tuple[tuple[float, float], ...]
    kind: str
    lags: tuple[float, ...]
    lanes: tuple[float, ...] = ()
    shift: Shift | None = None  # the lanes' common sideways shift along the path


def auto_formation(*args, **kw) -> tuple[tuple[float, float], ...]:
    """fit_formation's offsets alone."""
    return fit_formation(*args, **kw).offsets


def fit_formation(
    n: int,
    radius: float,
    starts: Sequence[Sequence[float]] | np.ndarray,
    target0: Sequence[float],
    margin: float | None = None,
    keep_out: Sequence[tuple[float, float, float]] = (),
    bounds: tuple[Sequence[float], Sequence[float]] | None = None,
    path: np.ndarray | None = None,
    duration: float | None = None,
    max_speed: float | None = None,
    headings: Sequence[float] | None = None,
    max_turn_rate: float | None = None,
    assignment: str | None = None,
    target_at: Callable[[float], Sequence[float]] | None = None,
    target_motion: Motion | None = None,
) -> Fit:
    """Formation offsets d_i for n disk robots of the given radius (docs/model.md §8):
    packing(n, 2 radius + margin) assigned to the robots' starts, as plain float tuples.

    ``keep_out`` disks (cx, cy, R) and the workspace ``bounds`` (lo, hi): no slot U(t) + d_i
    comes within radius + margin of them at any point of ``path`` (the target's U(t) sampled
    evenly over ``duration``, U(0) first; None: at target0). A slot on an obstacle is one
    its robot never reaches, and the run never settles. Where the mean-zero packing cannot
    keep every slot clear, the lattice is also turned (ROTATIONS) and moved away from the
    walls (packing's ``box``: a mean offset, the swarm's centroid then is not U); of those
    that keep every slot clear, the one with the least settle bound T* (with
    ``max_speed``: the straight line of docs/model.md §6, ``headings`` and ``max_turn_rate``
    adding a unicycle's turn; without, the longest distance). ``assignment``: "squares"
    (least total squared distance, ``assign``) or "bottleneck" (least T*, ties by squares,
    ``bottleneck_assignment``); None: ASSIGNMENT. If none keeps every slot clear and
    ``target_at`` (t -> U(t)) is given for a moving target, a formation that *trails* along
    the target's path (kind "trail", ``trail_offset``: d_i(t) = U(t + tau_i) - U(t), the
    slots one behind the other on the path itself, ``_fit_trail``), assigned by least
    squares at t = 0; the offsets returned are d_i(0). Where no single trail fits either (a
    path too short for the swarm, one that crosses itself, obstacles beside it) and
    ``target_motion`` (t -> (U(t), U'(t))) and ``max_speed`` are given, a trail in *lanes*
    (``lanes.fit_lanes``): the slots on curves beside the path, d_i(t) = U(t + tau_i) +
    w_i n(t + tau_i) - U(t) (``lane_offset``). For a static target, and a moving one that got
    no trail or lanes where the plain packing's slots come within TRAIL_CLEARANCE_OF_R radius
    of an obstacle or wall, the clear lattice points nearest it (``nearest_clear``, least T*
    over ROTATIONS: a mean offset). Else the plain packing (a half-skipped one can be spread far
    wider than the swarm needs)."""
    if n == 1:
        return Fit(((0.0, 0.0),), "rigid", ())
    if margin is None:
        # Between two robots on their slots the gap is `margin`, and the buffered Voronoi
        # row (bisector pushed back by r) lies margin / 2 from each slot: slack
        # (2r + m) m / 2 = 0.625 r^2 at m = r / 2. The barrier's pull off the slot, of
        # order 1 / (c q m), then stays far below m at the cap c_max, and r / 4 is left
        # for the stale-position buffer 2 v_max dt. A smaller margin lets the bias (and
        # the stale buffer) push robots off their slots; a larger one spreads the swarm.
        margin = 0.5 * radius
    if not radius >= 0.0 or not margin >= 0.0:
        raise ValueError(f"radius and margin must be >= 0, got {radius}, {margin}")
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    if len(starts) != n:
        raise ValueError(f"{len(starts)} starts for {n} robots")
    spacing = 2.0 * radius + margin
    at = np.asarray(target0 if path is None else path, dtype=float).reshape(-1, 2)
    how = ASSIGNMENT if assignment is None else assignment
    if how not in ("squares", "bottleneck"):
        raise ValueError(f"assignment must be 'squares' or 'bottleneck', got {how!r}")
    times = None
    if path is not None and duration is not None and len(at) > 1:
        times = np.linspace(0.0, float(duration), len(at))
    cost = _Cost(starts, at, times, max_speed, headings, max_turn_rate)
    pts = None
    if keep_out or bounds:
        blocked = _blocked_by(keep_out, bounds, at, radius + margin)
        rounds_max = KEEP_OUT_ROUNDS_STATIC if len(at) == 1 else KEEP_OUT_ROUNDS
        clear = packing(n, spacing, blocked=blocked, rounds_max=rounds_max)
        if not blocked(clear).any():
            pts = clear
        else:
            box = _slot_box(bounds, at, radius + margin)
            best = None
            for rot in ROTATIONS:
                cand = packing(n, spacing, blocked=blocked, rotation=rot, box=box, rounds_max=rounds_max)
                key = (int(blocked(cand).sum()), cost.bottleneck(cand, how)[0])
                if best is None or key < best[0]:
                    best = (key, cand)
            if best is not None and best[0][0] == 0:
                pts = best[1]
            elif (
                target_at is not None
                and times is not None
                and _least_gap(packing(n, spacing), at, keep_out, bounds) < TRAIL_CLEARANCE_OF_R * radius
            ):  # a trail only where the plain packing's slots come closer than its own would
                # a slot on the target's path needs its robot's radius and some slack, not
                # the room to pass that lies between slots of a packing
                lags = _fit_trail(
                    n, spacing, target_at, times, keep_out, bounds, TRAIL_CLEARANCE_OF_R * radius
                )
                if lags is not None:  # robot i on lag cols[i]: least total squared distance
                    d0 = np.array([trail_offset(target_at, float(lag), 0.0) for lag in lags])
                    diff = starts[:, None, :] - (np.asarray(target0, dtype=float) + d0)[None, :, :]
                    rows, cols = linear_sum_assignment(np.einsum("ijk,ijk->ij", diff, diff))
                    lag = np.empty(n)
                    lag[rows] = lags[cols]
                    offs = tuple(trail_offset(target_at, float(x), 0.0) for x in lag)
                    return Fit(offs, "trail", tuple(float(x) for x in lag))
                if target_motion is not None and max_speed is not None and max_speed > 0.0:
                    lanes = fit_lanes(
                        n, spacing, target_motion, float(duration), len(times), keep_out, bounds,
                        TRAIL_CLEARANCE_OF_R * radius, max_speed, cost, how,
                    )  # fmt: skip
                    if lanes is not None:
                        return Fit(lanes.offsets, "trail", lanes.lags, lanes.lanes, lanes.shift)
        if pts is None and (  # the clear lattice points nearest the target (a mean offset)
            len(at) == 1  # a static target; a moving one whose plain packing would sweep an obstacle
            or _least_gap(packing(n, spacing), at, keep_out, bounds) < TRAIL_CLEARANCE_OF_R * radius
        ):
            near = [nearest_clear(n, spacing, blocked, rot, bounds) for rot in ROTATIONS]
            near = [q for q in near if q is not None]
            if near:
                pts = min(near, key=lambda q: cost.bottleneck(q, how)[0])
    pts = packing(n, spacing) if pts is None else pts
    slots = assign(pts, starts, target0) if how == "squares" else pts[cost.bottleneck(pts, how)[1]]
    return Fit(tuple((float(x), float(y)) for x, y in slots), "rigid", ())


def trail_offset(target_at: Callable[[float], Sequence[float]], lag: float, t: float) -> tuple[float, float]:
    """d_i(t) = U(t + lag_i) - U(t) of a formation that trails along the target's path
    (``target_at``: t -> U(t)), as plain floats (every process computes the same)."""
    a, b = target_at(t + lag), target_at(t)
    return (float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


# A trail's slots keep this many radii (r_eff) from obstacles and walls.
TRAIL_CLEARANCE_OF_R = 1.25
# Tries of a trail's spacing in time, each TRAIL_STRETCH times the last, before giving up.
TRAIL_TRIES, TRAIL_STRETCH = 4, 1.3


def _least_gap(slots: np.ndarray, at: np.ndarray, keep_out, bounds) -> float:
    """min over the samples ``at`` of the slots' distance to a disk's edge or a wall."""
    q = at[:, None, :] + slots[None, :, :]
    gap = math.inf
    for cx, cy, R in np.asarray(keep_out, dtype=float).reshape(-1, 3):
        gap = min(gap, float((np.hypot(q[..., 0] - cx, q[..., 1] - cy) - R).min()))
    if bounds is not None:
        gap = min(gap, float((q - np.asarray(bounds[0])).min()), float((np.asarray(bounds[1]) - q).min()))
    return gap


# Sampled times whose trail slots are computed and checked at once (_trail_slots).
TRAIL_BLOCK = 50


def _trail_slots(target_at, times, lags, spacing: float) -> np.ndarray | None:
    """(K, N, 2): the slots U(t + tau_i) at every sampled t, or None if two of them come closer
    than ``spacing`` at some t. Computed a block of times at a time: a pair too close early
    in the run is found without the rest of the path (each U(t) is a call)."""
    iu, ju = np.triu_indices(len(lags), 1)  # each pair once: |q_i - q_j| = |q_j - q_i|
    blocks = []
    for a in range(0, len(times), TRAIL_BLOCK):
        q = np.array(
            [[target_at(float(t + lag)) for lag in lags] for t in times[a : a + TRAIL_BLOCK]], dtype=float
        )
        diff = q[:, iu] - q[:, ju]
        if len(iu) and np.hypot(diff[..., 0], diff[..., 1]).min() < spacing:
            return None
        blocks.append(q)
    return np.concatenate(blocks)


def _fit_trail(n, spacing, target_at, times, keep_out, bounds, clearance) -> np.ndarray | None:
    """Lags tau_i (centred on 0: slots ahead of the target and behind it) whose slots
    U(t + tau_i) all lie on the target's own path, at least ``spacing`` apart and
    ``clearance`` from every disk and wall at every sampled t; None if none (a target that
    stands still, or a path that crosses itself where two slots meet)."""
    at = np.array([target_at(float(t)) for t in times], dtype=float)
    step = np.hypot(*np.diff(at, axis=0).T) / np.diff(times)
    if not len(step) or not step.min() > 1e-9:
        return None
    dtau = 1.05 * spacing / float(step.min())
    disks = np.asarray(keep_out, dtype=float).reshape(-1, 3)
    for _ in range(TRAIL_TRIES):
        lags = (np.arange(n) - 0.5 * (n - 1)) * dtau
        q = _trail_slots(target_at, times, lags, spacing)
        if q is None:
            dtau *= TRAIL_STRETCH
            continue
        if bounds is not None:
            lo, hi = (
                np.asarray(bounds[0], dtype=float) + clearance,
                np.asarray(bounds[1], dtype=float) - clearance,
            )
            if (q < lo).any() or (q > hi).any():
                return None
        if any((np.hypot(q[..., 0] - cx, q[..., 1] - cy) - R < clearance).any() for cx, cy, R in disks):
            return None
        return lags
    return None


# The automatic formation's assignment (auto_formation's ``assignment``).
ASSIGNMENT = "squares"


class _Cost:
    """The settle bound of robot-slot pairs, for choosing a formation and its assignment."""

    def __init__(self, starts, at, times, max_speed, headings, max_turn_rate) -> None:
        self.starts, self.at, self.times = starts, at, times
        self.vmax = max_speed if max_speed is not None and max_speed > 0.0 else 1.0
        self.headings = None if headings is None else np.asarray(headings, dtype=float)
        self.wmax = max_turn_rate

    def pair_times(self, slots: np.ndarray) -> np.ndarray:
        if self.times is not None:  # a moving target: the bound along its sampled path
            t = _pair_times(slots, self.starts, self.at, self.times, self.vmax, self.headings, self.wmax)
            if np.isfinite(t).all():
                return t
        s0 = slots if slots.ndim == 2 else slots[0]
        gap = (self.at[0][None, None, :] + s0[None, :, :]) - self.starts[:, None, :]
        t = np.hypot(gap[..., 0], gap[..., 1]) / self.vmax
        if self.headings is not None and self.wmax:
            dth = np.abs(
                np.remainder(np.arctan2(gap[..., 1], gap[..., 0]) - self.headings[:, None] + np.pi, 2 * np.pi)
                - np.pi
            )
            t = t + np.minimum(dth, np.pi - dth) / self.wmax
        return t

    def bottleneck(self, slots: np.ndarray, how: str) -> tuple[float, np.ndarray]:
        """(T* of the assignment ``how``, cols: robot i on slots[cols[i]])."""
        t = self.pair_times(slots)
        goals = self.at[0][None, :] + (slots if slots.ndim == 2 else slots[0])
        diff = self.starts[:, None, :] - goals[None, :, :]
        sq = np.einsum("ijk,ijk->ij", diff, diff)
        if how == "bottleneck":
            cols = bottleneck_assignment(t, sq)
        else:
            rows, c = linear_sum_assignment(sq)
            cols = np.empty(slots.shape[-2], dtype=int)
            cols[rows] = c
        return float(t[np.arange(len(cols)), cols].max()), cols


def _slot_box(bounds, at: np.ndarray, clearance: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi): the offsets d with U(t) + d at least ``clearance`` inside the walls at every t."""
    if bounds is None:
        return None
    lo = np.asarray(bounds[0], dtype=float) + clearance - np.min(at, axis=0)
    hi = np.asarray(bounds[1], dtype=float) - clearance - np.max(at, axis=0)
    return lo, hi


def _blocked_by(
    keep_out: Sequence[tuple[float, float, float]],
    bounds: tuple[Sequence[float], Sequence[float]] | None,
    at: np.ndarray,
    clearance: float,
) -> Callable[[np.ndarray], np.ndarray]:
    """packing's ``blocked`` for slots around the target points ``at`` (m, 2): closer than
    ``clearance`` to a disk's edge or to a wall at any of them."""
    disks = np.asarray(keep_out, dtype=float).reshape(-1, 3)
    lo = hi = None
    if bounds is not None:  # lo <= slot <= hi keeps U(t) + slot off the walls at every t
        lo = np.asarray(bounds[0], dtype=float) + clearance - np.min(at, axis=0)
        hi = np.asarray(bounds[1], dtype=float) - clearance - np.max(at, axis=0)

    near_disk = _NearDisk(at, clearance)

    def blocked(slots: np.ndarray) -> np.ndarray:
        bad = np.zeros(len(slots), dtype=bool)
        for cx, cy, R in disks:
            bad |= near_disk(slots, float(cx), float(cy), float(R))
        if lo is not None:
            bad |= (slots < lo).any(axis=1) | (slots > hi).any(axis=1)
        return bad

    return blocked


class _NearDisk:
    """min_t |U(t) + d - c| - R < clearance for each slot d, over the target points ``at``.
    Only the points whose x lies within R + clearance (and a slack for rounding) of c - d can
    come that close: those are found by bisection in the points sorted by x, and the exact
    comparison runs on them alone (all points if anything is not finite: a NaN decides the
    minimum)."""

    def __init__(self, at: np.ndarray, clearance: float) -> None:
        self.at, self.clearance = at, clearance
        self.order = np.argsort(at[:, 0], kind="stable")
        self.xs = at[self.order, 0]
        self.finite = bool(np.isfinite(at).all()) and math.isfinite(clearance)
        self.scale = float(np.abs(self.xs).max()) if self.finite and len(self.xs) else 0.0

    def __call__(self, slots: np.ndarray, cx: float, cy: float, R: float) -> np.ndarray:
        at, clearance = self.at, self.clearance
        w = R + clearance
        if not (self.finite and len(slots) and math.isfinite(cx + cy + w) and np.isfinite(slots).all()):
            dx = at[None, :, 0] + slots[:, None, 0] - cx
            dy = at[None, :, 1] + slots[:, None, 1] - cy
            return np.hypot(dx, dy).min(axis=1) - R < clearance
        w += 1e-9 * (1.0 + abs(w) + abs(cx) + self.scale + float(np.abs(slots[:, 0]).max()))
        qx = cx - slots[:, 0]
        lo = np.searchsorted(self.xs, qx - w, "left")
        hi = np.searchsorted(self.xs, qx + w, "right")
        width = int((hi - lo).max())
        if width <= 0:
            return np.zeros(len(slots), dtype=bool)
        idx = lo[:, None] + np.arange(width)
        t = self.order[np.minimum(idx, len(self.xs) - 1)]
        dx = at[t, 0] + slots[:, None, 0] - cx
        dy = at[t, 1] + slots[:, None, 1] - cy
        h = np.where(idx < hi[:, None], np.hypot(dx, dy), np.inf)
        return h.min(axis=1) - R < clearance
