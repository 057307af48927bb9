"""The swarm vectorised across robots: eq. (5) for all N robots at once with numpy.

``BatchSwarm`` computes the same law as N ``Agent``s driven by ``sim.Swarm``, on arrays;
``exact=True`` makes the trajectories bit-identical to them (tests/test_bench.py). Point
bodies moving as single integrators only (``point_variant`` gives the scenario it can run).
``simulate_centralised`` runs core/baselines.py's whole-swarm reference tick by tick;
``grid_scenario`` builds a large valid scenario for throughput runs. What it rounds
differently and why: docs/benchmarks.md, "The batch simulator and the safety baselines".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fincoop_net.core import metrics
from fincoop_net.core.agent import tick_of
from fincoop_net.core.barrier import barrier_c
from fincoop_net.core.baselines import centralised_goals, move_towards
from fincoop_net.core.geometry import World
from fincoop_net.core.neurodynamics import HEAD_ON, NUDGE, SLACK_FLOOR, finite_time_term


@dataclass
class BatchResult:
    times: np.ndarray  # (K+1,)
    positions: np.ndarray  # (K+1, N, 2)
    targets: np.ndarray  # (K+1, 2)
    tracking_error: np.ndarray  # (K+1,)
    consensus_error: np.ndarray  # (K+1,)
    speeds: np.ndarray  # (K,) max_i ||v_i|| applied from t_k


class BatchSwarm:
    """Every robot of ``scn`` as columns of arrays; ``step()`` advances all by one tick."""

    def __init__(self, scn, exact: bool = False) -> None:
        p = scn.params
        if p.controller != "fincoop":
            raise ValueError(f"BatchSwarm runs the fincoop law only, not {p.controller!r}")
        body, kin = scn.body, scn.kinematics
        if body != "point" or kin != "single-integrator":
            # No sensing here: disk bodies need the sensed robots' rows, a unicycle its body.
            raise ValueError(
                f"BatchSwarm runs point bodies moving as single integrators only, not body={body!r}, "
                f"kinematics={kin!r} (use sim.simulate, or batch.point_variant(scn))"
            )
        self.scenario = scn
        self.params = p
        x0 = np.asarray(scn.initial, dtype=float).reshape(-1, 2)
        d = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
        self.n = len(x0)
        self.px, self.py = x0[:, 0].copy(), x0[:, 1].copy()
        self.vx, self.vy = np.zeros(self.n), np.zeros(self.n)
        self.dx, self.dy = d[:, 0].copy(), d[:, 1].copy()
        world = World.from_scenario(scn)
        self.r = world.radius
        m = world.m
        # Obstacles as (m, 1) columns so that (m, N) arrays come out of broadcasting.
        self.ox = world.obs_c[:, 0].reshape(m, 1).copy()
        self.oy = world.obs_c[:, 1].reshape(m, 1).copy()
        self.rho2 = (world.obs_r**2).reshape(m, 1)
        self.nx = world.wall_n[:, 0].reshape(-1, 1).copy()
        self.ny = world.wall_n[:, 1].reshape(-1, 1).copy()
        self.wh = world.wall_h.reshape(-1, 1).copy()
        # Directed edges (i, j) grouped by i, j ascending: the per-robot summation order.
        src = [i for i, ns in enumerate(scn.graph) for _ in ns]
        dst = [j for ns in scn.graph for j in ns]
        self.src = np.asarray(src, dtype=np.intp)
        self.dst = np.asarray(dst, dtype=np.intp)
        deg = np.maximum(1, np.bincount(self.src, minlength=self.n)).astype(float)
        # Boundary-layer width per robot, as Agent.phi() with no delay (docs/model.md).
        if p.consensus == "sign":
            self.phi = None
        elif p.phi > 0:
            self.phi = np.full(len(self.src), p.phi)
        else:
            self.phi = (p.xi1 * deg / (scn.rate * p.q))[self.src]
        self.exact = exact  # tanh, pow and hypot through the per-robot code (bit-identical)
        self.k = 0

    @property
    def positions(self) -> np.ndarray:
        return np.stack([self.px, self.py], axis=1)

    def step(self) -> None:
        """One tick of eq. (5) for every robot, as neurodynamics.step does for one."""
        p, scn = self.params, self.scenario
        tick = tick_of(scn, self.k)
        dt, t = tick.dt, tick.t
        Ux, Uy = tick.U
        dUx, dUy = tick.feedforward()
        q, r = p.q, self.r
        c, c_dot = barrier_c(t, p)
        px, py, vx, vy = self.px, self.py, self.vx, self.vy

        # Obstacle rows, (m, N).
        ax = self.ox - px
        ay = self.oy - py
        na = np.sqrt(ax * ax + ay * ay)
        gap = na - r
        # exact: the square as the step takes it, a float power (libm pow can round x ** 2
        # one ulp away from numpy's x * x)
        if self.exact:
            sq = np.array([[g**2 for g in row] for row in gap.tolist()]).reshape(gap.shape)
        else:
            sq = gap**2
        s = np.maximum(0.5 * (sq - self.rho2), SLACK_FLOOR)
        w = 1.0 / s
        wx, wy = ax * w, ay * w
        pr = r * (ax * vx + ay * vy) * w * w / na
        rx = (vx * w + ax * pr).sum(axis=0)
        ry = (vy * w + ay * pr).sum(axis=0)
        # Wall rows, (w, N). Obstacles then walls in one stack: sums run in the step's order.
        sw = np.maximum(self.wh - (self.nx * px + self.ny * py), SLACK_FLOOR)
        WX = np.concatenate([wx, self.nx / sw])
        WY = np.concatenate([wy, self.ny / sw])
        sx, sy = WX.sum(axis=0), WY.sum(axis=0)
        hxx, hxy, hyy = (WX * WX).sum(axis=0), (WX * WY).sum(axis=0), (WY * WY).sum(axis=0)

        inv_c = 1.0 / c
        gx = 2.0 * q * (px - self.dx - Ux) + sx * inv_c
        gy = 2.0 * q * (py - self.dy - Uy) + sy * inv_c
        kc = c_dot * inv_c * inv_c
        gtx = -2.0 * q * dUx - kc * sx - rx * inv_c
        gty = -2.0 * q * dUy - kc * sy - ry * inv_c

        # Consensus over the edge list; bincount adds in edge order, i.e. neighbour order.
        zx, zy = px - self.dx, py - self.dy
        ex = zx[self.src] - zx[self.dst]
        ey = zy[self.src] - zy[self.dst]
        if self.phi is None:
            ux, uy = np.sign(ex), np.sign(ey)
        else:
            ux = np.minimum(1.0, np.maximum(-1.0, ex / self.phi))
            uy = np.minimum(1.0, np.maximum(-1.0, ey / self.phi))
        cx = p.xi1 * np.bincount(self.src, weights=ux, minlength=self.n)
        cy = p.xi1 * np.bincount(self.src, weights=uy, minlength=self.n)

        # Finite-time term, 0 where the gradient vanishes.
        if self.exact:
            et = [
                finite_time_term(a, b, p.xi2, p.kappa, p.eta)
                for a, b in zip(gx.tolist(), gy.tolist(), strict=True)
            ]
            etx, ety = np.array([e[0] for e in et]), np.array([e[1] for e in et])
        else:
            ng = np.hypot(gx, gy)
            with np.errstate(divide="ignore", invalid="ignore"):
                f = np.where(ng > 0.0, p.xi2 / ng ** (1.0 - p.kappa), 0.0)
            shape = np.sign if p.eta == "sign" else np.tanh
            etx = f * shape(gx) * np.abs(gx) ** p.kappa
            ety = f * shape(gy) * np.abs(gy) ** p.kappa
        bx, by = cx + etx + gtx, cy + ety + gty

        h00 = 2.0 * q + hxx * inv_c
        h01 = hxy * inv_c
        h11 = 2.0 * q + hyy * inv_c
        det = h00 * h11 - h01 * h01
        det = np.maximum(det, 2.0 * q * (2.0 * q + (hxx + hyy) * inv_c))  # as newton_velocity
        xdx = -(h11 * bx - h01 * by) / det
        xdy = -(h00 * by - h01 * bx) / det
        if p.max_speed is not None:
            sp = np.array(list(map(math.hypot, xdx, xdy))) if self.exact else np.hypot(xdx, xdy)
            fast = sp > p.max_speed
            with np.errstate(divide="ignore", invalid="ignore"):  # (x ms) / sp: the step's rounding
                xdx = np.where(fast, xdx * p.max_speed / sp, xdx)
                xdy = np.where(fast, xdy * p.max_speed / sp, xdy)

        # Obstacle and wall rows in one stack, (m + w, N), for the tie-break and the fraction
        # to boundary. Head-on tie-break (neurodynamics._alpha/_nudge): the first row each
        # robot runs exactly into; then the rows' a^T x_dot again for the nudged robots.
        AX = np.concatenate([ax, np.broadcast_to(self.nx, sw.shape)])
        AY = np.concatenate([ay, np.broadcast_to(self.ny, sw.shape)])
        ad = AX * xdx + AY * xdy
        head_on = (ad > 0.0) & (np.abs(AX * xdy - AY * xdx) <= HEAD_ON * ad)
        if head_on.any():
            first = head_on.argmax(axis=0)
            hit = head_on.any(axis=0)
            cols = np.arange(self.n)
            fax, fay, fad = AX[first, cols], AY[first, cols], ad[first, cols]
            f = np.where(hit, NUDGE * fad / (fax * fax + fay * fay), 0.0)
            xdx, xdy = np.where(hit, xdx - f * fay, xdx), np.where(hit, xdy + f * fax, xdy)
            ad = AX * xdx + AY * xdy

        # Fraction to boundary over obstacle and wall rows.
        sl = np.concatenate([s, sw])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(ad > 0.0, p.tau * sl / (dt * ad), np.inf)
        alpha = np.minimum(1.0, ratio.min(axis=0))
        self.vx, self.vy = alpha * xdx, alpha * xdy
        self.px, self.py = px + dt * self.vx, py + dt * self.vy
        self.k += 1


def _result(scn, pos: np.ndarray, tgt: np.ndarray, speeds: np.ndarray) -> BatchResult:
    offsets = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
    times = np.arange(len(pos)) / scn.rate
    return BatchResult(
        times,
        pos,
        tgt,
        metrics.tracking_error(pos, offsets, tgt),
        metrics.consensus_error(pos, offsets),
        speeds,
    )


def point_variant(scn):
    """``scn`` with point bodies moving as single integrators (no automatic formation): the
    scenario BatchSwarm can run, for comparisons of a disk or unicycle built-in."""
    from fincoop_net.scenario import with_settings

    if scn.body == "point" and scn.kinematics == "single-integrator":
        return scn
    return with_settings(scn, ["robots.body=point", "robots.kinematics=single-integrator"])


def batch_simulate(scn, ticks: int | None = None, exact: bool = False) -> BatchResult:
    """Run ``ticks`` (default the scenario's) ticks of the vectorised swarm, recording all.
    ``exact``: round tanh, pow and hypot as the per-robot step does (slower; bit-identical)."""
    K = scn.ticks if ticks is None else int(ticks)
    sw = BatchSwarm(scn, exact)
    pos = np.zeros((K + 1, sw.n, 2))
    tgt = np.zeros((K + 1, 2))
    speeds = np.zeros(K)
    pos[0] = sw.positions
    for k in range(K):
        tgt[k] = scn.target.at(k / scn.rate)[0]
        sw.step()
        pos[k + 1, :, 0], pos[k + 1, :, 1] = sw.px, sw.py
        speeds[k] = float(np.hypot(sw.vx, sw.vy).max())
    tgt[K] = scn.target.at(K / scn.rate)[0]
    return _result(scn, pos, tgt, speeds)


def simulate_centralised(scn, ticks: int | None = None) -> BatchResult:
    """The centralised reference (core/baselines.py): at tick k solve the whole swarm's barrier
    problem at t_{k+1} (target U(t_{k+1}), c(t_{k+1})) over the current cells, move every robot
    towards its point of the solution under the fraction-to-boundary rule."""
    K = scn.ticks if ticks is None else int(ticks)
    world = World.from_scenario(scn)
    offsets = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
    P = np.asarray(scn.initial, dtype=float).reshape(-1, 2).copy()
    dt = 1.0 / scn.rate
    pos = np.zeros((K + 1, len(P), 2))
    tgt = np.zeros((K + 1, 2))
    speeds = np.zeros(K)
    pos[0] = P
    z = None
    for k in range(K):
        tgt[k] = scn.target.at(k * dt)[0]
        t1 = (k + 1) * dt
        U1, _ = scn.target.at(t1)
        goals, z = centralised_goals(P, offsets, world, U1, t1, scn.params, z)
        P, V = move_towards(P, goals, world, dt, scn.params)
        pos[k + 1] = P
        speeds[k] = float(np.hypot(V[:, 0], V[:, 1]).max())
    tgt[K] = scn.target.at(K * dt)[0]
    return _result(scn, pos, tgt, speeds)


def grid_scenario(
    n: int,
    obstacles: int = 10,
    spacing: float = 0.5,
    rate: float = 100.0,
    duration: float = 10.0,
    seed: int = 0,
):
    """A valid scenario of n point robots (radius 0.1, ring graph, d_i = 0) on a square grid of
    ``spacing`` at the bottom of a workspace sized to hold them; above the grid a band of
    ``obstacles`` random disks of radius 0.3, above that a target on a circle."""
    from fincoop_net.scenario import from_dict

    side = math.ceil(math.sqrt(n))
    width = max(6.0, (side - 1) * spacing + 2.0)  # the grid plus 1 m on each side
    lo = -width / 2
    starts = [[lo + 1.0 + (i % side) * spacing, lo + 1.0 + (i // side) * spacing] for i in range(n)]
    band = (lo + 1.0 + (side - 1) * spacing + 0.9, lo + 1.0 + (side - 1) * spacing + 2.3)
    radius = min(width / 2 - 1.0, 2.0)
    centre_y = band[1] + 0.9 + radius
    top = centre_y + radius + 1.0
    rng = np.random.default_rng(seed)
    obs: list[list[float]] = []
    for _ in range(100_000):
        if len(obs) == obstacles:
            break
        c = [float(rng.uniform(lo + 0.6, -lo - 0.6)), float(rng.uniform(*band))]
        if all(math.dist(c, o) > 1.0 for o in obs):
            obs.append(c)
    return from_dict(
        {
            "name": f"grid-{n}",
            "description": f"{n} robots on a grid (fincoop_net.batch.grid_scenario)",
            "duration": duration,
            "rate": rate,
            "robots": {"radius": 0.1, "initial": starts, "graph": "ring", "body": "point"},
            "target": {"kind": "circle", "center": [0.0, centre_y], "radius": radius, "omega": 0.2},
            "workspace": {"min": [lo, lo], "max": [-lo, top]},
            "obstacles": [{"center": c, "radius": 0.3} for c in obs],
        },
        source=f"<grid_scenario n={n}>",
    )
