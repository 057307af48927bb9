"""Parameters of the tracking law (paper eq. (5)) and of its discrete-time realisation.

Defaults are the paper's gains (xi1 = 2, xi2 = 3, kappa = 0.8) and q = 1 (docs/model.md §3).
The barrier schedule c(t) = min(c0 exp(growth t), c_max) is our choice (the paper gives
none); see docs/model.md for why these numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

CONSENSUS = ("sign", "sat")
LAWS = ("robust", "paper")
ETAS = ("tanh", "sign")
# "fincoop" is eq. (5); the others are the comparison laws of core/baselines.py
# ("centralised" is a whole-swarm reference solver, run by fincoop_net.batch, not per robot).
ROBOT_ROWS = ("barrier", "step")
# What a robot pressed against another one's buffer does (docs/model.md §8, "Deadlock"):
# "right-hand" slides along the row, to the right; "none" keeps the plain step rule. Off
# by default: on static-complete6 (a crowd waiting its turn behind obstacles) the slide
# keeps robots circling and the run no longer settles.
STALL_REMEDIES = ("none", "right-hand", "slide")
CONTROLLERS = ("fincoop", "dgd", "rahili-ren", "projected-goal", "centralised")


@dataclass(frozen=True)
class LawParams:
    xi1: float = 2.0  # consensus (sliding-mode) gain
    xi2: float = 3.0  # finite-time gradient gain
    kappa: float = 0.8  # finite-time exponent, in (0, 1)
    q: float = 1.0  # tracking weight in f_i = q ||x - d_i - U||^2
    c0: float = 10.0  # barrier parameter c(0)
    c_growth: float = 1.0  # gamma in c(t) = c0 exp(gamma t), 1/s
    c_max: float = 1.0e4  # cap of c(t): sets the steady barrier bias
    tau: float = 0.95  # fraction-to-boundary factor, in [0.9, 0.995]
    # "sat": boundary layer sat(e / phi); with phi = 0 its width is the implicit (backward
    # Euler) discretisation of the sign term, which does not chatter (docs/model.md).
    # "sign": the paper's term taken literally by explicit Euler; chatters ~ xi1 deg dt.
    consensus: str = "sat"
    phi: float = 0.0  # boundary-layer width for "sat"; 0 means "follow the measured delay"
    law: str = "robust"  # "paper": sign(z_i(t) - z_j(t - delay)); "robust": time-aligned
    max_speed: float | None = None  # saturates ||x_dot||; None: no limit
    # Finite-time term: "tanh" is eq. (5) as printed; "sign" puts sign(g) where tanh(g) is,
    # the form for which Theorem 1's V' <= -xi2 (2V)^kappa really holds (docs/model.md).
    eta: str = "sign"
    controller: str = "fincoop"  # the law a robot runs: one of CONTROLLERS (docs/benchmarks.md)
    # Sensed robots' buffered Voronoi rows (docs/model.md §8): always in the step rule (safety);
    # "barrier": also in L_i's barrier, so robots slide past each other; "step": the step only.
    robot_rows: str = "step"
    # rad: the rows' barrier normals turn this much ccw (pass on the right); the stall
    # remedy's slide adds sin(right_hand) of the speed along the row, to its right.
    right_hand: float = 0.6
    stall_remedy: str = "slide"  # one of STALL_REMEDIES (neurodynamics.finish, docs/model.md §8)
    K: float = 0.05  # gain of the projected-goal baseline x_dot = -K (x - Pi(U + d_i)), 1/s (paper's)

    def __post_init__(self) -> None:
        problems = validate_params(self)
        if problems:
            raise ValueError("; ".join(problems))


def validate_params(p: LawParams) -> list[str]:
    """Return one message per bad field (key name first), empty when all are fine."""
    out = []
    for name in ("xi1", "xi2", "q", "c0", "c_max"):
        if not getattr(p, name) > 0:
            out.append(f"{name}: must be > 0, got {getattr(p, name)!r}")
    if not 0 < p.kappa < 1:
        out.append(f"kappa: must be in (0, 1), got {p.kappa!r}")
    if not p.c_growth >= 0:
        out.append(f"c_growth: must be >= 0, got {p.c_growth!r}")
    if not p.c0 <= p.c_max:
        out.append(f"c0: must be <= c_max ({p.c_max!r}), got {p.c0!r}")
    if not 0.5 <= p.tau < 1:
        out.append(f"tau: must be in [0.5, 1), got {p.tau!r}")
    if p.consensus not in CONSENSUS:
        out.append(f"consensus: must be one of {', '.join(CONSENSUS)}, got {p.consensus!r}")
    if not p.phi >= 0:
        out.append(f"phi: must be >= 0, got {p.phi!r}")
    if p.law not in LAWS:
        out.append(f"law: must be one of {', '.join(LAWS)}, got {p.law!r}")
    if p.max_speed is not None and not p.max_speed > 0:
        out.append(f"max_speed: must be > 0, got {p.max_speed!r}")
    if p.eta not in ETAS:
        out.append(f"eta: must be one of {', '.join(ETAS)}, got {p.eta!r}")
    if p.controller not in CONTROLLERS:
        out.append(f"controller: must be one of {', '.join(CONTROLLERS)}, got {p.controller!r}")
    if p.robot_rows not in ROBOT_ROWS:
        out.append(f"robot_rows: must be one of {', '.join(ROBOT_ROWS)}, got {p.robot_rows!r}")
    if p.stall_remedy not in STALL_REMEDIES:
        out.append(f"stall_remedy: must be one of {', '.join(STALL_REMEDIES)}, got {p.stall_remedy!r}")
    if not (abs(p.right_hand) < 1.5):
        out.append(f"right_hand: must be an angle in (-1.5, 1.5) rad, got {p.right_hand!r}")
    if not p.K > 0:
        out.append(f"K: must be > 0, got {p.K!r}")
    return out


PARAM_NAMES = tuple(f.name for f in fields(LawParams))
