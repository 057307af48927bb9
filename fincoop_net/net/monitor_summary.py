"""The monitor's summary.json keys (docs/summary.md): built at the end from its recorder's
figures, the counters it heard from every role and the world's judgement. The launcher and
``summary.update_summary`` add to it; the verdict is derived there."""

from __future__ import annotations

from typing import Any

from fincoop_net.net import messages as m
from fincoop_net.net.recorder import Recorder
from fincoop_net.summary import missed_ticks


def run_summary(mon: Any, reason: str, launched_at: float | None) -> dict | None:
    """The keys of a run recorded by ``mon`` (the monitor: its recorder ``rec`` and what it
    heard), or None when nothing was recorded. No figure from a held position: only the
    records that hold every robot's state (``Recorder.recorded``), at times k / rate as
    simulate computes them."""
    rec: Recorder = mon.rec
    s = rec.figures.result()
    if s is None:
        return None
    if mon.world_stats is not None:
        s["world"] = mon.world_stats
    elif rec.with_world:  # never silently absent: the verdict names it (verdict._blind)
        s["world_counters_missing"] = (
            f"the world's final counters did not reach the monitor in the {mon.end_wait_s:.1f} s "
            f"it waited after the stop ({reason[:120]})"
        )
    # the log's records, complete or not (recorded_ticks_complete counts the others)
    s["ticks"] = int(rec.last_k)
    s["recorded_ticks"] = int(rec.records)
    s["swarm"] = mon.swarm
    s["stop_reason"] = reason  # ``completed`` and the verdict: verdict.judge_run
    s["judged_by"] = "records"  # unless the world's judgement came (below)
    if mon.judge is not None:
        s |= judgement_keys(mon.judge)
    s["processes"] = _processes(mon)
    s["messages"] = _messages(mon)
    s["robot_stats"] = {
        str(i): {
            "pid": st.pid,
            "published": st.published,
            "received": st.received,
            "rejected": st.rejected,
            "skipped_ticks": st.skipped,
            "cpu_s": st.cpu_s,
            "per_sender": st.per_sender,
        }
        for i, st in sorted(mon.stats.items())
    }
    rec.account(min(rec.K, rec.next_k - 1))
    # In lockstep the same number is the time one step round takes, not a deadline.
    s["latency_ms" if rec.mode == "realtime" else "step_latency_ms"] = rec.lat_ms.figures()
    s["recorded_ticks_complete"] = int(rec.complete_records)
    s["monitor_held_peak"] = dict(rec.peak_held)  # entries of its per-tick maps, at most
    if rec.mode == "realtime":
        # a tick a robot did not act on (its own count) is not a state that came late
        skipped = {i: st.skipped for i, st in mon.stats.items()}
        s["missed_ticks"] = missed_ticks(skipped, rec.lost_by_robot, rec.n)
        s["late_states"] = rec.late_states
        s["lost_states"] = sum(rec.lost_by_robot.values())
        s["missing_in_records"] = int(rec.missing_total)
    if mon.probe.rtts.samples:
        r = mon.probe.rtts.figures()
        s["zenoh_rtt_ms"] = {"p50": r["p50"], "p99": r["p99"], "samples": r["samples"]}
    if launched_at is not None and rec.sent0 is not None:
        s["startup_s"] = rec.sent0 - launched_at
    return s


def _processes(mon: Any) -> dict[str, int]:
    """{role: pid}: the launcher's, the clock's (from its stop), the world's (its counters),
    each robot's (as it reported it)."""
    procs = dict(mon.processes)
    if mon.stop is not None and mon.stop.pid is not None:
        procs["clock"] = mon.stop.pid
    if mon.world_pid is not None:
        procs["world"] = mon.world_pid
    for i in sorted(mon.pids):
        procs[f"robot/{i}"] = mon.pids[i]
    return procs


def _messages(mon: Any) -> dict[str, Any]:
    """Messages published, received and rejected over every process that reported."""
    stats, stop = mon.stats, mon.stop
    pub = sum(st.published for st in stats.values())
    rec = mon.received + sum(st.received for st in stats.values())
    rej = mon.rejected + sum(st.rejected for st in stats.values())
    if stop is not None:
        pub += stop.published or 0
        rec += stop.received or 0
        rej += stop.rejected or 0
    by = {"monitor": mon.rejected}
    if stop is not None and stop.rejected is not None:
        by["clock"] = stop.rejected
    w = mon.world_stats or {}
    if all(type(w.get(k)) is int for k in ("published", "received", "rejected")):
        pub, rec, rej = pub + w["published"], rec + w["received"], rej + w["rejected"]
        by["world"] = w["rejected"]
    by |= {f"robot/{i}": st.rejected for i, st in sorted(stats.items())}
    return {
        "published": pub,
        "received": rec,
        "rejected": rej,
        "rejected_by": by,
        "monitor_rejected_reasons": dict(mon.rejects.by_reason),
        "robots_reporting": len(stats),
    }


def judgement_keys(j: m.JudgeMsg) -> dict:
    """summary.json's keys of the world's judgement: contacts, clearance, separation and
    speeds of its own bodies (they replace the figures of the records), and the commands its
    guard clamped and refused."""
    out = {
        "judged_by": "world",
        "judged_ticks": j.k,
        "contacts": dict(zip(("robot_obstacle", "robot_robot", "wall"), j.contacts, strict=True)),
        "outside_workspace": j.outside,
        "collisions": j.collisions,
    }
    if j.min_clearance is not None:
        out["min_clearance"] = j.min_clearance
    if j.min_separation is not None:
        out["min_separation"] = j.min_separation
    for name in ("peak_speed", "peak_turn_rate"):
        if getattr(j, name) is not None:
            out[name] = getattr(j, name)
    for name, by_reason, by_robot in (
        ("clamped", j.clamped, j.clamped_by),
        ("refused", j.refused, j.refused_by),
    ):
        out[f"commands_{name}"] = {
            "total": sum(by_reason.values()),
            "by_reason": dict(sorted(by_reason.items())),
            "by_robot": {str(i): n for i, n in sorted(by_robot.items())},
        }
    return out
