"""Replay a recorded run from its log alone: the paper's figures, error curves, an animation.

    paths.<fmt>        workspace box, obstacles to scale, every robot's path and the target's,
                       start markers, robot bodies at their final positions (the paper's Fig. 2):
                       disks of radius r at the body centres, a tick along each heading, and an
                       automatic formation's slots around the target's final position
    coordinates.<fmt>  x(t) and y(t) of every robot (the control points the law steers) with
                       the target's U(t) (the paper's Fig. 3)
    errors.<fmt>       e_track and e_cons (log scale, of the control points) and the minimum
                       clearance of the bodies (zero line = contact) of docs/model.md §6,
                       settling thresholds, recorded events
    replay.gif         with ``animate=True`` (replay.mp4 when ffmpeg is installed)

Everything comes from ``run.fclog`` (docs/runlog.md), read by ``fincoop_net.rundata.load_run``
(re-exported here): the header's scenario dict rebuilds the geometry, tick records give the
arrays (``heading`` lists, when present, orient the bodies; a log without them draws unoriented
disks at the logged points), event records the marks. A damaged log is read by
runlog's resyncing reader and whatever survived is drawn; ``RunData.damage_report()`` says
what was skipped. Metrics are those of ``fincoop_net.core.metrics``, evaluated per tick over
the robots that reported (a robot with no position in a tick is NaN there, not zero).

Matplotlib is used without pyplot: each figure is a ``Figure`` on its own Agg canvas, so no
global figure registry holds it (nothing to close, nothing leaks) and no display is needed.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle
from matplotlib.transforms import blended_transform_factory

from fincoop_net.core import metrics

# The log-as-arrays API lives in fincoop_net.rundata (no matplotlib there); re-exported here
# so that old imports (from fincoop_net.replay import RunData, load_run, ...) keep working.
from fincoop_net.rundata import (
    ErrorSeries,
    ReplayError,
    RunData,
    RunLogError,
    error_series,
    load_run,
    run_notes,
)

__all__ = [
    "FORMATS",
    "LEGEND_MAX_ROBOTS",
    "ErrorSeries",
    "ReplayError",
    "RunData",
    "animate_run",
    "draw_run",
    "error_series",
    "load_run",
    "plot_coordinates",
    "plot_errors",
    "plot_paths",
    "replay_files",
    "run_notes",
    "RunLogError",  # re-exported: callers catch it from here along with ReplayError
]

FORMATS = ("png", "svg", "pdf")
LEGEND_MAX_ROBOTS = 10  # above this, robots are told apart by a colormap + colorbar, not a legend
MAX_FRAMES = 300  # animation length bound (ticks are subsampled)
FRAME_PX = 640  # animation frame size bound (square), well under 800 x 800
_MAX_EVENT_LABELS = 12
LOG_FLOOR = 1e-9  # m: the error axis stops here; a nanometre is round-off for this model
_DPI = 120


# --------------------------------------------------------------------------- drawing helpers


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _colors(n: int) -> np.ndarray:
    """One colour per robot: tab10 when a legend can name them, a continuous map otherwise."""
    from matplotlib import colormaps

    if n <= LEGEND_MAX_ROBOTS:
        return colormaps["tab10"](np.arange(n) % 10)
    return colormaps["viridis"](np.linspace(0.0, 1.0, n))


def _line_width(n: int) -> float:
    return 1.4 if n <= LEGEND_MAX_ROBOTS else max(0.35, 1.4 * math.sqrt(LEGEND_MAX_ROBOTS / n))


def _robot_colorbar(fig: Figure, axes: Any, n: int) -> None:
    from matplotlib import colormaps

    sm = ScalarMappable(norm=Normalize(0, n - 1), cmap=colormaps["viridis"])
    fig.colorbar(sm, ax=axes, label="robot id", shrink=0.7, aspect=30, pad=0.02)


def _alpha(n: int) -> float:
    # Many robots share one track near the target: translucent lines let the colours mix
    # instead of the last robot drawn hiding the rest.
    return 0.9 if n <= LEGEND_MAX_ROBOTS else 0.55


def _subtitle(run: RunData) -> str:
    if run.k_count == 0:
        return f"{run.mode}, {run.n} robots, no ticks"
    return f"{run.mode}, {run.n} robots, t = {run.times[0]:.3g}–{run.times[-1]:.3g} s, {run.k_count} ticks"


def _footer_text(run: RunData) -> str | None:
    """A damaged or unfinished log says so on every figure, so a picture is never mistaken for a
    whole run."""
    notes = []
    if run.damaged:
        notes.append("damaged log: " + ", ".join(run.damage_parts()))
    if run.end is None:
        notes.append("no end record: the run did not close its log")
    return "; ".join(notes) if notes else None


def _footer(fig: Figure, run: RunData) -> None:
    text = _footer_text(run)
    if text:
        fig.supxlabel(text, fontsize=7, color="firebrick")


def _finite_rows(a: np.ndarray) -> np.ndarray:
    return a[np.isfinite(a).all(axis=1)]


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


# --------------------------------------------------------------------------- figures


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


_SLOT_RIM = [patheffects.withStroke(linewidth=3.2, foreground="white")]
_SINGLE_ROLES = ("clock", "world", "monitor", "view")  # one of each in a run: no id to show


def _event_subject(e: dict[str, Any]) -> tuple[str, str, str | None]:
    """(what happened, to whom, id) of an event: ("joined", "robot", "3"), ("fault",
    "delay=100ms", "2"), ("stop", "done", None)."""
    d = e["detail"]
    head = str(e["event"])
    who = ""
    if head == "fault" and isinstance(d.get("fault"), str):
        who = d["fault"]  # the --fault spec, e.g. delay=100ms
    elif isinstance(d.get("role"), str):
        who = d["role"]
    elif head == "stop" and isinstance(d.get("reason"), str):
        who = f"({d['reason']})"
    if who in _SINGLE_ROLES:
        return head, who, None
    for key in ("robot", "id", "robot_id"):
        v = d.get(key)
        if isinstance(v, str | int) and not isinstance(v, bool) and str(v) != "":
            return head, who, str(v)
    return head, who, None


def _ids_text(ids: list[str]) -> str:
    """Robot ids as shown beside an event: "0,1,3" (sorted), or "×8" for more than four."""
    if len(ids) > 4:
        return f"×{len(ids)}"
    return ",".join(sorted(ids, key=lambda i: (not i.isdigit(), int(i) if i.isdigit() else 0, i)))


def _event_groups(events: list[dict[str, Any]], span: float) -> list[tuple[float, str]]:
    """One mark per cluster of events closer than 0.5 % of the run, labelled by what happened:
    "joined clock, world, robot ×8; fault delay=100ms ×8" rather than a label per event."""
    tol = 0.005 * span if span > 0 else 0.0
    clusters: list[list[dict[str, Any]]] = []
    for e in events:  # sorted by t
        if clusters and e["t"] - clusters[-1][0]["t"] <= tol:
            clusters[-1].append(e)
        else:
            clusters.append([e])
    marks = []
    for cl in clusters:
        what: dict[str, dict[str, list[str]]] = {}  # event -> subject -> ids
        for e in cl:
            head, who, ident = _event_subject(e)
            ids = what.setdefault(head, {}).setdefault(who, [])
            if ident is not None and ident not in ids:
                ids.append(ident)
        parts = []
        for head, subjects in what.items():
            items = [" ".join(x for x in (who, _ids_text(ids)) if x) for who, ids in subjects.items()]
            parts.append(" ".join([head, ", ".join(i for i in items if i)]).strip())
        marks.append((cl[0]["t"], "; ".join(parts)))
    return marks


def _positive(a: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(a) & (a > 0), a, np.nan)


def _draw_events(ax1, ax2, groups: list[tuple[float, str]], span: float) -> None:
    """Events as purple lines on both panels, numbered at the top of the upper one; the
    numbers' key (time and what happened) in the margin right of the lower panel."""
    import textwrap

    placed: list[list[float]] = []  # per row of numbers: the times already labelled there
    key = []
    for j, (te, label) in enumerate(groups):
        for ax in (ax1, ax2):
            first = j == 0 and ax is ax1
            v = ax.axvline(te, color="purple", lw=0.8, alpha=0.6, label="recorded event" if first else None)
            v.set_gid("event")
        if j >= _MAX_EVENT_LABELS:
            continue
        # numbers closer than 3 % of the run go one row up, so none hides another
        row = next(
            (r for r, ts in enumerate(placed) if all(abs(te - x) > 0.03 * span for x in ts)), len(placed)
        )
        if row == len(placed):
            placed.append([])
        placed[row].append(te)
        num = ax1.annotate(
            str(j + 1),
            xy=(te, 1.0),
            xycoords=blended_transform_factory(ax1.transData, ax1.transAxes),
            xytext=(0, 2 + 9 * row),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=8,
            fontweight="bold",
            color="purple",
            annotation_clip=False,
        )
        num.set_gid("event-number")
        head = f"{j + 1:>2}  {te:.2f} s  "
        lines: list[str] = []
        for part in label.split("; "):  # one line per kind of event, wrapped if long
            lines += textwrap.wrap(part, 46, break_on_hyphens=False) or [""]
        key.append(head + ("\n" + " " * len(head)).join(lines))
    if len(groups) > _MAX_EVENT_LABELS:
        key.append(f"(+{len(groups) - _MAX_EVENT_LABELS} more, unnumbered)")
    if key:
        txt = ax2.text(
            1.03,
            0.6,
            "events (numbered at the top):\n" + "\n".join(key),
            transform=ax2.transAxes,
            ha="left",
            va="top",
            fontsize=7,
            color="purple",
            family="monospace",
        )
        txt.set_gid("event-key")


