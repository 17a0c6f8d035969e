"""Shared result types of the readers in ``algorithms.io``.

Every reader returns its data plus a :class:`ReadReport`: how many records it
kept, how many it dropped and why, and notes for the log (lost precision,
fallbacks taken). Readers never raise on a bad record; they raise
``UserError`` only when nothing usable is left or the input is not what it
claims to be.

What a reader emits is validated here, the same way for every source:
positions on the Earth (``on_earth``) and within a plausible speed of their
neighbours (``plausible_speed_mask``), times inside the span a recording can
have (``plausible_time_ns``) and going forward (``monotonic_mask``).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np

NS = 1_000_000_000
# The UTC times a recording can carry: the Unix epoch (NMEA logs without a
# date count from it) up to 2100; int64 ns overflow in 2262.
TIME_MIN_NS = 0
TIME_MAX_NS = 4_102_444_800 * NS          # 2100-01-01
# Faster than any street recording moves (a car on a motorway is ~40 m/s):
# a fix this far from both neighbours is a glitch, not a movement.
MAX_SPEED_M_S = 150.0
EARTH_RADIUS_M = 6_371_008.8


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


def on_earth(lat, lon) -> np.ndarray:
    """True where (lat, lon) is a finite position on the Earth (degrees)."""
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)


def plausible_time_ns(t_ns) -> np.ndarray:
    """True where a UTC time (int ns, or anything int() takes) lies in [1970, 2100)."""
    t = np.asarray(t_ns, dtype=object).reshape(-1)
    out = np.zeros(t.size, bool)
    for i, v in enumerate(t):
        try:
            out[i] = TIME_MIN_NS <= int(v) < TIME_MAX_NS
        except (TypeError, ValueError, OverflowError):
            pass
    return out.reshape(np.shape(t_ns))


def monotonic_mask(times_ns, strict: bool = False) -> np.ndarray:
    """Keep mask of the records whose time is not before the last kept one
    (``strict``: after it, so a repeated time is dropped too)."""
    t = np.asarray(times_ns, dtype=np.int64)
    if t.size == 0:
        return np.ones(0, bool)
    if not strict:
        return t >= np.maximum.accumulate(t)
    keep = np.ones(t.size, bool)
    last = t[0]
    for i in range(1, t.size):
        if t[i] > last:
            last = t[i]
        else:
            keep[i] = False
    return keep


def haversine_m(lat1, lon1, lat2, lon2):
    p1, p2 = np.radians(lat1), np.radians(lat2)
    a = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(np.radians(lon2 - lon1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0, 1)))


def plausible_speed_mask(t_ns, lat, lon, max_speed_m_s: float = MAX_SPEED_M_S) -> np.ndarray:
    """Keep mask of fixes (in time order) that are not an isolated jump: a fix
    is dropped when the speed from its previous AND to its next fix exceed
    ``max_speed_m_s`` (an end fix: to its one neighbour, when that neighbour is
    plausible with its own). A real step (all fixes after it moved) stays."""
    t = np.asarray(t_ns, np.int64)
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    n = t.size
    keep = np.ones(n, bool)
    if n < 3:
        return keep
    for _ in range(3):          # a removed spike can expose another next to it
        idx = np.flatnonzero(keep)
        if idx.size < 3:
            break
        dt = np.maximum(np.diff(t[idx]) / NS, 1e-3)
        fast = haversine_m(lat[idx[:-1]], lon[idx[:-1]], lat[idx[1:]], lon[idx[1:]]) / dt > max_speed_m_s
        if not fast.any():
            break
        bad = np.zeros(idx.size, bool)
        bad[1:-1] = fast[:-1] & fast[1:]
        bad[0] = fast[0] and not fast[1]
        bad[-1] = fast[-1] and not fast[-2]
        if not bad.any():
            break
        keep[idx[bad]] = False
    return keep
