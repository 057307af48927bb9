"""Our controllers drive the Robotarium simulator (``rps``): its unicycles, its limits, its checks.

The Robotarium's own simulator integrates the bodies (unicycles, Euler at 0.033 s) and, at
every ``step()``, counts the iterations with a robot outside the 3.2 x 2 m arena, with two
robots closer than one robot diameter (0.11 m), and with a wheel speed above its limit;
``call_at_scripts_end()`` prints them. The run must show none of the three.

The law (``Agent``, one per robot, as fincoop_net/sim.py drives it) steers each robot's control
point p = c + l (cos th, sin th) and knows nothing of rps: each tick it is resumed from the
control point of the pose rps reports, acts once, and its velocity u is turned into (v, omega)
by the near-identity map and one common scale to the limits (fincoop_net.core.bodies). The
law runs on the control points with radius r + l + arc_margin, so each body disk of radius r
stays where the law's disk was safe. It has no rows against other robots here; the swarm
starts as a translated copy of the formation (all z_i equal), so the robots move nearly as a
rigid body and never cross, and the test checks their separation from rps's poses.
"""

from __future__ import annotations

import contextlib
import io
import math
import re

import numpy as np

from fincoop_net.core.agent import Agent, Neighbour, tick_of
from fincoop_net.core.bodies import arc_margin, control_point, control_point_velocity, limit, si_to_unicycle
from fincoop_net.scenario import from_dict

R_BODY = 0.08  # m, our body radius (rps's robot is 0.055)
L = 0.05  # m, control point ahead of the axle
MAX_SPEED = 0.15  # m/s, below rps's 0.2
MAX_TURN = 0.9  # rad/s: 0.15 + 0.9 * 0.105 / 2 = 0.197 m/s at a wheel, below rps's 0.2
FORMATION = [(-0.1, -0.6), (0.05, -0.3), (0.1, 0.0), (0.05, 0.3), (-0.1, 0.6)]
START = (-1.15, 0.0)  # the formation's centre at t = 0 (control points S + d_i)
OBSTACLES = [
    ((-0.35, 0.76), 0.1),
    ((-0.35, -0.76), 0.1),
]  # narrow the corridor: the outer robots must give way
DURATION = 45.0


def _scenario(dt: float):
    r_law = R_BODY + L + arc_margin(MAX_SPEED, MAX_TURN, L, dt)
    return from_dict(
        {
            "name": "robotarium5",
            "duration": DURATION,
            "rate": 1.0 / dt,
            "robots": {
                "radius": r_law,
                "initial": [[START[0] + dx, START[1] + dy] for dx, dy in FORMATION],
                "formation": [list(d) for d in FORMATION],
                "graph": "ring",
                "max_speed": MAX_SPEED,
            },
            "target": {
                "kind": "circle",
                "center": [0.45, 0.0],
                "radius": 0.2,
                "omega": 0.05,
                "phase": math.pi,
            },
            "workspace": {"min": [-1.6, -1.0], "max": [1.6, 1.0]},
            "obstacles": [{"center": list(c), "radius": r} for c, r in OBSTACLES],
        }
    )


def _wheel_ok(rb, v, w) -> bool:
    """rps's actuator check (RobotariumABC._validate) for one command."""
    wheels = np.array([2 * v - rb.base_length * w, 2 * v + rb.base_length * w]) / (2 * rb.wheel_radius)
    return bool(np.all(np.abs(wheels) <= rb.max_wheel_velocity))


