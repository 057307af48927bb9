"""The commands that need no network: ``fincoop simulate``, ``scenarios``, ``validate``."""

from __future__ import annotations

import typer

from fincoop_net.cli.app import SET_HELP, _console, _draw, _load_scenario, app, fail, warn_scenario


@app.command()
def simulate(
    scenario: str = typer.Argument(None, help="Built-in name or path to a .toml (default paper-ring5)."),
    out: str = typer.Option(None, "--out", "-o", help="Run directory (default logs/<scenario>-<UTC time>/)."),
    duration: float = typer.Option(None, "--duration", help="Override the scenario's duration (s)."),
    robots: int = typer.Option(None, "--robots", "-n", help="Override the number of robots."),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Draw the replay figures into the run dir."),
    settings: list[str] = typer.Option(None, "--set", help=SET_HELP),
) -> None:
    """Run the whole swarm in one process, deterministically, and write a run directory."""
    from pathlib import Path

    from fincoop_net.rundir import (
        Interrupted,
        OutDirError,
        RunDirError,
        default_out_dir,
        interruptible,
        prepare_out_dir,
        simulate_to_dir,
        summary_table,
    )
    from fincoop_net.runlog import RunLogError
    from fincoop_net.sim import NonFiniteState

    scn = _load_scenario(scenario, robots, duration, settings)
    out_dir = Path(out) if out else default_out_dir(scn.name)
    try:
        prepare_out_dir(out_dir)
    except OutDirError as e:
        fail(str(e))
    try:
        with interruptible():
            summary = simulate_to_dir(scn, out_dir)
    except Interrupted as e:
        fail(f"interrupted; the ticks run so far are in {out_dir}/run.fclog", 128 + e.signum)
    except (RunDirError, RunLogError) as e:
        fail(str(e), 1)
    except NonFiniteState as e:
        fail(f"run stopped: {e}; the ticks before it are in {out_dir}/run.fclog", 1)
    console = _console()
    console.print(summary_table(summary))
    if plot:
        _draw(out_dir, console)
    console.print(f"run directory: {out_dir}")


@app.command()
def scenarios() -> None:
    """List the built-in scenarios, one line each."""
    from fincoop_net.scenario import describe_builtins

    rows = describe_builtins()
    width = max(len(n) for n, _ in rows)
    for name, desc in rows:
        typer.echo(f"{name:<{width}}  {desc}")


@app.command()
def validate(
    files: list[str] = typer.Argument(None, metavar="FILE...", help="Scenario files (or built-in names)."),
    schema: bool = typer.Option(False, "--schema", help="Print the scenario format's JSON Schema and exit."),
) -> None:
    """Check scenario files without running them: one "ok" line each, or the errors (exit 2)."""
    import json

    from fincoop_net.core.arrival import formation_line
    from fincoop_net.scenario import ScenarioError, load
    from fincoop_net.scenario import schema as scenario_schema

    if schema:
        typer.echo(json.dumps(scenario_schema(), indent=2))
        return
    if not files:
        fail("give one or more scenario files (or --schema)")
    bad = 0
    for f in files:
        try:
            scn = load(f)
        except ScenarioError as e:
            for problem in e.errors:  # every problem at once, one line each (docs/scenarios.md)
                typer.echo(f"fincoop: error: {problem}", err=True)
            bad += 1
            continue
        warn_scenario(scn, rest=None)  # validate writes no summary: every warning here
        typer.echo(f"{f}: ok")
        typer.echo(f"  {formation_line(scn)}")
    if bad:
        raise typer.Exit(2)
