"""The barrier-penalised local cost of paper eq. (4) and its derivatives (docs/model.md §3).

    f_i(x, t) = q ||x - d_i - U(t)||^2
    s_k(x)    = b_k - a_k^T x                      (> 0 inside the cell)
    L_i(x, t) = f_i(x, t) - (1 / c(t)) sum_k log s_k(x)
    grad L_i  = 2q (x - d_i - U) + (1/c) sum_k a_k / s_k
    hess L_i  = 2q I + (1/c) sum_k a_k a_k^T / s_k^2
    d/dt grad L_i = -2q U' - (c'/c^2) sum_k a_k / s_k
                    + (1/c) sum_k [ a'_k / s_k - a_k (b'_k - a'_k^T x) / s_k^2 ]

These are the readable reference forms, valid at any x inside the cell; the per-tick step
in neurodynamics.py evaluates the same expressions at x = p in fused form for speed.
"""

from __future__ import annotations

import math

import numpy as np

from fincoop_net.core.geometry import World
from fincoop_net.core.params import LawParams


def barrier_c(t: float, p: LawParams) -> tuple[float, float]:
    """c(t) = min(c0 exp(gamma t), c_max) and its derivative c'(t) (0 once capped)."""
    if p.c_growth == 0:
        return p.c0, 0.0
    # Past the cap time exp() would overflow after ~709 / gamma seconds: a robot runs for hours.
    if p.c_growth * t >= math.log(p.c_max / p.c0):
        return p.c_max, 0.0
    c = p.c0 * math.exp(p.c_growth * t)
    if c >= p.c_max:
        return p.c_max, 0.0
    return c, p.c_growth * c


def cost(x, A, b, d, U, c, q) -> float:
    """L_i(x, t) of eq. (4); +inf outside the cell."""
    s = b - A @ x
    if np.any(s <= 0):
        return math.inf
    e = x - d - U
    return float(q * e @ e - np.log(s).sum() / c)


def gradient(x, A, b, d, U, c, q) -> np.ndarray:
    s = b - A @ x
    return 2 * q * (x - d - U) + (A / s[:, None]).sum(axis=0) / c


def hessian(x, A, b, c, q) -> np.ndarray:
    s = b - A @ x
    As = A / s[:, None]
    return 2 * q * np.eye(2) + As.T @ As / c


def halfplane_rates(p: np.ndarray, pdot: np.ndarray, world: World) -> tuple[np.ndarray, np.ndarray]:
    """(a'_k, b'_k) of the cell rows when the robot moves with velocity pdot (static
    obstacles and walls): a'_k = -p', b'_k = -p^T p' + r a_k^T p' / ||a_k|| (docs/model.md §2)."""
    a = world.obs_c - p
    na = np.linalg.norm(a, axis=1)
    adot = np.vstack([np.tile(-pdot, (world.m, 1)), np.zeros_like(world.wall_n)])
    bdot_obs = -(p @ pdot) + world.radius * (a @ pdot) / na
    bdot = np.concatenate([bdot_obs, np.zeros(len(world.wall_h))])
    return adot, bdot


def gradient_rate(x, A, b, adot, bdot, U_dot, c, c_dot, q) -> np.ndarray:
    """Partial time derivative of grad L_i at fixed x (the prediction term of eq. (5))."""
    s = b - A @ x
    sdot = bdot - adot @ x
    return (
        -2 * q * np.asarray(U_dot)
        - (c_dot / c**2) * (A / s[:, None]).sum(axis=0)
        + ((adot / s[:, None]) - A * (sdot / s**2)[:, None]).sum(axis=0) / c
    )


def initial_gradient_sum(scn) -> np.ndarray:
    """sum_i grad L_i at t = 0 (eq. (4)): the Lyapunov function's argument in Theorem 1."""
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
