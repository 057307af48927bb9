"""The bench's results as tables, headline findings, terminal output, markdown, plot and JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.bench import safety
from fincoop_net.bench.laws import K_DT_MAX, OURS, RATIO_KEYS, STEADY_FRACTION


def json_ready(res: dict) -> dict:
    """The results without the plot series (they are in the PNG)."""
    out = dict(res)
    out["baselines"] = [{k: v for k, v in b.items() if not k.startswith("_")} for b in res["baselines"]]
    return _finite(out)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


# ---------------------------------------------------------------------------------------------
# Rendering


def _f(v: Any, fmt: str = "{:.3g}") -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    return fmt.format(v)


def _ratio(v: float | None) -> str:
    return "—" if v is None else f"{v:.2g}"


def _ours_eta(b: dict) -> str:
    """The finite-time term our row ran with (the other one is the second row's)."""
    second = b["laws"][1]["law"] if len(b["laws"]) > 1 else ""
    return "sign" if second.endswith("eta=tanh") else "tanh"


def _never_settled_note(b: dict) -> str:
    """Why the centralised reference does not settle, where it stopped against an obstacle."""
    for m in b["laws"]:
        if m["controller"] == "centralised" and m["settling_time_s"] is None:
            clear = m["min_clearance"]
            if clear is not None and clear < 1e-3:
                return (
                    f" The centralised reference never settles here: it stops against an obstacle "
                    f"(min clearance {clear:.1g} m) -- it solves over the intersection of the robots' "
                    f"current cells, which an obstacle between them and the target keeps away from it, "
                    f"and it has no dynamics to go round."
                )
    return ""


def _transposed(header: list[str], rows: list[list[str]]) -> list[list[str]]:
    """A wide table of few rows as one row per column, its name first."""
    return [[h, *(r[j] for r in rows)] for j, h in enumerate(header)]


def _runtime_transposed(
    title: str, header: list[str], rows: list[list[str]], note: str
) -> tuple[str, list[str], list[list[str]], str]:
    """The runtime table has 19 columns and a row per size: one row per measure instead."""
    head = ["measure", *(f"{r[0]} robots, {r[1]} Hz" for r in rows)]
    return title, head, _transposed(header[2:], [r[2:] for r in rows]), note


def tables(res: dict) -> list[tuple[str, list[str], list[list[str]], str]]:
    """(title, header, rows, note) of every table: one source for the terminal and markdown."""
    out = []
    laws = list(res["step"][0]["laws"]) if res["step"] else []
    out.append(
        (
            "Step compute per robot (µs, one call, 2 neighbours, best of repeats)",
            ["obstacles", *laws],
            [[str(r["obstacles"]), *(_f(r["laws"][k], "{:.1f}") for k in laws)] for r in res["step"]],
            "Plain-float step of core/neurodynamics.py and core/baselines.py; 4 walls + the obstacles.",
        )
    )
    out.append(
        (
            "Batch simulator throughput (fincoop law, fincoop_net.batch)",
            [
                "robots",
                "obstacles",
                "µs/tick",
                "robot-steps/s",
                "per-robot sim",
                "speed-up",
                "max |Δx| vs per-robot",
            ],
            [
                [
                    str(r["robots"]),
                    str(r["obstacles"]),
                    _f(r["tick_us"], "{:.0f}"),
                    _f(r["robot_steps_per_s"], "{:.3g}"),
                    _f(r["per_robot_sim_robot_steps_per_s"], "{:.3g}"),
                    _f(r["speedup"], "{:.1f}×"),
                    f"{_f(r['max_dev_vs_per_robot'], '{:.1e}')} ({r['check_ticks']} ticks)",
                ]
                for r in res["batch"]
            ],
            "grid_scenario(N): robots on a grid, ring graph, obstacles broadcast to every robot, "
            f"{res['batch'][0]['ticks'] if res['batch'] else 0} ticks, best of 3.",
        )
    )
    out.append(
        (
            "Batch vs per-robot simulator on the built-ins",
            ["scenario", "ticks", "max |Δx| (numpy rounding)", "exact mode bit-identical"],
            [
                [
                    c["scenario"],
                    str(c["ticks"]),
                    _f(c["max_dev"], "{:.1e}"),
                    "yes" if c["exact_bit_identical"] else "NO",
                ]
                for c in res["batch_check"]
            ],
            "Exact mode rounds tanh, pow and hypot through the per-robot code. The numpy mode differs by "
            "1 ulp in those; a swarm on a symmetric saddle (static-complete6) amplifies that last bit.",
        )
    )
    for b in res["baselines"]:
        rows, ratio_rows = [], []
        for m in b["laws"]:
            rows.append(
                [
                    m["law"],
                    _f(m["settling_time_s"], "{:.2f}"),
                    _f(m["steady_tracking"], "{:.2e}"),
                    _f(m["steady_consensus"], "{:.2e}"),
                    _f(m["mean_tracking"], "{:.3f}"),
                    str(m["collisions"]),
                    _f(m["min_clearance"], "{:.2g}"),
                    _f(m["peak_speed"], "{:.2g}"),
                ]
            )
            r = m.get("ours_over_this")
            if r:
                ratio_rows.append([m["law"], *(_ratio(r[k]) for k in RATIO_KEYS)])
        where = (
            f"{b['scenario']} ({b['robots']} robots, {b['obstacles']} obstacles, "
            f"{b['duration_s']:g} s at {b['rate']:g} Hz)"
        )
        out.append(
            (
                f"Baselines: {where}",
                [
                    "law",
                    "settling s",
                    "steady tracking m",
                    "steady consensus m",
                    "mean tracking m",
                    "collisions",
                    "min clearance m",
                    "peak speed m/s",
                ],
                rows,
                f"Tuned K = {b['tuned_K']:g} (grid: "
                + ", ".join(f"{k}: {v:.3f}" for k, v in b["k_scores"].items())
                + " mean tracking error). —: never settled."
                + _never_settled_note(b),
            )
        )
        out.append(
            (
                f"Ours over each law: {b['scenario']}",
                ["law", "settling", "steady tracking", "steady consensus", "mean tracking"],
                ratio_rows,
                f"Our law's value divided by that law's: below 1 ours is lower (better: sooner, smaller "
                f"error), above 1 that law's is. —: either never settled, or that law's error is at the "
                f"rounding floor. The first row is our law with the other finite-time term "
                f"(the scenario runs eta={_ours_eta(b)}).",
            )
        )
    rt = res.get("runtime") or {}
    if "rows" in rt:
        out.append(
            _runtime_transposed(
                f"Runtime: fincoop run {rt['scenario']} --mode realtime, {rt['duration_s']:g} s per run",
                [
                    "robots",
                    "Hz",
                    "latency p50 ms",
                    "p99 ms",
                    "missed ticks",
                    "late states",
                    "Zenoh RTT p50 ms",
                    "RTT p99 ms",
                    "p50 / RTT",
                    "world: all cmds p50 / p99 ms",
                    "p99 / RTT p99",
                    "late cmds held / stopped",
                    "swarm start-up s",
                    "RSS/robot MiB",
                    "PSS/robot MiB",
                    "monitor RSS start / end MiB",
                    "monitor KiB / 1000 ticks",
                    "stalls >15 / >50 ms",
                    "worst stall ms",
                ],
                [
                    [
                        str(r["robots"]),
                        _f(r["rate_hz"], "{:g}"),
                        _f(r.get("latency_p50_ms"), "{:.2f}"),
                        _f(r.get("latency_p99_ms"), "{:.2f}"),
                        "run failed (below)"
                        if "error" in r
                        else f"{r.get('missed_ticks')} / {r.get('robot_ticks')}",
                        "—"
                        if r.get("late_states") is None
                        else f"{r['late_states']} / {r.get('robot_ticks')}",
                        _f(r.get("rtt_p50_ms"), "{:.3f}"),
                        _f(r.get("rtt_p99_ms"), "{:.3f}"),
                        _f(r.get("p50_over_rtt"), "{:.1f}"),
                        f"{_f(r.get('world_p50_ms'), '{:.2f}')} / {_f(r.get('world_p99_ms'), '{:.2f}')}",
                        _f(r.get("world_p99_over_rtt"), "{:.1f}"),
                        f"{r.get('world_held')} / {r.get('world_stopped')}",
                        _f(r.get("startup_s"), "{:.2f}"),
                        _f(r.get("robot_rss_mib"), "{:.0f}"),
                        _f(r.get("robot_pss_mib"), "{:.0f}"),
                        f"{_f(r.get('monitor_rss_start_mib'), '{:.1f}')} / "
                        f"{_f(r.get('monitor_rss_end_mib'), '{:.1f}')}",
                        _f(r.get("monitor_rss_kib_per_1000_ticks"), "{:.0f}"),
                        f"{r['host']['stalls']} / {r['host']['stalls_over_50ms']}" if r.get("host") else "—",
                        _f((r.get("host") or {}).get("stall_max_ms"), "{:.0f}"),
                    ]
                    for r in rt["rows"]
                ],
                "Latency: clock tick to the robot's state at the monitor; world: the world's tick k to every "
                "robot's command of tick k back at the world (pose out, law, command in: the plant's hop); "
                "late cmds: commands the world held (or stopped the robot for) because they came after the "
                "next tick; missed: robot-ticks a robot did not act on (summary.json's missed_ticks); late "
                "states: robot-ticks whose state reached the monitor later than one period after the "
                "tick, or never (late_states + lost_states); RTT: the monitor's raw Zenoh ping via the "
                "same router, same run; "
                "start-up: launch to the first tick (every process up); RSS/PSS: median peak per robot "
                "process (PSS shares the libraries out among the processes that map them); monitor: "
                "its RSS a second into the ticks and at their end, and the growth between the two "
                "per 1000 ticks (a few-second row is mostly the monitor's warm-up: it folds the summary's "
                "figures in as records are written, so a long run's memory is flat); stalls: "
                "wake-ups of an idle probe thread beside the run (2 ms sleeps) that came more than 15 "
                "(50) ms late: the machine's own stalls, plus the run queue once the run fills both cores."
                + "".join(
                    f" Failed: {r['robots']} robots at {r['rate_hz']:g} Hz: {r['error']}."
                    for r in rt["rows"]
                    if "error" in r
                ),
            )
        )
    return out + safety.tables(res) + safety.stress_tables(res)


def findings(res: dict) -> list[str]:
    """Headline sentences computed from the numbers (so they stay true when rerun)."""
    out = []
    if res["batch"]:
        big = max(res["batch"], key=lambda r: r["robots"])
        met = "meets" if big["robot_steps_per_s"] >= 1e6 else "misses"
        out.append(
            f"Batch simulator: {big['robot_steps_per_s']:.3g} robot-steps/s at N = {big['robots']} "
            f"({big['obstacles']} obstacles), {big['speedup']:.0f}x the per-robot loop; {met} the 1e6 target."
        )
    same = [c["scenario"] for c in res["batch_check"] if c["exact_bit_identical"]]
    if res["batch_check"]:
        worst = max(res["batch_check"], key=lambda c: c["max_dev"])
        out.append(
            f"Batch vs per-robot: bit-identical in exact mode on {len(same)} of {len(res['batch_check'])} "
            f"built-ins; largest difference in numpy mode {worst['max_dev']:.1e} ({worst['scenario']})."
        )
    bl = res["baselines"]
    if bl:
        labels = [m["law"] for m in bl[0]["laws"][1:]]
        for j, label in enumerate(labels):
            faster = lower = n = 0
            for b in bl:
                ours, other = b["laws"][0], b["laws"][j + 1]
                n += 1
                so, st = ours["settling_time_s"], other["settling_time_s"]
                faster += so is not None and (st is None or so < st)
                lower += ours["steady_tracking"] < other["steady_tracking"]
            out.append(
                f"vs {label}: ours settles sooner on {faster} of {n} scenarios and has the lower steady "
                f"tracking error on {lower} of {n}."
            )
        out.append(
            "In the 'ours over each law' tables a ratio below 1 is ours lower (better), above 1 the "
            "other law's."
        )
        coll = sum(m["collisions"] for b in bl for m in b["laws"])
        out.append(f"Collisions, every law on every scenario: {coll}.")
    rows = [r for r in (res.get("runtime") or {}).get("rows", []) if "p50_over_rtt" in r]
    if rows:
        lo, hi = min(r["p50_over_rtt"] for r in rows), max(r["p50_over_rtt"] for r in rows)
        span = f"{lo:.1f}x" if f"{lo:.1f}" == f"{hi:.1f}" else f"{lo:.1f}-{hi:.1f}x"
        out.append(f"Runtime: tick-to-swarm latency p50 is {span} the raw Zenoh round trip.")
    rows = [r for r in (res.get("runtime") or {}).get("rows", []) if r.get("missed_ticks") is not None]
    for rate in sorted({r["rate_hz"] for r in rows}):
        clean = [r["robots"] for r in rows if r["rate_hz"] == rate and r["missed_ticks"] == 0]
        worst = max((r for r in rows if r["rate_hz"] == rate), key=lambda r: r["robots"])
        stalls = (worst.get("host") or {}).get("stalls")
        pct = 100 * worst["missed_ticks"] / max(1, worst["robot_ticks"])
        line = f"At {rate:g} Hz: " + (
            f"zero missed ticks with {', '.join(map(str, clean))} robot processes"
            if clean
            else "every size measured missed some ticks"
        )
        if worst["missed_ticks"]:
            line += f"; {worst['robots']} robots missed {pct:.1f} % of their robot-ticks" + (
                f" (an idle probe saw {stalls} stalls > 15 ms in that run)" if stalls is not None else ""
            )
        if worst.get("late_states") is not None:
            late = 100 * worst["late_states"] / max(1, worst["robot_ticks"])
            line += f"; {late:.1f} % of the {worst['robots']} robots' states came later than a period"
        out.append(line + ".")
    small = [r for r in rows if r["robots"] == min(x["robots"] for x in rows) and r.get("rtt_p99_ms")]
    for r in small:  # the runtime's latency target: p99 within 3x of the raw round trip
        ratio = r["latency_p99_ms"] / r["rtt_p99_ms"]
        out.append(
            f"{r['robots']} robots at {r['rate_hz']:g} Hz: latency p99 {r['latency_p99_ms']:.2f} ms, "
            f"{ratio:.1f}x the raw round trip's p99 ({r['rtt_p99_ms']:.2f} ms)."
        )
    return out


def print_tables(res: dict, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    if console is None:
        console = Console()
        if not console.is_terminal:  # a pipe or a file: do not squeeze the tables into 80 columns
            console = Console(width=160)
    m = res["machine"]
    console.print(f"[bold]machine[/bold]: {m['cpu']}, {m['cores']} cores, load {m['load_avg']}, "
                  f"Python {m['python']}, numpy {m['numpy']}, zenoh {m['zenoh']}")  # fmt: skip
    for title, header, rows, note in tables(res):
        # the title and note as paragraphs at the console's width: a table narrower than its
        # note would squeeze it into its own width
        console.print(f"\n[bold]{title}[/bold]")
        t = Table()
        for i, h in enumerate(header):
            t.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0, overflow="fold")
        for r in rows:
            t.add_row(*r)
        console.print(t)
        console.print(note, style="dim")
    rt = res.get("runtime") or {}
    if "skipped" in rt:
        console.print(f"[yellow]runtime section skipped: {rt['skipped']}[/yellow]")
    for f in findings(res):
        console.print(f"- {f}")
    console.print(f"bench wall time {res['wall_s']:.1f} s; command: {res['command']}")


def plot_tracking(res: dict, path: Path) -> Path:
    """Tracking error against time, every law on the same axes, one panel per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bl = res["baselines"]
    height = 3.0 * len(bl) + 0.7  # 0.7 inch below the panels for the legend
    fig, axes = plt.subplots(len(bl), 1, figsize=(9, height), squeeze=False)
    for ax, b in zip(axes[:, 0], bl, strict=True):
        for label, t, e in b["_series"]:
            # The reference dashed on top: the laws that reach it would otherwise hide under it.
            style = {"lw": 2.0} if label == OURS else {"lw": 1.0}
            if label.startswith("centralised"):
                style = {"lw": 1.2, "ls": "--", "color": "black", "zorder": 3}
            ax.semilogy(t, np.maximum(e, 1e-7), label=label, **style)
        ax.axhline(0.01, color="grey", lw=0.6, ls=":")
        ax.set_title(b["scenario"], fontsize=10)
        ax.set_ylabel("tracking error (m)")
        ax.set_ylim(1e-6, 10)
        ax.grid(True, which="major", alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.7 / height, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in r] for r in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in esc]
    return "\n".join(lines)


MD_INTRO = """\
# Benchmarks and baselines

Generated by `{command}` (do not edit by hand: rerun the command). {kind}
Machine: {cpu}, {cores} cores (load average {load} at the start; other jobs may have been
running), Python {python}, numpy {numpy}, eclipse-zenoh {zenoh}, {platform}. Took {wall:.0f} s.

## The laws compared

All laws take the input of `core/neurodynamics.step`, one `LawInput` (own state,
neighbours' states, target and its velocity, t, dt, the sensed robots), and end with the
same fraction-to-boundary rule (`tau`), so every law is collision-free by construction and
they differ only in the velocity they ask for.
Select one with `controller = "..."` under `[algorithm]`.

| law | `controller` | x_dot |
|---|---|---|
| ours, paper eq. (5) | `fincoop` | -H^-1 [xi1 sum_j sgn(z_i - z_j) + eta_i + dt grad L_i] |
| gradient descent + linear consensus | `dgd` | -alpha grad L_i - beta sum_j (z_i - z_j) |
| Rahili-Ren | `rahili-ren` | -H^-1 [xi1 sum_j sgn(z_i - z_j) + xi2 grad L_i + dt grad L_i] |
| move to projected goal | `projected-goal` | -K (x - Pi_LF(x)(U + d_i)) |
| centralised reference | `centralised` | z* = argmin sum_i L_i(z + d_i) over the common cell |

(sgn: the consensus term as eq. (5) realises it, `consensus` = sat or sign; dt grad L_i: the
partial time derivative of grad L_i, the prediction term.)

- **dgd**: alpha gives the gradient flow the rate of our Newton-scaled correction near the
  optimum away from walls (-H^-1 xi2 g ≈ -xi2 (x - U)); beta is the paper's consensus gain used
  as a linear gain (1/s). No prediction term, so it lags a moving target by |U'| / (2 q alpha).
- **rahili-ren** (Rahili and Ren, IEEE TAC 2017): eq. (5) with the finite-time term eta
  replaced by the linear correction xi2 grad L_i. They place the sign term outside H^-1 and use
  gain 1; we keep the consensus term exactly as eq. (5) realises it (`consensus`, `phi`) and
  run it twice: with our gain xi2 (the row that isolates the effect of eta alone) and with gain 1
  (their choice; set `xi2 = 1` for it, which under `rahili-ren` is only that gain).
- **projected-goal**: Pi is the exact Euclidean projection onto the robot's own cell
  (`core/baselines.py::project`, tested against brute force). No communication at all. The
  tuned K is the grid value with the lowest mean tracking error, with K dt <= {kdt} (beyond
  that a tick is a jump, not a control law).
- **centralised**: a reference solver over the whole swarm, not a per-robot law: at tick k,
  damped Newton on sum_i L_i(z + d_i, t_k+1) (target U(t_k+1), c(t_k+1)) over the intersection of
  every robot's current cell, then each robot moves to z* + d_i under the same fraction-to-boundary
  rule; when the cells have no common point, each robot moves to its own cell optimum. It has no
  dynamics and no speed limit: it shows what solving the barrier problem exactly each tick gives.

## The batch simulator and the safety baselines

`fincoop_net.batch.BatchSwarm` computes eq. (5) for all N robots at once with numpy: the same
law as N `Agent`s driven by `sim.Swarm`, on arrays (cell rows with obstacles and walls
broadcast over robots, the graph as sparse index arrays), its sums in the per-robot step's
order. It differs from the per-robot simulator only where numpy and libm round tanh, pow and
hypot differently (1 ulp); `exact=True` rounds those through the per-robot code, and the
trajectories are bit-identical. Point bodies moving as single integrators only (it has no
sensing): disk bodies and unicycles are refused, and `point_variant` gives the scenario it
can run. `grid_scenario(N)` builds the large valid scenarios of the throughput table.

The safety table runs two well-known ways of keeping disk robots apart on the same scenarios,
judged with the same summary as ours (contacts, settling time, steady tracking error); both
steer each robot to its formation slot U(t) + d_i (a proportional gain plus the target's
velocity, limited to v_max) and integrate single-integrator bodies as the built-in plant does
(x += dt u):

- **orca**: optimal reciprocal collision avoidance (the RVO2 library through `pyrvo`);
  obstacles are polygons circumscribing the disks, the workspace walls four slabs outside
  the box.
- **bc-qp**: Robotarium-style barrier certificates, a QP safety filter on those commands:
  min sum_i ||u_i - u_i^nom||^2 subject to -2 (x_i - x_j)^T (u_i - u_j) <= gamma h_ij,
  h_ij = ||x_i - x_j||^2 - (2 r)^2 for robots within sensing range, the same with (r + rho)
  for obstacles and a linear barrier per wall, solved by cvxopt for the whole swarm, then
  limited to v_max.

On a unicycle scenario (the stress set's even seeds, `--stress-set`) both steer the control
point l ahead of the axle, as ours and the Robotarium do: the same goal velocity for that
point, kept apart with disks of radius r + l around it (the body lies inside), mapped to
(v, omega) by the near-identity map (docs/model.md §9, eq. 9.2), scaled into the speed and
turn limits and integrated along the exact arc (the built-in plant's step). The slots are the
scenario's own, a trailing formation's d_i(t) = U(t + tau_i) - U(t) included.

The decision cost per robot-step is one robot's decision with 10 sensed robots and 10
obstacles: ours one `neurodynamics.step`, ORCA one `do_step` of 11 agents divided by 11,
BC-QP the robot's own QP with its 10 + 10 + 4 constraints.

## Metrics

Settling time: first time after which tracking error < 0.01 and consensus error < 0.05 for
the rest of the run (docs/model.md §6). Steady tracking / consensus: mean over the last
{steady}% of the run. Mean tracking: mean over the whole run (the integral of the error over
the duration). Collisions: robot-ticks with obstacle clearance < 0. Peak speed: the largest
speed any robot applied. The "Ours over each law" tables give our law's value divided by
that law's: below 1 ours is lower, i.e. better (sooner, smaller error), above 1 that law's
is; "—" when either is missing (never settled) or the other law sits at the rounding floor.
Their first row is our law with the other finite-time term (`eta`) than the scenario's.
"""


MD_NOTES = """\
Why the laws rank as they do (facts about the laws, not measurements):

- Near the optimum eta_i = xi2 tanh(g) |g|^kappa / ||g||^(1-kappa) has size about
  xi2 ||g||^(2 kappa): with kappa = 0.8 that is weaker than the linear correction xi2 ||g|| of
  rahili-ren whenever ||g|| < 1, by ||g||^0.6 (a factor 40 at 1 mm of tracking error, g = 2e-3).
  So eq. (5) converges polynomially, not in finite time, at the end (docs/model.md), while the
  linear correction converges exponentially down to the barrier bias.
- The barrier schedule c(t) = min(c0 e^t, c_max) limits everybody equally: the bias 1/c is above the
  settling threshold for the first few seconds, which is why the centralised reference does not
  settle at once; it reaches c_max at t = ln(c_max / c0) = 6.9 s (the kink in the plot).
- projected-goal with a large K follows the target closely (lag |U'|/K) but with huge speeds.
  A robot whose target lies exactly behind a disk sits on a saddle of the cell geometry
  (static-complete6 has one); every law leaves it through the shared head-on tie-break of the
  fraction-to-boundary step (docs/model.md, "Symmetric deadlock"), which also lets
  projected-goal and the centralised reference settle there instead of parking.
- dgd has no prediction term: it lags a moving target by |U'| / (2 q alpha).

"""


def render_markdown(res: dict, png_name: str | None) -> str:
    m = res["machine"]
    kind = (
        "Quick version (`--quick`): shorter runs and a coarser K grid." if res["quick"] else "Full version."
    )
    parts = [
        MD_INTRO.format(
            command=res["command"],
            kind=kind,
            cpu=m["cpu"],
            cores=m["cores"],
            load=m["load_avg"],
            python=m["python"],
            numpy=m["numpy"],
            zenoh=m["zenoh"],
            platform=m["platform"],
            wall=res["wall_s"],
            kdt=K_DT_MAX,
            steady=int(STEADY_FRACTION * 100),
        )
    ]
    parts.append("## Findings (computed from the tables below)\n")
    parts.append("\n".join(f"- {f}" for f in findings(res)) + "\n\n" + MD_NOTES)
    parts.append("## Results\n")
    for title, header, rows, note in tables(res):
        parts.append(f"### {title}\n\n{_md_table(header, rows)}\n\n{note}\n")
    rt = res.get("runtime") or {}
    if "skipped" in rt:
        parts.append(f"### Runtime\n\nNot measured in this run: {rt['skipped']}\n")
    if png_name:
        parts.append(
            f"### Tracking error against time\n\nEvery law on the same axes, one panel per scenario "
            f"(log scale; dotted: the 0.01 settling threshold).\n\n![tracking error]({png_name})\n"
        )
    return "\n".join(parts)


def write_outputs(res: dict, json_path: str | Path | None, md_path: str | Path | None) -> list[Path]:
    """JSON (without series) and/or markdown with its PNG beside it (<stem>-tracking.png)."""
    written = []
    if json_path:
        p = Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(json_ready(res), indent=2) + "\n")
        written.append(p)
    if md_path:
        p = Path(md_path)
        png = p.with_name(f"{p.stem}-tracking.png")
        plot_tracking(res, png)
        p.write_text(render_markdown(res, png.name))
        written += [p, png]
    return written
