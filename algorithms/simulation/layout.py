"""A city layout: what is where, as vector data, before anything is rasterised.

A layout source (the procedural generator in ``layout_procedural.py``;
OpenStreetMap in ``layout_osm.py``; municipal GeoPackages in
``layout_gpkg.py``) produces a ``Layout``; ``painter.paint`` turns any layout into a
``World``. The painter reads only what is described here, so a new source
plugs in by filling these dataclasses.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..classes import BURN_ORDER

# The layout classes the painter burns: the reference classes of
# algorithms/classes.py plus "other", surfaces painted as class other but not
# published as reference layers (paved yards).
OTHER_SURFACE = "other"
DEFAULT_BURN_ORDER = (OTHER_SURFACE,) + tuple(BURN_ORDER)


@dataclass
class Roof:
    """How the painter shapes a building's top."""
    shape: str = "flat"        # "flat" (parapet, plant rooms) or "gable"
    ridge: str = ""            # gable: "x" or "y", the direction the ridge runs
    rise: float = 0.0          # gable: eaves to ridge, metres
    frame: tuple | None = None  # (minx, miny, maxx, maxy) the ridge is centred in; None: the footprint's bounds
    plant_rooms: list = field(default_factory=list)  # flat: [(polygon, height above the roof deck)]


@dataclass
class LayoutFeature:
    """One surface polygon of a layout class."""
    geometry: object                                 # shapely Polygon or MultiPolygon, layout CRS
    attributes: dict = field(default_factory=dict)   # published as is in World.features
    top: float | None = None   # surface height above ground, m; None: the painter's default for the class
    roof: Roof | None = None   # buildings only; None: a flat roof with a parapet


@dataclass
class LandmarkSite:
    """Where a landmark stands; its shape comes from the kind table (landmarks.py)."""
    kind: str                      # a key of landmarks.LANDMARK_KINDS
    x: float                       # centre, layout CRS
    y: float
    facing: tuple = (0.0, -1.0)    # unit vector towards the street it is seen from
    span: tuple | None = None      # footbridge: ((x0, y0), (x1, y1)), deck ends, axis-aligned
    name: str | None = None        # None: "<colour>_<kind>" from the colour the painter gives it
    color: tuple | None = None     # RGB; None: a distinct colour drawn by the painter


@dataclass
class Layout:
    crs_epsg: int                  # metric CRS of every coordinate
    extent: tuple                  # (xmin, ymin, xmax, ymax) of the world, CRS units
    # Layout class name (the reference classes, and OTHER_SURFACE) -> [LayoutFeature].
    features: dict = field(default_factory=dict)
    trees: list = field(default_factory=list)       # [world_model.Tree]
    landmarks: list = field(default_factory=list)   # [LandmarkSite]; landmark ids follow this order
    # Closed sidewalk loops usable as routes, if the source knows them:
    # (N, 2) arrays of x, y, counter-clockwise, first vertex not repeated.
    loops: list = field(default_factory=list)
    # Walkable centrelines (shapely lines: sidewalks, paths, crossings), if the
    # source has them: route.py plans a loop on the graph they make.
    walkways: list = field(default_factory=list)
    # Where features overlap (or share an edge through cell centres), later
    # classes are burnt over earlier ones, and within a class later features.
    burn_order: tuple = DEFAULT_BURN_ORDER
