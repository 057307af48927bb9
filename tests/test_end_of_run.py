"""The end of a run judges only on data that arrived: what a shaper holds is delivered, the
monitor waits for states in flight, no figure comes from a missing robot-tick, and a tick a
robot did not act on is counted apart from a state that came late."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from fincoop_net.net.faults.shaper import LinkShaper, Shape
from fincoop_net.summary import arrival_figures, complete_rows, missed_ticks

SW = "paper-ring5"


def _reset_close(c: socket.socket) -> None:
    c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    c.close()  # an RST, as a process that exits with unread input sends


@pytest.mark.parametrize("how", ["reset", "close"])
@pytest.mark.realtime
def test_shaper_delivers_its_delay_queue_when_the_sender_resets_or_the_shaper_closes(how, sink):
    delay = 1.0  # long enough that the bytes are still held when the reset or the close comes
    sh = LinkShaper(upstream=("127.0.0.1", sink.port), up=Shape(delay_s=delay), name="t")
    try:
        c = socket.create_connection(sh.address, timeout=2)
        data = bytes(range(256)) * 40
        c.sendall(data)
        # Wait until the shaper has read every byte: bytes still in the kernel's buffer are
        # not in its queue (a reset discards them; a close right after the send raced them).
        deadline = time.monotonic() + 10
        while sh.stats()["up"]["bytes_in"] < len(data) and time.monotonic() < deadline:
            time.sleep(0.005)
        assert sh.stats()["up"]["bytes_in"] == len(data)
        assert sink.received() == b"", "delivered before its delay: the test thread stalled"
        if how == "reset":
            _reset_close(c)
        else:
            sh.close()  # returns once the shaper is done: nothing it did not send comes later
            c.close()
        deadline = time.monotonic() + delay + 5  # for the sink's thread to read what was sent
        while len(sink.received()) < len(data) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        sh.close()
    assert sink.received() == data


def test_summary_figures_separate_late_lost_and_not_acted():
    # robot 0's state 2 never came, robot 1's state 2 came 30 ms after its tick (dt 10 ms)
    sent = {0: 0.0, 1: 1.0}
    arrival = {(0, 1): 0.005, (1, 1): 0.006, (1, 2): 1.03}
    f = arrival_figures(arrival, sent, 2, 2, 0.01)
    assert f["late_states"] == 1 and f["lost_states"] == 1 and f["lost_by_robot"] == {0: 1}
    # robot 0 reported that it acted on every tick: it missed none; robot 1 died unreported
    assert missed_ticks({0: 0}, {0: 1, 1: 4}, 2) == 4
    assert list(complete_rows([[], [1], [], [0, 1]])) == [0, 2]


@pytest.mark.net
@pytest.mark.realtime
def test_delay_200ms_run_summary_is_what_its_record_says(tmp_path):
    """The summary of a run whose states are all late is computed from what arrived: its
    final tracking error is the error of the last record (every robot's pose and state in
    it), not of positions held at the stop. (With the plant boundary a command reaches the
    body 400 ms after its pose: the robots plan that far ahead, docs/plant.md.)"""
    from fincoop_net.rundata import error_series, load_run

    out = tmp_path / "run"
    K = 400  # 4 s at 100 Hz: the summary is checked against the record, no settling needed
    argv = [sys.executable, "-m", "fincoop_net", "run", SW, "--mode", "realtime", "--duration", str(K / 100)]
    argv += ["--fault", "delay=200ms", "--out", str(out), "--no-plot", "--no-progress"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    run = load_run(out)
    last = error_series(run).tracking[-1]
    print("run:", s["tracking_error"], s["settling_time_s"], "record:", last)
    assert s["messages"]["robots_reporting"] == 5 and len(s["robot_stats"]) == 5
    # the states in flight at the stop were waited for: the last record is whole (one earlier
    # may miss a state a busy machine delivered later than the monitor's record window)
    from fincoop_net.runlog import read_log

    recs = [r for r in read_log(out / "run.fclog").records if r.get("kind") == "tick"]
    assert len(recs) == K + 1 and recs[-1]["k"] == K and not recs[-1].get("missing"), recs[-1]
    # a robot sends no state for a tick it skipped: the records miss those, and few besides
    # (a sent state is waited for a window, 0.5 s, before its record goes out without it)
    assert 0 <= s["missing_in_records"] - s["missed_ticks"] < 0.05 * 5 * K, s
    assert s["ticks"] == K and np.isfinite(run.positions[-1]).all()
    assert abs(s["tracking_error"]["final"] - last) < 1e-9
    # the robots plan each command for the tick it reaches the plant by (a command lead)
    from fincoop_net.net.launcher import command_lead_ticks
    from fincoop_net.scenario import load

    assert load(str(out / "scenario.toml")).command_lead_ticks == command_lead_ticks(0.2, 100.0)
    assert s["contacts"] == {"robot_obstacle": 0, "robot_robot": 0, "wall": 0}
    # every state was late (200 ms > dt) but in the first ~0.45 s, while the delay and the
    # command lead fill up (222 of 2000 on time in a quiet run), or never sent (a skipped tick)
    assert s["late_states"] + s["lost_states"] > 5 * (K - 60)
    assert s["missed_ticks"] == sum(st["skipped_ticks"] for st in s["robot_stats"].values())
    # A robot skips a tick when the host wakes it too late for it (0 on a quiet host; 11-28 %
    # of robot-ticks beside other runs, load 5-13 on 2 cores, at 7 % CPU per robot): the bound
    # is test_runtime's for stall episodes. One that waited on its delayed neighbours would skip most.
    assert s["missed_ticks"] < 0.35 * 5 * K
    assert s["messages"]["published"] > 5 * K  # the robots' states count, not the clock's alone


def test_summary_writer_is_atomic_and_nan_safe(tmp_path, monkeypatch):
    import os

    from fincoop_net.summary import read_summary, update_summary, write_summary

    write_summary(tmp_path, {"a": float("nan"), "b": [np.float64(np.inf), np.int64(3)]})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"a": None, "b": [None, 3]}
    real_fsync = os.fsync

    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError):
        update_summary(tmp_path, c=1)
    monkeypatch.setattr(os, "fsync", real_fsync)
    # the old file is whole, and no temporary file is left behind
    assert read_summary(tmp_path) == {"a": None, "b": [None, 3]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
