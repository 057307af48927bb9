"""scripts/stress_acceptance.py's table from run directories, and robotarium_stress's rule for
IR-SIM agreeing with the built-in world (no runs: written summaries)."""

from __future__ import annotations

import json

from helpers import load_file

acc = load_file("scripts/stress_acceptance.py")
stress = load_file("scripts/robotarium_stress.py")


def _run(root, layout, mode, commit="abc1234", **s):
    d = root / layout / mode
    d.mkdir(parents=True)
    summary = {
        "mode": "realtime" if mode.startswith("rt") else "simulate",
        "robots": 5,
        "ticks": 1000,
        "planned_ticks": 1000,
        "completed": True,
        "contacts": {"robot_obstacle": 0, "robot_robot": 0, "wall": 0},
        "settling_time_s": 10.0,
        "settle_ratio": 1.2,
        "world": {"stopped": 3},
    } | s
    if mode == "simulate":
        summary.pop("world")
    (d / "summary.json").write_text(json.dumps(summary))
    (d / acc.META).write_text(json.dumps({"commit": commit, "rc": 0}))
    return d


def test_the_table_counts_valid_runs_only_and_checks_the_bars(tmp_path, capsys):
    _run(tmp_path, "paper-ring5", "simulate")
    _run(tmp_path, "paper-ring5", "rt0", missed_ticks=5)  # 0.1 %: valid
    _run(tmp_path, "arena3", "simulate", settling_time_s=None, settle_ratio=None)
    _run(tmp_path, "arena3", "rt0", missed_ticks=400)  # 8 %: left out
    _run(tmp_path, "arena4", "rt0", missed_ticks=0, settle_ratio=3.0, contacts={"robot_obstacle": 2})
    (tmp_path / "arena5" / "rt100").mkdir(parents=True)  # did not start: no summary
    (tmp_path / "arena5" / "rt100" / acc.META).write_text(json.dumps({"commit": "abc1234", "rc": 1}))
    (tmp_path / "arena4" / "rt0.invalid-1").mkdir()  # an earlier invalid try: not a mode
    _run(tmp_path, "arena4", "model100", model_delay_ms=100.0, world={"stopped": 7})
    assert acc.main(["table", str(tmp_path), "--markdown", str(tmp_path / "t.md")]) == 0
    out = capsys.readouterr().out
    assert out == (tmp_path / "t.md").read_text()
    assert "| layout | simulate | rt0 | rt100 | model100 |" in out
    assert "| 0/0/0 · 10.00 s · 1.20 · stopped 7 |" in out
    row = "| paper-ring5 | 0/0/0 · 10.00 s · 1.20 | 0/0/0 · 10.00 s · 1.20 · 0.10 % / 3 | not run | not run |"
    assert row in out
    assert "8.00 % / 3 INVALID" in out and "no summary (rc 1)" in out
    assert "**rt0** (commit abc1234; left out: 1 invalid, 0 without a summary)" in out
    assert "**rt100** (commit abc1234; left out: 0 invalid, 1 without a summary)" in out
    rt0_stress = next(
        x for x in out.splitlines() if x.startswith("- stress") and "runs 1;" in x and "2/0/0" in x
    )
    assert (
        "worst 3.00" in rt0_stress
        and "0 contacts NOT met" in rt0_stress
        and "worst <= 2.5 NOT met" in rt0_stress
    )
    sim_stress = [x for x in out.splitlines() if x.startswith("- stress: runs 1; never settled 1")]
    assert sim_stress, out


def test_layout_names_and_modes():
    names = acc.parse_layouts("paper-ring5,3-4,7")
    assert names == ["paper-ring5", "arena3", "arena4", "arena7"]
    assert (
        acc.parse_mode("simulate") is None
        and acc.parse_mode("rt100") == 100.0
        and acc.parse_mode("rt0") == 0.0
        and acc.parse_mode("model100") == 100.0
    )


def test_irsim_agrees_within_ten_percent():
    def sm(t, contacts=0):
        return {"settling_time_s": t, "contacts": {"robot_obstacle": contacts, "robot_robot": 0, "wall": 0}}

    assert stress.agree(sm(10.9), sm(10.0)) and not stress.agree(sm(11.1), sm(10.0))
    assert stress.agree(sm(None), sm(None)) and not stress.agree(sm(None), sm(10.0))
    assert not stress.agree(sm(10.0, contacts=1), sm(10.0)) and stress.agree(sm(10.0, 10), sm(10.0, 11))