def plot_errors(run: RunData, series: ErrorSeries | None = None) -> Figure:
    """docs/model.md §6 over time: e_track (gid ``tracking``) and e_cons (gid ``consensus``) on a log
    axis with the settling thresholds, min clearance (gid ``clearance``) and robot-robot
    separation (gid ``separation``) with the zero line; events as vertical lines (gid ``event``)."""
    s = series if series is not None else error_series(run)
    fig = _figure(9.0, 6.4)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = s.times
    (lt,) = ax1.plot(t, _positive(s.tracking), color="C0", lw=1.3, label="tracking error ‖mean(z) − U‖")
    lt.set_gid("tracking")
    (lc,) = ax1.plot(
        t, _positive(s.consensus), color="C1", lw=1.3, label="consensus error max‖z_i − mean(z)‖"
    )
    lc.set_gid("consensus")
    positive = np.isfinite(_positive(s.tracking)).any() or np.isfinite(_positive(s.consensus)).any()
    if positive:
        ax1.set_yscale("log")
        # Errors that reach round-off (1e-16) would stretch the axis over 15 decades and flatten
        # everything that matters: show down to LOG_FLOOR and say so.
        low = np.nanmin(np.r_[_positive(s.tracking), _positive(s.consensus)])
        if low < LOG_FLOOR:
            ax1.set_ylim(bottom=LOG_FLOOR)
            ax1.text(
                0.99,
                0.02,
                f"values below {LOG_FLOOR:g} m (round-off) not shown",
                transform=ax1.transAxes,
                ha="right",
                va="bottom",
                fontsize=7,
                color="0.35",
            )
        ax1.axhline(
            metrics.SETTLE_TRACK,
            color="C0",
            ls=":",
            lw=0.9,
            label=f"settling: tracking < {metrics.SETTLE_TRACK:g}",
        )
        ax1.axhline(
            metrics.SETTLE_CONS,
            color="C1",
            ls=":",
            lw=0.9,
            label=f"settling: consensus < {metrics.SETTLE_CONS:g}",
        )
    if s.settling_time is not None:
        for ax in (ax1, ax2):
            ax.axvline(
                s.settling_time,
                color="green",
                lw=1.0,
                ls="-.",
                label=f"settled at {s.settling_time:.3g} s" if ax is ax1 else None,
            )
    if s.settle_bound is not None:
        ratio = (
            f", settled at {s.settling_time / s.settle_bound:.2f}x"
            if s.settling_time and s.settle_bound
            else ""
        )
        lb = ax1.axvline(
            s.settle_bound,
            color="0.3",
            lw=1.0,
            ls=(0, (1, 3)),
            label=f"settle bound {s.settle_bound:.3g} s (straight line at max speed{ratio})",
        )
        lb.set_gid("settle_bound")
    ax1.set_ylabel("error (m)")
    ax1.grid(True, which="major", lw=0.4, alpha=0.5)

    what = {"obstacles": "gap to the nearest obstacle", "walls": "gap to the nearest wall (no obstacles)"}
    if s.clearance_of is not None:
        (lcl,) = ax2.plot(
            t,
            np.where(np.isfinite(s.clearance), s.clearance, np.nan),
            color="C2",
            lw=1.3,
            label=what[s.clearance_of],
        )
        lcl.set_gid("clearance")
        if np.isfinite(s.separation).any():
            (ls,) = ax2.plot(
                t,
                np.where(np.isfinite(s.separation), s.separation, np.nan),
                color="0.45",
                lw=0.9,
                ls="--",
                label="gap between the two closest robots",
            )
            ls.set_gid("separation")
        ax2.axhline(0.0, color="firebrick", lw=1.0, label="0: touching (below: overlapping)")
        ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    else:
        ax2.text(
            0.5,
            0.5,
            "scenario unknown (header lost): no clearance",
            transform=ax2.transAxes,
            ha="center",
            va="center",
            color="0.4",
        )
    ax2.set_ylabel("gap, disk to disk (m)")
    ax2.set_xlabel("t (s)")
    ax2.grid(True, lw=0.4, alpha=0.5)

    span = float(t[-1] - t[0]) if len(t) else 0.0
    groups = _event_groups(run.events, span)
    _draw_events(ax1, ax2, groups, span)
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    if len(t):
        lo = min(t[0], *(te for te, _ in groups)) if groups else t[0]
        hi = max(t[-1], *(te for te, _ in groups)) if groups else t[-1]
        ax1.set_xlim(lo, hi if hi > lo else lo + 1.0)
    ax1.set_title(f"{run.name}: tracking, consensus and clearance over time\n{_subtitle(run)}", fontsize=11)
    _footer(fig, run)
    return fig


