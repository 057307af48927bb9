"""Tests of the crash-safe run log (fincoop_net/runlog.py, docs/runlog.md)."""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import sys
import textwrap
import uuid
import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest
from helpers import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fincoop_net.runlog import (
    FRAME_HEADER_BYTES,
    LOG_NAME,
    MAGIC,
    MAX_RECORD_BYTES,
    SYNC,
    LogRead,
    RunLogError,
    RunLogWriter,
    find_log,
    iter_log,
    parse_log,
    read_log,
    to_plain,
)

HEADER = {"mode": "simulate", "swarm": "paper-ring5", "scenario": {"name": "paper-ring5"}, "params": {}}


def tick(k: int, n: int = 3) -> dict:
    return {
        "kind": "tick",
        "k": k,
        "t": k * 0.01,
        "target": [0.5 * k, -0.25 * k],
        "target_vel": [0.5, -0.25],
        "pos": [[i + 0.1 * k, -i - 0.2 * k] for i in range(n)],
        "vel": [[0.1, -0.2]] * n,
    }


def write_log(path: Path, records: list[dict], header: dict = HEADER) -> tuple[bytes, list[int]]:
    """Write a log; return its bytes and the file size after the header and after each record.

    The sizes are taken from the file system after each write, so they also check the
    writer's flush-per-record promise.
    """
    ends = []
    with RunLogWriter(path, header) as w:
        ends.append(path.stat().st_size)
        for r in records:
            w.write(r)
            ends.append(path.stat().st_size)
    return path.read_bytes(), ends


def full_header(header: dict = HEADER) -> dict:
    return {"kind": "header", "format": "fincoop-runlog", "version": 1, **header}


def is_subsequence(got: list, written: list) -> bool:
    it = iter(written)
    return all(any(g == w for w in it) for g in got)


# --------------------------------------------------------------------------- round trip


def test_round_trip_with_numpy_values(tmp_path: Path) -> None:
    path = tmp_path / LOG_NAME
    pos = np.arange(10, dtype=np.float64).reshape(5, 2) / 3.0
    records = [
        {"kind": "tick", "k": np.int64(7), "t": np.float32(0.5), "pos": pos, "vel": (1.0, 2.0)},
        {
            "kind": "event",
            "t": 0.5,
            "event": "robot_left",
            "detail": {"id": np.int32(3), "ok": np.bool_(True)},
        },
        {"kind": "end", "t": 1.0, "ticks": 100, "reason": "duration reached"},
    ]
    write_log(path, records, {**HEADER, "gain": np.float64(2.0)})
    got = read_log(path)
    assert got.header == full_header({**HEADER, "gain": 2.0})
    assert got.records[0] == {"kind": "tick", "k": 7, "t": 0.5, "pos": pos.tolist(), "vel": [1.0, 2.0]}
    assert type(got.records[0]["k"]) is int
    assert got.records[1]["detail"] == {"id": 3, "ok": True}
    assert got.records[2] == records[2]
    assert got.clean and got.end == records[2]
    assert (got.skipped_records, got.skipped_bytes, got.truncated_tail, got.problems) == (0, 0, False, [])
    # iter_log yields the header first, then the same records
    assert list(iter_log(path)) == [got.header, *got.records]
    # find_log accepts the run directory and the file itself
    assert find_log(tmp_path) == path and find_log(path) == path


def test_to_plain_rejects_unknown_values_naming_where() -> None:
    assert to_plain({"a": (np.float32(1.5), [np.int8(2)])}) == {"a": [1.5, [2]]}
    with pytest.raises(TypeError, match=r"record\.detail\.when"):
        to_plain({"detail": {"when": object()}})
    with pytest.raises(TypeError, match="dtype"):
        to_plain({"x": np.array(["a", "b"])})


# --------------------------------------------------------------------------- writer rules


def test_writer_never_overwrites(tmp_path: Path) -> None:
    path = tmp_path / LOG_NAME
    path.write_bytes(b"precious")
    with pytest.raises(RunLogError, match=re.escape(str(path))):
        RunLogWriter(path, HEADER)
    assert path.read_bytes() == b"precious"


