"""The `fincoop` command line: parse, call one function, print. Nothing else lives here."""

from __future__ import annotations

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="fincoop-net: cooperative target tracking by robot swarms over Eclipse Zenoh.",
)


def fail(message: str, code: int = 2) -> None:
    """One line on stderr, non-zero exit: the contract for every bad input."""
    typer.echo(f"fincoop: error: {message}", err=True)
    raise typer.Exit(code)


# Commands are added below, one block each (simulate, scenarios, run, robot, clock,
# monitor, replay, export, bench). Keep each block thin: parse, call, print.


def _load_scenario(scenario: str | None, robots: int | None = None, duration: float | None = None):
    from fincoop_net.scenario import ScenarioError, load, with_overrides

    try:
        scn = load(scenario)
        if robots is not None or duration is not None:
            scn = with_overrides(scn, robots=robots, duration=duration)
    except ScenarioError as e:
        fail(str(e))
    return scn


@app.command()
def simulate(
    scenario: str = typer.Argument(None, help="Built-in name or path to a .toml (default paper-ring5)."),
    out: str = typer.Option(None, "--out", "-o", help="Run directory (default logs/<scenario>-<UTC time>/)."),
    duration: float = typer.Option(None, "--duration", help="Override the scenario's duration (s)."),
    robots: int = typer.Option(None, "--robots", "-n", help="Override the number of robots."),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Draw the replay figures into the run dir."),
) -> None:
    """Run the whole swarm in one process, deterministically, and write a run directory."""
    from pathlib import Path

    from rich.console import Console

    from fincoop_net.rundir import default_out_dir, simulate_to_dir, summary_table

    scn = _load_scenario(scenario, robots, duration)
    out_dir = Path(out) if out else default_out_dir(scn.name)
    summary = simulate_to_dir(scn, out_dir)
    console = Console()
    console.print(summary_table(summary))
    if plot:
        _draw(out_dir, console)
    console.print(f"run directory: {out_dir}")


def _draw(run_dir, console) -> None:
    """Replay figures at the end of a run; a plotting failure never fails the run."""
    try:
        from fincoop_net.replay import draw_run
    except ImportError:
        return
    try:
        files = draw_run(run_dir)
        console.print(f"figures: {', '.join(str(f.name) for f in files)}")
    except Exception as e:  # noqa: BLE001 - the run's data is safe; say why there is no picture
        console.print(f"[yellow]figures not drawn: {e}[/yellow]")


@app.command()
def scenarios() -> None:
    """List the built-in scenarios, one line each."""
    from fincoop_net.scenario import describe_builtins

    rows = describe_builtins()
    width = max(len(n) for n, _ in rows)
    for name, desc in rows:
        typer.echo(f"{name:<{width}}  {desc}")
