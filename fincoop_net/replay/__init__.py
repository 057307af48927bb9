"""Replay a recorded run from its log alone: the paper's figures, error curves, an animation
(docs/replay.md says what each figure shows and how a damaged log is drawn).

    paths.<fmt>, coordinates.<fmt>   replay/paths.py (the paper's Figs. 2 and 3)
    errors.<fmt>                     replay/errors.py (errors, clearance, events)
    replay.gif | replay.mp4          replay/animate.py (with ``animate=True``)

Everything comes from ``run.fclog``, read by ``fincoop_net.rundata.load_run`` (re-exported
here). Figures are matplotlib ``Figure``s on their own Agg canvas, without pyplot.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from fincoop_net.replay.animate import animate_run
from fincoop_net.replay.errors import _event_groups, plot_errors
from fincoop_net.replay.paths import plot_coordinates, plot_paths
from fincoop_net.replay.style import FORMATS, LEGEND_MAX_ROBOTS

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
    "_event_groups",  # the events figure's grouping, checked by tests/test_replay.py
]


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
