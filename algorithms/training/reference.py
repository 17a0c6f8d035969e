"""The truth of a fine-tuning, read from what a municipality publishes, as a
class raster (class codes, NODATA where unknown) on a given grid:

* a GeoPackage (or any OGR source) whose polygon layers are named by class
  (``road``, ``sidewalk``, ``crosswalk``, ``building``, ``vegetation``, as the
  simulator's ``reference.gpkg``) or carry a ``code``/``class`` field;
* one vector layer with ``class_field`` and ``class_map``
  (``asphalt=road;pavement=sidewalk;house=building;park=vegetation``): every
  value found in the field must be mapped (``other`` is a class too);
* a class raster (class codes), resampled by mode onto the grid.

Rasterising (and its burn order) is algorithms/gis/metrics.py's."""
from __future__ import annotations

import os

import numpy as np

from ..classes import CLASS_CODES, NODATA
from ..gis.metrics import polygon_layers, rasterize_reference, read_reference_features, transform_to
from ..progress import UserError

RASTER_EXTENSIONS = (".tif", ".tiff", ".vrt", ".img", ".jp2")


def parse_class_map(text):
    """``"asphalt=road;pavement=sidewalk"`` -> {"asphalt": 1, "pavement": 2} (values
    compared as text, case-insensitive). Each target must be a class name."""
    mapping = {}
    for item in (text or "").replace(",", ";").split(";"):
        if not item.strip():
            continue
        if "=" not in item:
            raise UserError(f"CLASS_MAP entry {item.strip()!r} is not value=class "
                            "(e.g. asphalt=road;pavement=sidewalk).")
        value, name = (part.strip() for part in item.split("=", 1))
        if name.lower() not in CLASS_CODES:
            raise UserError(f"CLASS_MAP maps {value!r} to {name!r}, which is not a class; the classes are "
                            f"{', '.join(CLASS_CODES)}.")
        mapping[value.lower()] = CLASS_CODES[name.lower()]
    return mapping


def is_raster(path):
    return str(path).lower().endswith(RASTER_EXTENSIONS)


def check_reference(path, class_field="", class_map=""):
    """Refuse a reference that cannot give the truth, before any work: returns the
    features ([(code, WKB)], in the reference's CRS) of a vector reference, None for a raster."""
    if not path or not os.path.exists(str(path)):
        raise UserError(f"REFERENCE {path!r} does not exist.")
    if is_raster(path):
        return None
    if class_field:
        return field_features(path, class_field, parse_class_map(class_map))
    if class_map:
        raise UserError("CLASS_MAP is given but CLASS_FIELD is empty: name the field whose values it maps.")
    try:
        return read_reference_features(path)
    except UserError as err:
        raise UserError(f"{err} Or give CLASS_FIELD (and CLASS_MAP) for a single municipal layer.") from err


def field_features(path, class_field, mapping, target_wkt=None):
    """[(code, WKB)] of the polygon layer(s) of ``path`` classed by ``class_field``
    through ``mapping`` (value -> code; empty: the values are class names or codes)."""
    from osgeo import ogr
    ds = ogr.Open(str(path))
    if ds is None:
        raise UserError(f"Cannot open the reference vector file {path}.")
    out, layers, unmapped = [], [], set()
    for lyr, fields in polygon_layers(ds):
        if class_field.lower() not in fields:
            raise UserError(f"The reference layer '{lyr.GetName()}' has no field '{class_field}' (CLASS_FIELD); "
                            f"its fields are {', '.join(fields.values()) or 'none'}.")
        layers.append(lyr.GetName())
        transform = transform_to(lyr, target_wkt)
        name = fields[class_field.lower()]
        for feat in lyr:
            geom = feat.GetGeometryRef()
            if geom is None:
                continue
            value = str(feat.GetField(name) if feat.GetField(name) is not None else "").strip()
            code = _code_of(value, mapping)
            if code is None:
                unmapped.add(value)
                continue
            geom = geom.Clone()
            if transform is not None:
                geom.Transform(transform)
            out.append((code, bytes(geom.ExportToWkb())))
    if not layers:
        raise UserError(f"{path} has no polygon layer to read classes from.")
    if unmapped:
        shown = ", ".join(repr(v) for v in sorted(unmapped)[:12])
        raise UserError(f"CLASS_MAP leaves the value(s) {shown} of field '{class_field}' unmapped: map each "
                        f"to one of {', '.join(CLASS_CODES)} (e.g. {sorted(unmapped)[0] or 'value'}=other).")
    return out


def _code_of(value, mapping):
    if mapping:
        return mapping.get(value.lower())
    if value.lower() in CLASS_CODES:
        return CLASS_CODES[value.lower()]
    return int(value) if value.isdigit() and int(value) in CLASS_CODES.values() else None


def reference_raster(path, *, grid, class_field="", class_map=""):
    """The class codes of the reference on ``grid`` = (crs_wkt, transform, (rows, cols)),
    uint8, NODATA where a class raster has no data (vector references cover every
    cell: 0 'other' outside their polygons)."""
    check_reference(path, class_field, class_map)
    if is_raster(path):
        return _resampled_classes(path, grid)
    if class_field:
        items = field_features(path, class_field, parse_class_map(class_map), target_wkt=grid[0])
        return rasterize_reference(items, grid)
    return rasterize_reference(path, grid)


def _resampled_classes(path, grid):
    import rasterio
    from rasterio.warp import Resampling, reproject
    crs_wkt, transform, shape = grid
    out = np.full(shape, NODATA, np.uint8)
    with rasterio.open(str(path)) as src:
        if src.crs is None:
            raise UserError(f"The class raster {path} has no CRS; assign one first.")
        reproject(source=rasterio.band(src, 1), destination=out, src_nodata=src.nodata if src.nodata is not None
                  else NODATA, dst_transform=transform, dst_crs=crs_wkt, dst_nodata=NODATA,
                  resampling=Resampling.mode)
    unknown = sorted(set(np.unique(out).tolist()) - set(CLASS_CODES.values()) - {NODATA})
    if unknown:
        raise UserError(f"The class raster {path} holds values {unknown[:10]} that are no class code "
                        f"({', '.join(f'{c} {n}' for n, c in CLASS_CODES.items())}).")
    if (out == NODATA).all():
        raise UserError(f"The class raster {path} does not overlap the mapped area.")
    return out
