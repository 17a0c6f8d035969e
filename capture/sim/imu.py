"""A simulated WitMotion HWT901B on a pseudo-terminal.

Each sample is the module's packets (time, accel, gyro, angle, mag by
default) encoded by ``algorithms.sensors.witmotion.encode_packets``, sent at
the output rate. It obeys the ``FF AA`` register writes the driver sends:
RRATE (output rate), RSW (output content) and BAUD (it then talks at the new
baud, so a driver that does not reopen at it reads garbage).
"""
from __future__ import annotations

import math
import random
import time

from ...algorithms.sensors import witmotion as wit
from .serial_device import PtySerialDevice, SimulatedSerialSensor, Ticker, garbage

CODE_RATES = {v: k for k, v in wit.RATE_CODES.items()}
CODE_BAUDS = {v: k for k, v in wit.BAUD_CODES.items()}
ORDER = ("time", "accel", "gyro", "angle", "mag", "pressure", "quaternion")


class ImuSim(SimulatedSerialSensor):
    def __init__(self, path, baud=921600, rate_hz=200.0,
                 contents=("time", "accel", "gyro", "angle", "mag"), answer=True,
                 garbage_every_s=0.0, garbage_bytes=0, seed=2):
        self.dev = PtySerialDevice(path, baud, seed=seed)
        self.rate_hz = float(rate_hz)
        self.contents = tuple(contents)
        self.answer = answer
        self.garbage_every_s = float(garbage_every_s or 0)
        self.garbage_bytes = int(garbage_bytes or 0)
        self.garbage_injected = 0
        self.samples_sent = 0
        self.commands = []
        self._rng = random.Random(seed)
        self._inbuf = bytearray()
        self._next_garbage = None
        self._next = None
        # commands are read every 5 ms; samples go out at rate_hz
        self._ticker = Ticker(200.0, self._tick, name="sim-imu")

    def _handle_input(self):
        data = self.dev.read_input()
        if not data:
            return
        self._inbuf += data
        while True:
            i = self._inbuf.find(b"\xff\xaa")
            if i < 0 or len(self._inbuf) - i < 5:
                if i < 0:
                    self._inbuf.clear()
                return
            reg, lo, hi = self._inbuf[i + 2], self._inbuf[i + 3], self._inbuf[i + 4]
            del self._inbuf[:i + 5]
            value = lo | (hi << 8)
            self.commands.append((reg, value))
            if reg == wit.REG_RRATE and value in CODE_RATES:
                self.rate_hz = float(CODE_RATES[value])
            elif reg == wit.REG_RSW:
                self.contents = tuple(n for n in ORDER if wit.RSW_BITS.get(n, 0) & value)
            elif reg == wit.REG_BAUD and value in CODE_BAUDS:
                self.dev.baud = CODE_BAUDS[value]

    def sample(self, t: float) -> bytes:
        k = self.samples_sent
        w = 2 * math.pi * 0.5 * k / 200.0
        q = {}
        if "time" in self.contents:
            q["device_time_s"] = [t]
        if "accel" in self.contents:
            q["accel_g"] = [[0.05 * math.sin(w), 0.02 * math.cos(w), 1.0]]
        if "gyro" in self.contents:
            q["gyro_dps"] = [[0.0, 0.0, 5.0 * math.sin(w)]]
        if "angle" in self.contents:
            q["angle_deg"] = [[0.5 * math.sin(w), 0.3, (10.0 * k / 200.0) % 360 - 180]]
        if "mag" in self.contents:
            q["mag"] = [[120.0, -40.0, 300.0]]
        if "quaternion" in self.contents:
            q["quaternion"] = [[1.0, 0.0, 0.0, 0.0]]
        return wit.encode_packets(**q)

    def _tick(self, now):
        self.dev.attached()          # notice a driver opening the port as soon as it does
        self._handle_input()
        if not self.answer or not self.dev.connected:
            return
        if self._next is None:
            self._next = now
        if now - self._next > 1.0:
            self._next = now
        while now >= self._next:
            self._next += 1.0 / self.rate_hz
            self._emit(now)

    def _emit(self, now):
        if self.garbage_every_s and self.garbage_bytes:
            if self._next_garbage is None:
                self._next_garbage = now + self.garbage_every_s
            elif now >= self._next_garbage:
                self._next_garbage += self.garbage_every_s
                if self.dev.write(garbage(self.garbage_bytes, self._rng), garbage_ok=True):
                    self.garbage_injected += self.garbage_bytes
        data = self.sample(time.time())
        if data and self.dev.write(data) == len(data):
            self.samples_sent += 1

    def stats(self) -> dict:
        d = self.dev
        return {"samples_sent": self.samples_sent, "bytes_sent": len(d.sent),
                "garbage_injected": self.garbage_injected, "garbage_sent": d.garbage_sent,
                "overruns": d.overruns, "rate_hz": self.rate_hz,
                "dropped_unplugged": d.dropped_unplugged}
