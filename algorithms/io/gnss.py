"""GNSS logs: u-blox UBX (pyubx2) and NMEA 0183 (pynmeagps).

One epoch per navigation solution. NAV-PVT is preferred (UTC date/time, fix
type, hAcc, ground speed and heading in one message); without it HNR-PVT, and
without both the NMEA sentences GGA / RMC / VTG (+ GST for accuracy, ZDA for
the date) of each epoch are combined. GPS time converts to UTC with the leap
seconds the receiver reports (NAV-TIMEGPS ``leapS``) or pyubx2's table.

Framing is done here (``_frames``): every message is delimited and its UBX
checksum checked, resynchronising on the next valid header after a bad one,
and only the messages the importer uses are decoded (``UBXReader.parse`` /
``NMEAReader.parse``). Bad checksums, truncated messages and undecodable
sentences are counted as dropped; the rest of the stream is still read. The
epochs are then validated (``validate_track``): on the Earth, in time, going
forward, at a plausible speed.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from datetime import date, datetime, time as dtime, timedelta, timezone
from pathlib import Path

import numpy as np

from ..progress import SILENT, UserError
from ..sensors.host_index import host_time_of_messages
from .base import (ReadReport, datetime_to_ns, monotonic_mask, on_earth, plausible_speed_mask,
                   plausible_time_ns)

try:  # the field's libraries; listed in requirements.txt
    import pyubx2
    import pynmeagps
except ImportError:  # pragma: no cover - reported when used
    pyubx2 = None
    pynmeagps = None

KNOT = 1852.0 / 3600.0
FIX_NAMES = {0: "no fix", 1: "dead reckoning", 2: "2D", 3: "3D", 4: "GNSS+DR", 5: "time only"}
# A heading of motion is a heading only while the rig moves: at a standstill the course is
# velocity noise (a real ZED-F9P at rest reports headAcc 30-180 deg, ../shared/data/real/gnss).
# A course whose accuracy estimate (1 sigma) is worse than this is dropped, and the frames then
# take the heading of the moving epochs around it (sync.geotag interpolates over the gap).
# 5 deg puts a point 20 m ahead of the camera 1.7 m off; at 10 deg, the first headings
# accepted as a rig sets off were up to 28 deg wrong on a tuning world.
MAX_HEADING_ACC_DEG = 5.0
# NMEA reports no heading accuracy: its course counts from this speed, where a receiver's
# typical 0.05 m/s velocity noise gives about 5 deg.
MIN_COURSE_SPEED_MPS = 0.6


def heading_of_motion(course_deg, speed_mps, head_acc_deg=None) -> float:
    """The course over ground as a heading, NaN where the receiver's own accuracy estimate
    (or, without one, the speed) says it is noise."""
    if course_deg is None or speed_mps is None or not np.isfinite(course_deg) or not speed_mps > 0:
        return np.nan
    if head_acc_deg is not None and np.isfinite(head_acc_deg):
        return float(course_deg) if head_acc_deg <= MAX_HEADING_ACC_DEG else np.nan
    return float(course_deg) if speed_mps >= MIN_COURSE_SPEED_MPS else np.nan
# GGA quality -> (fix_type, rtk) in the UBX convention (rtk: 0 none, 1 float, 2 fixed)
_GGA_QUALITY = {0: (0, 0), 1: (3, 0), 2: (3, 0), 4: (3, 2), 5: (3, 1), 6: (1, 0)}

FIELDS = ("host_time_ns", "utc_ns", "lat", "lon", "height", "fix_type", "rtk", "h_acc",
          "v_acc", "speed", "heading", "num_sv", "dop", "offset", "length")


@dataclass
class GnssTrack:
    """GNSS epochs as columns. ``host_time_ns`` is the host clock (the receive
    time from the stream's host index), or the UTC time when there is no index.
    Units: degrees, metres, m/s, degrees clockwise from north."""
    host_time_ns: np.ndarray
    utc_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    height: np.ndarray        # above the ellipsoid (UBX) or MSL + separation (NMEA)
    fix_type: np.ndarray      # UBX fixType: 0 none, 1 DR, 2 2D, 3 3D, 4 GNSS+DR, 5 time
    rtk: np.ndarray           # 0 none, 1 float, 2 fixed
    h_acc: np.ndarray         # m (NaN when the log has none)
    v_acc: np.ndarray
    speed: np.ndarray         # ground speed m/s
    heading: np.ndarray       # heading of motion, deg (NaN when unknown)
    num_sv: np.ndarray
    dop: np.ndarray           # pDOP (UBX) or HDOP (NMEA)
    offset: np.ndarray        # byte offset of the epoch's message in the log
    length: np.ndarray        # its length in bytes (its last byte stamps the host time)
    message: str = ""         # "NAV-PVT", "HNR-PVT" or "NMEA"
    valid: np.ndarray = field(default=None)  # position usable (a fix)

    def __len__(self):
        return len(self.utc_ns)

    def subset(self, mask) -> "GnssTrack":
        kw = {name: getattr(self, name)[mask] for name in FIELDS}
        return GnssTrack(**kw, message=self.message, valid=self.valid[mask])

    @classmethod
    def from_rows(cls, rows: list, message: str, report: ReadReport | None = None) -> "GnssTrack":
        """Columns of ``rows`` (dicts of FIELDS). With ``report`` the track is
        validated (``validate_track``), what it drops counted there."""
        cols = {}
        for name in FIELDS:
            values = [r.get(name) for r in rows]
            if name in ("host_time_ns", "utc_ns", "offset", "length"):
                cols[name] = np.array([v if v is not None else -1 for v in values], dtype=np.int64)
            elif name in ("fix_type", "rtk", "num_sv"):
                cols[name] = np.array([v if v is not None else 0 for v in values], dtype=np.int16)
            else:
                cols[name] = np.array([np.nan if v in (None, "") else float(v) for v in values],
                                      dtype=np.float64)
        valid = np.array([bool(r.get("valid")) for r in rows], dtype=bool)
        track = cls(**cols, message=message, valid=valid)
        return validate_track(track, report) if report is not None else track


def validate_track(track: GnssTrack, report: ReadReport, time_field: str = "utc_ns") -> GnssTrack:
    """What every GNSS reader emits, checked the same way: fixes off the Earth,
    at impossible times, going back in time (or repeating an epoch) or jumping
    faster than anything on a street are removed and counted in ``report``;
    epochs without a fix stay (they are never positions)."""
    off = track.valid & ~on_earth(track.lat, track.lon)
    if off.any():
        report.drop("position off the Earth", int(off.sum()))
        track = track.subset(~off)
    fixes = np.flatnonzero(track.valid)
    forward = monotonic_mask(getattr(track, time_field)[fixes], strict=True)
    if not forward.all():
        first = int(fixes[np.flatnonzero(~forward)[0]])
        report.drop("time goes backwards", int((~forward).sum()))
        report.note(f"{int((~forward).sum())} fixes dropped: the time goes back or repeats an epoch "
                    f"(first at epoch {first}): out-of-order or replayed data")
        bad = np.zeros(len(track), bool)
        bad[fixes[~forward]] = True
        track = track.subset(~bad)
    fixes = np.flatnonzero(track.valid)
    jump = ~plausible_speed_mask(getattr(track, time_field)[fixes], track.lat[fixes], track.lon[fixes])
    if jump.any():
        report.drop("implausible speed", int(jump.sum()))
        report.note(f"{int(jump.sum())} fixes dropped: each is further from both neighbours than "
                    "a street recording can move")
        bad = np.zeros(len(track), bool)
        bad[fixes[jump]] = True
        track = track.subset(~bad)
    return track


def rows_in_time(rows: list, report: ReadReport, key: str = "utc_ns") -> list:
    """The rows whose time a recording can have (1970..2100); the others dropped."""
    ok = plausible_time_ns([r.get(key) for r in rows]) if rows else np.zeros(0, bool)
    if not ok.all():
        report.drop("time out of range", int((~ok).sum()))
    return [r for r, good in zip(rows, ok) if good]


def _require():
    if pyubx2 is None or pynmeagps is None:
        raise UserError("Reading GNSS logs needs the Python packages pyubx2 and pynmeagps: "
                        "`pip install pyubx2 pynmeagps` (see requirements.txt).")


# ---------------------------------------------------------------- UBX decoding
def _pvt_utc_ns(msg, week_leap: dict):
    """UTC of a NAV-PVT / HNR-PVT epoch in ns, or None when the receiver had no
    valid time. Prefers the receiver's own UTC fields; else GPS week + iTOW
    from NAV-TIMEGPS with its leap seconds (pyubx2's table when not valid)."""
    if getattr(msg, "validDate", 0) and getattr(msg, "validTime", 0):
        base = datetime(msg.year, msg.month, msg.day, msg.hour, msg.min, msg.second,
                        tzinfo=timezone.utc)
        return datetime_to_ns(base) + int(msg.nano)
    itow = int(msg.iTOW)
    if itow in week_leap:
        week, leap, ftow = week_leap[itow]
        return gps_to_utc_ns(week, itow, leap) + ftow
    return None


def gps_to_utc_ns(week: int, itow_ms: int, leap_s: int | None = None) -> int:
    """GPS week (continuous) + time of week (ms) -> UTC ns. ``leap_s`` is
    GPS − UTC in seconds; None takes it from pyubx2's leap-second table."""
    _require()
    utc = pyubx2.wnotow2utc(int(week), int(itow_ms), ls=leap_s, modwno=False)
    return datetime_to_ns(utc)


_NAV_PVT = struct.Struct("<IHBBBBBBIiBBBBiiiiIIiiiiiIIHH4xihH")   # the 92-byte NAV-PVT payload


class _NavPvt:
    """NAV-PVT decoded straight from its fixed 92-byte payload (u-blox
    interface description, UBX-NAV-PVT), with pyubx2's field names and
    scaling. Framing and checksums stay with pyubx2; its per-message parse was
    ~100x slower than framing and bounded the import. tests/test_io_real.py
    checks every field against pyubx2's parse."""
    __slots__ = ("iTOW", "year", "month", "day", "hour", "min", "second", "validDate", "validTime",
                 "tAcc", "nano", "fixType", "gnssFixOk", "carrSoln", "numSV", "lon", "lat", "height",
                 "hMSL", "hAcc", "vAcc", "velN", "velE", "velD", "gSpeed", "headMot", "sAcc", "headAcc",
                 "pDOP", "invalidLlh")

    def __init__(self, payload):
        (self.iTOW, self.year, self.month, self.day, self.hour, self.min, self.second, valid,
         self.tAcc, self.nano, self.fixType, flags, _flags2, self.numSV, lon, lat, self.height,
         self.hMSL, self.hAcc, self.vAcc, self.velN, self.velE, self.velD, self.gSpeed, head_mot,
         self.sAcc, head_acc, pdop, flags3, _head_veh, _mag_dec, _mag_acc) = _NAV_PVT.unpack(payload)
        self.validDate, self.validTime = valid & 1, (valid >> 1) & 1
        self.gnssFixOk, self.carrSoln = flags & 1, (flags >> 6) & 3
        self.invalidLlh = flags3 & 1
        self.lon, self.lat = lon * 1e-7, lat * 1e-7
        self.headMot, self.headAcc, self.pDOP = head_mot * 1e-5, head_acc * 1e-5, pdop * 0.01


def _parse_nav_pvt(raw, report):
    if len(raw) == 6 + _NAV_PVT.size + 2:
        return _NavPvt(raw[6:-2])
    return _safe(pyubx2.UBXReader.parse, raw, report)   # another protocol version's length


def _pvt_row(msg, offset, length, week_leap, report, fix_type, fix_ok, rtk, num_sv, dop):
    """One epoch row from a NAV-PVT or HNR-PVT message (same position fields)."""
    utc_ns = _pvt_utc_ns(msg, week_leap)
    if utc_ns is None:
        report.drop("epoch without valid time")
        return None
    return {"utc_ns": utc_ns, "lat": msg.lat, "lon": msg.lon, "height": msg.height / 1000.0,
            "fix_type": fix_type, "rtk": rtk, "h_acc": msg.hAcc / 1000.0,
            "v_acc": msg.vAcc / 1000.0, "speed": msg.gSpeed / 1000.0,
            "heading": heading_of_motion(float(msg.headMot), msg.gSpeed / 1000.0,
                                         _float(getattr(msg, "headAcc", None))),
            "num_sv": num_sv, "dop": dop, "offset": offset, "length": length, "valid": fix_ok}


def _nav_pvt_row(msg, offset, length, week_leap, report):
    fix_type = int(msg.fixType)
    fix_ok = bool(msg.gnssFixOk) and fix_type in (2, 3, 4) and not getattr(msg, "invalidLlh", 0)
    return _pvt_row(msg, offset, length, week_leap, report, fix_type, fix_ok,
                    int(getattr(msg, "carrSoln", 0)), int(msg.numSV), float(msg.pDOP))


def _hnr_pvt_row(msg, offset, length, week_leap, report):
    fix_type = int(msg.gpsFix)
    fix_ok = bool(msg.GPSfixOK) and fix_type in (2, 3, 4)
    return _pvt_row(msg, offset, length, week_leap, report, fix_type, fix_ok, 0, 0, np.nan)


# --------------------------------------------------------------- NMEA epochs
class _NmeaEpochs:
    """Combines the sentences of one NMEA epoch (same time of day) into a row."""

    POSITION = ("GGA", "RMC", "GNS", "GLL")

    def __init__(self, report):
        self.report = report
        self.epochs = []          # list of dicts
        self.cur = None
        self.nav_mode = None      # from GSA: 1 none, 2 2D, 3 3D

    def _epoch_for(self, tod, offset, length):
        """The epoch of time of day ``tod``; a new one opens at the sentence at
        ``offset`` (``length`` bytes), which stamps its host time."""
        if self.cur is None or (tod is not None and self.cur["tod"] != tod):
            self.cur = {"tod": tod, "offset": offset, "length": length, "date": None}
            self.epochs.append(self.cur)
        return self.cur

    def add(self, msg, offset, length):
        sid = msg.msgID
        if sid == "GSA":
            try:
                self.nav_mode = int(msg.navMode)
            except (TypeError, ValueError):
                pass
            return
        if sid == "ZDA":
            try:
                d = date(int(msg.year), int(msg.month), int(msg.day))
            except (TypeError, ValueError):
                return
            self._epoch_for(_tod(msg.time), offset, length)["date"] = d
            return
        if sid == "VTG":
            if self.cur is not None:
                if msg.sogk not in ("", None):
                    self.cur.setdefault("speed", float(msg.sogk) / 3.6)
                if msg.cogt not in ("", None):
                    self.cur.setdefault("heading", float(msg.cogt))
            return
        if sid == "GST":
            if self.cur is not None and msg.stdLat not in ("", None) and msg.stdLong not in ("", None):
                self.cur["h_acc"] = float(np.hypot(float(msg.stdLat), float(msg.stdLong)))
                if msg.stdAlt not in ("", None):
                    self.cur["v_acc"] = float(msg.stdAlt)
            return
        if sid not in self.POSITION:
            return
        tod = _tod(msg.time)
        if tod is None:
            self.report.drop(f"{sid} without time")
            return
        ep = self._epoch_for(tod, offset, length)
        if sid == "GGA":
            q = int(msg.quality) if msg.quality not in ("", None) else 0
            fix_type, rtk = _GGA_QUALITY.get(q, (3, 0))
            if fix_type == 3 and self.nav_mode == 2:
                fix_type = 2
            ep.update(pos=(msg.lat, msg.lon), fix_type=fix_type, rtk=rtk, valid=q > 0,
                      num_sv=_int(msg.numSV), dop=_float(msg.HDOP),
                      height=_float(msg.alt) + (_float(msg.sep) if msg.sep != "" else 0.0)
                      if msg.alt not in ("", None) else np.nan)
        elif sid == "RMC":
            if isinstance(msg.date, date):
                ep["date"] = msg.date
            if "pos" not in ep:  # GGA preferred for the position
                ok = msg.status == "A"
                ep.update(pos=(msg.lat, msg.lon), fix_type=3 if ok else 0, rtk=0, valid=ok)
            if msg.spd not in ("", None):
                ep["speed"] = float(msg.spd) * KNOT
            if msg.cog not in ("", None):
                ep["heading"] = float(msg.cog)
        elif "pos" not in ep:  # GNS / GLL
            ok = getattr(msg, "status", "A") == "A" if sid == "GLL" else msg.posMode not in ("N", "")
            ep.update(pos=(msg.lat, msg.lon), fix_type=3 if ok else 0, rtk=0, valid=ok)

    def rows(self):
        """Rows with UTC ns; dates carried forward/backward across the log. A
        time of day that goes back by more than half a day is a midnight
        roll-over; a smaller step back is an out-of-order sentence, left on
        its day for the time-order check to drop."""
        eps = [e for e in self.epochs if "pos" in e]
        self.report.skip("NMEA time without position", len(self.epochs) - len(eps))
        if not eps:
            return []
        first_date = next((e["date"] for e in eps if e["date"] is not None), None)
        if first_date is None:
            self.report.note("NMEA log has no date (no RMC/ZDA): times are seconds of "
                             "1970-01-01, only their differences are meaningful")
            first_date = date(1970, 1, 1)
        # walk backwards from the first dated epoch, then forwards
        idx0 = next((i for i, e in enumerate(eps) if e["date"] is not None), 0)
        d = first_date
        for i in range(idx0 - 1, -1, -1):
            if _rolls_over(eps[i]["tod"], eps[i + 1]["tod"]):
                d = d - timedelta(days=1)
            eps[i]["date"] = d
        d = first_date
        for i in range(idx0, len(eps)):
            if eps[i]["date"] is not None:
                d = eps[i]["date"]
            elif i > 0 and _rolls_over(eps[i - 1]["tod"], eps[i]["tod"]):
                d = d + timedelta(days=1)
            eps[i]["date"] = d
        rows = []
        for e in eps:
            day_ns = datetime_to_ns(datetime(e["date"].year, e["date"].month, e["date"].day))
            lat, lon = e["pos"]
            if lat in ("", None) or lon in ("", None):
                lat = lon = np.nan
                e["valid"] = False
            rows.append({"utc_ns": day_ns + int(round(e["tod"] * 1e9)), "lat": lat, "lon": lon,
                         "height": e.get("height"), "fix_type": e.get("fix_type", 0),
                         "rtk": e.get("rtk", 0), "h_acc": e.get("h_acc"), "v_acc": e.get("v_acc"),
                         "speed": e.get("speed"),
                         "heading": heading_of_motion(e.get("heading"), e.get("speed")),
                         "num_sv": e.get("num_sv"), "dop": e.get("dop"),
                         "offset": e["offset"], "length": e["length"],
                         "valid": e.get("valid", False)})
        return rows


def _rolls_over(tod_before, tod_after) -> bool:
    """A midnight between two epochs: the time of day falls by over half a day."""
    return tod_before - tod_after > 43_200


def _tod(t):
    if isinstance(t, dtime):
        return t.hour * 3600 + t.minute * 60 + t.second + t.microsecond * 1e-6
    return None


def _int(v):
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def _float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return np.nan


# ------------------------------------------------------------------ the reader
@dataclass
class GnssRead:
    track: GnssTrack            # every epoch (check .valid for fixes)
    report: ReadReport
    messages: dict              # identity -> count of well-formed messages


def read_gnss(source, host_index=None, progress=SILENT) -> GnssRead:
    """Read a UBX, NMEA or mixed GNSS log.

    ``source``: a path or bytes. ``host_index``: optional ``(offsets, host_time_ns)``
    arrays (the recording's ``*.index.csv``): each epoch gets the host time of
    the chunk holding its message's last byte (the rule of
    ``sensors.host_index.host_time_of_messages``); without it ``host_time_ns`` = UTC.
    """
    _require()
    data, name = _load(source)
    report = ReadReport(source=name, kind="gnss")
    scan = _scan_messages(data, report, progress)
    rows, kind = _choose_epochs(scan, report)
    report.kind = "ubx" if kind != "NMEA" else "nmea"
    rows = rows_in_time(rows, report)
    if not rows:
        raise UserError(f"GNSS log {name} holds no navigation epoch (no NAV-PVT, HNR-PVT or "
                        f"NMEA GGA/RMC): {report.n_dropped} records dropped "
                        f"({', '.join(report.dropped) or 'none'}). Is it a GNSS log?")
    track = _stamp_host_time(GnssTrack.from_rows(rows, kind, report), host_index, len(data), report)
    n_fix = int(track.valid.sum())
    report.records = n_fix
    if len(track) - n_fix:
        report.skip("epochs without a fix", len(track) - n_fix)
    report.set_span(track.host_time_ns[track.valid])
    return GnssRead(track=track, report=report, messages=scan.messages)


def _load(source) -> tuple[bytes, str]:
    if isinstance(source, (bytes, bytearray)):
        data, name = bytes(source), "<bytes>"
    else:
        path = Path(source)
        if not path.is_file():
            raise UserError(f"GNSS log {path} does not exist.")
        data, name = path.read_bytes(), str(path)
    if not data:
        raise UserError(f"GNSS log {name} is empty.")
    return data, name


@dataclass
class _Scan:
    """What one pass over the log collected, message by message."""
    report: ReadReport
    messages: dict = field(default_factory=dict)      # identity -> count of well-formed messages
    pvt_rows: list = field(default_factory=list)
    hnr_rows: list = field(default_factory=list)
    week_leap: dict = field(default_factory=dict)     # iTOW -> (week, leap s, fTOW) of NAV-TIMEGPS
    pending_pvt: list = field(default_factory=list)   # NAV-PVT without valid UTC: resolved at the end
    nmea: _NmeaEpochs = None

    def count(self, key):
        self.messages[key] = self.messages.get(key, 0) + 1


NMEA_USED = ("GGA", "RMC", "VTG", "GST", "ZDA", "GSA", "GNS", "GLL")


def _scan_messages(data: bytes, report: ReadReport, progress) -> _Scan:
    """Frame the whole log (``_frames``) and hand each message to its decoder."""
    scan = _Scan(report=report, nmea=_NmeaEpochs(report))
    n_total = len(data)
    step = max(n_total // 50, 1)
    next_report = step
    for offset, raw in _frames(data, report):
        end = offset + len(raw)
        if end >= next_report:
            progress(end / n_total, "reading GNSS log")
            next_report = end + step
        if raw[:2] == UBX_SYNC:
            _ubx_message(scan, raw, offset)
        else:
            _nmea_message(scan, raw, offset)
    for msg, offset, length in scan.pending_pvt:
        row = _nav_pvt_row(msg, offset, length, scan.week_leap, report)
        if row:
            scan.pvt_rows.append(row)
    scan.pvt_rows.sort(key=lambda r: r["offset"])
    return scan


UBX_SYNC = b"\xb5\x62"
NMEA_MAX_LEN = 256     # NMEA 0183 says 82 characters; proprietary sentences run longer


def _ubx_checksum_ok(raw: bytes) -> bool:
    a = b = 0
    for byte in raw[2:-2]:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return raw[-2] == a and raw[-1] == b


def _frames(data: bytes, report: ReadReport):
    """Yield ``(offset, raw)`` of every framed message: UBX (sync, class, id,
    length, payload, checksum) and NMEA (``$`` + printable text to the line
    end). A message whose checksum fails, or whose length runs past the log
    (a lying length field), costs only its own header: the scan resumes two
    bytes on and resynchronises on the next valid header, so one bad length
    never swallows the messages after it. A failure inside the span that a
    failed header claimed is a spurious header, not one more message: it is
    not counted. Framed here because pyubx2's framer trusts the length field
    (one bad header there lost up to 64 KiB of log)."""
    n = len(data)
    pos = 0
    claimed_until = -1          # end of the span a failed header claimed
    skipped = 0

    def fail(reason, start, end):
        nonlocal claimed_until
        if start >= claimed_until:
            report.drop(reason)
        claimed_until = max(claimed_until, end)

    while pos < n:
        u, d = data.find(UBX_SYNC, pos), data.find(b"$", pos)
        nxt = min(x for x in (u, d, n) if x >= 0)
        skipped += nxt - pos
        pos = nxt
        if pos >= n:
            break
        if data[pos] == 0xB5:
            if pos + 6 > n:
                fail("truncated message", pos, n)
                skipped += n - pos
                break
            end = pos + 8 + (data[pos + 4] | data[pos + 5] << 8)
            if end > n:
                fail("truncated message", pos, end)
                pos += 2
                continue
            raw = data[pos:end]
            if _ubx_checksum_ok(raw):
                yield pos, raw
                pos, claimed_until = end, -1
                continue
            fail("UBX bad checksum", pos, end)
            # the length was right when the next message starts where it says
            pos = end if end == n or data.startswith((UBX_SYNC, b"$"), end) else pos + 2
            continue
        line_end = data.find(b"\n", pos, pos + NMEA_MAX_LEN)
        text = data[pos + 1: line_end].rstrip(b"\r") if line_end > 0 else b""
        if not text[:1].isupper() or not all(0x20 <= c < 0x7F for c in text):
            if line_end > 0 or n - pos >= NMEA_MAX_LEN:      # not a sentence, or one cut by other data
                skipped += 1
            else:
                fail("truncated message", pos, n)
            pos += 1
            continue
        yield pos, data[pos: line_end + 1]
        pos, claimed_until = line_end + 1, -1
    if skipped:
        report.note(f"{skipped} bytes outside any UBX or NMEA message skipped")


def _ubx_message(scan: _Scan, raw: bytes, offset: int) -> None:
    report = scan.report
    cls_id = raw[2:4]
    if cls_id == b"\x01\x07":        # NAV-PVT
        scan.count("NAV-PVT")
        msg = _parse_nav_pvt(raw, report)
        if msg is None:
            return
        if msg.validDate and msg.validTime:
            row = _nav_pvt_row(msg, offset, len(raw), scan.week_leap, report)
            if row:
                scan.pvt_rows.append(row)
        else:
            scan.pending_pvt.append((msg, offset, len(raw)))
    elif cls_id == b"\x01\x20":      # NAV-TIMEGPS: week and leap seconds
        scan.count("NAV-TIMEGPS")
        msg = _safe(pyubx2.UBXReader.parse, raw, report)
        if msg is not None and msg.weekValid and msg.towValid:
            leap = int(msg.leapS) if msg.leapSValid else None
            scan.week_leap[int(msg.iTOW)] = (int(msg.week), leap, int(msg.fTOW))
    elif cls_id == b"\x28\x00":      # HNR-PVT
        scan.count("HNR-PVT")
        msg = _safe(pyubx2.UBXReader.parse, raw, report)
        if msg is not None:
            row = _hnr_pvt_row(msg, offset, len(raw), scan.week_leap, report)
            if row:
                scan.hnr_rows.append(row)
    else:
        scan.count(f"UBX-0x{cls_id.hex()}")


def _nmea_message(scan: _Scan, raw: bytes, offset: int) -> None:
    head = raw[1:8].split(b",", 1)[0]
    sid = head[-3:].decode("ascii", "replace")
    if head.startswith(b"P"):                         # proprietary (PUBX, PGRM..)
        scan.count("NMEA-proprietary")
        return
    if sid not in NMEA_USED:
        scan.count(f"NMEA-{sid}")
        return
    msg = _safe(pynmeagps.NMEAReader.parse, raw, scan.report)
    if msg is None:
        return
    scan.count(f"NMEA-{sid}")
    scan.nmea.add(msg, offset, len(raw))


def _choose_epochs(scan: _Scan, report: ReadReport) -> tuple[list, str]:
    """NAV-PVT epochs when there are any, else HNR-PVT, else the NMEA epochs."""
    if scan.pvt_rows:
        n_nmea = len([e for e in scan.nmea.epochs if "pos" in e])
        if n_nmea:
            report.skip("NMEA epochs (NAV-PVT preferred)", n_nmea)
        if scan.hnr_rows:
            report.skip("HNR-PVT epochs (NAV-PVT preferred)", len(scan.hnr_rows))
        return scan.pvt_rows, "NAV-PVT"
    if scan.hnr_rows:
        return scan.hnr_rows, "HNR-PVT"
    return scan.nmea.rows(), "NMEA"


def _stamp_host_time(track: GnssTrack, host_index, n_bytes: int, report: ReadReport) -> GnssTrack:
    """Each epoch's host time from the stream's index; UTC without one."""
    if host_index is None:
        track.host_time_ns = track.utc_ns.copy()
        report.note("no host index: the GNSS UTC time is the time base")
        return track
    offsets, host_ns = (np.asarray(a, dtype=np.int64) for a in host_index)
    lengths = np.diff(np.append(offsets, n_bytes))     # the rows tile the stream to its end
    rows = np.stack([host_ns, offsets, lengths], axis=1)
    track.host_time_ns = host_time_of_messages(rows, start=track.offset, length=track.length)
    outside = track.host_time_ns < 0
    if outside.any():
        report.drop("epoch before the host index", int(outside.sum()))
        track = track.subset(~outside)
    return track


def _safe(parse, raw, report):
    try:
        return parse(raw)
    except Exception as err:  # bad checksum / undecodable content: drop this record only
        report.drop(_reason(err))
        return None


def _reason(err) -> str:
    text = str(err).lower()
    if "checksum" in text:
        return "bad checksum"
    if "terminated unexpectedly" in text or "truncated" in text:
        return "truncated message"
    return f"unparseable ({type(err).__name__})"
