"""The plant's range sensor (plant.sensed_by): the nearest ``most`` robots in range, ties by
robot number, in robot order -- checked against the rule written out one robot at a time."""

from __future__ import annotations

import numpy as np
from helpers import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from fincoop_net.plant import sensed_by


def _by_hand(poses: np.ndarray, sensing_range: float, most: int) -> list[list[int]]:
    out = []
    for i, (xi, yi) in enumerate(poses[:, :2].tolist()):
        inside = []
        for j, (xj, yj) in enumerate(poses[:, :2].tolist()):
            d2 = (xi - xj) ** 2 + (yi - yj) ** 2
            if j != i and d2 <= sensing_range * sensing_range:
                inside.append((d2, j))
        out.append(sorted(j for _, j in sorted(inside)[:most]))
    return out


@settings(max_examples=examples(300), deadline=None)
@given(
    st.integers(0, 40),
    st.integers(1, 30),
    st.floats(0.0, 4.0),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_sensed_by_is_the_nearest_in_range_ties_by_number(n, most, sensing_range, lattice, seed):
    rng = np.random.default_rng(seed)
    # a lattice makes many exact ties in distance; a cloud makes none
    xy = rng.integers(0, 5, size=(n, 2)).astype(float) if lattice else rng.normal(size=(n, 2))
    poses = np.c_[xy, rng.uniform(-3, 3, size=n)]
    assert sensed_by(poses, sensing_range, most) == _by_hand(poses, sensing_range, most)


def test_sensed_by_caps_a_packed_swarm():
    xy = np.array([(i % 10, i // 10) for i in range(100)], dtype=float)
    near = sensed_by(np.c_[xy, np.zeros(100)], 3.0, most=24)
    assert max(map(len, near)) == 24 and min(map(len, near)) > 0
    assert all(row == sorted(row) and i not in row for i, row in enumerate(near))
