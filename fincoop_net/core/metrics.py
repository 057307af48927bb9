"""What we measure (docs/model.md §6), as pure functions of recorded arrays.

Shapes: positions (K, N, 2), offsets (N, 2) -- or (K, N, 2) for a formation that changes
with time (d_i(t_k) at each row) --, targets (K, 2), times (K,).
"""

from __future__ import annotations

import math

import numpy as np

SETTLE_TRACK = 0.01  # docs/model.md §6: settling means tracking error < 0.01 ...
SETTLE_CONS = 0.05  # ... and consensus error < 0.05 for the rest of the run


def tracking_error(positions: np.ndarray, offsets: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """e_track(t) = || mean_i(z_i) - U(t) ||, z_i = x_i - d_i."""
    z = positions - (offsets if offsets.ndim == 3 else offsets[None, :, :])
    return np.linalg.norm(z.mean(axis=1) - targets, axis=1)


def consensus_error(positions: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """e_cons(t) = max_i || z_i - mean_j(z_j) ||."""
    z = positions - (offsets if offsets.ndim == 3 else offsets[None, :, :])
    return np.linalg.norm(z - z.mean(axis=1, keepdims=True), axis=2).max(axis=1)


def clearances(positions: np.ndarray, obs_c: np.ndarray, obs_r: np.ndarray, radius: float) -> np.ndarray:
    """(K, N): min over obstacles of ||x_i - o_k|| - rho_k - r; +inf with no obstacles."""
    if len(obs_r) == 0:
        return np.full(positions.shape[:2], np.inf)
    d = np.linalg.norm(positions[:, :, None, :] - obs_c[None, None, :, :], axis=3)
    return (d - obs_r[None, None, :] - radius).min(axis=2)


def separation(positions: np.ndarray, radius: float) -> np.ndarray:
    """(K,): min over pairs i != j of ||x_i - x_j|| - 2r; +inf with one robot."""
    n = positions.shape[1]
    if n < 2:
        return np.full(positions.shape[0], np.inf)
    # per coordinate, without (K, pairs, 2) gathered copies (a recorder folds long runs of
    # many robots): the squares summed in norm's order, the root of each row's minimum (sqrt
    # is monotone and correctly rounded: the same number as the minimum of the roots)
    iu, ju = np.triu_indices(n, 1)
    x, y = np.ascontiguousarray(positions[..., 0]), np.ascontiguousarray(positions[..., 1])
    dx, dy = x[:, iu] - x[:, ju], y[:, iu] - y[:, ju]
    sq = dx * dx
    sq += dy * dy
    return np.sqrt(sq.min(axis=1)) - 2 * radius


def settling_index(
    e_track: np.ndarray, e_cons: np.ndarray, eps_t=SETTLE_TRACK, eps_c=SETTLE_CONS
) -> int | None:
    """First index after which both errors stay below their thresholds to the end; None if never."""
    ok = (e_track < eps_t) & (e_cons < eps_c)
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return 0 if len(bad) == 0 else int(bad[-1]) + 1


def band_crossings(e_track: np.ndarray, e_cons: np.ndarray, eps_t=SETTLE_TRACK, eps_c=SETTLE_CONS):
    """(first index in the band, indices where the swarm left it after that): the band is
    e_track < eps_t and e_cons < eps_c (docs/model.md §6); an exit is an index k whose row
    is outside the band while row k - 1 was inside. (None, []) if never in the band."""
    ok = (e_track < eps_t) & (e_cons < eps_c)
    inside = np.flatnonzero(ok)
    if len(inside) == 0:
        return None, []
    first = int(inside[0])
    exits = np.flatnonzero(ok[first:-1] & ~ok[first + 1 :]) + first + 1
    return first, [int(k) for k in exits]


def settle_bound(
    times: np.ndarray,
    targets: np.ndarray,
    offsets: np.ndarray,
    starts: np.ndarray,
    max_speed: float | None,
    headings: np.ndarray | None = None,
    max_turn_rate: float | None = None,
    reach: float = 0.0,
) -> np.ndarray | None:
    """(N,) the physical settle bound of each robot (docs/model.md §6, "Settle bound"):

        T_i = min { t_k : || U(t_k) + d_i - x_i(0) || - reach <= v_max (t_k - turn_i(t_k)) }

    the first sampled time at which robot i, driving a straight line at v_max from its start
    x_i(0), could be within ``reach`` of its slot U(t) + d_i (no obstacles, no other robots). Unicycles
    (``headings`` and ``max_turn_rate`` given) first turn onto that line, forwards or
    backwards, whichever is the smaller turn: turn_i(t) = min(|dth|, pi - |dth|) / w_max,
    dth the angle from the start heading to U(t) + d_i - x_i(0); single integrators have
    turn_i = 0. ``times`` (K,) from the run's start (times[0] is t = 0), ``targets`` (K, 2)
    U at those times. inf for a robot whose slot is out of reach at every sample (a target
    as fast as v_max, or a run too short); None without a speed limit. No method can settle
    before max_i T_i, so settling time / max_i T_i compares methods on one scale."""
    if max_speed is None or not max_speed > 0.0:
        return None
    t = np.asarray(times, dtype=float) - float(times[0])
    d = np.asarray(offsets, dtype=float)
    goals = np.asarray(targets, dtype=float)[:, None, :] + (d if d.ndim == 3 else d[None, :, :])
    gap = goals - np.asarray(starts, dtype=float)[None, :, :]  # (K, N, 2)
    dist = np.hypot(gap[..., 0], gap[..., 1])
    drive = np.broadcast_to(t[:, None], dist.shape)
    if headings is not None and max_turn_rate is not None and max_turn_rate > 0.0:
        dth = np.abs(
            np.remainder(
                np.arctan2(gap[..., 1], gap[..., 0]) - np.asarray(headings)[None, :] + np.pi, 2 * np.pi
            )
            - np.pi
        )
        turn = np.where(dist > 0.0, np.minimum(dth, np.pi - dth), 0.0) / max_turn_rate
        drive = drive - turn
    ok = dist - reach <= max_speed * np.maximum(drive, 0.0)
    first = np.argmax(ok, axis=0)
    out = t[first].astype(float)
    out[~ok.any(axis=0)] = np.inf
    return out


def lemma2_bound(grad_sum0: np.ndarray, xi2: float, kappa: float) -> float:
    """Theorem 1 + Lemma 2: T <= V(0)^(1-kappa) / (mu (1-kappa)), mu = xi2 2^kappa,
    V = 1/2 || sum_i grad L_i ||^2 at t = 0."""
    v0 = 0.5 * float(np.dot(grad_sum0, grad_sum0))
    return v0 ** (1 - kappa) / (xi2 * 2**kappa * (1 - kappa))


def finite(x: float) -> float | None:
    """JSON has no inf/nan: report them as None."""
    return float(x) if math.isfinite(x) else None


def body_centres(points: np.ndarray, headings: np.ndarray, l: float) -> np.ndarray:
    """Unicycle body centres c = p - l (cos th, sin th) of control points ``points`` (..., 2)
    at ``headings`` (...) (docs/model.md §9); l = 0 (single integrators): the points."""
    if l == 0.0:
        return points
    return points - l * np.stack([np.cos(headings), np.sin(headings)], axis=-1)
