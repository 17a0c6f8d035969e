"""Driver base: one thread per sensor that opens the device, checks it
answers, then reads and writes until stopped, reconnecting when the device
goes away. Live status: counters, rate, gaps, errors."""
from __future__ import annotations

import threading
import traceback
from dataclasses import dataclass
from pathlib import Path

from ...algorithms.progress import UserError
from ..storage import DiskFull


class ConfigError(UserError):
    """A sensor cannot be used as configured (no such port, no answer,
    wrong baud, missing package): the message says what to change."""


@dataclass
class DriverContext:
    root: Path                 # the recording folder
    clock: object              # HostClock
    recorder: dict             # recorder options
    config: object             # CaptureConfig
    sims: object = None        # SimulatedDevices (sim:// endpoints) or None
    on_event: object = None    # f(driver, event dict)
    on_rotate: object = None   # f(writer)
    on_disk_full: object = None  # f(driver, DiskFull)
    log: object = print

    def resolve(self, value):
        """``sim://NAME`` -> the simulated device's endpoint; anything else as is."""
        if isinstance(value, str) and value.startswith("sim://"):
            name = value[len("sim://"):]
            if self.sims is None or not self.sims.has(name):
                raise ConfigError(f"{value}: no simulated device {name!r} is running (add "
                                  f"\"{name}\" to the configuration's \"simulate\" section).")
            return self.sims.endpoint(name)
        return value


class Driver:
    TYPE = ""
    DEFAULTS: dict = {}
    UNIT = "messages"           # what ``rate_hz`` counts
    MODEL = ""

    @classmethod
    def validate(cls, name: str, opts: dict) -> None:
        """Raise UserError for options that cannot work (checked at load)."""

    def __init__(self, cfg, ctx: DriverContext):
        self.cfg = cfg
        self.name = cfg.name
        self.opt = cfg.options
        self.ctx = ctx
        self.clock = ctx.clock
        self.state = "idle"
        self.error = None
        self.events: list[dict] = []
        self.info: dict = {"model": self.MODEL}
        self.counters = {"bytes": 0, "chunks": 0, "units": 0, "garbage_bytes": 0,
                         "bad_messages": 0, "errors": 0, "reconnects": 0}
        self.last_data_ns = None
        self.first_data_ns = None
        self.rate_hz = 0.0
        self._rate_prev = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = None
        self.writer = self.make_writer()

    # ------------------------------------------------------------ subclass API
    def make_writer(self):
        raise NotImplementedError

    def setup(self) -> None:
        """Open the device, configure it and check that it answers (raise
        ConfigError with a clear message otherwise)."""
        raise NotImplementedError

    def loop(self) -> None:
        """Read and write until ``self.stopping``."""
        raise NotImplementedError

    def teardown(self) -> None:
        """Close the device."""

    def extra_status(self) -> dict:
        return {}

    # ------------------------------------------------------------------ helpers
    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def check_s(self) -> float:
        v = self.opt.get("check_s")
        return float(v if v is not None else self.ctx.recorder["check_s"])

    def event(self, kind: str, **fields) -> dict:
        entry = {"t_ns": self.clock.now_ns(), "event": kind, **fields}
        self.events.append(entry)
        if self.ctx.on_event is not None:
            self.ctx.on_event(self, entry)
        return entry

    def record(self, data, t_ns: int) -> None:
        """Store one received chunk (bytes as received) with its host time."""
        self.writer.write(data, t_ns)
        self.counters["bytes"] += len(data)
        self.counters["chunks"] += 1
        self.last_data_ns = t_ns
        if self.first_data_ns is None:
            self.first_data_ns = t_ns

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._ready.clear()
        self.error = None
        self.state = "starting"
        self._thread = threading.Thread(target=self._run, name=f"capture-{self.name}",
                                        daemon=True)
        self._thread.start()

    def wait_ready(self, timeout: float) -> bool:
        return self._ready.wait(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        try:
            try:
                self.setup()
            except DiskFull:
                raise
            except ConfigError as err:
                self.error = str(err)
                self.state = "failed"
                return
            except Exception as err:  # a driver bug or an unexpected device error
                self.error = f"{self.name}: {type(err).__name__}: {err}"
                self.ctx.log(traceback.format_exc())
                self.state = "failed"
                return
            finally:
                self._ready.set()
            self.state = "recording"
            self.event("recording")
            self.loop()
            self.state = "stopped"
        except DiskFull as err:
            self.state = "stopped (disk full)"
            self.error = str(err)
            if self.ctx.on_disk_full is not None:
                self.ctx.on_disk_full(self, err)
        except Exception as err:
            self.counters["errors"] += 1
            self.error = f"{self.name}: {type(err).__name__}: {err}"
            self.ctx.log(traceback.format_exc())
            self.state = "failed"
            self.event("failed", error=self.error)
        finally:
            try:
                self.teardown()
            except Exception:
                pass
            try:
                self.writer.close()
            except OSError:
                pass
            self._ready.set()

    # ------------------------------------------------------------------ status
    def update_rate(self, now_ns: int) -> None:
        units = self.counters["units"]
        if self._rate_prev is not None:
            t0, u0 = self._rate_prev
            if now_ns - t0 >= 0.5e9:
                self.rate_hz = (units - u0) / ((now_ns - t0) / 1e9)
                self._rate_prev = (now_ns, units)
        else:
            self._rate_prev = (now_ns, units)

    def status(self) -> dict:
        gaps = [e for e in self.events if e["event"] in ("reconnected", "gap")]
        mean = None
        if self.first_data_ns is not None and self.last_data_ns > self.first_data_ns:
            mean = round((self.counters["units"] - 1) / ((self.last_data_ns - self.first_data_ns) / 1e9), 3)
        return {"name": self.name, "type": self.TYPE, "state": self.state,
                "rate_hz": round(self.rate_hz, 2), "mean_rate_hz": mean, "unit": self.UNIT,
                **self.counters,
                "gaps": len(gaps), "error": self.error, **self.extra_status()}

    def manifest_entry(self) -> dict:
        entry = {k: v for k, v in self.info.items() if v is not None}
        entry.update({"driver": self.TYPE, "files": self.writer.files(),
                      "segments": self.writer.segments(), "status": self.status(),
                      "events": list(self.events)})
        return entry
