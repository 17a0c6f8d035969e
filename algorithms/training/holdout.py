"""Spatial hold-out: the mapped area cut into square blocks, a seeded share of
the blocks that hold frames kept for validation, whole. No label of a
validation block is trained on, and no frame standing in one is a training
sample; random pixels would leak the truth of their neighbours."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..progress import UserError

BLOCK_M = 50.0          # block side (m): about a street segment between junctions
MIN_FRAMES = 4          # frames needed on each side of the split


@dataclass
class Holdout:
    block_m: float
    validation_blocks: list        # [(bx, by)]: block (bx, by) spans x bx*block_m .. +block_m (and y)
    train_frames: list             # indices into the positions given
    validation_frames: list
    blocks_with_frames: int

    def is_validation(self, x, y):
        """Bool array: do the points (x, y) (arrays, working CRS) lie in a validation block?"""
        bx = np.floor(np.asarray(x) / self.block_m).astype(np.int64)
        by = np.floor(np.asarray(y) / self.block_m).astype(np.int64)
        out = np.zeros(np.shape(bx), bool)
        for vx, vy in self.validation_blocks:
            out |= (bx == vx) & (by == vy)
        return out

    def grid_mask(self, transform, shape):
        """Bool (rows, cols): the cells of a north-up grid whose centre lies in a validation block."""
        rows, cols = shape
        xs = transform.c + (np.arange(cols) + 0.5) * transform.a
        ys = transform.f + (np.arange(rows) + 0.5) * transform.e
        return self.is_validation(*np.meshgrid(xs, ys))

    def polygons(self):
        """Shapely boxes of the validation blocks (working CRS)."""
        from shapely.geometry import box
        b = self.block_m
        return [box(vx * b, vy * b, (vx + 1) * b, (vy + 1) * b) for vx, vy in self.validation_blocks]


def spatial_holdout(positions, *, fraction, seed, block_m=BLOCK_M):
    """Hold out ``fraction`` of the blocks that hold frames (at least one, never all).
    ``positions``: [(x, y)] of the frames in the working CRS."""
    if not 0.0 < fraction < 1.0 or not math.isfinite(fraction):
        raise UserError(f"VALIDATION_FRACTION must lie between 0 and 1 (exclusive), not {fraction}.")
    xy = np.asarray(positions, float).reshape(-1, 2)
    blocks = [tuple(b) for b in np.floor(xy / block_m).astype(np.int64).tolist()]
    distinct = sorted(set(blocks))
    too_few = (f"Too few frames to hold out a validation area: {len(xy)} frames in {len(distinct)} block(s) of "
               f"{block_m:g} m; a validation area of whole blocks needs at least two blocks with "
               f"{MIN_FRAMES} frames or more on each side. Add rides (a longer route) or change "
               "VALIDATION_FRACTION.")
    if len(distinct) < 2:
        raise UserError(too_few)
    rng = np.random.default_rng(seed)
    order = [distinct[i] for i in rng.permutation(len(distinct))]
    n_val = min(max(int(round(fraction * len(distinct))), 1), len(distinct) - 1)
    chosen = set(order[:n_val])
    validation = [i for i, b in enumerate(blocks) if b in chosen]
    train = [i for i, b in enumerate(blocks) if b not in chosen]
    if len(validation) < MIN_FRAMES or len(train) < MIN_FRAMES:
        raise UserError(too_few)
    return Holdout(block_m=block_m, validation_blocks=sorted(chosen), train_frames=train,
                   validation_frames=validation, blocks_with_frames=len(distinct))


def write_validation_area(path, holdout, *, crs_wkt, extent):
    """The validation blocks, clipped to ``extent`` (left, bottom, right, top), as a
    GeoPackage polygon layer ``validation_area`` (written atomically)."""
    from osgeo import ogr, osr
    from shapely.geometry import box
    from ..geopackage import atomic_gpkg, write_features
    srs = osr.SpatialReference()
    srs.ImportFromWkt(crs_wkt)
    frame = box(*extent)
    rows, geoms = [], []
    for (vx, vy), poly in zip(holdout.validation_blocks, holdout.polygons()):
        clipped = poly.intersection(frame)
        if not clipped.is_empty:
            rows.append({"block_x": int(vx), "block_y": int(vy), "block_m": float(holdout.block_m)})
            geoms.append(clipped.wkb)
    with atomic_gpkg(path) as tmp:
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(tmp))
        write_features(ds, "validation_area", ogr.wkbPolygon, srs, rows, geoms)
        ds = None
    return str(path)
