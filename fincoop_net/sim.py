"""The whole swarm in one process, deterministically: the loop anyone can read.

    swarm = Swarm(load("paper-ring5"))
    for _ in range(swarm.scenario.ticks):
        swarm.step()

``simulate(scn)`` runs it to the end and returns arrays; ``summary.summarize`` turns recorded
arrays (from here or from the monitor of a distributed run) into summary.json's keys (docs/summary.md).
Robots step synchronously from the same snapshot of states of tick k, exactly what each
robot process does in lockstep mode.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fincoop_net.core import arrival, metrics
from fincoop_net.core.agent import Neighbour, NonFiniteState, Tick, tick_of
from fincoop_net.core.controller import Controller
from fincoop_net.engine import make_plant
from fincoop_net.plant import sensed_by, take_planned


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
        self.delay = scn.sensing_delay_ticks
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
        # plain floats, as a robot process decodes them from the wire: numpy scalars can round
        # a power or a product differently, and one flipped branch is a different run
        pz, sz = poses.tolist(), seen.tolist()
        sent = np.zeros((scn.n, 2))
        for i, c in enumerate(self.controllers):
            others = [(j, *sz[j]) for j in near[i]]
            cmd, _ = c.command(tick, snapshot, tuple(pz[i]), self.k, others, ks)
            sent[i] = (cmd.a, cmd.b)
        check_finite(self.k, sent, "command")  # the law itself broke: the run fails (the plant would stop it)
        self.plant.apply(sent, tick.dt)
        self.cmds = self.plant.applied  # what the bodies moved with (the plant's guard)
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


class DelayedSwarm(Swarm):
    """The swarm over robot links of a constant delay, as a deterministic model in one
    process (docs/model.md §10): what a robot sends (its command, its state) arrives
    ``delay`` ticks later, and a pose reaches its robot ``pose_delay`` ticks after its tick
    (default ``delay``: links delayed both ways, as on a network; ``fincoop run --fault
    delay=D`` delays what robots send only, ``pose_delay = 0``). A state crosses the
    sender's link and, with ``pose_delay``, the receiver's. Each robot plans its command
    ``lead`` ticks ahead of its newest pose (``Controller.predict``); the plant applies a
    command at its tick if it has arrived and the body is where it was planned for
    (``same_pose``), else stops the body for that tick -- the world's rule. Commands in
    ``drop`` ((robot, tick) pairs) are lost on the way."""

    def __init__(
        self,
        scn,
        delay: int,
        lead: int | None = None,
        drop: frozenset = frozenset(),
        pose_delay: int | None = None,
    ) -> None:
        super().__init__(scn)
        self.link = int(delay)
        self.down = self.link if pose_delay is None else int(pose_delay)
        self.lead = self.down + self.link + 1 if lead is None else int(lead)
        self.drop = drop
        self.controllers = [Controller.from_scenario(scn, i, lead_ticks=self.lead) for i in range(scn.n)]
        self.agents = [c.agent for c in self.controllers]
        self._poses: list[tuple[list, list[list[int]]]] = []  # per tick: poses, who senses whom
        self._states: list[tuple[int, Neighbour]] = []  # (tick published, state), by tick
        self._inflight: dict[int, list] = {}  # arrival tick -> [(robot, Command)]
        self._ahead: list[dict] = [{} for _ in range(scn.n)]  # the plant's commands by tick
        self.stopped = self.mispredicted = 0

    def step(self) -> Tick:
        scn, k, K = self.scenario, self.k, self.scenario.ticks
        poses = self.plant.poses()
        near = sensed_by(poses, scn.sensing_range) if self.body.disk else [[] for _ in self.agents]
        self._poses.append((poses.tolist(), near))
        j = k - self.down  # the newest pose the robots have
        heard: dict[int, list[Neighbour]] = {}  # by robot: the states that have crossed both links
        for kp, n in self._states:
            if kp <= k - self.link - self.down - 1:
                heard.setdefault(n.id, []).append(n)
        if j >= 0:
            pz, nz = self._poses[j]
            for i, c in enumerate(self.controllers):
                a = c.agent
                if not a.k <= j + self.lead <= K - 1:
                    continue
                m = j + self.lead
                nbrs: dict[int, Neighbour] = {}
                for q in a.neighbours:  # each neighbour's newest state of a tick <= m
                    got = [n for n in heard.get(q, ()) if n.k <= m]
                    if got:
                        nbrs[q] = max(got, key=lambda n: n.k)
                others = [(q, *pz[q]) for q in nz[i]]
                cmd, _ = c.command(tick_of(scn, m), nbrs, tuple(pz[i]), j, others, j)
                if (i, m) not in self.drop:
                    self._inflight.setdefault(k + self.link, []).append((i, cmd))
                t = a.k * (1.0 / scn.rate)
                self._states.append((k, Neighbour(i, a.k, t, a.z_tuple)))
        # states older than every robot's use (two links): no longer needed
        self._states = [
            (kp, n) for kp, n in self._states if kp > k - self.link - self.down - 1 - 4 * self.lead
        ]
        for i, cmd in self._inflight.pop(k, []):
            self._ahead[i][cmd.k] = cmd
        pl = poses.tolist()
        self.cmds = np.zeros((scn.n, 2))
        for i in range(scn.n):
            cmd, ok = take_planned(self._ahead[i], k, tuple(pl[i]), self.body)
            if ok:
                self.cmds[i] = (cmd.a, cmd.b)
            else:  # ticks 0..L-1 cannot have a command: not counted
                self.stopped += cmd is not None or k >= self.lead
                self.mispredicted += cmd is not None
        tick = tick_of(scn, k)
        check_finite(k, self.cmds, "command")
        self.plant.apply(self.cmds, tick.dt)
        self.cmds = self.plant.applied
        self.k += 1
        return tick


def control_points(poses: np.ndarray, body) -> np.ndarray:
    if body.l == 0.0:
        return poses[:, :2].copy()
    return poses[:, :2] + body.l * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=-1)


def check_finite(k: int, rows: np.ndarray, what: str) -> None:
    """Raise NonFiniteState for the first robot whose row of ``rows`` (N, 2) is not finite."""
    ok = np.isfinite(rows).all(axis=-1)
    if not ok.all():
        i = int(np.argmin(ok))
        shown = ", ".join(map(repr, rows[i].tolist()))
        raise NonFiniteState(f"tick {k}: robot {i}'s {what} is not finite ({shown})")


def simulate(scn, on_tick: Callable[..., None] | None = None, swarm: Swarm | None = None) -> SimResult:
    """Run ``scn.ticks`` ticks. ``on_tick(k, tick_k, positions_k, commands_k, headings_k)`` is
    called for every recorded tick (k = 0..K; commands are those applied from t_k).
    ``swarm``: another loop over the same scenario (a ``DelayedSwarm``)."""
    swarm = swarm if swarm is not None else Swarm(scn)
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
        check_finite(k, vel[k], "command")
        check_finite(k + 1, pos[k + 1], "position")
        tgt[k], tgv[k] = tick.U, tick.dU
        if on_tick:
            on_tick(k, tick, pos[k], vel[k], head[k])
    last = tick_of(scn, K)
    tgt[K], tgv[K] = last.U, last.dU
    if on_tick:
        on_tick(K, last, pos[K], vel[K], head[K])
    swarm.plant.close()
    times = np.arange(K + 1) / scn.rate
    offsets = arrival.offsets_at(scn, times)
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
