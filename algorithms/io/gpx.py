"""GPX tracks through GDAL/OGR's GPX driver (``track_points`` layer)."""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..progress import SILENT, UserError
from .base import NS, ReadReport, datetime_to_ns
from .gnss import GnssRead, GnssTrack, rows_in_time


def _ogr():
    try:
        from osgeo import ogr
    except ImportError as err:  # pragma: no cover
        raise UserError("Reading GPX needs GDAL's Python bindings (osgeo.ogr); install python3-gdal.") from err
    ogr.UseExceptions()
    return ogr


def _field_datetime_ns(feature, idx):
    y, mo, d, h, mi, s, tz = feature.GetFieldAsDateTime(idx)
    whole = int(s)
    micro = int(round((s - whole) * 1e6))
    dt = datetime(y, mo, d, h, mi, whole, micro, tzinfo=timezone.utc)
    ns = datetime_to_ns(dt)
    if tz > 1 and tz != 100:  # OGR tz flag: 100 = UTC, 100 +/- 4 per hour
        ns -= (tz - 100) * 15 * 60 * NS
    return ns


def read_gpx(path, progress=SILENT) -> GnssRead:
    """Track points (or route points, else waypoints) of a GPX file, in time order."""
    ogr = _ogr()
    path = Path(path)
    report = ReadReport(source=str(path), kind="gpx")
    try:
        ds = ogr.Open(str(path))
    except RuntimeError as err:
        raise UserError(f"{path} is not a readable GPX file: {err}") from err
    if ds is None or ds.GetDriver().GetName() != "GPX":
        raise UserError(f"{path} is not a GPX file.")
    rows = []
    for layer_name in ("track_points", "route_points", "waypoints"):
        layer = ds.GetLayerByName(layer_name)
        if layer is None or layer.GetFeatureCount() == 0:
            continue
        defn = layer.GetLayerDefn()
        idx = {defn.GetFieldDefn(i).GetName(): i for i in range(defn.GetFieldCount())}
        for feat in layer:
            geom = feat.GetGeometryRef()
            if geom is None:
                report.drop("point without geometry")
                continue
            if "time" not in idx or not feat.IsFieldSetAndNotNull(idx["time"]):
                report.drop("point without time")
                continue
            try:
                utc_ns = _field_datetime_ns(feat, idx["time"])
            except (ValueError, OverflowError):      # month 13, day 32: this point only
                report.drop("unreadable time")
                continue
            row = {"utc_ns": utc_ns, "lon": geom.GetX(),
                   "lat": geom.GetY(), "fix_type": 3, "rtk": 0, "valid": True,
                   "offset": feat.GetFID()}
            for name, key in (("ele", "height"), ("speed", "speed"), ("course", "heading"),
                              ("sat", "num_sv"), ("hdop", "dop")):
                if name in idx and feat.IsFieldSetAndNotNull(idx[name]):
                    row[key] = feat.GetFieldAsDouble(idx[name])
            if "fix" in idx and feat.IsFieldSetAndNotNull(idx["fix"]):
                fix = feat.GetFieldAsString(idx["fix"]).lower()
                row["fix_type"] = {"none": 0, "2d": 2, "3d": 3, "dgps": 3, "pps": 3}.get(fix, 3)
                row["valid"] = row["fix_type"] > 0
            if "num_sv" in row:
                row["num_sv"] = int(row["num_sv"])
            rows.append(row)
        report.note(f"GPX layer {layer_name}")
        break
    rows = rows_in_time(rows, report)
    if not rows:
        raise UserError(f"GPX file {path} has no timed track, route or waypoint "
                        f"({report.n_dropped} points without a usable time or position: "
                        f"{', '.join(report.dropped) or 'none'}).")
    rows.sort(key=lambda r: r["utc_ns"])
    track = GnssTrack.from_rows(rows, "GPX", report)
    track.host_time_ns = track.utc_ns.copy()
    report.note("GPX has no accuracy, a hand-drawn or exported track: h_acc left empty"
                if np.all(np.isnan(track.h_acc)) else "")
    report.notes = [n for n in report.notes if n]
    report.records = int(track.valid.sum())
    report.set_span(track.host_time_ns)
    return GnssRead(track=track, report=report, messages={"trkpt": len(rows)})
