"""The look every replay figure shares: sizes, colours, line widths, the footer."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from fincoop_net.rundata import (
    RunData,
)

FORMATS = ("png", "svg", "pdf")


LEGEND_MAX_ROBOTS = 10  # above this, robots are told apart by a colormap + colorbar, not a legend


MAX_FRAMES = 300  # animation length bound (ticks are subsampled)


FRAME_PX = 640  # animation frame size bound (square), well under 800 x 800


_MAX_EVENT_LABELS = 12


LOG_FLOOR = 1e-9  # m: the error axis stops here; a nanometre is round-off for this model


_DPI = 120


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


_SLOT_RIM = [patheffects.withStroke(linewidth=3.2, foreground="white")]
