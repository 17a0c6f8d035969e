"""The seeded simulated city: a georeferenced 2.5D street grid with sidewalks,
crosswalks, buildings, parks, street trees and distinct landmarks.

``generate_world(seed)`` builds everything from one ``numpy`` generator, so the
layout depends on the seed alone. The city is first described as shapely
polygons (one list per paint layer), then burnt into the rasters in one
``rasterio.features.rasterize`` call (a shape index, mapped to class / height /
id by lookup tables); only the small 3D details (roof ridges, tree crowns,
landmark bodies) are painted per object in their own little windows. The
reference vector layers are the same polygons, so they agree with the class
raster exactly.

Layout knobs are the module constants below; ``docs/simulation.md`` (section
"World") describes them.
"""
from __future__ import annotations

import math

import numpy as np
from pyproj import CRS, Transformer
from rasterio import features as rfeatures
from rasterio.transform import Affine
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union

from ..geo import utm_epsg
from ..classes import CLASS_CODES, REFERENCE_CLASSES
from .world_model import Landmark, Tree, World

# ---------------------------------------------------------------- layout knobs
WORLD_SIZE = (360.0, 300.0)        # width (east), height (north), metres
N_BLOCKS = (5, 4)                  # blocks between the roads, x and y
BLOCK_PITCH = (50.0, 80.0)         # road centreline spacing, metres
ROAD_WIDTH = (7.0, 9.0)            # carriageway, metres
SIDEWALK_WIDTH = (2.5, 3.5)        # each side of every road
CURB_HEIGHT = 0.15                 # sidewalk top above the road
VERGE_WIDTH = (1.5, 3.0)           # grass strip behind the sidewalk (or none)
VERGE_PROBABILITY = 0.75
BUILDING_HEIGHT = (6.0, 25.0)
BUILDING_DEPTH = (9.0, 14.0)       # depth of the perimeter rows
LOT_WIDTH = (10.0, 24.0)
N_PARKS = (1, 2)
N_LANDMARKS = 24
STREET_TREE_SPACING = (7.0, 10.0)
CROWN_RADIUS = (2.5, 4.0)
CROWN_BOTTOM = (2.5, 3.5)
CROWN_TOP = (6.0, 10.0)
LOOP_OFFSET = 1.5                  # route centreline distance from the curb

ROAD, SIDEWALK, BUILDING, VEGETATION, CROSSWALK, OTHER = (
    CLASS_CODES["road"], CLASS_CODES["sidewalk"], CLASS_CODES["building"],
    CLASS_CODES["vegetation"], CLASS_CODES["crosswalk"], CLASS_CODES["other"])

STREET_NAMES = ("Kastani", "Pepleri", "Vanemuise", "Jakobi", "Tahe", "Riia",
                "Aleksandri", "Kalda", "Turu", "Raatuse", "Lai", "Ruutli",
                "Vallikraavi", "Kuperjanovi")

# Distinct landmark colours (name, rgb); each landmark takes one, so names
# "<colour>_<kind>" are unique.
LANDMARK_COLOURS = (
    ("red", (200, 30, 35)), ("blue", (30, 70, 200)), ("yellow", (240, 210, 30)),
    ("orange", (240, 130, 20)), ("purple", (120, 40, 150)), ("cyan", (40, 200, 210)),
    ("magenta", (210, 40, 160)), ("white", (245, 245, 240)), ("black", (25, 25, 28)),
    ("pink", (250, 160, 190)), ("brown", (120, 70, 35)), ("teal", (0, 120, 120)),
    ("navy", (20, 30, 100)), ("maroon", (110, 20, 40)), ("olive", (120, 120, 30)),
    ("lime", (150, 230, 40)), ("gold", (215, 175, 55)), ("silver", (190, 195, 200)),
    ("turquoise", (60, 220, 180)), ("violet", (170, 110, 230)), ("coral", (250, 120, 90)),
    ("crimson", (160, 10, 60)), ("indigo", (70, 30, 130)), ("ochre", (200, 130, 40)),
    ("mint", (160, 240, 190)), ("lavender", (200, 180, 240)), ("copper", (180, 95, 50)),
    ("emerald", (20, 160, 80)), ("sky", (120, 190, 245)), ("rust", (150, 60, 20)),
)

# Landmark kinds by site. The first entries of each pool are always used, so
# every world has the named landmark types; the rest are drawn at random.
_PLAZA_MUST = ["clock_tower", "tower", "obelisk", "water_tower", "statue"]
_PLAZA_MORE = ["fountain", "memorial_column", "sphere_sculpture", "pyramid_sculpture",
               "gazebo", "round_tower", "arch", "cube_sculpture", "statue", "tower"]
_NICHE_MUST = ["kiosk", "bus_shelter", "sign_board"]
_NICHE_MORE = ["phone_booth", "advertising_column", "kiosk", "bus_shelter",
               "sign_board", "phone_booth", "advertising_column", "cube_sculpture"]
_PARK_MUST = ["fountain"]
_PARK_MORE = ["gazebo", "statue", "obelisk", "water_tower", "memorial_column",
              "sphere_sculpture", "pyramid_sculpture"]
_PLAZA_SIZE = {"water_tower": 10.0, "gazebo": 9.5, "tower": 9.0, "fountain": 9.0,
               "round_tower": 9.0, "arch": 9.0}
_NICHE_LENGTH = {"bus_shelter": 6.0, "sign_board": 6.0, "kiosk": 5.5}

BUILDING_ID0 = 1000


# ------------------------------------------------------------------ utilities
def _rect(x0, y0, x1, y1):
    return box(min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))


def _circle(x, y, r):
    return Point(x, y).buffer(r, resolution=16)


def _polys(geom):
    """Non-empty polygon parts of any geometry."""
    if geom is None or geom.is_empty:
        return []
    if geom.geom_type == "Polygon":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "Polygon" and not g.is_empty]


def _clean(geom, min_area=0.05):
    """Polygon or MultiPolygon with slivers dropped, or None."""
    parts = [p for p in _polys(geom) if p.area >= min_area]
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else unary_union(parts)


def loop_length(loop: np.ndarray) -> float:
    """Perimeter of a closed loop (first vertex not repeated)."""
    d = np.diff(np.vstack([loop, loop[:1]]), axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum())


def choose_loop(world: World, length_m: float) -> np.ndarray:
    """The sidewalk loop whose perimeter is closest to ``length_m``."""
    if not world.loops:
        raise ValueError("world has no sidewalk loops")
    lengths = np.array([loop_length(lp) for lp in world.loops])
    return world.loops[int(np.argmin(np.abs(lengths - float(length_m))))].copy()


