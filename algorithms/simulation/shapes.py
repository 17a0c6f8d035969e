"""Small shapely helpers shared by the layout sources and the painter."""
from __future__ import annotations

from shapely.geometry import Point, box
from shapely.ops import unary_union


def rect(x0, y0, x1, y1):
    """Axis-aligned rectangle between two corners, in any order."""
    return box(min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))


def circle(x, y, r):
    return Point(x, y).buffer(r, resolution=16)


def polygon_parts(geom):
    """Non-empty polygon parts of any geometry."""
    if geom is None or geom.is_empty:
        return []
    if geom.geom_type == "Polygon":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "Polygon" and not g.is_empty]


def clean(geom, min_area=0.05):
    """Polygon or MultiPolygon with slivers dropped, or None."""
    parts = [p for p in polygon_parts(geom) if p.area >= min_area]
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else unary_union(parts)
