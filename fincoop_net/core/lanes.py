"""A trail in lanes: slots on curves beside a moving target's path (docs/model.md §8).

Where no rigid formation and no single trail on the path keep every slot clear over the run,
d_i(t) = U(t + tau_i) + (w_i + delta(t + tau_i)) n(t + tau_i) - U(t): slot i rides lane w_i
(n the left normal of U'), tau_i behind or ahead of the target, with the lanes' common
sideways shift delta(s) (Shift). Deterministic, as formation.py: every process computes the
same floats from the scenario alone.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

_SQRT3_2 = math.sqrt(3.0) / 2.0

Motion = Callable[[float], tuple[Sequence[float], Sequence[float]]]  # t -> (U(t), U'(t))


@dataclass(frozen=True)
class Shift:
    """A lanes' common sideways shift delta(s) (m) along the path, s the path's time: linear
    between the knots (times s, values m), held beyond them. Every slot meets the same delta
    where it passes the same point of the path, so the lanes bend round an obstacle or along
    a wall one slot after the other and keep their order."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def __call__(self, s: float) -> float:
        ts, vs = self.times, self.values
        if s <= ts[0]:
            return vs[0]
        if s >= ts[-1]:
            return vs[-1]
        j = bisect.bisect_right(ts, s) - 1
        f = (s - ts[j]) / (ts[j + 1] - ts[j])
        return vs[j] + f * (vs[j + 1] - vs[j])


def lane_offset(
    target_motion: Motion, lag: float, lane: float, t: float, shift: Shift | None = None
) -> tuple[float, float]:
    """d_i(t) = U(t + lag_i) + (w_i + delta(t + lag_i)) n(t + lag_i) - U(t), n the unit normal
    left of the target's heading U' (``target_motion``: t -> (U(t), U'(t))): a slot on the
    curve beside the path at the lateral distance w_i = ``lane`` (plus the lanes' ``shift``
    delta there), as plain floats. ``lane`` = 0 and no shift: trail_offset's floats."""
    (ax, ay), (vx, vy) = target_motion(t + lag)
    (bx, by), _ = target_motion(t)
    if shift is not None:
        lane = lane + shift(t + lag)
    if lane == 0.0:
        return (float(ax) - float(bx), float(ay) - float(by))
    s = math.hypot(float(vx), float(vy))
    nx, ny = -float(vy) / s, float(vx) / s
    return (float(ax) + lane * nx - float(bx), float(ay) + lane * ny - float(by))


def lane_velocity(
    target_motion: Motion,
    lag: float,
    lane: float,
    t: float,
    shift: Shift | None = None,
    h: float = 1e-4,
) -> tuple[float, float]:
    """The slot's velocity U'(t + lag_i) + d/dt (w_i + delta) n (``lane_offset``'s slot): U'
    exact, the turning normal's and the shift's share by a central difference over +-``h`` s."""
    _, (vx, vy) = target_motion(t + lag)
    if shift is not None:
        (px, py), (mx, my) = (
            np.array(lane_offset(target_motion, lag, lane, x, shift)) + np.array(target_motion(x)[0])
            for x in (t + h, t - h)
        )
        return (float((px - mx) / (2 * h)), float((py - my) / (2 * h)))
    if lane == 0.0:
        return (float(vx), float(vy))

    def normal(x: float) -> tuple[float, float]:
        _, (ux, uy) = target_motion(x)
        s = math.hypot(float(ux), float(uy))
        return (-float(uy) / s, float(ux) / s)

    (px, py), (mx, my) = normal(t + lag + h), normal(t + lag - h)
    return (float(vx) + lane * (px - mx) / (2 * h), float(vy) + lane * (py - my) / (2 * h))


class LaneFit(NamedTuple):
    """fit_lanes' result: the offsets d_i(0), the lags tau_i (s), the lanes w_i (m) and the
    common sideways shift (None: none)."""

    offsets: tuple[tuple[float, float], ...]
    lags: tuple[float, ...]
    lanes: tuple[float, ...]
    shift: Shift | None


