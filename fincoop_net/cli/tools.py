"""The commands on a run and its files: ``fincoop view``, ``replay``, ``export``, ``bench``."""

from __future__ import annotations

import typer

from fincoop_net.cli.app import app, fail
from fincoop_net.cli.swarm import _CONFIG, _CONNECT, _LISTEN, _SCENARIO, _role_exit


@app.command()
def view(
    scenario: str = _SCENARIO,
    swarm: str = typer.Option(None, "--swarm", help="Swarm name (default: scenario name)."),
    robots: int = typer.Option(None, "--robots", "-n", help="Override the number of robots."),
    duration: float = typer.Option(None, "--duration", help="Override the scenario's duration (s)."),
    connect: list[str] = _CONNECT,
    listen: list[str] = _LISTEN,
    config: str = _CONFIG,
    ws: str = typer.Option("127.0.0.1:8765", "--ws", help="HOST:PORT of the Foxglove WebSocket server."),
    fps: float = typer.Option(30.0, "--fps", help="At most this many frames a second."),
    backlog: int = typer.Option(64, "--backlog", help="Messages queued per client before the oldest drops."),
    ready_file: str = typer.Option(None, "--ready-file", hidden=True, help="Write the URL here when up."),
    connect_timeout: float = typer.Option(
        10.0, "--connect-timeout", hidden=True, help="Seconds to wait for the Zenoh router."
    ),
) -> None:
    """Join a running swarm read-only and serve it live to Foxglove (docs/replay.md, "Live view")."""
    from fincoop_net.view import main

    _role_exit(
        main(
            scenario,
            swarm=swarm,
            robots=robots,
            duration=duration,
            connect=tuple(connect),
            listen=tuple(listen),
            config=config,
            ws=ws,
            fps=fps,
            backlog=backlog,
            ready_file=ready_file,
            connect_timeout_s=connect_timeout,
        )
    )


@app.command()
def replay(
    log: str = typer.Argument(..., metavar="LOG_OR_RUN_DIR", help="A run directory or its run.fclog."),
    out: str = typer.Option(None, "--out", "-o", help="Write the files here (default: the run directory)."),
    fmt: str = typer.Option("png", "--format", "-f", help="Figure format: png, svg or pdf."),
    animate: bool = typer.Option(
        False, "--animate", help="Also write replay.gif (replay.mp4 where ffmpeg exists)."
    ),
) -> None:
    """Draw a recorded run from its log: paths, coordinates and errors over time (docs/replay.md)."""
    from fincoop_net.replay import ReplayError, RunLogError, replay_files

    try:
        files, notes = replay_files(log, out, fmt, animate)
    except (RunLogError, ReplayError) as e:
        fail(str(e))
    for f in files:
        typer.echo(str(f))
    for note in notes:
        typer.echo(f"fincoop: warning: {note}", err=True)


@app.command()
def export(
    run_path: str = typer.Argument(..., metavar="RUN", help="A run directory or its run.fclog."),
    out: str = typer.Option(None, "--out", "-o", help="Output file (default: <run dir>/run.mcap)."),
    rosbag2: bool = typer.Option(
        False, "--rosbag2", help="Write a rosbag2 directory instead (ROS 2 types; default <run dir>/rosbag2)."
    ),
) -> None:
    """Export a recorded run for other tools: MCAP, which Foxglove opens, or rosbag2 (docs/replay.md)."""
    from fincoop_net.export import export_mcap
    from fincoop_net.rundata import ReplayError, RunLogError, run_notes

    try:
        if rosbag2:  # for ROS 2 readers (fincoop_net/rosbag.py)
            from fincoop_net.rosbag import export_rosbag2

            bag = export_rosbag2(run_path, out)
            typer.echo(f"{bag.path} ({bag.messages} messages, rosbag2 with MCAP storage)")
            for note in run_notes(bag.run):
                typer.echo(f"fincoop: warning: {note}", err=True)
            return
        result = export_mcap(run_path, out)
    except (RunLogError, ReplayError) as e:
        fail(str(e))
    typer.echo(f"{result.path} ({result.messages} messages on {result.channels} channels)")
    for note in run_notes(result.run):
        typer.echo(f"fincoop: warning: {note}", err=True)


@app.command()
def bench(
    quick: bool = typer.Option(False, "--quick", help="The small version: shorter runs, fewer sizes."),
    json_out: str = typer.Option(None, "--json", help="Write every number as JSON to this file."),
    markdown: str = typer.Option(
        None, "--markdown", help="Write a report here (docs/benchmarks.md), its plot beside it."
    ),
    scenario: list[str] = typer.Option(
        [], "--scenario", "-s", help="Scenario for the baselines (repeatable; default: every built-in)."
    ),
    duration: float = typer.Option(None, "--duration", help="Override the baseline scenarios' duration (s)."),
    runtime: bool = typer.Option(True, "--runtime/--no-runtime", help="Also time fincoop run subprocesses."),
    stress_set: str = typer.Option(
        None, "--stress-set", help="Also ours, ORCA and BC-QP on these stress layouts, e.g. 0-39 (minutes)."
    ),
    profile: bool = typer.Option(
        False,
        "--profile",
        help="Only the cost of one robot-tick: in process, then one live run (docs/scaling.md).",
    ),
    robots: int = typer.Option(100, "--robots", "-n", help="--profile: robots (the scenario grown to N)."),
    rate: float = typer.Option(20.0, "--rate", help="--profile: the live run's clock rate (Hz)."),
) -> None:
    """Benchmarks and baselines: step cost, batch throughput, baseline laws, runtime latency."""
    from fincoop_net.bench.cli import BenchError, bench_command

    if profile:
        from fincoop_net.bench.profile import format_profile, profile_command

        name = scenario[0] if scenario else "lemniscate-ring8"
        res = profile_command(name, robots, rate, duration or 10.0, live=runtime, json_path=json_out)
        for line in format_profile(res):
            typer.echo(line)
        return
    try:
        files = bench_command(quick, json_out, markdown, scenario or None, duration, runtime, stress_set)
    except BenchError as e:
        fail(str(e))
    for f in files:
        typer.echo(f"wrote {f}")
