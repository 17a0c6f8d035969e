"""WitMotion HWT901B / WT901 serial protocol ("WIT standard protocol").

No maintained Python library implements this protocol (WitMotion ships
vendor SDK samples only, and the small PyPI/GitHub parsers are unmaintained
single-purpose scripts), so it is written here by hand, after the WT901
datasheet and WitMotion's register map (REG.h of the wit_c_sdk).

Packets are 11 bytes::

    0x55  TYPE  D0 D1 D2 D3 D4 D5 D6 D7  SUM

``SUM`` is the low byte of the sum of the first 10 bytes. The 8 data bytes are
four little-endian int16 words, except for the time packet. Types:

====  ==========  ===========================================================
0x50  time        YY MM DD hh mm ss msL msH (device RTC, year = 2000 + YY)
0x51  accel       ax ay az T;  a = raw/32768*16 g, T = raw/100 degC
0x52  gyro        wx wy wz T;  w = raw/32768*2000 deg/s, word 4 raw/100
                  (temperature on the WT901 datasheet; newer firmware puts the
                  supply voltage, also raw/100, in the same word)
0x53  angle       roll pitch yaw version;  angle = raw/32768*180 deg
0x54  mag         hx hy hz T;  h in raw sensor counts, T = raw/100 degC
0x56  pressure    P (int32, Pa) H (int32, cm)
0x59  quaternion  q0 q1 q2 q3;  q = raw/32768
====  ==========  ===========================================================

Other 0x5X types (GPS 0x57/0x58/0x5A, port 0x55, register read-back 0x5F)
are framed and checksum-checked but only counted.

Axes (sensor frame, module lying flat): X forward, Y left, Z up
(right-handed). At rest the accelerometer reads +1 g on Z. Angles: roll about
X, pitch about Y, yaw about Z, all right-handed, so **yaw is counter-clockwise
positive seen from above** (a compass heading, clockwise from north, is
``heading = -yaw``); in 9-axis mode yaw 0 is magnetic north.

Configuration: register writes ``FF AA REG DATAL DATAH``. Since the 2021
firmware the registers are locked: send the unlock command first, then the
writes, then save, within 10 s.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

HEADER = 0x55
PACKET_LEN = 11

TYPE_TIME = 0x50
TYPE_ACCEL = 0x51
TYPE_GYRO = 0x52
TYPE_ANGLE = 0x53
TYPE_MAG = 0x54
TYPE_PRESSURE = 0x56
TYPE_QUATERNION = 0x59

TYPE_NAMES = {
    TYPE_TIME: "time", TYPE_ACCEL: "accel", TYPE_GYRO: "gyro",
    TYPE_ANGLE: "angle", TYPE_MAG: "mag", TYPE_PRESSURE: "pressure",
    TYPE_QUATERNION: "quaternion",
}
NAME_TYPES = {v: k for k, v in TYPE_NAMES.items()}

ACCEL_SCALE_G = 16.0 / 32768.0        # g per LSB
GYRO_SCALE_DPS = 2000.0 / 32768.0     # deg/s per LSB
ANGLE_SCALE_DEG = 180.0 / 32768.0     # deg per LSB
QUAT_SCALE = 1.0 / 32768.0
TEMP_SCALE_C = 0.01                   # degC per LSB
G0 = 9.80665                          # m/s^2 per g (standard gravity)

# numpy dtypes of the decoded arrays, one per packet type. ``offset`` is the
# byte offset of the packet's first byte (0x55) in the stream.
DTYPES = {
    "time": np.dtype([("offset", "i8"), ("year", "i2"), ("month", "u1"), ("day", "u1"),
                      ("hour", "u1"), ("minute", "u1"), ("second", "u1"), ("ms", "u2"),
                      ("device_time_s", "f8")]),
    "accel": np.dtype([("offset", "i8"), ("ax", "f8"), ("ay", "f8"), ("az", "f8"),
                       ("temp_c", "f8")]),
    "gyro": np.dtype([("offset", "i8"), ("wx", "f8"), ("wy", "f8"), ("wz", "f8"),
                      ("temp_c", "f8")]),
    "angle": np.dtype([("offset", "i8"), ("roll", "f8"), ("pitch", "f8"), ("yaw", "f8"),
                       ("version", "i4")]),
    "mag": np.dtype([("offset", "i8"), ("hx", "f8"), ("hy", "f8"), ("hz", "f8"),
                     ("temp_c", "f8")]),
    "pressure": np.dtype([("offset", "i8"), ("pressure_pa", "i4"), ("height_m", "f8")]),
    "quaternion": np.dtype([("offset", "i8"), ("q0", "f8"), ("q1", "f8"), ("q2", "f8"),
                            ("q3", "f8")]),
}


# Columns of the plain float64 arrays ``decode_stream`` returns per type
# (``arrays["gyro"][:, 2]`` is wz in deg/s); ``arrays["<type>_offset"]`` is
# the int64 byte offset of each packet's first byte.
COLUMNS = {name: tuple(f for f in dt.names if f != "offset") for name, dt in DTYPES.items()}
COLUMNS["time"] = ("device_time_s", "year", "month", "day", "hour", "minute", "second", "ms")


# --------------------------------------------------------------------------
# configuration commands (FF AA register writes)
# --------------------------------------------------------------------------
REG_SAVE = 0x00
REG_CALSW = 0x01
REG_RSW = 0x02       # output content
REG_RRATE = 0x03     # output rate
REG_BAUD = 0x04
REG_BANDWIDTH = 0x1F
REG_AXIS6 = 0x24
REG_READADDR = 0x27
REG_KEY = 0x69
KEY_UNLOCK = 0xB588

RATE_CODES = {0.2: 0x01, 0.5: 0x02, 1: 0x03, 2: 0x04, 5: 0x05, 10: 0x06, 20: 0x07,
              50: 0x08, 100: 0x09, 125: 0x0A, 200: 0x0B}   # 125 Hz: WT931 only
RATE_ONCE = 0x0C
RATE_NONE = 0x0D
BAUD_CODES = {4800: 1, 9600: 2, 19200: 3, 38400: 4, 57600: 5, 115200: 6,
              230400: 7, 460800: 8, 921600: 9}
RSW_BITS = {"time": 0x001, "accel": 0x002, "gyro": 0x004, "angle": 0x008, "mag": 0x010,
            "port": 0x020, "pressure": 0x040, "gps": 0x080, "velocity": 0x100,
            "quaternion": 0x200, "gsa": 0x400}


def cmd_write_register(reg: int, value: int) -> bytes:
    """``FF AA REG DATAL DATAH``: write a 16-bit register."""
    if not 0 <= reg <= 0xFF:
        raise ValueError(f"register {reg} out of range")
    value = int(value) & 0xFFFF
    return bytes((0xFF, 0xAA, reg, value & 0xFF, value >> 8))


def cmd_read_register(reg: int) -> bytes:
    """``FF AA 27 REG 00``: ask for 4 registers from *reg*; the module answers
    with a 0x5F packet (reported by the parser as kind ``0x5F``, raw data)."""
    return cmd_write_register(REG_READADDR, reg)


def cmd_unlock() -> bytes:
    """``FF AA 69 88 B5``: unlock the registers (valid for 10 s)."""
    return cmd_write_register(REG_KEY, KEY_UNLOCK)


def cmd_save() -> bytes:
    """``FF AA 00 00 00``: save the configuration to flash."""
    return cmd_write_register(REG_SAVE, 0x0000)


def cmd_restart() -> bytes:
    """``FF AA 00 FF 00``: restart the module."""
    return cmd_write_register(REG_SAVE, 0x00FF)


def cmd_set_rate(rate_hz: float) -> bytes:
    """Output rate (register RRATE). Rates: 0.2, 0.5, 1, 2, 5, 10, 20, 50,
    100, 200 Hz (125 Hz on the WT931 only)."""
    for r, code in RATE_CODES.items():
        if abs(float(rate_hz) - r) < 1e-9:
            return cmd_write_register(REG_RRATE, code)
    raise ValueError(f"unsupported WitMotion output rate {rate_hz} Hz; one of {sorted(RATE_CODES)}")


def cmd_set_baud(baud: int) -> bytes:
    """Serial baud rate (register BAUD). Takes effect at once: reopen the
    port at the new rate before sending save."""
    try:
        return cmd_write_register(REG_BAUD, BAUD_CODES[int(baud)])
    except KeyError:
        raise ValueError(f"unsupported baud {baud}; one of {sorted(BAUD_CODES)}") from None


def cmd_set_output(contents: Iterable[str] = ("time", "accel", "gyro", "angle", "mag")) -> bytes:
    """Output content (register RSW): which packet types are sent."""
    bits = 0
    for c in contents:
        try:
            bits |= RSW_BITS[c]
        except KeyError:
            raise ValueError(f"unknown output content {c!r}; one of {sorted(RSW_BITS)}") from None
    return cmd_write_register(REG_RSW, bits)


def configuration_commands(rate_hz: float | None = None,
                           contents: Iterable[str] | None = None,
                           baud: int | None = None,
                           save: bool = True) -> list[bytes]:
    """The command sequence to configure the module: unlock, the requested
    writes (content, rate, then baud last), save. The caller sends them in
    order with a short pause (~100 ms) between commands; after a baud change
    the port must be reopened at the new baud before ``save``."""
    cmds = [cmd_unlock()]
    if contents is not None:
        cmds.append(cmd_set_output(contents))
    if rate_hz is not None:
        cmds.append(cmd_set_rate(rate_hz))
    if baud is not None:
        cmds.append(cmd_set_baud(baud))
    if save:
        cmds.append(cmd_save())
    return cmds


# --------------------------------------------------------------------------
# encoder
# --------------------------------------------------------------------------
def _q16(values, scale, wrap=False) -> np.ndarray:
    """Quantise to int16 counts: round(value/scale), clipped to the int16
    range (wrapped instead for angles, where +180 deg == -180 deg)."""
    raw = np.rint(np.asarray(values, dtype=np.float64) / scale).astype(np.int64)
    if wrap:
        raw = (raw + 32768) % 65536 - 32768
    return np.clip(raw, -32768, 32767).astype("<i2")


def _packets_from_words(type_id: int, words: np.ndarray) -> np.ndarray:
    """(N, 4) int16 words -> (N, 11) uint8 packets."""
    words = np.ascontiguousarray(words, dtype="<i2").reshape(-1, 4)
    return _packets_from_payload(type_id, words.view(np.uint8).reshape(-1, 8))


def _packets_from_payload(type_id: int, payload: np.ndarray) -> np.ndarray:
    """(N, 8) uint8 data bytes -> (N, 11) uint8 packets with checksum."""
    payload = np.asarray(payload, dtype=np.uint8).reshape(-1, 8)
    pk = np.empty((payload.shape[0], PACKET_LEN), dtype=np.uint8)
    pk[:, 0] = HEADER
    pk[:, 1] = type_id
    pk[:, 2:10] = payload
    pk[:, 10] = (pk[:, :10].sum(axis=1, dtype=np.int64) & 0xFF).astype(np.uint8)
    return pk


def encode_packet(type_id: int, data: bytes | Iterable[int]) -> bytes:
    """One packet from its type and 8 data bytes (or 4 int16 words)."""
    data = list(data) if not isinstance(data, (bytes, bytearray)) else data
    if len(data) == 4:
        return _packets_from_words(type_id, np.array([data])).tobytes()
    if len(data) == 8:
        return _packets_from_payload(type_id, np.frombuffer(bytes(data), np.uint8)).tobytes()
    raise ValueError("a WitMotion packet carries 8 data bytes (or 4 int16 words)")


def _time_payload(device_time_s) -> np.ndarray:
    """Unix seconds (device clock) -> (N, 8) time-packet data bytes."""
    ms_total = np.rint(np.asarray(device_time_s, dtype=np.float64) * 1000.0).astype(np.int64)
    dt = ms_total.astype("datetime64[ms]")
    year = dt.astype("datetime64[Y]").astype(np.int64) + 1970
    month_start = dt.astype("datetime64[M]")
    month = month_start.astype(np.int64) % 12 + 1
    day = (dt.astype("datetime64[D]") - month_start.astype("datetime64[D]")).astype(np.int64) + 1
    ms_of_day = ms_total - dt.astype("datetime64[D]").astype(np.int64) * 86_400_000
    hour = ms_of_day // 3_600_000
    minute = ms_of_day // 60_000 % 60
    second = ms_of_day // 1000 % 60
    ms = ms_of_day % 1000
    if np.any((year < 2000) | (year > 2255)):
        raise ValueError("WitMotion time packets hold years 2000..2255 only")
    p = np.empty((ms_total.size, 8), dtype=np.uint8)
    p[:, 0] = year - 2000
    p[:, 1] = month
    p[:, 2] = day
    p[:, 3] = hour
    p[:, 4] = minute
    p[:, 5] = second
    p[:, 6] = ms & 0xFF
    p[:, 7] = ms >> 8
    return p


def _vec(a, n, name):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and n == 1 and a.size == 3:
        a = a.reshape(1, 3)
    if a.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {a.shape}")
    return a


def _scalar(a, n):
    a = np.asarray(a, dtype=np.float64)
    return np.broadcast_to(a, (n,)) if a.ndim == 0 else a.reshape(n)


def encode_packets(*, device_time_s=None, accel_g=None, gyro_dps=None, angle_deg=None,
                   mag=None, quaternion=None, temp_c=25.0, version: int = 0,
                   order: Iterable[str] = ("time", "accel", "gyro", "angle", "mag",
                                           "quaternion")) -> bytes:
    """Encode N samples as the byte stream a WitMotion module sends.

    Each given quantity is an array with one row per sample: ``device_time_s``
    (N,) Unix seconds of the module's RTC, ``accel_g`` (N, 3) in g,
    ``gyro_dps`` (N, 3) in deg/s, ``angle_deg`` (N, 3) roll/pitch/yaw in deg,
    ``mag`` (N, 3) raw counts, ``quaternion`` (N, 4). ``temp_c`` (scalar or
    (N,)) goes into the accel, gyro and mag packets. Per sample the packets
    follow *order* (the module's order: time, accel, gyro, angle, mag, quat);
    quantities left out are not sent. Values are rounded to the nearest
    count and clipped to int16 (angles wrap at +-180 deg).
    """
    given = {"time": device_time_s, "accel": accel_g, "gyro": gyro_dps, "angle": angle_deg,
             "mag": mag, "quaternion": quaternion}
    n = None
    for k, v in given.items():
        if v is not None:
            m = np.asarray(v).shape[0] if np.asarray(v).ndim else 1
            if n is not None and m != n:
                raise ValueError(f"{k} has {m} samples, others {n}")
            n = m
    if n is None:
        return b""
    temp = _q16(_scalar(temp_c, n), TEMP_SCALE_C)
    blocks = []
    for name in order:
        v = given.get(name)
        if v is None:
            continue
        if name == "time":
            pk = _packets_from_payload(TYPE_TIME, _time_payload(np.asarray(v).reshape(n)))
        elif name == "quaternion":
            q = np.asarray(v, dtype=np.float64).reshape(n, 4)
            pk = _packets_from_words(TYPE_QUATERNION, _q16(q, QUAT_SCALE))
        else:
            a = _vec(v, n, name)
            w = np.empty((n, 4), dtype="<i2")
            if name == "accel":
                w[:, :3], w[:, 3], tid = _q16(a, ACCEL_SCALE_G), temp, TYPE_ACCEL
            elif name == "gyro":
                w[:, :3], w[:, 3], tid = _q16(a, GYRO_SCALE_DPS), temp, TYPE_GYRO
            elif name == "angle":
                w[:, :3], w[:, 3], tid = _q16(a, ANGLE_SCALE_DEG, wrap=True), version, TYPE_ANGLE
            else:  # mag, raw counts
                w[:, :3], w[:, 3], tid = _q16(a, 1.0), temp, TYPE_MAG
            pk = _packets_from_words(tid, w)
        blocks.append(pk)
    if not blocks:
        return b""
    return np.stack(blocks, axis=1).reshape(-1).tobytes()


# --------------------------------------------------------------------------
# decoder
# --------------------------------------------------------------------------
@dataclass
class ParseStats:
    """Counters of a WitMotion decode. ``skipped_bytes`` were not part of any
    valid packet (garbage, bad-checksum packets, lost sync); ``bad_checksum``
    counts 0x55 0x5X headers whose checksum failed; ``truncated_bytes`` is an
    incomplete packet at the end of the data (decode_stream only; the
    streaming parser keeps it as ``pending``)."""
    bytes_in: int = 0
    packets: int = 0
    bad_checksum: int = 0
    skipped_bytes: int = 0
    truncated_bytes: int = 0
    per_type: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"bytes_in": self.bytes_in, "packets": self.packets,
                "bad_checksum": self.bad_checksum, "skipped_bytes": self.skipped_bytes,
                "truncated_bytes": self.truncated_bytes, "per_type": dict(self.per_type)}


def _scan(b: np.ndarray):
    """Frame packets in *b*. Greedy, as a byte-by-byte scanner would: at each
    position, a 0x55 0x5X header with a valid checksum is a packet (jump 11);
    anything else is skipped one byte at a time.

    Returns (starts of accepted packets, bad-checksum count, end of the
    decided region). Bytes from that end on are an unfinished packet."""
    n = b.size
    m = n - PACKET_LEN + 1          # positions with a full packet after them
    if m > 0:
        cand = np.flatnonzero((b[:m] == HEADER) & ((b[1:m + 1] & 0xF0) == 0x50))
        sums = np.zeros(cand.size, dtype=np.int64)
        for k in range(PACKET_LEN - 1):
            sums += b[cand + k]
        good = (sums & 0xFF) == b[cand + PACKET_LEN - 1]
        valid = cand[good]
        bad = cand[~good]
        if valid.size > 1 and np.any(np.diff(valid) < PACKET_LEN):
            acc = []
            nxt = -1
            for v in valid.tolist():
                if v >= nxt:
                    acc.append(v)
                    nxt = v + PACKET_LEN
            starts = np.array(acc, dtype=np.int64)
        else:
            starts = valid.astype(np.int64)
        # a bad header inside an accepted packet was never looked at
        if bad.size and starts.size:
            k = np.searchsorted(starts, bad, side="right") - 1
            inside = (k >= 0) & (bad - starts[np.clip(k, 0, None)] < PACKET_LEN)
            n_bad = int(np.count_nonzero(~inside))
        else:
            n_bad = int(bad.size)
    else:
        starts = np.zeros(0, dtype=np.int64)
        n_bad = 0
    last_end = int(starts[-1]) + PACKET_LEN if starts.size else 0
    # tail: a 0x55 with fewer than 11 bytes after it may still begin a packet
    # (its type byte is 0x5X or not received yet); the scan stops there
    decided = n
    for p in range(max(last_end, m, 0), n):
        if b[p] == HEADER and (p + 1 >= n or (b[p + 1] & 0xF0) == 0x50):
            decided = p
            break
    return starts, n_bad, decided


def _decode_rows(rows: np.ndarray, offsets: np.ndarray) -> dict[str, np.ndarray]:
    """Accepted packets (K, 11) -> {type name: structured array}."""
    out = {}
    types = rows[:, 1]
    for tid, name in TYPE_NAMES.items():
        sel = types == tid
        if not np.any(sel):
            out[name] = np.zeros(0, dtype=DTYPES[name])
            continue
        r = rows[sel]
        w = np.ascontiguousarray(r[:, 2:10]).view("<i2").astype(np.float64)
        a = np.zeros(r.shape[0], dtype=DTYPES[name])
        a["offset"] = offsets[sel]
        if name == "time":
            a["year"] = r[:, 2].astype(np.int16) + 2000
            a["month"], a["day"], a["hour"] = r[:, 3], r[:, 4], r[:, 5]
            a["minute"], a["second"] = r[:, 6], r[:, 7]
            a["ms"] = r[:, 8].astype(np.uint16) | (r[:, 9].astype(np.uint16) << 8)
            a["device_time_s"] = _time_to_unix(a)
        elif name == "accel":
            a["ax"], a["ay"], a["az"] = (w[:, :3] * ACCEL_SCALE_G).T
            a["temp_c"] = w[:, 3] * TEMP_SCALE_C
        elif name == "gyro":
            a["wx"], a["wy"], a["wz"] = (w[:, :3] * GYRO_SCALE_DPS).T
            a["temp_c"] = w[:, 3] * TEMP_SCALE_C
        elif name == "angle":
            a["roll"], a["pitch"], a["yaw"] = (w[:, :3] * ANGLE_SCALE_DEG).T
            a["version"] = np.ascontiguousarray(r[:, 8:10]).view("<u2").reshape(-1)
        elif name == "mag":
            a["hx"], a["hy"], a["hz"] = w[:, :3].T
            a["temp_c"] = w[:, 3] * TEMP_SCALE_C
        elif name == "pressure":
            i32 = np.ascontiguousarray(r[:, 2:10]).view("<i4")
            a["pressure_pa"] = i32[:, 0]
            a["height_m"] = i32[:, 1] / 100.0
        elif name == "quaternion":
            a["q0"], a["q1"], a["q2"], a["q3"] = (w * QUAT_SCALE).T
        out[name] = a
    return out


def _time_to_unix(a: np.ndarray) -> np.ndarray:
    """Time-packet fields -> Unix seconds (NaN where the date is invalid)."""
    y = a["year"].astype(np.int64)
    mo = a["month"].astype(np.int64)
    d = a["day"].astype(np.int64)
    ok = (mo >= 1) & (mo <= 12) & (d >= 1) & (a["hour"] < 24) & (a["minute"] < 60) \
        & (a["second"] < 60) & (a["ms"] < 1000)
    months = (y - 1970) * 12 + np.clip(mo, 1, 12) - 1
    first = months.astype("datetime64[M]").astype("datetime64[D]").astype(np.int64)
    nxt = (months + 1).astype("datetime64[M]").astype("datetime64[D]").astype(np.int64)
    ok &= d <= nxt - first
    sec = ((first + d - 1) * 86400 + a["hour"].astype(np.int64) * 3600
           + a["minute"].astype(np.int64) * 60 + a["second"].astype(np.int64))
    return np.where(ok, sec + a["ms"].astype(np.float64) / 1000.0, np.nan)


def _decode_buffer(buf: bytes | bytearray | memoryview):
    b = np.frombuffer(bytes(buf), dtype=np.uint8)
    starts, n_bad, decided = _scan(b)
    rows = b[starts[:, None] + np.arange(PACKET_LEN)] if starts.size else \
        np.zeros((0, PACKET_LEN), np.uint8)
    return starts, rows, n_bad, decided


def decode_stream(data: bytes) -> tuple[dict[str, np.ndarray], dict]:
    """Decode a whole WitMotion byte stream.

    Returns ``(arrays, stats)``. For each packet type name (``time``,
    ``accel``, ``gyro``, ``angle``, ``mag``, ``pressure``, ``quaternion``)
    *arrays* holds a float64 array (N, len(COLUMNS[name])) in physical units,
    e.g. ``arrays["accel"]`` = ax, ay, az [g], temp_c, and
    ``arrays[name + "_offset"]``, the int64 stream offset of each packet
    (empty arrays for absent types). *stats* is ``ParseStats.as_dict()``.
    All complete packets are decoded, garbage is skipped and counted, a
    truncated final packet is reported in ``truncated_bytes``.
    """
    records, stats = decode_records(data)
    return records_to_columns(records), stats


def decode_records(data: bytes) -> tuple[dict[str, np.ndarray], dict]:
    """As ``decode_stream``, but one numpy structured array per type
    (fields of ``DTYPES``, named, with ``offset``)."""
    starts, rows, n_bad, decided = _decode_buffer(data)
    records = _decode_rows(rows, starts)
    st = ParseStats(bytes_in=len(data), packets=int(starts.size), bad_checksum=n_bad,
                    skipped_bytes=decided - PACKET_LEN * int(starts.size),
                    truncated_bytes=len(data) - decided)
    st.per_type = _per_type(rows)
    return records, st.as_dict()


def records_to_columns(records: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Structured per-type records -> plain (N, C) float64 arrays + offsets."""
    out = {}
    for name, rec in records.items():
        cols = COLUMNS[name]
        out[name] = np.column_stack([rec[c].astype(np.float64) for c in cols]) if rec.size \
            else np.zeros((0, len(cols)))
        out[name + "_offset"] = rec["offset"].astype(np.int64)
    return out


def _per_type(rows) -> dict:
    if rows.shape[0] == 0:
        return {}
    t, c = np.unique(rows[:, 1], return_counts=True)
    return {TYPE_NAMES.get(int(k), f"0x{int(k):02X}"): int(v) for k, v in zip(t, c)}


@dataclass(frozen=True)
class WitPacket:
    """One decoded packet: its type, byte offset in the stream, and values
    (the fields of ``DTYPES[kind]`` without ``offset``; raw bytes for types
    that are not decoded)."""
    kind: str
    type_id: int
    offset: int
    values: dict


class WitMotionParser:
    """Streaming decoder: feed bytes as they arrive, in chunks of any size;
    each call returns the packets completed by that chunk.

    It resynchronises on garbage (a byte at a time, like the module's own
    framing), and counts packets, bad checksums and skipped bytes in
    ``stats``. Bytes of an unfinished packet wait for the next chunk
    (``pending``). Feeding a stream in any chunking gives the same packets
    as ``decode_stream`` of the whole stream.
    """

    def __init__(self):
        self._buf = bytearray()
        self._base = 0              # stream offset of _buf[0]
        self.stats = ParseStats()

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[WitPacket]:
        self.stats.bytes_in += len(data)
        self._buf += data
        return list(self._run())

    def flush(self) -> list[WitPacket]:
        """End of stream: decode what is decidable, count the rest as truncated."""
        pk = list(self._run())
        self.stats.truncated_bytes += len(self._buf)
        self._base += len(self._buf)
        self._buf.clear()
        return pk

    def feed_arrays(self, data: bytes) -> dict[str, np.ndarray]:
        """Like ``feed`` but returns the arrays of ``decode_stream`` (faster
        for large chunks)."""
        self.stats.bytes_in += len(data)
        self._buf += data
        starts, rows = self._consume()
        return records_to_columns(_decode_rows(rows, starts))

    def _consume(self):
        if not self._buf:
            return np.zeros(0, np.int64), np.zeros((0, PACKET_LEN), np.uint8)
        starts, rows, n_bad, decided = _decode_buffer(self._buf)
        self.stats.packets += int(starts.size)
        self.stats.bad_checksum += n_bad
        self.stats.skipped_bytes += decided - PACKET_LEN * int(starts.size)
        for k, v in _per_type(rows).items():
            self.stats.per_type[k] = self.stats.per_type.get(k, 0) + v
        starts = starts + self._base
        del self._buf[:decided]
        self._base += decided
        return starts, rows

    def _run(self) -> Iterator[WitPacket]:
        starts, rows = self._consume()
        if not starts.size:
            return
        arrays = _decode_rows(rows, starts)
        order = np.argsort(starts, kind="stable")
        by_offset = {}
        for name, arr in arrays.items():
            for rec in arr:
                by_offset[int(rec["offset"])] = (name, rec)
        for i in order:
            off = int(starts[i])
            tid = int(rows[i, 1])
            if off in by_offset:
                name, rec = by_offset[off]
                vals = {f: rec[f].item() for f in rec.dtype.names if f != "offset"}
            else:
                name, vals = f"0x{tid:02X}", {"data": bytes(rows[i, 2:10])}
            yield WitPacket(kind=name, type_id=tid, offset=off, values=vals)


def packet_checksum_ok(packet: bytes) -> bool:
    """True if *packet* is 11 bytes, starts 0x55 and its checksum holds."""
    return (len(packet) == PACKET_LEN and packet[0] == HEADER
            and (sum(packet[:10]) & 0xFF) == packet[10])
