"""core/formation.py: automatic formation offsets for disk bodies (docs/model.md §8)."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np
import pytest
from helpers import examples
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fincoop_net.core.formation import assign, auto_formation, packing

spacings = st.floats(1e-3, 1e3)


def min_pairwise(p: np.ndarray) -> float:
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    d[np.diag_indices(len(p))] = np.inf
    return float(d.min())


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(2, 80), spacings)
def test_packing_keeps_spacing(n, s):
    p = packing(n, s)
    assert p.shape == (n, 2)
    assert min_pairwise(p) >= s * (1.0 - 1e-12)


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(1, 120), spacings)
def test_packing_mean_is_zero(n, s):
    p = packing(n, s)
    assert np.all(np.abs(p.mean(axis=0)) <= 1e-12 * max(1.0, s))


@pytest.mark.parametrize("n", range(1, 100))
def test_packing_mean_is_zero_unit_spacing(n):
    assert np.all(np.abs(packing(n, 1.0).mean(axis=0)) <= 1e-12)


def test_small_packings_are_compact():
    assert np.array_equal(packing(1, 0.7), np.zeros((1, 2)))
    two = packing(2, 0.7)
    assert math.dist(*two) == pytest.approx(0.7, rel=1e-14)
    # n = 3: an equilateral triangle of side s (not three points on a line)
    three = packing(3, 0.7)
    for a, b in itertools.combinations(three, 2):
        assert math.dist(a, b) == pytest.approx(0.7, rel=1e-14)


@pytest.mark.parametrize(("n", "shells"), [(7, 1), (19, 2), (37, 3)])
def test_full_hexagons(n, shells):
    """Without the access rule n = 7, 19, 37 are the centred hexagons: one point at 0, max
    radius `shells` spacings."""
    s = 0.3
    p = packing(n, s, accessible=False)
    r = np.linalg.norm(p, axis=1)
    assert r.max() == pytest.approx(shells * s, rel=1e-12)
    assert np.sum(r < 1e-12) == 1
    if n == 7:
        np.testing.assert_allclose(np.sort(r)[1:], s, rtol=1e-12)
        ang = np.sort(np.mod(np.arctan2(p[1:, 1], p[1:, 0]), 2 * np.pi))
        np.testing.assert_allclose(np.diff(ang), np.pi / 3, atol=1e-12)


@pytest.mark.parametrize("n", range(1, 40))
def test_packing_is_the_nearest_lattice_points(n):
    """Compactness for every n: no lattice point left out is nearer to the lattice centre
    than a chosen one (the chosen set is a prefix of the lattice sorted by norm)."""
    s = 1.0
    p = packing(n, s)
    # undo the shift: the lattice centre is the chosen point that becomes 0 for n = 1, i.e.
    # the first point in the output order
    q = p - p[0]
    norms = np.linalg.norm(q, axis=1)
    big = packing(200, s)
    lattice = np.linalg.norm(big - big[0], axis=1)
    assert norms.max() <= np.sort(lattice)[n - 1] + 1e-9


def test_packing_is_deterministic_in_process_and_across_processes():
    a = packing(23, 0.37)
    assert np.array_equal(a, packing(23, 0.37))
    code = (
        "from fincoop_net.core.formation import packing;"
        "print(','.join(float(x).hex() for x in packing(23, 0.37).ravel()))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ",".join(float(x).hex() for x in a.ravel())


def test_packing_rejects_bad_input():
    with pytest.raises(ValueError):
        packing(-1, 1.0)
    with pytest.raises(ValueError):
        packing(3, -1.0)
    with pytest.raises(ValueError):
        packing(3, math.nan)
    assert packing(0, 1.0).shape == (0, 2)


def total_cost(assigned: np.ndarray, starts: np.ndarray, target0) -> float:
    return float(np.sum((starts - (np.asarray(target0) + assigned)) ** 2))


@settings(max_examples=examples(60), deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_assign_is_optimal_against_brute_force(n, seed):
    rng = np.random.default_rng(seed)
    slots = packing(n, float(rng.uniform(0.1, 1.0)))
    starts = rng.uniform(-3.0, 3.0, (n, 2))
    target0 = rng.uniform(-2.0, 2.0, 2)
    got = assign(slots, starts, target0)
    # a permutation of the slots' rows
    assert sorted(map(tuple, got)) == sorted(map(tuple, slots))
    best = min(total_cost(slots[list(perm)], starts, target0) for perm in itertools.permutations(range(n)))
    assert total_cost(got, starts, target0) <= best * (1.0 + 1e-12) + 1e-12


def test_assign_puts_each_robot_on_its_own_slot():
    """Robots already sitting on the shifted slots (in shuffled order) keep them."""
    slots = packing(7, 0.5)
    target0 = np.array([1.0, -2.0])
    perm = np.array([3, 0, 6, 1, 5, 2, 4])
    starts = target0 + slots[perm]
    np.testing.assert_array_equal(assign(slots, starts, target0), slots[perm])


def test_assign_is_deterministic_with_ties():
    """A symmetric start (all robots on the target) has many optimal assignments: the
    same one is returned every time."""
    slots = packing(7, 0.5)
    starts = np.zeros((7, 2))
    a = assign(slots, starts, (0.0, 0.0))
    for _ in range(5):
        assert np.array_equal(assign(slots, starts, (0.0, 0.0)), a)


def test_assign_rejects_mismatched_sizes():
    with pytest.raises(ValueError):
        assign(packing(3, 1.0), np.zeros((4, 2)), (0.0, 0.0))


def test_auto_formation_single_robot():
    assert auto_formation(1, 0.1, [(5.0, 5.0)], (0.0, 0.0)) == ((0.0, 0.0),)


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(2, 12), st.floats(0.01, 1.0), st.integers(0, 2**32 - 1))
def test_auto_formation_spacing_mean_and_types(n, r, seed):
    rng = np.random.default_rng(seed)
    starts = rng.uniform(-5.0, 5.0, (n, 2))
    target0 = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)))
    d = auto_formation(n, r, starts, target0)
    assert isinstance(d, tuple) and len(d) == n
    assert all(type(x) is float for off in d for x in off)
    p = np.array(d)
    assert min_pairwise(p) >= 2.5 * r * (1.0 - 1e-12)  # default margin r / 2
    assert np.all(np.abs(p.mean(axis=0)) <= 1e-12)
    assert sorted(d) == sorted(map(tuple, packing(n, 2.5 * r).tolist()))
    assert auto_formation(n, r, starts.tolist(), target0) == d


def test_auto_formation_margin():
    d = np.array(auto_formation(3, 0.1, np.zeros((3, 2)), (0.0, 0.0), margin=0.3))
    assert min_pairwise(d) == pytest.approx(0.5, rel=1e-12)
    with pytest.raises(ValueError):
        auto_formation(3, 0.1, np.zeros((3, 2)), (0.0, 0.0), margin=-0.1)
    with pytest.raises(ValueError):
        auto_formation(3, 0.1, np.zeros((2, 2)), (0.0, 0.0))


def _free_neighbours_reach_out(p: np.ndarray, s: float) -> bool:
    """Independently of the lattice indices: every slot has a free lattice neighbour (a
    point s away at a multiple of 60 degrees from a slot lattice direction) from which free
    neighbours lead farther than every slot from the centre."""
    # the lattice directions: the slots lie on a lattice through p[0] with spacing s
    dirs = [(s * math.cos(a), s * math.sin(a)) for a in np.arange(6) * math.pi / 3]
    key = lambda x: (round(x[0] / s * 8), round(x[1] / s * 8))  # noqa: E731
    taken = {key(x) for x in p}
    far = np.linalg.norm(p, axis=1).max() + 1.5 * s
    out_cache: dict = {}

    def reaches_out(start) -> bool:
        k0 = key(start)
        if k0 in out_cache:
            return out_cache[k0]
        seen, todo = {k0}, [start]
        ok = False
        while todo and not ok:
            x = todo.pop()
            if math.hypot(*x) > far:
                ok = True
                break
            for dx, dy in dirs:
                y = (x[0] + dx, x[1] + dy)
                ky = key(y)
                if ky not in taken and ky not in seen:
                    seen.add(ky)
                    todo.append(y)
        for kk in seen:
            out_cache[kk] = ok
        return ok

    for x in p:
        free = [(x[0] + dx, x[1] + dy) for dx, dy in dirs if key((x[0] + dx, x[1] + dy)) not in taken]
        if not any(reaches_out(y) for y in free):
            return False
    return True


@pytest.mark.parametrize("n", range(1, 61))
def test_every_slot_can_be_reached_after_the_others(n):
    """The access rule: a robot whose slot is still empty when every other slot is taken can
    get in (a free lattice neighbour connected to the outside) -- not so for the plain
    nearest points (n = 7: the centre of the full hexagon; the ring12 stress layout stalled
    on it)."""
    s = 1.0
    assert _free_neighbours_reach_out(packing(n, s), s)
    if n == 7:
        assert not _free_neighbours_reach_out(packing(n, s, accessible=False), s)


def test_the_access_rule_keeps_packings_compact():
    """Skipping enclosed points spreads a packing a little: by about one lattice ring at most
    (the channels to the inner slots)."""
    for n in range(1, 61):
        r_acc = np.linalg.norm(packing(n, 1.0), axis=1).max()
        r_plain = np.linalg.norm(packing(n, 1.0, accessible=False), axis=1).max()
        assert r_acc <= r_plain + 1.25, (n, r_acc, r_plain)


# ---------------------------------------------------------------- slots clear of obstacles


@settings(max_examples=examples(40), deadline=None)
@given(
    st.integers(2, 30), st.floats(0.05, 0.3), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(0.1, 0.6)
)
@example(2, 0.0546875, 0.0, 0.0, 0.5)  # the target deep inside the disk: 64 rounds were too few
def test_static_slots_keep_clear_of_a_keep_out_disk(n, r, cx, cy, R):
    """Every slot target0 + d_i is at least radius + margin from the disk's edge, and the
    packing is still one: spacing kept, mean 0."""
    margin = 0.5 * r
    starts = [(3.0 + 2.5 * r * i, -3.0) for i in range(n)]
    d = np.array(auto_formation(n, r, starts, (0.0, 0.0), margin, keep_out=((cx, cy, R),)))
    gap = np.hypot(d[:, 0] - cx, d[:, 1] - cy) - R
    assert gap.min() >= r + margin - 1e-9, gap.min()
    assert min_pairwise(d) >= 2 * r + margin - 1e-9
    assert np.abs(d.mean(axis=0)).max() <= 1e-9


def test_keep_out_changes_nothing_where_no_slot_is_blocked():
    starts = [(-2.0 + 0.5 * i, -2.0) for i in range(9)]
    plain = auto_formation(9, 0.1, starts, (0.3, 0.2), 0.05)
    far = auto_formation(
        9, 0.1, starts, (0.3, 0.2), 0.05, keep_out=((5.0, 5.0, 0.5),), bounds=((-9, -9), (9, 9))
    )
    assert far == plain


def test_static_slots_keep_off_the_walls():
    starts = [(0.5 * i, 1.0) for i in range(7)]
    lo, hi = (-0.35, -3.0), (3.0, 3.0)  # a wall just left of the target
    d = np.array(auto_formation(7, 0.1, starts, (0.0, 0.0), 0.05, bounds=(lo, hi)))
    assert (d[:, 0] - lo[0]).min() >= 0.15 - 1e-9, d
    plain = np.array(auto_formation(7, 0.1, starts, (0.0, 0.0), 0.05))
    assert (plain[:, 0] - lo[0]).min() < 0.15  # the plain packing would have put one there


STATIC_BESIDE_AN_OBSTACLE = """
name = "static-beside-an-obstacle"
duration = 6.0
rate = 20.0
[robots]
radius = 0.2
initial = [[-2.401, -2.415], [-1.567, -2.424], [-0.84, -2.433], [0.006, -2.363], [0.804, -2.446],
           [1.575, -2.44], [-2.419, -1.617], [-1.559, -1.602], [-0.768, -1.57], [-0.038, -1.637],
           [0.844, -1.65]]
