"""The crash-safe run log (`run.fclog`): a framed, checksummed msgpack record file.

Byte layout (all integers little-endian; docs/runlog.md has the full description):

    file   = MAGIC (8 bytes: b"FCNLOG\\x00\\x01") frame*
    frame  = SYNC (2 bytes: 0xC1 0xFC) | length: u32 | crc32(payload): u32 | payload
    payload = msgpack of a dict with a str "kind" key (use_bin_type=True), <= MAX_RECORD_BYTES

The first frame is the header record {"kind": "header", "format": "fincoop-runlog",
"version": 1, ...}. The writer flushes after every record, so a killed writer loses at most
the record it was writing. The reader verifies every frame (length cap, CRC32, msgpack
decode, dict with a kind) and on a bad one resyncs by scanning for the next SYNC marker
whose frame checks out; a torn final frame is reported, not raised.
"""

from __future__ import annotations

import mmap
import os
import struct
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "FRAME_HEADER_BYTES",
    "LOG_NAME",
    "MAGIC",
    "MAX_RECORD_BYTES",
    "SYNC",
    "LogRead",
    "RunLogError",
    "RunLogWriter",
    "find_log",
    "iter_log",
    "parse_log",
    "read_log",
    "to_plain",
]

LOG_NAME = "run.fclog"
MAGIC = b"FCNLOG\x00\x01"  # last byte is the framing version
# 0xC1 is the one byte msgpack never emits as a type code, so the marker is rare inside payloads.
SYNC = b"\xc1\xfc"
_FRAME = struct.Struct("<2sII")  # sync, payload length, crc32(payload)
FRAME_HEADER_BYTES = _FRAME.size  # 10
MAX_RECORD_BYTES = 16 * 1024 * 1024
FORMAT = "fincoop-runlog"
FORMAT_VERSION = 1
_RESERVED_HEADER_KEYS = ("kind", "format", "version")
_MAX_PROBLEMS = 50  # a badly damaged file must not produce a million-line report


class RunLogError(ValueError):
    """A path that is not a readable run log (missing, directory, empty, wrong magic, ...).

    The message is one line naming the path, fit to print as the whole error report.
    """


# --------------------------------------------------------------------------- values


def to_plain(obj: Any, _where: str = "record") -> Any:
    """Convert a record value to plain msgpack types (numpy arrays/scalars, tuples included).

    dict -> dict (str or int keys), list/tuple/ndarray -> list, numpy scalar -> Python scalar,
    None/bool/int/float/str/bytes unchanged. Anything else raises TypeError naming where it is.
    """
    if obj is None or isinstance(obj, bool | int | float | str | bytes):
        # np.float64 subclasses float: normalise it so packb sees an exact float.
        return float(obj) if isinstance(obj, np.floating) else obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"{_where}: numpy array of dtype {obj.dtype} is not a plain log value")
        return obj.tolist()
    if isinstance(obj, np.generic):
        if isinstance(obj, np.bool_ | np.integer | np.floating):
            return obj.item()
        raise TypeError(f"{_where}: numpy scalar of type {type(obj).__name__} is not a plain log value")
    if isinstance(obj, dict):
        out: dict[Any, Any] = {}
        for key, value in obj.items():
            if isinstance(key, np.integer):
                key = int(key)
            if not isinstance(key, str | int) or isinstance(key, bool):
                raise TypeError(f"{_where}: dict key {key!r} must be str or int")
            out[key] = to_plain(value, f"{_where}.{key}")
        return out
    if isinstance(obj, list | tuple):
        return [to_plain(v, f"{_where}[{i}]") for i, v in enumerate(obj)]
    raise TypeError(f"{_where}: {type(obj).__name__} is not a plain log value")


def _pack(record: dict[str, Any]) -> bytes:
    try:
        return msgpack.packb(record, use_bin_type=True)
    except OverflowError as exc:  # ints beyond 64 bits
        raise ValueError(f"record cannot be encoded: {exc}") from None


def _frame(payload: bytes) -> bytes:
    if len(payload) > MAX_RECORD_BYTES:
        raise ValueError(f"record of {len(payload)} bytes exceeds the {MAX_RECORD_BYTES}-byte cap")
    return _FRAME.pack(SYNC, len(payload), zlib.crc32(payload)) + payload


# --------------------------------------------------------------------------- writer