# A lane's slots move at most this share of v_max (the rest lets a robot that fell behind
# catch up); the most lanes tried; the lanes' centre moved sideways by these many lane steps;
# a lane's spacing in time stretched by these factors; the lags centred on the target, all
# behind it, all ahead of it.
LANE_SPEED_OF_VMAX = 0.6
# The same for lanes with a sideways shift (tried only where no unshifted lanes fit): bent
# round an obstacle on a curve's outside a lane runs faster than the path (|U'| (1 - w kappa)
# and the shift's own speed), which 0.6 v_max leaves no room for on a figure eight's lobes;
# 0.8 v_max still leaves a robot a fifth of its speed to catch up with.
SHIFTED_LANE_SPEED_OF_VMAX = 0.8
LANES_MAX = 6
LANE_SHIFTS = (0.0, 0.5, -0.5, 1.0, -1.0, 1.5, -1.5)
LANE_STRETCHES = (1.0, 1.3, 1.69)
LANE_WINDOWS = (0, -1, 1)
# Where no lanes at constant distances fit: their common sideways shift delta(s) along the
# path (Shift), in steps of SHIFT_STEP m up to SHIFT_MAX m either side, changing by at most
# SHIFT_SPEED_OF_VMAX v_max (one step per knot), the least total |delta| (a shortest path
# through the free (s, delta) cells).
SHIFT_STEP = 0.02
SHIFT_MAX = 1.0
SHIFT_SPEED_OF_VMAX = 0.25
# Slots of neighbouring lanes at one lag, and a staggered patch's diagonal neighbours, are a
# spacing apart by construction: compared with that share of it, not by the last bit of a
# rounding (exactly, every two-lane candidate on a straight path was refused by 1 ulp).
SPACING_TOLERANCE = 1.0 - 1e-9
# Lanes farther than this (m) from the path are not shifted (the table of free cells ends).
LANE_REACH_MAX = 4.0


