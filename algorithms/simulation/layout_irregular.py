"""The irregular procedural layout source: a seeded city of curved and
diagonal streets, T-junctions and dead ends, with sidewalks of varying width
on both sides, one side or none, some set back from the road by a verge or a
parking lane; blocks of the shapes the streets leave, built along their
frontages; parks, street trees and landmark sites facing the sidewalks, as a
``Layout`` (``painter.paint`` rasterises it).

``irregular_layout(seed)`` draws everything from one ``numpy`` generator, so
the layout depends on the seed alone. The street network is a template
(a curved avenue, two cross streets, a south street ending at one of them, a
diagonal from the avenue to a cross street, a curved north street from the
diagonal, two dead ends) whose positions, angles, curves and cross-sections
are drawn; a draw whose junctions come too close or meet too flat is drawn
again. Layout knobs are the module constants below; ``docs/simulation.md``
(section "The irregular city") describes them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pyproj import CRS, Transformer
from shapely.affinity import translate
from shapely.geometry import LineString, Point, Polygon, box
from shapely.geometry.polygon import orient
from shapely.errors import TopologicalError
from shapely.ops import polygonize, unary_union

from ..classes import REFERENCE_CLASSES
from ..geo import utm_epsg
from .landmarks import LANDMARK_COLOURS
from .layout_trees import TreePlanting
from .layout import DEFAULT_BURN_ORDER, OTHER_SURFACE, LandmarkSite, Layout, LayoutFeature, Roof
from .painter import CURB_HEIGHT
from .shapes import circle, clean, polygon_parts
from .world_model import Tree

# ---------------------------------------------------------------- layout knobs
WORLD_SIZE = (400.0, 400.0)        # width (east), height (north), metres
ROAD_WIDTH = {"avenue": (9.0, 11.0), "street": (6.5, 8.0), "lane": (5.5, 6.5)}
SIDEWALK_WIDTH = (1.5, 4.0)        # drawn per side of each street
NO_SIDEWALK_PROBABILITY = 0.15     # a side of a street (not the avenue) without a sidewalk
VERGE_WIDTH = (1.5, 3.0)           # grass strip between the road and the sidewalk
VERGE_PROBABILITY = 0.3
PARKING_WIDTH = (2.0, 2.5)         # parking lane between the road and the sidewalk
PARKING_PROBABILITY = 0.2
TURNING_HEAD = 2.5                 # a dead end's turning circle: this much wider than the road, radius
MIN_JUNCTION_GAP = 35.0            # metres between junctions of a drawn network
MIN_JUNCTION_ANGLE = 35.0          # degrees between streets meeting
CROSSWALK_HALF_WIDTH = 1.5         # at least, along the crossed road; else half the sidewalk's width
BUILDING_HEIGHT = (6.0, 25.0)
BUILDING_DEPTH = (9.0, 14.0)
LOT_WIDTH = (10.0, 24.0)
PASSAGE_PROBABILITY = 0.15         # a gap of 3-6 m between neighbouring lots
SETBACK = 0.5                      # buildings this far inside their block
DETACHED_CLEARANCE = 6.0           # free-standing buildings in large courtyards keep this much space around
PAVED_COURTYARD_PROBABILITY = 0.25
N_LANDMARKS = 20
STREET_TREE_SPACING = (7.0, 10.0)
WALK_MARGIN = 4.0                  # walkable lines (and routes) stay this far inside the extent
MAX_LOOP_FACES = 8                 # loops are unions of up to this many adjacent faces of the walkable network

STREET_NAMES = ("Kastani", "Pepleri", "Vanemuise", "Jakobi", "Tahe", "Riia", "Aleksandri", "Kalda",
                "Turu", "Raatuse", "Lai", "Ruutli", "Vallikraavi", "Kuperjanovi")
# Landmark kinds: the first of each pool always, the rest drawn.
PLAZA_KINDS = (("clock_tower", "tower", "obelisk", "water_tower", "statue"),
               ("memorial_column", "sphere_sculpture", "pyramid_sculpture", "round_tower", "arch",
                "cube_sculpture", "statue", "tower", "gazebo"))
NICHE_KINDS = (("kiosk", "bus_shelter", "sign_board"),
               ("phone_booth", "advertising_column", "kiosk", "bus_shelter", "sign_board"))
PARK_KINDS = (("fountain",), ("gazebo", "statue", "obelisk", "memorial_column"))
PLAZA_SIZE = {"water_tower": 10.0, "gazebo": 9.5, "tower": 9.0, "round_tower": 9.0, "arch": 9.0}
NICHE_SIZE = {"bus_shelter": (6.0, 4.5), "sign_board": (6.0, 4.5), "kiosk": (5.5, 4.5)}

FLAT = 2                           # shapely's flat line end


@dataclass
class Side:
    """What lies between a street's road edge and its block, on one side."""
    sidewalk: float = 0.0          # width, metres; 0: no sidewalk
    verge: float = 0.0
    parking: float = 0.0

    @property
    def outer(self):
        return self.parking + self.verge + self.sidewalk


