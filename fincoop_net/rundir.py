"""Run directories: where every run (simulated or distributed) leaves its results.

logs/<scenario>-<UTC timestamp>/
    summary.json   the run's results (docs/summary.md)
    run.fclog      the crash-safe run log (docs/runlog.md)
    *.png          figures drawn from the log (fincoop_net.replay)
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import signal
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fincoop_net import __version__
from fincoop_net.runlog import LOG_NAME, RunLogWriter
from fincoop_net.summary import SUMMARY_NAME, summarize, update_summary, write_atomic


def default_out_dir(name: str, root: str | Path = "logs") -> Path:
    """logs/<scenario>-<UTC timestamp>/, made unique if two runs start in the same second."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    base = Path(root) / f"{name}-{stamp}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


class OutDirError(ValueError):
    """``--out`` cannot hold a run: the message is the one line the user sees."""


class RunDirError(RuntimeError):
    """A file of the run directory could not be written (disk full, ...): one line."""


def prepare_out_dir(out_dir: str | Path) -> Path:
    """Make ``out_dir`` the directory of a new run, or raise OutDirError with one line.

    ``simulate`` and ``run`` both call this, so both refuse the same inputs with the same
    line: a path that is not a directory, a non-empty directory (a run directory is never
    written over), a place where nothing can be created (read-only, /proc, ...). Writing is
    tried, not predicted: permission bits do not tell root that a mount is read-only."""
    out = Path(out_dir)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise OutDirError(f"--out {out}: exists and is not a directory")
        try:
            if any(out.iterdir()):
                raise OutDirError(f"--out {out}: directory exists and is not empty")
        except OSError as e:
            raise OutDirError(f"--out {out}: cannot read the directory: {e.strerror or e}") from None
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".fincoop-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise OutDirError(f"--out {out}: {os_error_text(e, 'cannot create a run directory')}") from None
    return out


def os_error_text(e: OSError, doing: str) -> str:
    """'no space left on device' for ENOSPC, else '<doing>: <strerror>'."""
    if e.errno == errno.ENOSPC:
        return "no space left on device"
    return f"{doing}: {e.strerror or e}"


def write_error_line(e: OSError, name: str) -> str:
    """The one line for a failed write of ``name`` (a file of the run directory)."""
    if e.errno == errno.ENOSPC:
        return f"no space left on device writing {name}"
    return f"cannot write {name}: {e.strerror or e}"


def run_header(scn, mode: str, swarm: str | None = None, **extra: Any) -> dict[str, Any]:
    """The header record of a run log: enough to rebuild the scenario and read the run."""
    return {
        "package_version": __version__,
        "started_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
        "started_unix": time.time(),
        "mode": mode,
        "swarm": swarm or scn.name,
        "scenario": scn.raw,
        "params": dataclasses.asdict(scn.params),
        "robots": scn.n,
        "rate": scn.rate,
        **extra,
    }


def tick_record(k: int, t: float, U, dU, pos, vel, **extra: Any) -> dict[str, Any]:
    rec = {
        "kind": "tick",
        "k": int(k),
        "t": float(t),
        "target": [float(U[0]), float(U[1])],
        "target_vel": [float(dU[0]), float(dU[1])],
        "pos": pos,  # arrays stay arrays: the writer converts each in one call (runlog.to_plain)
        "vel": vel,
    }
    rec.update(extra)
    return rec


def simulate_to_dir(scn, out_dir: Path) -> dict[str, Any]:
    """Run ``scn`` in process, record every tick in ``out_dir``/run.fclog, write summary.json."""
    from fincoop_net.rundata import SCENARIO_FILE
    from fincoop_net.scenario import to_toml
    from fincoop_net.sim import NonFiniteState, Swarm, simulate

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:  # the resolved scenario beside the log, as fincoop run writes it
        write_atomic(out_dir / SCENARIO_FILE, to_toml(scn.raw))
    except OSError as e:
        raise RunDirError(write_error_line(e, SCENARIO_FILE)) from None
    try:
        with RunLogWriter(out_dir / LOG_NAME, run_header(scn, "simulate")) as log:

            def record(k, tick, pos, vel, head):
                log.write(tick_record(k, tick.t, tick.U, tick.dU, pos, vel, heading=head.tolist()))

            swarm = Swarm(scn)
            try:
                result = simulate(scn, on_tick=record, swarm=swarm)
            except NonFiniteState as e:  # the log ends with the reason; the ticks before it replay
                log.write({"kind": "end", "ticks": scn.ticks, "reason": f"failed: {e}"})
                raise
            end = {"kind": "end", "t": float(result.times[-1]), "ticks": scn.ticks, "reason": "completed"}
            log.write(end)
    except OSError as e:
        raise RunDirError(write_error_line(e, LOG_NAME)) from None
    summary = summarize(
        scn,
        result.times,
        result.positions,
        result.targets,
        "simulate",
        result.headings,
        result.velocities[:-1],
    )
    engine = scn.world_engine
    summary["world"] = {"engine": engine, "engine_collisions": result.plant_collisions}
    summary["judged_by"] = "plant"  # the in-process plant's own bodies, every tick
    summary |= swarm.plant.guard.counts.figures()
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["log"] = LOG_NAME
    try:
        return update_summary(out_dir, **summary)
    except OSError as e:
        raise RunDirError(write_error_line(e, SUMMARY_NAME)) from None


