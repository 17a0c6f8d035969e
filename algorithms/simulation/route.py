"""Routes on a real layout: a loop planned on the walkable network, or a line
the user draws.

The walkable network is a planar graph: the layout's walkable centrelines
(sidewalks, paths, squares, crossings; ``Layout.walkways``) noded where they
meet, so sidewalks join at crosswalks. Its faces are the smallest closed
walks (around a block, or along both sidewalks of a street and over its two
crosswalks); the boundary of a set of adjacent faces is a longer loop along
graph edges. ``plan_loop`` grows such a set from the face nearest the
layout's centre, adding the neighbour nearest it each step, and keeps the
loop whose length is closest to the one asked for.
"""
from __future__ import annotations

import numpy as np
from shapely.geometry import Point, Polygon
from shapely.geometry.polygon import orient
from shapely.ops import polygonize, unary_union

from ..geopackage import ogr_modules
from ..progress import SILENT, UserError
from .trajectory import DIRECTIONS, route_polyline
from .world import choose_loop

MIN_FACE_AREA = 4.0        # m²: slivers between nearly parallel lines are no loop
MAX_GROWTH_STEPS = 400
START_FACES = 25          # regions are grown from the faces this many nearest the centre


def network_faces(lines):
    """The faces of the planar graph the walkable lines make (polygons)."""
    if not lines:
        return []
    noded = unary_union(lines)
    return [f for f in polygonize(noded) if f.area >= MIN_FACE_AREA and f.is_valid]


def plan_loop(lines, *, length_m, centre, progress=SILENT) -> np.ndarray:
    """A closed loop of about ``length_m`` along the walkable lines: (N, 2)
    vertices counter-clockwise, the first not repeated."""
    faces = network_faces(lines)
    if not faces:
        raise UserError("The layout's walkable network (sidewalks joined at crosswalks, paths) has no "
                        "closed loop inside the extent: pick another EXTENT, or give a ROUTE line.")
    boxes = np.array([f.bounds for f in faces])
    distance = np.array([f.distance(Point(centre)) for f in faces])
    best = None
    for start in np.argsort(distance, kind="stable")[:START_FACES]:
        gap, region, n = _grow(faces, boxes, distance, int(start), length_m)
        if best is None or gap < best[0] - 1e-6:
            best = (gap, region, n)
    loop = orient(best[1], 1.0).exterior
    xy = np.asarray(loop.coords)[:-1]
    progress.log(f"Route: a loop of {loop.length:.0f} m on the walkable network "
                 f"({best[2]} of {len(faces)} faces; ROUTE_LENGTH {length_m:.0f} m).")
    return xy


def _grow(faces, boxes, distance, start, length_m):
    """Grow a region of adjacent faces from ``start`` (nearest the centre
    first); (|loop length - length_m|, region, faces used) of the best step."""
    chosen, region = {start}, faces[start]
    best = (abs(region.exterior.length - length_m), region, 1)
    for _ in range(MAX_GROWTH_STEPS):
        if region.exterior.length >= length_m:
            break
        x0, y0, x1, y1 = region.bounds
        near = np.flatnonzero((boxes[:, 0] <= x1) & (boxes[:, 2] >= x0) & (boxes[:, 1] <= y1) & (boxes[:, 3] >= y0))
        grown = None
        for k in sorted((int(k) for k in near if int(k) not in chosen), key=lambda k: (distance[k], k)):
            if region.boundary.intersection(faces[k].boundary).length <= 0.5:
                continue
            union = region.union(faces[k])
            if union.geom_type == "Polygon":
                chosen.add(k)
                grown = union
                break
        if grown is None:
            break
        region = grown
        gap = abs(region.exterior.length - length_m)
        if gap < best[0]:
            best = (gap, region, len(chosen))
    return best


def read_route(path, *, epsg):
    """The first line of a vector file (any CRS) in EPSG:``epsg``: (N, 2) vertices."""
    ogr, osr = ogr_modules()
    try:
        ds = ogr.Open(str(path))
    except RuntimeError as err:
        raise UserError(f"ROUTE {path} cannot be opened: {err}") from err
    layer = ds.GetLayer(0) if ds is not None and ds.GetLayerCount() else None
    if layer is None:
        raise UserError(f"ROUTE {path} has no layer: give a file with one line.")
    target = osr.SpatialReference()
    target.ImportFromEPSG(int(epsg))
    target.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
    for feature in layer:
        geom = feature.GetGeometryRef()
        if geom is None:
            continue
        geom = geom.Clone()
        source = layer.GetSpatialRef()
        if source is not None:
            source.SetAxisMappingStrategy(osr.OAMS_TRADITIONAL_GIS_ORDER)
            geom.Transform(osr.CoordinateTransformation(source, target))
        geom.FlattenTo2D()
        if geom.GetGeometryType() == ogr.wkbMultiLineString and geom.GetGeometryCount():
            geom = geom.GetGeometryRef(0)
        if geom.GetGeometryType() == ogr.wkbLineString and geom.GetPointCount() >= 2:
            return np.array(geom.GetPoints(), dtype=float)[:, :2]
    raise UserError(f"ROUTE {path} holds no line: draw the route as a line layer.")


def ride_polyline(route, *, length_m, direction, closed_tolerance=1.0) -> np.ndarray:
    """The vertices to ride along a user's line: a closed line is a loop
    (``length_m`` per sweep, as for planned loops); an open one is ridden
    as drawn (clockwise), reversed (counterclockwise), or there and back (both)."""
    if direction not in DIRECTIONS:
        raise UserError(f"DIRECTION must be one of {', '.join(DIRECTIONS)}, not {direction!r}.")
    xy = np.asarray(route, dtype=float)
    if np.hypot(*(xy[0] - xy[-1])) <= closed_tolerance and len(xy) >= 4:
        ring = orient(Polygon(xy[:-1]), 1.0)
        return route_polyline(np.asarray(ring.exterior.coords)[:-1], length_m, direction)
    if direction == "counterclockwise":
        return xy[::-1].copy()
    if direction == "clockwise":
        return xy
    return np.vstack([xy, xy[::-1][1:]])


def plan_route(*, world, walkways, route_path, length_m, direction, progress=SILENT) -> np.ndarray:
    """The vertices the ride follows: the user's ROUTE line when given, else a
    loop of about ``length_m`` planned on the walkable lines (a real layout),
    else the world's sidewalk loop closest to it (the procedural city)."""
    if route_path:
        return ride_polyline(read_route(route_path, epsg=world.crs_epsg), length_m=length_m, direction=direction)
    if walkways:
        x0, y0, x1, y1 = world.bounds
        loop = plan_loop(walkways, length_m=length_m, centre=((x0 + x1) / 2, (y0 + y1) / 2), progress=progress)
    else:
        loop = choose_loop(world, length_m)
    return route_polyline(loop, length_m, direction)
