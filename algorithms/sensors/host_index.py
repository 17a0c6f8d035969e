"""Host-time indexes of the recording folder.

Every stream of a recording has a small CSV beside it that ties the device's
own bytes or files to the host clock (docs/recording-format.md):

* byte streams (UBX, NMEA, WitMotion): ``host_time_ns,offset,length``, one row
  per chunk or message as it was read, in file order. The rows tile the file:
  ``offset[0] == 0``, ``offset[i+1] == offset[i] + length[i]`` and the last
  row ends at the file size. ``host_time_ns`` is the host receive time of the
  chunk (integer nanoseconds, non-decreasing).
* frame streams (stereo, camera, lidar, audio): a CSV with a header row and
  one row per frame; integer columns stay exact int64 (host times in ns do
  not fit a float64 mantissa).

Pure Python + numpy; used by capture (writing while recording), by the
simulator (writing whole streams) and by import (reading).
"""
from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..atomic import atomic_write_bytes

BYTE_INDEX_FIELDS = ("host_time_ns", "offset", "length")


# --------------------------------------------------------------------------
# byte-stream index: host_time_ns,offset,length
# --------------------------------------------------------------------------
def byte_index_from_chunks(host_time_ns: Sequence[int], lengths: Sequence[int]) -> np.ndarray:
    """Build an (N, 3) int64 index ``[host_time_ns, offset, length]`` from the
    receive time and length of each chunk, in stream order."""
    t = np.asarray(host_time_ns, dtype=np.int64).reshape(-1)
    n = np.asarray(lengths, dtype=np.int64).reshape(-1)
    if t.shape != n.shape:
        raise ValueError("host_time_ns and lengths differ in length")
    off = np.concatenate([[0], np.cumsum(n)[:-1]]) if n.size else np.zeros(0, np.int64)
    return np.stack([t, off.astype(np.int64), n], axis=1)


def write_byte_index(path, rows) -> None:
    """Write a byte-stream index (rows of host_time_ns, offset, length) atomically."""
    arr = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    buf = io.StringIO()
    buf.write(",".join(BYTE_INDEX_FIELDS) + "\n")
    for t, o, n in arr.tolist():
        buf.write(f"{t},{o},{n}\n")
    atomic_write_bytes(path, buf.getvalue().encode("ascii"))


def read_byte_index(path) -> np.ndarray:
    """Read a byte-stream index as an (N, 3) int64 array
    ``[host_time_ns, offset, length]``."""
    cols = read_csv(path)
    missing = [f for f in BYTE_INDEX_FIELDS if f not in cols]
    if missing:
        raise ValueError(f"{path}: not a byte index, missing columns {missing}")
    return np.stack([cols[f].astype(np.int64) for f in BYTE_INDEX_FIELDS], axis=1)


def check_byte_index(rows, data_length: int | None = None) -> list[str]:
    """Problems with a byte index (empty list: fine): rows must tile the
    stream without gaps or overlaps, end at *data_length* (when given), and
    host times must be non-decreasing."""
    arr = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    problems = []
    if arr.shape[0] == 0:
        if data_length:
            problems.append(f"empty index for {data_length} bytes")
        return problems
    t, off, n = arr[:, 0], arr[:, 1], arr[:, 2]
    if off[0] != 0:
        problems.append(f"first offset is {off[0]}, not 0")
    if np.any(n < 0):
        problems.append("negative lengths")
    gaps = np.flatnonzero(off[1:] != off[:-1] + n[:-1])
    if gaps.size:
        problems.append(f"{gaps.size} rows do not follow the previous one (first at row {gaps[0] + 1})")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        problems.append(f"host time goes back {back.size} times (first at row {back[0] + 1})")
    if data_length is not None and off[-1] + n[-1] != data_length:
        problems.append(f"index ends at byte {off[-1] + n[-1]}, stream has {data_length}")
    return problems


