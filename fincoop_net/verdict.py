"""summary.json's verdict (docs/summary.md, "Verdict"): ``completed``, ``verdict`` and
``verdict_reasons``, derived from the summary's own keys every time a writer adds to it
(``summary.update_summary``). Pure: a mapping in, three keys out."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def judge_run(s: Mapping[str, Any]) -> dict[str, Any]:
    """``completed``, ``verdict`` and ``verdict_reasons`` of a summary's keys (docs/summary.md,
    "Verdict"). ``completed``: the run reached its end (``stop_reason`` "done"; ``simulate``
    has none) and every planned tick is recorded (``recorded_ticks`` = ``planned_ticks`` + 1)
    and, when a world judged it, judged. ``failed``: it did not reach its end, or a body
    touched an obstacle, another body or the wall, or left the workspace. ``degraded``: it
    did, but the record or the run is not what was planned (ticks unrecorded, robot-ticks
    without their state, commands the plant clamped or refused, a role blind for a while).
    ``clean``: none of these."""
    failed: list[str] = []
    degraded: list[str] = []
    # simulate has no stop reason (it ran every tick or wrote no summary); a run without one
    # was never summarised by its monitor (a partial summary)
    stop = s.get("stop_reason", "done" if s.get("mode") == "simulate" else None)
    if stop != "done":
        failed.append(f"the run did not reach its end: {stop or 'its monitor wrote no summary'}")
    planned = s.get("planned_ticks")
    ticks = s.get("ticks")
    recorded = s.get("recorded_ticks", None if ticks is None else ticks + 1)
    all_recorded = True
    if isinstance(planned, int) and isinstance(recorded, int):
        if recorded < planned + 1 or (isinstance(ticks, int) and ticks < planned):
            all_recorded = False
            degraded.append(f"{planned + 1 - min(recorded, planned + 1)} of {planned + 1} ticks not recorded")
        judged = s.get("judged_ticks")
        if s.get("judged_by") == "world" and isinstance(judged, int) and judged < planned:
            all_recorded = False
            degraded.append(f"the world judged ticks 0..{judged} of 0..{planned}")
    contacts = s.get("contacts")
    touched = {}
    if isinstance(contacts, Mapping):
        touched = {k: v for k, v in sorted(contacts.items()) if isinstance(v, int) and v > 0}
    if touched:
        failed.append("contacts: " + ", ".join(f"{v} robot-ticks {k}" for k, v in touched.items()))
    elif (s.get("collisions") or 0) > 0:
        failed.append(f"{s['collisions']} robot-ticks with a clearance < 0")
    if (s.get("outside_workspace") or 0) > 0:
        failed.append(f"{s['outside_workspace']} robot-ticks with a body outside the workspace")
    for key, what in (("commands_clamped", "clamped"), ("commands_refused", "refused")):
        c = s.get(key)
        if isinstance(c, Mapping) and c.get("total"):
            why = ", ".join(f"{n} {r}" for r, n in c.get("by_reason", {}).items())
            robots = ", ".join(f"robot {i}: {n}" for i, n in c.get("by_robot", {}).items())
            degraded.append(f"{c['total']} commands {what} by the plant ({why}; {robots})")
    if (s.get("missing_in_records") or 0) > 0:
        degraded.append(f"{s['missing_in_records']} robot-ticks recorded without the robot's state")
    blind = _blind(s)
    degraded += blind
    completed = stop == "done" and all_recorded
    verdict = "failed" if failed else "degraded" if degraded else "clean"
    return {"completed": completed, "verdict": verdict, "verdict_reasons": failed + degraded}


def _blind(s: Mapping[str, Any]) -> list[str]:
    """The roles that were blind for part of the run, as the summary's counters tell."""
    out = []
    if (s.get("missed_ticks") or 0) > 0:
        out.append(f"{s['missed_ticks']} robot-ticks a robot did not act on")
    w = s.get("world")
    if isinstance(w, Mapping) and (w.get("stopped") or 0) > 0:
        out.append(f"{w['stopped']} robot-ticks the world stopped a body (no command in time)")
    msgs = s.get("messages")
    robots = s.get("robots")
    if isinstance(msgs, Mapping) and isinstance(robots, int):
        reporting = msgs.get("robots_reporting")
        if isinstance(reporting, int) and reporting < robots:
            out.append(f"{robots - reporting} of {robots} robots sent no final counters")
    missing = s.get("world_counters_missing")
    if isinstance(missing, str):
        out.append(missing)
    if s.get("judged_by") == "records" and (isinstance(w, Mapping) and "published" in w or missing):
        out.append("the world's judgement did not reach the monitor: judged from the records")
    return out