class Interrupted(BaseException):
    """SIGINT or SIGTERM ended an in-process run (``interruptible``); ``signum`` says which.
    A BaseException, as KeyboardInterrupt: no ``except Exception`` on the way swallows it."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signum}")
        self.signum = signum


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT and SIGTERM raise ``Interrupted`` in the block (main thread only), as Ctrl-C
    stops ``fincoop run``: also when this process was started with SIGINT ignored (a
    background job of a shell script, where Python installs no KeyboardInterrupt)."""

    def handler(signum: int, _frame: object) -> None:
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _settling_rows(summary: dict[str, Any], num) -> list[tuple[str, str]]:
    """The run table's settling rows (docs/summary.md): the last entry into the band (the
    settling time), the first one and the exits between, the physical bound and the ratio;
    the paper's Lemma 2 bound named for what it is."""
    band = summary.get("settling") or {}
    exits = band.get("band_exits_s") or []
    more = (band.get("band_exit_count") or 0) - len(exits)
    left = ", ".join(f"{t:.2f}" for t in exits[:5]) + (" …" if len(exits) > 5 or more > 0 else "")
    rows = [
        ("settled at (last entry into the band)", num(summary.get("settling_time_s"), "{:.2f} s")),
        (
            "first in the band / left it at",
            f"{num(band.get('first_in_band_s'), '{:.2f} s')} / {left + ' s' if exits else 'never'}",
        ),
    ]
    if summary.get("settle_bound_s") is not None:
        bound, ratio = num(summary["settle_bound_s"], "{:.2f} s"), num(summary.get("settle_ratio"), "{:.2f}x")
        rows.append(("settle bound (straight line at max speed) / ratio", f"{bound} / {ratio}"))
    rows.append(
        (
            "Lemma 2 bound (the paper's; no bodies, no limits)",
            num(summary.get("lemma2_bound_s"), "{:.2f} s"),
        )
    )
    return rows


def _fault_rows(summary: dict[str, Any], faults: dict | None) -> list[tuple[str, str]]:
    """What a fault did to the run: the command lead the run planned with, the world's
    stopped and held commands, the late states; shown with --fault, or when not zero."""
    rows = []
    lead = faults.get("command_lead_ticks") if faults else None
    if isinstance(lead, int) and lead > 0:
        rate = summary.get("ticks", 0) / summary["duration_s"] if summary.get("duration_s") else None
        secs = f" ({lead / rate:.2f} s)" if rate else ""
        rows.append(("command lead (commands planned ahead)", f"{lead} ticks{secs}"))
    world = summary.get("world") if isinstance(summary.get("world"), dict) else {}
    stopped, held = world.get("stopped"), world.get("held")
    if isinstance(stopped, int) and (faults or stopped or held):
        rows.append(("world: commands stopped / held (robot-ticks)", f"{stopped} / {held}"))
    late = summary.get("late_states")
    if isinstance(late, int) and (faults or late):
        rows.append(("late states (robot-ticks)", str(late)))
    return rows


def summary_table(summary: dict[str, Any]):
    """A rich Table of the headline numbers of a summary."""
    from rich.table import Table

    def num(v, fmt="{:.3g}"):
        return "—" if v is None else fmt.format(v)

    te, ce = summary.get("tracking_error", {}), summary.get("consensus_error", {})
    faults = summary.get("faults") if isinstance(summary.get("faults"), dict) else None
    specs = [str(f) for f in faults.get("specs", [])] if faults else []
    how = "; ".join([str(summary.get("mode")), *(f"fault {f}" for f in specs)])
    table = Table(title=f"{summary.get('scenario')} ({how})", show_header=False)
    table.add_column("metric", style="bold")
    table.add_column("value", justify="right")
    verdict = summary.get("verdict")
    rows = []
    if verdict is not None:
        style = {"clean": "green", "degraded": "yellow", "failed": "bold red"}.get(verdict, "")
        rows.append(("verdict", f"[{style}]{verdict}[/]" if style else str(verdict)))
        for why in summary.get("verdict_reasons", [])[:6]:
            rows.append(("", why))
    rows += [
        ("robots", str(summary.get("robots"))),
        ("simulated time", num(summary.get("duration_s"), "{:.2f} s")),
        ("ticks", str(summary.get("ticks"))),
        *_settling_rows(summary, num),
        (
            "tracking error final / max after settling",
            f"{num(te.get('final'))} / {num(te.get('max_after_settling'))} m",
        ),
        (
            "consensus error final / max after settling",
            f"{num(ce.get('final'))} / {num(ce.get('max_after_settling'))} m",
        ),
        ("min clearance (robot-obstacle)", num(summary.get("min_clearance"), "{:.4f} m")),
        ("min separation (robot-robot)", num(summary.get("min_separation"), "{:.4f} m")),
        # "collisions" counts robot-ticks inside an obstacle; robot contacts are counted apart
        ("obstacle contacts (robot-ticks)", str(summary.get("collisions"))),
    ]
    contacts = summary.get("contacts")
    if isinstance(contacts, dict):
        rows.append(("robot-robot contacts (robot-ticks)", str(contacts.get("robot_robot"))))
    if "latency_ms" in summary:
        lat = summary["latency_ms"]
        rows.append(("latency p50 / p99", f"{num(lat.get('p50'))} / {num(lat.get('p99'))} ms"))
        rows.append(("missed ticks", str(summary.get("missed_ticks"))))
    rows += _fault_rows(summary, faults)
    if "messages" in summary:
        m = summary["messages"]
        rows.append(
            (
                "messages published / received / rejected",
                f"{m.get('published')} / {m.get('received')} / {m.get('rejected')}",
            )
        )
    for r in rows:
        table.add_row(*r)
    return table
