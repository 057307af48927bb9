"""A robot's controller: its pose and the robots it senses in, a velocity command out.

The plant boundary of docs/model.md §10 seen from the robot: the plant reports the body's
pose at tick k, with the poses of the robots within ``sensing_range``; the controller runs
eq. (5) on its control point and answers with a command for the body -- (vx, vy) for a
``single-integrator``, (v, omega) through the near-identity map for a ``unicycle``, scaled
to its limits and to the arc margin (docs/model.md §9). Sensed robots are buffered for their
age and the plant's hold (§8); with a command lead the command is for tick k + L, from the
pose it predicts there (§10, "Command lead"). In simulate and lockstep there is no age, hold
or lead, so both compute the same floats.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

from fincoop_net.core import bodies
from fincoop_net.core.agent import Agent, Neighbour, Tick, offset_schedule, tick_of
from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import StepResult

Vec = tuple[float, float]
Pose = tuple[float, float, float]  # x, y of the body centre (m), heading (rad)
SensedPose = tuple[int, float, float, float]  # a sensed robot: its id and its body's pose

KINEMATICS = ("single-integrator", "unicycle")
# Largest arc margin a unicycle's law keeps (a fraction of r): with loose or no limits the
# per-command scaling (Controller._arc_scale) keeps each tick's arc within it instead.
MAX_MARGIN_OF_R = 0.1
# The rows keep the control points 2 (r_eff + ROW_GAP_OF_R r) apart: a robot pressed against
# a row approaches it geometrically (each step stops a factor tau short), so without a gap
# the bodies would end a rounding error from touching.
ROW_GAP_OF_R = 0.05
# A body whose control point starts outside its cell (Controller._body_guards) closes on what
# it is beside only down to this gap (a fraction of r), never to contact.
BODY_GAP_OF_R = 0.025
# Where that guard leaves less than this share of the law's command, the robot turns on the
# spot towards the step instead (its body does not move), so it is not pinned facing in.
BODY_TURN_BELOW = 0.5
# A unicycle's control point that starts outside its cell (l ahead of a body beside an
# obstacle or a wall) gets that row relieved (Controller.relief): moved back to this far
# (a fraction of r) behind the point, so the barrier pushes the point out instead of
# pinning it at a floored slack.
RELIEF_CLEAR_OF_R = 0.5
# ... and so does one that ends up pressed against a row, within this (a fraction of r): the
# fraction-to-boundary rule halves its slack every tick it is steered in, down to the floor.
PIN_OF_R = 0.01
# A command planned for a predicted pose is applied only if the body is within this (a
# fraction of r, at the control point) of it: well inside the gap above, so a plant whose
# integration differs a little from ours (IR-SIM, hardware) can still apply it safely.
PREDICTION_TOL_OF_R = 0.01
# A measured plant's pose error (world.pose_noise) is at most this (a fraction of r): half
# the gap above, so a body that far off the pose the law saw stays clear of a row, and a
# command planned that far off (plus the tolerance above) stays within the gap.
POSE_NOISE_OF_R = 0.5 * ROW_GAP_OF_R
# With a command lead, robot rows come from the sensed snapshot's pair of positions, which
# every robot planning the same tick shares; the pair moves between ticks, by at most this
# many ticks of the control point's top speed at the robot (docs/model.md §8).
DRIFT_TICKS = 2.0
# A unicycle's law caps its finite-time term at 3/4 of a Newton step (docs/model.md §9, "At the
# slot"): without it the control point chatters about its slot and the body shakes.
DEADBEAT = True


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
    pose_noise: float = 0.0  # m: a measured plant's pose error (world.pose_noise)

    @property
    def r_eff(self) -> float:
        """The radius the law protects around the control point."""
        return self.radius + self.l + self.margin

    @classmethod
    def of(
        cls, kinematics: str, radius: float, control_offset: float, max_speed: float | None,
        max_turn_rate: float | None, dt: float, disk: bool,
    ) -> Body:  # fmt: skip
        """The body of these scenario values (a unicycle's arc margin from its limits and dt)."""
        if kinematics == "unicycle":
            l = float(control_offset)
            margin = min(bodies.arc_margin(max_speed, max_turn_rate, l, dt), MAX_MARGIN_OF_R * radius)
            return cls(kinematics, float(radius), l, margin, max_speed, max_turn_rate, disk)
        return cls(kinematics, float(radius), 0.0, 0.0, max_speed, max_turn_rate, disk)

    @classmethod
    def from_scenario(cls, scn) -> Body:
        """The body of a scenario (``Scenario.body_model`` holds it, made once)."""
        body = cls.of(
            scn.kinematics, scn.radius, scn.control_offset, scn.params.max_speed, scn.max_turn_rate, scn.dt,
            scn.body == "disk",
        )  # fmt: skip
        noise = float(scn.pose_noise)
        return dataclasses.replace(body, pose_noise=noise) if noise else body

    def point(self, pose: Pose) -> Vec:
        """The control point of a body at ``pose``."""
        if self.l == 0.0:
            return (pose[0], pose[1])
        return bodies.control_point((pose[0], pose[1]), pose[2], self.l)


class Command(NamedTuple):
    """A body command computed from the pose of tick ``k``: (vx, vy) in m/s for a single
    integrator, (v m/s, omega rad/s) for a unicycle."""

    k: int
    a: float
    b: float
    at: Pose | None = None  # the (predicted) pose of tick k it was planned for; None: pose k as sent


def same_pose(body: Body, planned: Pose, actual: Pose) -> bool:
    """Whether a command planned at ``planned`` may be applied at ``actual``: the control
    points (and so the law's step) at most PREDICTION_TOL_OF_R r apart, plus a measured
    plant's pose error (``body.pose_noise``: the pose compared is off by that much itself)."""
    tol = PREDICTION_TOL_OF_R * body.radius + body.pose_noise
    dth = abs(math.remainder(actual[2] - planned[2], math.tau)) if body.l else 0.0
    return math.hypot(actual[0] - planned[0], actual[1] - planned[1]) + body.l * dth <= tol


def agent_world(scn, body: Body) -> World:
    """The static geometry the law sees: obstacles and walls for the radius r_eff, plus, for
    disk bodies, the same gap the robot rows keep (ROW_GAP_OF_R r): a robot pressed against
    a row approaches it geometrically, and must end a gap from touching, not a rounding
    error. Point bodies (the paper's replication) keep the exact radius."""
    gap = ROW_GAP_OF_R * body.radius if body.disk else 0.0
    return World.build(
        body.r_eff + gap, [(o.center, o.radius) for o in scn.obstacles], scn.workspace.halfplanes()
    )


class Controller:
    """Robot i's controller: an ``Agent`` (eq. (5) on the control point) and its body."""

    def __init__(
        self,
        agent: Agent,
        body: Body,
        dt: float,
        hold_ticks: int = 0,
        lead_ticks: int = 0,
        tick_at: Callable[[int], Tick] | None = None,
    ) -> None:
        self.agent = agent
        self.body = body
        self.dt = dt
        self.hold_ticks = hold_ticks  # ticks the plant may hold a late command (realtime)
        self.lead = lead_ticks  # ticks ahead of its pose each command is planned for (realtime)
        self.tick_at = tick_at  # the clock's tick k, for planning ahead of the ticks heard
        self.cmd: Command | None = None
        self.sent: dict[int, Command] = {}  # with a lead: the commands not yet applied, by tick
        # per obstacle and per wall, how far the law's row is moved back (m; relief()); None
        # until the first command, () once every row is back where it belongs
        self._relief: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self._clear: tuple[float, ...] = ()  # per row (obstacles, then walls): p's clearance in it

    @classmethod
    def from_scenario(cls, scn, i: int, hold_ticks: int = 0, lead_ticks: int = 0) -> Controller:
        body = scn.body_model
        pose = initial_pose(scn, i)
        agent = Agent(
            i, body.point(pose), scn.formation[i], scn.graph[i], scn.params, agent_world(scn, body), scn.rate,
            offset_schedule(scn, i),
        )  # fmt: skip
        agent.deadbeat = DEADBEAT and body.kinematics == "unicycle"
        return cls(agent, body, scn.dt, hold_ticks, lead_ticks, partial(tick_of, scn))

    def predict(self, pose: Pose, k: int) -> Pose:
        """The body's pose at tick k + lead from its pose at tick k: each command already sent
        for a tick in between moves it as the plant does, if it was planned for where the body
        then is; otherwise the plant stops the body for that tick (net/world.py)."""
        unicycle = self.body.kinematics == "unicycle"
        p = pose
        for kk in range(k, k + self.lead):
            c = self.sent.get(kk)
            if c is not None and c.at is not None and same_pose(self.body, c.at, p):
                p = bodies.advance(p, c.a, c.b, self.dt, unicycle)
        return p

    def sensed_rows(
        self,
        tick: Tick,
        sensed: Sequence[SensedPose],
        sensed_k: int,
        snapshot: tuple[int, Pose] | None = None,
        p: Vec | None = None,
    ) -> list[tuple[float, float, float]]:
        """(q_x, q_y, buffer) per sensed robot: its control point and its stale-grown buffer.

        ``sensed``: (id, x, y, heading) of each robot the plant sensed, all at tick ``sensed_k``
        (one snapshot of the plant's, as the pose message carries it).
        ``snapshot`` (a command lead: the own pose of the tick the others were sensed at; ``p``
        the predicted control point):
        the row is the buffered bisector of the snapshot's two positions -- the plane robot j
        planning the same tick uses too -- moved to where the predicted point p is, as
        geometry.sensed_rows takes it: q' = p + (q_j - o), buffer beta + a^T (p - o) / |a|
        with a = q_j - o, o the own snapshot point. The pair is exact; only its drift from
        one tick to the next (DRIFT_TICKS) is buffered, not the lead."""
        if not self.body.disk or not sensed:
            return []
        b = self.body
        vmax = b.max_speed or 0.0
        beta = row_buffer(b, vmax, max(0, tick.k - sensed_k) * self.dt, self.hold_ticks * self.dt)
        if b.l == 0.0 and snapshot is None:  # the control points are the centres (point())
            return [(x, y, beta) for _, x, y, _th in sensed]
        o = None
        if snapshot is not None and p is not None and sensed_k == snapshot[0]:
            o = b.point(snapshot[1])
            a = snapshot_buffer(b, self.dt)
        out = []
        for _, x, y, th in sensed:
            q = b.point((x, y, th))
            if o is not None:
                ax, ay = q[0] - o[0], q[1] - o[1]
                na = math.hypot(ax, ay)
                if na > 0.0:
                    # p inside the buffer (the bisector moved since the last step, by at most
                    # the drift the buffer holds): the row passes through p -- no deeper, but
                    # along it and out, as robots in a jam must to get round each other
                    shift = (ax * (p[0] - o[0]) + ay * (p[1] - o[1])) / na
                    out.append((p[0] + ax, p[1] + ay, min(a + shift, 0.5 * na)))
                    continue
            out.append((q[0], q[1], beta))
        return out

    def command(
        self,
        tick: Tick,
        nbrs: dict[int, Neighbour],
        pose: Pose,
        pose_k: int,
        sensed: Sequence[SensedPose] = (),
        sensed_k: int = 0,
    ) -> tuple[Command, StepResult]:
        """The command for tick ``tick`` from the body's pose of tick ``pose_k`` and the robots
        sensed at tick ``sensed_k`` (``sensed_rows``); with a lead, ``tick`` is tick
        pose_k + lead and the command is planned from the predicted pose."""
        a = self.agent
        at: Pose | None = None
        snapshot = None
        if self.lead:
            self.sent = {kk: c for kk, c in self.sent.items() if kk >= pose_k}
            snapshot = (pose_k, pose)
            pose = at = self.predict(pose, pose_k)
            pose_k += self.lead
        point = self.body.point(pose)
        a.observe(point, pose_k)
        rows = self.sensed_rows(tick, sensed, sensed_k, snapshot, point)
        res = a.act(tick, nbrs, rows, 1.0 + self.hold_ticks, self.relief(pose, point))
        u = res.v
        if self.body.kinematics == "unicycle":
            b = self.body
            v, w = bodies.si_to_unicycle(u, pose[2], b.l)
            lv, lw = bodies.limit(v, w, b.max_speed, b.max_turn_rate)
            s = lv / v if v != 0.0 else (lw / w if w != 0.0 else 1.0)
            s = min(s, self._arc_scale(lv, lw))
            # the arc that ends exactly where the law's step does, within the limits; else
            # the near-identity command, whose arc ends within the margin of it
            cv, cw = s * v, s * w
            for f in (1.0, 0.95, 0.9):
                step = (self.dt * f * s * u[0], self.dt * f * s * u[1])
                ev, ew = arc_through(pose, b.l, step, self.dt, cv * f, cw * f)
                if _within(ev, b.max_speed) and _within(ew, b.max_turn_rate):
                    cv, cw, s = ev, ew, f * s
                    break
            guards = self._body_guards(pose, point, sensed if not self.lead else (), rows)
            if guards:
                f = bodies.body_scale(pose, cv, cw, self.dt, guards)
                if f >= BODY_TURN_BELOW:
                    cv, cw, s = f * cv, f * cw, f * s
                else:  # turn on the spot (the body stays) onto the step's way past what it is beside
                    way = bodies.along(u, guards)
                    cv, cw, s = 0.0, bodies.turn_towards(pose[2], way, b.max_turn_rate, self.dt), 0.0
            if s < 1.0:
                a.scale_last(s)
            self.cmd = Command(tick.k, cv, cw, at)
        else:
            self.cmd = Command(tick.k, u[0], u[1], at)
        if self.lead:
            self.sent[tick.k] = self.cmd
        return self.cmd, a.last

    def relief(self, pose: Pose, p: Vec) -> World | None:
        """The cell's static rows for a unicycle whose control point p is outside them, or
        pressed against one (docs/model.md §9, "Its row relieved"); None: the agent's own.

        With l ahead of a body that starts beside an obstacle or a wall, p can be within
        r_eff of it from tick 0. Its slack is then floored (neurodynamics.SLACK_FLOOR): the
        barrier's Hessian pins p's motion along the row's normal to ~0, while the element-wise
        finite-time term keeps a large part across it, so p circles the obstacle at full speed
        instead of moving away (a whole orbit before it leaves). A point the law steers along
        a row ends there too: each tick steered in halves its slack, down to the floor, and the
        robot stands. Each row p is outside of, or within PIN_OF_R r of, is therefore moved
        back until p is a clearance inside it: RELIEF_CLEAR_OF_R r, at most half the body's
        own gap above BODY_GAP_OF_R r (the point may close that much, and the body must keep
        clear of the body guard's floor). As p moves away the row follows it back, never
        forwards; once p is that far inside the true row the row is the true one again. The
        body guard keeps the body clear meanwhile, as before. Only unicycles: a single
        integrator's cell is unchanged."""
        if self._relief == () or self.body.l == 0.0 or not self.body.disk:
            self._relief = ()
            return None
        w = self.agent.world
        R = w.radius
        obs, walls = w.rows
        r = self.body.radius
        top, floor = RELIEF_CLEAR_OF_R * r, BODY_GAP_OF_R * r
        cx, cy = pose[0], pose[1]
        # how far p is outside each row (obstacles, then walls; < 0: inside by that much)
        need = [math.sqrt(rho2) + R - math.hypot(p[0] - ox, p[1] - oy) for ox, oy, rho2 in obs]
        need += [nx * p[0] + ny * p[1] - h for nx, ny, h in walls]
        if self._relief is None:
            self._relief = ((0.0,) * len(obs), (0.0,) * len(walls))
            self._clear = (0.0,) * len(need)
        prev = self._relief[0] + self._relief[1]
        clear = list(self._clear)
        e = []
        for k, (a, n) in enumerate(zip(prev, need, strict=True)):
            if a > 0.0:  # relieved: the row follows p back, never forwards
                e.append(max(0.0, min(a, n + clear[k])))
                continue
            if n <= -PIN_OF_R * r:
                e.append(0.0)
                continue
            if k < len(obs):  # the body's own gap to what the row keeps p from
                ox, oy, rho2 = obs[k]
                gap = math.hypot(cx - ox, cy - oy) - math.sqrt(rho2) - r
            else:
                nx, ny, h = walls[k - len(obs)]
                gap = h + R - (nx * cx + ny * cy) - r
            clear[k] = min(top, 0.5 * (gap - floor))
            e.append(n + clear[k] if clear[k] > 0.0 else 0.0)
        self._clear = tuple(clear)
        self._relief = (tuple(e[: len(obs)]), tuple(e[len(obs) :]))
        if not any(e):
            return None
        return w.relieved(*self._relief)

    def _body_guards(
        self, pose: Pose, p: Vec, sensed: Sequence[SensedPose], rows: list[tuple[float, float, float]]
    ) -> list[tuple[float, float, float]]:
        """The guards (n_x, n_y, allow) of bodies.body_scale: one per obstacle, wall or sensed
        robot whose row the control point p is outside of (a unicycle that starts beside an
        obstacle or another robot: p within r_eff of it while the body is clear). There the
        cell keeps p from closing in, but not the body l behind it, which swings as the robot
        turns; the guard keeps the body's own gap from closing by more than
        bodies.BODY_APPROACH_SHARE of what is left above BODY_GAP_OF_R r per tick (half that
        each for two robots). Inside every row (every run that starts in its cells) it is
        empty, and the command is the law's."""
        w = self.agent.world
        R = w.radius  # r_eff + the rows' gap: the cell's radius around p
        r = self.body.radius
        floor = BODY_GAP_OF_R * r
        share = bodies.BODY_APPROACH_SHARE
        cx, cy = pose[0], pose[1]
        out = []
        for ox, oy, rho2 in w.rows[0]:
            rho = math.sqrt(rho2)
            if math.hypot(p[0] - ox, p[1] - oy) - rho >= R:
                continue
            dx, dy = cx - ox, cy - oy
            d = math.hypot(dx, dy)
            if d > 0.0:
                out.append((dx / d, dy / d, share * max(d - rho - r - floor, 0.0)))
        for nx, ny, h in w.rows[1]:  # unit outward normals, h shrunk by R
            if nx * p[0] + ny * p[1] <= h:
                continue
            gap = h + R - (nx * cx + ny * cy) - r
            out.append((-nx, -ny, share * max(gap - floor, 0.0)))
        for (_, x, y, _th), (qx, qy, beta) in zip(sensed, rows, strict=False):
            if math.hypot(qx - p[0], qy - p[1]) >= 2.0 * beta:
                continue
            dx, dy = cx - x, cy - y
            d = math.hypot(dx, dy)
            grown = beta - (self.body.r_eff + ROW_GAP_OF_R * r)  # the staleness and hold of its pose
            if d > 0.0:
                out.append((dx / d, dy / d, 0.5 * share * max(d - 2.0 * r - 2.0 * grown - floor, 0.0)))
        return out

    def _arc_scale(self, v: float, w: float) -> float:
        """1, or the factor that keeps this tick's arc within the margin (the deviation from
        the straight step, (|v| + l |omega|) |omega| dt^2 / 2, scales with its square)."""
        dev = (abs(v) + self.body.l * abs(w)) * abs(w) * self.dt * self.dt / 2.0
        if dev <= self.body.margin or dev == 0.0:
            return 1.0
        return math.sqrt(self.body.margin / dev)


def _within(x: float, limit: float | None) -> bool:
    return limit is None or abs(x) <= limit * (1.0 + 1e-12)


def arc_through(pose: Pose, l: float, step: Vec, dt: float, v0: float, w0: float) -> tuple[float, float]:
    """The constant (v, omega) over dt that moves a unicycle's control point by exactly
    ``step`` (docs/model.md §9): Newton on D = v dt, phi = omega dt from the near-identity
    guess (v0, w0), for

        D sinc(phi/2) e(th + phi/2) + l (e(th + phi) - e(th)) = step,   e(a) = (cos a, sin a),

    the exact arc of core/bodies.integrate_unicycle. Then the plant puts the point where
    the law planned it, not within a margin of it: the cell the step stayed in holds at the
    next tick too. Returns the guess when Newton does not converge (the arc margin covers it)."""
    th = pose[2]
    D, phi = v0 * dt, w0 * dt
    ex0, ey0 = math.cos(th), math.sin(th)
    for _ in range(8):
        h = 0.5 * phi
        sc = bodies._sinc(h)
        dsc = -h / 3.0 if abs(h) < 1e-4 else (h * math.cos(h) - math.sin(h)) / (h * h)
        ca, sa = math.cos(th + h), math.sin(th + h)
        cb, sb = math.cos(th + phi), math.sin(th + phi)
        fx = D * sc * ca + l * (cb - ex0) - step[0]
        fy = D * sc * sa + l * (sb - ey0) - step[1]
        if abs(fx) + abs(fy) < 1e-14 * (abs(step[0]) + abs(step[1]) + l):
            break
        j11, j21 = sc * ca, sc * sa  # d/dD
        j12 = D * (0.5 * dsc * ca - 0.5 * sc * sa) - l * sb  # d/dphi
        j22 = D * (0.5 * dsc * sa + 0.5 * sc * ca) + l * cb
        det = j11 * j22 - j12 * j21
        if det == 0.0 or not math.isfinite(det):
            return v0, w0
        D -= (j22 * fx - j12 * fy) / det
        phi -= (j11 * fy - j21 * fx) / det
    else:
        return v0, w0
    if not (math.isfinite(D) and math.isfinite(phi)):
        return v0, w0
    return D / dt, phi / dt


def row_buffer(body: Body, vmax: float, age: float, hold: float) -> float:
    """A sensed robot's buffer (docs/model.md §8): r_eff plus the gap, plus 2 v_max age (both
    robots may have moved since the pose was sensed), plus v_max hold: a command the plant
    holds one tick more moves the other robot that far past the bisector of the poses this
    step sees (its own step stays in its cell for the hold: ``finish``'s horizon)."""
    return body.r_eff + ROW_GAP_OF_R * body.radius + vmax * (2.0 * age + hold)


def snapshot_buffer(body: Body, dt: float) -> float:
    """The buffer of a row from the sensed snapshot's pair of positions (a command lead,
    Controller.sensed_rows): r_eff, the gap, and DRIFT_TICKS of the control point's top speed
    (sqrt(v_max^2 + l^2 omega_max^2)), the most the pair's bisector moves from one planned
    tick to the next."""
    vp = math.hypot(body.max_speed or 0.0, body.l * (body.max_turn_rate or 0.0))
    return row_buffer(body, 0.0, 0.0, 0.0) + DRIFT_TICKS * vp * dt


# Room left between two automatic slots for a robot to get past (docs/model.md §8, "Room to
# pass"), in units of r_eff: the slots are assigned by distance from the starts, not by the
# order the robots arrive in, so a robot may find its way to a slot beyond two occupied ones.
PASS_ROOM_OF_R_EFF = 1.2


def formation_margin(
    body: Body, hold: float, lag: float = 0.0, dt: float = 0.0, slot_speed: float | None = None
) -> float:
    """The gap between two automatic formation slots (core/formation.py): half r_eff, and
    at least what the two rows' buffers need plus a quarter r_eff of slack, so robots on
    their slots are never pressed against each other's rows, in realtime as in lockstep;
    then PASS_ROOM_OF_R_EFF r_eff more, so that a late robot can slide between two robots
    already on their slots instead of stalling at them.
    ``hold``: s a command may be held. ``lag``: s the sensed snapshot is older than the tick
    a command is planned for (a command lead of lag / dt ticks): the rows then keep the
    snapshot's bisector, which trails slots moving at ``slot_speed`` (the target's top
    speed; None: v_max) by slot_speed lag. While that takes at most half the pass room, the
    gap stays the one without a lead (a delayed run keeps the formation of the same run
    without delay); beyond, the gap holds those rows and the whole pass room."""
    vmax = body.max_speed or 0.0
    need = 2.0 * (row_buffer(body, vmax, 0.0, hold) - body.r_eff)
    base = max(0.5 * body.r_eff, need + 0.25 * body.r_eff)
    room = PASS_ROOM_OF_R_EFF * body.r_eff
    if lag > 0.0:
        speed = vmax if slot_speed is None else slot_speed
        need = 2.0 * (snapshot_buffer(body, dt) - body.r_eff) + speed * lag
        lead_base = max(0.5 * body.r_eff, need + 0.25 * body.r_eff)
        if lead_base > base + 0.5 * room:
            base = lead_base
    return base + room


def initial_pose(scn, i: int) -> Pose:
    """Robot i's body pose at t = 0: its start and its heading (``robots.headings``)."""
    x, y = scn.initial[i]
    th = float(scn.headings[i])
    return (float(x), float(y), th)
