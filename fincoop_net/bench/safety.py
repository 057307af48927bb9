"""Baselines for inter-robot safety in ``fincoop bench``: ``orca`` (RVO2 through ``pyrvo``)
and ``bc-qp`` (Robotarium-style barrier certificates solved by cvxopt), run on the same
scenarios as our law and judged with the same summary; ``step_cost`` times one robot's
decision for all three. What each does: docs/benchmarks.md, "The batch simulator and the
safety baselines".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fincoop_net.bench.timing import BOX, obstacle_field
from fincoop_net.plant import count_contacts

METHODS = ("fincoop", "orca", "bc-qp")
GOAL_GAIN = 2.0  # 1/s: preferred velocity K (U + d_i - x_i) + U'
DEFAULT_VMAX = 1.0  # m/s when the scenario gives no max_speed
BC_GAIN = 10.0  # gamma of the barrier certificates, 1/s
POLY_SIDES = 16


def _vmax(scn) -> float:
    return float(scn.params.max_speed) if scn.params.max_speed is not None else DEFAULT_VMAX


def _goal_velocities(x: np.ndarray, scn, U: np.ndarray, dU: np.ndarray, t: float = 0.0) -> np.ndarray:
    """K (slot - x) + slot', limited to v_max: slot_i = U + d_i, or U(t + tau_i) for a
    formation that trails along the target's path (d_i(t) = U(t + tau_i) - U(t))."""
    if scn.formation_kind == "trail":
        at = [scn.target.at(t + lag) for lag in scn.formation_lags]
        slot = np.array([a[0] for a in at], dtype=float).reshape(-1, 2)
        vel = np.array([a[1] for a in at], dtype=float).reshape(-1, 2)
        if scn.formation_lanes:  # a trail in lanes: beside the path (lanes.lane_offset)
            from fincoop_net.core.lanes import lane_offset, lane_velocity

            pairs = tuple(zip(scn.formation_lags, scn.formation_lanes, strict=True))
            sh = scn.formation_shift
            slot = U + np.array([lane_offset(scn.target.at, a, w, t, sh) for a, w in pairs], dtype=float)
            vel = np.array([lane_velocity(scn.target.at, a, w, t, sh) for a, w in pairs], dtype=float)
        return _limit(GOAL_GAIN * (slot - x) + vel, _vmax(scn))
    off = np.asarray(scn.formation, dtype=float).reshape(-1, 2)
    u = GOAL_GAIN * (U + off - x) + dU
    return _limit(u, _vmax(scn))


def _limit(u: np.ndarray, vmax: float) -> np.ndarray:
    sp = np.linalg.norm(u, axis=1, keepdims=True)
    return np.where(sp > vmax, u * (vmax / np.maximum(sp, 1e-300)), u)


def _disk_polygon(c, rho: float, sides: int = POLY_SIDES) -> list[tuple[float, float]]:
    """Counter-clockwise polygon circumscribing the disk (the disk lies inside it)."""
    R = rho / math.cos(math.pi / sides)
    return [
        (c[0] + R * math.cos(2 * math.pi * k / sides), c[1] + R * math.sin(2 * math.pi * k / sides))
        for k in range(sides)
    ]


def _wall_polygons(ws, t: float = 1.0) -> list[list[tuple[float, float]]]:
    (x0, y0), (x1, y1) = ws.min, ws.max
    boxes = [
        (x0 - t, y0 - t, x0, y1 + t),
        (x1, y0 - t, x1 + t, y1 + t),
        (x0 - t, y0 - t, x1 + t, y0),
        (x0 - t, y1, x1 + t, y1 + t),
    ]
    return [[(a, b), (c, b), (c, d), (a, d)] for a, b, c, d in boxes]