class _Lanes:
    """The curves beside the target's path, C_w(t) = U(t) + (w + delta(t)) n(t), sampled on the
    grid t_g = g h, g = -G .. K - 1 + G (h the run's sample step, G = K - 1: lags up to the
    run's length either way), with per-point flags: clear of every disk and wall by
    ``clearance``, and the step to the next point slower than ``vcap``."""

    def __init__(
        self, motion, duration: float, K: int, keep_out, bounds, clearance: float, vcap: float, spacing: float
    ):
        self.K, self.G = K, K - 1
        self.spacing = spacing
        self.h = duration / (K - 1)
        grid = [motion(float(g) * self.h) for g in range(-self.G, K + self.G)]
        self.P = np.array([u for u, _ in grid], dtype=float).reshape(-1, 2)
        V = np.array([v for _, v in grid], dtype=float).reshape(-1, 2)
        speed = np.hypot(V[:, 0], V[:, 1])
        self.ok = bool(np.isfinite(self.P).all() and np.isfinite(speed).all() and speed.min() > 1e-9)
        self.N = np.stack([-V[:, 1], V[:, 0]], axis=1) / np.where(speed > 0.0, speed, 1.0)[:, None]
        self.disks = np.asarray(keep_out, dtype=float).reshape(-1, 3)
        self.bounds = bounds
        self.clearance, self.vcap = clearance, vcap
        self._cache: dict = {}
        self._shifts: dict = {}
        self._free: np.ndarray | None = None

    def _near(self, cv: np.ndarray) -> np.ndarray:
        """(..., ) points of ``cv`` (..., 2) closer than the clearance to a disk or a wall."""
        near = np.zeros(cv.shape[:-1], dtype=bool)
        for cx, cy, R in self.disks:
            near |= ~(np.hypot(cv[..., 0] - cx, cv[..., 1] - cy) - R >= self.clearance)
        if self.bounds is not None:
            lo = np.asarray(self.bounds[0], dtype=float) + self.clearance
            hi = np.asarray(self.bounds[1], dtype=float) - self.clearance
            near |= ~(np.all(cv >= lo, axis=-1) & np.all(cv <= hi, axis=-1))
        return near

    def curve(self, w: float, shift: Shift | None = None) -> tuple:
        """(C_w; cumulative counts of its points too near a disk or wall, and of its steps
        faster than vcap; its least speed over the run), with the lanes' ``shift``."""
        key = (w, shift)
        if key not in self._cache:
            side = np.full(len(self.P), w)
            if shift is not None:
                t = (np.arange(len(self.P)) - self.G) * self.h
                side = side + np.interp(t, shift.times, shift.values)
            cv = self.P + side[:, None] * self.N
            step = np.hypot(*np.diff(cv, axis=0).T) / self.h
            fast = ~(step <= self.vcap)
            run = step[self.G : self.G + self.K - 1]
            cum = lambda b: np.concatenate([[0], np.cumsum(b)])  # noqa: E731
            self._cache[key] = (cv, cum(self._near(cv)), cum(fast), float(run.min()))
        return self._cache[key]

    def clear(self, w: float, a: int, shift: Shift | None = None) -> bool:
        """Does the slot of lane w and lag a h keep clear, and slow enough, over the whole run?"""
        if abs(a) > self.G:
            return False
        _, near, fast, _ = self.curve(w, shift)
        first = self.G + a
        return bool(near[first + self.K] == near[first] and fast[first + self.K - 1] == fast[first])

    def slots(self, lanes: Sequence[float], lags: Sequence[int], shift: Shift | None = None) -> np.ndarray:
        """(K, n, 2) the slots' positions at the run's samples."""
        k = np.arange(self.K)
        return np.stack(
            [self.curve(w, shift)[0][self.G + a + k] for w, a in zip(lanes, lags, strict=True)], axis=1
        )

    def shift(self, ws: Sequence[float], lags: Sequence[int], vmax: float) -> Shift | None:
        """The lanes' common sideways shift delta(s) for lanes ``ws`` over the stretch of path
        the slots of lags ``lags`` pass in the run: knots every ``stride`` samples, where
        delta may change by one SHIFT_STEP (at SHIFT_SPEED_OF_VMAX ``vmax``); at each knot
        only the shifts that keep every lane clear over the samples to either neighbouring
        knot; the least sum of |delta| over the knots (dynamic programming, ties to the
        lower shift). None if no shift keeps clear somewhere, or delta = 0 does everywhere."""
        first, last = self.G + min(lags), self.G + max(lags) + self.K - 1
        key = (tuple(sorted(set(ws))), first, last)
        if key in self._shifts:
            return self._shifts[key]
        eps = SHIFT_STEP
        stride = max(1, math.ceil(eps / (SHIFT_SPEED_OF_VMAX * vmax * self.h)))
        n_shift = int(round(SHIFT_MAX / eps))
        if self._free is None:  # free[u, g]: the point u eps beside the path at sample g is clear
            widest = min((0.5 * LANES_MAX + max(map(abs, LANE_SHIFTS))) * self.spacing, LANE_REACH_MAX)
            reach = n_shift + int(math.ceil(widest / eps)) + 2
            self._reach = reach
            u = np.arange(-reach, reach + 1) * eps
            self._free = ~self._near(self.P[None, :, :] + u[:, None, None] * self.N[None, :, :])
        reach = self._reach
        states = np.arange(-n_shift, n_shift + 1)
        ok = np.ones((len(states), last - first + 1), dtype=bool)
        for w in key[0]:
            j = int(round(w / eps)) + states + reach
            if j.min() < 0 or j.max() >= self._free.shape[0]:
                return None
            ok &= self._free[j, first : last + 1]
        knots = list(range(0, last - first + 1, stride))
        if knots[-1] != last - first:
            knots.append(last - first)
        bad = np.concatenate([np.zeros((len(states), 1), dtype=int), np.cumsum(~ok, axis=1)], axis=1)
        cost = np.abs(states).astype(float)
        best = prev = None
        choice = []
        for k, m in enumerate(knots):  # knot k is feasible where the cells to both neighbours are
            a = knots[k - 1] if k else m
            b = knots[k + 1] if k + 1 < len(knots) else m
            feasible = bad[:, b + 1] - bad[:, a] == 0
            here = np.where(feasible, cost, np.inf)
            if prev is None:
                best = here
            else:
                # from the same shift, one step lower or one higher (ties: same, lower, higher)
                cand = np.stack([prev, np.r_[np.inf, prev[:-1]], np.r_[prev[1:], np.inf]])
                pick = np.argmin(cand, axis=0)
                choice.append(pick)
                best = here + cand[pick, np.arange(len(states))]
            if not np.isfinite(best).any():
                self._shifts[key] = None
                return None
            prev = best
        i = int(np.argmin(best))
        path = [i]
        for pick in reversed(choice):
            i = i - (pick[i] == 1) + (pick[i] == 2)
            path.append(i)
        values = tuple(float(states[i] * eps) for i in reversed(path))
        out = None
        if any(values):
            times = tuple(float((first + m - self.G) * self.h) for m in knots)
            out = Shift(times, values)
        self._shifts[key] = out
        return out


