"""u-blox ZED-F9P (generation 9) over USB or UART.

Records the receiver's byte stream exactly as received (UBX, NMEA and RTCM
interleaved, the way u-center logs it) into ``NAME/NAME.NNNN.ubx``. At start
(``configure``) it sends one UBX CFG-VALSET built by pyubx2 — NAV-PVT on the
port, RXM-RAWX + RXM-SFRBX for PPK (``raw``), the measurement rate — and
waits for the receiver's ACK-ACK; a NAK or no ACK is a clear error. It then
polls MON-VER / SEC-UNIQID for the manifest (model, firmware, serial).

Live status comes from pyubx2's own framing (``UBXReader`` on a pipe fed by
the read loop, in its own thread): epochs per second (NAV-PVT, else GGA),
message counts, bytes skipped as garbage, bad checksums.
"""
from __future__ import annotations

import threading
from collections import Counter

from .base import ConfigError
from .serial_base import SERIAL_DEFAULTS, SerialDriver
from ..storage import ByteStreamWriter

try:
    import pyubx2
    from pyubx2 import POLL, UBXMessage
except ImportError:  # pragma: no cover
    pyubx2 = None

INTERFACES = {"usb": "USB", "uart1": "UART1", "uart2": "UART2", "i2c": "I2C", "spi": "SPI"}
LAYERS = {"ram": 1, "bbr": 2, "flash": 4}


class _Pipe:
    """A blocking file-like stream (read/readline) for pyubx2's UBXReader,
    fed with the bytes the driver records. ``consumed`` counts bytes handed
    to the reader, so garbage = consumed - bytes of valid messages."""

    def __init__(self):
        self._buf = bytearray()
        self._cv = threading.Condition()
        self._closed = False
        self.consumed = 0

    def feed(self, data: bytes) -> None:
        with self._cv:
            self._buf += data
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def _take(self, n: int) -> bytes:
        out = bytes(self._buf[:n])
        del self._buf[:n]
        self.consumed += len(out)
        return out

    def read(self, n: int = 1) -> bytes:
        with self._cv:
            while len(self._buf) < n and not self._closed:
                self._cv.wait()
            return self._take(n)

    def readline(self) -> bytes:
        with self._cv:
            while True:
                i = self._buf.find(b"\n")
                if i >= 0:
                    return self._take(i + 1)
                if self._closed:
                    return self._take(len(self._buf))
                self._cv.wait()


def cfg_keys(opts: dict) -> list:
    """The CFG-VALSET key/value pairs for the options (names as pyubx2 spells them)."""
    iface = INTERFACES[opts["interface"]]
    keys = [(f"CFG_MSGOUT_UBX_NAV_PVT_{iface}", 1)]
    if opts.get("raw"):
        keys += [(f"CFG_MSGOUT_UBX_RXM_RAWX_{iface}", 1), (f"CFG_MSGOUT_UBX_RXM_SFRBX_{iface}", 1)]
    if opts.get("rate_hz"):
        keys += [("CFG_RATE_MEAS", int(round(1000.0 / float(opts["rate_hz"])))), ("CFG_RATE_NAV", 1)]
    keys += [(str(k), v) for k, v in (opts.get("cfg") or {}).items()]
    return keys


def valset_message(opts: dict):
    layers = 0
    for name in str(opts["layers"]).split("+"):
        layers |= LAYERS[name.strip()]
    return UBXMessage.config_set(layers, pyubx2.TXN_NONE, cfg_keys(opts))


