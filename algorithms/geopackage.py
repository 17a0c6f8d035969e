"""GeoPackage reading and writing through GDAL/OGR (the GPKG driver of the
GDAL that QGIS uses), shared by the session, the tile map, the localized
points, the world's reference layers and the polygons. Every GeoPackage is
written under a temporary name and renamed onto its path when complete
(``atomic_gpkg``)."""
from __future__ import annotations

import shutil
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .progress import SILENT, UserError

NS = 1_000_000_000


def ogr_modules():
    """GDAL's ogr and osr modules with exceptions on, or a message naming the package."""
    try:
        from osgeo import ogr, osr
    except ImportError as err:  # pragma: no cover
        raise UserError("GeoPackages need GDAL's Python bindings "
                        "(osgeo, Debian package python3-gdal).") from err
    ogr.UseExceptions()
    osr.UseExceptions()
    return ogr, osr


def open_geopackage(path, what, make_with, layers):
    """Open a Street2GIS GeoPackage (a session, a tile map) for reading, with a
    message naming the step that makes it when it is missing or not one."""
    ogr, _ = ogr_modules()
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} {path} does not exist: run {make_with} first.")
    try:
        ds = ogr.Open(str(path))
    except RuntimeError as err:
        raise UserError(f"{path} is not a readable GeoPackage: {err}") from err
    if ds is None or any(ds.GetLayerByName(name) is None for name in layers):
        raise UserError(f"{path} is not a Street2GIS {what.lower()} (no {', '.join(repr(n) for n in layers)} "
                        f"layers): make it with {make_with}.")
    return ds


def ogr_field_type(ogr, values):
    arr = np.asarray(values)
    if arr.dtype == bool:
        return ogr.OFTInteger, ogr.OFSTBoolean
    if np.issubdtype(arr.dtype, np.integer):
        return ogr.OFTInteger64, ogr.OFSTNone
    if np.issubdtype(arr.dtype, np.floating):
        return ogr.OFTReal, ogr.OFSTNone
    return ogr.OFTString, ogr.OFSTNone


def write_columns(ds, name, columns: dict, lonlat=None, time_field="host_time_ns",
                 progress=SILENT, empty_schema: dict | None = None):
    """One layer from equal-length columns; ``lonlat``: (lon, lat) arrays
    (NaN -> no geometry) or None for a table. Adds ``time_utc`` (DateTime)
    when ``time_field`` is a column."""
    ogr, osr = ogr_modules()
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(4326)
    srs.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    geom_type = ogr.wkbPoint if lonlat is not None else ogr.wkbNone
    layer = ds.CreateLayer(name, srs if lonlat is not None else None, geom_type,
                           options=["FID=fid"] + (["GEOMETRY_NAME=geom"] if lonlat is not None else []))
    if not columns and empty_schema:
        columns = {k: np.array([v]) [:0] if not isinstance(v, str) else np.array([], dtype=object)
                   for k, v in empty_schema.items()}
    names = list(columns)
    arrays = [np.asarray(columns[n]) for n in names]
    n_rows = len(arrays[0]) if arrays else 0
    for n, a in zip(names, arrays):
        if len(a) != n_rows:
            raise ValueError(f"layer {name}: column {n} has {len(a)} rows, not {n_rows}")
        ftype, sub = ogr_field_type(ogr, a)
        fd = ogr.FieldDefn(n, ftype)
        fd.SetSubType(sub)
        layer.CreateField(fd)
    has_time = time_field in columns
    if has_time:
        layer.CreateField(ogr.FieldDefn("time_utc", ogr.OFTDateTime))
    defn = layer.GetLayerDefn()
    # plain Python lists: OGR's setters want Python scalars
    pylists = []
    for a in arrays:
        if a.dtype == bool:
            pylists.append([int(v) for v in a])
        elif np.issubdtype(a.dtype, np.integer):
            pylists.append([int(v) for v in a])
        elif np.issubdtype(a.dtype, np.floating):
            pylists.append([None if not np.isfinite(v) else float(v) for v in a])
        else:
            pylists.append([None if v is None else str(v) for v in a])
    t_idx = names.index(time_field) if has_time else None
    time_idx = defn.GetFieldIndex("time_utc") if has_time else None
    point = ogr.Geometry(ogr.wkbPoint) if lonlat is not None else None
    lon, lat = (np.asarray(lonlat[0], float), np.asarray(lonlat[1], float)) if lonlat is not None else (None, None)
    step = max(n_rows // 20, 1)
    layer.StartTransaction()
    for i in range(n_rows):
        feat = ogr.Feature(defn)
        for j, col in enumerate(pylists):
            v = col[i]
            if v is not None:
                feat.SetField(j, v)
        if has_time:
            t = pylists[t_idx][i]
            if t is not None and t > 0:
                dt = datetime.fromtimestamp(t // NS, tz=timezone.utc)
                sec = dt.second + (t % NS) / NS
                feat.SetField(time_idx, dt.year, dt.month, dt.day, dt.hour, dt.minute, sec, 100)
        if point is not None and np.isfinite(lon[i]) and np.isfinite(lat[i]):
            point.SetPoint_2D(0, float(lon[i]), float(lat[i]))
            feat.SetGeometry(point)
        layer.CreateFeature(feat)
        if i % step == 0:
            progress(i / n_rows, f"writing {name}")
    layer.CommitTransaction()
    return layer


@contextmanager
def atomic_gpkg(path, copy_from=None):
    """Yield a temporary GeoPackage path beside ``path`` (a copy of
    ``copy_from`` when given, for an update); renamed onto ``path`` on success,
    deleted on any failure (including cancellation)."""
    with atomic_path(path, suffix=".gpkg") as tmp:
        if copy_from is not None:
            shutil.copyfile(copy_from, tmp)
        yield tmp
