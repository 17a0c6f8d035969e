"""Training tiles of the cross-view and feature models cut from a user's
frames, through the mapping pipeline's own steps (the orthophoto read, the
frame's depth, the street view splatted top-down with the frame's intrinsics
and camera height), so a fine-tuned model learns exactly what street_to_gis
will give it. The labels are the reference's classes on the output grid; the
elevation target is the base model's own elevation (a user has no DSM), so
fine-tuning the classes leaves it where it was."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.images import read_rgb
from ..camera.projection import splat
from ..classes import NODATA
from ..street2gis.pipeline import FRAME_SIZE, frame_depth

CROP = 112          # cells, as the shipped training (models/train_cross_view.py)
EDGE = 20           # the camera lies at least this many cells inside its tile


@dataclass
class LabelGrid:
    """The reference classes on the output grid of street_to_gis, and the mask of
    the cells whose labels this set may use (the others are NODATA to it)."""
    classes: np.ndarray      # uint8 (rows, cols)
    gx0: float               # left edge
    gy1: float               # top edge
    cell: float


@dataclass
class CrossViewTiles:
    satellite: np.ndarray    # uint8 (n, 3, CROP, CROP)
    street: np.ndarray       # float16 (n, channels, CROP, CROP)
    classes: np.ndarray      # uint8 (n, CROP, CROP); NODATA = no label (ignored by the loss)
    elevation: np.ndarray    # float32 (n, CROP, CROP), m: the base model's
    frames: list             # index of the frame of each tile


def street_view(frame, *, x, y, depth_source, models, x0, y0, cell, side):
    """The frame's street view splatted onto the tile with upper-left corner (x0, y0),
    as street_to_gis's map_frame does it (depth and intrinsics at FRAME_SIZE)."""
    rgb = read_rgb(frame.image)
    h, w = rgb.shape[:2]
    depth, small = frame_depth(frame, rgb, depth_source, models)
    s = FRAME_SIZE / w
    fx, fy, cx, cy = frame.intrinsics
    k = (fx * s, fy * FRAME_SIZE / h, (cx + 0.5) * s - 0.5, (cy + 0.5) * FRAME_SIZE / h - 0.5)
    return splat(rgb=small, depth=depth, intrinsics=k, x=x, y=y, height=frame.camera_height_m,
                 heading_deg=frame.heading_deg, grid_x0=x0, grid_y0=y0, cell=cell, shape=(side, side))


def cross_view_tiles(frames, positions, indices, *, labels, usable, ortho, models, depth_source, rng,
                     progress, crop=CROP):
    """One tile per frame of ``indices``: the camera at a random place at least EDGE
    cells inside it, the tile inside the label grid. ``usable`` (bool, the label
    grid's shape): the cells whose labels the tiles keep."""
    rows, cols = labels.classes.shape
    cell = labels.cell
    cross_view = models.get("cross_view")
    sats, streets, classes, elevs = [], [], [], []
    for n, i in enumerate(indices):
        progress.check()
        x, y = positions[i]
        r0 = int(np.floor((labels.gy1 - y) / cell)) - int(rng.integers(EDGE, crop - EDGE))
        c0 = int(np.floor((x - labels.gx0) / cell)) - int(rng.integers(EDGE, crop - EDGE))
        r0, c0 = int(np.clip(r0, 0, max(rows - crop, 0))), int(np.clip(c0, 0, max(cols - crop, 0)))
        x0, y0 = labels.gx0 + c0 * cell, labels.gy1 - r0 * cell
        sat, valid = ortho.read(x0=x0, y0=y0, cell=cell, rows=crop, cols=crop)
        street = street_view(frames[i], x=x, y=y, depth_source=depth_source, models=models,
                             x0=x0, y0=y0, cell=cell, side=crop)
        label = np.full((crop, crop), NODATA, np.uint8)
        part = labels.classes[r0:r0 + crop, c0:c0 + crop]
        keep = usable[r0:r0 + crop, c0:c0 + crop]
        label[:part.shape[0], :part.shape[1]] = np.where(keep, part, NODATA)
        label[~valid] = NODATA
        _, elev = cross_view.predict(satellite=sat, street=street)
        sats.append(sat)
        streets.append(street.astype(np.float16))
        classes.append(label)
        elevs.append(elev.astype(np.float32))
        progress((n + 1) / len(indices), f"training tile {n + 1}/{len(indices)}")
    return CrossViewTiles(satellite=np.stack(sats), street=np.stack(streets), classes=np.stack(classes),
                          elevation=np.stack(elevs), frames=list(indices))
