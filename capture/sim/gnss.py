"""A simulated u-blox ZED-F9P on a pseudo-terminal.

Two sources:

* ``synthetic``: a walk at ~1.4 m/s from a start point in Tartu; each epoch
  is NAV-PVT (+ RXM-RAWX when enabled) built by pyubx2 and GGA, RMC, VTG
  built by pynmeagps, at the receiver's measurement rate (1 Hz at power-on,
  as the F9P; CFG-VALSET's CFG_RATE_MEAS changes it).
* a real log file (UBX, NMEA or mixed): its bytes are sent exactly as they
  are in the file, message by message (pyubx2's framing), one epoch (from one
  occurrence of the log's first message type to the next) per period.

Like the receiver it answers CFG-VALSET with ACK-ACK (or ACK-NAK for keys it
does not know), and MON-VER / SEC-UNIQID polls. ``answer: false`` makes a
device that never answers (sends nothing at all).
"""
from __future__ import annotations

import datetime as dt
import io
import math
import random
import threading
import time

from pyubx2 import GET, SET, UBXMessage, UBXReader
import pyubx2
from pynmeagps import NMEAMessage

from .serial_device import PtySerialDevice, SimulatedSerialSensor, Ticker, garbage

START_LAT, START_LON = 58.37800, 26.72900     # Tartu, Raekoja plats
KNOWN_KEY_PREFIXES = ("CFG_MSGOUT_", "CFG_RATE_", "CFG_NAVSPG_", "CFG_UART", "CFG_USB")


def split_messages(data: bytes) -> list[bytes]:
    """Cut a log into chunks that end at message ends (pyubx2 framing);
    garbage and broken messages stay in the chunk of the next good message,
    so ``b"".join(chunks) == data``."""
    stream = io.BytesIO(data)
    reader = UBXReader(stream, protfilter=pyubx2.UBX_PROTOCOL | pyubx2.NMEA_PROTOCOL
                       | pyubx2.RTCM3_PROTOCOL, quitonerror=pyubx2.ERR_IGNORE)
    chunks, start, idents = [], 0, []
    while True:
        try:
            raw, msg = reader.read()
        except Exception:
            continue
        if raw is None:
            break
        end = stream.tell()
        chunks.append(data[start:end])
        idents.append(getattr(msg, "identity", "?"))
        start = end
    if start < len(data):
        chunks.append(data[start:])
        idents.append(None)
    return list(zip(chunks, idents))


def epochs_of(data: bytes) -> list[bytes]:
    """Group a log's messages into epochs: a new epoch starts each time the
    log's first message type comes again."""
    msgs = split_messages(data)
    if not msgs:
        return [data] if data else []
    first = msgs[0][1]
    epochs, cur = [], b""
    for chunk, ident in msgs:
        if ident == first and cur:
            epochs.append(cur)
            cur = b""
        cur += chunk
    if cur:
        epochs.append(cur)
    return epochs


def _mon_ver() -> bytes:
    payload = (b"ROM SPG 5.10 (sim)".ljust(30, b"\0") + b"00190000".ljust(10, b"\0") +
               b"FWVER=HPG 1.32".ljust(30, b"\0") + b"PROTVER=27.31".ljust(30, b"\0") +
               b"MOD=ZED-F9P".ljust(30, b"\0"))
    return UBXMessage(b"\x0a", b"\x04", GET, payload=payload).serialize()


