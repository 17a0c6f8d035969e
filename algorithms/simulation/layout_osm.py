"""The OpenStreetMap layout source: an ``.osm.pbf`` or ``.osm`` extract read
through GDAL's OSM driver, turned into a ``Layout`` by ``layout_derive``.

What becomes what (tags as on the OSM wiki):
- ``highway=*`` carriageway centrelines -> roads, width from ``width``, else
  ``lanes`` x 3.25 m, else ``ROAD_WIDTHS`` by class; ``sidewalk=*`` (and
  ``sidewalk:both/left/right``) -> sidewalks derived on the tagged sides;
- ``footway=sidewalk`` ways -> mapped sidewalks; ``footway=crossing`` ways
  and ``highway=crossing`` nodes -> crosswalks; footways, paths, pedestrian
  streets and squares -> walkable paved surfaces; cycle tracks and parking
  -> painted ``other`` surfaces;
- ``building=*`` -> buildings, height from ``height``, else
  ``building:levels`` x 3 m, else seeded;
- ``natural=tree`` nodes and ``natural=tree_row`` ways -> trees;
  ``landuse=grass``, ``leisure=park``, ``natural=wood``/``scrub`` (and kin)
  -> vegetation;
- statues, memorials, artworks, fountains, clocks, kiosks, shelters, phone
  booths, advertising columns -> landmark sites (``OSM_LANDMARKS``).

The driver reads a layer well only from a fresh ``ogr.Open``: each layer is
read from its own dataset.
"""
from __future__ import annotations

import re
from pathlib import Path

from pyproj import Transformer
from shapely import wkb
from shapely.errors import WKBReadingError
from shapely.ops import unary_union
from shapely.validation import make_valid

from ..geopackage import gdal_exceptions, ogr_modules
from ..progress import SILENT, UserError
from .layout import Layout
from .layout_derive import SourceFeatures, assemble, plan_window, to_world
from .shapes import polygon_parts

LANE_WIDTH = 3.25
ROAD_WIDTHS = {"motorway": 14.0, "trunk": 12.0, "primary": 10.0, "secondary": 9.0, "tertiary": 8.0,
               "unclassified": 6.5, "residential": 6.5, "living_street": 5.5, "service": 4.5,
               "road": 6.0, "busway": 7.0}
PATHS = {"footway": 2.0, "path": 2.0, "pedestrian": 6.0, "bridleway": 2.5, "track": 3.0}
GREEN = {("landuse", "grass"), ("leisure", "park"), ("leisure", "garden"), ("natural", "wood"),
         ("natural", "scrub"), ("natural", "grassland"), ("natural", "heath"), ("landuse", "forest"),
         ("landuse", "meadow"), ("landuse", "village_green"), ("landuse", "recreation_ground"),
         ("landuse", "flowerbed")}
# (key, value) -> landmark kind (landmarks.LANDMARK_KINDS); artwork by its type.
OSM_LANDMARKS = {("historic", "monument"): "obelisk", ("amenity", "fountain"): "fountain",
                 ("amenity", "clock"): "clock_tower", ("shop", "kiosk"): "kiosk",
                 ("amenity", "shelter"): "bus_shelter", ("amenity", "telephone"): "phone_booth",
                 ("advertising", "column"): "advertising_column", ("advertising", "board"): "sign_board",
                 ("advertising", "billboard"): "sign_board", ("man_made", "water_tower"): "water_tower",
                 ("man_made", "tower"): "tower", ("historic", "memorial"): "memorial_column"}
ARTWORKS = {"statue": "statue", "bust": "statue", "sculpture": "sphere_sculpture",
            "installation": "cube_sculpture", "stone": "pyramid_sculpture"}
FILTER_MARGIN_M = 60.0     # features this far outside the extent still shape it (roads, sidewalks)
_TAG = re.compile(r'"((?:[^"\\]|\\.)*)"=>"((?:[^"\\]|\\.)*)"')