# ------------------------------------------------------------------- builder
class _Builder:
    def __init__(self, seed, center_lat, center_lon, cell):
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.cell = float(cell)
        self.epsg = utm_epsg(lat=center_lat, lon=center_lon)
        tr = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(self.epsg), always_xy=True)
        cx, cy = tr.transform(center_lon, center_lat)
        self.W, self.H = WORLD_SIZE
        self.cols = int(round(self.W / cell))
        self.rows = int(round(self.H / cell))
        # Whole-metre origin: the grid lines and every snapped coordinate stay
        # exact multiples of the cell size.
        self.origin_x = float(round(cx - self.W / 2))
        self.origin_y = float(round(cy + self.H / 2))
        self.ox, self.oy = self.origin_x, self.origin_y - self.H   # south-west corner
        self.transform = Affine(cell, 0.0, self.origin_x, 0.0, -cell, self.origin_y)
        # Paint list of the ground: (geom, class, z, object_id, feature class or None, attrs)
        self.ground = []
        self.buildings = []   # dicts: id, geom, lot, height, roof, axis, rise, material, facade
        self.landmark_sites = []
        self.trees = []
        self.carveouts = {}   # block key -> list of polygons
        self._feature_ids = {}

    # --- coordinates
    def snap(self, v):
        return round(float(v) / self.cell) * self.cell

    def add(self, geom, cls, z, oid=0, fclass=None, **attrs):
        """Queue one ground polygon (or multipolygon: one feature) for painting."""
        g = _clean(geom)
        if g is None:
            return
        if fclass is not None:
            n = self._feature_ids.get(fclass, 0) + 1
            self._feature_ids[fclass] = n
            attrs.setdefault("id", n)
        self.ground.append((g, cls, float(z), int(oid), fclass, dict(attrs)))

    # --- layout -----------------------------------------------------------
    def layout_roads(self):
        rng = self.rng
        nbx, nby = N_BLOCKS

        def centrelines(n, extent):
            p = rng.uniform(BLOCK_PITCH[0] + 4, BLOCK_PITCH[1] - 6, n)
            margin_target = rng.uniform(15.5, 18.0)
            p *= (extent - 2 * margin_target) / p.sum()
            p = np.clip(p, *BLOCK_PITCH)
            start = (extent - p.sum()) / 2
            return start + np.concatenate([[0.0], np.cumsum(p)])

        def road_set(centres, origin):
            out = []
            for c in centres:
                w = rng.uniform(*ROAD_WIDTH)
                s0, s1 = rng.uniform(*SIDEWALK_WIDTH, 2)
                lo = self.snap(c - w / 2)
                hi = self.snap(c + w / 2)
                out.append(dict(c=origin + (lo + hi) / 2, r0=origin + lo, r1=origin + hi,
                                s0=origin + lo - self.snap(s0), s1=origin + hi + self.snap(s1)))
            return out

        self.ns = road_set(centrelines(nbx, self.W), self.ox)   # x intervals, west -> east
        self.ew = road_set(centrelines(nby, self.H), self.oy)   # y intervals, south -> north
        names = list(STREET_NAMES)
        rng.shuffle(names)
        for i, r in enumerate(self.ns + self.ew):
            r["name"] = f"{names[i % len(names)]} tanav"
        # Block columns / rows: intervals between sidewalks (edge ones reach the border).
        xe = [self.ox] + [v for r in self.ns for v in (r["s0"], r["s1"])] + [self.ox + self.W]
        ye = [self.oy] + [v for r in self.ew for v in (r["s0"], r["s1"])] + [self.oy + self.H]
        self.bx = [(xe[2 * k], xe[2 * k + 1]) for k in range(nbx + 2)]
        self.by = [(ye[2 * m], ye[2 * m + 1]) for m in range(nby + 2)]

    def paint_streets(self):
        x_min, x_max = self.ox, self.ox + self.W
        y_min, y_max = self.oy, self.oy + self.H
        ns, ew = self.ns, self.ew
        # NS roads: segments between the crosswalk bands of the EW roads.
        for i, r in enumerate(ns):
            cuts = [y_min] + [v for e in ew for v in (e["s0"], e["s1"])] + [y_max]
            for a, b in zip(cuts[0::2], cuts[1::2]):
                common = dict(axis="ns", road=i, name=r["name"], width=r["r1"] - r["r0"],
                              centre=r["c"])
                self.add(_rect(r["r0"], a, r["r1"], b), ROAD, 0.0, fclass="road",
                         kind="segment", **common)
                self.add(_rect(r["s0"], a, r["r0"], b), SIDEWALK, CURB_HEIGHT,
                         fclass="sidewalk", kind="sidewalk", side="west", **common)
                self.add(_rect(r["r1"], a, r["s1"], b), SIDEWALK, CURB_HEIGHT,
                         fclass="sidewalk", kind="sidewalk", side="east", **common)
            for j, e in enumerate(ew):
                for a, b, leg in ((e["s0"], e["r0"], "south"), (e["r1"], e["s1"], "north")):
                    self.add(_rect(r["r0"], a, r["r1"], b), CROSSWALK, 0.0, fclass="crosswalk",
                             axis="ns", road=i, leg=leg, edge0=r["r0"], edge1=r["r1"])
                self.add(_rect(r["r0"], e["r0"], r["r1"], e["r1"]), ROAD, 0.0, fclass="road",
                         kind="intersection", axis=None, road=None, name=f"{r['name']} / {e['name']}",
                         width=None, centre=None)
        # EW roads: segments between the crosswalk bands of the NS roads; the
        # sidewalk strips include the corner squares.
        for j, e in enumerate(ew):
            cuts = [x_min] + [v for r in ns for v in (r["s0"], r["s1"])] + [x_max]
            for a, b in zip(cuts[0::2], cuts[1::2]):
                common = dict(axis="ew", road=len(ns) + j, name=e["name"],
                              width=e["r1"] - e["r0"], centre=e["c"])
                self.add(_rect(a, e["r0"], b, e["r1"]), ROAD, 0.0, fclass="road",
                         kind="segment", **common)
            wcuts = [x_min] + [v for r in ns for v in (r["r0"], r["r1"])] + [x_max]
            for a, b in zip(wcuts[0::2], wcuts[1::2]):
                common = dict(axis="ew", road=len(ns) + j, name=e["name"],
                              width=e["r1"] - e["r0"], centre=e["c"])
                self.add(_rect(a, e["s0"], b, e["r0"]), SIDEWALK, CURB_HEIGHT,
                         fclass="sidewalk", kind="sidewalk", side="south", **common)
                self.add(_rect(a, e["r1"], b, e["s1"]), SIDEWALK, CURB_HEIGHT,
                         fclass="sidewalk", kind="sidewalk", side="north", **common)
            for i, r in enumerate(ns):
                for a, b, leg in ((r["s0"], r["r0"], "west"), (r["r1"], r["s1"], "east")):
                    self.add(_rect(a, e["r0"], b, e["r1"]), CROSSWALK, 0.0, fclass="crosswalk",
                             axis="ew", road=len(ns) + j, leg=leg, edge0=e["r0"], edge1=e["r1"])

    # --- block sides ------------------------------------------------------
    def block_rect(self, k, m):
        return (self.bx[k][0], self.by[m][0], self.bx[k][1], self.by[m][1])

    def faces(self, k, m):
        """Which sides of block (k, m) face a road."""
        nbx, nby = N_BLOCKS
        return {"W": k > 0, "E": k < nbx + 1, "S": m > 0, "N": m < nby + 1}

    # --- landmark sites ---------------------------------------------------
    def allocate(self):
        rng = self.rng
        nbx, nby = N_BLOCKS
        interior = [(k, m) for m in range(1, nby + 1) for k in range(1, nbx + 1)]
        n_parks = int(rng.integers(N_PARKS[0], N_PARKS[1] + 1))
        order = [interior[i] for i in rng.permutation(len(interior))]
        parks = []
        for blk in order:
            if len(parks) == n_parks:
                break
            if all(abs(blk[0] - p[0]) + abs(blk[1] - p[1]) > 2 for p in parks):
                parks.append(blk)
        self.parks = parks
        self.styles = {}
        for blk in interior:
            if blk in parks:
                self.styles[blk] = "park"
            else:
                self.styles[blk] = "perimeter" if rng.random() < 0.7 else "detached"
        for k in range(nbx + 2):
            for m in range(nby + 2):
                if (k, m) not in self.styles:
                    corner = k in (0, nbx + 1) and m in (0, nby + 1)
                    self.styles[(k, m)] = "green" if corner else "edge"

        def pool(must, more):
            more = list(more)
            rng.shuffle(more)
            return list(must) + more

        plaza_pool = pool(_PLAZA_MUST, _PLAZA_MORE)
        niche_pool = pool(_NICHE_MUST, _NICHE_MORE)
        park_pool = pool(_PARK_MUST, _PARK_MORE)
        self.carveouts = {blk: [] for blk in self.styles}
        sites = []

        # The footbridge crosses an interior road in mid-segment.
        if rng.random() < 0.5:
            i = int(rng.integers(1, nbx))
            m = int(rng.integers(1, nby + 1))
            r = self.ns[i]
            y0, y1 = self.by[m]
            yb = self.snap((y0 + y1) / 2 + rng.uniform(-6, 6))
            west = _rect(r["s0"] - 4.0, yb - 2.5, r["s0"], yb + 2.5)
            east = _rect(r["s1"], yb - 2.5, r["s1"] + 4.0, yb + 2.5)
            self.carveouts[(i, m)].append(west)
            self.carveouts[(i + 1, m)].append(east)
            sites.append(dict(kind="footbridge", type="bridge", axis="x", a0=r["s0"], a1=r["s1"],
                              c=yb, x=r["c"], y=yb))
        else:
            j = int(rng.integers(1, nby))
            k = int(rng.integers(1, nbx + 1))
            e = self.ew[j]
            x0, x1 = self.bx[k]
            xb = self.snap((x0 + x1) / 2 + rng.uniform(-6, 6))
            south = _rect(xb - 2.5, e["s0"] - 4.0, xb + 2.5, e["s0"])
            north = _rect(xb - 2.5, e["s1"], xb + 2.5, e["s1"] + 4.0)
            self.carveouts[(k, j)].append(south)
            self.carveouts[(k, j + 1)].append(north)
            sites.append(dict(kind="footbridge", type="bridge", axis="y", a0=e["s0"], a1=e["s1"],
                              c=xb, x=xb, y=e["c"]))

        # Parks: one landmark in the middle, two near the edges.
        per_park = 3
        for blk in parks:
            x0, y0, x1, y1 = self.block_rect(*blk)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            sites.append(dict(kind=park_pool.pop(0), type="park", x=cx, y=cy, block=blk,
                              normal=(0.0, -1.0)))
            sides = [("S", (cx, y0 + 9.0), (0.0, -1.0)), ("N", (cx, y1 - 9.0), (0.0, 1.0)),
                     ("W", (x0 + 9.0, cy), (-1.0, 0.0)), ("E", (x1 - 9.0, cy), (1.0, 0.0))]
            for idx in rng.permutation(4)[:per_park - 1]:
                _, (px, py), nrm = sides[idx]
                sites.append(dict(kind=park_pool.pop(0), type="park", x=px, y=py, block=blk,
                                  normal=nrm))

        # The rest on corner plazas and frontage niches of the building blocks.
        n_rest = N_LANDMARKS - len(sites)
        hosts = [b for b in interior if b not in parks]
        hosts = [hosts[i] for i in rng.permutation(len(hosts))]
        n_plaza = n_rest // 2
        kinds = ([("plaza", plaza_pool[i % len(plaza_pool)]) for i in range(n_plaza)]
                 + [("niche", niche_pool[i % len(niche_pool)]) for i in range(n_rest - n_plaza)])
        kinds = [kinds[i] for i in rng.permutation(len(kinds))]
        placed = 0
        attempt = 0
        while placed < len(kinds):
            blk = hosts[attempt % len(hosts)]
            attempt += 1
            if attempt > 2000:
                raise RuntimeError("could not place all landmarks")
            stype, kind = kinds[placed]
            site = self._site_in_block(blk, stype, kind)
            if site is None:
                continue
            self.carveouts[blk].append(site["rect"])
            sites.append(site)
            placed += 1
        self.landmark_sites = sites

    def _site_in_block(self, blk, stype, kind):
        rng = self.rng
        x0, y0, x1, y1 = self.block_rect(*blk)
        if stype == "plaza":
            s = _PLAZA_SIZE.get(kind, 8.0)
            corner = int(rng.integers(4))
            sx = (x0, x0 + s) if corner in (0, 3) else (x1 - s, x1)
            sy = (y0, y0 + s) if corner in (0, 1) else (y1 - s, y1)
            rect = _rect(sx[0], sy[0], sx[1], sy[1])
            nrm = ((-1.0 if corner in (0, 3) else 1.0), (-1.0 if corner in (0, 1) else 1.0))
            # Off-centre towards the street corner, so it is seen from both roads.
            cx = (sx[0] + sx[1]) / 2 + nrm[0] * 0.5
            cy = (sy[0] + sy[1]) / 2 + nrm[1] * 0.5
        else:
            L = _NICHE_LENGTH.get(kind, 5.0)
            depth = 4.5
            side = "SNWE"[int(rng.integers(4))]
            if side in "SN":
                t = rng.uniform(x0 + 13, x1 - 13)
                ya, yb = (y0, y0 + depth) if side == "S" else (y1 - depth, y1)
                rect = _rect(t - L / 2, ya, t + L / 2, yb)
                nrm = (0.0, -1.0 if side == "S" else 1.0)
            else:
                t = rng.uniform(y0 + 13, y1 - 13)
                xa, xb = (x0, x0 + depth) if side == "W" else (x1 - depth, x1)
                rect = _rect(xa, t - L / 2, xb, t + L / 2)
                nrm = (-1.0 if side == "W" else 1.0, 0.0)
            rect = _rect(*[self.snap(v) for v in rect.bounds])
            c = rect.centroid
            cx, cy = c.x, c.y
        if any(rect.buffer(3.0).intersects(o) for o in self.carveouts[blk]):
            return None
        return dict(kind=kind, type=stype, rect=rect, x=cx, y=cy, block=blk, normal=nrm)

    # --- block contents ---------------------------------------------------
    def paint_blocks(self):
        for blk in sorted(self.styles):
            style = self.styles[blk]
            if style == "park":
                self._park(blk)
            else:
                self._built_block(blk, style)

    def _verges(self, blk, style):
        rng = self.rng
        faces = self.faces(*blk)
        v = {}
        for side in "SNWE":
            if faces[side] and style != "green" and rng.random() < VERGE_PROBABILITY:
                v[side] = self.snap(rng.uniform(*VERGE_WIDTH))
            else:
                v[side] = 0.0
        return v

    def _built_block(self, blk, style):
        rng = self.rng
        x0, y0, x1, y1 = self.block_rect(*blk)
        R = _rect(x0, y0, x1, y1)
        faces = self.faces(*blk)
        v = self._verges(blk, style)
        carve = unary_union(self.carveouts[blk]) if self.carveouts[blk] else None
        fx0, fx1, fy0, fy1 = x0 + v["W"], x1 - v["E"], y0 + v["S"], y1 - v["N"]
        verge_parts = []
        if v["S"]:
            verge_parts.append(_rect(x0, y0, x1, fy0))
        if v["N"]:
            verge_parts.append(_rect(x0, fy1, x1, y1))
        if v["W"]:
            verge_parts.append(_rect(x0, y0, fx0, y1))
        if v["E"]:
            verge_parts.append(_rect(fx1, y0, x1, y1))
        verge = unary_union(verge_parts) if verge_parts else None
        if verge is not None and carve is not None:
            verge = verge.difference(carve)

        lots = []   # (rect, ridge axis)
        if style in ("perimeter", "edge"):
            depth = {s: self.snap(rng.uniform(*BUILDING_DEPTH)) for s in "SNWE"}
            # Opposite rows never overlap: keep an 8 m courtyard between them.
            for a, b_, span in (("S", "N", fy1 - fy0), ("W", "E", fx1 - fx0)):
                if faces[a] and faces[b_] and depth[a] + depth[b_] > span - 8.0:
                    depth[a] = depth[b_] = self.snap(max((span - 8.0) / 2, 4.0))
            s_top = fy0 + depth["S"] if faces["S"] else fy0
            n_bot = fy1 - depth["N"] if faces["N"] else fy1
            if faces["S"]:
                lots += [(_rect(a, fy0, b, min(fy0 + depth["S"], fy1)), "x")
                         for a, b in self._lots(fx0, fx1)]
            if faces["N"]:
                lots += [(_rect(a, max(fy1 - depth["N"], fy0), b, fy1), "x")
                         for a, b in self._lots(fx0, fx1)]
            lo, hi = max(s_top, fy0), min(n_bot, fy1)
            if hi - lo > 6:
                if faces["W"]:
                    lots += [(_rect(fx0, a, min(fx0 + depth["W"], fx1), b), "y")
                             for a, b in self._lots(lo, hi)]
                if faces["E"]:
                    lots += [(_rect(max(fx1 - depth["E"], fx0), a, fx1, b), "y")
                             for a, b in self._lots(lo, hi)]
            paved = style == "perimeter" and rng.random() < 0.45
        elif style == "detached":
            s = rng.uniform(3.0, 5.0)
            nx, ny = int(rng.integers(1, 3)), int(rng.integers(1, 3))
            if nx * ny == 1:
                nx = 2
            gx = np.linspace(fx0 + s, fx1 - s, nx + 1)
            gy = np.linspace(fy0 + s, fy1 - s, ny + 1)
            for a in range(nx):
                for b in range(ny):
                    cw, ch = gx[a + 1] - gx[a], gy[b + 1] - gy[b]
                    w, h = cw * rng.uniform(0.55, 0.8), ch * rng.uniform(0.55, 0.8)
                    bx0 = gx[a] + rng.uniform(0.5, max(cw - w - 0.5, 0.6))
                    by0 = gy[b] + rng.uniform(0.5, max(ch - h - 0.5, 0.6))
                    lots.append((_rect(bx0, by0, bx0 + w, by0 + h), "x" if w >= h else "y"))
            paved = False
        else:   # green corner piece
            paved = False

        base_h = rng.uniform(9.0, 17.0)
        placed = []
        for rect, axis in lots:
            rect = _rect(*[self.snap(c) for c in rect.bounds])
            geom = rect.difference(carve) if carve is not None else rect
            geom = _clean(geom, min_area=1.0)
            if geom is None or geom.area < 30.0:
                continue
            self._add_building(geom, rect, axis, base_h)
            placed.append(geom)

        used = [g for g in ([verge] if verge is not None else []) + placed + ([carve] if carve is not None else []) if g is not None]
        court = R.difference(unary_union(used)) if used else R
        court = _clean(court, min_area=0.5)
        if court is not None:
            if paved:
                self.add(court, OTHER, 0.1, kind="courtyard")
            else:
                self.add(court, VEGETATION, 0.05, fclass="vegetation", kind="courtyard" if style != "green" else "grass")
        if verge is not None:
            self.add(_clean(verge), VEGETATION, 0.1, fclass="vegetation", kind="verge")
        for c in self.carveouts[blk]:
            self.add(c, SIDEWALK, CURB_HEIGHT, fclass="sidewalk", kind="plaza",
                     axis=None, road=None, name=None, width=None, centre=None, side=None)

        # Street trees in the verges; a few more on grass.
        self._street_trees(blk, v, carve)
        if court is not None and not paved:
            self._scatter_trees(court, int(rng.integers(0, 3)) if style == "perimeter" else int(rng.integers(1, 5)),
                                avoid=placed, margin=1.0)

    def _lots(self, a0, a1):
        rng = self.rng
        out = []
        t = a0
        while a1 - t >= 6.0:
            w = rng.uniform(*LOT_WIDTH)
            if a1 - (t + w) < 8.0:
                w = a1 - t
            out.append((t, t + w))
            t += w
            if rng.random() < 0.18 and a1 - t > 14.0:
                t += rng.uniform(3.0, 5.0)
        return out

    def _add_building(self, geom, lot, axis, base_h):
        rng = self.rng
        bid = BUILDING_ID0 + len(self.buildings)
        if rng.random() < 0.08:
            h = rng.uniform(18.0, BUILDING_HEIGHT[1])
        else:
            h = base_h + rng.normal(0.0, 3.5)
        h = float(np.clip(h, *BUILDING_HEIGHT))
        minx, miny, maxx, maxy = lot.bounds
        across = (maxy - miny) if axis == "x" else (maxx - minx)
        along = (maxx - minx) if axis == "x" else (maxy - miny)
        gable = rng.random() < 0.5 and across <= 16.0
        if gable:
            rise = min(across / 2 * math.tan(math.radians(rng.uniform(25, 40))), h - 4.0)
            material = str(rng.choice(["red_tile", "red_tile", "brown_tile", "dark_metal", "grey_tile"]))
        else:
            rise = 0.0
            material = str(rng.choice(["bitumen", "grey_membrane", "gravel", "light_membrane"]))
        facade = str(rng.choice(["cream", "yellow", "white", "pink", "light_blue", "grey", "ochre", "brick"]))
        boxes = []
        if not gable:
            for _ in range(int(rng.integers(0, 4))):
                bw, bh = rng.uniform(1.5, 3.0, 2)
                if along < bw + 3 or across < bh + 3:
                    continue
                if axis == "x":
                    px = rng.uniform(minx + 1.5, maxx - 1.5 - bw)
                    py = rng.uniform(miny + 1.5, maxy - 1.5 - bh)
                    rect = _rect(px, py, px + bw, py + bh)
                else:
                    px = rng.uniform(minx + 1.5, maxx - 1.5 - bh)
                    py = rng.uniform(miny + 1.5, maxy - 1.5 - bw)
                    rect = _rect(px, py, px + bh, py + bw)
                # Plant rooms stay within the building height range.
                dh = min(float(rng.uniform(1.0, 2.2)), BUILDING_HEIGHT[1] + 0.35 - h)
                if dh >= 0.8:
                    boxes.append((rect, dh))
        rec = dict(id=bid, geom=geom, lot=lot, height=round(h, 2), axis=axis, rise=float(rise),
                   roof="gable" if gable else "flat", material=material, facade=facade, boxes=boxes)
        self.buildings.append(rec)
        self.add(geom, BUILDING, h, oid=bid, fclass="building", id=bid, height=round(h, 2),
                 roof=rec["roof"], ridge=axis if gable else "", material=material, facade=facade)

    def _park(self, blk):
        rng = self.rng
        x0, y0, x1, y1 = self.block_rect(*blk)
        R = _rect(x0, y0, x1, y1)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        w = rng.uniform(2.5, 3.0)
        paths = [LineString([(x0, y0), (x1, y1)]).buffer(w / 2, cap_style=2),
                 LineString([(x0, y1), (x1, y0)]).buffer(w / 2, cap_style=2),
                 _circle(cx, cy, 6.5)]
        path = unary_union(paths).intersection(R)
        path = _clean(path, 0.5)
        green = _clean(R.difference(path), 0.5)
        self.add(green, VEGETATION, 0.05, fclass="vegetation", kind="park")
        self.add(path, SIDEWALK, 0.1, fclass="sidewalk", kind="path", axis="", road=-1,
                 name="", width=0.0, centre=0.0, side="")
        avoid = [path] + [_circle(s["x"], s["y"], 5.0) for s in self.landmark_sites
                          if s.get("block") == blk]
        n = int(rng.integers(14, 24))
        self._scatter_trees(green, n, avoid=avoid, margin=0.8, spacing=6.0)

    # --- trees ------------------------------------------------------------
    def _new_tree(self, x, y):
        rng = self.rng
        r = rng.uniform(*CROWN_RADIUS)
        b = rng.uniform(*CROWN_BOTTOM)
        t = max(rng.uniform(*CROWN_TOP), b + 2.5)
        return Tree(x=float(x), y=float(y), crown_radius=float(r), crown_bottom=float(b), crown_top=float(t))

    def _too_close(self, x, y, d):
        if not self.trees:
            return False
        xy = np.array([(t.x, t.y) for t in self.trees])
        return bool(np.min(np.hypot(xy[:, 0] - x, xy[:, 1] - y)) < d)

    def _street_trees(self, blk, v, carve):
        rng = self.rng
        x0, y0, x1, y1 = self.block_rect(*blk)
        for side in "SNWE":
            if v[side] < 1.5:
                continue
            if side in "SN":
                a0, a1 = x0 + 3.5, x1 - 3.5
                fixed = y0 + v["S"] / 2 if side == "S" else y1 - v["N"] / 2
            else:
                a0, a1 = y0 + 3.5, y1 - 3.5
                fixed = x0 + v["W"] / 2 if side == "W" else x1 - v["E"] / 2
            t = a0 + rng.uniform(0, 3)
            while t < a1:
                jitter = rng.uniform(-0.4, 0.4)
                x, y = (t + jitter, fixed) if side in "SN" else (fixed, t + jitter)
                tree = self._new_tree(x, y)
                ok = not self._too_close(x, y, 5.0)
                if ok and carve is not None and carve.distance(Point(x, y)) < tree.crown_radius + 0.5:
                    ok = False
                if ok:
                    self.trees.append(tree)
                t += rng.uniform(*STREET_TREE_SPACING)

    def _scatter_trees(self, area, n, avoid=(), margin=1.0, spacing=5.0):
        if n <= 0 or area is None:
            return
        rng = self.rng
        minx, miny, maxx, maxy = area.bounds
        cand = np.column_stack([rng.uniform(minx, maxx, 40 * n), rng.uniform(miny, maxy, 40 * n)])
        inner = area.buffer(-margin)
        blockers = unary_union([a for a in avoid if a is not None]) if avoid else None
        placed = 0
        for x, y in cand:
            if placed >= n:
                break
            p = Point(x, y)
            if not inner.contains(p):
                continue
            if blockers is not None and blockers.distance(p) < 1.5:
                continue
            if self._too_close(x, y, spacing):
                continue
            self.trees.append(self._new_tree(x, y))
            placed += 1

    # --- rasterisation ----------------------------------------------------
    def rasterise(self):
        shape = (self.rows, self.cols)
        shapes = ((g, i) for i, (g, *_rest) in enumerate(self.ground))
        idx = rfeatures.rasterize(shapes, out_shape=shape, transform=self.transform,
                                  fill=len(self.ground), dtype="int32")
        cls_lut = np.array([p[1] for p in self.ground] + [OTHER], dtype=np.uint8)
        z_lut = np.array([p[2] for p in self.ground] + [0.0], dtype=np.float32)
        oid_lut = np.array([p[3] for p in self.ground] + [0], dtype=np.uint16)
        self.ground_class = cls_lut[idx]
        self.ground_height = z_lut[idx]
        self.object_id = oid_lut[idx]
        self.overhang_bottom = np.zeros(shape, np.float32)
        self.overhang_top = np.zeros(shape, np.float32)
        self.overhang_class = np.zeros(shape, np.uint8)
        self.landmark_id = np.zeros(shape, np.uint8)

    def window(self, geom_or_bounds, pad=0.0):
        """(row slice, col slice, x centres, y centres) of the cells under bounds."""
        b = geom_or_bounds.bounds if hasattr(geom_or_bounds, "bounds") else geom_or_bounds
        c0 = max(int(math.floor((b[0] - pad - self.origin_x) / self.cell)), 0)
        c1 = min(int(math.ceil((b[2] + pad - self.origin_x) / self.cell)), self.cols)
        r0 = max(int(math.floor((self.origin_y - b[3] - pad) / self.cell)), 0)
        r1 = min(int(math.ceil((self.origin_y - b[1] + pad) / self.cell)), self.rows)
        if c1 <= c0 or r1 <= r0:
            return None
        xs = self.origin_x + (np.arange(c0, c1) + 0.5) * self.cell
        ys = self.origin_y - (np.arange(r0, r1) + 0.5) * self.cell
        return slice(r0, r1), slice(c0, c1), xs[None, :], ys[:, None]

    def mask(self, geom, win):
        rs, cs, _, _ = win
        tr = Affine(self.cell, 0.0, self.origin_x + cs.start * self.cell,
                    0.0, -self.cell, self.origin_y - rs.start * self.cell)
        return rfeatures.rasterize([(geom, 1)], out_shape=(rs.stop - rs.start, cs.stop - cs.start),
                                   transform=tr, fill=0, dtype="uint8").astype(bool)

    def shape_roofs(self):
        """Gable ridges, parapets and rooftop boxes on the burnt building footprints."""
        from scipy.ndimage import binary_erosion
        for b in self.buildings:
            win = self.window(b["lot"])
            if win is None:
                continue
            rs, cs, xs, ys = win
            sel = self.object_id[rs, cs] == b["id"]
            if not sel.any():
                continue
            z = self.ground_height[rs, cs]
            minx, miny, maxx, maxy = b["lot"].bounds
            h = b["height"]
            if b["roof"] == "gable":
                if b["axis"] == "x":
                    d = np.abs(ys - (miny + maxy) / 2) / ((maxy - miny) / 2)
                else:
                    d = np.abs(xs - (minx + maxx) / 2) / ((maxx - minx) / 2)
                roof = h - b["rise"] * np.clip(d, 0, 1)
                roof = np.broadcast_to(roof, sel.shape)
                z[sel] = roof[sel]
            else:
                rim = sel & ~binary_erosion(sel, iterations=1, border_value=0)
                z[sel] = h - 0.35
                z[rim] = h
                for rect, dh in b["boxes"]:
                    m = self.mask(rect, win) & sel
                    z[m] = h - 0.35 + dh

    # --- landmarks --------------------------------------------------------
    def paint_landmarks(self):
        rng = self.rng
        colours = [LANDMARK_COLOURS[i] for i in rng.permutation(len(LANDMARK_COLOURS))]
        self.landmarks = []
        self.landmark_overhangs = []
        self.landmark_footprints = []
        for lid, site in enumerate(self.landmark_sites, start=1):
            cname, rgb = colours[lid - 1]
            parts, height = _landmark_parts(site, rng)
            for part in parts:
                part["lid"] = lid
                if part["layer"] == "g":
                    self._paint_part(part)
                    self.landmark_footprints.append(part["geom"])
                else:
                    self.landmark_overhangs.append(part)
            self.landmarks.append(Landmark(id=lid, name=f"{cname}_{site['kind']}", kind=site["kind"],
                                           x=float(site["x"]), y=float(site["y"]),
                                           height=round(float(height), 2), color=tuple(int(c) for c in rgb)))

    def _values(self, spec, xs, ys, shape):
        if callable(spec):
            return np.broadcast_to(spec(xs, ys), shape)
        return np.full(shape, float(spec), np.float32)

    def _paint_part(self, part):
        win = self.window(part["geom"])
        if win is None:
            return
        rs, cs, xs, ys = win
        m = self.mask(part["geom"], win)
        if not m.any():
            return
        top = self._values(part["top"], xs, ys, m.shape)
        if part["layer"] == "g":
            self.ground_height[rs, cs][m] = top[m]
            self.ground_class[rs, cs][m] = OTHER
            self.object_id[rs, cs][m] = 0
        else:
            bot = self._values(part["bottom"], xs, ys, m.shape)
            self.overhang_bottom[rs, cs][m] = bot[m]
            self.overhang_top[rs, cs][m] = top[m]
            self.overhang_class[rs, cs][m] = part.get("cls", OTHER)
        self.landmark_id[rs, cs][m] = part["lid"]

    # --- canopy -----------------------------------------------------------
    def paint_trees(self):
        ob, ot, oc = self.overhang_bottom, self.overhang_top, self.overhang_class
        for t in self.trees:
            win = self.window((t.x - t.crown_radius, t.y - t.crown_radius,
                               t.x + t.crown_radius, t.y + t.crown_radius))
            if win is None:
                continue
            rs, cs, xs, ys = win
            q = np.hypot(xs - t.x, ys - t.y) / t.crown_radius
            m = q < 1.0
            dz = t.crown_top - t.crown_bottom
            top = t.crown_bottom + dz * (0.35 + 0.65 * np.sqrt(np.clip(1 - q * q, 0, 1)))
            bot = t.crown_bottom + 0.25 * dz * q * q
            wb, wt = ob[rs, cs], ot[rs, cs]
            had = wt > 0
            nb = np.where(had, np.minimum(wb, bot), bot)
            nt = np.maximum(wt, top)
            wb[m] = nb[m]
            wt[m] = nt[m]
            oc[rs, cs][m] = VEGETATION
        # Leafy relief on the crown tops (shading in the orthophoto).
        noise = _value_noise(self.rng, (self.rows, self.cols), 0.75 / self.cell, 2)
        crown = (ot > 0) & (oc == VEGETATION)
        ot[crown] = np.maximum(ot[crown] + 0.45 * noise[crown], ob[crown] + 0.3)
        # Crowns never cut into roofs or landmark bodies: drop those cells.
        cut = crown & (self.ground_height >= ob - 0.1)
        ot[cut] = 0.0
        ob[cut] = 0.0
        oc[cut] = 0
        # Trunks: a thin ground column of vegetation up to the crown.
        for t in self.trees:
            win = self.window((t.x - 0.3, t.y - 0.3, t.x + 0.3, t.y + 0.3))
            if win is None:
                continue
            rs, cs, xs, ys = win
            m = np.hypot(xs - t.x, ys - t.y) <= max(0.22, 0.6 * self.cell)
            self.ground_height[rs, cs][m] = t.crown_bottom
            self.ground_class[rs, cs][m] = VEGETATION

    def paint_landmark_overhangs(self):
        for part in self.landmark_overhangs:
            self._paint_part(part)
        # An overhang buried in its own ground column is no overhang.
        gone = (self.overhang_top > 0) & (self.ground_height >= self.overhang_top)
        self.overhang_top[gone] = 0.0
        self.overhang_bottom[gone] = 0.0
        self.overhang_class[gone] = 0
        # One resting on its column (a ball on its plinth) starts at the column's top.
        has = self.overhang_top > 0
        np.copyto(self.overhang_bottom, np.maximum(self.overhang_bottom, self.ground_height), where=has)

    # --- vectors ----------------------------------------------------------
    def collect_features(self):
        feats = {c: [] for c in REFERENCE_CLASSES}
        foot = unary_union(self.landmark_footprints) if self.landmark_footprints else None
        for g, cls, z, oid, fclass, attrs in self.ground:
            if fclass is None:
                continue
            if foot is not None and g.intersects(foot):
                g = _clean(g.difference(foot), 0.05)
                if g is None:
                    continue
            feats[fclass].append((g, attrs))
        return feats

    def loops(self):
        nbx, nby = N_BLOCKS
        ns, ew = self.ns, self.ew
        d = LOOP_OFFSET
        out = []
        for kx in range(1, nbx + 1):
            for ky in range(1, nby + 1):
                for i0 in range(0, nbx - kx + 1):
                    for j0 in range(0, nby - ky + 1):
                        i1, j1 = i0 + kx, j0 + ky   # bounding roads
                        xw, xe = ns[i0]["r1"] + d, ns[i1]["r0"] - d
                        ys, yn = ew[j0]["r1"] + d, ew[j1]["r0"] - d
                        v = [(xw, ys)]
                        for i in range(i0 + 1, i1):
                            v += [(ns[i]["r0"], ys), (ns[i]["r1"], ys)]
                        v.append((xe, ys))
                        for j in range(j0 + 1, j1):
                            v += [(xe, ew[j]["r0"]), (xe, ew[j]["r1"])]
                        v.append((xe, yn))
                        for i in range(i1 - 1, i0, -1):
                            v += [(ns[i]["r1"], yn), (ns[i]["r0"], yn)]
                        v.append((xw, yn))
                        for j in range(j1 - 1, j0, -1):
                            v += [(xw, ew[j]["r1"]), (xw, ew[j]["r0"])]
                        out.append(np.array(v, dtype=np.float64))
        return out


