"""The paths figure (the paper's Fig. 2: workspace, obstacles, paths, bodies, slots) and
the coordinates figure (the paper's Fig. 3: x(t), y(t) with the target's U(t)); docs/replay.md."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from fincoop_net.replay.style import (
    _DPI,
    _SLOT_RIM,
    LEGEND_MAX_ROBOTS,
    _alpha,
    _colors,
    _figure,
    _finite_rows,
    _footer,
    _footer_text,
    _line_width,
    _robot_colorbar,
    _subtitle,
)
from fincoop_net.rundata import (
    RunData,
)


def _extent(run: RunData) -> tuple[float, float, float, float]:
    """Axis box: the workspace (when known) joined with everything drawn, plus a margin."""
    pts = [run.positions.reshape(-1, 2), run.centres.reshape(-1, 2), run.targets]
    slots = _formation_slots(run)
    if slots is not None:
        pts.append(slots)
    if run.scenario is not None:
        ws = run.scenario.workspace
        pts.append(np.array([ws.min, ws.max], dtype=float))
    allp = _finite_rows(np.concatenate(pts))
    if len(allp) == 0:
        return -1.0, 1.0, -1.0, 1.0
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = max(0.04 * float(np.max(hi - lo)), 0.1)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def _span(run: RunData) -> float:
    x0, x1, y0, y1 = _extent(run)
    return max(x1 - x0, y1 - y0)


def _formation_slots(run: RunData) -> np.ndarray | None:
    """Where an automatic formation puts each robot's control point at the end of the run:
    U(t_end) + d_i (N, 2); None when the formation is given by the scenario or unknown."""
    if not run.formation_auto or run.k_count == 0:
        return None
    end = _last_finite(run.targets)
    if end is None:
        return None
    scn = run.scenario
    if scn is not None and scn.formation_kind == "trail":  # d_i(t_end)
        from fincoop_net.core.arrival import offsets_at

        return end[None, :] + offsets_at(scn, run.times[-1:])[0]
    return end[None, :] + run.offsets


def _draw_world(ax: Any, run: RunData) -> list[Any]:
    """Workspace box and obstacle disks, to scale; returns legend handles."""
    handles: list[Any] = []
    if run.scenario is None:
        return handles
    ws = run.scenario.workspace
    box = Rectangle(
        ws.min, ws.max[0] - ws.min[0], ws.max[1] - ws.min[1], fill=False, edgecolor="black", lw=1.2, zorder=1
    )
    box.set_gid("workspace")
    ax.add_patch(box)
    handles.append(Line2D([], [], color="black", lw=1.2, label="workspace"))
    for j, o in enumerate(run.scenario.obstacles):
        disk = Circle(o.center, o.radius, facecolor="0.72", edgecolor="0.3", lw=0.8, zorder=1)
        disk.set_gid(f"obstacle-{j}")
        ax.add_patch(disk)
    if run.scenario.obstacles:
        handles.append(
            Line2D([], [], ls="", marker="o", ms=10, mfc="0.72", mec="0.3", label="obstacle (to scale)")
        )
    return handles


def _equal_extent(ax: Any, run: RunData) -> None:
    """Equal x/y scale over _extent. adjustable="datalim" lets the axes fill its layout slot
    (an equal-aspect *box* defeats constrained layout and clips the labels)."""
    x0, x1, y0, y1 = _extent(run)
    ax.update_datalim([(x0, y0), (x1, y1)])
    ax.margins(0)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()


def _last_finite(p: np.ndarray) -> np.ndarray | None:
    ok = np.flatnonzero(np.isfinite(p).all(axis=1))
    return p[ok[-1]] if len(ok) else None


def _first_finite(p: np.ndarray) -> np.ndarray | None:
    ok = np.flatnonzero(np.isfinite(p).all(axis=1))
    return p[ok[0]] if len(ok) else None


def _paths_layout(run: RunData) -> tuple[Figure, Any, Any, tuple[float, float]]:
    """Axes sized in inches to the extent's aspect, colorbar and legend to its right.

    Placed by hand: an equal-aspect axes under constrained layout either clips its labels
    (adjustable="box") or ratchets its limits outward on every layout pass ("datalim")."""
    x0, x1, y0, y1 = _extent(run)
    side = 5.8  # inches of the longer data side
    w, h = x1 - x0, y1 - y0
    aw, ah = (side, max(side * h / w, 1.6)) if w >= h else (max(side * w / h, 1.6), side)
    left, gap, bottom, top = 0.8, 0.3, 0.65, 0.7
    if _footer_text(run):
        bottom += 0.25
    with_bar = run.n > LEGEND_MAX_ROBOTS
    bar_w = 1.05 if with_bar else 0.0  # bar + its tick labels + label
    legend_w = 2.5
    rows = 7 + (run.n if not with_bar else 0)
    width = left + aw + gap + bar_w + legend_w
    height = max(bottom + ah + top, 0.5 + 0.2 * rows)
    base = bottom + (height - bottom - top - ah) / 2  # centre the axes when the legend sets the height
    fig = Figure(figsize=(width, height), dpi=_DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((left / width, base / height, aw / width, ah / height))
    cax = None
    if with_bar:
        cax = fig.add_axes(
            ((left + aw + gap) / width, (base + 0.1 * ah) / height, 0.18 / width, 0.8 * ah / height)
        )
    legend_at = ((left + aw + gap + bar_w) / width, (base + ah) / height)
    return fig, ax, cax, legend_at


def plot_paths(run: RunData) -> Figure:
    """Paper Fig. 2: robot paths (gid ``robot-<i>``, NaN ticks dropped), target path (gid
    ``target``), start markers, robot bodies at their last known positions.

    Bodies (docs/plant.md): each robot is drawn where its body is, the body centre
    (``RunData.centres``; for a unicycle l = control_offset behind the control point the law
    steers), as a disk of radius r (gid ``body-<i>``) with a tick from the centre to the rim
    along its heading (gid ``heading-<i>``) when the log has headings; a unicycle's control
    point is a small dot (gid ``control-<i>``). Paths are of the centres too. With an automatic
    formation (docs/model.md §8) its slots U(t_end) + d_i are light crosses (gid ``slot-<i>``)."""
    n = run.n
    colors, lw = _colors(n), _line_width(n)
    fig, ax, cax, legend_at = _paths_layout(run)
    handles = _draw_world(ax, run)
    r = run.radius
    centres = run.centres
    heads = run.headings if run.oriented else None
    unicycle = run.control_offset > 0 and heads is not None
    tick_len = r if r else 0.015 * _span(run)
    for i in range(n):
        ok = np.flatnonzero(np.isfinite(centres[:, i]).all(axis=1))
        if len(ok) == 0:
            continue
        p = centres[ok, i]
        (line,) = ax.plot(p[:, 0], p[:, 1], color=colors[i], lw=lw, alpha=_alpha(n), zorder=3)
        line.set_gid(f"robot-{i}")
        ax.plot(
            *p[0], ls="", marker="o", ms=5 if n <= 20 else 3, mfc="white", mec=colors[i], mew=1.0, zorder=4
        )
        if r is not None:
            disk = Circle(
                tuple(p[-1]), r, facecolor=colors[i], edgecolor="black", lw=0.5, alpha=0.75, zorder=5
            )
            disk.set_gid(f"body-{i}")
            ax.add_patch(disk)
        else:
            (dot,) = ax.plot(*p[-1], ls="", marker="o", ms=6, color=colors[i], mec="black", zorder=5)
            dot.set_gid(f"body-{i}")
        h = float(heads[ok[-1], i]) if heads is not None else math.nan
        if math.isfinite(h):
            x, y = p[-1]
            (tick,) = ax.plot(
                [x, x + tick_len * math.cos(h)],
                [y, y + tick_len * math.sin(h)],
                color="black",
                lw=1.1,
                zorder=6,
            )
            tick.set_gid(f"heading-{i}")
        if unicycle:
            (cp,) = ax.plot(*run.positions[ok[-1], i], ls="", marker="o", ms=2.5, color="black", zorder=6)
            cp.set_gid(f"control-{i}")
    tgt = _finite_rows(run.targets)
    if len(tgt):
        (tl,) = ax.plot(tgt[:, 0], tgt[:, 1], color="black", ls="--", lw=1.3, zorder=6)
        tl.set_gid("target")
        ax.plot(*tgt[0], ls="", marker="*", ms=13, mfc="white", mec="black", zorder=7)
        ax.plot(*tgt[-1], ls="", marker="*", ms=13, color="black", zorder=7)
    slots = _formation_slots(run)
    if slots is not None:
        for i, d in enumerate(slots):
            # on top of the end disks (a settled robot sits on its slot), a white rim to show on them
            (sl,) = ax.plot(
                *d, ls="", marker="x", ms=7, mew=1.6, color=colors[i], zorder=8, path_effects=_SLOT_RIM
            )
            sl.set_gid(f"slot-{i}")
    if n <= LEGEND_MAX_ROBOTS:
        handles += [Line2D([], [], color=colors[i], lw=lw, label=f"robot {i}") for i in range(n)]
    body = "disk of radius r" if r is not None else "body"
    if heads is not None:
        body = "disk r, tick = heading" if r is not None else "tick = heading"
    handles += [
        Line2D([], [], color="black", ls="--", lw=1.3, label="target U(t)"),
        Line2D([], [], ls="", marker="o", ms=6, mfc="white", mec="0.3", label="robot start"),
        Line2D([], [], ls="", marker="o", ms=9, mfc="0.5", mec="black", label=f"robot at end ({body})"),
    ]
    if unicycle:
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                ms=2.5,
                color="black",
                label=f"control point (l = {run.control_offset:g} m ahead)",
            )  # fmt: skip
        )
    if slots is not None:
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="x",
                ms=7,
                mew=1.6,
                color="0.35",
                label="auto formation slot U(t_end) + d_i",
            )  # fmt: skip
        )
    handles += [
        Line2D([], [], ls="", marker="*", ms=12, mfc="white", mec="black", label="target start"),
        Line2D([], [], ls="", marker="*", ms=12, color="black", label="target end"),
    ]
    x0, x1, y0, y1 = _extent(run)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title(f"{run.name}: robot and target paths\n{_subtitle(run)}", fontsize=11)
    if cax is not None:
        from matplotlib import colormaps

        sm = ScalarMappable(norm=Normalize(0, n - 1), cmap=colormaps["viridis"])
        fig.colorbar(sm, cax=cax, label="robot id")
    fig.legend(handles=handles, loc="upper left", bbox_to_anchor=legend_at, fontsize=8, frameon=False)
    text = _footer_text(run)
    if text:
        fig.text(0.5, 0.012, text, ha="center", va="bottom", fontsize=7, color="firebrick", wrap=True)
    return fig


def plot_coordinates(run: RunData) -> Figure:
    """Paper Fig. 3: x(t) (top) and y(t) (bottom) of every robot (gid ``robot-<i>``) and of
    the target (gid ``target``). Ticks where a robot did not report are left out of its line."""
    n = run.n
    colors, lw = _colors(n), _line_width(n)
    fig = _figure(9.0, 6.4)
    axes = fig.subplots(2, 1, sharex=True)
    for c, (ax, name) in enumerate(zip(axes, ("x", "y"), strict=True)):
        for i in range(n):
            v = run.positions[:, i, c]
            ok = np.isfinite(v)
            (line,) = ax.plot(run.times[ok], v[ok], color=colors[i], lw=lw, alpha=_alpha(n))
            line.set_gid(f"robot-{i}")
        ok = np.isfinite(run.targets[:, c])
        (tl,) = ax.plot(run.times[ok], run.targets[ok, c], color="black", ls="--", lw=1.6)
        tl.set_gid("target")
        ax.set_ylabel(f"{name} (m)")
        ax.grid(True, lw=0.4, alpha=0.5)
    axes[-1].set_xlabel("t (s)")
    handles = (
        [Line2D([], [], color=colors[i], lw=lw, label=f"robot {i}") for i in range(n)]
        if n <= LEGEND_MAX_ROBOTS
        else []
    )
    handles.append(Line2D([], [], color="black", ls="--", lw=1.6, label="target U(t)"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    if n > LEGEND_MAX_ROBOTS:
        _robot_colorbar(fig, axes, n)
    axes[0].set_title(f"{run.name}: robot and target coordinates over time\n{_subtitle(run)}", fontsize=11)
    _footer(fig, run)
    return fig
