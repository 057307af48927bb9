"""Arriving (docs/model.md §6, "Settle bound"): how soon a swarm could be on its slots.

The settle bound is a property of the scenario alone (starts, headings, offsets, target,
speed and turn limits), computed on the clock's tick grid t_k = k / rate, so every mode
and every method is judged against the same number.
"""

from __future__ import annotations

import math

import numpy as np

from fincoop_net.core import bodies, metrics


def tick_targets(scn, first: int = 0, last: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(times, U(t_k)) on the scenario's tick grid t_k = k / rate, k = first..last (default
    0..ticks)."""
    k = np.arange(first, (scn.ticks if last is None else last) + 1)
    times = k / scn.rate
    targets = np.array([scn.target.at(float(t))[0] for t in times], dtype=float).reshape(-1, 2)
    return times, targets


# settle_bounds scans the tick grid from t = 0 in blocks that double: T_i is the first tick
# that qualifies, so a block that has every robot's is the last needed. The cost follows the
# bound, not the run's length (a summary of a 100 kHz run must not evaluate millions of ticks).
FIRST_BLOCK_TICKS = 1024


def control_starts(scn) -> np.ndarray:
    """(N, 2) the points the law steers at t = 0: a unicycle's control point l ahead of its
    body centre (docs/model.md §9), a single integrator's centre."""
    starts = np.asarray(scn.initial, dtype=float).reshape(-1, 2)
    if scn.kinematics != "unicycle":
        return starts
    return np.array(
        [
            bodies.control_point(tuple(c), float(th), float(scn.control_offset))
            for c, th in zip(starts, scn.headings, strict=True)
        ]
    ).reshape(-1, 2)


# How far from its slot a robot of a settled swarm can be: ||x_i - (U + d_i)|| <=
# ||z_i - mean z|| + ||mean z - U|| < SETTLE_CONS + SETTLE_TRACK (docs/model.md §6).
SETTLED_REACH = metrics.SETTLE_TRACK + metrics.SETTLE_CONS


def offsets_at(scn, times: np.ndarray) -> np.ndarray:
    """The offsets d_i at ``times`` that every error and the settle bound is measured
    against: (N, 2) for a rigid formation, (K, N, 2) for one trailing along the target's path
    (d_i(t) = U(t + tau_i) - U(t), core/formation.py). A synchronized approach's slots
    (core/approach.py) are the law's way there, not where the swarm settles: not these."""
    D = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
    if scn.formation_kind != "trail":
        return D
    from fincoop_net.core.formation import trail_offset

    def U(t: float):
        return scn.target.at(t)[0]

    t = np.asarray(times, dtype=float).reshape(-1)
    if scn.formation_lanes:  # a trail in lanes, beside the path (lanes.lane_offset)
        from fincoop_net.core.lanes import lane_offset

        pairs = tuple(zip(scn.formation_lags, scn.formation_lanes, strict=True))
        at, sh = scn.target.at, scn.formation_shift
        return np.array(
            [[lane_offset(at, lag, w, float(x), sh) for lag, w in pairs] for x in t],
            dtype=float,
        ).reshape(len(t), len(D), 2)
    return np.array(
        [[trail_offset(U, lag, float(x)) for lag in scn.formation_lags] for x in t], dtype=float
    ).reshape(len(t), len(D), 2)


def settle_bounds(scn) -> np.ndarray | None:
    """(N,) metrics.settle_bound of each robot of ``scn`` for its offsets d_i, over the run
    (inf: out of reach within it); None without ``robots.max_speed``. A robot counts as
    arrived within SETTLED_REACH of its slot, as the settling thresholds allow: so no run
    settles before the bound."""
    unicycle = scn.kinematics == "unicycle"
    offsets = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
    trail = scn.formation_kind == "trail"
    starts = control_starts(scn)
    headings = np.asarray(scn.headings, dtype=float) if unicycle else None
    turn = scn.max_turn_rate if unicycle else None
    out = None
    t0, u0 = tick_targets(scn, 0, 0)
    first, size = 0, FIRST_BLOCK_TICKS
    while first <= scn.ticks:
        last = min(scn.ticks, first + size - 1)
        times, targets = tick_targets(scn, first, last)
        if first > 0:  # t = 0 leads every block: settle_bound's times are from the start
            times, targets = np.concatenate([t0, times]), np.concatenate([u0, targets])
        d = offsets_at(scn, times) if trail else offsets
        block = metrics.settle_bound(
            times, targets, d, starts, scn.params.max_speed, headings, turn, SETTLED_REACH
        )
        if block is None:
            return None
        out = block if out is None else np.where(np.isfinite(out), out, block)
        if np.isfinite(out).all():
            break
        first, size = last + 1, 2 * size
    return out


