"""A recorded byte stream read back whole: the concatenation of its segment
files ``NAME.NNNN.EXT`` in order (capture rotates files), or the single file
``NAME.EXT`` (the simulator and older recordings), with the host-time index
rows shifted to stream offsets.

Each segment's index offsets start at 0. Bytes written after the last index
row (a kill between the data write and its index row) are kept as one more
row with the last known host time, counted in ``unindexed_bytes``. Used by
import (algorithms/io) and by capture's read-back checks.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import host_index

SEGMENT_RE = re.compile(r"^(?P<stem>.+)\.(?P<seq>\d{4})(?P<ext>\.[a-z0-9]+)$")


INT64_MAX = 2**63 - 1


def _index_row(line: str):
    """``host_time_ns,offset,length`` as three int64 values, or None."""
    parts = line.split(",")
    if len(parts) != 3 or not all(p.strip().lstrip("-").isdigit() for p in parts):
        return None
    values = [int(p) for p in parts]
    if not all(-INT64_MAX <= v <= INT64_MAX for v in values) or values[1] < 0 or values[2] < 0:
        return None
    return values


def read_index_rows(path: Path) -> tuple[np.ndarray, list[str]]:
    """Index rows, tolerating a cut last line (power loss)."""
    problems = []
    if not path.is_file():
        return np.zeros((0, 3), np.int64), [f"{path.name}: missing"]
    try:
        text = path.read_text(encoding="ascii", errors="replace")
    except OSError as err:
        return np.zeros((0, 3), np.int64), [f"{path.name}: unreadable ({err.strerror})"]
    lines = text.split("\n")
    if lines and lines[0].strip() != ",".join(host_index.BYTE_INDEX_FIELDS):
        return np.zeros((0, 3), np.int64), [f"{path.name}: not a byte index"]
    rows = []
    body = lines[1:]
    if body and body[-1] != "":
        problems.append(f"{path.name}: cut last line (no newline) dropped")
    for i, line in enumerate(body[:-1]):
        row = _index_row(line)
        if row is None:
            problems.append(f"{path.name}: unreadable row {i + 2}")
            continue
        rows.append(row)
    return np.array(rows, dtype=np.int64).reshape(-1, 3), problems


def stream_segments(root, sensor: str, ext: str | None = None) -> list[Path]:
    """The segment files of a byte stream in order; the single unsegmented
    file ``sensor/sensor.EXT`` when there are no segments."""
    folder = Path(root) / sensor
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = SEGMENT_RE.match(p.name)
        if m and m["stem"] == sensor and (ext is None or m["ext"] == ext):
            found.append((int(m["seq"]), p))
    if not found and ext is not None and (folder / f"{sensor}{ext}").is_file():
        return [folder / f"{sensor}{ext}"]
    return [p for _, p in sorted(found)]


@dataclass
class ByteStream:
    data: bytes
    index: np.ndarray                  # (N, 3) host_time_ns, offset, length (stream offsets)
    segments: list = field(default_factory=list)
    unindexed_bytes: int = 0
    problems: list = field(default_factory=list)

    @property
    def host_time_ns(self):
        return self.index[:, 0]


def read_byte_stream(root, sensor: str, ext: str | None = None) -> ByteStream:
    data, rows, problems, segs = [], [], [], []
    base = 0
    unindexed = 0
    last_t = None
    for seg in stream_segments(root, sensor, ext):
        try:
            blob = seg.read_bytes()
        except OSError as err:
            problems.append(f"{seg.name}: unreadable ({err.strerror}): skipped")
            continue
        idx, probs = read_index_rows(seg.with_name(seg.name + ".index.csv"))
        problems += probs
        covered = int(idx[-1, 1] + idx[-1, 2]) if len(idx) else 0
        if covered > len(blob):      # never expected: rows for bytes that are not there
            problems.append(f"{seg.name}: index covers {covered} bytes, file has {len(blob)}")
            keep = (idx[:, 1] + idx[:, 2]) <= len(blob)
            idx = idx[keep]
            covered = int(idx[-1, 1] + idx[-1, 2]) if len(idx) else 0
        if len(idx):
            last_t = int(idx[-1, 0])
        if covered < len(blob):
            n = len(blob) - covered
            unindexed += n
            t = last_t if last_t is not None else 0
            idx = np.vstack([idx, [[t, covered, n]]]) if len(idx) else np.array([[t, covered, n]])
        problems += [f"{seg.name}: {p}" for p in host_index.check_byte_index(idx, len(blob))]
        shifted = idx.copy()
        shifted[:, 1] += base
        rows.append(shifted)
        data.append(blob)
        segs.append(str(seg.relative_to(root)))
        base += len(blob)
    index = np.vstack(rows) if rows else np.zeros((0, 3), np.int64)
    if len(index) and np.any(np.diff(index[:, 0]) < 0):
        problems.append("host time goes back across segments")
    return ByteStream(b"".join(data), index.astype(np.int64), segs, unindexed, problems)


