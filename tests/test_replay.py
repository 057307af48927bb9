"""Tests of replay and export (fincoop_net/replay.py, fincoop_net/export.py, docs/replay.md).

The figures are checked through their artists: every plotted array must be the log's data
(read back independently with runlog.read_log) or the metrics of core/metrics.py on it.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import examples
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from matplotlib.patches import Circle, Rectangle
from typer.testing import CliRunner

from fincoop_net.cli import app
from fincoop_net.core import metrics
from fincoop_net.export import SCHEMAS, export_mcap, log_time_ns
from fincoop_net.replay import (
    FORMATS,
    ReplayError,
    animate_run,
    draw_run,
    error_series,
    load_run,
    plot_coordinates,
    plot_errors,
    plot_paths,
)
from fincoop_net.rundir import run_header, simulate_to_dir, tick_record
from fincoop_net.runlog import FRAME_HEADER_BYTES, LOG_NAME, MAGIC, RunLogError, RunLogWriter, read_log
from fincoop_net.scenario import load, with_overrides
from fincoop_net.sim import simulate

DURATION = 2.0  # 201 ticks: enough for every figure, fast to draw


@pytest.fixture(scope="module")
def scn():
    return with_overrides(load("paper-ring5"), duration=DURATION)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, scn) -> Path:
    d = tmp_path_factory.mktemp("run")
    simulate_to_dir(scn, d)
    return d


@pytest.fixture(scope="module")
def log_bytes(run_dir) -> bytes:
    return (run_dir / LOG_NAME).read_bytes()


def frame_ends(data: bytes) -> list[tuple[int, dict]]:
    """(end offset, record) of every frame of an intact log, walked by hand from the byte layout."""
    import msgpack

    out, pos = [], len(MAGIC)
    while pos < len(data):
        _, length, _ = struct.unpack_from("<2sII", data, pos)
        payload = data[pos + FRAME_HEADER_BYTES : pos + FRAME_HEADER_BYTES + length]
        pos += FRAME_HEADER_BYTES + length
        out.append((pos, msgpack.unpackb(payload, raw=False, strict_map_key=False)))
    return out


def logged_ticks(path: Path) -> list[dict]:
    return [r for r in read_log(path).records if r["kind"] == "tick"]


def gid_lines(ax, gid: str) -> list:
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


# --------------------------------------------------------------------------- load_run


def test_load_run_arrays_are_the_logged_ticks(run_dir, scn) -> None:
    run = load_run(run_dir)
    ticks = logged_ticks(run_dir / LOG_NAME)
    assert run.k_count == len(ticks) == scn.ticks + 1 and run.n == scn.n
    np.testing.assert_array_equal(run.ks, [r["k"] for r in ticks])
    np.testing.assert_array_equal(run.times, [r["t"] for r in ticks])
    np.testing.assert_array_equal(run.positions, [r["pos"] for r in ticks])
    np.testing.assert_array_equal(run.velocities, [r["vel"] for r in ticks])
    np.testing.assert_array_equal(run.targets, [r["target"] for r in ticks])
    np.testing.assert_array_equal(run.target_vel, [r["target_vel"] for r in ticks])
    # ... and they are the simulator's own arrays (the log loses nothing of a float64)
    sim = simulate(scn)
    np.testing.assert_array_equal(run.positions, sim.positions)
    assert run.scenario == scn and run.name == "paper-ring5" and run.mode == "simulate"
    assert run.end is not None and not run.damaged and run.damage_report() is None
    assert run.log_path == run_dir / LOG_NAME and run.run_dir == run_dir


@pytest.fixture(scope="module")
def uni_scn():
    return with_overrides(load("unicycle-ring5"), duration=DURATION)


@pytest.fixture(scope="module")
def uni_dir(tmp_path_factory, uni_scn) -> Path:
    """`fincoop simulate unicycle-ring5 --duration 2`: unicycles, headings in every tick record."""
    d = tmp_path_factory.mktemp("uni")
    result = runner.invoke(
        app, ["simulate", "unicycle-ring5", "--duration", str(DURATION), "--out", str(d), "--no-plot"]
    )
    assert result.exit_code == 0, result.output
    return d


def test_rundata_headings_and_body_centres(uni_dir, uni_scn) -> None:
    run = load_run(uni_dir)
    ticks = logged_ticks(uni_dir / LOG_NAME)
    header = read_log(uni_dir / LOG_NAME).header
    l = header["scenario"]["robots"]["control_offset"]  # the scenario's, from the header alone
    assert run.kinematics == "unicycle" and run.control_offset == l == uni_scn.control_offset > 0
    head = np.array([r["heading"] for r in ticks])
    pos = np.array([r["pos"] for r in ticks])
    np.testing.assert_array_equal(run.headings, head)
    np.testing.assert_array_equal(run.positions, pos)  # pos stays the control point
    centres = pos - l * np.stack([np.cos(head), np.sin(head)], axis=-1)
    np.testing.assert_array_equal(run.centres, centres)
    # the bodies start where the scenario puts them (its starts are centres, docs/model.md §9)
    np.testing.assert_allclose(run.centres[0], np.array(uni_scn.initial), atol=1e-12)
    assert run.formation_auto and run.offsets.shape == (run.n, 2) and np.abs(run.offsets).sum() > 0


def test_rundata_single_integrator_centres_are_the_points(run_dir) -> None:
    run = load_run(run_dir)
    assert run.kinematics == "single-integrator" and run.control_offset == 0.0
    assert run.headings is not None and run.headings.shape == (run.k_count, run.n)  # simulate logs them
    assert run.centres is run.positions


def test_rundata_without_headings_and_held_positions(tmp_path, scn) -> None:
    orig = write_gappy_log(tmp_path / LOG_NAME, scn)
    run = load_run(tmp_path, held=True)
    assert run.headings is None and not run.oriented and run.centres is run.positions
    row = int(np.flatnonzero(run.ks == 100)[0])
    assert np.isnan(run.positions[row, 4]).all()  # listed missing: no fresh state
    np.testing.assert_array_equal(run.held_positions[row, 4], orig["sim"].positions[100, 4])  # as recorded
    assert load_run(tmp_path).held_positions is None


def test_replay_re_exports_rundata() -> None:
    import fincoop_net.replay as replay
    import fincoop_net.rundata as rundata

    for name in (
        "RunData",
        "load_run",
        "ReplayError",
        "RunLogError",
        "error_series",
        "ErrorSeries",
        "run_notes",
    ):
        assert getattr(replay, name) is getattr(rundata, name)


def test_export_never_imports_matplotlib(run_dir, uni_dir, tmp_path) -> None:
    """Exports (and the reader) run without a plotting library: not at import, not while exporting."""
    code = (
        "import sys\n"
        "import fincoop_net.export, fincoop_net.rosbag, fincoop_net.rundata, fincoop_net.foxglove\n"
        "from fincoop_net.export import export_mcap\n"
        "from fincoop_net.rosbag import export_rosbag2\n"
        f"export_mcap({str(run_dir)!r}, {str(tmp_path / 'a.mcap')!r})\n"
        f"export_rosbag2({str(uni_dir)!r}, {str(tmp_path / 'bag')!r})\n"
        "bad = sorted(m for m in sys.modules if m == 'matplotlib' or m.startswith('matplotlib.'))\n"
        "assert not bad, bad[:5]\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "a.mcap").is_file() and (tmp_path / "bag" / "metadata.yaml").is_file()


def write_gappy_log(path: Path, scn) -> dict:
    """A realtime-like log: robot 2 silent (null) for ticks 50-80, robot 4 listed missing with a
    held position at tick 100, join/leave events, one duplicated tick, a record without k."""
    sim = simulate(scn)
    t = sim.times
    with RunLogWriter(path, run_header(scn, "realtime")) as w:
        w.write({"kind": "event", "t": 0.0, "event": "joined", "detail": {"role": "robot", "id": "0"}})
        for k in range(len(t)):
            pos = sim.positions[k].tolist()
            extra = {}
            if 50 <= k <= 80:
                pos[2] = None
                extra["missing"] = [2]
            if k == 100:
                extra["missing"] = [4]  # the monitor held the last position: not this tick's
            if k == 50:
                w.write({"kind": "event", "t": t[k], "event": "left", "detail": {"role": "robot", "id": "2"}})
            if k == 81:
                w.write(
                    {"kind": "event", "t": t[k], "event": "joined", "detail": {"role": "robot", "id": "2"}}
                )
            w.write(tick_record(k, t[k], sim.targets[k], sim.target_vel[k], pos, sim.velocities[k], **extra))
            if k == 10:  # a resumed monitor repeating a tick: the first record wins
                w.write(tick_record(k, t[k], [9.0, 9.0], [0.0, 0.0], pos, sim.velocities[k]))
        w.write({"kind": "tick", "t": 1.0, "pos": []})  # no k: unusable, counted
        w.write({"kind": "end", "t": float(t[-1]), "ticks": len(t) - 1, "reason": "done"})
    return {"sim": sim, "gap": range(50, 81), "held": 100}


def test_missing_robots_are_nan_and_metrics_use_the_rest(tmp_path, scn) -> None:
    info = write_gappy_log(tmp_path / LOG_NAME, scn)
    sim = info["sim"]
    run = load_run(tmp_path)
    assert run.k_count == len(sim.times) and run.mode == "realtime"
    gap, held = list(info["gap"]), info["held"]
    assert np.isnan(run.positions[gap, 2]).all() and np.isnan(run.positions[held, 4]).all()
    ok = np.ones(run.positions.shape[:2], bool)
    ok[gap, 2] = False
    ok[held, 4] = False
    np.testing.assert_array_equal(run.positions[ok], sim.positions[ok])
    np.testing.assert_array_equal(run.targets[10], sim.targets[10])  # duplicate ignored
    assert run.malformed_records == 1 and run.damaged and "1 unusable record" in run.damage_report()
    assert [e["event"] for e in run.events] == ["joined", "left", "joined"]

    s = error_series(run)
    offsets = np.array(scn.formation, dtype=float)  # the disk bodies' automatic offsets
    keep = [0, 1, 3, 4]
    want = metrics.tracking_error(sim.positions[gap][:, keep], offsets[keep], sim.targets[gap])
    np.testing.assert_allclose(s.tracking[gap], want, rtol=1e-12)
    want_c = metrics.consensus_error(sim.positions[gap][:, keep], offsets[keep])
    np.testing.assert_allclose(s.consensus[gap], want_c, rtol=1e-12)
    full = [k for k in range(run.k_count) if ok[k].all()]
    np.testing.assert_allclose(
        s.tracking[full], metrics.tracking_error(sim.positions[full], offsets, sim.targets[full]), rtol=1e-12
    )

    fig = plot_paths(run)
    (line,) = gid_lines(fig.axes[0], "robot-2")
    np.testing.assert_array_equal(line.get_xydata(), sim.positions[ok[:, 2], 2])
    fig = plot_errors(run)
    marks = sorted({float(ln.get_xdata()[0]) for ln in gid_lines(fig.axes[0], "event")})
    assert marks == pytest.approx([0.0, sim.times[50], sim.times[81]])
    numbers = [tx.get_text() for tx in fig.axes[0].texts if tx.get_gid() == "event-number"]
    assert numbers == ["1", "2", "3"]  # one per mark, at the top of the upper panel
    (key,) = [tx.get_text() for tx in fig.axes[1].texts if tx.get_gid() == "event-key"]
    assert f" 2  {sim.times[50]:.2f} s  left robot 2" in key and "joined robot 2" in key, key


def test_event_key_names_the_fault_and_groups_the_roles() -> None:
    """errors.png's key: a fault by its spec, the roles of one kind of event on one line,
    robot ids sorted, single roles without their id 0, the stop with its reason."""
    from fincoop_net.replay import _event_groups

    ev = [{"t": 0.0, "event": "joined", "detail": {"role": r, "id": "0"}} for r in ("clock", "world")]
    ev += [{"t": 0.0, "event": "joined", "detail": {"role": "robot", "id": str(i)}} for i in (2, 0, 1)]
    ev += [
        {"t": 0.01, "event": "fault", "detail": {"fault": "delay=100ms", "robot": i, "action": "shape"}}
        for i in range(8)
    ]
    ev += [{"t": 20.0, "event": "stop", "detail": {"reason": "done"}}]
    ev += [{"t": 20.0, "event": "left", "detail": {"role": "robot", "id": str(i)}} for i in (3, 1)]
    assert _event_groups(ev, 20.0) == [
        (0.0, "joined clock, world, robot 0,1,2; fault delay=100ms ×8"),
        (20.0, "stop (done); left robot 1,3"),
    ]


# --------------------------------------------------------------------------- figures


def test_paths_figure_draws_the_log(run_dir) -> None:
    run = load_run(run_dir)
    ticks = logged_ticks(run_dir / LOG_NAME)
    pos = np.array([r["pos"] for r in ticks])
    fig = plot_paths(run)
    ax = fig.axes[0]
    for i in range(run.n):
        (line,) = gid_lines(ax, f"robot-{i}")
        np.testing.assert_array_equal(line.get_xydata(), pos[:, i])
    (target,) = gid_lines(ax, "target")
    np.testing.assert_array_equal(target.get_xydata(), [r["target"] for r in ticks])
    obstacles = {p.get_gid(): p for p in ax.patches if (p.get_gid() or "").startswith("obstacle-")}
    assert len(obstacles) == len(run.scenario.obstacles) == 3
    for j, o in enumerate(run.scenario.obstacles):
        disk = obstacles[f"obstacle-{j}"]
        assert disk.get_center() == pytest.approx(o.center) and disk.get_radius() == o.radius
    (box,) = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_gid() == "workspace"]
    assert box.get_xy() == pytest.approx(run.scenario.workspace.min)
    assert box.get_width() == pytest.approx(6.0) and box.get_height() == pytest.approx(6.0)
    finals = [p for p in ax.patches if isinstance(p, Circle) and (p.get_gid() or "").startswith("body-")]
    assert sorted(tuple(p.get_center()) for p in finals) == sorted(map(tuple, pos[-1]))
    assert all(p.get_radius() == run.scenario.radius for p in finals)
    assert ax.get_aspect() == 1.0 and ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    legend_text = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "robot 0" in legend_text and "target U(t)" in legend_text


def test_paths_figure_draws_unicycle_bodies_at_their_centres(uni_dir) -> None:
    """Disks at the body centres (pos - l (cos h, sin h)), a tick along each heading, the control
    point apart, and the automatic formation's slots around the target's end (summary.json)."""
    run = load_run(uni_dir)
    ticks = logged_ticks(uni_dir / LOG_NAME)
    l = read_log(uni_dir / LOG_NAME).header["scenario"]["robots"]["control_offset"]
    pos = np.array([r["pos"] for r in ticks])
    head = np.array([r["heading"] for r in ticks])
    centres = pos - l * np.stack([np.cos(head), np.sin(head)], axis=-1)
    summary = json.loads((uni_dir / "summary.json").read_text())
    fig = plot_paths(run)
    ax = fig.axes[0]
    bodies = {p.get_gid(): p for p in ax.patches if (p.get_gid() or "").startswith("body-")}
    assert len(bodies) == run.n
    r = run.scenario.radius
    for i in range(run.n):
        disk = bodies[f"body-{i}"]
        np.testing.assert_allclose(disk.get_center(), centres[-1, i], rtol=0, atol=1e-12)
        assert disk.get_radius() == r
        assert np.linalg.norm(np.subtract(disk.get_center(), pos[-1, i])) == pytest.approx(l)
        (tick,) = gid_lines(ax, f"heading-{i}")
        a, b = tick.get_xydata()
        np.testing.assert_allclose(a, centres[-1, i], atol=1e-12)
        np.testing.assert_allclose(
            b - a, r * np.array([np.cos(head[-1, i]), np.sin(head[-1, i])]), atol=1e-12
        )
        (cp,) = gid_lines(ax, f"control-{i}")
        np.testing.assert_array_equal(cp.get_xydata()[0], pos[-1, i])
        (path,) = gid_lines(ax, f"robot-{i}")
        np.testing.assert_allclose(path.get_xydata(), centres[:, i], atol=1e-12)
    assert summary["formation_auto"] is True
    end = np.array(ticks[-1]["target"])
    for i, d in enumerate(summary["formation"]):
        (slot,) = gid_lines(ax, f"slot-{i}")
        np.testing.assert_allclose(slot.get_xydata()[0], end + d, atol=1e-12)
        # drawn over the end disks and heading ticks: a robot that arrived sits on its slot
        assert slot.get_zorder() > max(
            a.get_zorder()
            for a in [*ax.patches, *ax.get_lines()]
            if not (a.get_gid() or "").startswith("slot-")
        )
    legend_text = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "auto formation slot U(t_end) + d_i" in legend_text
    assert any(t.startswith("control point (l = 0.1 m") for t in legend_text)
    assert "robot at end (disk r, tick = heading)" in legend_text


def test_given_formation_draws_no_slots_and_points_have_no_control_dot(run_dir) -> None:
    run = load_run(run_dir)  # paper-ring5: single integrators (centre = point)
    ax = plot_paths(run).axes[0]
    assert not [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("control-")]
    if not run.formation_auto:
        assert not [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("slot-")]
    for i in range(run.n):  # simulate logs headings: ticks from the point itself
        (tick,) = gid_lines(ax, f"heading-{i}")
        np.testing.assert_array_equal(tick.get_xydata()[0], run.positions[-1, i])


def test_cli_replays_an_old_log_without_headings(tmp_path, scn) -> None:
    """A log from before bodies (no heading lists): unoriented disks at the logged points."""
    write_gappy_log(tmp_path / LOG_NAME, scn)
    assert "heading" not in logged_ticks(tmp_path / LOG_NAME)[0]
    result = runner.invoke(app, ["replay", str(tmp_path), "--out", str(tmp_path / "figs"), "--animate"])
    assert result.exit_code == 0, result.output
    assert {Path(p).name for p in result.stdout.split()} >= {"paths.png", "coordinates.png", "errors.png"}
    run = load_run(tmp_path)
    ax = plot_paths(run).axes[0]
    assert not [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith(("heading-", "control-"))]
    bodies = {p.get_gid(): p for p in ax.patches if (p.get_gid() or "").startswith("body-")}
    for i in range(run.n):
        last = run.positions[np.isfinite(run.positions[:, i]).all(axis=1), i][-1]
        assert tuple(bodies[f"body-{i}"].get_center()) == tuple(last)


def test_unicycle_animation_and_figures_are_written(uni_dir, tmp_path) -> None:
    files = draw_run(uni_dir, tmp_path, "png", animate=True)
    assert [f.name for f in files][:3] == ["paths.png", "coordinates.png", "errors.png"]
    assert all(f.is_file() and f.stat().st_size > 0 for f in files)


def test_coordinates_figure_draws_x_and_y_against_time(run_dir) -> None:
    run = load_run(run_dir)
    ticks = logged_ticks(run_dir / LOG_NAME)
    t = [r["t"] for r in ticks]
    fig = plot_coordinates(run)
    ax_x, ax_y = fig.axes[:2]
    for c, ax in enumerate((ax_x, ax_y)):
        for i in range(run.n):
            (line,) = gid_lines(ax, f"robot-{i}")
            np.testing.assert_array_equal(line.get_xdata(), t)
            np.testing.assert_array_equal(line.get_ydata(), [r["pos"][i][c] for r in ticks])
        (target,) = gid_lines(ax, "target")
        np.testing.assert_array_equal(target.get_ydata(), [r["target"][c] for r in ticks])
    assert ax_x.get_ylabel() == "x (m)" and ax_y.get_ylabel() == "y (m)" and ax_y.get_xlabel() == "t (s)"


def test_errors_figure_plots_the_metrics(run_dir) -> None:
    run = load_run(run_dir)
    sc = run.scenario
    pos = run.positions
    fig = plot_errors(run)
    ax1, ax2 = fig.axes[:2]
    offsets = np.array(sc.formation, dtype=float)  # the disk bodies' automatic offsets
    e_t = metrics.tracking_error(pos, offsets, run.targets)
    e_c = metrics.consensus_error(pos, offsets)
    clear = metrics.clearances(
        pos, np.array([o.center for o in sc.obstacles]), np.array([o.radius for o in sc.obstacles]), sc.radius
    ).min(axis=1)
    (lt,) = gid_lines(ax1, "tracking")
    (lc,) = gid_lines(ax1, "consensus")
    (lcl,) = gid_lines(ax2, "clearance")
    np.testing.assert_allclose(lt.get_ydata(), np.where(e_t > 0, e_t, np.nan), rtol=1e-12)
    np.testing.assert_allclose(lc.get_ydata(), np.where(e_c > 0, e_c, np.nan), rtol=1e-12)
    np.testing.assert_allclose(lcl.get_ydata(), clear, rtol=1e-12)
    np.testing.assert_allclose(
        gid_lines(ax2, "separation")[0].get_ydata(), metrics.separation(pos, sc.radius)
    )
    assert ax1.get_yscale() == "log"
    assert any(np.all(np.asarray(ln.get_ydata()) == 0.0) for ln in ax2.get_lines())  # the zero line


def test_fifty_robots_get_a_colorbar_not_a_legend(tmp_path) -> None:
    scn = with_overrides(load("paper-ring5"), robots=50, duration=0.3)
    simulate_to_dir(scn, tmp_path)
    run = load_run(tmp_path)
    fig = plot_paths(run)
    legend_text = [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any(t.startswith("robot ") and t[6:].isdigit() for t in legend_text)
    assert any(ax.get_ylabel() == "robot id" for ax in fig.axes)  # the colorbar's axes
    widths = {gid_lines(fig.axes[0], f"robot-{i}")[0].get_linewidth() for i in range(50)}
    assert max(widths) < 1.0  # thin lines for many robots


@pytest.mark.parametrize("fmt", FORMATS)
def test_draw_run_writes_each_format(run_dir, tmp_path, fmt) -> None:
    files = draw_run(run_dir, tmp_path / "figs", fmt=fmt)
    assert [f.name for f in files] == [f"paths.{fmt}", f"coordinates.{fmt}", f"errors.{fmt}"]
    magic = {"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}[fmt]
    for f in files:
        assert f.read_bytes().startswith(magic) and f.stat().st_size > 5000


def test_draw_run_defaults_to_the_run_dir_and_rejects_bad_output(run_dir, tmp_path) -> None:
    d = tmp_path / "copy"
    d.mkdir()
    shutil.copy(run_dir / LOG_NAME, d / LOG_NAME)
    assert {f.parent for f in draw_run(d / LOG_NAME)} == {d}
    with pytest.raises(ReplayError, match="not a directory"):
        draw_run(d, d / LOG_NAME)
    with pytest.raises(ReplayError, match="unknown figure format"):
        draw_run(d, fmt="jpg")


def test_animation_is_bounded(run_dir, tmp_path, monkeypatch) -> None:
    from PIL import Image

    monkeypatch.setattr(shutil, "which", lambda _name: None)  # the GIF path, ffmpeg or not
    run = load_run(run_dir)
    out = animate_run(run, tmp_path, max_frames=25, size_px=5000)
    assert out.name == "replay.gif"
    with Image.open(out) as im:
        assert im.n_frames == 25 and max(im.size) <= 800
        assert im.info["duration"] % 10 == 0 and im.info["duration"] >= 40
    out = animate_run(run, tmp_path)  # defaults: 300 frames at most, and no more than 25 per sim second
    with Image.open(out) as im:
        assert im.n_frames == 25 * DURATION and max(im.size) <= 800
        assert im.n_frames * im.info["duration"] == pytest.approx(1000 * DURATION)  # real time


def test_animation_pipes_frames_to_ffmpeg_when_present(run_dir, tmp_path, monkeypatch) -> None:
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text(
        f"#!{sys.executable}\nimport sys\nn = len(sys.stdin.buffer.read())\n"
        "open(sys.argv[-1], 'w').write(' '.join([str(n)] + sys.argv[1:-1]))\n"
    )
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    out = animate_run(load_run(run_dir), tmp_path, max_frames=7, size_px=320)
    assert out.name == "replay.mp4"
    n, *args = out.read_text().split()
    w, h = map(int, args[args.index("-s") + 1].split("x"))
    assert int(n) == 7 * w * h * 4 and max(w, h) <= 800 and "yuv420p" in args


# --------------------------------------------------------------------------- damaged logs


def header_end(data: bytes) -> int:
    return frame_ends(data)[0][0]


def check_survivors(run, originals: dict[int, dict]) -> None:
    """Every tick that survived is byte-for-byte the original one of the same k."""
    for row, k in enumerate(run.ks):
        rec = originals[int(k)]
        assert run.times[row] == rec["t"]
        np.testing.assert_array_equal(run.positions[row], rec["pos"])
        np.testing.assert_array_equal(run.targets[row], rec["target"])


def build_figures(run) -> None:
    for fig in (plot_paths(run), plot_coordinates(run), plot_errors(run)):
        assert fig.axes


# Each example draws the three figures (most of its time): a few, with both ends explicit.
@settings(max_examples=examples(15), suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0))
@example(frac=0.0)
@example(frac=1.0)
def test_truncated_log_replays_its_prefix(log_bytes, tmp_path, frac) -> None:
    start = header_end(log_bytes)
    cut = start + int(frac * (len(log_bytes) - start))
    path = tmp_path / f"cut{cut}.fclog"
    path.write_bytes(log_bytes[:cut])
    run = load_run(path)  # never raises: magic and header are intact
    frames = frame_ends(log_bytes)
    expected = [r["k"] for end, r in frames[1:] if r["kind"] == "tick" and end <= cut]
    assert run.ks.tolist() == expected  # exactly the complete ticks, in order
    check_survivors(run, {r["k"]: r for _, r in frames if r["kind"] == "tick"})
    assert run.skipped_records == 0
    complete = cut in {end for end, _ in frames}
    assert run.truncated_tail == (not complete)
    assert (run.end is not None) == (cut == len(log_bytes))
    if run.k_count >= 2:
        build_figures(run)


@settings(max_examples=examples(15), suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_flipped_bytes_lose_only_the_frames_they_hit(log_bytes, tmp_path, data) -> None:
    start = header_end(log_bytes)
    where = data.draw(st.sets(st.integers(start, len(log_bytes) - 1), min_size=1, max_size=6))
    buf = bytearray(log_bytes)
    for i in where:
        buf[i] ^= data.draw(st.integers(1, 255))
    path = tmp_path / "flipped.fclog"
    path.write_bytes(bytes(buf))
    run = load_run(path)
    frames = frame_ends(log_bytes)
    ticks = {r["k"]: r for _, r in frames if r["kind"] == "tick"}
    check_survivors(run, ticks)
    assert len(ticks) - run.k_count <= len(where)  # each flip costs at most the frame it is in
    assert run.damaged and run.damage_report() is not None
    if run.k_count >= 2:
        build_figures(run)


@pytest.mark.parametrize("keep_ticks", [2, 100])
def test_damaged_logs_still_draw(log_bytes, tmp_path, keep_ticks) -> None:
    frames = frame_ends(log_bytes)
    cut = frames[keep_ticks][0] + 5  # `keep_ticks` ticks and a torn piece of the next
    buf = bytearray(log_bytes[:cut])
    if keep_ticks > 50:
        buf[frames[30][0] + 20] ^= 0xFF  # and a corrupt tick in the middle
    path = tmp_path / "damaged.fclog"
    path.write_bytes(bytes(buf))
    run = load_run(path)
    assert run.k_count == keep_ticks - (1 if keep_ticks > 50 else 0)
    files = draw_run(run, tmp_path / "out")
    assert len(files) == 3 and all(f.stat().st_size > 5000 for f in files)
    assert run.truncated_tail and "torn final record" in run.damage_report()


def test_header_only_log_has_nothing_to_draw(tmp_path, scn) -> None:
    with RunLogWriter(tmp_path / LOG_NAME, run_header(scn, "lockstep")):
        pass
    run = load_run(tmp_path)
    assert run.k_count == 0 and run.n == scn.n
    with pytest.raises(ReplayError, match="no tick record survived"):
        draw_run(run)


def test_unvalidated_header_scenario_still_draws(tmp_path, scn) -> None:
    sim = simulate(with_overrides(scn, duration=0.2))
    with RunLogWriter(tmp_path / LOG_NAME, {"mode": "simulate", "scenario": {"name": "bogus"}}) as w:
        for k in range(len(sim.times)):
            w.write(
                tick_record(
                    k, sim.times[k], sim.targets[k], sim.target_vel[k], sim.positions[k], sim.velocities[k]
                )
            )
    run = load_run(tmp_path)
    assert run.scenario is None and any("does not validate" in p for p in run.problems)
    assert run.n == scn.n and run.name == "bogus"
    assert len(draw_run(run, tmp_path / "out")) == 3


# --------------------------------------------------------------------------- CLI


runner = CliRunner()


def _cli_error(args: list[str]) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code != 0
    assert result.exception is None or isinstance(result.exception, SystemExit)
    err = result.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("fincoop: error: ") and "Traceback" not in err
    assert result.stdout == ""
    return err


def test_cli_rejects_junk_with_one_line(tmp_path) -> None:
    junk = tmp_path / "notes.txt"
    junk.write_text("this is not a run log\n")
    empty = tmp_path / "empty.fclog"
    empty.write_bytes(b"")
    assert "not a fincoop run log" in _cli_error(["replay", str(junk)])
    assert "no such file" in _cli_error(["replay", str(tmp_path / "nope")])
    assert "empty" in _cli_error(["replay", str(empty)])
    assert "has no run.fclog" in _cli_error(["replay", str(tmp_path)])
    short = tmp_path / "short.fclog"
    short.write_bytes(MAGIC[:4])
    assert "truncated inside the file magic" in _cli_error(["replay", str(short)])
    assert "not a fincoop run log" in _cli_error(["export", str(junk)])
    assert "no such file" in _cli_error(["export", str(tmp_path / "nope")])  # MCAP, the default
    assert "no such file" in _cli_error(["export", str(tmp_path / "nope"), "--rosbag2"])
    assert "not a fincoop run log" in _cli_error(["export", str(junk), "--rosbag2"])


def test_cli_rejects_bad_options_and_empty_runs(tmp_path, run_dir, scn) -> None:
    assert "unknown figure format" in _cli_error(["replay", str(run_dir), "--format", "jpg"])
    (tmp_path / "h").mkdir()
    with RunLogWriter(tmp_path / "h" / LOG_NAME, run_header(scn, "lockstep")):
        pass
    assert "no tick record survived" in _cli_error(["replay", str(tmp_path / "h")])
    assert "no tick record survived" in _cli_error(["export", str(tmp_path / "h")])
    out_file = tmp_path / "file"
    out_file.write_text("x")
    assert "not a directory" in _cli_error(["replay", str(run_dir), "--out", str(out_file)])


def test_cli_process_never_shows_a_traceback(tmp_path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(os.urandom(4096))
    p = subprocess.run(
        [sys.executable, "-m", "fincoop_net", "replay", str(junk)], capture_output=True, text=True, timeout=60
    )
    assert p.returncode != 0 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_cli_replay_lists_files_and_reports_damage(log_bytes, tmp_path) -> None:
    frames = frame_ends(log_bytes)
    buf = bytearray(log_bytes)
    buf[frames[40][0] + 30] ^= 0x55
    path = tmp_path / "run" / LOG_NAME
    path.parent.mkdir()
    path.write_bytes(bytes(buf))
    result = runner.invoke(app, ["replay", str(path.parent), "--out", str(tmp_path / "figs")])
    assert result.exit_code == 0, result.output
    listed = result.stdout.split()
    assert [Path(p).name for p in listed] == ["paths.png", "coordinates.png", "errors.png"]
    assert all(Path(p).is_file() for p in listed)
    (warning,) = result.stderr.strip().splitlines()
    run = load_run(path)
    assert f"{run.skipped_records} corrupt region(s) skipped ({run.skipped_bytes} bytes)" in warning
    assert run.skipped_records == 1 and run.skipped_bytes > 0


# --------------------------------------------------------------------------- MCAP


def read_mcap(path: Path) -> tuple[dict, list]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [  # the JSON channels; the Foxglove-native (protobuf) ones: tests/test_foxglove.py
            (sch, ch, msg, json.loads(msg.data))
            for sch, ch, msg in reader.iter_messages(log_time_order=True)
            if ch.message_encoding == "json"
        ]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return {"summary": summary, "meta": meta}, msgs


def test_mcap_round_trip(run_dir, tmp_path) -> None:
    run = load_run(run_dir)
    res = export_mcap(run_dir, tmp_path / "run.mcap")
    info, msgs = read_mcap(res.path)
    assert len(msgs) == run.k_count * (3 + run.n)
    assert res.messages == len(msgs) + 1 + 3 * run.k_count  # + world scene, per tick scene/poses/tf
    start = run.header["started_unix"]
    by_topic: dict[str, list] = {}
    for sch, ch, msg, body in msgs:
        assert sch.encoding == "jsonschema" and ch.message_encoding == "json"
        assert json.loads(sch.data) == SCHEMAS[sch.name]
        assert set(SCHEMAS[sch.name]["required"]) <= set(body)
        assert msg.log_time == msg.publish_time == log_time_ns(start, body["t"])
        by_topic.setdefault(ch.topic, []).append(body)
    assert [b["k"] for b in by_topic["/fincoop/clock"]] == run.ks.tolist()
    for i in range(run.n):
        states = by_topic[f"/fincoop/robot/{i}/state"]
        np.testing.assert_array_equal([[b["x"], b["y"]] for b in states], run.positions[:, i])
        np.testing.assert_array_equal([[b["vx"], b["vy"]] for b in states], run.velocities[:, i])
    np.testing.assert_array_equal([[b["x"], b["y"]] for b in by_topic["/fincoop/target"]], run.targets)
    e = error_series(run)
    np.testing.assert_allclose([b["tracking_error"] for b in by_topic["/fincoop/metrics"]], e.tracking)
    assert json.loads(info["meta"]["fincoop.header"]["scenario"]) == run.header["scenario"]
    clock_ns = [m.log_time for _, ch, m, _ in msgs if ch.topic == "/fincoop/clock"]
    assert set(np.diff(clock_ns)) == {10_000_000}  # 100 Hz ticks, exactly 10 ms apart


def test_mcap_events_and_missing_robots(tmp_path, scn) -> None:
    write_gappy_log(tmp_path / LOG_NAME, scn)
    run = load_run(tmp_path)
    result = runner.invoke(app, ["export", str(tmp_path)])  # MCAP is the default format
    assert result.exit_code == 0, result.output
    assert "run.mcap" in result.stdout
    _, msgs = read_mcap(tmp_path / "run.mcap")
    events = [b for _, ch, _, b in msgs if ch.topic == "/fincoop/events"]
    assert [(b["event"], b["detail"]["id"]) for b in events] == [
        ("joined", "0"),
        ("left", "2"),
        ("joined", "2"),
    ]
    robot2 = [b["k"] for _, ch, _, b in msgs if ch.topic == "/fincoop/robot/2/state"]
    assert robot2 == [k for k in run.ks.tolist() if not 50 <= k <= 80]  # no state where none was heard
    # time order: every event sits among the ticks of its time
    times = [m.log_time for _, _, m, _ in msgs]
    assert times == sorted(times)


# --------------------------------------------------------------------------- monitor kill


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):  # a thread may end while we look
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


@pytest.mark.net
@pytest.mark.timeout(120)
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_sigkill_of_the_monitor_loses_at_most_the_last_tick(tmp_path, scn) -> None:
    out = tmp_path / "run"
    # lockstep runs much faster than real time and the kill comes early (tick ~60): 20 s
    # (2000 ticks) keep the run going long past the kill even if this process is descheduled
    duration = 20.0
    cmd = [sys.executable, "-m", "fincoop_net", "run", "paper-ring5", "--mode", "lockstep"]
    cmd += ["--duration", str(duration)]
    cmd += ["--out", str(out), "--no-plot", "--no-progress"]
    launcher = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 60
        monitor = None
        while monitor is None and time.monotonic() < deadline and launcher.poll() is None:
            monitor = next((c for c in _children(launcher.pid) if "monitor" in _cmdline(c)), None)
            time.sleep(0.02)
        assert monitor is not None, "no monitor child found"
        log = out / LOG_NAME
        seen = 0
        while seen < 50 and time.monotonic() < deadline and launcher.poll() is None:
            with contextlib.suppress(RunLogError):  # not created, or created but no magic yet
                seen = sum(1 for r in read_log(log).records if r["kind"] == "tick")
            time.sleep(0.01)
        assert seen >= 50, "the run did not get going"
        seen = sum(1 for r in read_log(log).records if r["kind"] == "tick")  # just before the kill
        os.kill(monitor, signal.SIGKILL)
        launcher.wait(timeout=60)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait(timeout=10)
    assert launcher.returncode != 0  # the launcher saw the monitor die and failed the run
    assert "monitor" in launcher.stderr.read().decode()
    info = read_log(log)
    assert info.header is not None and info.skipped_records == 0  # at most a torn final record
    ks = [r["k"] for r in info.records if r["kind"] == "tick"]
    assert ks == list(range(len(ks))) and len(ks) >= seen  # a contiguous prefix, nothing written lost
    assert info.end is None
    run = load_run(log)
    sim = simulate(with_overrides(scn, duration=duration))
    np.testing.assert_array_equal(run.positions, sim.positions[: run.k_count])  # lockstep == simulate
    assert len(draw_run(run, tmp_path / "figs")) == 3