def host_time_of_offsets(rows, offsets) -> np.ndarray:
    """Host receive time (ns) of the chunk that holds each byte offset;
    offsets outside the indexed range give -1. Decoded messages are stamped
    with :func:`host_time_of_messages`."""
    arr = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    q = np.asarray(offsets, dtype=np.int64)
    out = np.full(q.shape, -1, dtype=np.int64)
    if arr.shape[0] == 0:
        return out
    k = np.searchsorted(arr[:, 1], q, side="right") - 1
    ok = (k >= 0) & (q < arr[np.clip(k, 0, None), 1] + arr[np.clip(k, 0, None), 2])
    out[ok] = arr[k[ok], 0]
    return out


def host_time_of_messages(rows, start, length) -> np.ndarray:
    """Host time (ns) of decoded messages ``start``, ``length`` (byte offsets
    and lengths in the stream): that of the chunk holding each message's
    LAST byte, when the whole message was on the host (a message split over
    two reads was not usable before the second). The one rule for every byte
    stream (GNSS, IMU; docs/recording-format.md); -1 outside the index."""
    last = np.asarray(start, dtype=np.int64) + np.asarray(length, dtype=np.int64) - 1
    return host_time_of_offsets(rows, last)


# --------------------------------------------------------------------------
# generic frame indexes (simple CSVs with a header)
# --------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def write_csv(path, fieldnames: Sequence[str], rows: Iterable[Sequence]) -> None:
    """Write a frame index CSV (header + rows) atomically. Values are written
    exactly: ints as ints, floats with repr (round-trip), others as str."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(fieldnames))
    for r in rows:
        r = list(r)
        if len(r) != len(fieldnames):
            raise ValueError(f"row {r!r} does not have {len(fieldnames)} fields")
        w.writerow([_fmt(v) for v in r])
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))


def _column(values: list[str]) -> np.ndarray:
    try:
        return np.array([int(v) for v in values], dtype=np.int64)
    except ValueError:
        pass
    try:
        return np.array([float(v) for v in values], dtype=np.float64)
    except ValueError:
        return np.array(values, dtype=object)


def read_csv(path) -> dict[str, np.ndarray]:
    """Read an index CSV into ``{column: array}``: int64 where every value is
    an integer, float64 where every value is a number, else str objects."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{path}: empty index file") from None
        data = [r for r in reader if r]
    for i, r in enumerate(data):
        if len(r) != len(header):
            raise ValueError(f"{path}: row {i + 2} has {len(r)} fields, header has {len(header)}")
    cols = list(zip(*data)) if data else [()] * len(header)
    return {name: (_column(list(c)) if c else np.zeros(0, np.int64))
            for name, c in zip(header, cols)}


class IndexAppender:
    """Append index rows while recording (capture). The header is written on
    open; rows are flushed every *flush_every* rows and on close, so a crash
    leaves a valid prefix. (Streams are appended in place, not atomically: a
    recording is never rewritten.)"""

    def __init__(self, path, fieldnames: Sequence[str] = BYTE_INDEX_FIELDS,
                 flush_every: int = 16):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fieldnames = tuple(fieldnames)
        self._fh = open(self.path, "w", newline="", encoding="utf-8")
        self._w = csv.writer(self._fh, lineterminator="\n")
        self._w.writerow(self.fieldnames)
        self._fh.flush()
        self._pending = 0
        self.flush_every = max(1, int(flush_every))
        self.rows = 0

    def append(self, *values) -> None:
        if len(values) != len(self.fieldnames):
            raise ValueError(f"expected {len(self.fieldnames)} values, got {len(values)}")
        self._w.writerow([_fmt(v) for v in values])
        self.rows += 1
        self._pending += 1
        if self._pending >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        self._fh.flush()
        self._pending = 0

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ByteStreamIndexer:
    """Keeps the running byte offset of a stream being appended to, and
    writes ``host_time_ns,offset,length`` for each chunk (capture)."""

    def __init__(self, index_path, flush_every: int = 16):
        self._app = IndexAppender(index_path, BYTE_INDEX_FIELDS, flush_every)
        self.offset = 0

    def add(self, host_time_ns: int, length: int) -> None:
        self._app.append(int(host_time_ns), self.offset, int(length))
        self.offset += int(length)

    def close(self) -> None:
        self._app.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