class UbloxDriver(SerialDriver):
    TYPE = "ublox"
    UNIT = "epochs"
    MODEL = "u-blox ZED-F9P"
    PROTOCOL = "UBX/NMEA"
    DEFAULTS = {**SERIAL_DEFAULTS,
                "rate_hz": 10,          # measurement rate set by CFG-RATE-MEAS (null: leave)
                "configure": True,      # send CFG-VALSET and require the ACK
                "interface": "usb",     # the receiver port this serial line is: usb, uart1, uart2
                "raw": True,            # RXM-RAWX + RXM-SFRBX (raw measurements for PPK)
                "layers": "ram",        # where the configuration goes: ram, ram+bbr, ram+bbr+flash
                "cfg": {},              # more CFG-VALSET keys, e.g. {"CFG_NAVSPG_DYNMODEL": 2}
                "ack_timeout_s": 1.0,
                "retries": 1,
                "model": None, "serial": None}

    @classmethod
    def validate(cls, name, opts):
        super().validate(name, opts)
        if pyubx2 is None:
            raise ConfigError(f"sensor {name}: the u-blox driver needs the Python package pyubx2 "
                              f"(pip install pyubx2).")
        if opts["interface"] not in INTERFACES:
            raise ConfigError(f"sensor {name}: interface {opts['interface']!r} is not one of "
                              f"{', '.join(INTERFACES)}.")
        if opts["rate_hz"] is not None and not 0 < float(opts["rate_hz"]) <= 25:
            raise ConfigError(f"sensor {name}: rate_hz must be in (0, 25] (ZED-F9P), not "
                              f"{opts['rate_hz']}.")
        try:
            if not all(p.strip() in LAYERS for p in str(opts["layers"]).split("+")):
                raise KeyError(opts["layers"])
            valset_message(opts)
        except (KeyError, pyubx2.UBXMessageError) as err:
            raise ConfigError(f"sensor {name}: unknown u-blox configuration key or layer {err} "
                              f"(keys as pyubx2 names them, e.g. CFG_RATE_MEAS).") from None

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        self.messages = Counter()
        self._valid = 0
        self._good_bytes = 0
        self._garbage_base = 0
        self._pvt = 0
        self._gga = 0
        self._ack = None
        self._ack_event = threading.Event()
        self._mon_event = threading.Event()
        self._pipe = None
        self._parser = None
        self.info.update({"model": self.opt["model"] or self.MODEL, "serial": self.opt["serial"],
                          "rate_hz": self.opt["rate_hz"]})

    def make_writer(self):
        r = self.ctx.recorder
        return ByteStreamWriter(self.ctx.root, self.name, self.name, ".ubx", r["rotate_s"],
                                int(r["rotate_mb"] * (1 << 20)), on_rotate=self.ctx.on_rotate)

    # --------------------------------------------------------------- parsing
    def _start_parser(self):
        self._garbage_base = self.counters["garbage_bytes"]   # a restart starts a new pipe
        self._good_bytes = 0
        self._pipe = _Pipe()
        self._parser = threading.Thread(target=self._parse_loop, args=(self._pipe,),
                                        name=f"capture-{self.name}-ubx", daemon=True)
        self._parser.start()

    def _parse_error(self, err):
        self.counters["bad_messages"] += 1

    def _parse_loop(self, pipe):
        reader = pyubx2.UBXReader(pipe, protfilter=pyubx2.UBX_PROTOCOL | pyubx2.NMEA_PROTOCOL
                                  | pyubx2.RTCM3_PROTOCOL, quitonerror=pyubx2.ERR_LOG,
                                  errorhandler=self._parse_error)
        while True:
            try:
                raw, msg = reader.read()
            except Exception:       # a message pyubx2 cannot frame: count it, go on
                self.counters["bad_messages"] += 1
                continue
            if raw is None:
                return
            self._on_message(raw, msg, pipe)

    def _on_message(self, raw, msg, pipe):
        ident = getattr(msg, "identity", "?")
        self.messages[ident] += 1
        self._valid += 1
        self._good_bytes += len(raw)
        self.counters["garbage_bytes"] = self._garbage_base + pipe.consumed - self._good_bytes
        if ident == "NAV-PVT":
            self._pvt += 1
        elif ident.endswith("GGA"):
            self._gga += 1
        self.counters["units"] = self._pvt if self._pvt else self._gga
        if ident in ("ACK-ACK", "ACK-NAK") and getattr(msg, "clsID", None) == 0x06 \
                and getattr(msg, "msgID", None) == 0x8A:
            self._ack = ident
            self._ack_event.set()
        elif ident == "MON-VER":
            self._mon_ver(msg)
        elif ident == "SEC-UNIQID" and not self.opt["serial"]:
            uid = getattr(msg, "uniqueId", None)
            if uid is not None:
                self.info["serial"] = f"{uid:010X}" if isinstance(uid, int) else str(uid)
            self._mon_event.set()

    def _mon_ver(self, msg):
        def text(v):
            return v.decode("ascii", "replace").strip("\x00 ") if isinstance(v, bytes) else str(v)
        self.info["firmware"] = text(getattr(msg, "swVersion", ""))
        self.info["hardware"] = text(getattr(msg, "hwVersion", ""))
        for k, v in vars(msg).items():
            if k.startswith("extension") and text(v).startswith("MOD=") and not self.opt["model"]:
                self.info["model"] = "u-blox " + text(v)[4:]
        self._mon_event.set()

    def on_data(self, data, t_ns):
        self._pipe.feed(data)

    def valid_messages(self):
        return self._valid

    def probe_request(self):
        return UBXMessage("MON", "MON-VER", POLL).serialize()

    @staticmethod
    def count_valid(data):
        import io
        reader = pyubx2.UBXReader(io.BytesIO(data), protfilter=7, quitonerror=pyubx2.ERR_IGNORE)
        n = 0
        try:
            for raw, _ in reader:
                if raw is not None:
                    n += 1
        except Exception:
            pass
        return n

    # ----------------------------------------------------------- lifecycle
    def setup(self):
        self._start_parser()
        super().setup()

    def teardown(self):
        super().teardown()

    def loop(self):
        try:
            super().loop()
        finally:
            if self._pipe is not None:
                self._pipe.close()
                self._parser.join(2.0)

    def configure(self):
        if not self.opt["configure"]:
            return
        msg = valset_message(self.opt)
        for _ in range(int(self.opt["retries"]) + 1):
            self._ack = None
            self._ack_event.clear()
            self.send(msg.serialize())
            self.pump(float(self.opt["ack_timeout_s"]), until=self._ack_event.is_set)
            if self._ack or self.stopping:
                break
        if self._ack == "ACK-ACK":
            self.event("configured", keys=dict(cfg_keys(self.opt)))
            self._identify()
            return
        if self.stopping:
            return
        keys = ", ".join(k for k, _ in cfg_keys(self.opt))
        if self._ack == "ACK-NAK":
            raise ConfigError(f"{self.name}: the receiver on {self.port} rejected (ACK-NAK) the "
                              f"CFG-VALSET of {keys}: an unsupported key or value for this "
                              f"receiver or firmware.")
        if self.counters["bytes"] == 0:
            raise ConfigError(f"{self.name}: no answer from {self.port} at {self.baud} baud: the "
                              f"receiver never acknowledged CFG-VALSET and sent nothing. Is it "
                              f"connected and powered, and is this its port?")
        if self._valid == 0:
            hint = self._probe_hint()
            raise ConfigError(f"{self.name}: {self.port} at {self.baud} baud sends bytes but no "
                              f"valid UBX/NMEA message, and no ACK: a wrong baud rate.{hint}")
        raise ConfigError(f"{self.name}: the receiver on {self.port} sends {self.PROTOCOL} but did "
                          f"not acknowledge CFG-VALSET within {self.opt['ack_timeout_s']} s: not a "
                          f"generation 9 u-blox receiver (ZED-F9P), or its input protocol is off. "
                          f"Set \"configure\": false to record it as it is.")

    def _identify(self):
        for cls, ident in (("MON", "MON-VER"), ("SEC", "SEC-UNIQID")):
            self._mon_event.clear()
            try:
                self.send(UBXMessage(cls, ident, POLL).serialize())
            except Exception:
                continue
            self.pump(0.5, until=self._mon_event.is_set)

    def on_reconnected(self):
        if self.opt["configure"]:
            self._ack = None
            self._ack_event.clear()
            self.send(valset_message(self.opt).serialize())
            self.event("reconfigure sent")

    def extra_status(self):
        return {"messages": dict(self.messages.most_common(8)), "configured": self._ack == "ACK-ACK"}
