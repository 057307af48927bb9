"""A robot's controller: its pose and the robots it senses in, a velocity command out.

This is the plant boundary of docs/model.md §10 seen from the robot. The plant (the world
role, an independent simulator, or a real robot with its localisation) owns the body and
reports its pose (x, y, heading of the body centre) at tick k, with the poses of the
robots within ``sensing_range``; the controller runs eq. (5) on its control point and
answers with a command for the body:

- ``single-integrator``: the control point is the body centre; the command is (vx, vy).
- ``unicycle`` (docs/model.md §9): the control point p = c + l (cos th, sin th) is steered
  with the near-identity map; the command is (v, omega), scaled by one common factor to
  ``max_speed`` / ``max_turn_rate`` (that keeps the direction of p', so the step stays in
  the cell), and by a second one when the arc the body drives over the tick could leave
  p farther than ``margin`` from the straight step the law planned. The law runs with the
  radius r + l + margin: the body disk of radius r around c lies in the disk r + l around
  p, and the arc stays within the margin.

Robots sensed at a pose that is Δt old, with speeds <= v_max, may have closed 2 v_max Δt
since: their buffered Voronoi rows use the buffer r_eff + 2 v_max (Δt + hold), ``hold`` the
time the plant may keep applying a command after its tick (docs/model.md §8). In simulate
and lockstep Δt = hold = 0, so both compute the same floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fincoop_net.core import bodies
from fincoop_net.core.agent import Agent, Neighbour, Tick
from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import StepResult

Vec = tuple[float, float]
Pose = tuple[float, float, float]  # x, y of the body centre (m), heading (rad)

KINEMATICS = ("single-integrator", "unicycle")
# Largest arc margin a unicycle's law keeps (a fraction of r): with loose or no limits the
# per-command scaling (Controller._arc_scale) keeps each tick's arc within it instead.
MAX_MARGIN_OF_R = 0.1
# The rows keep the control points 2 (r_eff + ROW_GAP_OF_R r) apart: a robot pressed against
# a row approaches it geometrically (each step stops a factor tau short), so without a gap
# the bodies would end a rounding error from touching.
ROW_GAP_OF_R = 0.05


@dataclass(frozen=True)
class Body:
    """What a controller must know of its body (the same for every robot of a scenario)."""

    kinematics: str
    radius: float  # r of the body disk around the centre
    l: float  # control offset; 0 for a single integrator
    margin: float  # arc margin kept by the law; 0 for a single integrator
    max_speed: float | None
    max_turn_rate: float | None
    disk: bool  # robots must not touch each other (body = "disk")

    @property
    def r_eff(self) -> float:
        """The radius the law protects around the control point."""
        return self.radius + self.l + self.margin

    @classmethod
    def from_scenario(cls, scn) -> Body:
        kin = getattr(scn, "kinematics", "single-integrator")
        vmax = scn.params.max_speed
        wmax = getattr(scn, "max_turn_rate", None)
        disk = getattr(scn, "body", "point") == "disk"
        if kin == "unicycle":
            l = float(scn.control_offset)
            margin = min(bodies.arc_margin(vmax, wmax, l, scn.dt), MAX_MARGIN_OF_R * scn.radius)
            return cls(kin, float(scn.radius), l, margin, vmax, wmax, disk)
        return cls(kin, float(scn.radius), 0.0, 0.0, vmax, wmax, disk)

    def point(self, pose: Pose) -> Vec:
        """The control point of a body at ``pose``."""
        if self.l == 0.0:
            return (pose[0], pose[1])
        return bodies.control_point((pose[0], pose[1]), pose[2], self.l)

    def centre(self, p: Vec, theta: float) -> Vec:
        """The body centre whose control point is ``p`` at heading ``theta``."""
        if self.l == 0.0:
            return p
        return (p[0] - self.l * math.cos(theta), p[1] - self.l * math.sin(theta))


@dataclass(frozen=True, slots=True)
class Sensed:
    """Robot ``id`` as the plant sensed it: its pose at tick ``k``."""

    id: int
    k: int
    pose: Pose


@dataclass(frozen=True, slots=True)
class Command:
    """A body command computed from the pose of tick ``k``: (vx, vy) in m/s for a single
    integrator, (v m/s, omega rad/s) for a unicycle."""

    k: int
    a: float
    b: float


def agent_world(scn, body: Body) -> World:
    """The static geometry the law sees: obstacles and walls for the radius r_eff."""
    return World.build(
        body.r_eff, [(o.center, o.radius) for o in scn.obstacles], scn.workspace.halfplanes()
    )


class Controller:
    """Robot i's controller: an ``Agent`` (eq. (5) on the control point) and its body."""

    def __init__(self, agent: Agent, body: Body, dt: float, hold_ticks: int = 0) -> None:
        self.agent = agent
        self.body = body
        self.dt = dt
        self.hold_ticks = hold_ticks  # ticks the plant may hold a late command (realtime)
        self.cmd: Command | None = None
        self.scale = 1.0  # last factor the unicycle's limits and arc margin applied

    @classmethod
    def from_scenario(cls, scn, i: int, hold_ticks: int = 0) -> Controller:
        body = Body.from_scenario(scn)
        pose = initial_pose(scn, i)
        agent = Agent(
            i, body.point(pose), scn.formation[i], scn.graph[i], scn.params, agent_world(scn, body), scn.rate
        )
        return cls(agent, body, scn.dt, hold_ticks)

    def sensed_rows(self, tick: Tick, sensed: Sequence[Sensed]) -> list[tuple[float, float, float]]:
        """(q_x, q_y, buffer) per sensed robot: its control point and its stale-grown buffer."""
        if not self.body.disk:
            return []
        b = self.body
        vmax = b.max_speed or 0.0
        hold = self.hold_ticks * self.dt
        out = []
        for s in sensed:
            age = max(0, tick.k - s.k) * self.dt
            q = b.point(s.pose)
            out.append((q[0], q[1], b.r_eff + ROW_GAP_OF_R * b.radius + 2.0 * vmax * (age + hold)))
        return out

    def command(
        self, tick: Tick, nbrs: dict[int, Neighbour], pose: Pose, pose_k: int, sensed: Sequence[Sensed] = ()
    ) -> tuple[Command, StepResult]:
        """The command for tick ``tick`` from the body's pose of tick ``pose_k``."""
        a = self.agent
        a.observe(self.body.point(pose), pose_k)
        res = a.act(tick, nbrs, self.sensed_rows(tick, sensed), 1.0 + self.hold_ticks)
        u = res.v
        if self.body.kinematics == "unicycle":
            v, w = bodies.si_to_unicycle(u, pose[2], self.body.l)
            lv, lw = bodies.limit(v, w, self.body.max_speed, self.body.max_turn_rate)
            s = lv / v if v != 0.0 else (lw / w if w != 0.0 else 1.0)
            s = min(s, self._arc_scale(lv, lw))
            if s < 1.0:
                a.scale_last(s)
            self.scale = s
            self.cmd = Command(tick.k, s * v, s * w)
        else:
            self.scale = 1.0
            self.cmd = Command(tick.k, u[0], u[1])
        return self.cmd, a.last

    def _arc_scale(self, v: float, w: float) -> float:
        """1, or the factor that keeps this tick's arc within the margin (the deviation from
        the straight step, (|v| + l |omega|) |omega| dt^2 / 2, scales with its square)."""
        dev = (abs(v) + self.body.l * abs(w)) * abs(w) * self.dt * self.dt / 2.0
        if dev <= self.body.margin or dev == 0.0:
            return 1.0
        return math.sqrt(self.body.margin / dev)


def initial_pose(scn, i: int) -> Pose:
    """Robot i's body pose at t = 0: its start and its heading (``robots.headings``)."""
    x, y = scn.initial[i]
    headings = getattr(scn, "headings", ())
    th = float(headings[i]) if i < len(headings) else 0.0
    return (float(x), float(y), th)
