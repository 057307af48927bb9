"""What each role process is started with: one frozen dataclass per role, described once.

The CLI builds its ``fincoop robot|clock|monitor|world`` commands from these classes (each
field's metadata holds its flag, short name and help), and the launcher builds the same
objects and turns them into a command line with ``to_argv()``: one description of every
role option, for the user's command line and the launcher's alike. Adding a role is one
class here and one row in ``ROLES``.

This module imports nothing heavy (no typer, no zenoh): the launcher and the spawner use it.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar

MODE_HELP = "lockstep (deterministic, equals simulate) or realtime (clock at the scenario rate)."
SCENARIO_HELP = "Built-in name or path to a .toml (default paper-ring5)."


def opt(flag: str, help: str, *, short: str = "", neg: str = "", hidden: bool = False, default: Any = None,
        factory: Any = None, required: bool = False, positional: bool = False) -> Any:  # fmt: skip
    """A dataclass field that is also a command-line option (``neg``: the --no-... form of a flag)."""
    md = {"flag": flag, "short": short, "neg": neg, "help": help, "hidden": hidden}
    md |= {"required": required, "positional": positional}
    if factory is not None:
        return field(default_factory=factory, metadata=md)
    if required:
        return field(metadata=md)
    return field(default=default, metadata=md)


@dataclass(frozen=True, kw_only=True)
class RoleOptions:
    """What every role takes: the scenario, the mode and swarm, and its Zenoh session."""

    ROLE: ClassVar[str] = ""
    scenario: str | None = opt("SCENARIO", SCENARIO_HELP, positional=True)
    mode: str = opt("--mode", MODE_HELP, short="-m", default="realtime")
    swarm: str | None = opt("--swarm", "Swarm name (default: scenario name).")
    robots: int | None = opt("--robots", "Override the number of robots.", short="-n")
    duration: float | None = opt("--duration", "Override the scenario's duration (s).")
    settings: tuple[str, ...] = opt(
        "--set", "Set a scenario key, e.g. --set algorithm.consensus=sign (repeatable).", factory=tuple
    )
    connect: tuple[str, ...] = opt("--connect", "Zenoh endpoint to connect to (repeatable).", short="-e",
                                   factory=tuple)  # fmt: skip
    listen: tuple[str, ...] = opt("--listen", "Zenoh endpoint to listen on (repeatable): be a router.",
                                  short="-l", factory=tuple)  # fmt: skip
    config: str | None = opt("--config", "Zenoh JSON5 config file (-e/-l still apply).", short="-c")
    # ROS 2 over rmw_zenoh (net/ros2.py, docs/ros2.md)
    ros2: bool = opt("--ros2", "Also be a ROS 2 node: publish this role's ROS 2 topics (docs/ros2.md).",
                     neg="--no-ros2", default=False)  # fmt: skip
    ros_distro: str = opt("--ros-distro", "ROS 2 distro of the peers: humble, jazzy, kilted, rolling.",
                          default="jazzy")  # fmt: skip
    ros_domain: int = opt("--ros-domain", "ROS 2 domain id (ROS_DOMAIN_ID).", default=0)
    ros_namespace: str = opt("--ros-namespace", "ROS 2 namespace of the swarm's nodes and topics.",
                             default="/fincoop")  # fmt: skip

    def to_argv(self) -> list[str]:
        """The ``fincoop <role> ...`` arguments that parse back into this object (defaults left out)."""
        argv = [self.ROLE]
        for f in fields(self):
            v, md = getattr(self, f.name), f.metadata
            default = f.default_factory() if f.default_factory is not MISSING else f.default
            if md["positional"]:
                if v is not None:
                    argv.append(str(v))
            elif v == default and not md["required"]:
                continue
            elif isinstance(v, bool):
                argv.append(md["flag"] if v else md["neg"])
            elif isinstance(v, tuple):
                for x in v:
                    argv += [md["flag"], str(x)]
            else:
                argv += [md["flag"], repr(v) if isinstance(v, float) else str(v)]
        return argv


@dataclass(frozen=True, kw_only=True)
class RobotOptions(RoleOptions):
    ROLE: ClassVar[str] = "robot"
    HELP: ClassVar[str] = "Run one robot process (for a LAN: one per machine)."
    robot_id: int = opt("--id", "Robot number, 0..N-1.", short="-i", required=True)
    start_timeout: float | None = opt("--start-timeout", "Give up if no tick in S s (default: wait).")
    via: tuple[str, ...] = opt(
        "--via", "J=ENDPOINT: hear neighbour J's state on its own session there (repeatable).", factory=tuple
    )
    start: str | None = opt("--start", "X,Y: rejoin a running swarm from this position.")
    start_tick: int = opt("--start-tick", "The tick --start belongs to.", default=0)
    clock_grace: float = opt(
        "--clock-grace", "Wait S s for a clock that vanished without a stop message.", default=1.0
    )
    start_vel: str | None = opt("--start-vel", "VX,VY: the velocity of the --start state.")
    rejoin: bool = opt(
        "--rejoin", "Without --start: resume from the newest state the swarm holds.", neg="--no-rejoin",
        default=True,
    )  # fmt: skip
    plant: str = opt(
        "--plant", "world: a controller of the body the world role (or a bridge) moves; self: move "
        "itself as a point, no plant.", default="world",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class ClockOptions(RoleOptions):
    ROLE: ClassVar[str] = "clock"
    HELP: ClassVar[str] = "Run the clock process: owns the target, paces the ticks."
    wait_monitor: bool = opt(
        "--wait-monitor", "Start once a monitor is up.", neg="--no-monitor", default=True
    )
    start_timeout: float | None = opt("--start-timeout", "Give up if not ready in S s.")
    resume_tick: int | None = opt(
        "--resume-tick", "Take over a running swarm whose last tick was K (restarted clock)."
    )
    t0_wall: float | None = opt("--t0-wall", "With --resume-tick: wall time of tick 0.")
    rejoin_wait: float = opt(
        "--rejoin-wait", "Lockstep: wait S s for a robot that left to come back (0: stop).", default=0.0
    )


@dataclass(frozen=True, kw_only=True)
class MonitorOptions(RoleOptions):
    ROLE: ClassVar[str] = "monitor"
    HELP: ClassVar[str] = "Run the monitor process: records the swarm into a run directory."
    out: str | None = opt("--out", "Run directory (default logs/<scenario>-<UTC time>/).", short="-o")
    progress: bool | None = opt("--progress", "Live display (default: if a terminal).", neg="--no-progress")
    table: bool = opt("--table", "Print the summary table at the end.", neg="--no-table", default=True)
    processes: tuple[str, ...] = opt("--process", "ROLE=PID for summary.json.", hidden=True, factory=tuple)
    launched_at: float | None = opt("--launched-at", "Wall time of the launch.", hidden=True)
    resume: bool = opt(
        "--resume", "Append to the run log in --out (a restarted monitor); records the gap.",
        neg="--no-resume", default=False,
    )  # fmt: skip
    window: float = opt("--window", "Realtime: a record waits S s for late states.", default=0.5)
    clock_grace: float = opt(
        "--clock-grace", "Wait S s for a clock that vanished without a stop message.", default=5.0
    )
    faults: tuple[str, ...] = opt(
        "--fault", "A --fault SPEC of the run (repeatable): only its fault records are logged.", factory=tuple
    )


@dataclass(frozen=True, kw_only=True)
class WorldOptions(RoleOptions):
    """The world process (the plant that moves the robots)."""

    ROLE: ClassVar[str] = "world"
    HELP: ClassVar[str] = "Run the world process: the plant that moves the robots."
    clock_grace: float = opt(
        "--clock-grace", "Wait S s for a clock that vanished without a stop message.", default=2.0
    )
    # --plant ros2: ROS 2 robots are the plant, this process their bridge (net/ros2_plant.py)
    ros2_plant: bool = opt("--ros2-plant", "Bridge to ROS 2 robots instead of moving bodies.",
                           neg="--no-ros2-plant", default=False)  # fmt: skip
    cmd_topic: str = opt("--cmd-topic", "ROS 2 velocity topic of robot {i}.", default="/robot{i}/cmd_vel")
    pose_topic: str = opt("--pose-topic", "ROS 2 pose topic of robot {i}.", default="/robot{i}/odom")
    pose_type: str = opt("--pose-type", "odom (nav_msgs/Odometry) or pose (PoseStamped).", default="odom")
    twist: str = opt("--twist", "plain (geometry_msgs/Twist) or stamped (TwistStamped).", default="plain")
    pose_timeout: float | None = opt(
        "--pose-timeout", "A robot whose pose is older than S s is stopped (default max(0.1 s, 1 + "
        "max_command_age_ticks ticks)).",
    )  # fmt: skip
    odom_origin: tuple[str, ...] = opt(
        "--odom-origin", "I=X,Y[,TH]: robot I's odometry origin in the scenario frame (repeatable).",
        factory=tuple,
    )  # fmt: skip


# role -> (options class, "module:function" of its entry, which takes the options object).
ROLES: dict[str, tuple[type[RoleOptions], str]] = {
    "robot": (RobotOptions, "fincoop_net.net.robot:main"),
    "clock": (ClockOptions, "fincoop_net.net.clock:main"),
    "monitor": (MonitorOptions, "fincoop_net.net.monitor:main"),
    "world": (WorldOptions, "fincoop_net.net.world:main"),
}