class GnssSim(SimulatedSerialSensor):
    def __init__(self, path, baud=115200, source="synthetic", rate_hz=1.0, loop=False,
                 answer=True, garbage_every_s=0.0, garbage_bytes=0, nak=False, seed=1,
                 start_lat=START_LAT, start_lon=START_LON, speed_mps=1.4, heading_deg=45.0):
        self.dev = PtySerialDevice(path, baud, seed=seed)
        self.source = source
        self.rate_hz = float(rate_hz)
        self.loop = loop
        self.answer = answer
        self.nak = nak
        self.garbage_every_s = float(garbage_every_s or 0)
        self.garbage_bytes = int(garbage_bytes or 0)
        self.garbage_injected = 0
        self.epochs_sent = 0
        self.pvt_sent = 0
        self.acks_sent = 0
        self.raw_enabled = False
        self.start_lat, self.start_lon = start_lat, start_lon
        self.speed, self.heading = speed_mps, heading_deg
        self._rng = random.Random(seed)
        self._t0 = None
        self._next_garbage = None
        self._inbuf = bytearray()
        self._log_epochs = None
        self._log_pos = 0
        self.done = threading.Event()      # a non-looping replay has sent everything
        if source != "synthetic":
            with open(source, "rb") as fh:
                self._log_epochs = epochs_of(fh.read())
        self._next_epoch = None
        self._epoch_t = None
        self._epoch_rate = None
        # commands are answered within 20 ms; epochs go out at rate_hz
        self._ticker = Ticker(50.0, self._tick, name="sim-gnss")
        self._lock = threading.Lock()

    def start(self):
        self._t0 = time.time()
        return super().start()

    # ------------------------------------------------------------ commands
    def _handle_input(self):
        data = self.dev.read_input()
        if not data:
            return
        self._inbuf += data
        while True:
            i = self._inbuf.find(b"\xb5\x62")
            if i < 0:
                del self._inbuf[:max(0, len(self._inbuf) - 1)]
                return
            del self._inbuf[:i]
            if len(self._inbuf) < 8:
                return
            n = int.from_bytes(self._inbuf[4:6], "little")
            if len(self._inbuf) < 8 + n:
                return
            raw = bytes(self._inbuf[:8 + n])
            del self._inbuf[:8 + n]
            self._command(raw)

    def _command(self, raw):
        cls_id = raw[2:4]
        if not self.answer:
            return
        if cls_id == b"\x06\x8a":          # CFG-VALSET
            try:
                msg = UBXReader.parse(raw, msgmode=SET)
            except Exception:
                self._send(UBXMessage("ACK", "ACK-NAK", GET, clsID=0x06, msgID=0x8A).serialize())
                return
            keys = {k: v for k, v in vars(msg).items() if k.startswith("CFG_")}
            ok = not self.nak and all(k.startswith(KNOWN_KEY_PREFIXES) for k in keys)
            ident = "ACK-ACK" if ok else "ACK-NAK"
            self._send(UBXMessage("ACK", ident, GET, clsID=0x06, msgID=0x8A).serialize())
            self.acks_sent += 1
            if ok:
                if "CFG_RATE_MEAS" in keys and self._log_epochs is None:
                    self.rate_hz = 1000.0 / float(keys["CFG_RATE_MEAS"])
                for k, v in keys.items():
                    if k.startswith("CFG_MSGOUT_UBX_RXM_RAWX"):
                        self.raw_enabled = bool(v)
        elif cls_id == b"\x0a\x04" and len(raw) == 8:      # MON-VER poll
            self._send(_mon_ver())
        elif cls_id == b"\x27\x03" and len(raw) == 8:      # SEC-UNIQID poll
            self._send(UBXMessage("SEC", "SEC-UNIQID", GET, version=1,
                                  uniqueId=0x5A17F9D0C1).serialize())

    def _send(self, data, garbage_ok=False) -> bool:
        with self._lock:
            return self.dev.write(data, garbage_ok=garbage_ok) == len(data)

    # --------------------------------------------------------------- epochs
    def _synthetic_epoch(self, now: float) -> bytes:
        # epoch times on the rate's grid, exactly 1/rate apart (re-anchored when the rate changes)
        if self._epoch_t is None or self._epoch_rate != self.rate_hz or abs(now - self._epoch_t) > 0.5:
            self._epoch_rate = self.rate_hz
            self._epoch_t = math.ceil(now * self.rate_hz) / self.rate_hz
        t = self._epoch_t
        self._epoch_t = round((t + 1.0 / self.rate_hz) * self.rate_hz) / self.rate_hz
        utc = dt.datetime.fromtimestamp(t, tz=dt.timezone.utc)
        s = self.speed * (t - self._t0)
        h = math.radians(self.heading)
        north, east = s * math.cos(h), s * math.sin(h)
        lat = self.start_lat + north / 111_132.0
        lon = self.start_lon + east / (111_320.0 * math.cos(math.radians(self.start_lat)))
        gps = utc + dt.timedelta(seconds=18)
        itow = int(((gps.weekday() + 1) % 7 * 86400 + gps.hour * 3600 + gps.minute * 60
                    + gps.second) * 1000 + gps.microsecond // 1000)
        out = UBXMessage(
            "NAV", "NAV-PVT", GET, iTOW=itow, year=utc.year, month=utc.month, day=utc.day,
            hour=utc.hour, min=utc.minute, second=utc.second, validDate=1, validTime=1,
            fullyResolved=1, tAcc=20, nano=utc.microsecond * 1000, fixType=3, gnssFixOk=1,
            numSV=14, lon=lon, lat=lat, height=80000, hMSL=62000, hAcc=1100, vAcc=1500,
            velN=int(self.speed * 1000 * math.cos(h)), velE=int(self.speed * 1000 * math.sin(h)),
            velD=0, gSpeed=int(self.speed * 1000), headMot=self.heading, sAcc=100, headAcc=1.0,
            pDOP=1.2).serialize()
        if self.raw_enabled:
            out += UBXMessage("RXM", "RXM-RAWX", GET, rcvTow=itow / 1000.0, week=2333, leapS=18,
                              numMeas=0, recStat=1, version=1).serialize()
        tod = utc.time().replace(tzinfo=None)
        out += NMEAMessage("GN", "GGA", GET, time=tod, lat=lat, lon=lon, quality=1, numSV=14,
                           HDOP=0.8, alt=62.0, altUnit="M", sep=18.0, sepUnit="M").serialize()
        out += NMEAMessage("GN", "RMC", GET, time=tod, date=utc.date(), status="A", lat=lat,
                           lon=lon, spd=self.speed / 0.514444, cog=self.heading,
                           posMode="A").serialize()
        out += NMEAMessage("GN", "VTG", GET, cogt=self.heading, cogtUnit="T",
                           sogn=self.speed / 0.514444, sognUnit="N", sogk=self.speed * 3.6,
                           sogkUnit="K", posMode="A").serialize()
        return out

    def _tick(self, now):
        self.dev.attached()          # notice a driver opening the port as soon as it does
        self._handle_input()
        if not self.answer or not self.dev.connected:
            return
        if self._next_epoch is None:
            self._next_epoch = now
        if now < self._next_epoch:
            return
        self._next_epoch += 1.0 / self.rate_hz
        if now - self._next_epoch > 1.0:
            self._next_epoch = now
        if self.garbage_every_s and self.garbage_bytes:
            if self._next_garbage is None:
                self._next_garbage = now + self.garbage_every_s
            elif now >= self._next_garbage:
                self._next_garbage += self.garbage_every_s
                if self._send(garbage(self.garbage_bytes, self._rng), garbage_ok=True):
                    self.garbage_injected += self.garbage_bytes
        if self._log_epochs is not None:
            if not self.dev.attached():
                return               # a replay starts when a driver listens, and never skips
            if self._log_pos >= len(self._log_epochs):
                if not self.loop:
                    self.done.set()
                    return
                self._log_pos = 0
            if not self._send(self._log_epochs[self._log_pos]):
                return
            self.epochs_sent += 1
            self._log_pos += 1
            if self._log_pos >= len(self._log_epochs) and not self.loop:
                self.done.set()
            return
        if self._send(self._synthetic_epoch(time.time())):
            self.epochs_sent += 1
            self.pvt_sent += 1

    def stats(self) -> dict:
        d = self.dev
        return {"epochs_sent": self.epochs_sent, "pvt_sent": self.pvt_sent,
                "bytes_sent": len(d.sent), "garbage_injected": self.garbage_injected,
                "garbage_sent": d.garbage_sent, "overruns": d.overruns, "acks_sent": self.acks_sent,
                "dropped_unplugged": d.dropped_unplugged}
