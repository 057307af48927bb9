"""The plant: the robots' bodies, their sensors, and the judge of contacts (docs/plant.md).

The world role (net/world.py) and ``fincoop simulate`` (sim.py) run this same code, so a
lockstep run equals a simulation bit for bit. A plant owns each body's pose (x, y, heading
of the body centre), applies the robots' commands over a tick with the body's kinematics
(core/bodies.py), tells each robot which others it senses, and judges contacts from its own
poses -- never from what the controllers believe. Whatever a command says, the plant
enforces the bodies' limits (``Guard``) and counts what it clamps or refuses per robot and
by reason (``CommandCounts``). ``engine.make_plant(scn)`` builds one (ours or IR-SIM's):
``poses()`` (N, 3), ``apply(cmds, dt)`` with (N, 2) commands, ``applied`` what the bodies moved with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fincoop_net.core import bodies
from fincoop_net.core.controller import Body, initial_pose, same_pose

ENGINES = ("builtin", "irsim")


class Plant(Protocol):
    n: int

    def poses(self) -> np.ndarray:
        """(N, 3) float64: x, y, heading (rad) of each body centre."""
        ...

    guard: Guard

    def apply(self, cmds: np.ndarray, dt: float) -> None:
        """Advance every body by dt under ``cmds`` (N, 2), whatever they say: through ``guard``."""
        ...

    @property
    def applied(self) -> np.ndarray:
        """(N, 2): the commands the bodies moved with over the last ``apply`` (after the guard)."""
        ...

    def collisions(self) -> np.ndarray | None:
        """(N,) bool: the engine's own collision flags after the last ``apply`` (or None)."""
        ...

    def close(self) -> None: ...


class BuiltinPlant:
    """Exact integration of every body over a tick: c + dt u for a single integrator (the
    same floats as the law's own prediction), the arc of constant (v, omega) for a unicycle."""

    def __init__(self, scn) -> None:
        self.n = scn.n
        self.unicycle = scn.kinematics == "unicycle"
        poses = [initial_pose(scn, i) for i in range(scn.n)]
        self._c = [(p[0], p[1]) for p in poses]
        self._th = [p[2] for p in poses]
        self.guard = Guard(scn)
        self.applied = np.zeros((self.n, 2))

    def poses(self) -> np.ndarray:
        return np.array([(c[0], c[1], th) for c, th in zip(self._c, self._th, strict=True)], dtype=float)

    def pose(self, i: int) -> tuple[float, float, float]:
        return (self._c[i][0], self._c[i][1], self._th[i])

    def apply(self, cmds, dt: float) -> None:
        before = [self.pose(i) for i in range(self.n)]
        limited = self.guard.limit(cmds)
        after = [
            bodies.advance(p, a, b, dt, self.unicycle) for p, (a, b) in zip(before, limited, strict=True)
        ]
        for i in self.guard.unsafe(before, after):
            after[i], limited[i] = before[i], (0.0, 0.0)  # stopped for the tick
        for i, (x, y, th) in enumerate(after):
            self._c[i], self._th[i] = (x, y), th
        self.applied = np.array(limited, dtype=float).reshape(self.n, 2)

    def collisions(self) -> np.ndarray | None:
        return None

    def close(self) -> None:
        pass


# A command within this much of a limit (relative) is applied as it came: the law's own
# saturation rounds to a few ulps either side of the limit, and is not a clamp.
LIMIT_SLACK = 1e-9
CLAMP_REASONS = ("speed", "turn_rate")
# non_finite: NaN or inf; malformed: a message on a robot's cmd key that is no valid command
# (the world; counted with the messages rejected too); outside_window: for a tick outside the
# plan window (ahead of the poses by more than the command lead, past the run, or older than
# the robot's newest); conflict: a second, different command for one robot and tick (both
# refused: the body stops); contact: it would move the body into a contact it was not in
# (the body stops for the tick)
REFUSE_REASONS = ("non_finite", "malformed", "outside_window", "conflict", "contact")
SMALL_N = 16  # up to this many bodies the guard judges in plain floats (fewer calls than numpy)


class CommandCounts:
    """What a plant clamped and refused, per robot and by reason (summary.json's
    ``commands_clamped`` / ``commands_refused``, docs/summary.md)."""

    def __init__(self) -> None:
        self.clamped: dict[int, dict[str, int]] = {}
        self.refused: dict[int, dict[str, int]] = {}

    def clamp(self, i: int, reason: str) -> None:
        by = self.clamped.setdefault(i, {})
        by[reason] = by.get(reason, 0) + 1

    def refuse(self, i: int, reason: str, n: int = 1) -> None:
        by = self.refused.setdefault(i, {})
        by[reason] = by.get(reason, 0) + n

    def figures(self) -> dict[str, dict]:
        return {"commands_clamped": tally(self.clamped), "commands_refused": tally(self.refused)}


