"""A sound card input (the Tascam DR-07X as a USB audio interface, a USB
microphone) through ``sounddevice`` (PortAudio), an optional package.

Samples are stored as 16- or 32-bit PCM WAV segments ``NAME/NAME.NNNN.wav``
whose byte index gives the host time of every block (``(offset - 44) /
block_align`` is the sample number); the WAV sizes are set when a segment
closes (``readback.recover`` sets them after a crash).
"""
from __future__ import annotations

import queue

from .base import ConfigError, Driver
from ..storage import ByteStreamWriter, patch_wav_sizes, wav_header

MISSING = ("a WAV input needs the Python package sounddevice and the PortAudio library "
           "(pip install sounddevice; apt install libportaudio2).")


def _sounddevice():
    try:
        import sounddevice
    except (ImportError, OSError):
        return None
    return sounddevice


class WavDriver(Driver):
    TYPE = "wav"
    UNIT = "blocks"
    MODEL = "sound card"
    DEFAULTS = {"device": None,        # sounddevice device name or index; null: default input
                "sample_rate": 48000, "channels": 2, "bits": 16,
                "block": 1024,         # frames per block (one index row each)
                "check_s": None, "model": None, "serial": None}

    @classmethod
    def validate(cls, name, opts):
        if opts["bits"] not in (16, 32):
            raise ConfigError(f"sensor {name}: bits must be 16 or 32.")

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        self._q = queue.Queue()
        self.stream = None
        self.overflows = 0
        self.info.update({"model": self.opt["model"] or self.MODEL, "serial": self.opt["serial"],
                          "sample_rate": self.opt["sample_rate"], "channels": self.opt["channels"],
                          "bits": self.opt["bits"]})

    def make_writer(self):
        r = self.ctx.recorder
        o = self.opt
        return ByteStreamWriter(
            self.ctx.root, self.name, self.name, ".wav", r["rotate_s"], int(r["rotate_mb"] * (1 << 20)),
            header=lambda t: wav_header(int(o["sample_rate"]), int(o["channels"]), o["bits"] // 8),
            on_rotate=self.ctx.on_rotate, finalize=patch_wav_sizes)

    def _callback(self, indata, frames, time_info, status):
        # PortAudio's thread: only hand the block over (stamped on arrival)
        self._q.put((self.clock.now_ns(), bytes(indata), bool(status)))

    def setup(self):
        sd = _sounddevice()
        if sd is None:
            raise ConfigError(f"{self.name}: {MISSING}")
        dtype = "int16" if self.opt["bits"] == 16 else "int32"
        try:
            self.stream = sd.RawInputStream(samplerate=int(self.opt["sample_rate"]),
                                            channels=int(self.opt["channels"]), dtype=dtype,
                                            blocksize=int(self.opt["block"]),
                                            device=self.opt["device"], callback=self._callback)
            self.stream.start()
        except Exception as err:
            try:
                names = "; ".join(f"{i}: {d['name']}" for i, d in enumerate(sd.query_devices())
                                  if d.get("max_input_channels", 0) > 0)
            except Exception:
                names = "?"
            raise ConfigError(f"{self.name}: cannot open the sound input {self.opt['device']!r} at "
                              f"{self.opt['sample_rate']} Hz x {self.opt['channels']} channels "
                              f"({err}). Inputs: {names or 'none'}.") from None
        try:
            self._take(self._q.get(timeout=self.check_s()))
        except queue.Empty:
            raise ConfigError(f"{self.name}: the sound input gave no samples in "
                              f"{self.check_s():g} s.") from None

    def _take(self, item):
        t, data, overflow = item
        if overflow:
            self.overflows += 1
            self.event("warning", message="input overflow (PortAudio dropped samples)")
        self.record(data, t)
        self.counters["units"] += 1

    def loop(self):
        while not self.stopping:
            try:
                self._take(self._q.get(timeout=0.1))
            except queue.Empty:
                continue
        while True:            # what PortAudio delivered before the stop
            try:
                self._take(self._q.get_nowait())
            except queue.Empty:
                break

    def teardown(self):
        if self.stream is not None:
            try:
                self.stream.stop()
                self.stream.close()
            finally:
                self.stream = None
        while not self._q.empty():
            try:
                self._take(self._q.get_nowait())
            except Exception:
                break

    def extra_status(self):
        return {"overflows": self.overflows}