# --------------------------------------------------------------------------- animation


def _gif_palette(colors: np.ndarray) -> list[int]:
    """A fixed 256-colour palette for every frame: a grey ramp (black art on white, anti-aliased)
    plus each robot colour and its tints toward white (translucent trails, disk edges).
    Shared by all frames, so colours do not flicker, and each frame costs 1 byte per pixel."""
    # No grey just below white: Pillow maps colours through a coarse (5-6 bit) cache, which
    # would turn the white background into the nearest near-white grey.
    greys = np.r_[np.linspace(0.0, 0.92, 47), 1.0][:, None].repeat(3, axis=1)
    rgb = np.asarray(colors, dtype=float)[:, :3]
    per = 4
    if len(rgb) * per > 256 - len(greys):  # many robots: keep an even sample of the colormap
        rgb = rgb[np.linspace(0, len(rgb) - 1, (256 - len(greys)) // per).round().astype(int)]
    tints = [rgb * w + (1.0 - w) for w in np.linspace(1.0, 0.25, per)]
    table = np.concatenate([greys, *tints])[:256]
    table = np.concatenate([table, np.ones((256 - len(table), 3))])
    return (table * 255).round().astype(int).reshape(-1).tolist()


class _GifSink:
    """Frames -> GIF with Pillow (what matplotlib's PillowWriter does, minus its per-frame full
    redraw and its 3 bytes/pixel frame store: each frame is quantised to the fixed palette as it
    arrives, 1 byte/pixel)."""

    def __init__(self, path: Path, frame_ms: int, colors: np.ndarray) -> None:
        from PIL import Image

        self.path, self.frame_ms = path, frame_ms
        self._palette = Image.new("P", (1, 1))
        self._palette.putpalette(_gif_palette(colors))
        self._frames: list[Any] = []

    def add(self, rgba: np.ndarray) -> None:
        from PIL import Image

        im = Image.fromarray(np.ascontiguousarray(rgba[:, :, :3]), "RGB")
        self._frames.append(im.quantize(palette=self._palette, dither=Image.Dither.NONE))

    def abort(self) -> None:
        self._frames.clear()

    def close(self) -> None:
        first, *rest = self._frames
        first.save(self.path, save_all=True, append_images=rest, duration=self.frame_ms, loop=0)


class _FfmpegSink:
    """Frames -> H.264 MP4 by piping raw RGBA into ffmpeg (only used when ffmpeg is on PATH)."""

    def __init__(self, path: Path, frame_ms: int, size: tuple[int, int], ffmpeg: str) -> None:
        import subprocess

        w, h = size
        cmd = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgba", "-s", f"{w}x{h}"]
        cmd += ["-r", f"{1000.0 / frame_ms:g}", "-i", "-", "-an", "-vcodec", "libx264", "-pix_fmt", "yuv420p"]
        self.path = path
        self._proc = subprocess.Popen([*cmd, str(path)], stdin=subprocess.PIPE, stderr=subprocess.PIPE)

    def add(self, rgba: np.ndarray) -> None:
        assert self._proc.stdin is not None
        self._proc.stdin.write(np.ascontiguousarray(rgba).tobytes())

    def abort(self) -> None:
        self._proc.kill()
        self._proc.communicate()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        _, err = self._proc.communicate()
        if self._proc.returncode != 0:
            last = err.decode(errors="replace").strip().splitlines()[-1:] or ["no message"]
            raise ReplayError(f"{self.path}: ffmpeg failed ({self._proc.returncode}): {last[0]}")


def _frame_ms(duration: float, frames: int, playback_s: float) -> int:
    """Milliseconds per frame, a multiple of 10 (GIF's unit), 40-200 ms: real time for a short
    run, squeezed to about ``playback_s`` for a long one."""
    want = min(max(duration, 1e-9), playback_s) * 1000.0 / max(frames, 1)
    return int(min(200, max(40, round(want / 10.0) * 10)))


def animate_run(
    run: RunData,
    out_dir: str | Path,
    *,
    max_frames: int = MAX_FRAMES,
    size_px: int = FRAME_PX,
    playback_s: float = 20.0,
    trail_s: float = 5.0,
) -> Path:
    """Write replay.gif (replay.mp4 with ffmpeg) into ``out_dir``: robot bodies (disks of radius r,
    to scale, at the body centres, a heading tick when the log has headings) with trails of the
    last ``trail_s`` seconds, an automatic formation's final slots, the target and its trail,
    over the workspace and obstacles. At most ``max_frames`` frames (ticks subsampled evenly) of ``size_px``
    square (capped at 800); plays in real time, or in about ``playback_s`` for a long run."""
    if run.k_count == 0 or run.n == 0:
        raise ReplayError(f"{run.log_path}: no tick records, nothing to animate")
    size_px = max(240, min(int(size_px), 800))
    duration = float(run.times[-1] - run.times[0])
    # no more than 25 frames per simulated second: a short run plays in real time, not slowed down
    count = min(run.k_count, max(1, int(max_frames)), max(2, math.ceil(duration * 25)))
    frames = np.unique(np.linspace(0, run.k_count - 1, count).round().astype(int))
    n = run.n
    colors = _colors(n)
    dpi = 100
    # the frame takes the workspace's shape (longer side size_px), even sizes for H.264
    x0, x1, y0, y1 = _extent(run)
    aspect = (y1 - y0) / (x1 - x0)
    side_px, under_px = 50, 55  # y label + ticks beside the axes; title, x label + ticks above/below
    if aspect <= 1:
        fw, fh = size_px, (size_px - side_px) * aspect + under_px
    else:
        fw, fh = (size_px - under_px) / aspect + side_px, size_px
    fw, fh = (2 * round(min(max(v, 240), 800) / 2) for v in (fw, fh))
    fig = Figure(figsize=(fw / dpi, fh / dpi), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _draw_world(ax, run)
    _equal_extent(ax, run)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.tick_params(labelsize=8)
    tgt = _finite_rows(run.targets)
    if len(tgt):
        ax.plot(tgt[:, 0], tgt[:, 1], color="0.6", ls=":", lw=0.8, zorder=2)
    r = run.radius if run.radius is not None else 0.01 * (x1 - x0)
    lw = _line_width(n)
    trails = [ax.plot([], [], color=colors[i], lw=lw, alpha=0.8, zorder=3)[0] for i in range(n)]
    home = ((x0 + x1) / 2, (y0 + y1) / 2)  # inside the extent, so no patch widens the axes
    disks = [
        ax.add_patch(Circle(home, r, facecolor=colors[i], edgecolor="black", lw=0.4, zorder=5))
        for i in range(n)
    ]
    centres = run.centres  # bodies where they are: a unicycle's centre, not its control point
    heads = run.headings if run.oriented else None
    ticks = [] if heads is None else [ax.plot([], [], color="black", lw=0.8, zorder=6)[0] for _ in range(n)]
    slots = _formation_slots(run)
    if slots is not None:
        for i, d in enumerate(slots):
            ax.plot(*d, ls="", marker="x", ms=6, mew=1.4, color=colors[i], zorder=8, path_effects=_SLOT_RIM)
    (target_trail,) = ax.plot([], [], color="black", ls="--", lw=1.0, zorder=6)
    (target_dot,) = ax.plot([], [], ls="", marker="*", ms=12, color="black", zorder=7)
    title = ax.set_title(f"{run.name} ({run.mode}, {n} robots)   t = 0000.00 s   playback ×0.00", fontsize=10)
    ms = _frame_ms(duration, len(frames), playback_s)
    speed = duration / (len(frames) * ms / 1000.0)
    # Lay out once (with the widest title), freeze the layout, keep the static picture as a
    # background and redraw only the moving artists on it: a full redraw per frame costs ~10x.
    fig.canvas.draw()
    fig.set_layout_engine("none")
    ax.set_autoscale_on(False)
    moving = [*trails, *disks, *ticks, target_trail, target_dot, title]
    for artist in moving:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    width, height = canvas.get_width_height()
    ffmpeg = shutil.which("ffmpeg")
    out = Path(out_dir) / ("replay.mp4" if ffmpeg else "replay.gif")
    sink: Any = _FfmpegSink(out, ms, (width, height), ffmpeg) if ffmpeg else _GifSink(out, ms, colors)
    try:
        for row in frames:
            t = run.times[row]
            lo = int(np.searchsorted(run.times, t - trail_s, side="left"))
            # ~120 points per trail are plenty at this size; every tick would cost draw time
            step = max(1, (row - lo) // 120)
            idx = np.arange(row, lo - 1, -step)[::-1]  # always ends on this tick
            for i in range(n):
                seg = centres[idx, i]
                trails[i].set_data(seg[:, 0], seg[:, 1])
                p = centres[row, i]
                ok = bool(np.isfinite(p).all())
                disks[i].set_visible(ok)
                if ok:
                    disks[i].set_center((float(p[0]), float(p[1])))
                if ticks:
                    h = float(heads[row, i])
                    on = ok and math.isfinite(h)
                    ticks[i].set_visible(on)
                    if on:
                        ticks[i].set_data([p[0], p[0] + r * math.cos(h)], [p[1], p[1] + r * math.sin(h)])
            ts = run.targets[idx]
            target_trail.set_data(ts[:, 0], ts[:, 1])
            target_dot.set_data([run.targets[row, 0]], [run.targets[row, 1]])
            title.set_text(f"{run.name} ({run.mode}, {n} robots)   t = {t:6.2f} s   playback ×{speed:.2g}")
            canvas.restore_region(background)
            for artist in moving:
                fig.draw_artist(artist)
            sink.add(np.asarray(canvas.buffer_rgba()))
    except BaseException:
        sink.abort()
        raise
    sink.close()
    return out


# --------------------------------------------------------------------------- all of it


def _save(fig: Figure, path: Path) -> Path:
    try:
        fig.savefig(path)
    except OSError as e:
        raise ReplayError(f"{path}: cannot write figure: {e.strerror or e}") from None
    finally:
        fig.clear()  # drop the artists now; the figure itself is unreferenced after this
    return path


def draw_run(
    path: str | Path | RunData, out_dir: str | Path | None = None, fmt: str = "png", animate: bool = False
) -> list[Path]:
    """Draw paths.<fmt>, coordinates.<fmt>, errors.<fmt> (and replay.gif|mp4 with ``animate``)
    into ``out_dir`` (default: the folder holding the log). Returns the files written.

    ``path`` is a run directory, a log file, or an already loaded RunData. Raises RunLogError
    for a non-log and ReplayError when there is nothing to draw or the output is unusable."""
    if fmt not in FORMATS:
        raise ReplayError(f"unknown figure format {fmt!r} (one of: {', '.join(FORMATS)})")
    run = path if isinstance(path, RunData) else load_run(path)
    if run.k_count == 0 or run.n == 0:
        raise ReplayError(f"{run.log_path}: no tick record survived, nothing to draw")
    out = Path(out_dir) if out_dir is not None else run.run_dir
    if out.exists() and not out.is_dir():
        raise ReplayError(f"{out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ReplayError(f"{out}: cannot create output directory: {e.strerror or e}") from None
    files = [
        _save(plot_paths(run), out / f"paths.{fmt}"),
        _save(plot_coordinates(run), out / f"coordinates.{fmt}"),
        _save(plot_errors(run), out / f"errors.{fmt}"),
    ]
    if animate:
        try:
            files.append(animate_run(run, out))
        except OSError as e:
            raise ReplayError(f"{out}: cannot write animation: {e.strerror or e}") from None
    return files


def replay_files(
    path: str | Path, out_dir: str | Path | None = None, fmt: str = "png", animate: bool = False
) -> tuple[list[Path], list[str]]:
    """`fincoop replay`: draw_run plus the notes a user must see (damage, unfinished run)."""
    if fmt not in FORMATS:  # before reading a long log for nothing
        raise ReplayError(f"unknown figure format {fmt!r} (one of: {', '.join(FORMATS)})")
    run = load_run(path)
    files = draw_run(run, out_dir, fmt, animate)
    return files, run_notes(run)
