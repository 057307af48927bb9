"""summary.SummaryStream and summary.Quantiles: the figures of summarize and percentiles, in
memory that does not grow with the run (the monitor's summary of a long run)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincoop_net.scenario import resolve
from fincoop_net.sim import simulate
from fincoop_net.summary import Quantiles, SummaryStream, percentiles, summarize


def _close(a, b) -> None:
    """Equal, floats to within a few ulps (the rms is summed in another order)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _close(a[k], b[k])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _close(x, y)
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15) or (math.isinf(a) and a == b)
    else:
        assert a == b


@pytest.mark.parametrize(
    ("name", "duration", "settles"),
    [("paper-ring5", 3.0, False), ("unicycle-ring5", 3.0, False), ("paper-points5", 3.0, False),
     ("formation-square4", 7.0, True)],  # settles at 5.2 s: the settling figures are compared too
)  # fmt: skip
def test_stream_gives_the_summary_of_summarize(name, duration, settles):
    scn = resolve(name, duration=duration)
    r = simulate(scn)
    keep = np.arange(len(r.times))
    keep = keep[keep % 7 != 3]  # rows left out (incomplete records): the stream never sees them
    pos, heads, cmds = r.positions[keep], r.headings[keep], r.velocities[keep]
    times, targets = r.times[keep], r.targets[keep]
    want = summarize(scn, times, pos, targets, "realtime", heads, cmds[:-1])
    stream = SummaryStream(scn, "realtime")
    stream.CHUNK = 50  # several blocks, and a settling that starts inside one
    for i in range(len(times)):
        stream.add(times[i], pos[i], targets[i], heads[i], cmds[i])
    got = stream.result()
    _close(got, want)
    assert (want["settling_time_s"] is not None) == settles
    if settles:
        assert times[0] < want["settling_time_s"] < times[-1]


def test_stream_without_headings_has_no_command_figures():
    scn = resolve("paper-ring5", duration=1.0)
    r = simulate(scn)
    want = summarize(scn, r.times, r.positions, r.targets, "lockstep")
    stream = SummaryStream(scn, "lockstep")
    assert stream.result() is None
    for i in range(len(r.times)):
        stream.add(r.times[i], r.positions[i], r.targets[i])
    _close(stream.result(), want)
    assert "peak_speed" not in want


def test_quantiles_follow_np_percentile():
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.lognormal(1.0, 1.0, 5000), [0.0, -2.5, 1e4]])
    q = Quantiles()
    q.extend(values.tolist())
    got, want = q.figures(), percentiles(values.tolist())
    assert got["samples"] == want["samples"] and got["max"] == want["max"]
    assert got["mean"] == pytest.approx(want["mean"], rel=1e-12)
    for p in ("p50", "p99"):
        assert got[p] == pytest.approx(want[p], rel=Quantiles.REL)
    one = Quantiles()
    one.add(2.5)
    assert one.figures()["p50"] == one.figures()["p99"] == 2.5  # clamped to what was seen
    assert Quantiles().figures() == percentiles([])
    assert q.counts.nbytes == Quantiles().counts.nbytes  # bins fixed at the start, not samples
