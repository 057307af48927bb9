"""One robot as a plain object: its state, its own short history, and one call per tick.

The simulator and the robot process both drive an ``Agent`` with the same ``Tick`` and
the same neighbour states, so they compute the same floats. Nothing here does I/O.

Consensus laws (scenario ``[algorithm] law``, docs/model.md §7):
- ``paper``:  e_ij = z_i(t_k) - z_j(t_j), whatever old the neighbour's state is.
- ``robust``: e_ij = z_i(t_j) - z_j(t_j), the own state taken from the history at the
  neighbour's tick. With fresh states (t_j = t_k, as in simulate and lockstep) both are
  the same floats, so the robust law reduces exactly to the paper's.
With ``consensus = "sat"`` and ``phi = 0`` the boundary layer follows the measured delay:
phi = max(xi1 deg dt / q, 2.5 xi1 delay), the first term the width below which the
discrete-time layer itself chatters.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from fincoop_net.core.baselines import PER_ROBOT, baseline_step
from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import LawInput, StepResult, step
from fincoop_net.core.params import LawParams

Vec = tuple[float, float]
HISTORY_S = 2.0  # seconds of own states kept for time-aligned disagreement


class NonFiniteState(ArithmeticError):
    """A robot's command or state is NaN or infinite: the run cannot go on (the law
    overflowed, e.g. a huge gain); the message names the tick and the robot."""


class Tick(NamedTuple):
    k: int
    t: float
    dt: float
    U: tuple[float, float]
    dU: tuple[float, float]  # exact U'(t_k), recorded
    U_next: tuple[float, float] | None = None  # U(t_{k+1}), for the prediction term

    def feedforward(self) -> tuple[float, float]:
        """Target velocity used in the prediction term of eq. (5): the secant
        (U(t_{k+1}) - U(t_k)) / dt when known, which makes explicit Euler follow any
        trajectory exactly (U'(t_k) alone leaves an O(dt^2) error every tick), else U'(t_k)."""
        if self.U_next is None:
            return self.dU
        return ((self.U_next[0] - self.U[0]) / self.dt, (self.U_next[1] - self.U[1]) / self.dt)


class Neighbour(NamedTuple):
    id: int
    k: int  # tick the state belongs to
    t: float
    z: tuple[float, float]  # z_j = x_j - d_j at t


def offset_schedule(scn, i: int) -> Callable[[float], Vec] | None:
    """Robot i's time-varying d_i(t), or None: the constant offset scn.formation[i]. A
    formation trailing along the target's path (``scn.formation_kind == "trail"``) has
    d_i(t) = U(t + tau_i) - U(t) (formation.trail_offset); a synchronized approach
    (``scn.approach_plan``, core/approach.py) blends from the robot's start into that."""
    from functools import partial

    final: Callable[[float], Vec] | None = None
    if scn.formation_kind == "trail":
        from fincoop_net.core.formation import trail_offset

        final = partial(trail_offset, lambda t: scn.target.at(t)[0], scn.formation_lags[i])
        if scn.formation_lanes:  # a trail in lanes: beside the path (lanes.lane_offset)
            lag, lane = scn.formation_lags[i], scn.formation_lanes[i]
            final = partial(_shifted, scn.target.at, lag, lane, scn.formation_shift)
    plan = scn.approach_plan
    if plan is None:
        return final
    from fincoop_net.core.approach import schedule

    d = (float(scn.formation[i][0]), float(scn.formation[i][1]))
    return schedule(plan, i, final if final is not None else (lambda t: d))


def _shifted(motion, lag: float, lane: float, shift, t: float) -> Vec:
    from fincoop_net.core.lanes import lane_offset

    return lane_offset(motion, lag, lane, t, shift)


def tick_of(scn, k: int) -> Tick:
    """The clock's tick k: t_k = k dt (multiplied, never accumulated, so every process
    computes the same t_k), target and velocity from the scenario's trajectory."""
    dt = 1.0 / scn.rate
    t = k * dt
    U, dU = scn.target.at(t)
    U1, _ = scn.target.at((k + 1) * dt)
    return Tick(k, t, dt, _pair(U), _pair(dU), _pair(U1))


def _pair(v) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


class Agent:
    """Robot i of the swarm. ``x`` is x(t_k) before ``act(tick_k)`` and x(t_{k+1}) after."""

    def __init__(
        self,
        i: int,
        x0,
        offset,
        neighbours: tuple[int, ...],
        params: LawParams,
        world: World,
        rate: float,
        schedule: Callable[[float], Vec] | None = None,
    ) -> None:
        self.id = i
        self._x: Vec = (float(x0[0]), float(x0[1]))
        self._v: Vec = (0.0, 0.0)
        self.d: Vec = (float(offset[0]), float(offset[1]))
        # A time-varying formation (formation.trail_offset): d_i(t) at t = k / rate. self.d is always
        # d_i of the tick of self.x, so z_i = x_i - d_i(t_k) in every message.
        self._schedule = schedule
        self._dt = 1.0 / rate
        if schedule is not None:
            self.d = schedule(0.0)
        self.neighbours = tuple(sorted(neighbours))
        self.params = params
        self.world = world
        self.k = 0  # tick of self.x
        self.last: StepResult | None = None
        self.last_dt = 1.0 / rate
        # cap the finite-time term at 3/4 of a Newton step (a unicycle's control point:
        # neurodynamics.LawInput.deadbeat, set by core/controller.py)
        self.deadbeat = False
        self.delay_s = 0.0  # smoothed age of neighbour states at use (realtime runs)
        self._hist: deque[tuple[int, Vec]] = deque(maxlen=max(2, int(HISTORY_S * rate)))
        self._hist.append((0, self.z_tuple))
        deg = max(1, len(self.neighbours))
        self._phi_floor = params.xi1 * deg / (rate * params.q)
        if params.controller != "fincoop" and params.controller not in PER_ROBOT:
            # Fail at start-up, not at the first tick: a reference solver needs every cell.
            raise ValueError(
                f"controller {params.controller!r} is a whole-swarm reference, not a per-robot law "
                "(run it with fincoop bench / fincoop_net.batch.simulate_centralised)"
            )

    @classmethod
    def from_scenario(cls, scn, i: int) -> Agent:
        return cls(
            i, scn.initial[i], scn.formation[i], scn.graph[i], scn.params, World.from_scenario(scn), scn.rate,
            offset_schedule(scn, i),
        )  # fmt: skip

    def _offset_at(self, k: int) -> None:
        if self._schedule is not None:
            self.d = self._schedule(k * self._dt)

    def resume(self, x, k: int, v=(0.0, 0.0)) -> None:
        """Restart from a known state (a robot rejoining after a crash): position x(t_k), the
        velocity applied up to t_k (the next step's v_prev), and a history that starts at k."""
        self._x = (float(x[0]), float(x[1]))
        self._v = (float(v[0]), float(v[1]))
        self.k = int(k)
        self._offset_at(self.k)
        self.last = None
        self._hist.clear()
        self._hist.append((self.k, self.z_tuple))

    def observe(self, x, k: int) -> None:
        """The plant's position of this robot's control point at tick k (docs/model.md §10):
        the step starts from where the body is, not from where the last step predicted."""
        x = (float(x[0]), float(x[1]))
        if k == self.k and x == self._x:
            return  # what the step predicted (a single integrator, in lockstep): nothing to do
        self._x, self.k = x, int(k)
        self._offset_at(self.k)
        while self._hist and self._hist[-1][0] >= self.k:
            self._hist.pop()
        self._hist.append((self.k, self.z_tuple))

    def scale_last(self, s: float) -> None:
        """The body moves the control point with s times the step's velocity (a unicycle's
        limits): the prediction and the velocity of the next step's motion terms follow."""
        res = self.last
        if res is None:
            return
        vx, vy = s * res.v[0], s * res.v[1]
        px, py = self._x[0] - self.last_dt * res.v[0], self._x[1] - self.last_dt * res.v[1]
        self._v = (vx, vy)
        self._x = (px + self.last_dt * vx, py + self.last_dt * vy)
        self._hist[-1] = (self.k, self.z_tuple)

    @property
    def x(self) -> np.ndarray:
        return np.array(self._x)

    @property
    def v(self) -> np.ndarray:
        return np.array(self._v)

    @property
    def x_tuple(self) -> Vec:
        """x as plain floats (no array: the robot process reads it every tick)."""
        return (float(self._x[0]), float(self._x[1]))

    @property
    def v_tuple(self) -> Vec:
        return (float(self._v[0]), float(self._v[1]))

    @property
    def z_tuple(self) -> Vec:
        return (self._x[0] - self.d[0], self._x[1] - self.d[1])

    @property
    def z(self) -> np.ndarray:
        return np.array(self.z_tuple)

    def own_z_at(self, k: int) -> Vec:
        """Own z at tick k from the history (the nearest kept tick at or before k)."""
        for kk, z in reversed(self._hist):
            if kk <= k:
                return z
        return self._hist[0][1]

    def phi(self) -> float:
        p = self.params
        if p.consensus == "sign":
            return 0.0
        if p.phi > 0:
            return p.phi
        return max(self._phi_floor, 2.5 * p.xi1 * self.delay_s)

    def act(
        self,
        tick: Tick,
        nbrs: dict[int, Neighbour],
        sensed: Sequence[tuple[float, float, float]] = (),
        horizon: float = 1.0,
        world: World | None = None,
    ) -> StepResult:
        """One eq. (5) step from x(t_k) with the neighbour states heard (missing ones skipped).
        ``sensed``: (q_x, q_y, buffer) of nearby robots (their buffered Voronoi rows);
        ``horizon``: ticks the velocity must keep the robot in its cell (neurodynamics.finish);
        ``world``: the cell's static rows for this tick instead of ``self.world`` (a control
        point that started outside its cell, Controller.relief)."""
        heard = [nbrs[j] for j in self.neighbours if j in nbrs]
        z_now = self.z_tuple
        nbr_z = [n.z for n in heard]
        if self.params.law == "robust":
            ref = [self.own_z_at(n.k) if n.k < tick.k else z_now for n in heard]
        else:
            ref = [z_now] * len(heard)
        if heard:
            age = max(tick.t - n.t for n in heard)
            self.delay_s += 0.1 * (max(age, 0.0) - self.delay_s)
        ff = tick.feedforward()
        d_next = None
        if self._schedule is not None:  # the slot's velocity U' + d_i', d_i' as a secant like U's
            d_next = self._schedule((tick.k + 1) * self._dt)
            ff = (ff[0] + (d_next[0] - self.d[0]) / tick.dt, ff[1] + (d_next[1] - self.d[1]) / tick.dt)
        inp = LawInput(
            self._x, self._v, self.d, ref, nbr_z, tick.U, ff, tick.t, tick.dt,
            self.world if world is None else world, self.phi(), sensed, horizon, self.deadbeat,
        )  # fmt: skip
        if self.params.controller == "fincoop":
            res = step(inp, self.params)
        else:  # a comparison law of core/baselines.py, same input (docs/benchmarks.md)
            res = baseline_step(self.params.controller, inp, self.params)
        self._x, self._v, self.k, self.last, self.last_dt = res.x, res.v, tick.k + 1, res, tick.dt
        if d_next is not None:
            self.d = d_next
        self._hist.append((self.k, self.z_tuple))
        return res
