"""The monitor's recorder and a resumed monitor's gap, without a network (net/recorder.py,
net/gaps.py): a run log taken over record for record, and the ticks nobody recorded
written as one monitor_gap event, their records absent."""

from __future__ import annotations

import logging

from fincoop_net.net import messages as m
from fincoop_net.net.gaps import Gaps
from fincoop_net.net.recorder import Recorder
from fincoop_net.rundata import load_run
from fincoop_net.rundir import simulate_to_dir
from fincoop_net.runlog import LOG_NAME, RunLogWriter, read_log
from fincoop_net.scenario import load, with_overrides

SW = "paper-ring5"


def _states(scn, k: int, res) -> dict[int, m.StateMsg]:
    """Every robot's state of tick k, at the positions a simulation reached."""
    pos = [tuple(p) for p in res["final_positions"]]
    return {i: m.StateMsg(SW, i, k, k * scn.dt, pos[i], (0.0, 0.0), pos[i]) for i in range(scn.n)}


def test_a_resumed_recorder_takes_over_the_log_and_writes_its_gap(tmp_path):
    scn = with_overrides(load(SW), duration=3.0)  # K = 300; the old monitor recorded 0..100
    short = with_overrides(load(SW), duration=1.0)
    s = simulate_to_dir(short, tmp_path)
    old = load_run(tmp_path / LOG_NAME, held=True)
    assert old.k_count == 101
    with RunLogWriter(tmp_path / LOG_NAME, append=True) as writer:
        rec = Recorder(scn, "lockstep", writer, window=3, lead=0)
        gaps = Gaps(rec, logging.getLogger("t"))
        gaps.take_over(old)
        assert (rec.next_k, rec.records, rec.last_k) == (101, 101, 100)
        assert rec.complete_records == 101  # simulate's records hold every robot
        gaps.arm(last_write=None)
        assert not gaps.closes(final=False)  # nothing heard yet: the gap stays open
        for k in (150, 151, 152):  # the new monitor hears from tick 150 on
            rec.states[k] = _states(scn, k, s)
        rec.newest_k = 152
        assert gaps.closes(final=False) and gaps.gap is None
        assert gaps.closes(final=False)  # closed: nothing more to write
        assert rec.next_k == 150
        rec.flush()
        assert rec.next_k == 152  # 150 and 151 are complete (their next tick's states are in)
    recs = read_log(tmp_path / LOG_NAME).records
    gap = [r["detail"] for r in recs if r["kind"] == "event" and r["event"] == "monitor_gap"]
    assert gap == [{"from_k": 101, "to_k": 150, "lost_ticks": 49, "from_t": 1.0, "to_t": 1.5, "down_s": None}]
    ticks = [r["k"] for r in recs if r["kind"] == "tick"]
    assert ticks == [*range(101), 150, 151]  # the gap's records are absent, not invented
    assert rec.records == 103