@dataclass
class Street:
    name: str
    kind: str                      # avenue, street, lane (the road width range)
    line: LineString               # the centreline as drawn, world CRS
    width: float = 0.0
    left: Side = field(default_factory=Side)
    right: Side = field(default_factory=Side)
    starts_on: int | None = None   # index of the street a T-junction starts it on
    ends_on: int | None = None
    dead_end: bool = False
    road_line: LineString | None = None   # extended across the road it meets
    walk_line: LineString | None = None   # extended to the far side of that road's corridor

    def side(self, sign):
        return self.left if sign > 0 else self.right


# ----------------------------------------------------------------- geometry

def _overlay(a, op, b):
    """``a.<op>(b)`` (``op`` "difference" or "union"); where GEOS gives up on the pair (a
    TopologicalError on some seeds' growing unions of roads), the same on both made valid by a
    zero buffer. Seeds that never failed are drawn exactly as before."""
    try:
        return getattr(a, op)(b)
    except TopologicalError:
        return getattr(a.buffer(0), op)(b.buffer(0))

def _direction(line, at_start):
    c = np.asarray(line.coords)
    d = c[1] - c[0] if at_start else c[-1] - c[-2]
    return d / np.hypot(*d)


def _local_direction(line, p):
    s = line.project(Point(p))
    a, b = line.interpolate(max(s - 1.0, 0.0)), line.interpolate(min(s + 1.0, line.length))
    d = np.array([b.x - a.x, b.y - a.y])
    return d / np.hypot(*d)


def _meet_angle(line, other, at_start):
    """Degrees (0-90) between the end of ``line`` and ``other`` where it meets it."""
    p = line.coords[0] if at_start else line.coords[-1]
    c = abs(float(np.dot(_direction(line, at_start), _local_direction(other, p))))
    return math.degrees(math.acos(min(c, 1.0)))


def _extend(line, start, end):
    """The line with its ends moved outwards along its end directions."""
    c = [tuple(v) for v in np.asarray(line.coords)]
    if start:
        c[0] = tuple(np.asarray(c[0]) - _direction(line, True) * start)
    if end:
        c[-1] = tuple(np.asarray(c[-1]) + _direction(line, False) * end)
    return LineString(c)


def _strip(line, sign, a, b):
    """The band between offsets a and b (metres, a < b) on one side of a line."""
    outer = line.buffer(sign * b, single_sided=True, cap_style=FLAT)
    if a <= 0:
        return outer
    return outer.difference(line.buffer(sign * a, single_sided=True, cap_style=FLAT))


def _offset(line, sign, d):
    """The line offset ``d`` metres to one side, in the line's direction."""
    g = line.parallel_offset(d, "left" if sign > 0 else "right", join_style=2)
    parts = [g] if g.geom_type == "LineString" else list(getattr(g, "geoms", []))
    parts = [p for p in parts if p.length > 0]
    if sign < 0:            # shapely 1.8 returns right-hand offsets reversed
        parts = [LineString(list(p.coords)[::-1]) for p in parts]
    return parts


def _axis_of(line):
    """"ns" / "ew" for a straight axis-aligned line, else None."""
    c = np.asarray(line.coords)
    if np.allclose(c[:, 0], c[0, 0]):
        return "ns"
    if np.allclose(c[:, 1], c[0, 1]):
        return "ew"
    return None


def _lines(geom):
    if geom.is_empty:
        return []
    if geom.geom_type == "LineString":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "LineString" and g.length > 0]


