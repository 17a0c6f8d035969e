"""The municipal layout source: a GeoPackage (or any OGR dataset) whose
layers are recognised by name, in any CRS, turned into a ``Layout`` by
``layout_derive``:

| layer | geometry | optional fields |
| --- | --- | --- |
| ``roads`` (required) | centrelines | ``width`` (m) |
| ``sidewalks`` | polygons, or lines | ``width`` (lines, m) |
| ``crosswalks`` | polygons, lines or points | |
| ``buildings`` | polygons | ``height`` (m) |
| ``trees`` | points | ``crown_radius`` (m) |
| ``green`` | polygons | |

What is absent is derived and logged: sidewalks along both sides of every
road, crosswalks across the legs of every junction, seeded building heights
and crown sizes. Every layer is reprojected into the UTM zone of the roads'
centre, so areas in the world are true areas.
"""
from __future__ import annotations

from pathlib import Path

from pyproj import CRS, Transformer
from shapely import wkb
from shapely.ops import unary_union
from shapely.validation import make_valid

from ..geopackage import gdal_exceptions, ogr_modules
from ..progress import SILENT, UserError
from .layout import Layout
from .layout_derive import SourceFeatures, assemble, plan_window, to_world
from .shapes import polygon_parts

LAYERS = ("roads", "sidewalks", "crosswalks", "buildings", "trees", "green")
FILTER_MARGIN_M = 60.0


def read_gpkg_layout(path, *, extent=None, seed, cell=0.25, progress=SILENT) -> Layout:
    """The Layout of a municipal-style GeoPackage within ``extent`` (xmin,
    ymin, xmax, ymax, crs) or the default window."""
    path = Path(path)
    ogr, _ = ogr_modules()
    ds = _open(ogr, path)
    layers = {ds.GetLayer(i).GetName().lower(): ds.GetLayer(i) for i in range(ds.GetLayerCount())}
    if "roads" not in layers:
        raise UserError(f"LAYOUT {path.name} has no 'roads' layer (road centrelines), the one layer a "
                        f"municipal layout needs; its layers: {', '.join(sorted(layers)) or 'none'}.")
    roads = layers["roads"]
    if roads.GetFeatureCount() == 0:
        raise UserError(f"The 'roads' layer of LAYOUT {path.name} is empty: a layout needs road centrelines.")
    crs = _crs(roads, path)
    xmin, xmax, ymin, ymax = roads.GetExtent()
    window = plan_window(layout_bounds=(xmin, ymin, xmax, ymax), layout_crs=crs, extent=extent, cell=cell,
                         progress=progress, name=f"layout {path.name}")
    frame = window.box.buffer(FILTER_MARGIN_M)
    source = SourceFeatures()
    for name in LAYERS:
        if name not in layers:
            continue
        for geom, row in _read(layers[name], path, frame, window.epsg):
            _add(source, name, geom, row)
    if not source.roads:
        raise UserError(f"LAYOUT {path.name} has no road centrelines inside the extent: pick an extent "
                        "with streets.")
    absent = [name for name in LAYERS[1:] if name not in layers]
    source.derive_sidewalks = "sidewalks" not in layers
    source.derive_crosswalks = "crosswalks" not in layers
    if absent:
        progress.log(f"Layout {path.name} has no {', '.join(absent)} layer(s): "
                     + ("sidewalks and crosswalks are derived along the roads. "
                        if source.derive_sidewalks and source.derive_crosswalks else "")
                     + "The log below says what was derived.")
    layout = assemble(source, window=window, seed=seed, progress=progress)
    ds = None
    return layout


def _open(ogr, path):
    if not path.is_file():
        raise UserError(f"LAYOUT {path} does not exist.")
    if path.stat().st_size == 0:
        raise UserError(f"LAYOUT {path} is empty: write the municipal layers into it again.")
    try:
        with gdal_exceptions():
            ds = ogr.Open(str(path))
    except RuntimeError as err:
        raise UserError(f"GDAL cannot open LAYOUT {path}: {err}") from err
    if ds is None:
        raise UserError(f"GDAL cannot open LAYOUT {path} as a GeoPackage.")
    return ds


def _crs(layer, path):
    srs = layer.GetSpatialRef()
    if srs is None:
        raise UserError(f"Layer '{layer.GetName()}' of LAYOUT {path.name} has no CRS: set one (any CRS will do).")
    return CRS.from_wkt(srs.ExportToWkt())


def _read(layer, path, frame, epsg):
    """(shapely geometry in EPSG:epsg, attribute dict) of a layer's features near ``frame``."""
    crs = _crs(layer, path)
    to_layer = Transformer.from_crs(CRS.from_epsg(epsg), crs, always_xy=True)
    layer.SetSpatialFilterRect(*to_layer.transform_bounds(*frame.bounds, densify_pts=21))
    project = to_world(crs, epsg)
    defn = layer.GetLayerDefn()
    fields = [defn.GetFieldDefn(i).GetName() for i in range(defn.GetFieldCount())]
    layer.ResetReading()
    for feature in layer:
        geom = feature.GetGeometryRef()
        if geom is None or geom.IsEmpty():
            continue
        geom = geom.Clone()
        geom.FlattenTo2D()
        g = wkb.loads(bytes(geom.ExportToWkb()))
        if not g.is_valid:
            g = make_valid(g)
        row = {k.lower(): feature.GetField(k) for k in fields}
        row["source_id"] = feature.GetFID()
        yield project(g), row
    layer.SetSpatialFilter(None)


def _number(value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if v > 0 else None


def _lines(geom):
    if geom.geom_type == "LineString":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "LineString"]


def _points(geom):
    if geom.geom_type == "Point":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "Point"]


def _add(source, name, geom, row):
    attrs = {"name": row.get("name"), "source_id": row.get("source_id")}
    width = _number(row.get("width"))
    polys = polygon_parts(geom)
    if name == "roads":
        source.roads.extend((line, width, attrs) for line in _lines(geom))
    elif name == "sidewalks":
        if polys:
            source.sidewalk_areas.append((unary_union(polys), attrs))
        source.sidewalk_lines.extend((line, width, attrs) for line in _lines(geom))
    elif name == "crosswalks":
        if polys:
            source.crosswalk_areas.append((unary_union(polys), attrs))
        source.crossing_lines.extend((line, attrs) for line in _lines(geom))
        source.crossing_points.extend((p.x, p.y) for p in _points(geom))
    elif name == "buildings" and polys:
        source.buildings.append((unary_union(polys), _number(row.get("height")), attrs))
    elif name == "trees":
        source.trees.extend((p.x, p.y, _number(row.get("crown_radius"))) for p in _points(geom))
    elif name == "green" and polys:
        source.green.append((unary_union(polys), {"kind": "green"}))
