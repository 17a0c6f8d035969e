"""Where things can stand in a World: distances to the curb and the
directions along it, read from the class raster alone, so furniture and
traffic are placed the same way in every layout (procedural or real)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from ..classes import CLASS_CODES
from .solids import solid_cells
from .world_model import World

ROAD, SIDEWALK, CROSSWALK = CLASS_CODES["road"], CLASS_CODES["sidewalk"], CLASS_CODES["crosswalk"]


@dataclass
class StreetSpace:
    world: World
    road: np.ndarray          # bool: carriageway (road or crosswalk)
    sidewalk: np.ndarray      # bool
    to_curb: np.ndarray       # float32 metres: road cell -> nearest non-road cell
    from_road: np.ndarray     # float32 metres: cell -> nearest road cell
    to_crosswalk: np.ndarray  # float32 metres: cell -> nearest crosswalk cell
    free: np.ndarray          # bool: no building, landmark or overhang below 2.5 m

    def direction_along(self, field: np.ndarray, r: int, c: int) -> float | None:
        """Compass yaw (degrees) along the iso-lines of a distance field at a
        cell; None where the field has no clear gradient (a junction)."""
        f = field
        if not (1 <= r < f.shape[0] - 1 and 1 <= c < f.shape[1] - 1):
            return None
        de = (f[r, c + 1] - f[r, c - 1]) / 2.0         # towards east
        dn = (f[r - 1, c] - f[r + 1, c]) / 2.0         # towards north
        g = math.hypot(de, dn)
        if g < 0.5 * self.world.cell:
            return None
        # along the curb: the gradient turned by 90 degrees
        return math.degrees(math.atan2(-dn, de)) % 180.0

    def cells_where(self, mask: np.ndarray, rng, n_max: int):
        """Up to n_max random (row, col) cells of a mask."""
        rr, cc = np.nonzero(mask)
        if not rr.size:
            return []
        pick = rng.permutation(rr.size)[:n_max]
        return list(zip(rr[pick].tolist(), cc[pick].tolist()))

    def xy(self, r, c):
        x, y = self.world.to_world(r, c)
        return float(x), float(y)


def street_space(world: World) -> StreetSpace:
    cell = world.cell
    gc = world.ground_class
    road = (gc == ROAD) | (gc == CROSSWALK)
    crosswalk = gc == CROSSWALK
    to_curb = (distance_transform_edt(road) * cell).astype(np.float32)
    from_road = (distance_transform_edt(~road) * cell).astype(np.float32)
    to_cw = (distance_transform_edt(~crosswalk) * cell).astype(np.float32) if crosswalk.any() \
        else np.full(gc.shape, np.inf, np.float32)
    low_overhang = (world.overhang_top > 0) & (world.overhang_bottom < 2.5)
    free = (world.object_id == 0) & (world.landmark_id == 0) & ~low_overhang
    return StreetSpace(world=world, road=road, sidewalk=gc == SIDEWALK, to_curb=to_curb,
                       from_road=from_road, to_crosswalk=to_cw, free=free)


def footprint_inside(space: StreetSpace, solid, mask: np.ndarray) -> bool:
    """Whether every cell of a solid's footprint lies in ``mask`` (and free)."""
    w = space.world
    r, c, _, _ = solid_cells(solid, origin_x=w.origin_x, origin_y=w.origin_y, cell=w.cell, shape=w.shape)
    if not r.size:
        return False
    return bool(np.all(mask[r, c] & space.free[r, c]))
