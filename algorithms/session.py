"""The session GeoPackage (DESIGN.md contract 2; docs/session-format.md).

What import writes and every later step reads: ``trajectory`` (GNSS fixes),
``frames_<stream>`` (one per frame stream), ``imu``, ``sync``,
``calibration``, ``audio_events`` and ``session`` (key/value: format
version, sources, import reports). Points are EPSG:4326; times are the host
clock in integer ns (``host_time_ns``) plus ``time_utc`` for QGIS's temporal
controller.

Written with GDAL/OGR (the GPKG driver of the GDAL that QGIS uses) into a
temporary file beside the target and renamed onto it at the end, so a failed
or cancelled run never leaves a half-written GeoPackage; updates (sync,
calibration) copy, change and rename the same way.
"""
from __future__ import annotations

import contextlib
import json
import traceback
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .geopackage import atomic_gpkg, ogr_field_type, ogr_modules, open_geopackage, write_columns
from .progress import SILENT, UserError

FORMAT = "street2gis-session"
FORMAT_VERSION = 1

TRAJECTORY = "trajectory"
IMU = "imu"
SYNC = "sync"
CALIBRATION = "calibration"
AUDIO_EVENTS = "audio_events"
INFO = "session"
FRAMES_PREFIX = "frames_"
# The frame streams import writes (frames_<stream>), reference first.
FRAME_STREAMS = ("stereo", "camera", "lidar", "images", "video")

# calibration rows: one per estimated quantity
CALIBRATION_FIELDS = {"name": "", "kind": "", "stream": "", "reference": "", "offset_ns": 0,
                      "confidence": 0.0, "method": "", "value_json": "", "created_utc": ""}
AUDIO_EVENT_FIELDS = {"host_time_ns": 0, "duration_s": 0.0, "class": "", "code": 0,
                      "confidence": 0.0, "source": "", "geotag": ""}
SYNC_FIELDS = {"reference": "", "reference_frame": 0, "reference_time_ns": 0, "stream": "",
               "frame": 0, "time_ns": 0, "gap_ms": 0.0, "matched": True}


def frames_layer(stream: str) -> str:
    return f"{FRAMES_PREFIX}{stream}"


# --------------------------------------------------------------------- writing
def write_session(path, trajectory: dict, frames: dict, imu: dict | None = None,
                  info: dict | None = None, sync: dict | None = None,
                  calibration: list | None = None, audio_events: dict | None = None,
                  progress=SILENT) -> str:
    """Write a complete session GeoPackage atomically.

    ``trajectory``: columns incl. ``lat``, ``lon``, ``host_time_ns``.
    ``frames``: {stream: columns incl. ``host_time_ns``, ``lat``, ``lon``}.
    ``imu``: columns incl. ``host_time_ns`` (a table).
    ``info``: key -> JSON-able value (written to the ``session`` table).
    """
    ogr, _ = ogr_modules()
    path = Path(path)
    if path.suffix.lower() != ".gpkg":
        raise UserError(f"The session must be a GeoPackage (.gpkg), not {path.name}.")
    layers = [(TRAJECTORY, trajectory, True)]
    layers += [(frames_layer(s), cols, True) for s, cols in frames.items()]
    if imu:
        layers.append((IMU, imu, False))
    n = len(layers) + 3
    with atomic_gpkg(path) as tmp:
        drv = ogr.GetDriverByName("GPKG")
        ds = drv.CreateDataSource(str(tmp))
        try:
            for k, (name, cols, spatial) in enumerate(layers):
                cols = dict(cols)
                lonlat = (cols.pop("lon"), cols.pop("lat")) if spatial else None
                if spatial:  # keep lat/lon as attributes too (CSV export, queries)
                    cols["lat"], cols["lon"] = lonlat[1], lonlat[0]
                write_columns(ds, name, cols, lonlat, progress=progress.sub(k / n, (k + 1) / n))
            write_columns(ds, SYNC, sync or {}, None, time_field="", empty_schema=SYNC_FIELDS)
            _write_calibration(ds, calibration or [])
            ev = dict(audio_events or {})
            lonlat = (ev.pop("lon"), ev.pop("lat")) if ev else (np.zeros(0), np.zeros(0))
            write_columns(ds, AUDIO_EVENTS, ev, lonlat, empty_schema=AUDIO_EVENT_FIELDS)
            info = dict(info or {})
            info.setdefault("format", FORMAT)
            info.setdefault("format_version", FORMAT_VERSION)
            info.setdefault("created_utc", datetime.now(timezone.utc).isoformat(timespec="seconds"))
            _write_info(ds, info)
            progress.check()
        except BaseException as err:
            # frames of the traceback hold the dataset: free them so it closes
            # before the temporary file is removed
            traceback.clear_frames(err.__traceback__)
            raise
        finally:
            ds = None  # close before rename
    return str(path)


