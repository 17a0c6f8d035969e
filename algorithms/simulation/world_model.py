"""The data model of the simulated 2.5D city, shared by the painter (which
makes it from any layout), the renderers and the writers.

The world is a north-up grid of square cells in a metric CRS (UTM). Each cell
holds up to two solid intervals:

* the *ground column* ``[0, ground_height]`` (road, curbs, sidewalks,
  building blocks, landmark bodies), attached to the ground;
* an *overhang* ``[overhang_bottom, overhang_top]`` floating above it (tree
  canopy, a footbridge deck, a sign board); absent where ``overhang_top <= 0``.

Rays are cast through this structure, so depth, labels and LiDAR ranges are
exact for the rasterised world.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SEASONS = ("summer", "winter")


@dataclass
class Landmark:
    id: int            # 1..N, also the value in World.landmark_id
    name: str          # unique, e.g. "red_clock_tower"
    kind: str          # statue, tower, kiosk, bridge, fountain, ...
    x: float           # world easting of its centre (CRS units, metres)
    y: float           # world northing of its centre
    height: float      # top height above ground, metres
    color: tuple = (128, 128, 128)  # dominant RGB, for rendering


@dataclass
class Tree:
    x: float
    y: float
    crown_radius: float
    crown_bottom: float
    crown_top: float


@dataclass
class Solid:
    """A small object standing on the ground: street furniture, a parked or
    moving vehicle, a cyclist, a pedestrian. Its footprint is a rectangle
    ``length`` x ``width`` centred on (x, y), long axis along compass
    ``yaw_deg``; ``profile`` shapes its top (``solids.py``). Solids are drawn
    on top of the World's rasters for rendering; the class raster and the
    reference layers keep the ground below them."""
    kind: str                  # car, van, cyclist, pedestrian, pole, lamp, sign, bin, bench, bollard, fence, hedge
    x: float                   # centre, world CRS
    y: float
    yaw_deg: float             # compass direction of the long axis
    length: float              # metres along yaw
    width: float               # metres across
    height: float              # top above the ground it stands on, metres
    color: tuple = (128, 128, 128)
    profile: str = "box"       # box, car (body + cabin), person (ellipse), bike (frame + rider), post (round)
    label: int = 0             # class code in the truth labels (other; hedges vegetation)
    bottom: float = 0.0        # > 0: floats from bottom to height (a sign board, drawn as an overhang)


@dataclass
class World:
    """A seeded synthetic city. Row 0 of every raster is the northern edge."""
    seed: int
    crs_epsg: int                 # e.g. 32635 (UTM 35N) near Tartu
    origin_x: float               # easting of the upper-left corner of cell (0, 0)
    origin_y: float               # northing of the upper-left corner of cell (0, 0)
    cell: float                   # cell size in metres (square cells)
    ground_height: np.ndarray     # float32 (rows, cols): top of the ground column, m
    ground_class: np.ndarray      # uint8: class code of the ground column's top
    overhang_bottom: np.ndarray   # float32: underside of the overhang, m
    overhang_top: np.ndarray      # float32: top of the overhang, m (<= 0: none)
    overhang_class: np.ndarray    # uint8: class of the overhang (vegetation, other)
    object_id: np.ndarray         # uint16: building id (1000+) of the ground column, 0 none
    landmark_id: np.ndarray       # uint8: landmark id of the ground column or overhang, 0 none
    landmarks: list = field(default_factory=list)   # [Landmark]
    trees: list = field(default_factory=list)       # [Tree]
    # Reference vector data, shapely geometries in world CRS, per class name
    # ("road", "sidewalk", "crosswalk", "building", "vegetation") -> list of
    # (geometry, attributes dict).
    features: dict = field(default_factory=dict)
    # Closed sidewalk loops usable as routes: list of (N, 2) arrays of world
    # x, y vertices, counter-clockwise order, first vertex not repeated.
    loops: list = field(default_factory=list)
    # Solids drawn into the rasters (solids.stamp_solids): their cells carry
    # the solid's index + 1 in solid_index (0: none); None when there are none.
    solids: list = field(default_factory=list)      # [Solid]
    solid_index: np.ndarray | None = None           # uint16 (rows, cols) or None

    @property
    def shape(self):
        return self.ground_height.shape

    @property
    def transform(self):
        """GDAL geotransform tuple of the rasters."""
        return (self.origin_x, self.cell, 0.0, self.origin_y, 0.0, -self.cell)

    def to_cell(self, x, y):
        """World coordinates -> fractional (row, col)."""
        col = (np.asarray(x) - self.origin_x) / self.cell
        row = (self.origin_y - np.asarray(y)) / self.cell
        return row, col

    def to_world(self, row, col):
        """Cell (row, col) centre -> world coordinates."""
        x = self.origin_x + (np.asarray(col) + 0.5) * self.cell
        y = self.origin_y - (np.asarray(row) + 0.5) * self.cell
        return x, y

    @property
    def bounds(self):
        rows, cols = self.shape
        return (self.origin_x, self.origin_y - rows * self.cell,
                self.origin_x + cols * self.cell, self.origin_y)

    def surface_height(self):
        """Top of everything (a DSM): what a height raster from above shows."""
        return np.maximum(self.ground_height, self.overhang_top).astype(np.float32)
