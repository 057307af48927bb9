"""The batch simulator against the per-robot one, and a smoke run of `fincoop bench --quick`.

Benchmarks are not tests: nothing here checks a speed, only that the code runs and agrees.
The batch has no sensing, so the comparisons run point bodies (batch.point_variant).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from fincoop_net.batch import BatchSwarm, batch_simulate, grid_scenario, point_variant
from fincoop_net.bench.cli import main as bench_main
from fincoop_net.bench.laws import with_controller
from fincoop_net.bench.report import findings, tables
from fincoop_net.bench.runtime import StallProbe, monitor_growth, run_once, scenario_toml
from fincoop_net.cli import app
from fincoop_net.scenario import from_dict, load, with_overrides
from fincoop_net.sim import simulate


@pytest.mark.parametrize("name", ["paper-ring5", "formation-square4", "lemniscate-ring8"])
def test_batch_matches_per_robot_simulator(name):
    scn = with_overrides(point_variant(load(name)), duration=3.0)
    ref = simulate(scn)
    exact = batch_simulate(scn, exact=True)
    assert np.array_equal(exact.positions, ref.positions)  # same floats in the same order
    fast = batch_simulate(scn)
    assert np.abs(fast.positions - ref.positions).max() < 1e-9
    assert np.allclose(fast.tracking_error, ref.tracking_error, atol=1e-9)


def test_batch_exact_mode_squares_obstacle_gaps_as_the_step_does():
    """static-complete6's point variant: within 300 ticks a libm ``x ** 2`` rounds one ulp
    from numpy's ``x * x`` on an obstacle's slack, and exact mode must take the step's."""
    scn = with_overrides(point_variant(load("static-complete6")), duration=3.0)
    assert np.array_equal(batch_simulate(scn, exact=True).positions, simulate(scn).positions)


def test_batch_matches_with_sign_consensus_speed_limit_and_phi():
    d = load("waypoints-path5").raw | {"duration": 2.0}
    d = json.loads(json.dumps(d))
    d["algorithm"] = {"consensus": "sign"}
    d["robots"]["max_speed"] = 0.5
    d["robots"]["body"] = "point"
    scn = from_dict(d)
    assert np.array_equal(batch_simulate(scn, exact=True).positions, simulate(scn).positions)
    d["algorithm"] = {"consensus": "sat", "phi": 0.2}
    scn = from_dict(d)
    assert np.array_equal(batch_simulate(scn, exact=True).positions, simulate(scn).positions)


def test_grid_scenario_is_valid_and_runs():
    scn = grid_scenario(30, obstacles=4)
    assert scn.n == 30 and len(scn.obstacles) == 4
    sw = BatchSwarm(scn)
    for _ in range(5):
        sw.step()
    assert np.isfinite(sw.positions).all()
    assert not np.array_equal(sw.positions, np.array(scn.initial))


def test_batch_matches_per_robot_where_the_head_on_tie_break_acts():
    from test_core_math import _mirror_symmetric

    scn = from_dict(_mirror_symmetric(duration=12.0))
    assert np.array_equal(batch_simulate(scn, exact=True).positions, simulate(scn).positions)


def test_batch_refuses_other_laws():
    scn = point_variant(load("paper-ring5"))
    with pytest.raises(ValueError, match="fincoop law only"):
        BatchSwarm(with_controller(scn, "dgd"))


@pytest.mark.parametrize("settings", [[], ["robots.kinematics=unicycle"]])
def test_batch_refuses_bodies_it_cannot_sense(settings):
    """Disk bodies need the rows of the robots they sense, unicycles their body: the batch
    refuses both by name; point_variant is the scenario it runs (d_i = 0, no formation)."""
    from fincoop_net.scenario import with_settings

    scn = with_settings(load("paper-ring5"), settings)
    assert scn.body == "disk"
    with pytest.raises(ValueError, match="point bodies moving as single integrators only"):
        BatchSwarm(scn)
    pt = point_variant(scn)
    assert (pt.body, pt.kinematics, pt.formation_auto) == ("point", "single-integrator", False)
    assert pt.formation == ((0.0, 0.0),) * scn.n
    assert point_variant(pt) is pt


