"""The errors figure: e_track and e_cons (log scale), the bodies' minimum clearance,
settling thresholds and the recorded events, numbered (docs/replay.md, docs/model.md §6)."""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from fincoop_net.core import metrics
from fincoop_net.replay.style import _MAX_EVENT_LABELS, LOG_FLOOR, _figure, _footer, _subtitle
from fincoop_net.rundata import (
    ErrorSeries,
    RunData,
    error_series,
)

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
        bands = ((metrics.SETTLE_TRACK, "C0", "tracking"), (metrics.SETTLE_CONS, "C1", "consensus"))
        for band, color, what in bands:
            ax1.axhline(band, color=color, ls=":", lw=0.9, label=f"settling: {what} < {band:g}")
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
