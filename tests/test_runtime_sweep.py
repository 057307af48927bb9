"""scripts/runtime_sweep.py: a random scenario through simulate, lockstep and realtime runs."""

from __future__ import annotations

import pytest
from helpers import load_file

pytestmark = pytest.mark.net


def _main(argv: list[str]) -> int:
    return load_file("scripts/runtime_sweep.py").main(argv)


@pytest.mark.paced
def test_a_seed_passes_every_check_again_into_the_same_out(tmp_path, capsys):
    """Twice into one --out: each sweep runs afresh in a directory of its own (a run
    directory must be new; the second once failed on the first's and read its summaries)."""
    for _ in range(2):
        rc = _main(["1", "1", "--duration", "0.5", "--out", str(tmp_path)])
        out = capsys.readouterr().out
        assert rc == 0, out
        line = next(x for x in out.splitlines() if x.startswith("seed 1:"))
        assert line.count("rc 0 contract ok contacts 0 engine 0") == 3
        assert "lockstep == simulate True" in line
        assert out.rstrip().endswith("1 of 1 seeds passed every check")
    runs = sorted(tmp_path.glob("*/s1-realtime/summary.json"))
    assert len(runs) == 2, runs


def test_a_refused_scenario_fails_the_seed(tmp_path, capsys):
    rc = _main(["1", "1", "--duration", "0.5", "--set", "robots.radius=-1", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1
    assert "0 of 1 seeds passed every check; failed: [1]" in out