def tally(by_robot: dict[int, dict[str, int]]) -> dict:
    """``{total, by_reason, by_robot}`` of counts by robot and reason."""
    reasons: dict[str, int] = {}
    for counts in by_robot.values():
        for why, n in counts.items():
            reasons[why] = reasons.get(why, 0) + n
    robots = {str(i): sum(c.values()) for i, c in sorted(by_robot.items()) if sum(c.values())}
    return {"total": sum(reasons.values()), "by_reason": dict(sorted(reasons.items())), "by_robot": robots}


class Guard:
    """Every body's limits, enforced by the plant whatever a command says (docs/plant.md):

    - a command that is not finite is refused (the body stops for the tick);
    - a single integrator's |(vx, vy)| above ``max_speed`` is scaled to it; a unicycle's
      (v, omega) is scaled by one factor to |v| <= max_speed and |omega| <= max_turn_rate
      (core/bodies.py ``limit``: the control point keeps its direction);
    - a step that would move a body into a contact it was not in (an obstacle, the wall, or
      for disk bodies another body, judged at the tick's end) is refused: the body stops.

    Commands within the limits leave it bit for bit as they came."""

    def __init__(self, scn) -> None:
        self.n = scn.n
        self.unicycle = scn.kinematics == "unicycle"
        vmax = scn.params.max_speed
        wmax = scn.max_turn_rate if self.unicycle else None
        self.vmax = None if vmax is None else float(vmax)
        self.wmax = None if wmax is None else float(wmax)
        self.scn = scn
        self.disk = scn.body == "disk"
        self.r = float(scn.radius)
        self.counts = CommandCounts()
        self.bodies = _Bodies(scn)
        self._obs = [(float(o.center[0]), float(o.center[1]), float(o.radius)) for o in scn.obstacles]
        self._box = (tuple(map(float, scn.workspace.min)), tuple(map(float, scn.workspace.max)))
        self._last: tuple[np.ndarray, ContactFlags] | None = None  # the newest poses judged

    def limit(self, cmds) -> list[tuple[float, float]]:
        """Each robot's command within its limits (counted when clamped or refused)."""
        out = []
        vmax, wmax = self.vmax, self.wmax
        for i in range(self.n):
            a, b = float(cmds[i][0]), float(cmds[i][1])
            if not (math.isfinite(a) and math.isfinite(b)):
                self.counts.refuse(i, "non_finite")
                out.append((0.0, 0.0))
                continue
            if self.unicycle:
                over_v = vmax is not None and abs(a) > vmax * (1.0 + LIMIT_SLACK)
                over_w = wmax is not None and abs(b) > wmax * (1.0 + LIMIT_SLACK)
                if over_v or over_w:
                    self.counts.clamp(i, "speed" if over_v else "turn_rate")
                    a, b = bodies.limit(a, b, vmax, wmax)
            elif vmax is not None:
                sp = math.hypot(a, b)
                if sp > vmax * (1.0 + LIMIT_SLACK):
                    self.counts.clamp(i, "speed")
                    a, b = a * vmax / sp, b * vmax / sp
            out.append((a, b))
        return out

    def _flags(self, c: np.ndarray) -> ContactFlags:
        ob, rb, wa = self.bodies.flags(c[None])
        return ContactFlags(ob[0], rb[0], wa[0])

    def unsafe(self, before: list, after: list) -> list[int]:
        """The robots whose step ``before`` -> ``after`` (poses of body centres) would bring
        them into a contact they were not in; each is counted as refused ("contact") and
        must stay at ``before``. Checked at once for every body (a few bodies: in plain
        floats, fewer calls than numpy's); only when some pair would touch, robot by robot
        against the others' poses as they stand (so the stops cannot make a new contact).
        Every distance is sqrt(dx dx + dy dy), the floats the judge compares."""
        bad, pair = self._small(before, after) if self.n <= SMALL_N else self._many(before, after)
        if self.disk and self.n > 1 and pair:
            bad = self._one_by_one(before, after, bad)
        for i in bad:
            self.counts.refuse(i, "contact")
        return sorted(bad)

    def _hits(self, x: float, y: float) -> tuple[bool, bool]:
        """(obstacle, wall) contact of a body centred at (x, y)."""
        r = self.r
        ob = False
        for ox, oy, rho in self._obs:
            dx, dy = x - ox, y - oy
            if math.sqrt(dx * dx + dy * dy) - rho - r < 0.0:
                ob = True
                break
        (lx, ly), (hx, hy) = self._box
        return ob, x - r < lx or y - r < ly or x + r > hx or y + r > hy

    def _small(self, before: list, after: list) -> tuple[list[int], bool]:
        bad = []
        for i in range(self.n):
            ax, ay = after[i][0], after[i][1]
            if not (math.isfinite(ax) and math.isfinite(ay)):
                bad.append(i)
                continue
            oa, wa = self._hits(ax, ay)
            if oa or wa:
                ob, wb = self._hits(before[i][0], before[i][1])
                if (oa and not ob) or (wa and not wb):
                    bad.append(i)
        pair = False
        if self.disk:
            lim = 2.0 * self.r
            pts = [(p[0], p[1]) for p in after]
            for i, (xi, yi) in enumerate(pts):
                for xj, yj in pts[i + 1 :]:
                    dx, dy = xi - xj, yi - yj
                    if math.sqrt(dx * dx + dy * dy) < lim:
                        pair = True
                        break
                if pair:
                    break
        return bad, pair

    def _many(self, before: list, after: list) -> tuple[list[int], bool]:
        b = np.asarray(before, dtype=float).reshape(self.n, 3)[:, :2]
        a = np.asarray(after, dtype=float).reshape(self.n, 3)[:, :2]
        last = self._last
        # the poses before are, but for a stop, the last tick's after: judged once
        fb = last[1] if last is not None and np.array_equal(last[0], b) else self._flags(b)
        fa = self._flags(a)
        bad = (fa.obstacle & ~fb.obstacle) | (fa.wall & ~fb.wall) | ~np.isfinite(a).all(axis=1)
        out = [int(i) for i in np.flatnonzero(bad)]
        self._last = None if out or fa.robot.any() else (a, fa)
        return out, bool(fa.robot.any())

    def _one_by_one(self, before: list, after: list, bad: list[int]) -> list[int]:
        """Robot by robot: a step that ends closer than 2r to another body (at its pose as it
        stands: moved already, or not yet) and closer than it started is refused."""
        lim = 2.0 * self.r
        cur = [(p[0], p[1]) for p in before]
        out = list(bad)
        stopped = set(bad)
        for i in range(self.n):
            if i in stopped:
                continue
            (ax, ay), (bx, by) = after[i][:2], before[i][:2]
            for j, (cx, cy) in enumerate(cur):
                if j == i:
                    continue
                dx, dy = ax - cx, ay - cy
                d_new = math.sqrt(dx * dx + dy * dy)
                if d_new < lim:
                    ex, ey = bx - cx, by - cy
                    if d_new < math.sqrt(ex * ex + ey * ey):
                        stopped.add(i)
                        out.append(i)
                        break
            else:
                cur[i] = (ax, ay)
        return out