graph = "complete"
[target]
kind = "static"
point = [-0.21, 0.27]
[workspace]
min = [-3.0, -3.0]
max = [3.0, 3.0]
[[obstacles]]
center = [1.95, -0.51]
radius = 0.2
[[obstacles]]
center = [-1.20, -0.53]
radius = 0.2
"""


def test_a_static_target_beside_an_obstacle_settles():
    """Eleven robots of radius 0.2 around a static target 1.3 m from an obstacle: the plain
    packing put a slot on the obstacle (its robot never got there: the run never settled);
    with the obstacle kept out every robot reaches its slot, touching nothing."""
    import tomllib

    from fincoop_net.core.formation import packing as plain_packing
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(tomllib.loads(STATIC_BESIDE_AN_OBSTACLE), "static-beside-an-obstacle.toml")
    assert scn.warnings == ()  # no slot within a radius of an obstacle
    spacing = min_pairwise(np.array(scn.formation))
    slots = plain_packing(scn.n, spacing) + np.array(scn.target.at(0.0)[0])
    o = scn.obstacles[1]
    assert (np.hypot(*(slots - o.center).T) < o.radius).any()  # the plain packing: one on it
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 4.0, sm["settling_time_s"]
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}


def test_moving_slots_keep_clear_of_a_disk_along_the_whole_path():
    """A line target: every slot's path U(t) + d_i stays radius + margin from the disk's
    edge at every sampled t, where the plain packing's path runs through it."""
    r, margin = 0.1, 0.05
    path = np.stack([np.linspace(-2.0, 2.0, 401), np.zeros(401)], axis=1)
    disk = (0.0, 0.3, 0.15)
    starts = [(-2.0 + 0.3 * i, -1.5) for i in range(9)]
    plain = np.array(auto_formation(9, r, starts, path[0], margin))
    d = np.array(auto_formation(9, r, starts, path[0], margin, keep_out=(disk,), path=path))

    def gap(slots):
        q = path[None, :, :] + slots[:, None, :]
        return (np.hypot(q[..., 0] - disk[0], q[..., 1] - disk[1]) - disk[2]).min()

    assert gap(plain) < r  # the plain packing's paths run through the disk
    assert gap(d) >= r + margin - 1e-9, gap(d)
    assert min_pairwise(d) >= 2 * r + margin - 1e-9 and np.abs(d.mean(axis=0)).max() <= 1e-9


