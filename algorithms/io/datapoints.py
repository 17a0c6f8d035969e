"""The Street2GIS capture CSV ``datapoints.csv`` (one row per geotagged frame).

::

    System Timestamp,GPS Timestamp,Latitude,Longitude,Heading Angle,filename
    01:31.1,22/09/2024 11:01,58.385915,26.7251731,323.87418,0053

* ``System Timestamp`` is ``mm:ss.s``: a spreadsheet dropped the hours. The
  hours are rebuilt from the minute roll-overs (59:xx -> 00:xx adds an hour);
  a step back of less than half an hour is a real backwards jump and is
  flagged, not unwrapped. Gaps of an hour or more cannot be seen.
* ``GPS Timestamp`` is ``dd/mm/yyyy hh:mm``: the seconds are gone. Each row
  only says its GPS time lies in ``[hh:mm, hh:mm + 60 s)``; intersecting those
  intervals over all rows bounds the offset between the system clock and UTC.
  The mid-point is used and the half-width is reported as the anchor's
  uncertainty.
* ``filename`` is the zero-padded index of the 24 fps video frame taken at
  the fix: frame ``i`` is at video time ``i / fps``; the system time of video
  frame 0 is estimated from all rows (median), and every row's frame is
  geotagged with the row's position.

No library reads this ad-hoc format, so it is parsed here with ``csv``.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..progress import SILENT, UserError
from .base import NS, ReadReport, datetime_to_ns, on_earth, plausible_time_ns
from .gnss import GnssRead, GnssTrack

COLUMNS = ("System Timestamp", "GPS Timestamp", "Latitude", "Longitude", "Heading Angle", "filename")
HOUR = 3600.0


@dataclass
class DatapointsRead:
    gnss: GnssRead               # the fixes as a GNSS track (host time = rebuilt UTC)
    frame: np.ndarray            # int64 video frame index of each kept row
    system_s: np.ndarray         # rebuilt monotonic system time, s (from the first row's hour)
    video_start_system_s: float  # estimated system time of video frame 0
    fps: float
    anchor_uncertainty_s: float  # half-width of the system->UTC offset interval
    report: ReadReport


def _mmss(text):
    mm, ss = text.strip().split(":")
    mm, ss = int(mm), float(ss)
    if not (0 <= mm < 60 and 0 <= ss < 60):
        raise ValueError(f"{text!r} is not mm:ss.s")
    return mm * 60 + ss


def read_datapoints(path, fps: float = 24.0, progress=SILENT) -> DatapointsRead:
    path = Path(path)
    report = ReadReport(source=str(path), kind="datapoints")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"Cannot read {path} as a datapoints CSV: {err}") from err
    if not rows:
        raise UserError(f"{path} is empty.")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise UserError(f"{path} is not a Street2GIS datapoints.csv: missing columns {missing} "
                        f"(expected {', '.join(COLUMNS)}).")
    col = {c: header.index(c) for c in COLUMNS}
    sys_raw, gps_min, lat, lon, heading, frame = [], [], [], [], [], []
    seen = set()
    for n, r in enumerate(rows[1:], start=2):
        if not any(x.strip() for x in r):
            continue
        key = tuple(x.strip() for x in r)
        if key in seen:              # a row pasted twice is one fix, not two
            report.drop("duplicate row")
            continue
        seen.add(key)
        try:
            s = _mmss(r[col["System Timestamp"]])
            g = datetime.strptime(r[col["GPS Timestamp"]].strip(), "%d/%m/%Y %H:%M")
            la, lo = float(r[col["Latitude"]]), float(r[col["Longitude"]])
            hd = float(r[col["Heading Angle"]]) if r[col["Heading Angle"]].strip() else np.nan
            fr = int(r[col["filename"]].strip())
        except (ValueError, IndexError, OverflowError):
            report.drop("malformed row")
            continue
        if not on_earth(la, lo) or (la == 0 and lo == 0):
            report.drop("no position")
            continue
        if fr < 0 or not np.isfinite(s) or not (np.isfinite(hd) or np.isnan(hd)) or \
                not plausible_time_ns(datetime_to_ns(g)):
            report.drop("value out of range")
            continue
        sys_raw.append(s)
        gps_min.append(datetime_to_ns(g.replace(tzinfo=timezone.utc)) / NS)
        lat.append(la)
        lon.append(lo)
        heading.append(hd)
        frame.append(fr)
    if not sys_raw:
        raise UserError(f"{path} has no usable row ({report.n_dropped} malformed).")
    sys_raw = np.array(sys_raw)
    gps_min = np.array(gps_min)

    # --- hours from the minute roll-overs ---------------------------------------
    d = np.diff(sys_raw)
    rollover = d < -HOUR / 2           # 59:59.9 -> 00:00.x
    backwards = (d < 0) & ~rollover
    system_s = sys_raw + HOUR * np.concatenate([[0], np.cumsum(rollover)])
    keep = np.ones(len(system_s), bool)
    if backwards.any():
        # keep the monotonic run: drop rows whose time is not after the last kept one
        last = -np.inf
        for i, t in enumerate(system_s):
            if t < last:
                keep[i] = False
            else:
                last = t
        n_back = int((~keep).sum())
        if n_back > len(keep) // 2:
            raise UserError(f"{path}: the System Timestamp goes backwards in {n_back} of {len(keep)} "
                            "rows: the rows are out of order (sorted by another column, or "
                            "reversed?). Sort them by time as the capture wrote them and import again.")
        report.drop("System Timestamp jumps backwards", n_back)
    report.note(f"System Timestamp is mm:ss.s (0.1 s resolution, hours lost): "
                f"{int(rollover.sum())} hour roll-over(s) rebuilt; a gap of an hour or more "
                f"would go unseen")
    system_s, gps_min = system_s[keep], gps_min[keep]
    lat, lon = np.array(lat)[keep], np.array(lon)[keep]
    heading, frame = np.array(heading)[keep], np.array(frame, dtype=np.int64)[keep]

    # --- anchor to UTC: offset = system - utc, with utc in [gps_min, gps_min + 60) ---
    lo_b = np.max(system_s - gps_min - 60.0)
    hi_b = np.min(system_s - gps_min)
    if lo_b <= hi_b:
        offset = 0.5 * (lo_b + hi_b)
        half = 0.5 * (hi_b - lo_b)
    else:  # the clocks disagree (a system clock step): least-bad anchor
        offset = float(np.median(system_s - gps_min - 30.0))
        half = 30.0
        report.note("System and GPS timestamps are inconsistent (a clock step?): "
                    "UTC anchored to the median, +/-30 s")
    utc_ns = np.round((system_s - offset) * 1e9).astype(np.int64)
    report.note(f"GPS Timestamp is dd/mm/yyyy hh:mm (seconds lost): UTC anchored "
                f"to +/-{half:.1f} s from {len(system_s)} rows")

    # --- video frame 0 in system time -------------------------------------------
    start = system_s - frame / fps
    video_start = float(np.median(start))
    spread = float(np.max(np.abs(start - video_start)))
    report.note(f"video frame 0 at system time {video_start:.2f} s; rows deviate up to "
                f"{spread:.2f} s from frame/{fps:g} fps")

    trows = [{"utc_ns": int(u), "lat": a, "lon": b, "heading": h, "fix_type": 3, "rtk": 0,
              "valid": True, "offset": i} for i, (u, a, b, h) in enumerate(zip(utc_ns, lat, lon, heading))]
    track = GnssTrack.from_rows(trows, "datapoints", report)
    kept = track.offset          # the row of each fix validation kept
    frame, system_s = frame[kept], system_s[kept]
    track.host_time_ns = track.utc_ns.copy()
    report.records = len(track)
    report.set_span(track.host_time_ns)
    gnss_report = ReadReport(source=str(path), kind="datapoints", records=len(track))
    gnss_report.set_span(track.host_time_ns)
    return DatapointsRead(gnss=GnssRead(track, gnss_report, {"rows": len(track)}),
                          frame=frame, system_s=system_s, video_start_system_s=video_start,
                          fps=fps, anchor_uncertainty_s=float(half), report=report)
