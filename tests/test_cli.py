"""The command line as Typer parses it: the same options under every Typer that pyproject
allows (the installed one here; scripts/check_typer.py runs this file under the oldest and
the newest), no DeprecationWarning, plain flags shown without a value type, and the live
view's syntax (--view, --view-at HOST:PORT) with its one-line failures."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from fincoop_net.cli import app

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200", "TERM": "dumb", "NO_COLOR": "1"}


def _params(command: str, args: list[str]) -> dict:
    """What ``fincoop COMMAND ARGS`` parses to (no command runs); a repeated option as a list
    (Click gives a tuple, Typer 0.29 a list: the command gets a list from both)."""
    group = typer.main.get_command(app)
    cmd = group.commands[command]
    with cmd.make_context(command, list(args)) as ctx:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in ctx.params.items()}


@pytest.mark.parametrize(
    ("args", "view", "view_at", "plot", "duration"),
    [
        (["my8.toml", "--view", "--duration", "20"], True, None, True, 20.0),
        (["--view", "--no-plot"], True, None, False, None),
        (["--no-plot", "--view"], True, None, False, None),
        (["--view-at", "0.0.0.0:9000", "--no-plot"], False, "0.0.0.0:9000", False, None),
        (["--duration", "3"], False, None, True, 3.0),
    ],
)
def test_run_view_flags_parse_alike(args, view, view_at, plot, duration) -> None:
    p = _params("run", args)
    assert (p["view"], p["view_at"], p["plot"], p["duration"]) == (view, view_at, plot, duration)


def test_other_options_parse() -> None:
    p = _params(
        "run", ["x.toml", "-n", "8", "--fault", "delay=100ms", "--fault", "kill=1@2s", "--no-progress"]
    )
    assert (p["scenario"], p["robots"], p["fault"], p["progress"]) == (
        "x.toml",
        8,
        ["delay=100ms", "kill=1@2s"],
        False,
    )
    assert _params("run", [])["progress"] is None  # neither flag: "if a terminal"
    p = _params("simulate", ["--set", "a.b=1", "--set", "c.d=2", "--no-plot", "-o", "out"])
    assert (p["settings"], p["plot"], p["out"]) == (["a.b=1", "c.d=2"], False, "out")
    p = _params("export", ["run-dir", "--rosbag2"])
    assert (p["run_path"], p["rosbag2"]) == ("run-dir", True)
    p = _params("bench", ["--quick", "--no-runtime", "-s", "paper-ring5"])
    assert (p["quick"], p["runtime"], p["scenario"]) == (True, False, ["paper-ring5"])
    p = _params("robot", ["paper-ring5", "--id", "3", "-e", "tcp/127.0.0.1:7447"])
    assert (p["scenario"], p["robot_id"], p["connect"]) == ("paper-ring5", 3, ["tcp/127.0.0.1:7447"])


def test_no_deprecation_warning_and_plain_flags_in_help() -> None:
    """Every command's --help, in a fresh interpreter that turns DeprecationWarnings into errors."""
    group = typer.main.get_command(app)
    names = sorted(n for n, c in group.commands.items() if not c.hidden)
    code = (
        "import sys; from fincoop_net.cli import run_args\n"
        "for name in sys.argv[1:]:\n"
        "    print('=== ' + name); run_args([name, '--help'] if name != '-' else ['--help'])\n"
    )
    out = subprocess.run(
        [sys.executable, "-W", "error::DeprecationWarning", "-c", code, "-", *names],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Warning" not in out.stderr, out.stderr[-2000:]
    pages = out.stdout.split("=== ")[1:]
    assert [p.split("\n", 1)[0] for p in pages] == ["-", *names]
    for page in pages:
        assert "--help" in page and "<bool>" not in page and "BOOLEAN" not in page, page
    run_page = next(p for p in pages if p.startswith("run\n"))
    assert "--view-at" in run_page and "HOST:PORT" in run_page
    for line in run_page.splitlines():  # a plain flag carries no value to give
        if "--force " in line or "--view " in line:
            assert "HOST" not in line and "<" not in line.split("  Start")[0], line


def test_view_with_an_address_is_one_line() -> None:
    r = CliRunner().invoke(app, ["run", "--view", "127.0.0.1:8765"])
    assert r.exit_code == 2
    assert "give --view-at 127.0.0.1:8765" in r.output


def _run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fincoop_net", "run", *args],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=timeout,
    )


@pytest.mark.net
@pytest.mark.timeout(120)
def test_view_that_cannot_listen_fails_before_the_run(tmp_path) -> None:
    """No address (999.1.1.1) and a port in use: one line, exit 2, nothing run, nothing left."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for addr, why in (("999.1.1.1:80", "999.1.1.1:80"), (f"127.0.0.1:{port}", "in use")):
            out = tmp_path / "run"
            r = _run("paper-ring5", "--duration", "1", "--out", str(out), "--view-at", addr)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2, r.stderr
            assert (
                len(lines) == 1 and lines[0].startswith("fincoop: error: live view: ") and why in lines[0]
            ), lines
            assert not out.exists(), list(out.iterdir())


def _table_text(summary: dict) -> str:
    from rich.console import Console

    from fincoop_net.rundir import summary_table

    console = Console(width=120, record=True, file=open(os.devnull, "w"))  # noqa: SIM115
    console.print(summary_table(summary))
    return console.export_text()


def test_run_table_names_the_fault_and_what_it_did() -> None:
    base = {"scenario": "my8", "mode": "realtime", "robots": 8, "duration_s": 20.0, "ticks": 2000}
    fault = {
        **base,
        "faults": {"specs": ["delay=100ms"], "events": [], "links": {}, "command_lead_ticks": 12},
        "world": {"stopped": 56, "held": 3},
        "late_states": 15904,
    }
    text = _table_text(fault)
    assert "my8 (realtime; fault delay=100ms)" in text
    rows = {
        ln.split("│")[1].strip(): ln.split("│")[2].strip() for ln in text.splitlines() if ln.count("│") == 3
    }
    assert rows["command lead (commands planned ahead)"] == "12 ticks (0.12 s)"
    assert rows["world: commands stopped / held (robot-ticks)"] == "56 / 3"
    assert rows["late states (robot-ticks)"] == "15904"
    clean = _table_text({**base, "world": {"stopped": 0, "held": 0}, "late_states": 0})
    assert "my8 (realtime)" in clean and "fault" not in clean and "late states" not in clean


def test_simulate_writes_the_resolved_scenario_beside_its_log(tmp_path) -> None:
    """simulate's run directory has scenario.toml as run's has (issue 27.10): the scenario as
    run, --robots, --duration and --set applied; simulating that file gives the same ticks."""
    import numpy as np

    from fincoop_net.rundata import load_run
    from fincoop_net.scenario import load

    a, b = tmp_path / "a", tmp_path / "b"
    args = ["--robots", "7", "--duration", "1.5", "--set", "algorithm.eta=tanh", "--no-plot"]
    r = CliRunner().invoke(app, ["simulate", "paper-ring5", *args, "-o", str(a)])
    assert r.exit_code == 0, r.output
    scn = load(a / "scenario.toml")
    assert (scn.n, scn.duration, scn.params.eta) == (7, 1.5, "tanh")
    r = CliRunner().invoke(app, ["simulate", str(a / "scenario.toml"), "--no-plot", "-o", str(b)])
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(load_run(a).positions, load_run(b).positions)