def _lane_candidates(n: int, spacing: float, lanes: _Lanes):
    """(lanes w_i, lag indices a_i) of the trails in lanes tried, in a fixed order: 1 to
    LANES_MAX lanes a spacing apart (or sqrt(3)/2 spacing, every other lane staggered by
    half a slot: a hexagonal patch along the path), their centre moved by LANE_SHIFTS, each
    lane's slots a spacing apart along it in time (its least speed; stretched by
    LANE_STRETCHES), centred on the target, behind or ahead of it."""
    for count in range(1, min(n, LANES_MAX) + 1):
        base, extra = divmod(n, count)
        mid = 0.5 * (count - 1)
        fuller = sorted(range(count), key=lambda k: (abs(k - mid), k))[:extra]
        per = [base + (k in fuller) for k in range(count)]
        M = max(per)
        for step, stagger in ((spacing, 0.0), (_SQRT3_2 * spacing, 0.5)):
            if count == 1 and stagger:
                continue
            for shift in LANE_SHIFTS:
                ws = [float((k - mid + shift) * step) for k in range(count)]
                speeds = [lanes.curve(w)[3] for w in ws]
                if not min(speeds) > 1e-9:
                    continue
                for stretch in LANE_STRETCHES:
                    das = [math.ceil(stretch * 1.05 * spacing / (v * lanes.h)) for v in speeds]
                    for window in LANE_WINDOWS:
                        out_w: list[float] = []
                        out_a: list[int] = []
                        for k in range(count):
                            st = stagger * (k % 2) - 0.5 * stagger if count > 1 else 0.0
                            move = window * int(round(0.5 * (M - 1) * das[k]))
                            for j in range(per[k]):
                                pos = j + 0.5 * (M - per[k]) - 0.5 * (M - 1) + st
                                out_w.append(ws[k])
                                out_a.append(int(round(pos * das[k])) + move)
                        yield out_w, out_a


def _loop_period(lanes: _Lanes, spacing: float) -> int | None:
    """The closed path's period in whole samples: the least lag a, once the path has moved
    a spacing away from itself (max_g |U(t_g + a h) - U(t_g)| > spacing), at which it is back
    within one sample's step at every sampled t (a circle, a figure eight); None if it never
    comes back within twice the run (a line, waypoints)."""
    P = lanes.P
    step = float(np.hypot(*np.diff(P, axis=0).T).max())
    away = False
    for a in range(1, 2 * lanes.G + 1):
        d = P[a:] - P[:-a]
        far = float(np.hypot(d[:, 0], d[:, 1]).max())
        if far > spacing:
            away = True
        elif away and far <= step:
            return a
    return None