class RunLogWriter:
    """Append-only writer of a run log; one framed record per `write`, flushed at once.

    `RunLogWriter(path, header)` creates a new log ('xb': an existing file is never
    overwritten) and writes MAGIC plus the header record. `RunLogWriter(path, append=True)`
    reopens an existing log (its magic is checked) and appends after whatever is there; the
    state found is in `resumed_records`, `resumed_last` and `resumed_tail_torn`.
    `fsync=True` also fsyncs after each record (survives power loss, not only a crash).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        header: dict[str, Any] | None = None,
        *,
        append: bool = False,
        fsync: bool = False,
    ) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.records_written = 0
        self.resumed_records = 0
        self.resumed_last: dict[str, Any] | None = None
        self.resumed_tail_torn = False
        self._lock = threading.Lock()
        if append:
            if header is not None:
                raise ValueError("append=True continues an existing log: its header is already written")
            self._file = self._open_append()
        else:
            if header is None or not isinstance(header, dict):
                raise ValueError("a new run log needs a header dict")
            clash = [k for k in _RESERVED_HEADER_KEYS if k in header]
            if clash:
                raise ValueError(f"header keys {clash} are reserved by the log format")
            full = {"kind": "header", "format": FORMAT, "version": FORMAT_VERSION, **header}
            frame = _frame(_pack(to_plain(full, "header")))  # encode before creating the file
            self._file = self._open_new()
            try:
                self._file.write(MAGIC + frame)
                self._sync_out()
                if fsync:  # make the new directory entry durable too
                    _fsync_dir(self.path.parent)
            except BaseException:
                self._file.close()
                raise

    def _open_new(self) -> Any:
        try:
            return open(self.path, "xb")  # noqa: SIM115 - lives as long as the writer
        except FileExistsError:
            raise RunLogError(f"{self.path}: already exists; a run log is never overwritten") from None
        except FileNotFoundError:
            raise RunLogError(f"{self.path}: directory {self.path.parent} does not exist") from None
        except OSError as exc:
            raise RunLogError(f"{self.path}: cannot create run log: {exc.strerror or exc}") from None

    def _open_append(self) -> Any:
        info = read_log(self.path, keep_records=False)  # raises RunLogError for a non-log
        self.resumed_records = info.intact_records
        self.resumed_last = info.last_record
        self.resumed_tail_torn = info.truncated_tail
        try:
            return open(self.path, "ab")  # noqa: SIM115 - lives as long as the writer
        except OSError as exc:
            raise RunLogError(
                f"{self.path}: cannot open run log for appending: {exc.strerror or exc}"
            ) from None

    def _sync_out(self) -> None:
        self._file.flush()  # an application crash loses nothing already flushed
        if self.fsync:
            os.fsync(self._file.fileno())

    @property
    def closed(self) -> bool:
        return self._file.closed

    def write(self, record: dict[str, Any]) -> None:
        """Frame, write and flush one record (a dict with a str "kind", not "header")."""
        if not isinstance(record, dict):
            raise TypeError(f"a log record must be a dict, not {type(record).__name__}")
        kind = record.get("kind")
        if not isinstance(kind, str) or not kind:
            raise ValueError("a log record needs a non-empty str 'kind'")
        if kind == "header":
            raise ValueError("the header record is written once, by the constructor")
        frame = _frame(_pack(to_plain(record)))
        with self._lock:
            if self._file.closed:
                raise ValueError(f"{self.path}: run log writer is closed")
            self._file.write(frame)  # one buffer per record: a crash tears at most this one
            self._sync_out()
            self.records_written += 1

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                try:
                    self._sync_out()
                finally:
                    self._file.close()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return  # not supported here (e.g. some platforms); the file itself is synced
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- reader


@dataclass
class LogRead:
    """What `read_log` recovered from a log, and what it had to skip.

    `records` are the intact non-header records in file order. `skipped_records` counts
    corrupt regions skipped (each ends at a resync point), `skipped_bytes` their size;
    a torn final frame (writer killed mid-record) sets `truncated_tail` and `tail_bytes`
    and is not counted as corruption.
    """

    path: str
    header: dict[str, Any] | None = None
    records: list[dict[str, Any]] = field(default_factory=list)
    skipped_records: int = 0
    skipped_bytes: int = 0
    truncated_tail: bool = False
    tail_bytes: int = 0
    problems: list[str] = field(default_factory=list)
    intact_records: int = 0  # intact records including the header (counted even when not kept)
    last_record: dict[str, Any] | None = None
    problem_count: int = 0

    @property
    def clean(self) -> bool:
        """True when nothing was skipped and the file ends on a frame boundary."""
        return self.skipped_records == 0 and not self.truncated_tail and self.header is not None

    @property
    def end(self) -> dict[str, Any] | None:
        """The end record if the run closed its log properly (last record of kind "end")."""
        last = self.last_record
        return last if last is not None and last.get("kind") == "end" else None

    def describe(self) -> str:
        """One line: how many records, and what was lost."""
        parts = [f"{self.path}: {len(self.records)} records"]
        if self.header is None:
            parts.append("no header")
        if self.skipped_records:
            parts.append(f"{self.skipped_records} corrupt region(s) skipped ({self.skipped_bytes} bytes)")
        if self.truncated_tail:
            parts.append(f"torn tail ({self.tail_bytes} bytes)")
        if self.end is None:
            parts.append("no end record")
        return ", ".join(parts)

    def _problem(self, text: str) -> None:
        self.problem_count += 1
        if len(self.problems) < _MAX_PROBLEMS:
            self.problems.append(text)
        elif len(self.problems) == _MAX_PROBLEMS:
            self.problems.append("further problems not listed")


def find_log(path: str | os.PathLike[str]) -> Path:
    """Return the log file for a run directory (its `run.fclog`) or for a log file path."""
    p = Path(path)
    if p.is_dir():
        log = p / LOG_NAME
        if not log.is_file():
            raise RunLogError(f"{p}: run directory has no {LOG_NAME}")
        return log
    if not p.exists():
        raise RunLogError(f"{p}: no such file or directory")
    return p


def read_log(path: str | os.PathLike[str], *, keep_records: bool = True) -> LogRead:
    """Read a whole log: header, intact records, and a report of what was skipped.

    Raises RunLogError when `path` is not a run log at all (missing, directory, empty,
    shorter than the magic, wrong magic). `keep_records=False` only counts (and keeps the
    last record), for a cheap scan of a long log.
    """
    result = LogRead(path=str(path))
    for record in iter_log(path, into=result):
        if record is result.header:
            continue
        if keep_records:
            result.records.append(record)
    return result


def iter_log(path: str | os.PathLike[str], *, into: LogRead | None = None) -> Iterator[dict[str, Any]]:
    """Yield every intact record in file order, the header first (if intact).

    The file is memory-mapped, so a long log is not loaded whole. Pass `into` to collect the
    header, skip counters and problems while iterating (records are not appended to it).
    The path is checked by the call itself, before iteration (RunLogError on a non-log).
    """
    p = Path(path)
    result = into if into is not None else LogRead(path=str(p))
    try:
        fh = open(p, "rb")  # noqa: SIM115 - closed in the generator's finally
    except FileNotFoundError:
        raise RunLogError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise RunLogError(f"{p}: is a directory, not a run log (a run directory holds {LOG_NAME})") from None
    except OSError as exc:
        raise RunLogError(f"{p}: cannot open: {exc.strerror or exc}") from None
    try:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            raise RunLogError(f"{p}: empty file, not a run log")
        buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except BaseException:
        fh.close()
        raise
    try:
        _check_magic(buf, str(p))
    except BaseException:
        buf.close()
        fh.close()
        raise
    return _iter_mapped(fh, buf, result)


def _iter_mapped(fh: Any, buf: mmap.mmap, result: LogRead) -> Iterator[dict[str, Any]]:
    try:
        yield from _scan(buf, result)
    finally:
        buf.close()
        fh.close()


def parse_log(data: bytes, source: str = "<bytes>") -> LogRead:
    """`read_log` for a log already in memory (received over the network, or in tests)."""
    result = LogRead(path=source)
    if not data:
        raise RunLogError(f"{source}: empty, not a run log")
    _check_magic(data, source)
    for record in _scan(data, result):
        if record is not result.header:
            result.records.append(record)
    return result


def _check_magic(buf: bytes | mmap.mmap, source: str) -> None:
    head = bytes(buf[: len(MAGIC)])
    if head == MAGIC:
        return
    if len(head) < len(MAGIC) and MAGIC.startswith(head):
        raise RunLogError(f"{source}: truncated inside the file magic ({len(head)} bytes), no records")
    if head[:-1] == MAGIC[:-1]:
        raise RunLogError(f"{source}: run log framing version {head[-1]} is not supported (this reader: 1)")
    raise RunLogError(f"{source}: not a fincoop run log (file magic missing)")


def _frame_at(buf: bytes | mmap.mmap, pos: int, end: int) -> tuple[str, bytes]:
    """Check the frame at `pos`: ("ok", payload) | ("torn", b"") | (reason, b"") for a bad one."""
    if end - pos < FRAME_HEADER_BYTES:
        return ("torn", b"") if SYNC.startswith(buf[pos : min(end, pos + 2)]) else ("bad sync", b"")
    sync, length, crc = _FRAME.unpack_from(buf, pos)
    if sync != SYNC:
        return "bad sync", b""
    if length > MAX_RECORD_BYTES:
        return f"absurd length {length}", b""
    start = pos + FRAME_HEADER_BYTES
    if start + length > end:
        return "torn", b""
    payload = buf[start : start + length]
    if zlib.crc32(payload) != crc:
        return "bad CRC", b""
    return "ok", payload


def _next_good_frame(buf: bytes | mmap.mmap, pos: int, end: int) -> int:
    """First offset > pos holding a SYNC whose frame is complete and passes its CRC, or -1."""
    q = buf.find(SYNC, pos + 1)
    while q != -1:
        if _frame_at(buf, q, end)[0] == "ok":
            return q
        q = buf.find(SYNC, q + 1)
    return -1


def _torn_start(buf: bytes | mmap.mmap, pos: int, end: int) -> int:
    """First offset >= pos that looks like the start of a torn final frame, or -1."""
    q = pos
    while q < end:
        if _frame_at(buf, q, end)[0] == "torn":
            return q
        q = buf.find(SYNC, q + 1)
        if q == -1:
            # a lone first SYNC byte right at the end is a frame torn after one byte
            return end - 1 if buf[end - 1 : end] == SYNC[:1] and end - 1 > pos else -1
    return -1


def _decode(payload: bytes) -> dict[str, Any] | str:
    """The record in a CRC-valid payload, or the reason it is not a record."""
    n = len(payload)
    try:
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=False,
            max_str_len=n,
            max_bin_len=n,
            max_array_len=n,
            max_map_len=n,
            max_ext_len=n,
        )
    except Exception as exc:  # msgpack raises several types (ExtraData, FormatError, ValueError, ...)
        return f"undecodable payload ({type(exc).__name__})"
    if not isinstance(obj, dict):
        return f"payload is a {type(obj).__name__}, not a record dict"
    if not isinstance(obj.get("kind"), str):
        return "record has no str 'kind'"
    return obj


def _scan(buf: bytes | mmap.mmap, result: LogRead) -> Iterator[dict[str, Any]]:
    """Walk the frames after MAGIC, yielding intact records and filling `result`'s report."""
    end = len(buf)
    pos = len(MAGIC)
    first = True
    while pos < end:
        status, payload = _frame_at(buf, pos, end)
        if status == "ok":
            length = len(payload)
            record = _decode(payload)
            if isinstance(record, str):
                # The CRC vouches for the frame boundary, so skip exactly this frame.
                result.skipped_records += 1
                result.skipped_bytes += FRAME_HEADER_BYTES + length
                result._problem(
                    f"{record} in frame at byte {pos}, skipped {FRAME_HEADER_BYTES + length} bytes"
                )
            else:
                yield from _accept(record, pos, first, result)
            first = False
            pos += FRAME_HEADER_BYTES + length
            continue
        # A bad or torn frame: resync on the next frame that checks out.
        nxt = _next_good_frame(buf, pos, end)
        if nxt != -1:
            what = "frame runs past the end of file" if status == "torn" else status
            result.skipped_records += 1
            result.skipped_bytes += nxt - pos
            result._problem(f"{what} at byte {pos}, resynced at {nxt}")
            first = False
            pos = nxt
            continue
        torn = _torn_start(buf, pos, end)
        if torn == -1:
            result.skipped_records += 1
            result.skipped_bytes += end - pos
            result._problem(f"{status} at byte {pos}, no intact frame in the last {end - pos} bytes")
        else:
            if torn > pos:
                result.skipped_records += 1
                result.skipped_bytes += torn - pos
                result._problem(f"{status} at byte {pos}, {torn - pos} bytes skipped before the torn tail")
            result.truncated_tail = True
            result.tail_bytes = end - torn
            result._problem(
                f"torn final record at byte {torn} ({end - torn} bytes; writer stopped mid-record)"
            )
        break
    if result.header is None:
        result._problem("no intact header record")


def _accept(record: dict[str, Any], pos: int, first: bool, result: LogRead) -> Iterator[dict[str, Any]]:
    if record["kind"] == "header":
        if not first or result.header is not None:
            result._problem(f"extra header record at byte {pos} ignored")
            return
        result.header = record
        if record.get("format") != FORMAT:
            result._problem(f"header format is {record.get('format')!r}, expected {FORMAT!r}")
        version = record.get("version")
        if isinstance(version, int) and version > FORMAT_VERSION:
            result._problem(f"header version {version} is newer than this reader ({FORMAT_VERSION})")
    result.intact_records += 1
    result.last_record = record
    yield record
