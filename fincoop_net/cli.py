"""The `fincoop` command line: parse, call one function, print. Nothing else lives here."""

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


# Commands are added below, one block each (simulate, scenarios, run, robot, clock,
# monitor, replay, export, bench). Keep each block thin: parse, call, print.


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


# --- distributed runtime: run, robot, clock, monitor (fincoop_net/net, docs/runtime.md) ---

_MODE_HELP = "lockstep (deterministic, equals simulate) or realtime (clock at the scenario rate)."
_CONNECT = typer.Option([], "--connect", "-e", help="Zenoh endpoint to connect to (repeatable).")
_LISTEN = typer.Option([], "--listen", "-l", help="Zenoh endpoint to listen on (repeatable): be a router.")
_CONFIG = typer.Option(None, "--config", "-c", help="Zenoh JSON5 config file (-e/-l still apply).")
_RUN_LISTEN = typer.Option([], "--listen", "-l", help="Extra Zenoh endpoint where outside sessions join.")
_FAULT = typer.Option(
    [], "--fault", help="Fault to inject (repeatable): delay=100ms,jitter=20ms, kill=3@4s (docs/faults.md)."
)
_PROCESS = typer.Option([], "--process", hidden=True, help="ROLE=PID for summary.json.")
_PROGRESS = typer.Option(None, "--progress/--no-progress", help="Live display (default: if a terminal).")
_SCENARIO = typer.Option(None, "--scenario", "-s", help="Built-in name or .toml path (default paper-ring5).")


_VIEW_HELP = "Serve the run live to Foxglove on ws://localhost:8765 (a fincoop view beside the run)."
_VIEW_AT_HELP = "Serve the live view on this address instead (implies --view; port 0: any free port)."


def _looks_like_address(text: str) -> bool:
    """HOST:PORT or :PORT that is no file: the old ``--view HOST:PORT`` spelling."""
    import os
    import re

    return not os.path.exists(text) and re.fullmatch(r"[\w.\-\[\]:]*:\d+", text) is not None


def _role_exit(result) -> None:
    if result.code:
        fail(result.reason, result.code)


