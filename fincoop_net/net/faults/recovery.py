"""``recovery_report``: detection, rejoin and re-convergence times of a run's faults, measured
from its run log (docs/faults.md).
"""

from __future__ import annotations

import numpy as np


def _subject(target: str) -> tuple[str, str] | None:
    """The liveliness (role, id) a fault's target owns: robot/3 and access/3 -> ("robot", "3")."""
    if target.startswith(("robot/", "access/")):
        return ("robot", target.split("/", 1)[1])
    if target in ("clock", "monitor"):
        return (target, "0")
    return None  # an edge: no process goes away


REJOIN_TRACK = 0.01  # back on the no-fault run: tracking error within this of simulate's ...
REJOIN_CONS = 0.05  # ... and consensus error below this, for the rest of the run


def on_track_series(run, scn) -> np.ndarray:
    """Per record of a loaded run (``rundata.load_run(..., held=True)``): is the swarm on the
    no-fault run there -- tracking error within REJOIN_TRACK of ``simulate``'s at the same
    tick and consensus error below REJOIN_CONS (a held state counts, as recorded)."""
    from fincoop_net.core import arrival, metrics
    from fincoop_net.sim import simulate

    pos = run.held_positions.reshape(run.k_count, scn.n, 2)
    offsets = arrival.offsets_at(scn, run.ks.astype(float) / scn.rate)
    e_t = metrics.tracking_error(pos, offsets, run.targets)
    e_c = metrics.consensus_error(pos, offsets)
    ref = simulate(scn)
    ks = np.clip(run.ks.astype(int), 0, len(ref.targets) - 1)
    e_ref = ref.tracking_error[ks]
    return (np.abs(e_t - e_ref) <= REJOIN_TRACK) & (e_c < REJOIN_CONS)


def recovery_report(run_dir, scn) -> list[dict]:
    """Recovery of a run with faults, from its run log (and ``simulate`` of the same
    scenario as the no-fault reference; docs/faults.md). One entry per fault record, with
    where it applies:

    - ``detected_s``: wall time from the fault to the monitor hearing the process's
      liveliness token go (kill, pause, reset or cut of a robot's link, restart);
    - ``back_s``: from the fault to the token coming back (restart, resume, heal, reset);
    - ``reconverged_s``: simulated time from the fault until the swarm is back on the
      no-fault run for the rest of the run: tracking error within REJOIN_TRACK of
      simulate's at the same tick and consensus error below REJOIN_CONS; None if never;
    - ``lost_ticks``, ``down_s``: a monitor restart's gap (its ``monitor_gap`` event)."""
    from fincoop_net.rundata import load_run

    run = load_run(run_dir, held=True)  # the one log reader: ticks by k, events with their wall
    events = run.events
    ts = run.times
    on_track = on_track_series(run, scn)
    tokens = [
        (float(e.get("wall", 0.0)), e["event"], (e["detail"].get("role"), str(e["detail"].get("id"))))
        for e in events
        if e["event"] in ("joined", "left") and isinstance(e.get("detail"), dict)
    ]
    gaps = [e["detail"] for e in events if e["event"] == "monitor_gap"]
    out = []
    for f in (e for e in events if e["event"] == "fault" and isinstance(e.get("detail"), dict)):
        d = f["detail"]
        action, target, wall = d.get("action"), d.get("target", ""), float(d.get("wall", f.get("wall", 0)))
        entry = {"fault": d.get("fault"), "action": action, "target": target, "t": round(float(f["t"]), 3)}
        who = _subject(target)

        def after(kind: str, who=who, wall=wall) -> float | None:
            later = [w - wall for w, ev, sub in tokens if ev == kind and sub == who and w >= wall - 0.05]
            return round(min(later), 3) if later else None

        if who is not None and action in ("kill", "pause", "cut", "restart", "reset"):
            entry["detected_s"] = after("left")
        if who is not None and action in ("restart", "resume", "heal", "reset"):
            entry["back_s"] = after("joined")
        if action in ("restart", "resume", "heal", "reset") and len(ts):
            i0 = int(np.searchsorted(ts, float(f["t"])))
            bad = np.flatnonzero(~on_track[i0:])
            if i0 >= len(ts) or not on_track[-1]:
                entry["reconverged_s"] = None
            else:
                i1 = i0 if len(bad) == 0 else i0 + int(bad[-1]) + 1
                entry["reconverged_s"] = round(max(0.0, float(ts[i1] - f["t"])), 3)
        if target == "monitor" and action == "restart" and gaps:
            g = gaps.pop(0)
            entry["lost_ticks"] = g.get("lost_ticks")
            entry["down_s"] = None if g.get("down_s") is None else round(float(g["down_s"]), 3)
        out.append(entry)
    return out
