"""The capture configuration file (JSON; capture/example_config.json,
docs/capture.md).

::

    {"recorder": {...},                      # optional, defaults below
     "sensors": [{"name": "gnss", "type": "ublox", "port": "/dev/ttyACM0", ...}, ...],
     "simulate": {"gnss": {...}, ...}}       # optional simulated devices (sim://NAME)

Keys starting with ``_`` are comments. Unknown keys are errors (a typo must
not silently fall back to a default on the scooter). Relative paths are
relative to the configuration file.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..algorithms.progress import UserError
from .drivers import DRIVERS

RECORDER_DEFAULTS = {
    "rotate_s": 60.0,          # start a new segment of every byte stream this often
    "rotate_mb": 512.0,        # ... or when a segment reaches this size
    "fsync_s": 0.5,            # fsync every open file at least this often (<= 1 s)
    "manifest_s": 5.0,         # refresh recording.json this often (and at every rotation)
    "min_free_mb": 200.0,      # stop cleanly when the disk has less free space than this
    "reserve_mb": 4.0,         # space kept back to close the recording on a full disk
    "check_s": 3.0,            # a sensor must answer within this time at start
    "reconnect_poll_s": 0.05,  # how often an unplugged device is looked for
    "control_socket": "control.sock",   # UNIX socket (in OUTPUT unless absolute); null = off
    "keypad": None,            # {"device": ..., "keys": {"KEY_1": "toggle gnss", ...}}
    "log_status_s": 10.0,      # write a status line to capture.log this often
}

NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


@dataclass
class SensorConfig:
    name: str
    type: str
    options: dict
    enabled: bool = True
    required: bool = True


@dataclass
class CaptureConfig:
    sensors: list
    recorder: dict
    simulate: dict = field(default_factory=dict)
    path: Path | None = None
    raw: dict = field(default_factory=dict)

    @property
    def base(self) -> Path:
        return self.path.parent if self.path else Path.cwd()

    def resolve_path(self, value) -> Path:
        """A path from the configuration: relative paths are relative to its file."""
        p = Path(str(value)).expanduser()
        return p if p.is_absolute() else (self.base / p)

    def sensor(self, name) -> SensorConfig:
        for s in self.sensors:
            if s.name == name:
                return s
        raise KeyError(name)


def _strip_comments(d):
    if isinstance(d, dict):
        return {k: _strip_comments(v) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, list):
        return [_strip_comments(v) for v in d]
    return d


def merge_options(where: str, given: dict, defaults: dict) -> dict:
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise UserError(f"{where}: unknown option(s) {', '.join(unknown)}; "
                        f"known: {', '.join(sorted(defaults))}.")
    out = dict(defaults)
    out.update(given)
    return out


def load_config(source) -> CaptureConfig:
    """Read and check a configuration: a path to a JSON file or a dict."""
    path = None
    if isinstance(source, dict):
        raw = source
    else:
        path = Path(source)
        if not path.is_file():
            raise UserError(f"Capture configuration {path} does not exist.")
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise UserError(f"Capture configuration {path} is not valid JSON: {err}") from None
        path = path.resolve()
    if not isinstance(raw, dict):
        raise UserError("A capture configuration is a JSON object with a \"sensors\" list.")
    data = _strip_comments(raw)
    extra = sorted(set(data) - {"recorder", "sensors", "simulate"})
    if extra:
        raise UserError(f"Capture configuration: unknown section(s) {', '.join(extra)}; "
                        f"known: recorder, sensors, simulate.")
    recorder = merge_options("recorder", data.get("recorder") or {}, RECORDER_DEFAULTS)
    for key in ("rotate_s", "rotate_mb", "fsync_s", "check_s", "reconnect_poll_s"):
        v = recorder[key]
        if not isinstance(v, (int, float)) or v < 0:
            raise UserError(f"recorder.{key} must be a number >= 0, not {v!r}.")
    if not 0 < recorder["fsync_s"] <= 1.0:
        raise UserError(f"recorder.fsync_s must be in (0, 1] seconds, not {recorder['fsync_s']}.")
    sensors_raw = data.get("sensors")
    if not isinstance(sensors_raw, list) or not sensors_raw:
        raise UserError("Capture configuration: \"sensors\" must be a non-empty list.")
    sensors, seen = [], set()
    for i, s in enumerate(sensors_raw):
        if not isinstance(s, dict):
            raise UserError(f"sensors[{i}] must be an object, not {s!r}.")
        name = s.get("name")
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise UserError(f"sensors[{i}]: \"name\" must be lower-case letters, digits or _ "
                            f"(it names the sensor's folder), not {name!r}.")
        if name in seen:
            raise UserError(f"sensors: the name {name!r} is used twice.")
        seen.add(name)
        kind = s.get("type")
        if kind not in DRIVERS:
            raise UserError(f"sensor {name}: type {kind!r} is not one of "
                            f"{', '.join(sorted(DRIVERS))}.")
        opts = {k: v for k, v in s.items() if k not in ("name", "type", "enabled", "required")}
        driver = DRIVERS[kind]
        opts = merge_options(f"sensor {name} ({kind})", opts, driver.DEFAULTS)
        driver.validate(name, opts)
        sensors.append(SensorConfig(name=name, type=kind, options=opts,
                                    enabled=bool(s.get("enabled", True)),
                                    required=bool(s.get("required", True))))
    if not any(s.enabled for s in sensors):
        raise UserError("Capture configuration: every sensor is disabled.")
    simulate = data.get("simulate") or {}
    if not isinstance(simulate, dict):
        raise UserError("\"simulate\" must be an object {sensor name: options}.")
    for name in simulate:
        if name not in seen:
            raise UserError(f"simulate.{name}: there is no sensor named {name!r}.")
    return CaptureConfig(sensors=sensors, recorder=recorder, simulate=simulate, path=path,
                         raw=raw)
