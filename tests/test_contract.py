"""scripts/contract.py, the summary.json checker the runtime tests use (docs/summary.md)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from helpers import load_file

from fincoop_net.rundir import simulate_to_dir
from fincoop_net.scenario import load, with_overrides

_contract = load_file("scripts/contract.py")
check_summary, problems = _contract.check_summary, _contract.problems


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("contract") / "run"
    simulate_to_dir(with_overrides(load("paper-ring5"), duration=1.0), out)
    return out


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def test_a_simulate_run_directory_passes(sim_dir: Path) -> None:
    assert problems(sim_dir) == []


def _run_summary(base: dict, mode: str) -> dict:
    s = copy.deepcopy(base) | {"mode": mode}
    s["processes"] = {"monitor": 1, "clock": 2}
    s["messages"] = {"published": 3, "received": 4, "rejected": 0}
    if mode == "realtime":
        s["latency_ms"] = {"p50": 1.0, "p99": None}
        s["missed_ticks"] = 0
    return s


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_run_modes_need_their_keys(sim_dir: Path, mode: str) -> None:
    good = _run_summary(_summary(sim_dir), mode)
    assert check_summary(good, sim_dir) == []
    for key in ("processes", "messages", *(("latency_ms", "missed_ticks") if mode == "realtime" else ())):
        bad = copy.deepcopy(good)
        del bad[key]
        assert check_summary(bad) == [f"missing key {key!r}"]
    bad = copy.deepcopy(good)
    del bad["messages"]["rejected"]
    assert check_summary(bad) == ["missing key messages.rejected"]


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (lambda s: s.pop("settling_time_s"), "missing key 'settling_time_s'"),
        (lambda s: s.update(mode="batch"), "mode is 'batch'"),
        (lambda s: s.update(collisions=True), "'collisions' is bool, want int"),
        (lambda s: s.update(robots=2.0), "'robots' is float, want int"),
        (lambda s: s["tracking_error"].pop("rms_after_settling"), "missing key tracking_error.rms"),
        (lambda s: s["final_positions"].pop(), "final_positions is not 5 finite [x, y] pairs"),
        (lambda s: s["final_positions"][0].__setitem__(0, float("inf")), "final_positions is not 5"),
        (lambda s: s.update(log="nowhere.fclog"), "log 'nowhere.fclog' does not exist"),
        (lambda s: s.update(contacts={"robot_obstacle": 0, "wall": 0}), "contacts must hold integer"),
        (lambda s: s.pop("formation_auto"), "formation_auto (true | false) missing"),
        (lambda s: s.update(formation=[[0.0, 0.0]] * 4, formation_auto=True), "formation is not one"),
    ],
)
def test_what_the_checker_catches(sim_dir: Path, change, expected: str) -> None:
    s = _summary(sim_dir)
    assert check_summary(s, sim_dir) == []
    change(s)
    found = check_summary(s, sim_dir)
    assert len(found) == 1 and found[0].startswith(expected), found


def test_optional_plant_keys_pass_when_well_formed(sim_dir: Path) -> None:
    s = _summary(sim_dir)
    s["contacts"] = {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    s["formation"], s["formation_auto"] = [[0.1 * i, 0.0] for i in range(5)], True
    assert check_summary(s, sim_dir) == []


def test_a_directory_without_summary(tmp_path: Path) -> None:
    assert problems(tmp_path) == [f"{tmp_path}: no summary.json"]
    (tmp_path / "summary.json").write_text("{not json")
    assert problems(tmp_path)[0].startswith(f"{tmp_path / 'summary.json'}: not JSON")


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    """The Quickstart block has two command lines, and .ci/run runs the second one as written."""
    root = Path(__file__).resolve().parent.parent
    readme = (root / "README.md").read_text()
    block = readme.split("## Quickstart", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    lines = [ln for ln in block.splitlines() if ln.strip()]
    assert len(lines) == 2 and "pytest" in lines[1]
    ci = (root / ".ci" / "run").read_text().splitlines()
    assert lines[1] in ci