# ----------------------------------------------------------------- generator
class _IrregularCity(TreePlanting):
    def __init__(self, rng, *, center_lat, center_lon):
        self.rng = rng
        self.epsg = utm_epsg(lat=center_lat, lon=center_lon)
        tr = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(self.epsg), always_xy=True)
        cx, cy = tr.transform(center_lon, center_lat)
        self.W, self.H = WORLD_SIZE
        self.ox = float(round(cx - self.W / 2))
        self.oy = float(round(cy + self.H / 2)) - self.H
        # Built in local metres (origin at the south-west corner): GEOS's
        # overlays are robust there, less so at UTM magnitudes; moved at the end.
        self.frame = box(0.0, 0.0, self.W, self.H)
        self.features = {name: [] for name in (OTHER_SURFACE,) + tuple(REFERENCE_CLASSES)}
        self.trees = []
        self.sites = []          # LandmarkSite
        self.carves = []         # plazas and niches cut from the blocks for the sites

    def add(self, geom, layer, top, painted_roof=None, **attrs):
        g = clean(geom.intersection(self.frame) if geom is not None else None)
        if g is None:
            return None
        feats = self.features[layer]
        if layer != OTHER_SURFACE:
            attrs.setdefault("id", len(feats) + 1)
        feats.append(LayoutFeature(geometry=g, attributes=dict(attrs), top=float(top), roof=painted_roof))
        return g

    # --- the street network ----------------------------------------------
    def draw_network(self):
        for self.draws in range(1, 201):
            streets = self._template()
            if self._network_ok(streets):
                self.streets = streets
                return
        raise RuntimeError("no street network met the junction spacing in 200 draws")

    def _template(self):
        rng, W, H = self.rng, self.W, self.H

        def at(xs, ys):
            return LineString(list(zip(xs, ys)))

        yc, amp, wave, phase = rng.uniform(195, 220), rng.uniform(14, 26), rng.uniform(380, 520), rng.uniform(0, 2 * np.pi)

        def avenue_y(x):
            return yc + amp * np.sin(2 * np.pi * x / wave + phase)

        xs = np.arange(-10.0, W + 10.1, 5.0)
        avenue = at(xs, avenue_y(xs))
        xw, xe, ys = rng.uniform(65, 95), rng.uniform(295, 325), rng.uniform(65, 95)
        west = at([xw, xw], [-10.0, H + 10.0])
        east = at([xe, xe], [-10.0, H + 10.0])
        south = at([-10.0, xe], [ys, ys])
        # The diagonal leaves the avenue to the north-west and ends on the west street.
        xd, theta = rng.uniform(195, 230), math.radians(rng.uniform(40, 50))
        yd = float(avenue_y(xd))
        y_end = yd + (xd - xw) * math.tan(theta)
        diagonal = at([xd, xw], [yd, y_end])
        # The north street leaves the diagonal eastwards, bending on its way to the edge.
        yn = yd + rng.uniform(0.45, 0.6) * (y_end - yd)
        xn = xd - (yn - yd) / math.tan(theta)
        bend = rng.uniform(-30, 30)
        t = np.linspace(0.0, 1.0, 25)
        bx = (1 - t) ** 2 * xn + 2 * t * (1 - t) * ((xn + W) / 2) + t ** 2 * (W + 10.0)
        by = yn + 2 * t * (1 - t) * bend + t ** 2 * rng.uniform(-10, 10)
        north = at(bx, by)
        # Dead ends: one off the south street northwards, one off the east street eastwards.
        x1, l1 = rng.uniform(150, 250), rng.uniform(40, 60)
        dead_south = at([x1, x1], [ys, ys + l1])
        y2, l2 = rng.uniform(105, 150), rng.uniform(40, 55)
        dead_east = at([xe, xe + l2], [y2, y2])
        names = list(STREET_NAMES)
        rng.shuffle(names)
        specs = [("avenue", avenue, None, None, False, "puiestee"), ("street", west, None, None, False, "tanav"),
                 ("street", east, None, None, False, "tanav"), ("street", south, None, 2, False, "tanav"),
                 ("street", diagonal, 0, 1, False, "tanav"), ("street", north, 4, None, False, "tanav"),
                 ("lane", dead_south, 3, None, True, "poik"), ("lane", dead_east, 2, None, True, "poik")]
        streets = [Street(name=f"{names[i]} {suffix}", kind=kind, line=line, starts_on=s0, ends_on=s1, dead_end=d)
                   for i, (kind, line, s0, s1, d, suffix) in enumerate(specs)]
        for s in streets:
            s.width = float(rng.uniform(*ROAD_WIDTH[s.kind]))
            s.left, s.right = self._side(s), self._side(s)
        # At least one stretch with a sidewalk on one side only, and one with none.
        one_sided = streets[int(rng.integers(3, 6))]
        one_sided.left.sidewalk = 0.0
        if not one_sided.right.sidewalk:
            one_sided.right.sidewalk = float(rng.uniform(*SIDEWALK_WIDTH))
        bare = streets[7]
        bare.left, bare.right = Side(), Side()
        return streets

    def _side(self, street):
        rng = self.rng
        if street.kind != "avenue" and rng.random() < NO_SIDEWALK_PROBABILITY:
            return Side()
        side = Side(sidewalk=float(rng.uniform(*SIDEWALK_WIDTH)))
        u = rng.random()
        if u < VERGE_PROBABILITY:
            side.verge = float(rng.uniform(*VERGE_WIDTH))
        elif u < VERGE_PROBABILITY + PARKING_PROBABILITY and not street.dead_end:
            side.parking = float(rng.uniform(*PARKING_WIDTH))
        return side

    def _network_ok(self, streets):
        nodes = []
        for i, a in enumerate(streets):
            for j in range(i + 1, len(streets)):
                b = streets[j]
                hit = a.line.buffer(0.5).intersection(b.line.buffer(0.5))
                if hit.is_empty:
                    continue
                c = hit.centroid
                ang = math.degrees(math.acos(min(abs(float(np.dot(_local_direction(a.line, (c.x, c.y)),
                                                                  _local_direction(b.line, (c.x, c.y))))), 1.0)))
                if ang < MIN_JUNCTION_ANGLE:
                    return False
                nodes.append((c.x, c.y))
        for s in streets:
            if s.dead_end:      # the turning head well clear of every other street
                end = Point(s.line.coords[-1])
                if min(o.line.distance(end) for o in streets if o is not s) < 25.0:
                    return False
        xy = np.array(nodes)
        gaps = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        np.fill_diagonal(gaps, np.inf)
        return bool(gaps.min() >= MIN_JUNCTION_GAP)

    # --- cross-sections ---------------------------------------------------
    def corridors(self):
        """Extend T-junction streets across the road they meet; the road,
        the strips and the corridor (road and both sides) of every street."""
        for s in self.streets:
            road_ext, walk_ext = [0.0, 0.0], [0.0, 0.0]
            for k, (other, at_start) in enumerate(((s.starts_on, True), (s.ends_on, False))):
                if other is None:
                    continue
                o = self.streets[other]
                sin = math.sin(math.radians(_meet_angle(s.line, o.line, at_start)))
                road_ext[k] = o.width / 2 / sin + 0.5
                walk_ext[k] = (o.width / 2 + max(o.left.outer, o.right.outer)) / sin + 1.0
            s.road_line = _extend(s.line, *road_ext)
            s.walk_line = _extend(s.line, *walk_ext)
        # The part of an extension beyond the road it meets is cut off: only
        # what lies over that road is kept.
        base_road = [s.line.buffer(s.width / 2, cap_style=FLAT) for s in self.streets]
        # ``reach`` keeps the whole extended corridor: where it crosses the
        # far side of the road met, the junction is paved.
        self.carriage, self.corridor, reach = [], [], []
        for k, s in enumerate(self.streets):
            met = [base_road[o] for o in (s.starts_on, s.ends_on) if o is not None]
            road, corridor = self._cross_section(s, s.line)
            reach.append(corridor)
            if met:
                ext_road, ext_corridor = self._cross_section(s, s.road_line)
                over = unary_union(met)
                road = road.union(ext_road.intersection(over))
                corridor = corridor.union(ext_corridor.intersection(over))
                reach[-1] = ext_corridor
            if s.dead_end:
                head = circle(*s.line.coords[-1], s.width / 2 + TURNING_HEAD)
                road, corridor = road.union(head), corridor.union(head)
            self.carriage.append(road)
            self.corridor.append(corridor)
        self.carriage_all = unary_union(self.carriage)
        junctions = [(i, j) for i in range(len(self.streets)) for j in range(i + 1, len(self.streets))
                     if self.carriage[i].intersects(self.carriage[j])]
        self.junctions = junctions
        self.zones = unary_union([reach[i].intersection(self.corridor[j]).union(self.corridor[i].intersection(reach[j]))
                                  for i, j in junctions])

    @staticmethod
    def _cross_section(s, line):
        """The road and the corridor (road and both sides) along ``line``."""
        road = line.buffer(s.width / 2, cap_style=FLAT)
        parts = [road] + [_strip(line, sign, 0.0, s.width / 2 + s.side(sign).outer)
                          for sign in (1, -1) if s.side(sign).outer > 0]
        return road, unary_union(parts)

    def streetscape(self):
        """Roads, crosswalks, parking lanes, verges, sidewalks and the paved
        junction corners; the walkable centrelines."""
        streets, zones, carriage_all = self.streets, self.zones, self.carriage_all
        walk_lines, crossings = [], []
        for k, s in enumerate(streets):
            for sign in (1, -1):
                side = s.side(sign)
                if not side.sidewalk:
                    continue
                d = s.width / 2 + side.parking + side.verge + side.sidewalk / 2
                for ln in _offset(s.walk_line, sign, d):
                    walk_lines.append(ln)
                    band = ln.buffer(max(side.sidewalk / 2, CROSSWALK_HALF_WIDTH), cap_style=FLAT)
                    cross = band.difference(self.carriage[k]).intersection(carriage_all)
                    crossings.extend(p for p in polygon_parts(cross) if p.area >= 1.0)
        taken = None
        self.crosswalks = []
        for p in crossings:
            g = p if taken is None else p.difference(taken)
            g = self.add(g, "crosswalk", 0.0, kind="crosswalk") if clean(g) else None
            if g is not None:
                self.crosswalks.append(g)
                taken = g if taken is None else taken.union(g)
        crosswalk_all = taken
        squares = [self.carriage[i].intersection(self.carriage[j]) for i, j in self.junctions]
        square_all = unary_union(squares)
        cut = square_all if crosswalk_all is None else square_all.union(crosswalk_all)
        road_done = cut
        for s, road in zip(streets, self.carriage):
            axis = _axis_of(s.line)
            attrs = dict(kind="segment" if axis else "street", axis=axis, name=s.name, width=round(s.width, 2),
                         centre=(s.line.coords[0][0] if axis == "ns" else s.line.coords[0][1]) if axis else None)
            head = None
            if s.dead_end:
                head = circle(*s.line.coords[-1], s.width / 2 + TURNING_HEAD).difference(
                    s.line.buffer(s.width / 2, cap_style=FLAT))
                road = road.difference(head)
            self.add(_overlay(road, "difference", road_done), "road", 0.0, **attrs)
            road_done = _overlay(road_done, "union", road)
            if head is not None:
                self.add(_overlay(head, "difference", road_done), "road", 0.0,
                         **dict(attrs, kind="turning_head", axis=None, centre=None))
                road_done = _overlay(road_done, "union", head)
        for (i, j), sq in zip(self.junctions, squares):
            g = sq if crosswalk_all is None else sq.difference(crosswalk_all)
            t_junction = i in (streets[j].starts_on, streets[j].ends_on) or j in (streets[i].starts_on,
                                                                                 streets[i].ends_on)
            self.add(g, "road", 0.0, kind="intersection", axis=None, name=f"{streets[i].name} / {streets[j].name}",
                     width=None, centre=None, legs=3 if t_junction else 4)
        # Strips outside the junction zones: parking (asphalt), verge (grass), sidewalk.
        verge_lines = []
        for s in streets:
            for sign, side_name in ((1, "left"), (-1, "right")):
                side = s.side(sign)
                a0 = s.width / 2
                a1, a2, a3 = a0 + side.parking, a0 + side.parking + side.verge, a0 + side.outer
                common = dict(name=s.name, side=side_name, axis=None, width=None, centre=None)
                if side.parking:
                    self.add(_strip(s.line, sign, a0, a1).difference(zones).difference(carriage_all),
                             "road", 0.0, kind="parking", **common)
                if side.verge:
                    g = self.add(_strip(s.line, sign, a1, a2).difference(zones).difference(carriage_all),
                                 "vegetation", 0.1, kind="verge", name=s.name)
                    if g is not None:
                        verge_lines.append((_offset(s.line, sign, (a1 + a2) / 2), g))
                if side.sidewalk:
                    self.add(_strip(s.line, sign, a2, a3).difference(zones).difference(carriage_all), "sidewalk", CURB_HEIGHT, kind="sidewalk",
                             **dict(common, width=round(side.sidewalk, 2)))
        corner = zones.difference(carriage_all)
        if crosswalk_all is not None:
            corner = corner.difference(crosswalk_all)
        self.add(corner, "sidewalk", CURB_HEIGHT, kind="sidewalk", name="corner", side=None, axis=None,
                 width=None, centre=None)
        self.walk_lines = walk_lines
        self.verge_lines = verge_lines
        self.blocks = [p for p in polygon_parts(self.frame.difference(unary_union(self.corridor + [zones])))
                       if p.area >= 50.0]

    # --- landmark sites ---------------------------------------------------
    def place_sites(self):
        """Plazas and niches facing the sidewalks (cut from the blocks), and
        the park with its landmarks."""
        rng = self.rng
        blocks = self.blocks
        inner = self.frame.buffer(-12.0)
        c = self.frame.centroid
        parks = [b for b in blocks if 2500.0 <= b.area <= 15000.0 and inner.contains(b.centroid)]
        parks.sort(key=lambda b: b.centroid.distance(c))
        self.park = parks[int(rng.integers(min(len(parks), 3)))] if parks else None
        blocks_all = unary_union(blocks)

        def pool(kinds):
            must, more = kinds
            more = list(more)
            rng.shuffle(more)
            return list(must) + more

        plaza, niche, park_kinds = pool(PLAZA_KINDS), pool(NICHE_KINDS), pool(PARK_KINDS)
        if self.park is not None:
            pc = self.park.representative_point()
            self.sites.append(LandmarkSite(kind=park_kinds[0], x=pc.x, y=pc.y, facing=(0.0, -1.0)))
        sides = [(s, sign) for s in self.streets for sign in (1, -1) if s.side(sign).sidewalk]
        lengths = np.array([s.line.length for s, _ in sides])
        kinds = [("plaza", plaza[i % len(plaza)]) for i in range((N_LANDMARKS - len(self.sites)) // 2)]
        kinds += [("niche", niche[i % len(niche)]) for i in range(N_LANDMARKS - len(self.sites) - len(kinds))]
        kinds = [kinds[i] for i in rng.permutation(len(kinds))]
        keep_off = self.zones.buffer(6.0)
        attempts = 0
        while kinds and attempts < 3000:
            attempts += 1
            s, sign = sides[int(rng.choice(len(sides), p=lengths / lengths.sum()))]
            stype, kind = kinds[0]
            along, across = ((PLAZA_SIZE.get(kind, 8.0),) * 2 if stype == "plaza" else NICHE_SIZE.get(kind, (5.0, 4.5)))
            t = rng.uniform(0.0, s.line.length)
            p = s.line.interpolate(t)
            u = _local_direction(s.line, (p.x, p.y))
            n = np.array([-u[1], u[0]]) * sign            # away from the road, towards the block
            d0 = s.width / 2 + s.side(sign).outer
            centre = np.array([p.x, p.y]) + n * (d0 + across / 2)
            a, b = u * along / 2, n * across / 2
            area = Polygon([tuple(centre - a - b), tuple(centre + a - b), tuple(centre + a + b), tuple(centre - a + b)])
            if (not inner.contains(area) or area.intersects(keep_off) or area.difference(blocks_all).area > 0.5
                    or (self.park is not None and area.intersects(self.park))
                    or any(area.distance(o) < 8.0 for o in self.carves)):
                continue
            kinds.pop(0)
            self.carves.append(area)
            self.sites.append(LandmarkSite(kind=kind, x=float(centre[0]), y=float(centre[1]),
                                           facing=(float(-n[0]), float(-n[1]))))
        if self.park is not None:
            for kind in park_kinds[1:2]:
                q = self.park.buffer(-10.0)
                if q.is_empty:
                    break
                b = q.exterior.interpolate(rng.uniform(0.0, q.exterior.length))
                self.sites.append(LandmarkSite(kind=kind, x=b.x, y=b.y, facing=(0.0, -1.0)))
        assert len(self.sites) <= len(LANDMARK_COLOURS)

    # --- blocks -----------------------------------------------------------
    def fill_blocks(self):
        rng = self.rng
        carve_all = unary_union(self.carves) if self.carves else None
        for c in self.carves:
            self.add(c, "sidewalk", CURB_HEIGHT, kind="plaza", name=None, side=None, axis=None, width=None, centre=None)
        for block in self.blocks:
            if self.park is not None and block.equals(self.park):
                self._park(block)
                continue
            area = block if carve_all is None else block.difference(carve_all)
            if block.area < 400.0:
                self.add(area, "vegetation", 0.05, kind="grass")
                continue
            placed = self._buildings(block, carve_all)
            placed += self._detached(area.difference(unary_union(placed)) if placed else area, block)
            court = clean(area.difference(unary_union(placed)) if placed else area, 0.5)
            if court is None:
                continue
            if rng.random() < PAVED_COURTYARD_PROBABILITY:
                self.add(court, OTHER_SURFACE, 0.1, kind="courtyard")
            else:
                self.add(court, "vegetation", 0.05, kind="courtyard")
                self._scatter_trees(court, int(rng.integers(0, 4)), avoid=placed, margin=1.0)
        self._street_trees(carve_all)

    def _buildings(self, block, carve_all):
        rng = self.rng
        inner = block.buffer(-SETBACK, join_style=2)
        if inner.is_empty:
            return []
        blocked = carve_all.buffer(1.5) if carve_all is not None else None
        ring = orient(block, 1.0).exterior.simplify(1.0)
        xy = np.asarray(ring.coords)
        base_h = rng.uniform(9.0, 17.0)
        depth = rng.uniform(*BUILDING_DEPTH)
        placed = []
        for p, q in zip(xy[:-1], xy[1:]):
            length = float(np.hypot(*(q - p)))
            if length < 12.0:
                continue
            u = (q - p) / length
            n = np.array([-u[1], u[0]])                   # into the block (counter-clockwise ring)
            t = rng.uniform(0.0, 3.0)
            while length - t >= 8.0:
                if rng.random() < PASSAGE_PROBABILITY:
                    t += rng.uniform(3.0, 6.0)
                    continue
                w = min(rng.uniform(*LOT_WIDTH), length - t)
                d = depth + rng.uniform(-1.0, 1.0)
                a, b = p + u * t, p + u * (t + w)
                lot = Polygon([tuple(a), tuple(b), tuple(b + n * d), tuple(a + n * d)])
                t += w
                g = lot.intersection(inner)
                if blocked is not None:
                    g = g.difference(blocked)
                if placed:
                    g = g.difference(unary_union(placed))
                parts = sorted(polygon_parts(g), key=lambda x: -x.area)
                if not parts or parts[0].area < 40.0 or parts[0].area < 0.6 * lot.area:
                    continue
                self._add_building(parts[0], lot, u, d, base_h)
                placed.append(parts[0])
        return placed

    def _detached(self, court, block):
        """Free-standing buildings in a large courtyard, turned like the block."""
        rng = self.rng
        room = court.buffer(-DETACHED_CLEARANCE)
        if room.is_empty or room.area < 300.0:
            return []
        mrr = np.asarray(block.minimum_rotated_rectangle.exterior.coords)
        u = mrr[1] - mrr[0]
        u = u / np.hypot(*u)
        n = np.array([-u[1], u[0]])
        base_h = rng.uniform(9.0, 17.0)
        x0, y0, x1, y1 = room.bounds
        placed = []
        for x, y in np.column_stack([rng.uniform(x0, x1, 30), rng.uniform(y0, y1, 30)]):
            if len(placed) >= int(room.area // 900) + 1:
                break
            along, across = rng.uniform(12.0, 24.0), rng.uniform(10.0, 15.0)
            c, a, b = np.array([x, y]), u * along / 2, n * across / 2
            lot = Polygon([tuple(c - a - b), tuple(c + a - b), tuple(c + a + b), tuple(c - a + b)])
            if not room.contains(lot) or any(lot.distance(o) < DETACHED_CLEARANCE for o in placed):
                continue
            self._add_building(lot, lot, u, across, base_h)
            placed.append(lot)
        return placed

    def _add_building(self, geom, lot, u, depth, base_h):
        rng = self.rng
        h = rng.uniform(18.0, BUILDING_HEIGHT[1]) if rng.random() < 0.08 else base_h + rng.normal(0.0, 3.5)
        h = float(np.clip(h, *BUILDING_HEIGHT))
        # Gables only on axis-aligned lots: the painter's ridges run along x or y.
        axis = "x" if abs(u[1]) < 1e-6 else "y" if abs(u[0]) < 1e-6 else ""
        gable = bool(axis) and depth <= 16.0 and rng.random() < 0.5
        if gable:
            rise = min(depth / 2 * math.tan(math.radians(rng.uniform(25, 40))), h - 4.0)
            material = str(rng.choice(["red_tile", "red_tile", "brown_tile", "dark_metal", "grey_tile"]))
        else:
            rise = 0.0
            material = str(rng.choice(["bitumen", "grey_membrane", "gravel", "light_membrane"]))
        facade = str(rng.choice(["cream", "yellow", "white", "pink", "light_blue", "grey", "ochre", "brick"]))
        roof = Roof(shape="gable" if gable else "flat", ridge=axis if gable else "", rise=float(rise),
                    frame=lot.bounds if gable else None)
        self.add(geom, "building", round(h, 2), painted_roof=roof, height=round(h, 2), roof=roof.shape,
                 ridge=roof.ridge, material=material, facade=facade)

    def _park(self, block):
        rng = self.rng
        mrr = np.asarray(block.minimum_rotated_rectangle.exterior.coords)[:4]
        e0, e1 = mrr[1] - mrr[0], mrr[2] - mrr[1]
        long_axis = e0 if np.hypot(*e0) >= np.hypot(*e1) else e1
        c = np.array(block.centroid.coords[0])
        half = long_axis / 2 * 1.2
        path_line = LineString([tuple(c - half), tuple(c + half)])
        path = clean(path_line.buffer(1.25, cap_style=FLAT).union(circle(*c, 6.5)).intersection(block), 0.5)
        green = clean(block.difference(path) if path is not None else block, 0.5)
        self.add(green, "vegetation", 0.05, kind="park")
        if path is not None:
            self.add(path, "sidewalk", 0.1, kind="path", name=None, side=None, axis=None, width=None, centre=None)
        avoid = [path] + [circle(s.x, s.y, 5.0) for s in self.sites if block.contains(Point(s.x, s.y))]
        self._scatter_trees(green, int(rng.integers(12, 22)), avoid=avoid, margin=0.8, spacing=6.0)

    # --- trees ------------------------------------------------------------
    def _street_trees(self, carve_all):
        rng = self.rng
        for lines, verge in self.verge_lines:
            inside = verge.buffer(-0.3)
            for ln in lines:
                t = rng.uniform(2.0, 5.0)
                while t < ln.length:
                    p = ln.interpolate(t)
                    t += rng.uniform(*STREET_TREE_SPACING)
                    tree = self._new_tree(p.x, p.y)
                    if not inside.contains(p) or self._too_close(p.x, p.y, 5.0):
                        continue
                    if carve_all is not None and carve_all.distance(p) < tree.crown_radius + 0.5:
                        continue
                    self.trees.append(tree)

    # --- export -----------------------------------------------------------
    def to_world(self, layout):
        """The layout moved from local metres to the world CRS."""
        ox, oy = self.ox, self.oy

        def shifted(attrs):
            a = dict(attrs)
            along = {"ns": ox, "ew": oy}.get(a.get("axis"))
            for key in ("centre", "edge0", "edge1"):
                if a.get(key) is not None and along is not None:
                    a[key] = float(a[key] + along)
            return a

        def feature(f):
            roof = f.roof
            if roof is not None and roof.frame is not None:
                x0, y0, x1, y1 = roof.frame
                roof = Roof(shape=roof.shape, ridge=roof.ridge, rise=roof.rise, frame=(x0 + ox, y0 + oy, x1 + ox, y1 + oy))
            g = translate(f.geometry, ox, oy)
            if not g.is_valid:       # parts touching in local metres may overlap by a rounding at UTM magnitudes
                g = g.buffer(0)
            return LayoutFeature(geometry=g, attributes=shifted(f.attributes), top=f.top, roof=roof)

        return Layout(crs_epsg=layout.crs_epsg, extent=(ox, oy, ox + self.W, oy + self.H),
                      features={k: [feature(f) for f in v] for k, v in layout.features.items()},
                      trees=[Tree(x=t.x + ox, y=t.y + oy, crown_radius=t.crown_radius, crown_bottom=t.crown_bottom,
                                  crown_top=t.crown_top) for t in layout.trees],
                      landmarks=[LandmarkSite(kind=s.kind, x=float(s.x + ox), y=float(s.y + oy), facing=s.facing)
                                 for s in layout.landmarks],
                      loops=[lp + np.array([ox, oy]) for lp in layout.loops],
                      walkways=[translate(w, ox, oy) for w in layout.walkways], burn_order=layout.burn_order)

    # --- routes -----------------------------------------------------------
    def walkways(self):
        """The sidewalk centrelines (extended over the crosswalks) kept where
        they run on walkable surfaces, inside the extent."""
        walkable = unary_union([f.geometry for f in self.features["sidewalk"] if f.attributes.get("kind") != "path"]
                               + [f.geometry for f in self.features["crosswalk"]])
        walkable = walkable.buffer(0.15, join_style=2).buffer(-0.3, join_style=2)   # seams closed, edges kept off
        inner = self.frame.buffer(-WALK_MARGIN)
        out = []
        for ln in self.walk_lines:
            out.extend(_lines(ln.intersection(walkable).intersection(inner)))
        return out

    def loops(self, walkways):
        """Closed walks: the faces of the walkable network and unions of up to
        MAX_LOOP_FACES adjacent ones, grown from each face (nearest first),
        counter-clockwise, first vertex not repeated."""
        faces = [f for f in polygonize(unary_union(walkways)) if f.area >= 20.0 and f.is_valid]
        out, seen = [], set()
        for start in range(len(faces)):
            region, chosen = faces[start], {start}
            for _ in range(MAX_LOOP_FACES):
                key = tuple(sorted(chosen))
                if key not in seen and region.geom_type == "Polygon" and not region.interiors:
                    seen.add(key)
                    out.append(np.asarray(orient(region, 1.0).exterior.coords, dtype=np.float64)[:-1])
                grown = None
                for k in range(len(faces)):
                    if k in chosen or region.boundary.intersection(faces[k].boundary).length <= 1.0:
                        continue
                    union = region.union(faces[k])
                    if union.geom_type == "Polygon":
                        grown = (k, union)
                        break
                if grown is None:
                    break
                chosen.add(grown[0])
                region = grown[1]
        return out


def irregular_layout(seed: int, *, center_lat: float = 58.38, center_lon: float = 26.72,
                     cell: float = 0.25, rng=None) -> Layout:
    """The seeded irregular city around (center_lat, center_lon).

    ``rng`` (numpy Generator, default ``numpy.random.default_rng(seed)``) is
    the one stream everything is drawn from; ``generate_world`` hands the same
    generator on to the painter afterwards. ``cell`` is accepted for the
    procedural sources' common signature: nothing here is snapped to it."""
    city = _IrregularCity(np.random.default_rng(int(seed)) if rng is None else rng,
                          center_lat=center_lat, center_lon=center_lon)
    city.draw_network()
    city.corridors()
    city.streetscape()
    city.place_sites()
    city.fill_blocks()
    walk = city.walkways()
    return city.to_world(Layout(crs_epsg=city.epsg, extent=(0.0, 0.0, city.W, city.H), features=city.features,
                                trees=city.trees, landmarks=city.sites, loops=city.loops(walk), walkways=walk,
                                burn_order=DEFAULT_BURN_ORDER))   # features do not overlap: the default will do
