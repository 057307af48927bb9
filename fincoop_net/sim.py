"""The whole swarm in one process, deterministically: the loop anyone can read.

    swarm = Swarm(load("paper-ring5"))
    for _ in range(swarm.scenario.ticks):
        swarm.step()

``simulate(scn)`` runs it to the end and returns arrays; ``summarize`` turns recorded
arrays (from here or from the monitor of a distributed run) into summary.json's keys (docs/summary.md).
Robots step synchronously from the same snapshot of states of tick k, exactly what each
robot process does in lockstep mode.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fincoop_net.core import metrics
from fincoop_net.core.agent import Neighbour, Tick, tick_of
from fincoop_net.core.controller import Controller, Sensed
from fincoop_net.core.geometry import World
from fincoop_net.plant import count_contacts, make_plant, sensed_by


@dataclass
class SimResult:
    times: np.ndarray  # (K+1,) t_k
    positions: np.ndarray  # (K+1, N, 2) x_i(t_k)
    velocities: np.ndarray  # (K+1, N, 2) velocity applied from t_k to t_{k+1} (last row 0)
    targets: np.ndarray  # (K+1, 2) U(t_k)
    target_vel: np.ndarray  # (K+1, 2) U'(t_k)
    tracking_error: np.ndarray  # (K+1,)
    consensus_error: np.ndarray  # (K+1,)
    headings: np.ndarray | None = None  # (K+1, N) body headings (rad)
    plant_collisions: int = 0  # robot-ticks the plant's own engine flagged (IR-SIM)


class Swarm:
    """N controllers, their plant and a clock in one loop. ``step()`` advances every robot
    by one tick: each controller gets its pose and the robots it senses, answers with a
    command, and the plant moves the bodies -- what the world role does in lockstep."""

    def __init__(self, scn) -> None:
        self.scenario = scn
        self.controllers = [Controller.from_scenario(scn, i) for i in range(scn.n)]
        self.agents = [c.agent for c in self.controllers]
        self.body = self.controllers[0].body
        self.plant = make_plant(scn)
        self.k = 0
        self.delay = int(getattr(scn, "sensing_delay_ticks", 0))
        self._past: list[np.ndarray] = []  # poses of the last ``delay`` ticks (stale sensing)
        self.cmds = np.zeros((scn.n, 2))
        self.plant_collisions = 0  # robot-ticks the plant's own engine flagged (IR-SIM)

    def states(self) -> dict[int, Neighbour]:
        t = self.k * (1.0 / self.scenario.rate)  # t_k exactly as tick_of and the robots compute it
        return {a.id: Neighbour(a.id, self.k, t, a.z_tuple) for a in self.agents}

    def sensing(self, poses: np.ndarray) -> tuple[int, np.ndarray]:
        """The tick and the poses the plant's sensors report now (``sensing_delay_ticks`` old)."""
        self._past.append(poses)
        if len(self._past) > self.delay + 1:
            self._past.pop(0)
        return self.k - (len(self._past) - 1), self._past[0]

    def step(self) -> Tick:
        scn = self.scenario
        tick = tick_of(scn, self.k)
        poses = self.plant.poses()
        snapshot = self.states()  # every robot sees the states of tick k, none of k+1
        ks, seen = self.sensing(poses)
        near = sensed_by(seen, scn.sensing_range) if self.body.disk else [[] for _ in self.agents]
        for i, c in enumerate(self.controllers):
            others = [Sensed(j, ks, (seen[j, 0], seen[j, 1], seen[j, 2])) for j in near[i]]
            cmd, _ = c.command(tick, snapshot, (poses[i, 0], poses[i, 1], poses[i, 2]), self.k, others)
            self.cmds[i] = (cmd.a, cmd.b)
        self.plant.apply(self.cmds, tick.dt)
        flags = self.plant.collisions()
        if flags is not None:
            self.plant_collisions += int(np.count_nonzero(flags))
        self.k += 1
        return tick

    @property
    def poses(self) -> np.ndarray:
        """(N, 3): the plant's body poses (x, y, heading)."""
        return self.plant.poses()

    @property
    def positions(self) -> np.ndarray:
        """(N, 2): the control points the law steers (the body centres of single integrators)."""
        return control_points(self.plant.poses(), self.body)


def control_points(poses: np.ndarray, body) -> np.ndarray:
    if body.l == 0.0:
        return poses[:, :2].copy()
    return poses[:, :2] + body.l * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=-1)


def simulate(scn, on_tick: Callable[..., None] | None = None) -> SimResult:
    """Run ``scn.ticks`` ticks. ``on_tick(k, tick_k, positions_k, commands_k, headings_k)`` is
    called for every recorded tick (k = 0..K; commands are those applied from t_k)."""
    swarm = Swarm(scn)
    K, N = scn.ticks, scn.n
    pos = np.zeros((K + 1, N, 2))
    vel = np.zeros((K + 1, N, 2))
    head = np.zeros((K + 1, N))
    tgt = np.zeros((K + 1, 2))
    tgv = np.zeros((K + 1, 2))
    poses = swarm.poses
    pos[0], head[0] = control_points(poses, swarm.body), poses[:, 2]
    for k in range(K):
        tick = swarm.step()
        vel[k] = swarm.cmds
        poses = swarm.poses
        pos[k + 1], head[k + 1] = control_points(poses, swarm.body), poses[:, 2]
        tgt[k], tgv[k] = tick.U, tick.dU
        if on_tick:
            on_tick(k, tick, pos[k], vel[k], head[k])
    last = tick_of(scn, K)
    tgt[K], tgv[K] = last.U, last.dU
    if on_tick:
        on_tick(K, last, pos[K], vel[K], head[K])
    swarm.plant.close()
    offsets = np.array(scn.formation, dtype=float).reshape(N, 2)
    times = np.arange(K + 1) / scn.rate
    return SimResult(
        times,
        pos,
        vel,
        tgt,
        tgv,
        metrics.tracking_error(pos, offsets, tgt),
        metrics.consensus_error(pos, offsets),
        head,
        swarm.plant_collisions,
    )


