"""Shared result types of the readers in ``algorithms.io``.

Every reader returns its data plus a :class:`ReadReport`: how many records it
kept, how many it dropped and why, and notes for the log (lost precision,
fallbacks taken). Readers never raise on a bad record; they raise
``UserError`` only when nothing usable is left or the input is not what it
claims to be.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np

NS = 1_000_000_000


@dataclass
class ReadReport:
    source: str                       # file or folder read
    kind: str                         # "ubx", "nmea", "gpx", "datapoints", "exif", "ouster", ...
    records: int = 0                  # records kept
    dropped: Counter = field(default_factory=Counter)   # reason -> count
    skipped: Counter = field(default_factory=Counter)   # reason -> count (valid but not used)
    notes: list = field(default_factory=list)
    t0_ns: int | None = None          # time span of the kept records (host clock)
    t1_ns: int | None = None

    @property
    def n_dropped(self) -> int:
        return int(sum(self.dropped.values()))

    @property
    def n_skipped(self) -> int:
        return int(sum(self.skipped.values()))

    def drop(self, reason: str, n: int = 1):
        if n:
            self.dropped[reason] += int(n)

    def skip(self, reason: str, n: int = 1):
        if n:
            self.skipped[reason] += int(n)

    def note(self, text: str):
        self.notes.append(text)

    def set_span(self, times_ns):
        times_ns = np.asarray(times_ns)
        if times_ns.size:
            self.t0_ns, self.t1_ns = int(times_ns.min()), int(times_ns.max())

    def as_dict(self) -> dict:
        return {"source": self.source, "kind": self.kind, "records": self.records,
                "dropped": dict(self.dropped), "skipped": dict(self.skipped),
                "notes": list(self.notes), "t0_ns": self.t0_ns, "t1_ns": self.t1_ns}

    def summary(self) -> str:
        span = ""
        if self.t0_ns is not None:
            span = f", {(self.t1_ns - self.t0_ns) / NS:.3f} s from {iso_utc(self.t0_ns)}"
        text = f"{self.kind} {self.source}: {self.records} records{span}"
        if self.dropped:
            text += f"; dropped {self.n_dropped} ({_fmt(self.dropped)})"
        if self.skipped:
            text += f"; skipped {self.n_skipped} ({_fmt(self.skipped)})"
        return text


def _fmt(counter) -> str:
    return ", ".join(f"{k}: {v}" for k, v in sorted(counter.items()))


def iso_utc(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / NS, tz=timezone.utc).isoformat(timespec="milliseconds")


def datetime_to_ns(dt: datetime) -> int:
    """A datetime (naive = UTC) to integer ns since the Unix epoch, exactly."""
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86400 + delta.seconds) * NS + delta.microseconds * 1000