@app.command()
def run(
    scenario: str = typer.Argument(None, help="Built-in name or path to a .toml (default paper-ring5)."),
    robots: int = typer.Option(None, "--robots", "-n", help="Override the number of robots."),
    mode: str = typer.Option("realtime", "--mode", "-m", help=_MODE_HELP),
    out: str = typer.Option(None, "--out", "-o", help="Run directory (default logs/<scenario>-<UTC time>/)."),
    duration: float = typer.Option(None, "--duration", help="Override the scenario's duration (s)."),
    listen: list[str] = _RUN_LISTEN,
    fault: list[str] = _FAULT,
    swarm: str = typer.Option(None, "--swarm", help="Swarm name in the keys (default: scenario name)."),
    progress: bool = _PROGRESS,
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Draw the replay figures into the run dir."),
    settings: list[str] = typer.Option(None, "--set", help=SET_HELP),
    connect: list[str] = typer.Option(
        [], "--connect", "-e", help="Join this Zenoh router instead of starting one (repeatable)."
    ),
    config: str = typer.Option(
        None, "--config", "-c", help="Zenoh JSON5 config (e.g. TLS) for every process of the run."
    ),
    view: bool = typer.Option(False, "--view", help=_VIEW_HELP),
    view_at: str = typer.Option(None, "--view-at", metavar="HOST:PORT", help=_VIEW_AT_HELP),
    plant: str = typer.Option(
        "world",
        "--plant",
        help="world: spawn the world (the built-in plant); external: an outside plant "
        "(a bridge to real robots, another simulator) joins on --listen (docs/plant.md); self: no plant, "
        "each robot moves itself as a point; ros2: ROS 2 robots over rmw_zenoh (docs/ros2.md).",
    ),  # fmt: skip
    force: bool = typer.Option(
        False,
        "--force",
        help="Start even if this machine's memory or process limits look too small, or its cores "
        "cannot serve the clock's rate.",
    ),
    ros2: bool = typer.Option(False, "--ros2", help="Every process is also a ROS 2 node (docs/ros2.md).",
                              rich_help_panel="ROS 2"),
    ros_distro: str = typer.Option("jazzy", "--ros-distro", help="humble, jazzy, kilted or rolling.",
                                   rich_help_panel="ROS 2"),
    ros_domain: int = typer.Option(0, "--ros-domain", help="ROS 2 domain id.", rich_help_panel="ROS 2"),
    ros_namespace: str = typer.Option("/fincoop", "--ros-namespace", help="Namespace of the swarm's nodes.",
                                      rich_help_panel="ROS 2"),
    cmd_topic: str = typer.Option(None, "--cmd-topic", help="--plant ros2: velocity topic of robot {i} "
                                  "(default /robot{i}/cmd_vel).", rich_help_panel="ROS 2"),
    pose_topic: str = typer.Option(None, "--pose-topic", help="--plant ros2: pose topic of robot {i} "
                                   "(default /robot{i}/odom).", rich_help_panel="ROS 2"),
    pose_type: str = typer.Option(None, "--pose-type", help="--plant ros2: odom (Odometry, default) or "
                                  "pose (PoseStamped).", rich_help_panel="ROS 2"),
    twist: str = typer.Option(None, "--twist", help="--plant ros2: plain (Twist, default) or stamped "
                              "(TwistStamped).", rich_help_panel="ROS 2"),
    pose_timeout: float = typer.Option(None, "--pose-timeout", help="--plant ros2: a robot whose pose is "
                                       "older than S s is stopped (default max(0.1 s, 1 + "
                                       "max_command_age_ticks ticks)).", rich_help_panel="ROS 2"),
    odom_origin: list[str] = typer.Option([], "--odom-origin", help="--plant ros2: I=X,Y[,TH], robot I's "
                                          "odometry origin in the scenario frame.", rich_help_panel="ROS 2"),
    restart: list[str] = typer.Option(
        [],
        "--restart",
        help="robots: start a robot that dies again; it rejoins the running swarm "
        "(docs/runtime.md, Restarts).",
    ),
) -> None:  # fmt: skip
    """Spawn the clock, monitor, world and N robot processes on this machine over Zenoh; supervise them."""
    import os
    import sys

    from fincoop_net.net.host import load_warning
    from fincoop_net.net.launcher import plan_run, run_swarm
    from fincoop_net.net.ros2_plant import ros_run_options
    from fincoop_net.rundir import summary_table
    from fincoop_net.scenario import ScenarioError
    from fincoop_net.summary import read_summary

    view_ep = None
    own_listen = list(listen)  # the user's endpoints (the view gets one more of its own)
    if view or view_at is not None:  # a live view beside the run, on an extra endpoint (fincoop_net/view.py)
        from fincoop_net.net.session import free_port, loopback_endpoint
        from fincoop_net.view import parse_ws

        try:
            parse_ws(view_at, "--view-at")
        except ValueError as e:
            fail(str(e))
        if scenario and not view_at and _looks_like_address(scenario):
            fail(f"--view takes no address ({scenario!r} is not a scenario): give --view-at {scenario}")
        view_ep = loopback_endpoint(free_port())
        listen = [*listen, view_ep]
    try:
        plan = plan_run(
            scenario,
            robots=robots,
            duration=duration,
            mode=mode,
            out=out,
            listen=listen,
            swarm=swarm,
            progress=progress,
            faults=fault,
            settings=settings or (),
            run_args=run_args,
            connect=connect,
            config=config,
            plant=plant,
            force=force,
            **ros_run_options(ros2, ros_distro, ros_domain, ros_namespace, cmd_topic, pose_topic, pose_type,
                              twist, odom_origin, pose_timeout),
            restart=restart,
        )  # fmt: skip
    except ScenarioError as e:
        fail_scenario(e)
    except ValueError as e:
        fail(str(e))
    warn_scenario(plan.scn)
    warning = load_warning(plan.scn.n, plan.scn.rate, plan.mode, os.cpu_count())
    if warning:
        print(f"fincoop: warning: {warning}", file=sys.stderr)
    if view_ep is None:
        _say_started(plan, own_listen)
        result = run_swarm(plan)
    else:
        from fincoop_net.view import ViewError, view_beside

        try:
            with view_beside(plan, view_ep, view_at) as live:
                print(
                    f"fincoop: live view at {live.url} (open it in Foxglove: docs/replay.md)", file=sys.stderr
                )
                _say_started(plan, own_listen)
                result = run_swarm(plan)
        except ViewError as e:
            fail(str(e))
        if live.closing_line:
            print(f"fincoop: {live.closing_line}", file=sys.stderr)
    _role_exit(result)
    console = _console()
    console.print(summary_table(read_summary(plan.out_dir) or {}))
    if plot:
        _draw(plan.out_dir, console)
    console.print(f"run directory: {plan.out_dir}")