def test_writer_rejects_bad_records_without_writing(tmp_path: Path) -> None:
    path = tmp_path / LOG_NAME
    with RunLogWriter(path, HEADER) as w:
        size = path.stat().st_size
        with pytest.raises(ValueError, match="cap"):
            w.write({"kind": "blob", "data": b"\0" * (MAX_RECORD_BYTES + 1)})
        with pytest.raises(TypeError):
            w.write([1, 2])  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="kind"):
            w.write({"t": 1.0})
        with pytest.raises(ValueError, match="header"):
            w.write({"kind": "header"})
        assert path.stat().st_size == size
        w.write(tick(0))
    with pytest.raises(ValueError, match="closed"):
        w.write(tick(1))
    assert read_log(path).records == [tick(0)]
    with pytest.raises(ValueError, match="reserved"):
        RunLogWriter(tmp_path / "other.fclog", {"version": 2})
    assert not (tmp_path / "other.fclog").exists()


def test_append_resumes_an_existing_log(tmp_path: Path) -> None:
    path = tmp_path / LOG_NAME
    write_log(path, [tick(0), tick(1)])
    with RunLogWriter(path, append=True) as w:
        assert (w.resumed_records, w.resumed_last, w.resumed_tail_torn) == (3, tick(1), False)
        w.write(tick(2))
    got = read_log(path)
    assert got.clean and got.records == [tick(0), tick(1), tick(2)]
    with pytest.raises(ValueError, match="append"):
        RunLogWriter(path, HEADER, append=True)
    other = tmp_path / "notes.txt"
    other.write_text("hello\n")
    with pytest.raises(RunLogError, match=re.escape(str(other))):
        RunLogWriter(other, append=True)
    assert other.read_text() == "hello\n"


def test_append_after_torn_tail_keeps_later_records(tmp_path: Path) -> None:
    path = tmp_path / LOG_NAME
    data, ends = write_log(path, [tick(0), tick(1), tick(2)])
    os.truncate(path, ends[2] + 7)  # the writer died inside tick(2)
    with RunLogWriter(path, append=True) as w:
        assert w.resumed_tail_torn and w.resumed_last == tick(1)
        w.write(tick(3))
    got = read_log(path)
    assert got.records == [tick(0), tick(1), tick(3)]
    assert got.skipped_records == 1 and got.skipped_bytes == 7 and not got.truncated_tail


# --------------------------------------------------------------------------- reader errors


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "no such file"),
        (b"", "empty"),
        (b"name = 'paper-ring5'\n", "not a fincoop run log"),
        (MAGIC[:5], "truncated inside the file magic"),
        (MAGIC[:-1] + b"\x07" + b"\0" * 20, "framing version 7"),
    ],
)
def test_non_logs_raise_one_line_error_naming_path(
    tmp_path: Path, content: bytes | None, message: str
) -> None:
    path = tmp_path / "thing.fclog"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(RunLogError, match=message) as err:
        read_log(path)
    assert isinstance(err.value, ValueError)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(RunLogError, match=message):
        iter_log(path)  # raised by the call, before any iteration


def test_directory_and_find_log_errors(tmp_path: Path) -> None:
    with pytest.raises(RunLogError, match=re.escape(str(tmp_path)) + ".*directory"):
        read_log(tmp_path)
    with pytest.raises(RunLogError, match=re.escape(str(tmp_path)) + ".*" + LOG_NAME):
        find_log(tmp_path)
    with pytest.raises(RunLogError, match="no such"):
        find_log(tmp_path / "nope")


def test_magic_only_is_an_empty_log(tmp_path: Path) -> None:
    got = parse_log(MAGIC)
    assert got.header is None and got.records == [] and not got.truncated_tail
    assert got.skipped_records == 0 and not got.clean


# --------------------------------------------------------------------------- truncation