def _write_info(ds, info: dict):
    keys = list(info)
    write_columns(ds, INFO, {"key": np.array(keys, dtype=object),
                            "value": np.array([json.dumps(info[k]) for k in keys], dtype=object)},
                 None, time_field="")


def _write_calibration(ds, rows: list):
    cols = {k: [] for k in CALIBRATION_FIELDS}
    for r in rows:
        for k, default in CALIBRATION_FIELDS.items():
            v = r.get(k, default)
            if k == "value_json" and not isinstance(v, str):
                v = json.dumps(v)
            cols[k].append(v)
    arrays = {}
    for k, default in CALIBRATION_FIELDS.items():
        if isinstance(default, str):
            arrays[k] = np.array(cols[k], dtype=object)
        elif isinstance(default, int):
            arrays[k] = np.array(cols[k], dtype=np.int64)
        else:
            arrays[k] = np.array(cols[k], dtype=np.float64)
    write_columns(ds, CALIBRATION, arrays, None, time_field="")


# --------------------------------------------------------------------- reading
@contextlib.contextmanager
def _damaged_session(path):
    """A page SQLite cannot read ("database disk image is malformed"), or a
    value that is not the JSON the session stores: one clear error."""
    try:
        yield
    except (RuntimeError, ValueError, KeyError, TypeError) as err:
        raise UserError(f"The session {path} is damaged ({type(err).__name__}: {err}). Run "
                        "Import recording again to rebuild it from the recording.") from err


def open_session(path):
    return open_geopackage(path, "Session GeoPackage", "Import recording", (INFO,))


def layer_names(path) -> list:
    ds = open_session(path)
    return [ds.GetLayerByIndex(i).GetName() for i in range(ds.GetLayerCount())]


def frame_streams(path) -> list:
    return [n[len(FRAMES_PREFIX):] for n in layer_names(path) if n.startswith(FRAMES_PREFIX)]


def read_layer(path, name) -> dict:
    """A layer as {field: numpy array} (+ ``lon``/``lat`` from point geometry)."""
    with _damaged_session(path):
        return _read_layer(path, name)


def _read_layer(path, name) -> dict:
    ogr, _ = ogr_modules()
    ds = open_session(path)
    layer = ds.GetLayerByName(name)
    if layer is None:
        raise UserError(f"Session {path} has no layer {name!r}.")
    defn = layer.GetLayerDefn()
    fields = [(defn.GetFieldDefn(i).GetName(), defn.GetFieldDefn(i).GetType(),
               defn.GetFieldDefn(i).GetSubType()) for i in range(defn.GetFieldCount())]
    spatial = layer.GetGeomType() != ogr.wkbNone
    cols = {f[0]: [] for f in fields}
    lon, lat = [], []
    for feat in layer:
        for i, (fname, ftype, _sub) in enumerate(fields):
            if not feat.IsFieldSetAndNotNull(i):
                cols[fname].append(None)
            elif ftype in (ogr.OFTInteger, ogr.OFTInteger64):
                cols[fname].append(feat.GetFieldAsInteger64(i))
            elif ftype == ogr.OFTReal:
                cols[fname].append(feat.GetFieldAsDouble(i))
            else:
                cols[fname].append(feat.GetFieldAsString(i))
        if spatial:
            g = feat.GetGeometryRef()
            lon.append(g.GetX() if g is not None else np.nan)
            lat.append(g.GetY() if g is not None else np.nan)
    out = {}
    for fname, ftype, sub in fields:
        vals = cols[fname]
        if ftype in (ogr.OFTInteger, ogr.OFTInteger64):
            if sub == ogr.OFSTBoolean:
                out[fname] = np.array([bool(v) for v in vals], dtype=bool)
            else:
                out[fname] = np.array([v if v is not None else -1 for v in vals], dtype=np.int64)
        elif ftype == ogr.OFTReal:
            out[fname] = np.array([v if v is not None else np.nan for v in vals], dtype=np.float64)
        else:
            out[fname] = np.array(vals, dtype=object)
    if spatial:
        out["geom_lon"], out["geom_lat"] = np.array(lon), np.array(lat)
    return out