# ------------------------------------------------------------- landmark shapes
def _landmark_parts(site, rng):
    """Ground and overhang parts of one landmark: dicts with layer 'g' or 'o',
    a polygon, a top (float or f(x, y)) and, for overhangs, a bottom.
    Returns (parts, top height)."""
    kind = site["kind"]
    x, y = float(site["x"]), float(site["y"])
    nx, ny = site.get("normal", (0.0, -1.0))
    # Unit vectors: 'n' towards the street, 't' along it (for plaza corners use
    # the x axis as 'along').
    if abs(nx) > 0 and abs(ny) > 0:     # plaza corner: face the EW street
        nx, ny = 0.0, math.copysign(1.0, ny)
    tx, ty = -ny, nx

    def g(geom, top):
        return dict(layer="g", geom=geom, top=top)

    def o(geom, bottom, top):
        return dict(layer="o", geom=geom, bottom=bottom, top=top)

    def sq(cx, cy, s, angle=0.0):
        r = _rect(cx - s / 2, cy - s / 2, cx + s / 2, cy + s / 2)
        return affinity.rotate(r, angle, origin=(cx, cy)) if angle else r

    def oriented(cx, cy, along, across):
        """Rectangle centred at (cx, cy), 'along' the street and 'across' it."""
        ax, ay = tx * along / 2, ty * along / 2
        bx, by = nx * across / 2, ny * across / 2
        return Polygon([(cx - ax - bx, cy - ay - by), (cx + ax - bx, cy + ay - by),
                        (cx + ax + bx, cy + ay + by), (cx - ax + bx, cy - ay + by)])

    def cone(cx, cy, radius, base, peak):
        return lambda xs, ys: (base + (peak - base) * np.clip(1 - np.hypot(xs - cx, ys - cy) / radius, 0, 1)).astype(np.float32)

    def pyramid(cx, cy, half, base, peak):
        return lambda xs, ys: (base + (peak - base) * np.clip(1 - np.maximum(np.abs(xs - cx), np.abs(ys - cy)) / half, 0, 1)).astype(np.float32)

    def dome(cx, cy, radius, base, peak):
        return lambda xs, ys: (base + (peak - base) * np.sqrt(np.clip(1 - (np.hypot(xs - cx, ys - cy) / radius) ** 2, 0, 1))).astype(np.float32)

    parts = []
    if kind == "statue":
        ped = rng.uniform(1.1, 1.6)
        parts += [g(sq(x, y, 2.2), ped), g(_circle(x, y, 0.5), ped + 2.2),
                  g(_circle(x + 0.1 * nx, y + 0.1 * ny, 0.28), ped + 2.6)]
        top = ped + 2.6
    elif kind == "tower":
        h = rng.uniform(17.0, 21.0)
        parts += [g(sq(x, y, 4.5), h), g(sq(x, y, 3.4), h + 3.0),
                  g(sq(x, y, 2.6), pyramid(x, y, 1.3, h + 3.0, h + 7.0))]
        top = h + 7.0
    elif kind == "clock_tower":
        h = rng.uniform(12.0, 15.0)
        body = sq(x, y, 3.6)
        parts += [g(body, h), g(sq(x, y, 3.4), pyramid(x, y, 1.7, h, h + 3.0)),
                  o(sq(x, y, 4.4).difference(body), h - 2.6, h - 0.6)]
        top = h + 3.0
    elif kind == "kiosk":
        body = oriented(x, y, 3.0, 2.4)
        parts += [g(body, 2.9), o(oriented(x, y, 3.8, 3.2).difference(body), 2.5, 2.9)]
        top = 2.9
    elif kind == "fountain":
        r = rng.uniform(2.6, 3.4)
        parts += [g(_circle(x, y, r), 0.6), g(_circle(x, y, r - 0.4), 0.35),
                  g(_circle(x, y, 0.5), 1.6), g(_circle(x, y, 0.25), 2.8),
                  o(_circle(x, y, 1.3).difference(_circle(x, y, 0.5)), 1.3, 1.6)]
        top = 2.8
    elif kind == "obelisk":
        h = rng.uniform(10.0, 13.0)
        parts += [g(sq(x, y, 2.6), 0.8), g(sq(x, y, 1.3), h),
                  g(sq(x, y, 1.0), pyramid(x, y, 0.5, h, h + 1.2))]
        top = h + 1.2
    elif kind == "water_tower":
        h = rng.uniform(11.0, 13.0)
        tank = _circle(x, y, 4.0)
        parts += [g(_circle(x, y, 1.5), h), o(tank, h, dome(x, y, 4.0, h + 4.0, h + 5.5))]
        top = h + 5.5
    elif kind == "bus_shelter":
        cx, cy = x + nx * 0.6, y + ny * 0.6       # towards the street
        roof = oriented(cx, cy, 4.6, 1.9)
        back = oriented(cx - nx * 0.85, cy - ny * 0.85, 4.6, 0.25)
        side = oriented(cx + tx * 2.175, cy + ty * 2.175, 0.25, 1.9)
        parts += [g(back, 2.6), g(side, 2.6), o(roof, 2.35, 2.6)]
        top = 2.6
    elif kind == "sign_board":
        cx, cy = x + nx * 0.5, y + ny * 0.5
        p1 = oriented(cx - tx * 2.0, cy - ty * 2.0, 0.3, 0.3)
        p2 = oriented(cx + tx * 2.0, cy + ty * 2.0, 0.3, 0.3)
        board = oriented(cx, cy, 4.3, 0.5)
        parts += [g(p1, 4.4), g(p2, 4.4), o(board, 2.4, 4.3)]
        top = 4.4
    elif kind == "phone_booth":
        parts += [g(oriented(x, y, 1.1, 1.1), 2.5)]
        top = 2.5
    elif kind == "advertising_column":
        parts += [g(_circle(x, y, 0.65), dome(x, y, 0.65, 3.0, 3.3)),
                  o(_circle(x, y, 0.85).difference(_circle(x, y, 0.65)), 2.75, 3.0)]
        top = 3.3
    elif kind == "memorial_column":
        parts += [g(sq(x, y, 2.4), 1.0), g(_circle(x, y, 0.5), 8.8),
                  o(sq(x, y, 1.5).difference(_circle(x, y, 0.5)), 8.4, 9.0),
                  g(_circle(x, y, 0.3), 10.5)]
        top = 10.5
    elif kind == "sphere_sculpture":
        r = rng.uniform(1.4, 1.8)
        c = 0.8 + r
        sphere = _circle(x, y, r)
        parts += [g(sq(x, y, 0.9), 0.9),
                  o(sphere, lambda xs, ys: (c - np.sqrt(np.clip(r * r - (xs - x) ** 2 - (ys - y) ** 2, 0, None))).astype(np.float32),
                    dome(x, y, r, c, c + r))]
        top = c + r
    elif kind == "pyramid_sculpture":
        h = rng.uniform(3.5, 5.0)
        parts += [g(sq(x, y, 4.4), pyramid(x, y, 2.2, 0.3, h))]
        top = h
    elif kind == "cube_sculpture":
        parts += [g(sq(x, y, 1.6), 0.6), g(sq(x, y, 2.0, angle=float(rng.uniform(15, 40))), 2.6)]
        top = 2.6
    elif kind == "gazebo":
        r = 3.0
        parts.append(g(_circle(x, y, r), 0.35))
        for a in np.arange(8) * (math.pi / 4):
            parts.append(g(_circle(x + (r - 0.35) * math.cos(a), y + (r - 0.35) * math.sin(a), 0.18), 2.7))
        parts.append(o(_circle(x, y, r + 0.4), 2.7, cone(x, y, r + 0.4, 3.0, 4.6)))
        top = 4.6
    elif kind == "round_tower":
        h = rng.uniform(13.0, 17.0)
        parts += [g(_circle(x, y, 2.6), h), g(_circle(x, y, 2.2), cone(x, y, 2.2, h, h + 3.5))]
        top = h + 3.5
    elif kind == "arch":
        p1 = oriented(x - tx * 2.6, y - ty * 2.6, 1.2, 1.2)
        p2 = oriented(x + tx * 2.6, y + ty * 2.6, 1.2, 1.2)
        parts += [g(p1, 5.6), g(p2, 5.6), o(oriented(x, y, 4.0, 1.2), 4.4, 5.6)]
        top = 5.6
    elif kind == "footbridge":
        a0, a1, c = site["a0"], site["a1"], site["c"]
        half = 1.5
        if site["axis"] == "x":     # deck runs along x across a NS road
            t1 = _rect(a0 - 3.5, c - 2.0, a0, c + 2.0)
            t2 = _rect(a1, c - 2.0, a1 + 3.5, c + 2.0)
            deck = _rect(a0, c - half, a1, c + half)
            rail = lambda xs, ys: np.where(np.abs(ys - c) > half - 0.3, 7.0, 6.0).astype(np.float32)
        else:
            t1 = _rect(c - 2.0, a0 - 3.5, c + 2.0, a0)
            t2 = _rect(c - 2.0, a1, c + 2.0, a1 + 3.5)
            deck = _rect(c - half, a0, c + half, a1)
            rail = lambda xs, ys: np.where(np.abs(xs - c) > half - 0.3, 7.0, 6.0).astype(np.float32)
        parts += [g(t1, 7.0), g(t2, 7.0), o(deck, 5.0, rail)]
        top = 7.0
    else:
        raise ValueError(f"unknown landmark kind {kind!r}")
    return parts, top


