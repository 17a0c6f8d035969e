"""WitMotion HWT901B (WT901 protocol) over a serial / USB-serial line.

Records the module's byte stream as received into ``NAME/NAME.NNNN.witmotion``.
``configure`` sends the ``FF AA`` register writes built by
``algorithms.sensors.witmotion`` (unlock, output content, output rate,
optionally a new baud, save). The module does not acknowledge register
writes, so the driver verifies the rate it then measures and logs a warning
when it is off by more than 20 %. Live status (samples/s = accel packets,
garbage bytes, bad checksums) comes from the project's streaming parser.
"""
from __future__ import annotations

import time

from ...algorithms.sensors import witmotion as wit
from .base import ConfigError
from .serial_base import SERIAL_DEFAULTS, SerialDriver
from ..storage import ByteStreamWriter

DEFAULT_TYPES = 4          # accel, gyro, angle, mag: the HWT901B's factory output


def max_rate_hz(baud: int, n_types: int) -> float:
    """Packets of 11 bytes, 10 bits per byte on the line (8N1)."""
    return baud / (10.0 * 11 * n_types)


class WitMotionDriver(SerialDriver):
    TYPE = "witmotion"
    UNIT = "samples"
    MODEL = "WitMotion HWT901B"
    PROTOCOL = "WitMotion"
    DEFAULTS = {**SERIAL_DEFAULTS,
                "baud": 9600,           # the module's factory baud
                "rate_hz": None,        # output rate to set (0.2 ... 200); null: leave
                "contents": None,       # packet types to send, e.g. ["time","accel","gyro","angle","mag"]
                "configure": False,     # send the FF AA commands at start
                "set_baud": None,       # change the module's baud first (then reopen at it)
                "command_gap_s": 0.1,   # pause between register writes
                "model": None, "serial": None}

    @classmethod
    def validate(cls, name, opts):
        super().validate(name, opts)
        rate = opts["rate_hz"]
        if rate is not None and not any(abs(float(rate) - r) < 1e-9 for r in wit.RATE_CODES):
            raise ConfigError(f"sensor {name}: rate_hz {rate} is not a WitMotion output rate; one "
                              f"of {sorted(wit.RATE_CODES)}.")
        if opts["contents"] is not None:
            bad = [c for c in opts["contents"] if c not in wit.RSW_BITS]
            if bad:
                raise ConfigError(f"sensor {name}: unknown output content {bad}; one of "
                                  f"{sorted(wit.RSW_BITS)}.")
        if opts["set_baud"] is not None and opts["set_baud"] not in wit.BAUD_CODES:
            raise ConfigError(f"sensor {name}: set_baud {opts['set_baud']} is not one of "
                              f"{sorted(wit.BAUD_CODES)}.")
        if rate is not None:
            baud = int(opts["set_baud"] or opts["baud"])
            n = len(opts["contents"]) if opts["contents"] else DEFAULT_TYPES
            if float(rate) > max_rate_hz(baud, n):
                need = int(10 * 11 * n * float(rate))
                raise ConfigError(
                    f"sensor {name}: {rate} Hz of {n} packet types needs at least {need} baud; "
                    f"at {baud} baud the module can send {max_rate_hz(baud, n):.0f} Hz at most. "
                    f"Set \"set_baud\" (and \"baud\") to 115200 or more, or send fewer types.")

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        self.parser = wit.WitMotionParser()
        self.info.update({"model": self.opt["model"] or self.MODEL, "serial": self.opt["serial"],
                          "rate_hz": self.opt["rate_hz"]})
        self._verify_at = None

    def make_writer(self):
        r = self.ctx.recorder
        return ByteStreamWriter(self.ctx.root, self.name, self.name, ".witmotion", r["rotate_s"],
                                int(r["rotate_mb"] * (1 << 20)), on_rotate=self.ctx.on_rotate)

    def on_data(self, data, t_ns):
        self.parser.feed_arrays(data)
        st = self.parser.stats
        self.counters["units"] = int(st.per_type.get("accel", 0))
        self.counters["garbage_bytes"] = int(st.skipped_bytes)
        self.counters["bad_messages"] = int(st.bad_checksum)
        if self._verify_at is not None and time.monotonic() >= self._verify_at[0]:
            self._verify_rate()

    def valid_messages(self):
        return int(self.parser.stats.packets)

    @staticmethod
    def count_valid(data):
        return int(wit.decode_stream(data)[1]["packets"])

    def _commands(self, cmds):
        for c in cmds:
            self.send(c)
            self.pump(float(self.opt["command_gap_s"]))

    def configure(self):
        if not self.opt["configure"]:
            return
        if self.opt["set_baud"] and int(self.opt["set_baud"]) != self.baud:
            self._commands([wit.cmd_unlock(), wit.cmd_set_baud(int(self.opt["set_baud"]))])
            self.teardown()
            self.baud = int(self.opt["set_baud"])
            self.ser = self.open_port()
            self.event("baud changed", baud=self.baud)
        cmds = wit.configuration_commands(rate_hz=self.opt["rate_hz"],
                                          contents=self.opt["contents"], baud=None, save=True)
        self._commands(cmds)
        self.event("configured", commands=[c.hex() for c in cmds])
        if self.opt["rate_hz"]:
            self._verify_at = (time.monotonic() + 1.5, self.counters["units"], time.monotonic())

    def _verify_rate(self):
        t_due, u0, t0 = self._verify_at
        self._verify_at = None
        rate = (self.counters["units"] - u0) / max(time.monotonic() - t0, 1e-3)
        want = float(self.opt["rate_hz"])
        self.info["measured_rate_hz"] = round(rate, 2)
        if abs(rate - want) > 0.2 * want:
            self.event("warning", message=f"{self.name}: asked for {want:g} Hz, measures "
                       f"{rate:.1f} Hz (the module ignored the rate command, or the baud "
                       f"{self.baud} is too slow for it)")

    def on_reconnected(self):
        if self.opt["configure"] and self.opt["rate_hz"]:
            self._commands(wit.configuration_commands(rate_hz=self.opt["rate_hz"],
                                                      contents=self.opt["contents"], save=False))

    def extra_status(self):
        return {"packets": dict(self.parser.stats.per_type)}