def test_no_clear_packing_falls_back_to_the_plain_one():
    """A disk on the whole neighbourhood of the path: no packing keeps clear, so the plain one
    (the loader then warns), not a half-skipped one."""
    starts = [(-2.0 + 0.5 * i, -2.0) for i in range(5)]
    plain = auto_formation(5, 0.1, starts, (0.0, 0.0), 0.05)
    walled = auto_formation(5, 0.1, starts, (0.0, 0.0), 0.05, bounds=((-0.1, -0.1), (0.1, 0.1)))
    assert walled == plain


CIRCLE_PAST_AN_OBSTACLE = """
name = "circle-past-an-obstacle"
duration = 60.0
rate = 20.0
[robots]
radius = 0.2
initial = [[-3.449, -2.865], [-2.601, -2.893], [-1.813, -2.882], [-1.03, -2.933]]
graph = "path"
[target]
kind = "circle"
center = [-0.5, 0.16]
radius = 1.0
omega = 0.1
[workspace]
min = [-4.0, -4.0]
max = [4.0, 4.0]
[[obstacles]]
center = [-1.16, -0.76]
radius = 0.2
"""


def test_a_circle_target_whose_plain_slot_sweeps_an_obstacle_settles_early():
    """Four robots on a circle target whose plain packing sends one slot through the obstacle
    once a lap (the run settled only after it had passed, at 48.9 s): with the slots' paths
    kept clear, it settles in seconds, touching nothing, and the loader has nothing to say."""
    import tomllib

    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(tomllib.loads(CIRCLE_PAST_AN_OBSTACLE), "circle-past-an-obstacle.toml")
    assert scn.warnings == ()
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 10.0, sm["settling_time_s"]
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}