def test_truncation_at_every_offset(tmp_path: Path) -> None:
    records = [
        tick(0, 1),
        {"kind": "event", "t": 0.0, "event": "fault", "detail": {}},
        tick(1, 2),
        tick(2, 1),
    ]
    data, ends = write_log(tmp_path / LOG_NAME, records)
    assert ends[-1] == len(data)
    for cut in range(len(data) + 1):
        if cut < len(MAGIC):
            with pytest.raises(RunLogError):
                parse_log(data[:cut])
            continue
        got = parse_log(data[:cut])
        complete = [r for r, e in zip(records, ends[1:], strict=True) if e <= cut]
        assert got.records == complete, cut
        assert got.header == (full_header() if cut >= ends[0] else None), cut
        boundary = cut == len(MAGIC) or cut in ends
        assert got.truncated_tail == (not boundary), cut
        assert got.tail_bytes == (0 if boundary else cut - max(e for e in [len(MAGIC), *ends] if e <= cut))
        assert got.skipped_records == 0 and got.skipped_bytes == 0, cut
    # the same through the file system, at a few offsets
    path = tmp_path / "cut.fclog"
    for cut in (ends[0] + 1, ends[2] - 1, ends[2] + 3):
        path.write_bytes(data[:cut])
        assert read_log(path).records == [r for r, e in zip(records, ends[1:], strict=True) if e <= cut]


# --------------------------------------------------------------------------- corruption

plain = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=False)
    | st.text(max_size=8)
    # binary values may contain the SYNC marker: the reader must not be fooled by it
    | st.binary(max_size=12).map(lambda b: b + SYNC if len(b) % 2 else b),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=10,
)
records_st = st.lists(
    st.fixed_dictionaries(
        {"kind": st.sampled_from(["tick", "event", "end"]), "k": st.integers(0, 10**9)},
        optional={"v": plain, "t": st.floats(allow_nan=False)},
    ),
    min_size=1,
    max_size=8,
)


def fresh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.getbasetemp() / f"h-{uuid.uuid4().hex}.fclog"


@settings(max_examples=examples(60), suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(records=records_st, data=st.data())
def test_single_byte_damage_loses_exactly_that_record(
    tmp_path_factory: pytest.TempPathFactory, records: list[dict], data: st.DataObject
) -> None:
    raw, ends = write_log(fresh(tmp_path_factory), records)
    at = data.draw(st.integers(len(MAGIC), len(raw) - 1), label="at")
    xor = data.draw(st.integers(1, 255), label="xor")
    bad = bytearray(raw)
    bad[at] ^= xor
    got = parse_log(bytes(bad))
    starts = [len(MAGIC), *ends[:-1]]
    hit = max(i for i, s in enumerate(starts) if s <= at)  # 0 = the header frame
    everything = [full_header(), *records]
    survivors = everything[:hit] + everything[hit + 1 :]
    assert ([got.header] if got.header else []) + got.records == survivors
    assert (got.header is None) == (hit == 0)
    if hit < len(records):
        assert got.skipped_records == 1 and not got.truncated_tail
        assert got.skipped_bytes == ends[hit] - starts[hit]
    else:  # damage in the last frame: reported as a bad frame and/or a torn tail
        assert got.skipped_records + got.truncated_tail >= 1
        assert got.skipped_bytes + got.tail_bytes == ends[hit] - starts[hit]


@settings(max_examples=examples(60), suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(records=records_st, data=st.data())
def test_random_damage_never_raises_nor_invents_records(
    tmp_path_factory: pytest.TempPathFactory, records: list[dict], data: st.DataObject
) -> None:
    raw, _ = write_log(fresh(tmp_path_factory), records)
    bad = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 6), label="edits")):
        at = data.draw(st.integers(len(MAGIC), max(len(MAGIC), len(bad) - 1)), label="at")
        op = data.draw(st.sampled_from(["flip", "delete", "insert", "sync"]), label="op")
        if op == "flip" and at < len(bad):
            bad[at] ^= data.draw(st.integers(1, 255))
        elif op == "delete":
            del bad[at : at + data.draw(st.integers(1, 30))]
        elif op == "insert":
            bad[at:at] = data.draw(st.binary(min_size=1, max_size=30))
        elif op == "sync":  # a fake frame start with a plausible length
            bad[at:at] = SYNC + struct.pack("<I", data.draw(st.integers(0, 200)))
    got = parse_log(bytes(bad))
    assert got.header in (None, full_header())
    assert is_subsequence(got.records, records)
    assert got.skipped_bytes + got.tail_bytes <= len(bad) - len(MAGIC)


