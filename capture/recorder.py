"""The recorder: supervises one driver per sensor and keeps the recording
folder valid at every moment (docs/capture.md).

* start: every enabled sensor opens, configures and must answer within its
  ``check_s``; configuration errors are collected and raised together
  (``UserError``), so a wrong port or baud is reported in seconds.
* while recording: a housekeeping thread fsyncs every open file at least
  every ``fsync_s`` (<= 1 s), rewrites ``recording.json`` atomically after
  each rotation and every ``manifest_s``, watches the free disk space and
  updates the per-sensor rates; sensors start and stop on commands from the
  control socket and the keypad; drivers reconnect by themselves.
* stop: drivers stop, files are fsynced and closed, the manifest gets its
  final status (``complete``, ``stopped: ...``, ``failed: ...``).
"""
from __future__ import annotations

import datetime as _dt
import os
import shutil
import socket
import threading
import time
from pathlib import Path

from ..algorithms.progress import SILENT, Cancelled, UserError
from .clock import HostClock
from .config import CaptureConfig, load_config
from .control import ControlServer, KeypadListener, parse_command
from .drivers import DRIVERS, DriverContext
from .storage import SpaceReserve, write_json_atomic

FORMAT = "street2gis-recording"
FORMAT_VERSION = 1
MANIFEST = "recording.json"
LOG = "capture.log"


def _iso(t_ns):
    return _dt.datetime.fromtimestamp(t_ns / 1e9, tz=_dt.timezone.utc).strftime(
        "%Y-%m-%dT%H:%M:%S.%fZ")