def test_a_target_path_that_cannot_be_evaluated_is_the_loaders_error_not_a_crash():
    """The formation samples the target's path over the run; a path that cannot be evaluated
    (cos of an overflowed angle) is reported by the loader, naming the key, as before."""
    import tomllib

    from fincoop_net.scenario import ScenarioError, from_dict

    text = CIRCLE_PAST_AN_OBSTACLE.replace("omega = 0.1", "omega = 1e307")
    with pytest.raises(ScenarioError, match="target: path cannot be evaluated"):
        from_dict(tomllib.loads(text), "overflowing-circle.toml")


@pytest.mark.parametrize("seed", range(6))
def test_bottleneck_assignment_is_optimal_against_brute_force(seed):
    """Least max_i T[i, pi(i)] over every permutation; among those, the least sum of squares."""
    from fincoop_net.core.formation import bottleneck_assignment

    rng = np.random.default_rng(seed)
    n = 5
    t = np.round(rng.uniform(0, 4, (n, n)), 1)  # rounded: ties at the bottleneck
    sq = rng.uniform(0, 1, (n, n))
    perms = list(itertools.permutations(range(n)))
    best_t = min(max(t[i, p[i]] for i in range(n)) for p in perms)
    best_sq = min(
        sum(sq[i, p[i]] for i in range(n)) for p in perms if max(t[i, p[i]] for i in range(n)) == best_t
    )
    cols = bottleneck_assignment(t, sq)
    assert sorted(cols) == list(range(n))
    assert t[np.arange(n), cols].max() == best_t
    assert sq[np.arange(n), cols].sum() == pytest.approx(best_sq, rel=1e-12)


def test_bottleneck_assignment_shortens_the_longest_trip():
    """Three robots, three slots where least squares makes one trip 2.98 m long and the
    bottleneck assignment none longer than 2.58 m."""
    starts = [(0.5, 1.3), (1.7, -1.4), (1.3, 1.1)]
    slots = [(-1.0, -0.8), (1.8, -0.6), (-0.8, 0.9)]

    def longest(d):
        return max(math.dist(s, g) for s, g in zip(starts, d, strict=True))

    packed = np.array(slots)
    import fincoop_net.core.formation as f

    sq = f.assign(packed, starts, (0.0, 0.0))
    cost = f._Cost(np.array(starts), np.zeros((1, 2)), None, 1.0, None, None)
    t, cols = cost.bottleneck(packed, "bottleneck")
    assert longest(sq) == pytest.approx(2.983, abs=1e-3)
    assert longest(packed[cols]) == pytest.approx(2.581, abs=1e-3) == pytest.approx(t, abs=1e-3)
    with pytest.raises(ValueError, match="assignment"):
        auto_formation(2, 0.1, starts[:2], (0.0, 0.0), assignment="nearest")


def test_packing_turned_and_moved_into_a_box_keeps_its_spacing():
    box = (np.array([-0.2, -5.0]), np.array([5.0, 5.0]))
    for rot in (0.0, math.pi / 6, 0.3):
        p = packing(12, 0.4, rotation=rot, box=box)
        assert min_pairwise(p) >= 0.4 * (1 - 1e-12)
        assert (p >= box[0] - 1e-12).all() and (p <= box[1] + 1e-12).all()
        assert p[:, 0].min() == pytest.approx(-0.2)  # the least shift: against the wall


UNI9_BESIDE_A_WALL = """
name = "uni9-beside-a-wall"
duration = 12.0
rate = 20.0
[robots]
radius = 0.055
initial = [[-0.906, -0.019], [-0.018, -0.036], [-0.125, -0.424], [-0.739, 0.345], [-0.527, 0.315],
           [0.862, 0.659], [1.332, -0.478], [0.227, -0.537], [0.533, 0.672]]
graph = "ring"
max_speed = 0.15
kinematics = "unicycle"
max_turn_rate = 0.9
[target]
kind = "static"
point = [1.143, -0.281]
[workspace]
min = [-1.6, -1.0]
max = [1.6, 1.0]
"""