class Orca:
    """The swarm in one RVO2 simulator."""

    def __init__(self, scn, x0: np.ndarray, radius: float | None = None) -> None:
        import pyrvo

        self.pyrvo = pyrvo
        r = float(scn.radius) if radius is None else radius
        # RVO2's agents stay apart by their radii only up to its linear-program slack: a
        # small margin, as ROW_GAP_OF_R is for ours.
        self.sim = pyrvo.RVOSimulator(scn.dt, float(scn.sensing_range), 10, 1.0, 0.5, 1.05 * r, _vmax(scn))
        for p in x0:
            self.sim.add_agent((float(p[0]), float(p[1])))
        for o in scn.obstacles:
            self.sim.add_obstacle(_disk_polygon(o.center, o.radius))
        for poly in _wall_polygons(scn.workspace):
            self.sim.add_obstacle(poly)
        self.sim.process_obstacles()
        self.n = len(x0)

    def step(self, pref: np.ndarray) -> np.ndarray:
        for i in range(self.n):
            self.sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
        self.sim.do_step()
        out = np.empty((self.n, 2))
        for i in range(self.n):
            p = self.sim.get_agent_position(i)
            out[i] = (p.x, p.y) if hasattr(p, "x") else (p[0], p[1])
        return out

    def velocities(self, x: np.ndarray, v: np.ndarray, pref: np.ndarray) -> np.ndarray:
        """ORCA's new velocities for agents at ``x`` moving with ``v`` (the bodies are moved
        elsewhere: a unicycle's control point is not where RVO2 would put it)."""
        for i in range(self.n):
            self.sim.set_agent_position(i, (float(x[i, 0]), float(x[i, 1])))
            self.sim.set_agent_velocity(i, (float(v[i, 0]), float(v[i, 1])))
        self.step(pref)
        out = np.empty((self.n, 2))
        for i in range(self.n):
            q = self.sim.get_agent_velocity(i)
            out[i] = (q.x, q.y) if hasattr(q, "x") else (q[0], q[1])
        return out


