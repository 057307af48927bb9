"""The in-process swarm: safety on random worlds, the paper's scenario, determinism."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import examples
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from fincoop_net.core import metrics
from fincoop_net.core.geometry import World
from fincoop_net.rundir import simulate_to_dir
from fincoop_net.runlog import RunLogError, read_log
from fincoop_net.scenario import ScenarioError, from_dict, load, with_overrides
from fincoop_net.scenario.generate import sampled
from fincoop_net.sim import simulate
from fincoop_net.summary import summarize


@settings(max_examples=examples(25), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.integers(0, 2**31),
    st.sampled_from([10.0, 20.0, 100.0]),
    st.integers(2, 6),
    st.integers(0, 8),
    st.sampled_from(["static", "line", "circle"]),
    st.sampled_from(["sat", "sign"]),
)
def test_no_step_ever_ends_in_collision(seed, rate, n, m, kind, consensus):
    raw = sampled(seed, rate, n, m, kind)
    assume(raw is not None)  # rejection sampling gave up: no scenario (hypothesis draws another)
    raw["algorithm"] = {"consensus": consensus}
    try:
        scn = from_dict(raw, "random")
    except ScenarioError:
        scn = None  # e.g. the random target path grazes an obstacle: not a scenario to run
    assume(scn is not None)
    res = simulate(scn)
    world = World.from_scenario(scn)
    clear = metrics.clearances(res.positions, world.obs_c, world.obs_r, scn.radius)
    assert clear.min() > 0, "a robot touched an obstacle"
    lo, hi = np.array(scn.workspace.min) + scn.radius, np.array(scn.workspace.max) - scn.radius
    assert np.all(res.positions >= lo) and np.all(res.positions <= hi), "a robot left the workspace"
    assert np.all(np.isfinite(res.positions))


def _with_algorithm(name: str, **alg) -> object:
    raw = json.loads(json.dumps(load(name).raw))
    raw.setdefault("algorithm", {}).update(alg)
    return from_dict(raw, name)


# The paper's literal sign law on the paper's setup (point robots, paper-points5): its
# chatter bound below is the point swarm's (docs/model.md, "Consensus term"); with disk
# bodies the offsets put the robots in different cells and the chatter rides on that.
@pytest.mark.parametrize(("name", "consensus"), [("paper-points5", "sign"), ("paper-ring5", "sat")])
def test_paper_ring5_settles_safely(name, consensus):
    scn = _with_algorithm(name, consensus=consensus)
    res = simulate(scn)
    s = summarize(scn, res.times, res.positions, res.targets, "simulate")
    print(
        f"\n{consensus}: settling {s['settling_time_s']} s (Lemma 2 bound {s['lemma2_bound_s']:.2f} s),"
        f" tracking final {s['tracking_error']['final']:.2e},"
        f" consensus final {s['consensus_error']['final']:.2e}"
    )
    assert s["collisions"] == 0 and s["min_clearance"] > 0
    # Point robots settle in ~7 s. Disk bodies at 0.5 m/s queue between the obstacles before
    # they take their offsets: 27.0 s measured, so their steady window starts 8 s later.
    bound, t_steady = (15.0, 30.0) if scn.body == "point" else (30.0, 35.0)
    assert s["settling_time_s"] is not None and s["settling_time_s"] < bound
    steady = slice(int(t_steady * scn.rate), None)
    assert res.tracking_error[steady].max() <= 5e-3
    if consensus == "sign":
        assert res.consensus_error[steady].max() <= 2e-2
    else:
        assert res.consensus_error[steady].max() <= 1e-3


def test_settling_is_not_faster_than_the_robots_can_move():
    """Sanity on the bound: the reported settling time is real time on the tick grid."""
    scn = load("paper-ring5")
    res = simulate(scn)
    s = summarize(scn, res.times, res.positions, res.targets, "simulate")
    k = round(s["settling_time_s"] * scn.rate)
    assert np.all(res.tracking_error[k:] < metrics.SETTLE_TRACK)
    assert (
        res.tracking_error[k - 1] >= metrics.SETTLE_TRACK or res.consensus_error[k - 1] >= metrics.SETTLE_CONS
    )


def test_simulate_is_deterministic(tmp_path):
    scn = with_overrides(load("lemniscate-ring8"), duration=3.0)
    a, b = simulate(scn), simulate(scn)
    assert np.array_equal(a.positions, b.positions)
    s1 = simulate_to_dir(scn, tmp_path / "a")
    s2 = simulate_to_dir(scn, tmp_path / "b")
    for s in (s1, s2):
        s.pop("wall_time_s")
    assert s1 == s2
    ra, rb = read_log(tmp_path / "a" / "run.fclog"), read_log(tmp_path / "b" / "run.fclog")
    assert ra.records == rb.records and len(ra.records) == scn.ticks + 2  # ticks 0..K and the end record


def test_run_dir_has_the_contract_keys(tmp_path):
    scn = with_overrides(load(), duration=1.0)
    summary = simulate_to_dir(scn, tmp_path)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "scenario",
        "mode",
        "robots",
        "duration_s",
        "ticks",
        "settling_time_s",
        "tracking_error",
        "consensus_error",
        "min_clearance",
        "min_separation",
        "collisions",
        "final_positions",
        "log",
    ):
        assert key in on_disk
    assert on_disk["mode"] == "simulate" and on_disk["ticks"] == 100
    assert on_disk["final_positions"] == summary["final_positions"]
    log = read_log(tmp_path / on_disk["log"])
    ticks = [r for r in log.records if r["kind"] == "tick"]
    assert np.allclose(ticks[-1]["pos"], on_disk["final_positions"])
    assert log.header["scenario"]["name"] == "paper-ring5"
    assert from_dict(log.header["scenario"], "log") == scn


def test_formation_offsets_are_held():
    scn = load("formation-square4")
    res = simulate(scn)
    d = np.array(scn.formation)
    final = res.positions[-1]
    z = final - d
    assert np.linalg.norm(z - z.mean(axis=0), axis=1).max() < 0.05
    # the robots hold the square: pairwise distances equal the offsets'
    for i in range(scn.n):
        for j in range(i + 1, scn.n):
            assert math.dist(final[i], final[j]) == pytest.approx(math.dist(d[i], d[j]), abs=0.05)


def test_sign_eta_settles_faster_than_the_printed_law():
    """docs/model.md: with sign(g) for tanh(g) the finite-time term keeps its strength near
    the optimum; on the paper's setup (paper-points5) settling drops from ~7 s to ~3.3 s."""
    tanh = simulate(load("paper-points5"))
    sign = simulate(_with_algorithm("paper-points5", eta="sign"))
    i_t = metrics.settling_index(tanh.tracking_error, tanh.consensus_error)
    i_s = metrics.settling_index(sign.tracking_error, sign.consensus_error)
    assert i_s is not None and i_t is not None and i_s < 0.7 * i_t
    assert sign.tracking_error[-1000:].max() < tanh.tracking_error[-1000:].max()