def initial_gradient_sum(scn) -> np.ndarray:
    """sum_i grad L_i at t = 0: the Lyapunov function's argument in Theorem 1."""
    from fincoop_net.core.barrier import barrier_c
    from fincoop_net.core.geometry import halfplanes

    world = World.from_scenario(scn)
    U, _ = scn.target.at(0.0)
    c, _ = barrier_c(0.0, scn.params)
    total = np.zeros(2)
    for x0, d in zip(scn.initial, scn.formation, strict=True):
        p = np.array(x0, dtype=float)
        A, b = halfplanes(p, world)
        s = b - A @ p
        total += 2 * scn.params.q * (p - np.array(d) - np.array(U)) + (A / s[:, None]).sum(axis=0) / c
    return total


def body_centres(scn, positions: np.ndarray, headings: np.ndarray | None) -> np.ndarray:
    """The body centres of recorded control points (a unicycle's point is l ahead)."""
    if getattr(scn, "kinematics", "single-integrator") != "unicycle" or headings is None:
        return positions
    l = scn.control_offset
    return positions - l * np.stack([np.cos(headings), np.sin(headings)], axis=-1)


def summarize(
    scn,
    times: np.ndarray,
    positions: np.ndarray,
    targets: np.ndarray,
    mode: str,
    headings: np.ndarray | None = None,
    commands: np.ndarray | None = None,
) -> dict:
    """The summary.json keys common to every mode (docs/summary.md), from recorded arrays:
    ``positions`` the control points the law steers, ``headings`` the bodies' headings,
    ``commands`` the body commands applied from each tick. Clearance, separation and
    contacts are judged on the bodies (radius r around each centre)."""
    N = positions.shape[1]
    offsets = np.array(scn.formation, dtype=float).reshape(N, 2)
    e_t = metrics.tracking_error(positions, offsets, targets)
    e_c = metrics.consensus_error(positions, offsets)
    centres = body_centres(scn, positions, headings)
    world = World.from_scenario(scn)
    if world.m:
        clear = metrics.clearances(centres, world.obs_c, world.obs_r, scn.radius)
    else:
        # No obstacles: the workspace walls are the only thing to hit (docs/model.md).
        clear = (world.wall_h[None, None, :] - centres @ world.wall_n.T).min(axis=2)
    sep = metrics.separation(centres, scn.radius)
    i0 = metrics.settling_index(e_t, e_c)
    after_t = e_t[i0:] if i0 is not None else None
    after_c = e_c[i0:] if i0 is not None else None
    return {
        "scenario": scn.name,
        "mode": mode,
        "warnings": list(scn.warnings),  # what the loader let run (scenario.Scenario.warnings)
        "robots": int(N),
        "duration_s": float(times[-1] - times[0]) if len(times) else 0.0,
        "ticks": int(len(times) - 1),
        "settling_time_s": float(times[i0]) if i0 is not None else None,
        "lemma2_bound_s": metrics.lemma2_bound(initial_gradient_sum(scn), scn.params.xi2, scn.params.kappa),
        "tracking_error": {
            "final": float(e_t[-1]),
            "max_after_settling": float(after_t.max()) if after_t is not None else None,
            "rms_after_settling": float(np.sqrt(np.mean(after_t**2))) if after_t is not None else None,
        },
        "consensus_error": {
            "final": float(e_c[-1]),
            "max_after_settling": float(after_c.max()) if after_c is not None else None,
        },
        "min_clearance": float(clear.min()),
        # One robot has no pair: report the workspace diagonal, a distance nothing can exceed.
        "min_separation": float(sep.min()) if N > 1 else _diagonal(scn),
        "collisions": int((clear < 0).sum()),
        "final_positions": positions[-1].tolist(),
        "body": getattr(scn, "body", "point"),
        "kinematics": getattr(scn, "kinematics", "single-integrator"),
        "contacts": count_contacts(centres, scn),
        "formation": [[float(d[0]), float(d[1])] for d in scn.formation],
        "formation_auto": bool(getattr(scn, "formation_auto", False)),
        **_peaks(scn, commands),
    }


def _peaks(scn, commands: np.ndarray | None) -> dict:
    """The fastest body command of the run (and turn rate, for unicycles)."""
    if commands is None or not len(commands):
        return {}
    c = np.asarray(commands, dtype=float).reshape(-1, 2)
    c = c[np.isfinite(c).all(axis=1)]
    if not len(c):
        return {}
    if getattr(scn, "kinematics", "single-integrator") == "unicycle":
        return {"peak_speed": float(np.abs(c[:, 0]).max()), "peak_turn_rate": float(np.abs(c[:, 1]).max())}
    return {"peak_speed": float(np.hypot(c[:, 0], c[:, 1]).max())}


def _diagonal(scn) -> float:
    (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
    return float(np.hypot(x1 - x0, y1 - y0))