def take_planned(ahead: dict, k: int, pose: tuple[float, float, float], body: Body) -> tuple[object, bool]:
    """A command lead's rule (docs/plant.md): the command planned for tick ``k`` taken out of
    ``ahead`` (tick -> command, older ones dropped too), and whether the plant applies it at
    ``pose`` -- only if it was planned for where the body is (``same_pose``). (None, False):
    no command for the tick; (cmd, False): planned for another pose. Either way the body
    stops for the tick. The world role and sim.DelayedSwarm both apply it."""
    cmd = ahead.pop(k, None)
    for old in [t for t in ahead if t < k]:
        del ahead[old]
    if cmd is None:
        return None, False
    return cmd, cmd.at is None or same_pose(body, cmd.at, pose)


# Robots reported per sensing: the nearest this many within range. In a packed swarm the
# nearest two rings of neighbours (18 in a hexagonal packing) are all a step can reach; more
# rows only cost every robot and the wire (docs/plant.md).
MAX_SENSED = 24


def sensed_by(poses: np.ndarray, sensing_range: float, most: int = MAX_SENSED) -> list[list[int]]:
    """For each robot, the others whose body centre is within ``sensing_range`` of its own --
    the ``most`` nearest of them (ties by robot number) -- in robot order (a range sensor:
    positions only, no communication)."""
    c = poses[:, :2]
    n = len(c)
    d2 = ((c[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
    near = d2 <= sensing_range * sensing_range
    np.fill_diagonal(near, False)
    counts = near.sum(axis=1)
    if n and counts.max() > most:
        # whole-matrix operations, not a few numpy calls per robot (the world does this every
        # tick): each robot's rank of every other by distance, ties by robot number (a stable
        # sort puts out-of-range ones, at inf, last); keep the ``most`` nearest in range
        order = np.argsort(np.where(near, d2, np.inf), axis=1, kind="stable")
        rank = np.empty_like(order)
        rank[np.arange(n)[:, None], order] = np.arange(n)
        near &= rank < most
        counts = np.minimum(counts, most)
    cols = np.nonzero(near)[1]  # row by row, each row's in robot order
    return [part.tolist() for part in np.split(cols, np.cumsum(counts)[:-1])] if n else []


@dataclass(frozen=True)
class ContactFlags:
    obstacle: np.ndarray  # (N,) bool: the body overlaps an obstacle
    robot: np.ndarray  # (N,) bool: the body overlaps another body (disk bodies only)
    wall: np.ndarray  # (N,) bool: the body crosses the workspace boundary


def contacts(poses: np.ndarray, scn) -> ContactFlags:
    """Contacts of the body disks (radius r around each centre) at one instant."""
    return contacts_of(poses[:, :2], scn)


def contacts_of(c: np.ndarray, scn) -> ContactFlags:
    """``contacts`` of the body centres ``c`` (N, 2)."""
    ob, rb, wa = contact_flags(np.asarray(c, dtype=float)[None], scn)
    return ContactFlags(ob[0], rb[0], wa[0])


def contact_flags(centres: np.ndarray, scn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, N) bool each, of the body centres ``centres`` (K, N, 2) at K instants: the body
    overlaps an obstacle (distance - rho - r < 0), another body (disk bodies: distance < 2r),
    crosses the workspace boundary. A NaN centre (no pose) is in no contact and no pair."""
    return _Bodies(scn).flags(centres)


class _Bodies:
    """What contacts are judged against, from the scenario once (the world judges every tick).
    Pairs by their squared distances (no (K, N, N, 2) copies); the roots are taken as
    ``norm`` takes them, so every comparison is of the same floats."""

    def __init__(self, scn) -> None:
        self.r = float(scn.radius)
        self.oc = np.array([o.center for o in scn.obstacles], dtype=float).reshape(-1, 2)
        self.orad = np.array([o.radius for o in scn.obstacles], dtype=float)
        self.lo = np.array(scn.workspace.min, dtype=float)
        self.hi = np.array(scn.workspace.max, dtype=float)
        self.disk = scn.body == "disk"
        self.pairs: tuple[np.ndarray, np.ndarray] | None = None

    def flags(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = np.asarray(centres, dtype=float)
        k, n = c.shape[:2]
        r = self.r
        ok = np.isfinite(c).all(axis=2)
        x, y = c[..., 0], c[..., 1]
        with np.errstate(invalid="ignore"):
            if len(self.orad):
                dx, dy = x[..., None] - self.oc[:, 0], y[..., None] - self.oc[:, 1]
                obstacle = (np.sqrt(dx * dx + dy * dy) - self.orad - r < 0.0).any(axis=2)
            else:
                obstacle = np.zeros((k, n), dtype=bool)
            robot = np.zeros((k, n), dtype=bool)
            if self.disk and n > 1:
                if self.pairs is None or len(self.pairs[0]) != n * (n - 1) // 2:
                    self.pairs = np.triu_indices(n, 1)
                iu, ju = self.pairs
                step = max(1, 2**20 // len(iu))  # instants at a time: ~1M pairs in memory at most
                for k0 in range(0, k, step):
                    xs, ys = x[k0 : k0 + step], y[k0 : k0 + step]
                    dx, dy = xs[:, iu] - xs[:, ju], ys[:, iu] - ys[:, ju]
                    hit = np.sqrt(dx * dx + dy * dy) < 2.0 * r  # NaN pairs compare False
                    kk, pp = np.nonzero(hit)
                    robot[k0 + kk, iu[pp]] = True
                    robot[k0 + kk, ju[pp]] = True
            wall = ((c - r < self.lo) | (c + r > self.hi)).any(axis=2)
        return obstacle & ok, robot, wall & ok


def count_contacts(centres: np.ndarray, scn) -> dict[str, int]:
    """summary.json's ``contacts``: robot-ticks in contact over a run, from the body centres
    ``centres`` (K+1, N, 2) the plant recorded; NaN rows (no pose) are skipped."""
    ob, rb, wa = contact_flags(np.asarray(centres, dtype=float).reshape(-1, *np.shape(centres)[-2:]), scn)
    return {"robot_obstacle": int(ob.sum()), "robot_robot": int(rb.sum()), "wall": int(wa.sum())}


def count_outside(centres: np.ndarray, scn) -> int:
    """Robot-ticks whose body centre lies outside the workspace, from ``centres`` (K, N, 2)
    (NaN: no pose, not counted). Each is also a ``wall`` contact."""
    c = np.asarray(centres, dtype=float)
    lo = np.array(scn.workspace.min, dtype=float)
    hi = np.array(scn.workspace.max, dtype=float)
    with np.errstate(invalid="ignore"):
        return int(((c < lo) | (c > hi)).any(axis=-1).sum())