def read_osm_layout(path, *, extent=None, seed, cell=0.25, progress=SILENT) -> Layout:
    """The Layout of an OSM extract within ``extent`` (xmin, ymin, xmax, ymax,
    crs) or the default window (``layout_derive.plan_window``)."""
    path = Path(path)
    ogr, _ = ogr_modules()
    bounds = _bounds(ogr, path)
    window = plan_window(layout_bounds=bounds, layout_crs="EPSG:4326", extent=extent, cell=cell,
                         progress=progress, name=f"OpenStreetMap extract {path.name}")
    lonlat = Transformer.from_crs(window.epsg, 4326, always_xy=True).transform_bounds(
        *(window.bounds[0] - FILTER_MARGIN_M, window.bounds[1] - FILTER_MARGIN_M,
          window.bounds[2] + FILTER_MARGIN_M, window.bounds[3] + FILTER_MARGIN_M))
    project = to_world("EPSG:4326", window.epsg)
    source = SourceFeatures()
    for layer in ("lines", "multipolygons", "points"):
        for tags, geom in _features(ogr, path, layer, lonlat):
            _classify(source, layer, tags, project(geom))
    if not source.roads:
        raise UserError(f"{path.name} has no roads (highway=* centrelines) inside the extent: pick an extent "
                        "with streets, or another extract.")
    progress.log(f"OpenStreetMap {path.name}: {len(source.roads)} road, {len(source.sidewalk_lines)} sidewalk, "
                 f"{len(source.paths)} path and {len(source.crossing_lines)} crossing ways, "
                 f"{len(source.buildings)} buildings, {len(source.trees)} trees "
                 f"({window.bounds[2] - window.bounds[0]:.0f} x {window.bounds[3] - window.bounds[1]:.0f} m, "
                 f"EPSG:{window.epsg}).")
    return assemble(source, window=window, seed=seed, progress=progress)


def _open(ogr, path):
    if not path.is_file():
        raise UserError(f"LAYOUT {path} does not exist.")
    if path.stat().st_size == 0:
        raise UserError(f"LAYOUT {path} is empty: export the OpenStreetMap extract again.")
    try:
        with gdal_exceptions():
            ds = ogr.Open(str(path))
    except RuntimeError as err:
        raise UserError(f"GDAL cannot open LAYOUT {path} as OpenStreetMap data: {err}") from err
    if ds is None or ds.GetDriver().GetName() != "OSM":
        raise UserError(f"GDAL cannot open LAYOUT {path} as OpenStreetMap data (.osm.pbf or .osm).")
    return ds


def _bounds(ogr, path):
    """lon/lat bounds of the extract's nodes."""
    ds = _open(ogr, path)
    layer = ds.GetLayerByName("points")
    xmin, xmax, ymin, ymax = layer.GetExtent(force=1) if layer is not None else (0, 0, 0, 0)
    ds = None
    if not xmax > xmin:
        lines = _open(ogr, path).GetLayerByName("lines")
        xmin, xmax, ymin, ymax = lines.GetExtent(force=1)
    if not (xmax > xmin and ymax > ymin):
        raise UserError(f"LAYOUT {path} holds no OpenStreetMap features (no nodes or ways).")
    return (xmin, ymin, xmax, ymax)


def _features(ogr, path, name, lonlat):
    """(tags, shapely geometry in lon/lat) of one layer, from its own dataset."""
    from osgeo import gdal
    ds = _open(ogr, path)
    layer = ds.GetLayerByName(name)
    layer.SetSpatialFilterRect(*lonlat)
    defn = layer.GetLayerDefn()
    fields = [defn.GetFieldDefn(i).GetName() for i in range(defn.GetFieldCount())]
    # Unclosed rings and odd multipolygons of clipped extracts: GDAL repairs or
    # skips them, its warnings would only flood the log.
    gdal.PushErrorHandler("CPLQuietErrorHandler")
    try:
        for feature in layer:
            geom = feature.GetGeometryRef()
            if geom is None:
                continue
            tags = {k: feature.GetField(k) for k in fields if k != "other_tags" and feature.GetField(k)}
            tags.update(_TAG.findall(feature.GetField("other_tags") or ""))
            geom.FlattenTo2D()
            try:
                g = wkb.loads(bytes(geom.ExportToWkb()))
            except WKBReadingError:     # a ring of fewer than 4 points: a way cut by the extract
                continue
            if not g.is_valid:
                g = make_valid(g)
            yield tags, g
    finally:
        gdal.PopErrorHandler()
    ds = None


def _number(text):
    """'7', '7.5 m', '7,5' -> float; None when not a number."""
    if text is None:
        return None
    m = re.match(r"\s*([0-9]+(?:[.,][0-9]+)?)", str(text))
    return float(m.group(1).replace(",", ".")) if m else None


