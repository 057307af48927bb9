"""scripts/target_runs.py: its rows are the run's own figures (summary.json, processes.json)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

import pytest
from helpers import ROOT as REPO
from helpers import load_file


def _script():
    return load_file("scripts/target_runs.py")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_row_reads_the_shares_of_the_robot_ticks(tmp_path):
    summary = {
        "robots": 4,
        "ticks": 50,
        "duration_s": 2.5,
        "missed_ticks": 3,
        "late_states": 8,
        "lost_states": 2,
        "latency_ms": {"p50": 12.5, "p99": 40.0},
        "world": {"stopped": 20},
        # one robot did not report its CPU: the figure is over the three that did
        "robot_stats": {str(i): {"cpu_s": c} for i, c in enumerate([0.03, 0.04, 0.05, None])},
    }
    procs = {"world": {"cpu_s_sampled": 0.5}, "monitor": {"cpu_s_sampled": 0.25}, "clock": {}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "processes.json").write_text(json.dumps(procs))
    r = _script().row(tmp_path)
    assert r["missed_pct"] == pytest.approx(1.5)
    assert r["late_pct"] == pytest.approx(5.0)
    assert r["cpu_per_tick_ms"] == pytest.approx(1e3 * 0.12 / (3 * 50))
    assert r["stopped_pct"] == pytest.approx(10.0)
    assert (r["world_cores"], r["monitor_cores"], r["clock_cores"]) == pytest.approx((0.2, 0.1, 0.0))


@pytest.mark.net
@pytest.mark.paced
def test_a_real_run_is_one_row_of_its_own_figures(tmp_path, capsys):
    mod = _script()
    rc = mod.main(["--runs", "1", "--robots", "5", "--duration", "1", "--probe", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    rows = [line for line in out.splitlines() if line.startswith("| installed |")]
    assert len(rows) == 1
    cells = _cells(rows[0])
    (run_dir,) = tmp_path.glob("*/run00-0")  # under a directory named by the time
    s = json.loads((run_dir / "summary.json").read_text())
    n, k = s["robots"], s["ticks"]
    assert (n, k) == (5, 20)
    assert float(cells[1]) == pytest.approx(100.0 * s["missed_ticks"] / (n * k), abs=0.005)
    cpu = [v["cpu_s"] for v in s["robot_stats"].values() if v["cpu_s"] is not None]
    assert float(cells[3]) == pytest.approx(1e3 * sum(cpu) / (len(cpu) * k), abs=0.0005)
    assert float(cells[7]) > 0.0  # the probe ran beside the run
    assert "installed: missed <= 1 % in" in out


@pytest.mark.net
def test_a_failed_run_is_an_error_row_and_exit_1(tmp_path, capsys):
    rc = _script().main(["--runs", "1", "--scenario", "no-such-scenario", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1
    assert "| installed | rc " in out


def test_thread_split_finds_a_child_process_that_burns_cpu():
    mod = _script()
    # a child that burns ~0.4 s of CPU on its main thread once told to, then waits to be read
    code = "import sys, time\nprint('ready', flush=True)\nsys.stdin.readline()\nt = time.process_time()\n"
    code += "while time.process_time() - t < 0.4: pass\nprint('done', flush=True)\nsys.stdin.readline()\n"
    p = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        # the child is running: its interpreter start-up falls before the first snapshot
        assert p.stdout.readline().strip() == "ready"
        a = mod.thread_cpu(p.pid)
        t0 = time.monotonic()
        p.stdin.write("go\n")
        p.stdin.flush()
        assert p.stdout.readline() == "done\n"
        b = mod.thread_cpu(p.pid)
        span = time.monotonic() - t0
        split = mod.thread_split(a, b, span)
    finally:
        p.kill()
        p.wait()
    # the root of the tree is the "launcher"; its main thread did the burning
    burned = b[(p.pid, p.pid)][2] - a[(p.pid, p.pid)][2]
    assert 0.3 <= burned <= 1.0
    assert split[("launcher", "main")] == pytest.approx(burned / span)


def test_thread_seconds_are_the_threads_own_cpu_time_not_whole_clock_ticks():
    """A robot's Zenoh thread runs ~1 ms a second: counted in 10 ms clock ticks, a few
    seconds of it would be mostly rounding. The scheduler's own count agrees with the
    thread's clock to well under a tick."""
    mod = _script()
    code = "import sys, time\nprint('ready', flush=True)\nsys.stdin.readline()\nt = time.thread_time()\n"
    code += "while time.thread_time() - t < 0.0137: pass\n"
    code += "print(time.thread_time() - t, flush=True)\nsys.stdin.readline()\n"
    p = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        # the child is running: its interpreter start-up falls before the first snapshot
        assert p.stdout.readline().strip() == "ready"
        a = mod.thread_cpu(p.pid)[(p.pid, p.pid)][2]
        p.stdin.write("go\n")
        p.stdin.flush()
        own = float(p.stdout.readline())
        b = mod.thread_cpu(p.pid)[(p.pid, p.pid)][2]
    finally:
        p.kill()
        p.wait()
    # the read between the two snapshots (stdin, print) is a fraction of a millisecond
    assert b - a == pytest.approx(own, abs=0.002)


def test_each_code_tree_is_the_one_imported(tmp_path, monkeypatch, capsys):
    """--code A --code B must run A's and B's code: a launcher started inside a checkout would
    import that checkout whatever PYTHONPATH says (``python -m`` puts its cwd first)."""
    mod = _script()
    tree = tmp_path / "tree"
    shutil.copytree(REPO / "fincoop_net", tree / "fincoop_net", ignore=shutil.ignore_patterns("__pycache__"))
    runs = tmp_path / "runs"
    runs.mkdir()
    assert mod.imported_from(str(tree), runs) == (tree / "fincoop_net").resolve()
    # started from the repository itself, the copy would be shadowed: that is why runs start in OUT
    assert mod.imported_from(str(tree), REPO) == (REPO / "fincoop_net").resolve()
    monkeypatch.chdir(REPO)
    empty = tmp_path / "empty"
    empty.mkdir()
    rc = mod.main(["--runs", "1", "--code", str(empty), "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "not that tree" in capsys.readouterr().err