@pytest.mark.parametrize(
    "signame, ignored",
    [("SIGINT", False), ("SIGINT", True), ("SIGTERM", False)],  # ignored: a background job's SIGINT
)
def test_ctrl_c_stops_simulate_cleanly_and_keeps_the_log(tmp_path, signame, ignored):
    import contextlib
    import signal
    import subprocess
    import sys
    import time

    signum = getattr(signal, signame)
    out = tmp_path / "run"
    args = [sys.executable, "-m", "fincoop_net", "simulate", "lemniscate-ring8", "--duration", "5000"]
    # a shell without job control starts a background job with SIGINT ignored, and Python then
    # raises no KeyboardInterrupt: simulate must stop anyway
    pre = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignored else None
    proc = subprocess.Popen(
        [*args, "--out", str(out), "--no-plot"], stderr=subprocess.PIPE, text=True, preexec_fn=pre
    )
    try:
        deadline = time.monotonic() + 30
        ticks_so_far = 0  # wait until it is well into the run (not a fixed sleep: a slow start)
        while ticks_so_far <= 20 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            with contextlib.suppress(FileNotFoundError, RunLogError):  # not there, or no magic yet
                ticks_so_far = sum(1 for r in read_log(out / "run.fclog").records if r["kind"] == "tick")
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signum
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    log = read_log(out / "run.fclog")
    ticks = [r["k"] for r in log.records if r["kind"] == "tick"]
    assert len(ticks) > 10 and ticks == list(range(len(ticks)))
