"""The replay animation: replay.gif, or replay.mp4 when ffmpeg is installed (docs/replay.md)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from fincoop_net.replay.paths import _draw_world, _equal_extent, _extent, _formation_slots
from fincoop_net.replay.style import _SLOT_RIM, FRAME_PX, MAX_FRAMES, _colors, _finite_rows, _line_width
from fincoop_net.rundata import (
    ReplayError,
    RunData,
)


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