def test_a_swarm_beside_a_wall_gets_a_mean_offset_and_settles():
    """Nine GRITSbot-sized unicycles (r_eff 0.105 m, spacing 0.4 m) onto a static target
    0.46 m from a wall of the Robotarium's arena (scripts/robotarium_stress.py seed 18): no
    mean-zero packing fits (two slots were outside the workspace and the run never settled
    in 60 s); moved off the wall, every slot is clear and the swarm settles near its bound."""
    import tomllib

    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(tomllib.loads(UNI9_BESIDE_A_WALL), "uni9-beside-a-wall.toml")
    assert scn.warnings == ()
    d = np.array(scn.formation)
    assert np.abs(d.mean(axis=0)).max() > 0.05  # the centroid is off the target, away from the wall
    assert (d[:, 0] + 1.143).max() < 1.6 - 0.105
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["settling_time_s"] is not None and sm["settle_ratio"] < 1.2, (
        sm["settling_time_s"],
        sm["settle_bound_s"],
    )
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    assert sm["formation_mean_offset"] == pytest.approx(d.mean(axis=0).tolist(), abs=1e-12)


def test_automatic_slots_go_around_an_obstacle_on_the_targets_path():
    """A circle target through an obstacle (tests/test_scenario.py's "through"): no mean-zero
    packing keeps clear of it, a turned one with a mean offset does, so the loader has
    nothing to warn about and validate reports a positive least clearance."""
    import tomllib

    from fincoop_net.core.arrival import formation_line, slot_clearance
    from fincoop_net.scenario import from_dict

    text = """
name = "through"
duration = 14.0
rate = 50.0
[robots]
radius = 0.1
initial = [[0.0, -2.0], [0.5, -2.0], [1.0, -2.0]]
[target]
kind = "circle"
center = [0.0, 0.0]
radius = 1.5
omega = 0.5
[workspace]
min = [-3.0, -3.0]
max = [3.0, 3.0]
[[obstacles]]
center = [0.0, 1.5]
radius = 0.3
"""
    scn = from_dict(tomllib.loads(text), "through.toml")
    assert scn.warnings == ()
    c, near, _ = slot_clearance(scn)
    assert c > 0.0  # from the obstacle and the walls
    assert np.abs(np.array(scn.formation).mean(axis=0)).max() > 0.01  # a mean offset
    assert "automatic, rigid, mean offset" in formation_line(
        scn
    ) and "least slot clearance" in formation_line(scn)


def test_unicycle_ring5_trails_along_the_targets_path():
    """unicycle-ring5: every rigid formation's slot path comes within r_eff of an obstacle at
    the bottom of the circle (the swarm left the settling band there, each lap), so the
    automatic formation is a trail: d_i(t) = U(t + tau_i) - U(t), the slots on the target's
    own path, lags centred on 0, spaced, clear of every obstacle."""
    from fincoop_net.core import arrival
    from fincoop_net.core.agent import offset_schedule
    from fincoop_net.core.formation import trail_offset
    from fincoop_net.scenario import load

    scn = load("unicycle-ring5")
    assert scn.formation_kind == "trail" and scn.warnings == ()
    lags = np.array(scn.formation_lags)
    assert sorted(lags) == pytest.approx(sorted(-lags)) and len(set(lags)) == scn.n

    def U(t):
        return scn.target.at(t)[0]

    assert scn.formation == tuple(trail_offset(U, lag, 0.0) for lag in lags)
    times = np.array([0.0, 7.3, 29.8])
    d = arrival.offsets_at(scn, times)
    for k, t in enumerate(times):
        want = np.array([np.array(U(t + lag)) - np.array(U(t)) for lag in lags])
        assert d[k] == pytest.approx(want, abs=1e-12)
        assert [offset_schedule(scn, i)(t) for i in range(scn.n)] == [tuple(x) for x in d[k]]
    c, _, _ = arrival.slot_clearance(scn)
    assert c > 0.2
    q = arrival.tick_targets(scn, 0, scn.ticks)[1][:, None, :] + arrival.offsets_at(
        scn, np.arange(scn.ticks + 1) / scn.rate
    )
    gaps = np.hypot(*(q[:, :, None, :] - q[:, None, :, :]).transpose(3, 0, 1, 2)) + 9 * np.eye(scn.n)
    assert gaps.min() >= 2 * 0.2  # two robots' r_eff apart at every tick


def test_a_trail_settles_where_the_rigid_formation_lagged_each_lap():
    """unicycle-ring5 settled at 32.6 s (ratio 4.6) with its rigid formation; trailing along
    the path it settles in 12.4 s, touching nothing."""
    from fincoop_net.scenario import load, with_overrides
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = with_overrides(load("unicycle-ring5"), duration=14.0)
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["formation_kind"] == "trail"
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 13.0, sm["settling_time_s"]
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}


