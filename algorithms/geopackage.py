"""GeoPackage reading and writing through GDAL/OGR (the GPKG driver of the
GDAL that QGIS uses), the one writer of the session, the tile map, the
localized points, the world's reference layers and the polygons:

* ``write_columns``: a point layer (or table) from numpy columns and lon/lat;
* ``create_layer`` / ``add_features`` / ``write_features``: a layer of
  geometries (WKB) with attribute rows (dicts), field types inferred;
* ``store_default_styles``: QML styles in the ``layer_styles`` table, which
  QGIS reads as each layer's default style.

Every GeoPackage is written under a temporary name and renamed onto its path
when complete (``atomic_gpkg``)."""
from __future__ import annotations

import shutil
from contextlib import contextmanager
from dataclasses import dataclass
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


@contextmanager
def gdal_exceptions():
    """GDAL/OGR exceptions on for the block only: the process-wide switch is
    shared with QGIS and other code, so it is restored on the way out."""
    from osgeo import gdal, ogr
    was = (gdal.GetUseExceptions(), ogr.GetUseExceptions())
    gdal.UseExceptions()
    ogr.UseExceptions()
    try:
        yield
    finally:
        if not was[1]:          # in the reverse order of switching on
            ogr.DontUseExceptions()
        if not was[0]:
            gdal.DontUseExceptions()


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


# ------------------------------------------- layers of geometries with attribute rows
@dataclass
class RowLayer:
    """A layer made by ``create_layer``: its fields (in order) and OGR types."""
    layer: object
    keys: list
    types: dict


def row_field_type(values):
    """The OGR type holding every non-None Python value of one attribute."""
    from osgeo import ogr
    vals = [v for v in values if v is not None]
    if vals and all(isinstance(v, (bool, np.bool_)) for v in vals):
        return ogr.OFTInteger
    if vals and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in vals):
        return ogr.OFTInteger
    if vals and all(isinstance(v, (int, float, np.integer, np.floating)) for v in vals):
        return ogr.OFTReal
    return ogr.OFTString


def create_layer(ds, name, geom_type, srs, rows, order=(), force_types=None) -> RowLayer:
    """A layer with one field per key of the row dicts: ``order`` first, then
    the others in first-seen order; types inferred unless in ``force_types``
    ({key: OGR type}). A spatial index on geometry layers."""
    from osgeo import ogr
    keys = list(order)
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    opts = ["FID=fid"] + (["SPATIAL_INDEX=YES"] if geom_type != ogr.wkbNone else [])
    layer = ds.CreateLayer(name, srs, geom_type, options=opts)
    types = {}
    for k in keys:
        types[k] = (force_types or {}).get(k) or row_field_type([r.get(k) for r in rows])
        layer.CreateField(ogr.FieldDefn(k, types[k]))
    return RowLayer(layer=layer, keys=keys, types=types)


def add_features(target: RowLayer, rows, geoms):
    """One feature per row dict and geometry (WKB bytes, or None); a
    DateTime field takes a (year, month, day, hour, minute, second, tz) tuple."""
    from osgeo import ogr
    defn = target.layer.GetLayerDefn()
    for r, gwkb in zip(rows, geoms):
        f = ogr.Feature(defn)
        for k in target.keys:
            v = r.get(k)
            if v is None:
                continue
            t = target.types[k]
            if t == ogr.OFTDateTime:
                f.SetField(k, *v)
            else:
                f.SetField(k, int(v) if t == ogr.OFTInteger else float(v) if t == ogr.OFTReal else str(v))
        if gwkb is not None:
            f.SetGeometry(ogr.CreateGeometryFromWkb(gwkb))
        target.layer.CreateFeature(f)


def write_features(ds, name, geom_type, srs, rows, geoms, order=(), force_types=None) -> RowLayer:
    """``create_layer`` then ``add_features`` in one transaction."""
    target = create_layer(ds, name, geom_type, srs, rows, order=order, force_types=force_types)
    target.layer.StartTransaction()
    add_features(target, rows, geoms)
    target.layer.CommitTransaction()
    return target


STYLES_TABLE = "layer_styles"
STYLE_TIME = (2000, 1, 1, 0, 0, 0, 0)   # fixed, so that the same inputs give the same file


def store_default_styles(ds, styles: dict, description: str):
    """``styles`` ({layer name: QML}) as each layer's default style: the
    ``layer_styles`` table QGIS reads when it opens a GeoPackage layer."""
    from osgeo import ogr
    rows = [dict(f_table_catalog="", f_table_schema="", f_table_name=name,
                 f_geometry_column="geom", styleName=name, styleQML=qml, styleSLD="",
                 useAsDefault=1, description=description, owner="", ui="", update_time=STYLE_TIME)
            for name, qml in styles.items()]
    return write_features(ds, STYLES_TABLE, ogr.wkbNone, None, rows, [None] * len(rows),
                          force_types={"update_time": ogr.OFTDateTime})


@contextmanager
def atomic_gpkg(path, copy_from=None):
    """Yield a temporary GeoPackage path beside ``path`` (a copy of
    ``copy_from`` when given, for an update); renamed onto ``path`` on success,
    deleted on any failure (including cancellation)."""
    with atomic_path(path, suffix=".gpkg") as tmp:
        if copy_from is not None:
            shutil.copyfile(copy_from, tmp)
        yield tmp
