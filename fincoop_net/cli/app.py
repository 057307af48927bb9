"""The `fincoop` app itself: the Typer app and its plain-flag help, ``--version``, ``run_args``
(a command line run in this process), and the one-line errors every command reports with."""

from __future__ import annotations

import typer
import typer.core


class _PlainFlags:
    """Help shows a plain flag (``--force``, ``--help``) with no value type: Typer 0.29
    prints ``<bool>`` beside every flag, older ones nothing. An empty metavar is shown as
    nothing by every Typer in the range pyproject allows; a flag takes no value to parse."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for p in params:
            if getattr(p, "is_flag", False) and p.metavar is None:
                p.metavar = ""
        return params


class _Command(_PlainFlags, typer.core.TyperCommand):
    pass


class _Group(_PlainFlags, typer.core.TyperGroup):
    pass


class _App(typer.Typer):
    def command(self, *args, **kwargs):
        kwargs.setdefault("cls", _Command)
        return super().command(*args, **kwargs)


app = _App(
    cls=_Group,
    add_completion=True,
    no_args_is_help=True,
    help="fincoop-net: cooperative target tracking by robot swarms over Eclipse Zenoh.",
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"fincoop {version('fincoop-net')}")
        except PackageNotFoundError:
            from fincoop_net import __version__

            typer.echo(f"fincoop {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """fincoop-net: cooperative target tracking by robot swarms over Eclipse Zenoh."""


def run_args(args: list[str]) -> int:
    """``fincoop ARGS`` in this process; its exit code (the launcher's pre-forked robots run
    their command line through this: net/spawner.py gets it as a callable)."""
    import sys

    try:
        app(args=args, prog_name="fincoop")
    except SystemExit as e:
        if e.code is None:
            return 0
        if isinstance(e.code, int):
            return e.code
        print(e.code, file=sys.stderr)
        return 1
    return 0


def fail(message: str, code: int = 2) -> None:
    """One line on stderr, non-zero exit: the contract for every bad input."""
    typer.echo(f"fincoop: error: {message}", err=True)
    raise typer.Exit(code)


def _load_scenario(
    scenario: str | None,
    robots: int | None = None,
    duration: float | None = None,
    settings: list[str] | None = None,
):
    """The scenario as ``resolve`` makes it; a bad one is every problem, one line each (exit 2)."""
    from fincoop_net.scenario import ScenarioError, resolve

    try:
        scn = resolve(scenario, robots=robots, duration=duration, settings=settings or ())
    except ScenarioError as e:
        fail_scenario(e)
    warn_scenario(scn)
    return scn


def fail_scenario(e) -> None:
    """A ScenarioError as every command reports it: each problem its own line, exit 2."""
    for problem in e.errors:
        typer.echo(f"fincoop: error: {problem}", err=True)
    raise typer.Exit(2)


def warn_scenario(scn, rest: str | None = "summary.json") -> None:
    """One stderr line per loader warning, e.g. a target path through an obstacle: the first
    three and where the others are (``rest``), or all of them (``rest`` None)."""
    import sys

    shown = scn.warnings if rest is None else scn.warnings[:3]
    for w in shown:
        print(f"fincoop: warning: {w}", file=sys.stderr)
    if len(scn.warnings) > len(shown):
        print(f"fincoop: warning: (+{len(scn.warnings) - len(shown)} more in {rest})", file=sys.stderr)


SET_HELP = "Set a scenario key, e.g. --set algorithm.consensus=sign (repeatable)."


def _console():
    """The run table's console: a pipe or a file gets 120 columns, not rich's 80 (the
    table's long rows would wrap into two lines each)."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=120)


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
