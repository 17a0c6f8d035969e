"""Street furniture: lamp posts, poles, signs, bins, benches and bollards
along the curbs, fences and hedges along the green edges of the sidewalks.

Placed from the class raster (``street_space``), so any layout gets them;
they keep clear of the route corridor (``keep_clear``, a boolean mask) so
that the ride never passes through a bin. Static solids of both epochs.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import distance_transform_edt

from ..classes import CLASS_CODES
from .street_space import StreetSpace, footprint_inside
from .world_model import Solid

OTHER, VEGETATION = CLASS_CODES["other"], CLASS_CODES["vegetation"]
GREY_METAL = (120, 124, 128)
DARK_METAL = (52, 56, 58)
# kind -> (spacing along the curb in metres, share of slots used)
CURB_ITEMS = {"lamp": (28.0, 0.9), "pole": (45.0, 0.5), "sign": (40.0, 0.6), "bin": (50.0, 0.6),
              "bollard": (70.0, 0.4)}


def place_furniture(space: StreetSpace, rng, keep_clear: np.ndarray | None = None) -> list:
    """Seeded furniture solids for the world of ``space``."""
    world = space.world
    clear = np.zeros(world.shape, bool) if keep_clear is None else keep_clear
    half = 0.5 * world.cell
    curb_band = space.sidewalk & space.free & ~clear & (np.abs(space.from_road - 0.45) <= half) \
        & (space.to_crosswalk > 3.0)
    curb_m = float(curb_band.sum()) * world.cell
    out: list = []
    for kind, (spacing, share) in CURB_ITEMS.items():
        want = int(round(share * curb_m / spacing / 2.0))     # a curb band has two cell rows' worth
        placed = 0
        for r, c in space.cells_where(curb_band, rng, n_max=20 * want + 20):
            if placed >= want:
                break
            x, y = space.xy(r, c)
            if any(math.hypot(s.x - x, s.y - y) < 4.0 for s in out):
                continue
            yaw = space.direction_along(space.from_road, r, c) or 0.0
            items = _curb_item(kind, x, y, yaw, rng)
            if all(footprint_inside(space, s, space.sidewalk & ~clear) for s in items if s.bottom == 0):
                out.extend(items)
                placed += 1
    out.extend(_benches(space, rng, clear, out))
    out.extend(_green_edges(space, rng, clear))
    return out


def _curb_item(kind, x, y, yaw, rng):
    if kind == "lamp":
        return [Solid(kind="lamp", x=x, y=y, yaw_deg=yaw, length=0.22, width=0.22,
                      height=float(rng.uniform(5.5, 7.0)), color=DARK_METAL, profile="post")]
    if kind == "pole":
        return [Solid(kind="pole", x=x, y=y, yaw_deg=yaw, length=0.18, width=0.18,
                      height=float(rng.uniform(3.0, 4.5)), color=GREY_METAL, profile="post")]
    if kind == "sign":
        board = (214, 40, 40) if rng.random() < 0.4 else (30, 80, 170)
        return [Solid(kind="sign", x=x, y=y, yaw_deg=yaw, length=0.1, width=0.1, height=2.6,
                      color=GREY_METAL, profile="post"),
                Solid(kind="sign", x=x, y=y, yaw_deg=yaw + 90.0, length=0.7, width=0.12, height=2.6,
                      bottom=1.95, color=board)]
    if kind == "bin":
        return [Solid(kind="bin", x=x, y=y, yaw_deg=yaw, length=0.55, width=0.55, height=1.0,
                      color=(46, 86, 60), profile="post")]
    # a short row of bollards along the curb
    ex, ey = math.sin(math.radians(yaw)), math.cos(math.radians(yaw))
    return [Solid(kind="bollard", x=x + k * 1.5 * ex, y=y + k * 1.5 * ey, yaw_deg=yaw, length=0.2,
                  width=0.2, height=0.9, color=DARK_METAL, profile="post") for k in (-1, 0, 1)]


def _benches(space, rng, clear, placed):
    """Benches on the sidewalk's back edge, facing the street, where it borders green."""
    world = space.world
    green = world.ground_class == VEGETATION
    from_green = _near(green, world.cell)
    band = space.sidewalk & space.free & ~clear & (from_green <= 0.5) & (space.from_road > 1.8)
    out = []
    want = int(round(float(band.sum()) * world.cell / 150.0))
    for r, c in space.cells_where(band, rng, n_max=20 * want + 20):
        if len(out) >= want:
            break
        x, y = space.xy(r, c)
        if any(math.hypot(s.x - x, s.y - y) < 8.0 for s in out + placed):
            continue
        yaw = space.direction_along(space.from_road, r, c)
        if yaw is None:
            continue
        bench = Solid(kind="bench", x=x, y=y, yaw_deg=yaw, length=1.8, width=0.55, height=0.85,
                      color=(118, 84, 52))
        if footprint_inside(space, bench, (space.sidewalk | green) & ~clear):
            out.append(bench)
    return out


def _green_edges(space, rng, clear):
    """Fences and hedges: runs of a few metres on the green side of a
    sidewalk's edge."""
    world = space.world
    green = (world.ground_class == VEGETATION) & space.free & ~clear
    from_walk = _near(space.sidewalk, world.cell)
    edge = green & (np.abs(from_walk - 0.4) <= 0.5 * world.cell)
    out = []
    want = int(round(float(edge.sum()) * world.cell / 45.0))
    for r, c in space.cells_where(edge, rng, n_max=10 * want + 10):
        if len(out) >= want:
            break
        x, y = space.xy(r, c)
        if any(math.hypot(s.x - x, s.y - y) < 10.0 for s in out):
            continue
        yaw = space.direction_along(from_walk, r, c)
        if yaw is None:
            continue
        hedge = rng.random() < 0.5
        run = Solid(kind="hedge" if hedge else "fence", x=x, y=y, yaw_deg=yaw,
                    length=float(rng.uniform(4.0, 9.0)), width=0.7 if hedge else max(0.12, world.cell),
                    height=float(rng.uniform(0.9, 1.2)) if hedge else 1.1,
                    color=(48, 92, 40) if hedge else (70, 72, 70),
                    label=VEGETATION if hedge else OTHER)
        if footprint_inside(space, run, green):
            out.append(run)
    return out


def _near(mask, cell):
    return (distance_transform_edt(~mask) * cell).astype(np.float32)
