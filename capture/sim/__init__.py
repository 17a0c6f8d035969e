"""Simulated devices, to try and test capture without hardware.

A configuration's ``"simulate"`` section starts one simulated device per
named sensor; the sensor then uses ``"port": "sim://NAME"`` (serial),
``"hostname": "sim://NAME"`` (Ouster) or ``"device": "sim://NAME"``
(camera). The kind follows the sensor's ``type``:

=========  =================================================================
ublox      pty serial device: synthetic walk or a real UBX/NMEA log replayed
witmotion  pty serial device: WitMotion packets at the output rate
ouster     UDP replay of a pcap + metadata JSON on loopback (ouster-sdk)
uvc        camera from an image folder or a generated test pattern
=========  =================================================================
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from ...algorithms.progress import UserError
from ..config import merge_options

SIM_DEFAULTS = {
    "ublox": {"source": "synthetic", "rate_hz": 1.0, "loop": True, "baud": None, "answer": True,
              "garbage_every_s": 0.0, "garbage_bytes": 0, "nak": False},
    "witmotion": {"baud": None, "rate_hz": None, "contents": ["time", "accel", "gyro", "angle", "mag"],
                  "answer": True, "garbage_every_s": 0.0, "garbage_bytes": 0},
    "ouster": {"pcap": None, "metadata": None, "fps": None, "loop": True},
    "uvc": {"folder": None, "fps": None, "width": 640, "height": 240, "count": None},
}


class SimulatedDevices:
    def __init__(self, cfg, log=print):
        self.cfg = cfg
        self.log = log
        self.dir = Path(tempfile.mkdtemp(prefix="street2gis-sim-"))
        self.devices = {}
        self._endpoints = {}

    def has(self, name):
        return name in self._endpoints

    def endpoint(self, name):
        return self._endpoints[name]

    def start(self):
        try:
            for name, opts in self.cfg.simulate.items():
                sensor = self.cfg.sensor(name)
                kind = sensor.type
                if kind not in SIM_DEFAULTS:
                    raise UserError(f"simulate.{name}: no simulated device for type {kind}.")
                o = merge_options(f"simulate.{name}", opts or {}, SIM_DEFAULTS[kind])
                try:
                    self._start_one(name, kind, o, sensor.options)
                except UserError as err:
                    if sensor.required:
                        raise
                    self.log(f"warning: simulated {name} not started (optional sensor): {err}")
        except Exception:
            self.stop()
            raise
        return self

    def _start_one(self, name, kind, o, sensor_opts):
        if kind == "ublox":
            from .gnss import GnssSim
            src = o["source"]
            if src != "synthetic":
                src = self.cfg.resolve_path(src)
                if not src.is_file():
                    raise UserError(f"simulate.{name}: GNSS log {src} does not exist.")
            dev = GnssSim(self.dir / name, baud=o["baud"] or sensor_opts["baud"], source=str(src),
                          rate_hz=o["rate_hz"], loop=o["loop"], answer=o["answer"],
                          garbage_every_s=o["garbage_every_s"], garbage_bytes=o["garbage_bytes"],
                          nak=o["nak"])
            self._endpoints[name] = dev.path
        elif kind == "witmotion":
            from .imu import ImuSim
            rate = o["rate_hz"] or (10.0 if sensor_opts.get("configure") else
                                    sensor_opts.get("rate_hz") or 10.0)
            dev = ImuSim(self.dir / name, baud=o["baud"] or sensor_opts["baud"], rate_hz=rate,
                         contents=o["contents"], answer=o["answer"],
                         garbage_every_s=o["garbage_every_s"], garbage_bytes=o["garbage_bytes"])
            self._endpoints[name] = dev.path
        elif kind == "ouster":
            from .ouster import OusterReplay
            paths = {}
            for key in ("pcap", "metadata"):
                if not o[key]:
                    raise UserError(f"simulate.{name}: \"{key}\" is required (an Ouster pcap and "
                                    f"its metadata JSON).")
                paths[key] = self.cfg.resolve_path(o[key])
                if not paths[key].is_file():
                    raise UserError(f"simulate.{name}: {key} file {paths[key]} does not exist.")
            dev = OusterReplay(paths["pcap"], paths["metadata"], fps=o["fps"], loop=o["loop"])
            self._endpoints[name] = dev
        else:  # uvc
            from .camera import CameraEndpoint
            folder = self.cfg.resolve_path(o["folder"]) if o["folder"] else None
            if folder is not None and not folder.is_dir():
                raise UserError(f"simulate.{name}: image folder {folder} does not exist.")
            dev = CameraEndpoint(folder, fps=o["fps"] or sensor_opts.get("fps") or 15.0,
                                 size=(int(o["width"]), int(o["height"])), count=o["count"])
            self._endpoints[name] = dev
        dev.start()
        self.devices[name] = dev
        self.log(f"simulated {kind} {name}: {self._endpoints[name] if kind in ('ublox', 'witmotion') else type(dev).__name__}")

    def quiesce(self, timeout: float = 1.0) -> None:
        """Stop sending and wait until the drivers have read what was sent."""
        for d in self.devices.values():
            q = getattr(d, "quiesce", None)
            if q is not None:
                q(timeout)

    def stats(self) -> dict:
        return {n: d.stats() for n, d in self.devices.items() if hasattr(d, "stats")}

    def stop(self):
        for d in self.devices.values():
            try:
                d.stop()
            except Exception:
                pass
        shutil.rmtree(self.dir, ignore_errors=True)