def test_near_disk_window_decides_as_the_full_comparison():
    """packing's keep-out test compares only the target points near each disk (a window in x):
    it must decide every slot as min_t |U(t) + d - c| - R < clearance over all points does,
    slots exactly at the edge and non-finite slots included."""
    from fincoop_net.core.formation import _NearDisk

    rng = np.random.default_rng(7)
    for trial in range(300):
        scale = 10 ** rng.uniform(-2, 3)
        th = np.sort(rng.uniform(0, 7, int(rng.integers(1, 300))))
        at = np.column_stack((np.cos(th), np.sin(2 * th))) * scale + rng.normal(0, scale, 2)
        cx, cy = rng.normal(0, scale, 2)
        R, clearance = abs(rng.normal(0, scale / 3)), abs(rng.normal(0, scale / 5))
        slots = rng.normal(0, scale, (40, 2))
        k, ang = rng.integers(0, len(at), 20), rng.uniform(0, 2 * np.pi, 20)  # on the edge
        slots[:20] = np.column_stack((cx - at[k, 0], cy - at[k, 1])) + (R + clearance) * np.column_stack(
            (np.cos(ang), np.sin(ang))
        )
        if trial % 10 == 0:
            slots[0, 0] = np.nan
        dx = at[None, :, 0] + slots[:, None, 0] - cx
        dy = at[None, :, 1] + slots[:, None, 1] - cy
        full = np.hypot(dx, dy).min(axis=1) - R < clearance
        got = _NearDisk(at, clearance)(slots, float(cx), float(cy), float(R))
        assert (got == full).all(), (trial, np.flatnonzero(got != full))


UNI16_BESIDE_A_WALL_AND_AN_OBSTACLE = """
name = "uni16-beside-a-wall-and-an-obstacle"
duration = 10.0
rate = 20.0
[robots]
radius = 0.055
initial = [[0.098, 0.369], [0.306, -0.635], [-1.204, -0.767], [1.051, -0.306], [0.179, -0.263],
  [-0.551, 0.253], [-0.887, 0.095], [-0.172, 0.038], [-1.313, 0.753], [1.248, -0.732], [1.02, 0.378],
  [0.855, 0.225], [0.336, 0.591], [-0.501, 0.415], [0.611, -0.787], [1.251, -0.501]]
graph = "ring"
max_speed = 0.15
kinematics = "unicycle"
max_turn_rate = 0.9
[target]
kind = "static"
point = [-1.261, -0.073]
[workspace]
min = [-1.6, -1.0]
max = [1.6, 1.0]
[[obstacles]]
center = [1.117, -0.02]
radius = 0.056
[[obstacles]]
center = [0.792, 0.655]
radius = 0.188
[[obstacles]]
center = [-0.865, -0.567]
radius = 0.071
"""


def test_sixteen_beside_a_wall_and_an_obstacle_take_the_nearest_clear_lattice_points():
    """16 GRITSbot unicycles onto a static target 0.34 m from a wall with an obstacle 0.6 m
    away (scripts/robotarium_stress.py seed 0). Skipping the blocked points and re-centring
    never settles there (each round's centring moves the slots into new blocked points: the
    packing spread over 10 m, 6 slots outside the walls, and the swarm never settled in 60 s);
    the clear lattice points nearest the target (formation.nearest_clear) keep every slot
    inside the walls and off the obstacles, and the swarm settles near its bound."""
    import tomllib

    from fincoop_net.core.arrival import slot_clearance
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(tomllib.loads(UNI16_BESIDE_A_WALL_AND_AN_OBSTACLE), "uni16.toml")
    assert scn.warnings == ()
    assert slot_clearance(scn)[0] > 0.0
    d = np.array(scn.formation)
    assert np.ptp(d, axis=0).max() < 2.0  # a 16-slot patch (1.8 x 1.4 m), not spread over 10 m
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["settling_time_s"] is not None and sm["settle_ratio"] < 1.2, (
        sm["settling_time_s"],
        sm["settle_bound_s"],
    )
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}


def test_lane_offset_on_the_path_is_the_trail_offset_and_beside_it_a_normal_away():
    """lane_offset with w = 0 gives trail_offset's floats exactly (a trail on the path is
    unchanged); with w != 0 the slot is |w| from U(t + tau), along the normal of U'(t + tau),
    left of the heading for w > 0; lane_velocity is its time derivative."""
    from fincoop_net.core.formation import trail_offset
    from fincoop_net.core.lanes import lane_offset, lane_velocity
    from fincoop_net.core.trajectories import Circle, Lemniscate

    for traj in (Circle((0.1, -0.2), 0.5, 0.1), Lemniscate((0.0, 0.0), 0.4, 0.12)):
        for lag, t in ((-3.0, 0.0), (4.5, 17.3)):
            on_path = trail_offset(lambda s, f=traj.at: f(s)[0], lag, t)
            assert lane_offset(traj.at, lag, 0.0, t) == on_path
            w = 0.2
            d = np.array(lane_offset(traj.at, lag, w, t))
            U, dU = (np.array(v) for v in traj.at(t + lag))
            side = d + np.array(traj.at(t)[0]) - U
            assert np.hypot(*side) == pytest.approx(w, abs=1e-12)
            assert side @ dU == pytest.approx(0.0, abs=1e-12)
            assert dU[0] * side[1] - dU[1] * side[0] > 0.0  # to the left
            h = 1e-5
            ahead, behind = (
                np.array(lane_offset(traj.at, lag, w, s)) + np.array(traj.at(s)[0]) for s in (t + h, t - h)
            )
            fd = (ahead - behind) / (2 * h)
            assert np.array(lane_velocity(traj.at, lag, w, t)) == pytest.approx(fd, abs=1e-6)


