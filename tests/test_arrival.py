"""The settle bound (core/metrics.settle_bound, core/arrival) and the settling band's first
entry and exits in summary.json (docs/model.md §6, docs/summary.md). No network."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fincoop_net.core import arrival, metrics
from fincoop_net.scenario import from_dict
from fincoop_net.summary import SummaryStream, summarize

DT = 0.01
TIMES = np.arange(0, 1001) * DT  # 10 s


def _bound(targets, offsets, starts, vmax, headings=None, wmax=None):
    return metrics.settle_bound(TIMES, targets, np.array(offsets), np.array(starts), vmax, headings, wmax)


def test_static_slot_is_reached_after_distance_over_speed():
    U = np.zeros((len(TIMES), 2))
    got = _bound(U, [(1.0, 0.0), (0.0, -0.3)], [(0.0, 0.0), (0.0, 0.0)], 0.5)
    assert got == pytest.approx([2.0, 0.6], abs=DT)


def test_a_target_moving_away_is_caught_later_and_one_as_fast_never():
    U = np.stack([0.25 * TIMES, 0 * TIMES], axis=1)  # moving away from the start at v/2
    assert _bound(U, [(1.0, 0.0)], [(0.0, 0.0)], 0.5) == pytest.approx([4.0], abs=DT)  # 1 + t/4 = t/2
    assert np.isinf(_bound(U, [(1.0, 0.0)], [(0.0, 0.0)], 0.25)).all()  # as fast as the robot


def test_reach_counts_a_robot_arrived_that_near():
    U = np.zeros((len(TIMES), 2))
    got = metrics.settle_bound(TIMES, U, np.array([(1.0, 0.0)]), np.zeros((1, 2)), 0.5, reach=0.1)
    assert got == pytest.approx([1.8], abs=DT)


def test_no_speed_limit_has_no_bound():
    assert _bound(np.zeros((len(TIMES), 2)), [(1.0, 0.0)], [(0.0, 0.0)], None) is None


def test_unicycle_adds_its_first_turn_forwards_or_backwards():
    U = np.zeros((len(TIMES), 2))
    args = (U, [(1.0, 0.0)], [(0.0, 0.0)], 0.5)
    side = _bound(*args, np.array([math.pi / 2]), 1.0)  # a quarter turn either way
    back = _bound(*args, np.array([math.pi]), 1.0)  # facing away: reversing needs no turn
    slant = _bound(*args, np.array([2.5]), 2.0)  # 2.5 rad off: backwards is pi - 2.5 rad
    assert side == pytest.approx([2.0 + math.pi / 2], abs=DT)
    assert back == pytest.approx([2.0], abs=DT)
    assert slant == pytest.approx([2.0 + (math.pi - 2.5) / 2.0], abs=DT)


def test_band_crossings_first_entry_and_exits():
    e_t = np.array([0.5, 0.005, 0.005, 0.02, 0.005, 0.005, 0.03, 0.001])
    e_c = np.zeros_like(e_t)
    assert metrics.band_crossings(e_t, e_c) == (1, [3, 6])
    assert metrics.band_crossings(np.full(4, 1.0), np.zeros(4)) == (None, [])
    e_c[4] = 0.1  # consensus out of band for one row
    assert metrics.band_crossings(e_t, e_c) == (1, [3, 6])  # still out at 3 -> back in only at 5
    e_c[3], e_c[4] = 0.0, 0.1
    assert metrics.band_crossings(e_t, e_c) == (1, [3, 6])
    e_t[3] = 0.0
    assert metrics.band_crossings(e_t, e_c) == (1, [4, 6])


def _scenario(**robots) -> object:
    return from_dict(
        {
            "name": "arrive",
            "duration": 10.0,
            "rate": 100.0,
            "robots": {
                "radius": 0.05,
                "initial": [[-1.0, 0.0], [1.0, 0.0]],
                "formation": [[-0.2, 0.0], [0.2, 0.0]],
                "max_speed": 0.4,
                **robots,
            },
            "target": {"kind": "static", "point": [0.0, 0.5]},
            "workspace": {"min": [-3.0, -3.0], "max": [3.0, 3.0]},
        }
    )


def test_scenario_bound_is_the_slowest_robot_and_the_ratio_divides_by_it():
    scn = _scenario()
    per = arrival.settle_bounds(scn)
    far = (math.hypot(0.8, 0.5) - arrival.SETTLED_REACH) / 0.4
    assert per == pytest.approx([far, far], abs=0.01)
    figs = arrival.settle_figures(scn, 2.0 * far)
    assert figs["settle_bound_s"] == pytest.approx(far, abs=0.01)
    assert figs["settle_ratio"] == pytest.approx(2.0, rel=0.01)
    assert arrival.settle_figures(scn, None) == {
        "settle_bound_s": figs["settle_bound_s"],
        "settle_ratio": None,
    }
    assert arrival.settle_figures(_unlimited(), 1.0) == {"settle_bound_s": None, "settle_ratio": None}


def _unlimited():
    raw = _scenario().raw
    raw["robots"] = {k: v for k, v in raw["robots"].items() if k != "max_speed"}
    return from_dict(raw)


def test_unicycle_scenario_bound_starts_at_the_control_point_and_turns():
    scn = _scenario(kinematics="unicycle", max_turn_rate=1.0, headings=[math.pi / 2, math.pi / 2])
    l = scn.control_offset
    starts = arrival.control_starts(scn)
    assert starts == pytest.approx(np.array([[-1.0, l], [1.0, l]]))
    per = arrival.settle_bounds(scn)
    gap = np.array([[-0.2, 0.5], [0.2, 0.5]]) - starts
    dist = np.hypot(gap[:, 0], gap[:, 1])
    dth = np.abs(np.arctan2(gap[:, 1], gap[:, 0]) - math.pi / 2)
    want = (dist - arrival.SETTLED_REACH) / 0.4 + np.minimum(dth, math.pi - dth) / 1.0
    assert per == pytest.approx(want, abs=0.011)  # to the tick grid


def _band_run(scn, shifts):
    """Positions of ``scn``'s robots all shifted from their slots by ``shifts`` (K,): tracking
    error |shift|, consensus error 0."""
    K = len(shifts)
    times = np.arange(K) / scn.rate
    targets = np.tile(np.array(scn.target.at(0.0)[0]), (K, 1))
    pos = targets[:, None, :] + np.array(scn.formation)[None, :, :]
    pos[:, :, 0] += np.asarray(shifts)[:, None]
    return times, pos, targets


def test_summary_reports_first_entry_and_exits_and_the_stream_agrees():
    scn = _scenario()
    shifts = np.full(300, 0.001)
    shifts[:40] = 0.5
    shifts[100:130] = 0.02  # out of the band from t = 1.00 s, back in at 1.30 s
    shifts[199:201] = 0.02  # out at 1.99 s (across the stream's block boundary of 200 rows)
    times, pos, targets = _band_run(scn, shifts)
    want = summarize(scn, times, pos, targets, "simulate")
    assert want["settling"] == {"first_in_band_s": 0.40, "band_exits_s": [1.0, 1.99], "band_exit_count": 2}
    assert want["settling_time_s"] == pytest.approx(2.01)
    assert want["settle_ratio"] == pytest.approx(2.01 / want["settle_bound_s"])
    stream = SummaryStream(scn, "simulate")
    stream.CHUNK = 50
    for i in range(len(times)):
        stream.add(times[i], pos[i], targets[i])
    got = stream.result()
    assert got["settling"] == want["settling"]
    assert got["settle_bound_s"] == want["settle_bound_s"] and got["settle_ratio"] == want["settle_ratio"]


def test_many_exits_are_counted_and_the_first_listed():
    scn = _scenario()
    shifts = np.tile([0.001, 0.02], 40)  # leaves the band 40 times
    times, pos, targets = _band_run(scn, shifts)
    s = summarize(scn, times, pos, targets, "simulate")["settling"]
    assert s["band_exit_count"] == 40 and len(s["band_exits_s"]) == 20
    assert s["band_exits_s"][:2] == pytest.approx([0.01, 0.03])


def test_run_table_and_errors_figure_show_the_bound(tmp_path):
    from fincoop_net.replay import load_run, plot_errors
    from fincoop_net.rundir import simulate_to_dir, summary_table

    raw = _scenario().raw
    raw["duration"] = 5.0
    scn = from_dict(raw)
    summary = simulate_to_dir(scn, tmp_path)
    bound = summary["settle_bound_s"]
    assert bound == pytest.approx((math.hypot(0.8, 0.5) - arrival.SETTLED_REACH) / 0.4, abs=0.01)
    assert summary["settling_time_s"] is not None and summary["settle_ratio"] >= 1.0
    fig = plot_errors(load_run(tmp_path))
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_gid() == "settle_bound"]
    assert float(line.get_xdata()[0]) == pytest.approx(bound)
    rows = dict(
        zip(summary_table(summary).columns[0]._cells, summary_table(summary).columns[1]._cells, strict=True)
    )
    assert rows["settle bound (straight line at max speed) / ratio"] == (
        f"{bound:.2f} s / {summary['settle_ratio']:.2f}x"
    )
    assert rows["first in the band / left it at"].endswith("/ never")


def test_a_trails_errors_use_its_offsets_of_each_tick(tmp_path):
    """A trail's d_i(t) (unicycle-ring5): the simulator's errors, summary.json's and the
    replay's error series are computed with d_i(t_k) at every tick, and agree."""
    from fincoop_net.replay import load_run
    from fincoop_net.rundata import error_series
    from fincoop_net.rundir import simulate_to_dir
    from fincoop_net.scenario import load
    from fincoop_net.sim import simulate

    full = load("unicycle-ring5")  # its trail is chosen for the 60 s run: keep it, run 1 s
    scn = dataclasses.replace(full, duration=1.0)
    assert scn.formation_kind == "trail"
    res = simulate(scn)
    d = arrival.offsets_at(scn, res.times)
    assert d.shape == (len(res.times), scn.n, 2) and not np.allclose(d[0], d[-1])
    want = np.linalg.norm((res.positions - d).mean(axis=1) - res.targets, axis=1)
    np.testing.assert_allclose(res.tracking_error, want, rtol=1e-12)
    summary = simulate_to_dir(scn, tmp_path)
    assert summary["formation_kind"] == "trail" and len(summary["formation_lags_s"]) == scn.n
    assert summary["tracking_error"]["final"] == pytest.approx(want[-1], rel=1e-12)
    series = error_series(load_run(tmp_path))
    np.testing.assert_allclose(series.tracking, want, rtol=1e-9)
