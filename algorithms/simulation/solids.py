"""Solids (``world_model.Solid``: furniture, vehicles, people) on the 2.5D grid.

A solid covers the cells whose centres fall in its footprint and raises their
ground column to its top (or, with ``bottom > 0``, adds an overhang: a sign
board). ``stamp_solids`` draws static solids into a copy of a World (the
class raster written from the original keeps the ground below them); the
renderer overlays moving solids frame by frame through the same
``solid_cells``. Each solid has two colour parts (``part_colours``): a car's
body and its glazed cabin sides, a person's clothes and head.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .world_model import Solid, World

GLASS = (52, 62, 74)
HAIR = (60, 46, 36)
CAR_BODY = 0.95          # top of a car's body below the cabin, metres
BIKE_FRAME = 1.0
# LiDAR reflectivity (Ouster 0..255 scale) of a solid's main part by kind.
REFLECTIVITY = {"car": 85.0, "van": 85.0, "cyclist": 60.0, "pedestrian": 45.0, "pole": 95.0,
                "lamp": 95.0, "sign": 150.0, "bin": 55.0, "bench": 60.0, "bollard": 90.0,
                "fence": 80.0, "hedge": 115.0}
GLASS_REFLECTIVITY = 20.0


def solid_cells(solid: Solid, *, origin_x: float, origin_y: float, cell: float, shape):
    """(rows, cols, top above base, part) of the cells the solid covers; part
    1 is the main part, 2 the second (cabin, rider, head). A solid thinner
    than a cell still covers the cell of its centre."""
    rows, cols = shape
    half = 0.5 * math.hypot(solid.length, solid.width) + cell
    c0 = max(int(math.floor((solid.x - half - origin_x) / cell)), 0)
    c1 = min(int(math.ceil((solid.x + half - origin_x) / cell)), cols)
    r0 = max(int(math.floor((origin_y - solid.y - half) / cell)), 0)
    r1 = min(int(math.ceil((origin_y - solid.y + half) / cell)), rows)
    empty = (np.zeros(0, np.int64),) * 2 + (np.zeros(0, np.float32), np.zeros(0, np.uint8))
    if c1 <= c0 or r1 <= r0:
        return empty
    xs = origin_x + (np.arange(c0, c1) + 0.5) * cell - solid.x
    ys = origin_y - (np.arange(r0, r1) + 0.5) * cell - solid.y
    yaw = math.radians(solid.yaw_deg)
    along = xs[None, :] * math.sin(yaw) + ys[:, None] * math.cos(yaw)
    across = xs[None, :] * math.cos(yaw) - ys[:, None] * math.sin(yaw)
    hl, hw = max(solid.length / 2, 1e-6), max(solid.width / 2, 1e-6)
    qa, qb = along / hl, across / hw
    if solid.profile in ("person", "post"):
        inside = qa * qa + qb * qb <= 1.0
    else:
        inside = (np.abs(qa) <= 1.0) & (np.abs(qb) <= 1.0)
    cr, cc = int((origin_y - solid.y) / cell) - r0, int((solid.x - origin_x) / cell) - c0
    if 0 <= cr < inside.shape[0] and 0 <= cc < inside.shape[1]:
        inside[cr, cc] = True
    top = np.full(inside.shape, solid.height, np.float32)
    part = np.ones(inside.shape, np.uint8)
    if solid.profile == "car":
        cabin = (qa > -0.55) & (qa < 0.35) & (np.abs(qb) < 0.85)
        top = np.where(cabin, solid.height, min(CAR_BODY, solid.height)).astype(np.float32)
        part[cabin] = 2
        # rounded corners: bumpers lower
        top[np.abs(qa) > 0.9] = min(0.75, solid.height)
    elif solid.profile == "bike":
        rider = np.abs(qa) < 0.25
        top = np.where(rider, solid.height, min(BIKE_FRAME, solid.height)).astype(np.float32)
        part[rider] = 2
    elif solid.profile == "person":
        head = qa * qa + qb * qb < 0.3
        part[head] = 2
    rr, cc_ = np.nonzero(inside)
    return rr + r0, cc_ + c0, top[rr, cc_], part[rr, cc_]


def part_colours(solid: Solid):
    """((top rgb, side rgb) of part 1, (top rgb, side rgb) of part 2)."""
    body = tuple(float(c) for c in solid.color[:3])
    if solid.profile == "car":
        return (body, body), (body, GLASS)
    if solid.profile == "person":
        return (body, body), (HAIR, body)
    if solid.profile == "bike":
        return ((40.0, 40.0, 44.0), (40.0, 40.0, 44.0)), (body, body)
    return (body, body), (body, body)


def part_reflectivity(solid: Solid):
    main = REFLECTIVITY.get(solid.kind, 60.0)
    return main, (GLASS_REFLECTIVITY if solid.profile == "car" else main)


def stamp_solids(world: World, solids) -> World:
    """A copy of ``world`` with ``solids`` drawn into its ground column and
    overhang (class ``Solid.label``); the original is left as it is. Solids
    never enter buildings or landmark bodies."""
    if not solids:
        return world
    gh, gc = world.ground_height.copy(), world.ground_class.copy()
    ob, ot, oc = world.overhang_bottom.copy(), world.overhang_top.copy(), world.overhang_class.copy()
    index = (np.zeros(world.shape, np.uint16) if world.solid_index is None else world.solid_index.copy())
    first = len(world.solids)
    if 2 * (first + len(solids)) + 1 > np.iinfo(np.uint16).max:
        raise ValueError(f"too many solids ({first + len(solids)}) for one world")
    blocked = (world.object_id > 0) | (world.landmark_id > 0)
    for k, s in enumerate(solids):
        r, c, top, part = solid_cells(s, origin_x=world.origin_x, origin_y=world.origin_y,
                                      cell=world.cell, shape=world.shape)
        keep = ~blocked[r, c]
        r, c, top, part = r[keep], c[keep], top[keep], part[keep]
        if not r.size:
            continue
        base = float(np.median(world.ground_height[r, c]))
        pal = (2 * (first + k) + part).astype(np.uint16)
        if s.bottom > 0:
            free = (ot[r, c] <= 0) & (gh[r, c] < base + s.bottom)
            r, c, pal = r[free], c[free], pal[free]
            ob[r, c] = base + s.bottom
            ot[r, c] = base + s.height
            oc[r, c] = s.label
            index[r, c] = pal
            continue
        z = base + top
        up = z > gh[r, c]
        r, c, z, pal = r[up], c[up], z[up], pal[up]
        gh[r, c] = z
        gc[r, c] = s.label
        index[r, c] = pal
        # a canopy the solid reaches into starts above it
        buried = (ot[r, c] > 0) & (ot[r, c] <= z + 0.1)
        ot[r[buried], c[buried]] = 0.0
        ob[r[buried], c[buried]] = 0.0
        oc[r[buried], c[buried]] = 0
        lifted = (ot[r, c] > 0) & (ob[r, c] < z)
        ob[r[lifted], c[lifted]] = z[lifted]
    return replace(world, ground_height=gh, ground_class=gc, overhang_bottom=ob, overhang_top=ot,
                   overhang_class=oc, solids=list(world.solids) + list(solids), solid_index=index)


def palette(solids):
    """(top rgb, side rgb, reflectivity) tables indexed like World.solid_index."""
    n = 2 * len(solids) + 1
    top = np.zeros((n, 3), np.float32)
    side = np.zeros((n, 3), np.float32)
    refl = np.zeros(n, np.float32)
    for k, s in enumerate(solids):
        for p, (t, sd) in enumerate(part_colours(s), start=1):
            top[2 * k + p], side[2 * k + p] = t, sd
        refl[2 * k + 1], refl[2 * k + 2] = part_reflectivity(s)
    return top, side, refl