def _lines(geom):
    if geom.geom_type == "LineString":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "LineString"]


def _sidewalk_sides(tags):
    both = tags.get("sidewalk:both")
    value = tags.get("sidewalk", "")
    if value in ("both", "yes") or both == "yes":
        return "both"
    left, right = tags.get("sidewalk:left") == "yes", tags.get("sidewalk:right") == "yes"
    if value == "left" or (left and not right):
        return "left"
    if value == "right" or (right and not left):
        return "right"
    return "both" if left and right else "no"


def _underground_or_indoor(tags):
    return (tags.get("tunnel") not in (None, "no") or tags.get("covered") == "yes"
            or tags.get("indoor") == "yes" or str(tags.get("layer", "0")).strip().startswith("-"))


def _classify(source, layer, tags, geom):
    attrs = {"name": tags.get("name"), "source_id": tags.get("osm_id") or tags.get("osm_way_id")}
    if layer == "lines":
        highway = tags.get("highway")
        if tags.get("natural") == "tree_row":
            source.tree_rows.extend(_lines(geom))
        if not highway or _underground_or_indoor(tags) or tags.get("area") == "yes":
            return
        width = _number(tags.get("width"))
        footway = tags.get("footway")
        for line in _lines(geom):
            if highway in ROAD_WIDTHS or highway.endswith("_link"):
                lanes = _number(tags.get("lanes"))
                w = width or (lanes * LANE_WIDTH if lanes else ROAD_WIDTHS.get(highway, 6.0))
                source.roads.append((line, w, dict(attrs, highway=highway, sidewalk=_sidewalk_sides(tags))))
            elif footway == "sidewalk" or tags.get("sidewalk") == "this":
                source.sidewalk_lines.append((line, width, attrs))
            elif footway == "crossing" or tags.get("cycleway") == "crossing":
                source.crossing_lines.append((line, attrs))
            elif highway in PATHS:
                source.paths.append((line, width or PATHS[highway], attrs))
            elif highway in ("cycleway", "steps"):
                source.other_areas.append((line.buffer((width or 2.0) / 2), {"kind": highway}))
    elif layer == "multipolygons":
        polys = polygon_parts(geom)
        if not polys:
            return
        poly = unary_union(polys)
        if tags.get("building") not in (None, "no"):
            height = _number(tags.get("height"))
            levels = _number(tags.get("building:levels"))
            source.buildings.append((poly, height or (levels * 3.0 if levels else None), attrs))
        elif tags.get("highway") == "pedestrian" or tags.get("place") == "square":
            source.paved_areas.append((poly, attrs))
        elif any((k, tags.get(k)) in GREEN for k in ("landuse", "leisure", "natural")):
            kind = tags.get("leisure") or tags.get("landuse") or tags.get("natural")
            source.green.append((poly, {"kind": kind}))
        elif tags.get("amenity") == "parking" and tags.get("parking") not in ("underground", "multi-storey"):
            source.other_areas.append((poly, {"kind": "parking"}))
    elif layer == "points" and geom.geom_type == "Point":
        if tags.get("natural") == "tree":
            crown = _number(tags.get("diameter_crown"))
            source.trees.append((geom.x, geom.y, crown / 2 if crown else None))
        elif tags.get("highway") == "crossing" or tags.get("crossing"):
            source.crossing_points.append((geom.x, geom.y))
        kind = _landmark_kind(tags)
        if kind:
            source.landmarks.append((kind, geom.x, geom.y, tags.get("name")))


def _landmark_kind(tags):
    if tags.get("tourism") == "artwork":
        return ARTWORKS.get(tags.get("artwork_type"), "statue")
    if tags.get("historic") == "memorial" and tags.get("memorial") in ("statue", "bust"):
        return "statue"
    if tags.get("historic") == "memorial" and tags.get("memorial") in ("plaque", "blue_plaque"):
        return None
    if tags.get("highway") == "bus_stop" and tags.get("shelter") == "yes":
        return "bus_shelter"
    for key in ("historic", "amenity", "shop", "advertising", "man_made"):
        kind = OSM_LANDMARKS.get((key, tags.get(key)))
        if kind:
            return kind
    return None