def rewritable(cols: dict, lat, lon) -> tuple:
    """A layer's columns as ``read_layer`` gave them, ready to be written back whole by
    ``update_session`` (``replace_layers``) with the positions ``lat``/``lon``: what the
    reader or writer derives (``geom_lon``/``geom_lat``, ``fid``, ``time_utc``) left out."""
    out = {k: v for k, v in cols.items() if k not in ("geom_lon", "geom_lat", "fid", "time_utc", "lat", "lon")}
    out["lat"], out["lon"] = lat, lon
    return out, (lon, lat)


def read_info(path) -> dict:
    t = read_layer(path, INFO)
    with _damaged_session(path):
        info = {k: json.loads(v) for k, v in zip(t["key"], t["value"])}
        if not isinstance(info.get("manifest", {}), dict):
            raise ValueError("its manifest is not a JSON object")
        return info


def read_calibration(path) -> list:
    with _damaged_session(path):
        return _read_calibration(path)


def _read_calibration(path) -> list:
    t = read_layer(path, CALIBRATION)
    rows = []
    for i in range(len(t["name"])):
        r = {k: t[k][i] for k in t}
        r["value"] = json.loads(r["value_json"]) if r.get("value_json") else None
        rows.append(r)
    return rows


# --------------------------------------------------------------------- updating
def update_session(path, replace_layers: dict | None = None, calibration: list | None = None,
                   info: dict | None = None, frame_columns: dict | None = None, progress=SILENT):
    """Change a session atomically (copy, edit, rename).

    ``replace_layers``: {name: (columns, lonlat or None)} replaced whole.
    ``calibration``: rows appended; an existing row with the same ``name`` is replaced.
    ``info``: keys set in the ``session`` table.
    ``frame_columns``: {stream: {column: values}} set on ``frames_<stream>`` (in fid order).
    """
    with _damaged_session(path):
        return _update_session(path, replace_layers, calibration, info, frame_columns, progress)


def _update_session(path, replace_layers, calibration, info, frame_columns, progress):
    ogr, _ = ogr_modules()
    path = Path(path)
    open_session(path)  # validates
    old_cal = read_calibration(path) if calibration else []
    old_info = read_info(path) if info else {}
    with atomic_gpkg(path, copy_from=path) as tmp:
        ds = ogr.Open(str(tmp), 1)
        try:
            for name, (cols, lonlat) in (replace_layers or {}).items():
                if ds.GetLayerByName(name) is not None:
                    ds.DeleteLayer(name)
                schema = SYNC_FIELDS if name == SYNC else None
                write_columns(ds, name, cols, lonlat, time_field="" if lonlat is None and name == SYNC else "host_time_ns",
                             empty_schema=schema)
            if calibration:
                names = {r["name"] for r in calibration}
                rows = [r for r in old_cal if r["name"] not in names] + list(calibration)
                for r in rows:
                    r.pop("fid", None)
                    if "value" in r and r.get("value") is not None and not r.get("value_json"):
                        r["value_json"] = json.dumps(r["value"])
                ds.DeleteLayer(CALIBRATION)
                _write_calibration(ds, rows)
            if info:
                old_info.update(info)
                ds.DeleteLayer(INFO)
                _write_info(ds, old_info)
            for stream, cols in (frame_columns or {}).items():
                layer = ds.GetLayerByName(frames_layer(stream))
                defn = layer.GetLayerDefn()
                for cname, values in cols.items():
                    if defn.GetFieldIndex(cname) < 0:
                        ftype, sub = ogr_field_type(ogr, values)
                        fd = ogr.FieldDefn(cname, ftype)
                        fd.SetSubType(sub)
                        layer.CreateField(fd)
                layer.StartTransaction()
                layer.ResetReading()
                for k, feat in enumerate(layer):
                    for cname, values in cols.items():
                        v = values[k]
                        if isinstance(v, (np.floating, float)) and not np.isfinite(v):
                            feat.SetFieldNull(cname)
                        else:
                            feat.SetField(cname, v.item() if hasattr(v, "item") else v)
                    layer.SetFeature(feat)
                layer.CommitTransaction()
            progress.check()
        except BaseException as err:
            traceback.clear_frames(err.__traceback__)
            raise
        finally:
            ds = None
    return str(path)