class Recorder:
    def __init__(self, config, output, sims=None, echo=None, stdin_keys=True):
        self.cfg: CaptureConfig = config if isinstance(config, CaptureConfig) else load_config(config)
        self.root = Path(output).expanduser().resolve()
        self.rc = self.cfg.recorder
        self.clock = HostClock()
        self.sims = sims
        self._own_sims = False
        self.echo = echo                 # f(line) for log lines (stderr in the CLI)
        self.stdin_keys = stdin_keys     # a "stdin" keypad is allowed (not inside QGIS)
        self.drivers = {}
        self.events = []
        self.status = "new"
        self.stop_reason = None
        self.started_ns = None
        self.ended_ns = None
        self._lock = threading.RLock()
        self._stop_requested = threading.Event()
        self._manifest_dirty = threading.Event()
        self._housekeeper = None
        self._hk_stop = threading.Event()
        self.control = None
        self.keypad = None
        self.reserve = None
        self._logfd = None
        self.disk_full = False

    # ------------------------------------------------------------------ log
    def log(self, text: str) -> None:
        line = f"{_iso(self.clock.now_ns())} {text}"
        if self._logfd is not None:
            try:
                os.write(self._logfd, (line + "\n").encode("utf-8", "replace"))
            except OSError:
                pass
        if self.echo is not None:
            self.echo(line)

    def _event(self, kind, **fields):
        e = {"t_ns": self.clock.now_ns(), "event": kind, **fields}
        with self._lock:
            self.events.append(e)
        self._manifest_dirty.set()
        return e

    def _on_driver_event(self, driver, e):
        fields = " ".join(f"{k}={v}" for k, v in e.items() if k not in ("t_ns", "event"))
        self.log(f"{driver.name}: {e['event']} {fields}".rstrip())
        self._manifest_dirty.set()

    def _on_rotate(self, writer):
        self._manifest_dirty.set()

    def _on_disk_full(self, driver, err):
        with self._lock:
            first = not self.disk_full
            self.disk_full = True
            for d in self.drivers.values():      # freeze every stream, then free the reserve
                d.writer.failed = d.writer.failed or err
        if first:
            if self.reserve is not None:
                self.reserve.release()
            self.log(f"{driver.name}: disk full writing {err.path}: stopping the recording")
            self.request_stop(f"disk full (writing {err.path})")

    # --------------------------------------------------------------- start
    def start(self) -> None:
        if (self.root / MANIFEST).exists():
            raise UserError(f"{self.root} already holds a recording ({MANIFEST}); choose a new "
                            f"output folder (nothing is ever overwritten).")
        self.root.mkdir(parents=True, exist_ok=True)
        free_mb = shutil.disk_usage(self.root).free / (1 << 20)
        need = float(self.rc["min_free_mb"]) + float(self.rc["reserve_mb"])
        if free_mb < need:
            raise UserError(f"{self.root}: only {free_mb:.0f} MB free, the recorder needs at least "
                            f"{need:.0f} MB (recorder.min_free_mb + reserve_mb).")
        try:
            self.reserve = SpaceReserve(self.root, int(float(self.rc["reserve_mb"]) * (1 << 20)))
        except OSError:
            raise UserError(f"{self.root}: cannot write there (disk full or read-only).") from None
        self._logfd = os.open(self.root / LOG, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self.started_ns = self.clock.now_ns()
        self.status = "starting"
        self.log(f"recording into {self.root}")
        if self.cfg.simulate and self.sims is None:
            from .sim import SimulatedDevices
            self.sims = SimulatedDevices(self.cfg, log=self.log)
            self._own_sims = True
            self.sims.start()
        ctx = DriverContext(root=self.root, clock=self.clock, recorder=self.rc, config=self.cfg,
                            sims=self.sims, on_event=self._on_driver_event,
                            on_rotate=self._on_rotate, on_disk_full=self._on_disk_full,
                            log=self.log)
        for s in self.cfg.sensors:
            self.drivers[s.name] = DRIVERS[s.type](s, ctx)
        self._check_bindings()
        self.write_manifest()
        # fsync, manifest and disk watch from the first byte (the start checks record too)
        self._housekeeper = threading.Thread(target=self._housekeeping, name="capture-housekeeping",
                                             daemon=True)
        self._housekeeper.start()
        enabled = [self.drivers[s.name] for s in self.cfg.sensors if s.enabled]
        for d in enabled:
            d.start()
        errors, warnings = [], []
        for d in enabled:
            limit = d.check_s() + 6.0      # the check, then baud probing for the message
            if not d.wait_ready(limit):
                d.error = f"{d.name}: did not finish its start check in {limit:g} s."
            if d.error:
                (errors if d.cfg.required else warnings).append(d.error)
        for w in warnings:
            self.log(f"warning (optional sensor): {w}")
            self._event("sensor failed", message=w)
        if errors:
            self.stop("failed: " + "; ".join(errors))
            raise UserError("Capture could not start:\n" + "\n".join(f"- {e}" for e in errors))
        self.status = "recording"
        self._event("recording started", sensors=[d.name for d in enabled if d.running])
        self._start_controls()
        self.write_manifest()

    def _check_bindings(self):
        kp = self.rc.get("keypad")
        if not kp:
            return
        if not isinstance(kp, dict) or "device" not in kp:
            raise UserError("recorder.keypad must be {\"device\": ..., \"keys\": {KEY: command}}.")
        for key, cmd in (kp.get("keys") or {}).items():
            try:
                parse_command(cmd, list(self.drivers))
            except UserError as err:
                raise UserError(f"recorder.keypad.keys.{key}: {err}.") from None

    def _start_controls(self):
        path = self.rc.get("control_socket")
        if path:
            p = Path(path)
            p = p if p.is_absolute() else self.root / p
            if len(os.fsencode(str(p))) > 100:
                p = Path("/tmp") / f"street2gis-capture-{os.getpid()}.sock"
            try:
                self.control = ControlServer(p, self.command, log=self.log)
                self.log(f"control socket: {p}")
            except (UserError, OSError) as err:
                self.log(f"warning: no control socket ({err})")
        kp = self.rc.get("keypad")
        if kp:
            dev = kp["device"]
            if dev == "stdin" and not self.stdin_keys:
                self.log("keypad on stdin ignored here (use a FIFO or an input device)")
                return
            if dev != "stdin" and not str(dev).startswith("/dev/"):
                dev = str(self.cfg.resolve_path(dev))
            try:
                self.keypad = KeypadListener(dev, self.key, log=self.log)
                self.log(f"keypad: {dev}")
            except UserError as err:
                self.log(f"warning: no keypad ({err})")
                self._event("warning", message=str(err))

    # -------------------------------------------------------------- commands
    def key(self, name: str) -> dict:
        keys = (self.rc.get("keypad") or {}).get("keys") or {}
        cmd = keys.get(name)
        self.log(f"key {name}: {cmd or 'not bound'}")
        if cmd is None:
            return {"ok": False, "error": f"key {name!r} is not bound"}
        return self.command(cmd, source=f"key {name}")

    def command(self, text: str, source: str = "control") -> dict:
        try:
            verb, arg = parse_command(text, list(self.drivers))
        except UserError as err:
            return {"ok": False, "error": str(err)}
        if verb == "status":
            return {"ok": True, "status": self.snapshot()}
        if verb == "key":
            return self.key(arg)
        self._event("command", command=text, source=source)
        if verb in ("quit",) or (verb == "stop" and not arg):
            self.request_stop(f"stop command ({source})")
            return {"ok": True}
        if verb == "rotate":
            for d in self.drivers.values():
                if hasattr(d.writer, "request_rotate"):
                    d.writer.request_rotate()
            return {"ok": True}
        if verb == "mark":
            self._event("mark", text=arg)
            return {"ok": True}
        names = list(self.drivers) if arg == "all" else [arg]
        done = {}
        for n in names:
            d = self.drivers[n]
            want = (not d.running) if verb == "toggle" else (verb == "start")
            if want and not d.running and not self.disk_full:
                d.start()
                d.wait_ready(d.check_s() + 1.0)
                done[n] = d.state if not d.error else f"failed: {d.error}"
            elif not want and d.running:
                d.stop()
                d.state = "stopped by user"
                done[n] = d.state
            self.log(f"{n}: {verb} -> {d.state}")
        self._manifest_dirty.set()
        return {"ok": True, "sensors": done}

    def request_stop(self, reason: str) -> None:
        if not self._stop_requested.is_set():
            self.stop_reason = reason
            self._stop_requested.set()

    # ---------------------------------------------------------- housekeeping
    def _housekeeping(self):
        fsync_s = float(self.rc["fsync_s"])
        manifest_s = float(self.rc["manifest_s"] or 5.0)
        log_s = float(self.rc["log_status_s"] or 0)
        t_sync = t_manifest = t_space = t_log = time.monotonic()
        while not self._hk_stop.wait(min(0.1, fsync_s / 2)):
            now = time.monotonic()
            if now - t_sync >= fsync_s * 0.9:
                t_sync = now
                self.sync()
            if now - t_space >= 1.0:
                t_space = now
                now_ns = self.clock.now_ns()
                for d in self.drivers.values():
                    d.update_rate(now_ns)
                try:
                    free_mb = shutil.disk_usage(self.root).free / (1 << 20)
                except OSError:
                    free_mb = float("inf")
                if free_mb < float(self.rc["min_free_mb"]):
                    self.log(f"only {free_mb:.1f} MB free: stopping the recording")
                    self.request_stop(f"disk nearly full ({free_mb:.1f} MB free)")
            if self._manifest_dirty.is_set() or now - t_manifest >= manifest_s:
                self.sync()      # what the manifest lists is on the disk first
                t_manifest = now
                self.write_manifest()
            if log_s and now - t_log >= log_s:
                t_log = now
                self.log("status " + self.rates_text())

    def sync(self):
        for d in list(self.drivers.values()):
            try:
                d.writer.sync()
            except OSError:
                pass
        if self._logfd is not None:
            try:
                os.fsync(self._logfd)
            except OSError:
                pass

    # -------------------------------------------------------------- manifest
    def snapshot(self) -> dict:
        return {"status": self.status, "stop_reason": self.stop_reason,
                "elapsed_s": round((self.clock.now_ns() - (self.started_ns or 0)) / 1e9, 3),
                "sensors": {n: d.status() for n, d in self.drivers.items()}}

    def manifest(self) -> dict:
        sensors = {}
        for n, d in self.drivers.items():
            entry = d.manifest_entry()
            if any(s.get("bytes") for s in entry["segments"]):
                if d.TYPE == "ouster" and (self.root / n / "metadata.json").exists():
                    entry["files"] = [f"{n}/metadata.json"] + entry["files"]
                    entry["scans"] = f"{n}/index.csv"
                sensors[n] = entry
        with self._lock:
            events = list(self.events)
        return {"format": FORMAT, "format_version": FORMAT_VERSION,
                "created_utc": _iso(self.started_ns or self.clock.now_ns()),
                "host": {"name": socket.gethostname(), **self.clock.describe()},
                "capture": {"status": self.status, "stop_reason": self.stop_reason,
                            "started_ns": self.started_ns, "updated_ns": self.clock.now_ns(),
                            "ended_ns": self.ended_ns, "log": LOG,
                            "control_socket": self.control.path if self.control else None,
                            "software": "street2gis capture", "events": events,
                            "config": self.cfg.raw},
                "sensors": sensors}

    def write_manifest(self) -> None:
        with self._lock:
            self._manifest_dirty.clear()
            try:
                write_json_atomic(self.root / MANIFEST, self.manifest())
            except OSError as err:
                if self.reserve is not None and self.reserve.active:
                    self.reserve.release()
                    try:
                        write_json_atomic(self.root / MANIFEST, self.manifest())
                        return
                    except OSError:
                        pass
                self.log(f"manifest not written: {err}")

    # ------------------------------------------------------------------ run
    def rates_text(self) -> str:
        parts = []
        for n, d in self.drivers.items():
            if d.running or d.counters["units"]:
                parts.append(f"{n} {d.rate_hz:.1f} {d.UNIT}/s" + ("" if d.running else f" ({d.state})"))
        return ", ".join(parts) or "no sensor running"

    def run(self, duration_s: float = 0.0, progress=SILENT, poll_s: float = 0.5) -> None:
        """Record until *duration_s* has passed (0: until a stop command, a
        cancel, a full disk or every sensor failing)."""
        t0 = time.monotonic()
        while not self._stop_requested.wait(poll_s):
            elapsed = time.monotonic() - t0
            text = f"{elapsed:.0f} s: {self.rates_text()}"
            try:
                progress(min(elapsed / duration_s, 1.0) if duration_s else 0.0, text)
            except Cancelled:
                self.request_stop("cancelled by the user")
                break
            if duration_s and elapsed >= duration_s:
                self.request_stop("duration reached")
                break
            if not any(d.running for d in self.drivers.values()) and \
                    not any(d.state == "stopped by user" for d in self.drivers.values()):
                self.request_stop("every sensor stopped")
                break

    def stop(self, reason: str | None = None) -> None:
        if self.status in ("complete", "stopped", "failed") or self.status.startswith(("stopped", "failed")):
            return
        reason = reason or self.stop_reason or "stopped"
        self.stop_reason = self.stop_reason or reason
        if self.keypad is not None:
            self.keypad.close()
        if self.control is not None:
            self.control.close()
        if self._own_sims and self.sims is not None:
            self.sims.quiesce()          # simulated devices stop sending; drivers read the rest
        for d in self.drivers.values():
            d._stop.set()
        for d in self.drivers.values():
            d.stop()
        self._hk_stop.set()
        if self._housekeeper is not None:
            self._housekeeper.join(5.0)
        self.sync()
        self.ended_ns = self.clock.now_ns()
        if reason.startswith("failed"):
            self.status = reason
        elif self.disk_full:
            self.status = f"stopped: {self.stop_reason}"
        elif self.stop_reason in ("duration reached", "every sensor stopped") or \
                self.stop_reason.startswith(("stop command", "cancelled", "SIG")):
            self.status = "complete"
        else:
            self.status = f"stopped: {self.stop_reason}"
        self._event("recording stopped", reason=self.stop_reason)
        self.log(f"recording {self.status}: " + self.rates_text())
        if self.reserve is not None:
            self.reserve.release()
        self.write_manifest()
        if self._own_sims and self.sims is not None:
            self.sims.stop()
        if self._logfd is not None:
            try:
                os.fsync(self._logfd)
            except OSError:
                pass
            os.close(self._logfd)
            self._logfd = None

    def summary(self) -> dict:
        return {"output": str(self.root), "manifest": str(self.root / MANIFEST),
                "status": self.status, "stop_reason": self.stop_reason,
                "duration_s": round(((self.ended_ns or self.clock.now_ns()) - self.started_ns) / 1e9, 3)
                if self.started_ns else 0.0,
                "sensors": {n: d.status() for n, d in self.drivers.items()}}


def record(config, output, duration_s=0.0, progress=None, sims=None, echo=None,
           on_started=None, stdin_keys=True) -> dict:
    """Start, record for *duration_s* (0 = until stopped) and stop cleanly.
    Raises UserError when the sensors cannot start (the messages say why)."""
    progress = progress or SILENT
    rec = Recorder(config, output, sims=sims, echo=echo, stdin_keys=stdin_keys)
    rec.start()
    try:
        if on_started is not None:
            on_started(rec)
        rec.run(duration_s, progress)
    finally:
        rec.stop()
    return rec.summary()
