"""The distributed runtime's commands: ``fincoop run`` and one command per role (``robot``,
``clock``, ``monitor``, ``world``), built from net/options.py (docs/runtime.md)."""

from __future__ import annotations

import typer

from fincoop_net.cli.app import SET_HELP, _console, _draw, app, fail, fail_scenario, run_args, warn_scenario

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
