"""The sensed robots' rows (docs/model.md §8) against brute force, and the slide of the step
along them (neurodynamics.project_on_rows): every point each robot may step to keeps the
two robots apart; the slide is the closest velocity that keeps within the rows."""

from __future__ import annotations

import math

import numpy as np
from helpers import examples
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fincoop_net.core import neurodynamics as nd
from fincoop_net.core.geometry import sensed_rows

coord = st.floats(-2.0, 2.0)


@settings(max_examples=examples(200), deadline=None)
@given(coord, coord, coord, coord, st.floats(0.02, 0.3), st.integers(0, 2**31))
def test_two_robots_in_their_own_rows_never_come_closer_than_two_buffers(px, py, qx, qy, beta, seed):
    """Robot i at p keeps a_j^T x <= b_j of robot j at q; robot j the same from its side:
    any two such points are >= 2 beta apart (checked on random samples of both half-planes)."""
    d = math.hypot(qx - px, qy - py)
    assume(d > 2.0 * beta + 1e-6)  # inside the buffer: no row to check (the step rule stops it)
    ri = sensed_rows((px, py), [(qx, qy, beta)])[0]
    rj = sensed_rows((qx, qy), [(px, py, beta)])[0]
    bi_s, bj_s = ri[2], rj[2]
    rng = np.random.default_rng(seed)
    xi = rng.uniform(-4, 4, (400, 2))
    xj = rng.uniform(-4, 4, (400, 2))
    a_i, a_j = np.array(ri[:2]), np.array(rj[:2])
    b_i = a_i @ (px, py) + bi_s  # a^T x <= a^T p + s
    b_j = a_j @ (qx, qy) + bj_s
    xi = xi[xi @ a_i <= b_i]
    xj = xj[xj @ a_j <= b_j]
    assume(len(xi) and len(xj))  # both half-planes sampled
    gaps = np.linalg.norm(xi[:, None, :] - xj[None, :, :], axis=2)
    assert gaps.min() >= 2.0 * beta - 1e-9


def test_the_slack_at_the_robot_is_positive_exactly_outside_the_buffer():
    ((_, _, s),) = sensed_rows((0.0, 0.0), [(0.5, 0.0, 0.2)])
    assert s == 0.5 * 0.25 - 0.2 * 0.5 > 0
    ((_, _, s),) = sensed_rows((0.0, 0.0), [(0.3, 0.0, 0.2)])
    assert s < 0


@settings(max_examples=examples(200), deadline=None)
@given(
    st.floats(-2, 2), st.floats(-2, 2),
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.0, 0.05)), min_size=1, max_size=4),
)  # fmt: skip
def test_project_on_rows_is_feasible_and_closest(xdx, xdy, rows):
    rows = [(ax, ay, s) for ax, ay, s in rows if math.hypot(ax, ay) > 1e-3]
    assume(rows)
    step, tau = 0.01, 0.95
    vx, vy = nd.project_on_rows(xdx, xdy, rows, step, tau)
    limit = [tau * s / step for _, _, s in rows]
    for (ax, ay, _), c in zip(rows, limit, strict=True):
        assert ax * vx + ay * vy <= c + 1e-9 * (abs(c) + 1)
    # no feasible point of a dense grid around x_dot is closer
    g = np.linspace(-3, 3, 241)
    X, Y = np.meshgrid(g, g)
    ok = np.ones_like(X, dtype=bool)
    for (ax, ay, _), c in zip(rows, limit, strict=True):
        ok &= ax * X + ay * Y <= c
    assert ok[120, 120]  # v = 0 keeps within every row (each slack s >= 0): the grid is feasible
    best = ((X[ok] - xdx) ** 2 + (Y[ok] - xdy) ** 2).min()
    assert (vx - xdx) ** 2 + (vy - xdy) ** 2 <= best + 1e-9


def test_slide_past_turns_right_when_head_on():
    """Straight into a robot ahead (+x): the slide alone leaves almost nothing; the remedy
    adds a component to the right (-y), and the result still keeps within the row."""
    row = (1.0, 0.0, 1e-6)
    vx, vy = nd.slide_past(0.5, 0.0, [row], 0.01, 0.95, 0.3)
    assert vy < 0.0 and vx <= 0.95 * 1e-6 / 0.01 + 1e-12