def _lanes_ok(scn) -> tuple[float, float, float]:
    """(least clearance of the slot paths, least pairwise slot distance, top slot speed) over
    every tick of ``scn``'s run, its formation's d_i(t) (arrival.offsets_at)."""
    from fincoop_net.core import arrival

    times, U = arrival.tick_targets(scn)
    q = U[:, None, :] + arrival.offsets_at(scn, times)
    gaps = np.hypot(*(q[:, :, None, :] - q[:, None, :, :]).transpose(3, 0, 1, 2)) + 9 * np.eye(scn.n)
    speed = np.hypot(*np.diff(q, axis=0).transpose(2, 0, 1)) * scn.rate
    return arrival.slot_clearance(scn)[0], float(gaps.min()), float(speed.max())


@pytest.mark.parametrize(
    ("seed", "why"),
    [
        (37, "a circle of 3.1 m too short for 6 slots on it, obstacles on and beside it"),
        (22, "8 unicycles on a circle whose rigid formation reaches a wall"),
        (36, "a line target heading for a wall, 14 unicycles"),
        (26, "a line past an obstacle, 10 unicycles"),
    ],
)
def test_where_no_rigid_formation_or_trail_fits_a_trail_in_lanes_does(seed, why):
    """Stress layouts whose rigid formations all meet an obstacle or wall and whose single
    trail does not fit (the loader warned, the swarm never settled): the slots ride on curves
    beside the target's path, d_i(t) = U(t + tau_i) + w_i n(t + tau_i) - U(t). Every slot path
    keeps clear of every obstacle and wall, every two slots stay a spacing apart at every tick
    (no two cross), no slot moves faster than LANE_SPEED_OF_VMAX v_max, and the loader no
    longer warns."""
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.core.arrival import formation_line
    from fincoop_net.core.controller import Body, formation_margin
    from fincoop_net.core.lanes import LANE_SPEED_OF_VMAX, lane_offset
    from fincoop_net.scenario import from_dict

    scn = from_dict(layout(seed), f"arena{seed}")
    assert scn.warnings == (), why
    assert scn.formation_kind == "trail" and any(scn.formation_lanes), why
    pairs = zip(scn.formation_lags, scn.formation_lanes, strict=True)
    assert scn.formation == tuple(lane_offset(scn.target.at, a, w, 0.0) for a, w in pairs)
    body = Body.from_scenario(scn)
    spacing = 2 * body.r_eff + formation_margin(body, 0.0, 0.0, 1.0 / scn.rate)
    clear, apart, speed = _lanes_ok(scn)
    assert clear > 0.0 and apart >= spacing - 1e-3, (clear, apart, spacing)
    assert speed <= LANE_SPEED_OF_VMAX * scn.params.max_speed * 1.01
    line = formation_line(scn)
    assert "a trail in" in line and "lane" in line and "least slot clearance over the run" in line, line