# ----------------------------------------------------------------- noise
def _value_noise(rng, shape, scale_cells, octaves=3, persistence=0.5):
    """Smooth fractal noise, roughly N(0, 1): bicubic upsampling of small
    random grids (cheap and vectorised; no per-cell loops)."""
    import cv2
    rows, cols = shape
    out = np.zeros(shape, np.float32)
    amp, total, s = 1.0, 0.0, float(scale_cells)
    for _ in range(octaves):
        if s <= 1.0:
            layer = rng.standard_normal(shape).astype(np.float32)
        else:
            gr, gc = int(math.ceil(rows / s)) + 2, int(math.ceil(cols / s)) + 2
            small = rng.standard_normal((gr, gc)).astype(np.float32)
            big = cv2.resize(small, (int(math.ceil(gc * s)), int(math.ceil(gr * s))),
                             interpolation=cv2.INTER_CUBIC)
            layer = big[:rows, :cols]
        out += amp * layer
        total += amp * amp
        amp *= persistence
        s /= 2.0
    return out / math.sqrt(total)


# ------------------------------------------------------------------- entry
def generate_world(seed: int, center_lat: float = 58.38, center_lon: float = 26.72,
                   cell: float = 0.25) -> World:
    """Build the seeded simulated city around (center_lat, center_lon).

    Deterministic: the same seed (and centre, cell) gives identical arrays,
    landmarks, trees, features and loops."""
    b = _Builder(seed, center_lat, center_lon, cell)
    b.layout_roads()
    b.allocate()
    b.paint_streets()
    b.paint_blocks()
    b.rasterise()
    b.shape_roofs()
    b.paint_landmarks()
    b.paint_trees()
    b.paint_landmark_overhangs()
    return World(seed=int(seed), crs_epsg=b.epsg, origin_x=b.origin_x, origin_y=b.origin_y,
                 cell=b.cell, ground_height=b.ground_height, ground_class=b.ground_class,
                 overhang_bottom=b.overhang_bottom, overhang_top=b.overhang_top,
                 overhang_class=b.overhang_class, object_id=b.object_id,
                 landmark_id=b.landmark_id, landmarks=b.landmarks, trees=b.trees,
                 features=b.collect_features(), loops=b.loops())