def test_scenario_toml_round_trips():
    import tomllib

    for name in ("paper-ring5", "waypoints-path5", "formation-square4"):
        scn = load(name)
        assert from_dict(tomllib.loads(scenario_toml(scn.raw))) == scn


def test_bench_quick_smoke(tmp_path):
    """`fincoop bench --quick` on a tiny case writes JSON, markdown and the plot."""
    js, md = tmp_path / "b.json", tmp_path / "b.md"
    args = ["bench", "--quick", "-s", "paper-ring5", "--duration", "1", "--no-runtime"]
    r = CliRunner().invoke(app, [*args, "--json", str(js), "--markdown", str(md)])
    assert r.exit_code == 0, r.output
    res = json.loads(js.read_text())
    assert [row["obstacles"] for row in res["step"]] == [3, 10, 30]
    assert all(v > 0 for row in res["step"] for v in row["laws"].values())
    assert [b["robots"] for b in res["batch"]] == [10, 100, 1000]
    assert all(c["exact_bit_identical"] for c in res["batch_check"])
    (bl,) = res["baselines"]
    laws = [m["controller"] for m in bl["laws"]]
    want = ["fincoop", "fincoop", "dgd", "rahili-ren", "rahili-ren", "projected-goal", "projected-goal"]
    want.append("centralised")
    assert laws == want
    assert all(m["collisions"] == 0 for m in bl["laws"])
    assert res["runtime"] == {"skipped": "not asked for (--no-runtime)"}
    text = md.read_text()
    assert "`fincoop bench --quick --scenario paper-ring5 --duration 1 --no-runtime" in text
    assert f"{res['machine']['cores']} cores" in text
    assert "| fincoop (ours) |" in text
    assert (tmp_path / "b-tracking.png").stat().st_size > 1000
    # the terminal: no header cut short, our second row runs the other finite-time term (the
    # scenario's is sign), ratios in their own table that says which way is better
    assert "…" not in r.output and "ours/th" not in r.output
    assert bl["laws"][1]["law"] == "fincoop (ours) with eta=tanh" and "eta=tanh" in r.output
    assert "Ours over each law: paper-ring5" in r.output and "below 1 ours is lower (better" in r.output
    rows = [{"p50_over_rtt": 5.31, "robots": 5, "rate_hz": 100.0}, {"p50_over_rtt": 5.34, "robots": 10}]
    (line,) = [f for f in findings({**res, "runtime": {"rows": rows}}) if f.startswith("Runtime")]
    assert "latency p50 is 5.3x the raw" in line, line


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--duration", "-1"], "--duration"),
        (["-s", "no-such-scenario"], "no-such-scenario"),
        (["--stress-set", "3-1"], "--stress-set: '3-1'"),
    ],
)
def test_bench_bad_input_is_one_line(args, msg):
    r = CliRunner().invoke(app, ["bench", "--no-runtime", *args])
    assert r.exit_code == 2
    assert msg in r.output and "Traceback" not in r.output


def test_bench_module_main_rejects_unknown():
    assert bench_main(["nope"]) == 2


def test_stall_probe_sees_a_stall_and_nothing_when_idle():
    """The probe counts wake-ups later than its threshold: holding the GIL for 150 ms
    (a switch interval longer than that) delays its thread by about that much."""
    import sys
    import time

    old = sys.getswitchinterval()
    with StallProbe(period_s=0.002, threshold_s=0.05) as p:
        time.sleep(0.05)
        sys.setswitchinterval(1.0)
        try:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 0.15:  # pure Python: keeps the GIL
                pass
        finally:
            sys.setswitchinterval(old)
        time.sleep(0.05)
    s = p.summary()
    assert s["stalls"] >= 1 and s["stall_max_ms"] > 80, s
    assert 0.2 < s["probe_s"] < 5