def test_a_trail_in_lanes_is_the_same_in_every_process():
    """The lanes are computed from the scenario alone: two loads (in two processes) give the
    same floats, and the Agent's d_i(t) is the summary's."""
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.core import arrival
    from fincoop_net.core.agent import offset_schedule
    from fincoop_net.scenario import from_dict

    code = (
        "from fincoop_net.bench.stress_set import layout; from fincoop_net.scenario import from_dict;"
        "s = from_dict(layout(37)); print(repr((s.formation, s.formation_lags, s.formation_lanes)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    scn = from_dict(layout(37))
    assert out.strip() == repr((scn.formation, scn.formation_lags, scn.formation_lanes))
    t = np.array([0.0, 12.35, 59.95])
    d = arrival.offsets_at(scn, t)
    for k, x in enumerate(t):
        assert [offset_schedule(scn, i)(float(x)) for i in range(scn.n)] == [tuple(v) for v in d[k]]


SLALOM = """
name = "slalom"
duration = 50.0
rate = 20.0
[robots]
radius = 0.05
initial = [[-0.9, -0.3], [-0.9, 0.0], [-0.9, 0.3]]
max_speed = 0.5
[target]
kind = "line"
start = [-0.5, 0.0]
velocity = [0.05, 0.0]
[workspace]
min = [-1.2, -0.5]
max = [2.6, 0.5]
[[obstacles]]
center = [0.5, 0.15]
radius = 0.15
[[obstacles]]
center = [1.5, -0.15]
radius = 0.15
"""


def test_lanes_bend_round_obstacles_on_either_side_of_the_path_one_slot_after_the_other():
    """A target running along a corridor past an obstacle above its path, then one below: no
    rigid formation, trail or lanes at constant distances keeps clear, so the lanes take a
    common sideways shift delta(s) along the path (down past the first, up past the second).
    Every slot keeps clear, no two come closer than the spacing, and slots meet delta where
    they pass the same point of the path (the same shift at the same path time)."""
    import tomllib

    from fincoop_net.core.lanes import Shift
    from fincoop_net.scenario import from_dict

    scn = from_dict(tomllib.loads(SLALOM), "slalom.toml")
    assert scn.warnings == ()
    sh = scn.formation_shift
    assert scn.formation_kind == "trail" and isinstance(sh, Shift)
    # U(s) passes x = 0.5 at s = 20 s and x = 1.5 at s = 40 s: every slot that gets there in the
    # run passes below the first obstacle (y < 0, left of the heading is +y) and above the second
    for lag, w in zip(scn.formation_lags, scn.formation_lanes, strict=True):
        for s, side in ((20.0, -1.0), (40.0, 1.0)):
            if lag <= s <= lag + scn.duration:
                assert side * (w + sh(s)) > 0.0, (lag, w, s, sh(s))
    steps = np.abs(np.diff(sh.values)) / np.diff(sh.times)
    assert steps.max() <= 0.25 * 0.5 * 1.001  # SHIFT_SPEED_OF_VMAX v_max
    from fincoop_net.core.controller import Body, formation_margin

    body = Body.from_scenario(scn)
    spacing = 2 * body.r_eff + formation_margin(body, 0.0, 0.0, 1.0 / scn.rate)
    clear, apart, speed = _lanes_ok(scn)
    assert clear > 0.0 and apart >= spacing - 1e-3, (clear, apart, spacing)
    assert speed <= 0.6 * 0.5 * 1.01


@pytest.mark.parametrize(
    ("seed", "why"),
    [
        (6, "two lanes round a line target's obstacles: a spacing apart, refused by 1 ulp of it"),
        (29, "6 single integrators on a figure eight: spaced at the lobe's speed they met at the crossing"),
        (19, "5 on a figure eight through an obstacle: round the loop, bent out round it, above 0.6 v_max"),
    ],
)
def test_lanes_round_a_loop_or_a_spacing_apart_fit_and_settle(seed, why):
    """Stress layouts that got no lanes (the loader warned; 6 and 19 never settled, 29 at
    27.4 s): lanes exactly a spacing apart are kept (SPACING_TOLERANCE), a closed path's slots
    are spread evenly round the whole loop (_loop_candidates), and shifted lanes may move at
    SHIFTED_LANE_SPEED_OF_VMAX. The reference is feasible (every slot clear, every two a
    spacing apart, no slot faster than its cap) and the run settles, touching nothing."""
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.core.controller import Body, formation_margin
    from fincoop_net.core.lanes import LANE_SPEED_OF_VMAX, SHIFTED_LANE_SPEED_OF_VMAX
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(layout(seed), f"arena{seed}")
    assert scn.warnings == (), why
    assert scn.formation_kind == "trail", why
    body = Body.from_scenario(scn)
    spacing = 2 * body.r_eff + formation_margin(body, 0.0, 0.0, 1.0 / scn.rate)
    clear, apart, speed = _lanes_ok(scn)
    cap = LANE_SPEED_OF_VMAX if scn.formation_shift is None else SHIFTED_LANE_SPEED_OF_VMAX
    assert clear > 0.0 and apart >= spacing - 1e-3, (clear, apart, spacing)
    assert speed <= cap * scn.params.max_speed * 1.01, speed
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 15.0, (why, sm["settling_time_s"])
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}


def test_a_closed_paths_period_is_found_and_a_line_has_none():
    """_loop_period: a circle comes back after 2 pi / omega (to the sample), a figure eight
    too (it passes its crossing twice a period, but the whole path is back only after one),
    a line never."""
    from fincoop_net.core.lanes import _Lanes, _loop_period
    from fincoop_net.core.trajectories import Circle, Lemniscate, Line

    for traj, period in (
        (Circle((0.0, 0.0), 0.5, 0.2), 2 * math.pi / 0.2),
        (Lemniscate((0.0, 0.0), 0.4, 0.13), 2 * math.pi / 0.13),
        (Line((0.0, 0.0), (0.03, 0.0)), None),
    ):
        lanes = _Lanes(traj.at, 60.0, 1001, (), None, 0.1, 0.1, 0.2)
        got = _loop_period(lanes, 0.2)
        if period is None:
            assert got is None
        else:
            assert got is not None and abs(got * lanes.h - period) <= lanes.h, (got * lanes.h, period)


def test_a_figure_eight_with_no_lanes_takes_the_nearest_clear_lattice_points_and_settles():
    """Stress seed 39: 10 single integrators on a figure eight past two obstacles; no packing,
    trail or lanes keeps clear, so the plain packing's slots swept the obstacles (the loader
    warned; settled only at 52.95 s). The clear lattice points nearest the target, judged over
    the whole path (formation.nearest_clear, as for a static target), are a rigid formation
    with a mean offset whose every slot path keeps clear: it settles near the bound."""
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.core import arrival
    from fincoop_net.scenario import from_dict
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    scn = from_dict(layout(39), "arena39")
    assert scn.warnings == ()
    assert scn.formation_kind == "rigid"
    assert arrival.slot_clearance(scn)[0] > 0.0
    assert np.hypot(*np.mean(scn.formation, axis=0)) > 1e-6  # not re-centred: a mean offset
    res = simulate(scn)
    sm = summarize(scn, res.times, res.positions, res.targets, "simulate", res.headings, res.velocities)
    assert sm["settling_time_s"] is not None and sm["settling_time_s"] < 15.0, sm["settling_time_s"]
    assert sm["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
