"""Traffic and people: parked cars along the curbs, moving cars and cyclists
on the carriageway, pedestrians on the sidewalks (``TRAFFIC``: none, light,
busy).

Parked cars are static solids of the epoch they belong to; movers go back
and forth along a straight stretch of their lane or sidewalk (to its end: a
junction's far side, a dead end, the world's edge) and are drawn frame by
frame (``Traffic.at``). The orthophoto's epoch has traffic of its own: plan
it again with another generator. In the truth labels all of them are class
other; the class raster keeps the ground below them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..classes import CLASS_CODES
from .street_space import StreetSpace, footprint_inside, street_space
from .world_model import Solid, World

TRAFFIC_LEVELS = ("none", "light", "busy")
# Per level: share of curb slots with a parked car, moving cars and cyclists
# per 1000 m² of carriageway, pedestrians per 1000 m² of sidewalk.
DENSITY = {"none": (0.0, 0.0, 0.0, 0.0), "light": (0.2, 0.2, 0.1, 0.5), "busy": (0.55, 0.6, 0.3, 2.0)}
PARK_OFFSET = 1.05        # parked car's centre from the curb, metres
LANE_OFFSET = 2.6         # moving car's centre from the curb
BIKE_OFFSET = 1.2
CAR_COLOURS = ((236, 236, 232), (28, 28, 30), (168, 170, 172), (110, 112, 116), (38, 62, 120),
               (150, 30, 32), (40, 70, 52), (200, 190, 170), (90, 40, 30))
CLOTHES = ((40, 44, 60), (150, 40, 40), (60, 90, 140), (200, 200, 190), (90, 80, 60), (30, 30, 30),
           (120, 140, 80), (180, 120, 60))
SENSOR_CLEARANCE = 2.5    # movers this close to the sensor step aside (are not drawn)
OTHER = CLASS_CODES["other"]


@dataclass
class Mover:
    """A solid that goes back and forth between two points."""
    solid: Solid
    start: tuple
    end: tuple
    speed: float              # m/s
    phase_s: float            # where on its round trip it is at t = 0

    def at(self, t: float) -> Solid:
        (x0, y0), (x1, y1) = self.start, self.end
        length = math.hypot(x1 - x0, y1 - y0)
        if length < 1e-6:
            return self.solid
        period = 2.0 * length / self.speed
        u = ((t + self.phase_s) % period) / period * 2.0       # 0..2: out and back
        f = u if u <= 1.0 else 2.0 - u
        yaw = math.degrees(math.atan2(x1 - x0, y1 - y0)) + (0.0 if u <= 1.0 else 180.0)
        return replace(self.solid, x=x0 + f * (x1 - x0), y=y0 + f * (y1 - y0), yaw_deg=yaw % 360.0)


@dataclass
class Traffic:
    level: str = "none"
    parked: list = field(default_factory=list)    # [Solid]
    movers: list = field(default_factory=list)    # [Mover]

    def at(self, t: float, sensor_xy=None) -> list:
        """The movers at time t (s from the ride's start), less those within
        SENSOR_CLEARANCE of the sensor."""
        out = [m.at(t) for m in self.movers]
        if sensor_xy is not None:
            sx, sy = sensor_xy
            out = [s for s in out if math.hypot(s.x - sx, s.y - sy) > SENSOR_CLEARANCE]
        return out

    def frozen(self, t: float = 0.0) -> list:
        """Everything at one instant (what an aerial photograph sees)."""
        return list(self.parked) + [m.at(t) for m in self.movers]


def plan_traffic(world: World, level: str, rng, space: StreetSpace | None = None) -> Traffic:
    """Seeded traffic of ``level`` for ``world`` (``rng``: numpy Generator)."""
    if level not in TRAFFIC_LEVELS:
        raise ValueError(f"traffic must be one of {TRAFFIC_LEVELS}, not {level!r}")
    if level == "none":
        return Traffic(level=level)
    space = space or street_space(world)
    parked_share, cars_k, bikes_k, people_k = DENSITY[level]
    cell2 = world.cell ** 2
    road_km2 = float(space.road.sum()) * cell2 / 1000.0
    walk_km2 = float(space.sidewalk.sum()) * cell2 / 1000.0
    parked = _parked_cars(space, rng, parked_share)
    movers = (_movers(space, rng, int(round(cars_k * road_km2)), "car", parked)
              + _movers(space, rng, int(round(bikes_k * road_km2)), "cyclist", parked)
              + _movers(space, rng, int(round(people_k * walk_km2)), "pedestrian", parked))
    return Traffic(level=level, parked=parked, movers=movers)


def _car(rng, x, y, yaw):
    van = rng.random() < 0.12
    colour = CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]
    return Solid(kind="van" if van else "car", x=x, y=y, yaw_deg=yaw,
                 length=float(rng.uniform(5.0, 5.6) if van else rng.uniform(4.1, 4.8)),
                 width=float(rng.uniform(1.9, 2.0) if van else rng.uniform(1.7, 1.85)),
                 height=float(rng.uniform(1.9, 2.2) if van else rng.uniform(1.4, 1.55)),
                 color=colour, profile="car", label=OTHER)


def _far_from(solids, x, y, d):
    return all(math.hypot(s.x - x, s.y - y) >= d for s in solids)


def _parked_cars(space, rng, share):
    if share <= 0:
        return []
    half = 0.5 * space.world.cell
    slot = (space.road & (np.abs(space.to_curb - PARK_OFFSET) <= half) & (space.to_crosswalk > 6.0))
    slots = int(slot.sum() * space.world.cell / 6.0)       # one car per 6 m of curb
    want = int(round(share * slots))
    cars = []
    for r, c in space.cells_where(slot, rng, n_max=40 * want + 100):
        if len(cars) >= want:
            break
        yaw = space.direction_along(space.to_curb, r, c)
        if yaw is None:
            continue
        x, y = space.xy(r, c)
        if not _far_from(cars, x, y, 5.6):
            continue
        car = _car(rng, x, y, yaw + (180.0 if rng.random() < 0.5 else 0.0))
        # a straight curb under the whole car (not a corner's arc)
        ex, ey = math.sin(math.radians(yaw)) * car.length / 2, math.cos(math.radians(yaw)) * car.length / 2
        ok = True
        for sx, sy in ((x + ex, y + ey), (x - ex, y - ey)):
            rr, cc = space.world.to_cell(sx, sy)
            rr, cc = int(rr), int(cc)
            if not (0 <= rr < slot.shape[0] and 0 <= cc < slot.shape[1]) \
                    or abs(space.to_curb[rr, cc] - PARK_OFFSET) > 2 * half + 0.05:
                ok = False
        if ok and footprint_inside(space, car, space.road & (space.to_crosswalk > 2.0)):
            cars.append(car)
    return cars


def _trace(space, mask, x, y, yaw, max_len=160.0, step=1.0):
    """How far a straight line from (x, y) along compass yaw stays in mask."""
    ex, ey = math.sin(math.radians(yaw)), math.cos(math.radians(yaw))
    rows, cols = mask.shape
    d = 0.0
    while d < max_len:
        r, c = space.world.to_cell(x + (d + step) * ex, y + (d + step) * ey)
        r, c = int(math.floor(r)), int(math.floor(c))
        if not (0 <= r < rows and 0 <= c < cols) or not mask[r, c]:
            break
        d += step
    return d


def _movers(space, rng, n, kind, parked):
    if n <= 0:
        return []
    half = 0.5 * space.world.cell
    if kind == "pedestrian":
        lane = space.sidewalk & space.free & (space.from_road > 0.7)
        field_, along_mask = space.from_road, space.sidewalk | space.road & (space.to_crosswalk <= 0)
        speed = (1.0, 1.6)
    else:
        offset = LANE_OFFSET if kind == "car" else BIKE_OFFSET
        lane = space.road & (np.abs(space.to_curb - offset) <= half)
        field_, along_mask = space.to_curb, space.road
        speed = (6.0, 11.0) if kind == "car" else (3.5, 6.0)
    out = []
    for r, c in space.cells_where(lane, rng, n_max=30 * n + 50):
        if len(out) >= n:
            break
        yaw = space.direction_along(field_, r, c)
        if yaw is None:
            continue
        x, y = space.xy(r, c)
        if not _far_from(parked + [m.solid for m in out], x, y, 6.0 if kind != "pedestrian" else 1.5):
            continue
        fwd = _trace(space, along_mask, x, y, yaw)
        back = _trace(space, along_mask, x, y, yaw + 180.0)
        if fwd + back < 15.0:
            continue
        ex, ey = math.sin(math.radians(yaw)), math.cos(math.radians(yaw))
        start = (x - (back - 3.0) * ex, y - (back - 3.0) * ey)
        end = (x + (fwd - 3.0) * ex, y + (fwd - 3.0) * ey)
        if kind == "car":
            solid = _car(rng, x, y, yaw)
        elif kind == "cyclist":
            solid = Solid(kind="cyclist", x=x, y=y, yaw_deg=yaw, length=1.75, width=0.6,
                          height=float(rng.uniform(1.65, 1.85)), profile="bike", label=OTHER,
                          color=CLOTHES[int(rng.integers(len(CLOTHES)))])
        else:
            solid = Solid(kind="pedestrian", x=x, y=y, yaw_deg=yaw, length=0.5, width=0.45,
                          height=float(rng.uniform(1.55, 1.9)), profile="person", label=OTHER,
                          color=CLOTHES[int(rng.integers(len(CLOTHES)))])
        length = math.hypot(end[0] - start[0], end[1] - start[1])
        v = float(rng.uniform(*speed))
        out.append(Mover(solid=solid, start=start, end=end, speed=v,
                         phase_s=float(rng.uniform(0.0, 2.0 * length / v))))
    return out