def bc_filter(
    x: np.ndarray, u_nom: np.ndarray, scn, gamma: float = BC_GAIN, radius: float | None = None
) -> np.ndarray:
    """The barrier-certificate QP for the whole swarm (cvxopt), then the speed limit."""
    from cvxopt import matrix, solvers

    n = len(x)
    r = float(scn.radius) if radius is None else radius
    rows, rhs = [], []
    R = float(scn.sensing_range)
    for i in range(n):
        for j in range(i + 1, n):
            e = x[i] - x[j]
            d2 = float(e @ e)
            if d2 > R * R:
                continue
            g = np.zeros(2 * n)
            g[2 * i : 2 * i + 2] = -2.0 * e
            g[2 * j : 2 * j + 2] = 2.0 * e
            rows.append(g)
            rhs.append(gamma * (d2 - (2.0 * r) ** 2))
        for o in scn.obstacles:
            e = x[i] - np.asarray(o.center)
            g = np.zeros(2 * n)
            g[2 * i : 2 * i + 2] = -2.0 * e
            rows.append(g)
            rhs.append(gamma * (float(e @ e) - (r + o.radius) ** 2))
        (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
        for nv, h in (
            ((1.0, 0.0), x1 - r),
            ((-1.0, 0.0), -(x0 + r)),
            ((0.0, 1.0), y1 - r),
            ((0.0, -1.0), -(y0 + r)),
        ):
            g = np.zeros(2 * n)
            g[2 * i : 2 * i + 2] = nv
            rows.append(g)
            rhs.append(gamma * (h - float(np.dot(nv, x[i]))))
    P = matrix(2.0 * np.eye(2 * n))
    q = matrix(-2.0 * u_nom.reshape(-1))
    solvers.options["show_progress"] = False
    sol = solvers.qp(P, q, matrix(np.array(rows)), matrix(np.array(rhs)))
    u = np.array(sol["x"]).reshape(n, 2) if sol["status"] == "optimal" else np.zeros((n, 2))
    return _limit(u, _vmax(scn))


def simulate_baseline(scn, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(times, positions, targets, decision seconds per robot-step) of ``method`` on ``scn``
    (single integrators; ``simulate_unicycle_baseline`` for unicycles)."""
    K, N, dt = scn.ticks, scn.n, scn.dt
    x = np.asarray(scn.initial, dtype=float).copy()
    pos = np.zeros((K + 1, N, 2))
    tgt = np.zeros((K + 1, 2))
    pos[0] = x
    orca = Orca(scn, x) if method == "orca" else None
    spent = 0.0
    for k in range(K + 1):
        U, dU = scn.target.at(k * dt)
        tgt[k] = U
        if k == K:
            break
        pref = _goal_velocities(x, scn, np.asarray(U, float), np.asarray(dU, float), k * dt)
        t0 = time.perf_counter()
        if orca is not None:
            x = orca.step(pref)
        else:
            u = bc_filter(x, pref, scn)
        spent += time.perf_counter() - t0
        if orca is None:
            x = x + dt * u
        pos[k + 1] = x
    return np.arange(K + 1) / scn.rate, pos, tgt, spent / max(1, K * N)


def simulate_unicycle_baseline(
    scn, method: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """(times, control points, headings, targets, decision seconds per robot-step) of
    ``method`` on a unicycle scenario: the safe velocity of each control point (ORCA or the
    BC-QP, disks of r + l) through eq. (9.2), ``bodies.limit`` and the exact arc."""
    from fincoop_net.core import bodies

    K, N, dt, ell = scn.ticks, scn.n, scn.dt, float(scn.control_offset)
    vmax, wmax = scn.params.max_speed, scn.max_turn_rate
    poses = [
        (float(c[0]), float(c[1]), float(th))
        for c, th in zip(np.asarray(scn.initial, dtype=float).reshape(N, 2), scn.headings, strict=True)
    ]

    def points() -> np.ndarray:
        return np.array([bodies.control_point((p[0], p[1]), p[2], ell) for p in poses]).reshape(N, 2)

    pos, head, tgt = np.zeros((K + 1, N, 2)), np.zeros((K + 1, N)), np.zeros((K + 1, 2))
    pos[0], head[0] = points(), [p[2] for p in poses]
    reach = float(scn.radius) + ell  # the body disk lies in this disk around the control point
    orca = Orca(scn, pos[0], radius=reach) if method == "orca" else None
    moving = np.zeros((N, 2))  # the control points' velocities of the last tick
    spent = 0.0
    for k in range(K + 1):
        U, dU = scn.target.at(k * dt)
        tgt[k] = U
        if k == K:
            break
        x = pos[k]
        pref = _goal_velocities(x, scn, np.asarray(U, float), np.asarray(dU, float), k * dt)
        t0 = time.perf_counter()
        u = orca.velocities(x, moving, pref) if orca is not None else bc_filter(x, pref, scn, radius=reach)
        spent += time.perf_counter() - t0
        for i in range(N):
            v, w = bodies.limit(
                *bodies.si_to_unicycle((float(u[i, 0]), float(u[i, 1])), poses[i][2], ell), vmax, wmax
            )
            moving[i] = bodies.control_point_velocity(v, w, poses[i][2], ell)
            poses[i] = bodies.advance(poses[i], v, w, dt, True)
        pos[k + 1], head[k + 1] = points(), [p[2] for p in poses]
    return np.arange(K + 1) / scn.rate, pos, head, tgt, spent / max(1, K * N)


def run_one(scn, method: str) -> dict[str, Any]:
    """One scenario under one method: the summary's safety and tracking numbers."""
    from fincoop_net.sim import simulate
    from fincoop_net.summary import summarize

    if method == "fincoop":
        t0 = time.perf_counter()
        r = simulate(scn)
        wall = time.perf_counter() - t0
        sm = summarize(scn, r.times, r.positions, r.targets, "simulate", r.headings, r.velocities)
        per = wall / max(1, scn.ticks * scn.n)
        c = sm["contacts"]  # judged on the bodies (a unicycle's centre is behind its point)
    elif scn.kinematics == "unicycle":
        times, pos, head, tgt, per = simulate_unicycle_baseline(scn, method)
        sm = summarize(scn, times, pos, tgt, "simulate", head)
        c = sm["contacts"]  # judged on the bodies, as for ours
    else:
        times, pos, tgt, per = simulate_baseline(scn, method)
        sm = summarize(scn, times, pos, tgt, "simulate")
        c = count_contacts(pos, scn)
    return {
        "scenario": scn.name,
        "method": method,
        "robot_robot": c["robot_robot"],
        "robot_obstacle": c["robot_obstacle"] + c.get("wall", 0),
        "min_separation": sm["min_separation"],
        "settling_time_s": sm["settling_time_s"],
        "settle_ratio": sm["settle_ratio"],  # settling / the straight-line bound (docs/summary.md)
        "steady_error": sm["tracking_error"]["rms_after_settling"],
        "final_error": sm["tracking_error"]["final"],
        "sim_us_per_robot_step": per * 1e6,
    }


def step_cost(number: int = 300, repeat: int = 3) -> dict[str, float]:
    """Microseconds of one robot's decision with 10 sensed robots and 10 obstacles."""
    import timeit

    from cvxopt import matrix, solvers

    from fincoop_net.core.geometry import World
    from fincoop_net.core.neurodynamics import LawInput, step
    from fincoop_net.core.params import LawParams

    obs = obstacle_field(10)
    p = (0.05, -0.02)
    ang = [2 * math.pi * k / 10 for k in range(10)]
    others = [(p[0] + 0.35 * math.cos(a), p[1] + 0.35 * math.sin(a)) for a in ang]
    world = World.build(0.1, obs, BOX)
    sensed = [(qx, qy, 0.105) for qx, qy in others]
    params = LawParams()
    ref, nbr = [p, p], [(0.1, 0.05), (0.09, 0.04)]
    v, d = (0.1, 0.05), (0.0, 0.0)
    inp = LawInput(p, v, d, ref, nbr, (1.0, 0.5), (0.1, -0.2), 20.0, 0.01, world, 0.04, sensed)

    def ours() -> None:
        step(inp, params)

    out = {"fincoop": min(timeit.repeat(ours, repeat=repeat, number=number * 10)) / (number * 10) * 1e6}

    import pyrvo

    sim = pyrvo.RVOSimulator(0.01, 1.0, 10, 1.0, 0.5, 0.1, 1.0)
    for q in [p, *others]:
        sim.add_agent((float(q[0]), float(q[1])))
    for c, rho in obs:
        sim.add_obstacle(_disk_polygon(c, rho))
    sim.process_obstacles()
    for i in range(11):
        sim.set_agent_pref_velocity(i, (0.0, 0.0))

    def orca() -> None:
        sim.do_step()

    out["orca"] = min(timeit.repeat(orca, repeat=repeat, number=number)) / number / 11 * 1e6

    solvers.options["show_progress"] = False
    xi = np.array(p)
    G, h = [], []
    for q in others:
        e = xi - np.array(q)
        G.append(-2.0 * e)  # the neighbour's half of the constraint (Robotarium's decentralised form)
        h.append(0.5 * BC_GAIN * (float(e @ e) - 0.04))
    for c, rho in obs:
        e = xi - np.array(c)
        G.append(-2.0 * e)
        h.append(BC_GAIN * (float(e @ e) - (0.1 + rho) ** 2))
    for nv in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        G.append(np.array(nv))
        h.append(BC_GAIN * 2.0)
    P, q, Gm, hm = matrix(2.0 * np.eye(2)), matrix([-0.2, 0.1]), matrix(np.array(G)), matrix(np.array(h))

    def bcqp() -> None:
        solvers.qp(P, q, Gm, hm)

    out["bc-qp"] = (
        min(timeit.repeat(bcqp, repeat=repeat, number=max(1, number // 3))) / max(1, number // 3) * 1e6
    )
    return out


STRESS = ("stress-swap8", "stress-rotate6", "stress-ring12", "stress-gap3", "stress-dense30")


def bench_safety(
    scenarios: Sequence[str],
    duration: float | None = None,
    methods: Sequence[str] = METHODS,
    log: Callable[[str], None] = lambda s: None,
) -> dict[str, Any]:
    """Every scenario under every method, and the per-robot-step cost of each."""
    from fincoop_net.scenario import resolve, with_overrides

    rows = []
    for name in scenarios:
        scn = resolve(name)
        if duration is not None:
            scn = with_overrides(scn, duration=min(duration, scn.duration))
        for m in methods:
            log(f"safety: {name} / {m}")
            rows.append(run_one(scn, m))
    return {"runs": rows, "step_us": step_cost(), "goal_gain": GOAL_GAIN, "bc_gain": BC_GAIN}


def _f(v: Any, fmt: str = "{:.3g}") -> str:
    return "–" if v is None else fmt.format(v)


def tables(res: dict) -> list[tuple[str, list[str], list[list[str]], str]]:
    """The bench tables of ``bench_safety``'s result (report.tables' format)."""
    s = res.get("safety")
    if not s:
        return []
    head = [
        "scenario",
        "method",
        "robot-robot",
        "robot-obstacle/wall",
        "min sep (m)",
        "settles (s)",
        "settle ratio",
        "steady err (m)",
        "µs/robot-step (sim)",
    ]
    body = [
        [
            r["scenario"],
            r["method"],
            str(r["robot_robot"]),
            str(r["robot_obstacle"]),
            _f(r["min_separation"]),
            _f(r["settling_time_s"]),
            _f(r.get("settle_ratio")),
            _f(r["steady_error"]),
            _f(r["sim_us_per_robot_step"]),
        ]
        for r in s["runs"]
    ]
    st = s["step_us"]
    cost = [[m, _f(st[m])] for m in METHODS if m in st]
    note = (
        f"ORCA and BC-QP steer to the formation slots (gain {s['goal_gain']} 1/s plus the target's "
        f"velocity); contacts are robot-ticks in contact, judged as for ours. Settle ratio: settling time "
        "over the straight-line settle bound at max speed (>= 1; 1 is the physical limit, lower is better)."
    )
    return [
        ("Inter-robot safety: ours vs ORCA vs barrier-certificate QP", head, body, note),
        (
            "Decision cost per robot-step, 10 sensed robots and 10 obstacles",
            ["method", "µs"],
            cost,
            "ours: neurodynamics.step; ORCA: RVO2 do_step of 11 agents / 11; BC-QP: one robot's cvxopt QP.",
        ),
    ]


def bench_stress_set(
    seeds: Sequence[int],
    duration: float | None = None,
    methods: Sequence[str] = METHODS,
    log: Callable[[str], None] = lambda s: None,
) -> dict[str, Any]:
    """Every layout of the stress set (bench/stress_set.py) under every method, judged as
    ``bench_safety`` judges; a layout the loader refuses is counted, not run."""
    from fincoop_net.bench.stress_set import layout
    from fincoop_net.scenario import ScenarioError, from_dict, with_overrides

    rows, refused = [], []
    for seed in seeds:
        try:
            scn = from_dict(layout(seed), f"arena{seed}.toml")
        except ScenarioError as e:
            refused.append({"seed": seed, "error": str(e).splitlines()[0]})
            continue
        if duration is not None:
            scn = with_overrides(scn, duration=min(duration, scn.duration))
        for m in methods:
            log(f"stress set: arena{seed} / {m}")
            kin = "unicycle" if scn.kinematics == "unicycle" else "single-integrator"
            rows.append(run_one(scn, m) | {"seed": seed, "robots": scn.n, "kinematics": kin})
    return {"seeds": list(seeds), "duration": duration, "runs": rows, "refused": refused}


RATIO_QUANTILES = (("min", 0), ("p25", 25), ("median", 50), ("p75", 75), ("p90", 90), ("worst", 100))


def stress_distribution(runs: Sequence[dict], method: str) -> dict[str, Any]:
    """One method's runs on the stress set: never-settled count, contacts, the settle ratios'
    quantiles (of the runs that settle)."""
    mine = [r for r in runs if r["method"] == method]
    ratios = [r["settle_ratio"] for r in mine if r["settle_ratio"] is not None]
    q = np.percentile(ratios, [p for _, p in RATIO_QUANTILES]) if ratios else [None] * len(RATIO_QUANTILES)
    return {
        "method": method,
        "runs": len(mine),
        "never_settled": sum(r["settling_time_s"] is None for r in mine),
        "contacts": sum(r["robot_robot"] + r["robot_obstacle"] for r in mine),
        "runs_with_contacts": sum(bool(r["robot_robot"] + r["robot_obstacle"]) for r in mine),
        "settle_ratio": {
            name: (None if v is None else float(v)) for (name, _), v in zip(RATIO_QUANTILES, q, strict=True)
        },
    }


def stress_tables(res: dict) -> list[tuple[str, list[str], list[list[str]], str]]:
    """The tables of ``bench_stress_set``'s result (report.tables' format)."""
    s = res.get("stress_set")
    if not s:
        return []
    head = [
        "layout",
        "robots",
        "kinematics",
        "method",
        "robot-robot",
        "robot-obstacle/wall",
        "settles (s)",
        "settle ratio",
    ]
    body = [
        [
            f"arena{r['seed']}",
            str(r["robots"]),
            r["kinematics"],
            r["method"],
            str(r["robot_robot"]),
            str(r["robot_obstacle"]),
            _f(r["settling_time_s"]),
            _f(r["settle_ratio"]),
        ]
        for r in s["runs"]
    ]
    dist = [stress_distribution(s["runs"], m) for m in METHODS if any(r["method"] == m for r in s["runs"])]
    dhead = ["method", "runs", "never settled", "contacts (robot-ticks / runs)"] + [
        n for n, _ in RATIO_QUANTILES
    ]
    dbody = [
        [d["method"], str(d["runs"]), str(d["never_settled"]), f"{d['contacts']} / {d['runs_with_contacts']}"]
        + [_f(d["settle_ratio"][n], "{:.2f}") for n, _ in RATIO_QUANTILES]
        for d in dist
    ]
    seeds = s["seeds"]
    span = (
        f"seeds {seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else f"seeds {seeds}"
    )
    refused = "".join(f" Refused by the loader: arena{x['seed']} ({x['error']})." for x in s["refused"])
    note = (
        f"The stress set ({span}: 3.2 x 2 m arena, 4-20 GRITSbots, unicycles on even seeds; "
        "scripts/robotarium_stress.py), every method steering to the same slots and judged as above. "
        "On unicycles ORCA and BC-QP steer the control point through the near-identity map, as ours does."
        + refused
    )
    return [
        ("Arriving on the stress set: ours vs ORCA vs barrier-certificate QP", head, body, note),
        (
            "The stress set's distribution per method",
            dhead,
            dbody,
            "Settle ratio quantiles over the runs that settle (never-settled runs are counted apart).",
        ),
    ]
