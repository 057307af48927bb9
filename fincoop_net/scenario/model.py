"""The scenario as data: Scenario, its workspace and obstacles, the error a bad one raises."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from fincoop_net.core.controller import Body
from fincoop_net.core.params import LawParams
from fincoop_net.core.trajectories import Trajectory

DEFAULT_SCENARIO = "paper-ring5"
DEFAULT_DURATION = 40.0
DEFAULT_RATE = 100.0
MAX_TICKS = 10**8  # a run longer than this is a typo, not a plan
MAX_PATH_SAMPLES = 20001  # target-path check resolution cap (one sample per tick below it)
# The automatic formation keeps its slots' paths clear of obstacles at this many points of
# the run (a slot n x samples x obstacles array per packing round, at load).
FORMATION_PATH_SAMPLES = 1001
# No scenario key nests deeper than 4 (a table, an array of pairs, a pair); a file nested far
# deeper is refused before anything recurses into it.
MAX_NESTING = 16

Vec = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be used. ``str(e)`` is one line per problem; ``e.errors`` lists them."""

    def __init__(self, errors: list[str] | str) -> None:
        self.errors = [errors] if isinstance(errors, str) else list(errors)
        super().__init__("\n".join(self.errors))


@dataclass(frozen=True)
class Obstacle:
    center: Vec
    radius: float


@dataclass(frozen=True)
class Workspace:
    min: Vec
    max: Vec

    def halfplanes(self) -> list[tuple[Vec, float]]:
        """The four walls as (n, h) with n^T x <= h and unit n (docs/model.md §2)."""
        return [
            ((1.0, 0.0), self.max[0]),
            ((-1.0, 0.0), -self.min[0]),
            ((0.0, 1.0), self.max[1]),
            ((0.0, -1.0), -self.min[1]),
        ]


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float
    rate: float
    radius: float
    initial: tuple[Vec, ...]
    graph: tuple[tuple[int, ...], ...]
    formation: tuple[Vec, ...]  # d_i, zeros when the file has none
    params: LawParams
    target: Trajectory
    workspace: Workspace
    obstacles: tuple[Obstacle, ...]
    body: str  # "disk" (radius r) or "point"
    kinematics: str  # "single-integrator" or "unicycle"
    max_turn_rate: float | None  # rad/s; None: unlimited
    control_offset: float  # m, the unicycle's look-ahead point
    headings: tuple[float, ...]  # rad, one per robot
    sensing_range: float  # m
    formation_auto: bool  # a disk swarm whose file gives no formation: offsets to be packed
    world_engine: str  # "builtin" or "irsim"
    sensing_delay_ticks: int
    max_command_age_ticks: int
    command_lead_ticks: int
    # "rigid": constant offsets; "trail": d_i(t) = U(t + tau_i) - U(t), the slots on the
    # target's own path, tau_i = formation_lags[i] (an automatic formation where no rigid
    # one fits, core/formation.py); formation holds d_i(0)
    formation_kind: str = "rigid"
    formation_lags: tuple[float, ...] = ()
    # a trail in lanes: slot i on the curve formation_lanes[i] m left of the path,
    # d_i(t) = U(t + tau_i) + w_i n(t + tau_i) - U(t) (core/formation.py); (): all on the path
    formation_lanes: tuple[float, ...] = ()
    # the lanes' common sideways shift delta(s) along the path (lanes.Shift), or None
    formation_shift: Any = None
    pose_noise: float = 0.0  # m: how far a measured plant's poses may be off (world.pose_noise)
    # "direct": the slots are U(t) + d_i from t = 0 (the paper's approach); "synchronized":
    # every slot starts at its robot and all reach d_i together (core/approach.py)
    approach: str = "direct"
    # Where it came from and the dict it was built from: not part of what the scenario *is*.
    source: str = field(default="<dict>", compare=False)
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    # What the loader noticed but let run (e.g. a target path through an obstacle): the
    # law keeps every robot clear, so the swarm follows as closely as it safely can.
    warnings: tuple[str, ...] = field(default=(), compare=False)
    # What messages call the scenario: the file the user gave (``my8.toml``), also where a
    # run's processes load the run directory's copy of it (``to_toml``'s ``origin``).
    label: str = field(default="<dict>", compare=False)

    @property
    def n(self) -> int:
        return len(self.initial)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def ticks(self) -> int:
        return round(self.duration * self.rate)

    def command_lead(self, mode: str) -> int:
        """The lead a run of ``mode`` plans its commands with (docs/plant.md): the scenario's
        ``command_lead_ticks`` in realtime; lockstep waits for every command, so 0."""
        return self.command_lead_ticks if mode == "realtime" else 0

    def command_hold(self, mode: str) -> int:
        """The ticks a late command is held for (``max_command_age_ticks``) in realtime; 0 in
        lockstep, where no command is late."""
        return self.max_command_age_ticks if mode == "realtime" else 0

    @cached_property
    def approach_plan(self):
        """The synchronized approach (core/approach.Approach), or None: constant offsets."""
        from fincoop_net.core.approach import from_scenario

        return from_scenario(self)

    @cached_property
    def body_model(self) -> Body:
        """What a controller must know of its body (the same for every robot), made once."""
        return Body.from_scenario(self)