def _loop_candidates(n: int, spacing: float, lanes: _Lanes):
    """(lanes w_i, lag indices a_i) spread evenly in time round a closed path: 1 to LANES_MAX
    lanes as _lane_candidates, lane k's slots a period / per_k apart (every other lane
    staggered by half of that), centred on the target. A lane's slots spaced at its least
    speed crowd a figure eight's lobe (the path is faster elsewhere) and, with enough of them,
    meet themselves at the crossing; spread over the whole loop they take the least room there
    is, and slots of one lane still follow each other on one curve."""
    period = _loop_period(lanes, spacing)
    if period is None:
        return
    for count in range(1, min(n, LANES_MAX) + 1):
        base, extra = divmod(n, count)
        mid = 0.5 * (count - 1)
        fuller = sorted(range(count), key=lambda k: (abs(k - mid), k))[:extra]
        per = [base + (k in fuller) for k in range(count)]
        for step, stagger in ((spacing, 0.0), (_SQRT3_2 * spacing, 0.5)):
            if count == 1 and stagger:
                continue
            for shift in LANE_SHIFTS:
                out_w: list[float] = []
                out_a: list[int] = []
                for k in range(count):
                    w = float((k - mid + shift) * step)
                    gap = period / per[k]
                    st = stagger * (k % 2) - 0.5 * stagger if count > 1 else 0.0
                    for j in range(per[k]):
                        out_w.append(w)
                        out_a.append(int(round((j - 0.5 * (per[k] - 1) + st) * gap)))
                yield out_w, out_a


def fit_lanes(
    n, spacing, motion, duration, K, keep_out, bounds, clearance, vmax, cost, how
) -> LaneFit | None:
    """A trail in lanes (formation.fit_formation): of the candidates (_lane_candidates, then on
    a closed path _loop_candidates) whose every slot U(t + tau_i) + w_i n(t + tau_i) stays
    ``clearance`` from every disk and wall and slower than LANE_SPEED_OF_VMAX ``vmax`` at
    every sample of the run, and whose slots are at least ``spacing`` apart at every sample
    (up to SPACING_TOLERANCE; lanes beside a path that crosses itself pass the crossing one at
    a time), the one of least settle bound T* (ties: the first tried), assigned as ``how``.
    If none: the same with the lanes' common sideways shift delta(s) (_Lanes.shift) that
    keeps them clear, slower than SHIFTED_LANE_SPEED_OF_VMAX ``vmax``. None if none fits
    either way."""
    if K < 2 or not spacing < LANE_REACH_MAX:  # slots that far apart: no lanes to fit
        return None
    lanes = _Lanes(motion, duration, K, keep_out, bounds, clearance, LANE_SPEED_OF_VMAX * vmax, spacing)
    if not lanes.ok:
        return None
    iu, ju = np.triu_indices(n, 1)
    best = None
    for shifted in (False, True):
        if shifted:  # lanes bent round an obstacle move faster where they bend outwards
            lanes = _Lanes(
                motion, duration, K, keep_out, bounds, clearance, SHIFTED_LANE_SPEED_OF_VMAX * vmax, spacing
            )
        candidates = itertools.chain(_lane_candidates(n, spacing, lanes), _loop_candidates(n, spacing, lanes))
        for ws, lags in candidates:
            if any(abs(a) > lanes.G for a in lags):
                continue
            shift = lanes.shift(ws, lags, vmax) if shifted else None
            if shifted and shift is None:
                continue
            if not all(lanes.clear(w, a, shift) for w, a in zip(ws, lags, strict=True)):
                continue
            q = lanes.slots(ws, lags, shift)
            diff = q[:, iu] - q[:, ju]
            if len(iu) and not np.hypot(diff[..., 0], diff[..., 1]).min() >= spacing * SPACING_TOLERANCE:
                continue
            d = q - lanes.P[lanes.G : lanes.G + K][:, None, :]
            T, cols = cost.bottleneck(d, how)
            if best is None or best[0] > T:
                best = (T, ws, lags, cols, shift)
        if best is not None:
            break
    if best is None:
        return None
    _, ws, lags, cols, shift = best
    lag = tuple(float(lags[c]) * lanes.h for c in cols)
    lane = tuple(ws[c] for c in cols)
    offs = tuple(lane_offset(motion, x, w, 0.0, shift) for x, w in zip(lag, lane, strict=True))
    return LaneFit(offs, lag, lane, shift)