def test_monitor_growth_uses_the_samples_inside_the_ticks():
    """Start: the first sample a second or more after the first tick; end: the last one
    before the ticks end; the ticks between them from their time apart and the rate."""
    samples = [(0.5, 9000), (1.7, 20000), (2.1, 30720), (2.6, 31744), (3.1, 32768), (4.4, 60000)]
    g = monitor_growth(samples, startup_s=1.0, duration=2.5, rate=100.0)
    assert g["monitor_rss_start_mib"] == 30.0 and g["monitor_rss_end_mib"] == 32.0
    assert g["monitor_rss_ticks"] == pytest.approx(100.0)
    assert g["monitor_rss_kib_per_1000_ticks"] == pytest.approx(2048 / 100 * 1000)
    for few in ([], samples[:3], [(2.0, 1)]):
        assert monitor_growth(few, 1.0, 2.5, 100.0)["monitor_rss_kib_per_1000_ticks"] is None
    assert monitor_growth(samples, None, 2.5, 100.0)["monitor_rss_start_mib"] is None


@pytest.mark.net
@pytest.mark.paced
def test_runtime_row_of_a_real_run(tmp_path):
    """One real `fincoop run` as the runtime table measures it: its numbers, and the table
    and headline sentences drawn from them. 2.5 s: the monitor's memory is read from a second
    into the ticks (bench.runtime.monitor_growth)."""
    row = run_once("paper-ring5", 5, 2.5, tmp_path / "run", timeout=90)
    assert "error" not in row, row
    assert row["robot_ticks"] == 5 * 250 and 0 <= row["missed_ticks"] <= row["robot_ticks"]
    assert row["latency_samples"] > 0 and 0 < row["latency_p50_ms"] <= row["latency_p99_ms"]
    assert row["rtt_samples"] > 0 and row["startup_s"] > 0
    assert row["robot_processes_sampled"] == 5 and row["robot_rss_mib"] > 10
    assert row["monitor_rss_start_mib"] is not None, row  # two samples inside the ticks
    assert 10 < row["monitor_rss_start_mib"] <= row["monitor_rss_end_mib"] + 1, row
    assert row["monitor_rss_ticks"] > 0 and row["monitor_rss_kib_per_1000_ticks"] is not None
    assert row["host"]["probe_s"] > 1.0 and row["host"]["stalls"] >= row["host"]["stalls_over_50ms"] >= 0
    row["rate_hz"] = 100.0
    res = {"step": [], "batch": [], "batch_check": [], "baselines": []}
    res["runtime"] = {"rows": [row], "scenario": "paper-ring5", "duration_s": 2.5}
    (title, header, rows, note) = next(t for t in tables(res) if t[0].startswith("Runtime"))
    assert header == ["measure", "5 robots, 100 Hz"]  # one row per measure, a column per run
    names = [r[0] for r in rows]
    cell = dict(rows)
    assert names[-2:] == ["stalls >15 / >50 ms", "worst stall ms"]
    mon = names.index("monitor RSS start / end MiB")
    assert cell[names[mon]] == f"{row['monitor_rss_start_mib']:.1f} / {row['monitor_rss_end_mib']:.1f}"
    assert names[mon + 1] == "monitor KiB / 1000 ticks" and cell[names[mon + 1]] != "—"
    assert cell["missed ticks"] == f"{row['missed_ticks']} / 1250"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert row["missed_ticks"] == summary["missed_ticks"]  # the same figure under the same name
    assert row["late_states"] == summary["late_states"] + summary["lost_states"]
    assert cell["late states"] == f"{row['late_states']} / 1250"
    (line,) = [f for f in findings(res) if f.startswith("At 100 Hz")]
    assert ("zero missed ticks with 5 robot" in line) == (row["missed_ticks"] == 0), line