def test_resync_after_garbage_in_the_middle(tmp_path: Path) -> None:
    records = [tick(k) for k in range(60)]
    path = tmp_path / LOG_NAME
    raw, ends = write_log(path, records)
    lo, hi = ends[20] + 5, ends[25] + 3  # garbage from inside record 20 to inside record 25
    junk = np.random.default_rng(1).integers(0, 256, hi - lo, dtype=np.uint8).tobytes()
    path.write_bytes(raw[:lo] + junk + raw[hi:])
    got = read_log(path)
    assert got.records == records[:20] + records[26:]
    assert got.skipped_records == 1 and got.skipped_bytes == ends[26] - ends[20]
    assert any(f"at byte {ends[20]}, resynced at {ends[26]}" in p for p in got.problems), got.problems


def _frame(payload: bytes, length: int | None = None) -> bytes:
    n = len(payload) if length is None else length
    return SYNC + struct.pack("<II", n, zlib.crc32(payload)) + payload


@pytest.mark.parametrize(
    "bad_frame, reason",
    [
        (_frame(msgpack.packb([1, 2, 3])), "not a record dict"),
        (_frame(msgpack.packb({"t": 1.0})), "no str 'kind'"),
        (_frame(b"\xc1\xc1\xc1"), "undecodable"),
        (_frame(msgpack.packb({"kind": "tick"}) + b"\x00"), "undecodable"),
        (_frame(b"", length=MAX_RECORD_BYTES + 1), "absurd length"),
    ],
)
def test_crc_valid_but_invalid_frames_are_skipped(tmp_path: Path, bad_frame: bytes, reason: str) -> None:
    raw, ends = write_log(tmp_path / LOG_NAME, [tick(0), tick(1)])
    spliced = raw[: ends[1]] + bad_frame + raw[ends[1] :]
    got = parse_log(spliced, "spliced")
    assert got.records == [tick(0), tick(1)]
    assert got.skipped_records == 1 and got.skipped_bytes == len(bad_frame)
    assert reason in got.problems[0] and f"byte {ends[1]}" in got.problems[0]


def test_problem_list_is_bounded() -> None:
    many = b"".join(_frame(msgpack.packb([i])) for i in range(500))
    got = parse_log(MAGIC + many)
    assert got.skipped_records == 500 and got.problem_count == 501  # + "no intact header"
    assert len(got.problems) <= 51


# --------------------------------------------------------------------------- SIGKILL

CHILD = textwrap.dedent(
    """
    import sys
    from fincoop_net.runlog import RunLogWriter
    with RunLogWriter(sys.argv[1], {"mode": "test"}) as w:
        k = 0
        while True:
            w.write({"kind": "tick", "k": k, "t": k * 0.01, "pos": [[float(k), 0.5]] * 40})
            k += 1
            print(k, flush=True)
    """
)


def test_sigkilled_writer_loses_at_most_the_record_being_written(tmp_path: Path) -> None:
    path = tmp_path / LOG_NAME
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        announced = 0
        assert child.stdout is not None
        while announced < 2000:
            line = child.stdout.readline()
            assert line, f"child ended early: {child.stderr.read() if child.stderr else ''}"
            announced = int(line)
        child.send_signal(signal.SIGKILL)
        # the rest through the same reader: lines readline() already buffered are not skipped
        # (communicate() would read the pipe's file descriptor behind that buffer's back)
        for line in child.stdout:
            announced = max(announced, int(line))
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    got = read_log(path)
    assert got.header is not None and got.header["mode"] == "test"
    ks = [r["k"] for r in got.records]
    assert ks == list(range(len(ks)))  # a contiguous prefix: nothing lost in the middle
    assert announced <= len(ks) <= announced + 1
    assert got.skipped_records == 0
    assert isinstance(got, LogRead) and FRAME_HEADER_BYTES == 10