def test_robotarium_reports_no_violation_and_the_swarm_tracks(capsys):
    import matplotlib.pyplot as plt
    from rps.robotarium import Robotarium
    from rps.robotarium_abc import RobotariumABC

    figures_before = plt.get_fignums()
    # rps counts violations in a dict that is _validate's default argument, shared by every
    # Robotarium object in the process: start it empty so the counts are this run's.
    RobotariumABC._validate.__defaults__[0].clear()

    n = len(FORMATION)
    bodies = np.zeros((3, n))
    for i, (dx, dy) in enumerate(FORMATION):
        bodies[:, i] = START[0] + dx - L, START[1] + dy, 0.0  # facing +x, the target's side
    rb = Robotarium(number_of_robots=n, show_figure=False, sim_in_real_time=False, initial_conditions=bodies)
    dt = rb.time_step
    assert (rb.max_linear_velocity, rb.boundaries) == (0.2, [-1.6, -1, 3.2, 2])
    assert _wheel_ok(rb, MAX_SPEED, MAX_TURN) and _wheel_ok(rb, MAX_SPEED, -MAX_TURN)

    scn = _scenario(dt)
    assert abs(1.0 / scn.rate - dt) < 1e-15
    agents = [Agent.from_scenario(scn, i) for i in range(n)]
    u_prev = [(0.0, 0.0)] * n
    d = np.array(FORMATION)
    obs_c = np.array([c for c, _ in OBSTACLES])
    obs_r = np.array([r for _, r in OBSTACLES])
    min_sep = min_obs = min_wall = math.inf
    peak_v = peak_w = 0.0
    err = []
    for k in range(scn.ticks):
        poses = rb.get_poses()  # 3 x N, the truth: rps's own integration
        c = poses[:2].T.copy()
        gaps = np.linalg.norm(c[:, None] - c[None], axis=2) + np.eye(n) * 1e9
        min_sep = min(min_sep, gaps.min())
        min_obs = min(min_obs, (np.linalg.norm(c[:, None] - obs_c[None], axis=2) - obs_r - R_BODY).min())
        min_wall = min(min_wall, (np.minimum(c - [-1.6, -1.0], [1.6, 1.0] - c) - R_BODY).min())
        tick = tick_of(scn, k)
        pts = []
        for i, a in enumerate(agents):
            p = control_point((c[i, 0], c[i, 1]), float(poses[2, i]), L)
            a.resume(p, k, v=u_prev[i])
            pts.append(p)
        err.append(float(np.linalg.norm(np.array(pts) - d - np.array(tick.U), axis=1).max()))
        snapshot = {a.id: Neighbour(a.id, k, tick.t, a.z_tuple) for a in agents}
        cmd = np.zeros((2, n))
        for i, a in enumerate(agents):
            a.act(tick, snapshot)
            th = float(poses[2, i])
            v, w = limit(*si_to_unicycle(tuple(a.v), th, L), MAX_SPEED, MAX_TURN)
            cmd[:, i] = v, w
            u_prev[i] = control_point_velocity(v, w, th, L)
            peak_v, peak_w = max(peak_v, abs(v)), max(peak_w, abs(w))
        sent = cmd.copy()
        rb.set_velocities(np.arange(n), cmd)
        assert np.array_equal(rb.velocities, sent)  # rps clipped nothing
        rb.step()

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rb.call_at_scripts_end()
    text = out.getvalue()
    counts = {key: int(rb._errors.get(key, 0)) for key in ("collision", "boundary", "actuator")}
    with capsys.disabled():
        print(
            f"\nrps: {scn.ticks} steps of {dt} s, violations {counts}; min centre distance {min_sep:.3f} m "
            f"(rps counts <= {rb.robot_diameter}), min body clearance to obstacles {min_obs:.3f} m, "
            f"to walls {min_wall:.3f} m; peak |v| {peak_v:.3f} m/s, |omega| {peak_w:.3f} rad/s; "
            f"tracking error max over robots: at 10 s {err[round(10 / dt)]:.3f} m, final {err[-1]:.4f} m"
        )
        print(text.strip())
    assert counts == {"collision": 0, "boundary": 0, "actuator": 0}
    assert "No errors in your simulation!" in text
    assert not re.search(r"Simulation had \d+", text)
    # our own, stricter, checks from rps's poses: body disks clear of each other, the obstacles
    # and the walls, and the control points on U(t) + d_i at the end
    assert min_sep > 2 * R_BODY and min_obs > 0 and min_wall > 0
    assert peak_v <= MAX_SPEED + 1e-12 and peak_w <= MAX_TURN + 1e-12
    assert err[-1] < 0.02
    assert max(err[-round(5 / dt) :]) < 0.03  # tracking, not passing through
    assert plt.get_fignums() == figures_before  # show_figure=False: no window, no figure