def settle_figures(scn, settling_time: float | None) -> dict[str, float | None]:
    """summary.json's ``settle_bound_s`` (the swarm's bound, max_i T_i; null without a
    speed limit or when a slot is out of reach within the run) and ``settle_ratio``
    (settling time / bound; null when either is)."""
    per = settle_bounds(scn)
    bound = None if per is None or not len(per) else float(per.max())
    if bound is not None and not math.isfinite(bound):
        bound = None
    ratio = None
    if bound is not None and settling_time is not None:
        ratio = settling_time / bound if bound > 0.0 else (1.0 if settling_time == 0.0 else math.inf)
    return {"settle_bound_s": bound, "settle_ratio": ratio}


def slot_clearance(scn, samples: int = 1001) -> tuple[float, str, float] | None:
    """The least clearance of the slot paths U(t) + d_i over the run (docs/model.md §8,
    "Slots clear of obstacles"): min over sampled t, robots i and obstacles k of
    ||U(t) + d_i - o_k|| - rho_k - r_eff, and of the walls' distance - r_eff, with r_eff the
    radius the law protects (a unicycle's r + l + margin). (clearance m, what it is nearest
    to, t s); < 0: a slot its robot cannot hold there. None with no obstacles and no walls."""
    r_eff = scn.body_model.r_eff
    times = np.linspace(0.0, float(scn.duration), samples)
    U = np.array([scn.target.at(float(t))[0] for t in times], dtype=float)
    d = offsets_at(scn, times)
    slots = U[:, None, :] + (d if d.ndim == 3 else d[None, :, :])  # (K, N, 2)
    best: tuple[float, str, float] | None = None
    for k, o in enumerate(scn.obstacles):
        g = np.hypot(slots[..., 0] - o.center[0], slots[..., 1] - o.center[1]) - o.radius - r_eff
        j = np.unravel_index(int(np.argmin(g)), g.shape)
        if best is None or g[j] < best[0]:
            best = (float(g[j]), f"obstacle {k}", float(times[j[0]]))
    (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
    walls = np.stack([slots[..., 0] - x0, x1 - slots[..., 0], slots[..., 1] - y0, y1 - slots[..., 1]]) - r_eff
    j = np.unravel_index(int(np.argmin(walls)), walls.shape)
    if best is None or walls[j] < best[0]:
        best = (float(walls[j]), "a wall", float(times[j[1]]))
    return best


def formation_line(scn) -> str:
    """``fincoop validate``'s line on the formation: who chose it, its mean offset (the
    swarm's centroid is U(t) plus this), the least clearance of its slot paths."""
    d = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
    kind = "automatic" if scn.formation_auto else ("given" if d.any() else "none (d_i = 0)")
    mean = d.mean(axis=0) if len(d) else np.zeros(2)
    mx, my = (0.0 if abs(v) < 5e-7 else float(v) for v in mean)  # no "-0.000" for a rounding
    trail = scn.formation_kind == "trail"
    shape = "a trail along the target's path (d_i(t) = U(t + tau_i) - U(t))" if trail else "rigid"
    if trail and scn.formation_lanes:
        k = len(set(scn.formation_lanes))
        shape = (
            f"a trail in {k} lane{'s' if k > 1 else ''} beside the target's path "
            "(d_i(t) = U(t + tau_i) + w_i n(t + tau_i) - U(t))"
        )
        if scn.formation_shift is not None:
            top = max(abs(v) for v in scn.formation_shift.values)
            shape += f" with a sideways shift along the path of up to {top:.2f} m"
    if scn.approach_plan is not None:
        at = scn.approach_plan.arrival
        shape += f", approached in sync (every slot from its robot, all there at {at:.2f} s)"
    line = f"formation: {kind}, {shape}, mean offset ({mx:.3f}, {my:.3f}) m"
    clear = slot_clearance(scn) if scn.body == "disk" else None
    if clear is not None:
        c, near, t = clear
        line += f", least slot clearance over the run {c:.3f} m ({near}, t = {t:.1f} s)"
    return line