def _say_started(plan, listen: list[str]) -> None:
    """What the run is doing until its table comes, on stdout: without a terminal there is
    no live display, and a run of 20 s would say nothing for as long."""
    scn = plan.scn
    print(
        f"fincoop: running {scn.name}: {scn.n} robots, {plan.mode}, {scn.duration:g} s at "
        f"{scn.rate:g} Hz, into {plan.out_dir} (its table at the end; Ctrl-C stops the swarm)",
        flush=True,
    )
    if plan.plant == "external":
        where = (
            ", ".join(listen) if listen else "this run's router (-l tcp/0.0.0.0:7447 lets another host in)"
        )
        print(
            f"fincoop: --plant external: waiting for a plant to join on {where} and publish "
            f"fincoop/{plan.swarm}/robot/<id>/pose (docs/plant.md); the run starts when every "
            f"robot has its first pose",
            flush=True,
        )


def _role_command(role: str, cls, entry: str) -> None:
    """``fincoop <role>``, built from its options class (net/options.py): every field is an
    option (or the SCENARIO argument) with the flag and help written there; the command
    builds the options object and hands it to the role's entry ("module:function")."""
    import dataclasses
    import inspect
    import typing

    hints = typing.get_type_hints(cls)
    _KW = inspect.Parameter.KEYWORD_ONLY  # noqa: N806
    params = []
    for f in dataclasses.fields(cls):
        md = f.metadata
        hint = hints[f.name]
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        base = hint if not args else args[0]
        if typing.get_origin(hint) is tuple:
            ann, default = list[str], []
        else:
            ann = base
            default = f.default if f.default is not dataclasses.MISSING else ...
        if md["positional"]:
            param = typer.Argument(None, metavar="SCENARIO", help=md["help"])
            ann = str
        else:
            names = [md["flag"] + (f"/{md['neg']}" if md["neg"] else "")]
            names += [md["short"]] if md["short"] else []
            param = typer.Option(default, *names, help=md["help"], hidden=md["hidden"])
        params.append(inspect.Parameter(f.name, _KW, default=param, annotation=ann))
    # the old spelling, kept working: -s/--scenario NAME
    legacy = typer.Option(None, "--scenario", "-s", hidden=True, help="Deprecated: give SCENARIO instead.")
    params.append(inspect.Parameter("scenario_opt", _KW, default=legacy, annotation=str))

    def command(**kw) -> None:
        import importlib

        old = kw.pop("scenario_opt")
        if old is not None:
            if kw["scenario"] is not None:
                fail(f"give the scenario once: {kw['scenario']!r} or --scenario {old!r}")
            kw["scenario"] = old
        opts = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()})
        module, _, func = entry.partition(":")
        _role_exit(getattr(importlib.import_module(module), func)(opts))

    command.__signature__ = inspect.Signature(params)
    command.__annotations__ = {p.name: p.annotation for p in params}
    command.__doc__ = cls.HELP
    command.__name__ = role
    app.command(role)(command)


def _add_role_commands() -> None:
    import importlib.util

    from fincoop_net.net.options import ROLES

    for role, (cls, entry) in ROLES.items():
        if importlib.util.find_spec(entry.partition(":")[0]) is not None:  # a role not written yet: none
            _role_command(role, cls, entry)


_add_role_commands()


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
        files = bench_command(quick, json_out, markdown, scenario or None, duration, runtime)
    except BenchError as e:
        fail(str(e))
    for f in files:
        typer.echo(f"wrote {f}")
