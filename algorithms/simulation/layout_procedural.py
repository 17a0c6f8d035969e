"""The procedural layout source: a seeded street grid with sidewalks,
crosswalks, perimeter and detached building blocks, parks, street trees and
landmark sites, as a ``Layout`` (vector data; ``painter.paint`` rasterises it).

``procedural_layout(seed)`` draws everything from one ``numpy`` generator, so
the layout depends on the seed alone; the centre only places it on the Earth.
Coordinates are snapped to multiples of the cell size of the world it will be
painted at. Layout knobs are the module constants below;
``docs/simulation.md`` (section "World") describes them.
"""
from __future__ import annotations

import math

import numpy as np
from pyproj import CRS, Transformer
from shapely.geometry import LineString, Point
from shapely.ops import unary_union

from ..classes import BURN_ORDER, REFERENCE_CLASSES
from ..geo import utm_epsg
from .layout_trees import TreePlanting
from .layout import OTHER_SURFACE, LandmarkSite, Layout, LayoutFeature, Roof
from .layout_irregular import irregular_layout
from .painter import BUILDING_ID0, CURB_HEIGHT
from .shapes import circle, clean, rect

# The procedural cities (Processing's CITY): the grid here, the irregular one in layout_irregular.py.
CITIES = ("grid", "irregular")

# ---------------------------------------------------------------- layout knobs
WORLD_SIZE = (360.0, 300.0)        # width (east), height (north), metres
N_BLOCKS = (5, 4)                  # blocks between the roads, x and y
BLOCK_PITCH = (50.0, 80.0)         # road centreline spacing, metres
ROAD_WIDTH = (7.0, 9.0)            # carriageway, metres
SIDEWALK_WIDTH = (2.5, 3.5)        # each side of every road
VERGE_WIDTH = (1.5, 3.0)           # grass strip behind the sidewalk (or none)
VERGE_PROBABILITY = 0.75
BUILDING_HEIGHT = (6.0, 25.0)
BUILDING_DEPTH = (9.0, 14.0)       # depth of the perimeter rows
LOT_WIDTH = (10.0, 24.0)
N_PARKS = (1, 2)
N_LANDMARKS = 24
STREET_TREE_SPACING = (7.0, 10.0)
LOOP_OFFSET = 1.5                  # route centreline distance from the curb

STREET_NAMES = ("Kastani", "Pepleri", "Vanemuise", "Jakobi", "Tahe", "Riia",
                "Aleksandri", "Kalda", "Turu", "Raatuse", "Lai", "Ruutli",
                "Vallikraavi", "Kuperjanovi")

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

# Plazas are cut out of the blocks and park paths out of the lawns, so the
# sidewalk class goes on top: on an edge through cell centres (a 9.5 m plaza
# at 0.2 m cells) the plaza keeps the cell. Streets and lots are snapped to
# the grid, so the other classes never compete for a cell.
SIDEWALKS_ON_TOP = (OTHER_SURFACE,) + tuple(c for c in BURN_ORDER if c != "sidewalk") + ("sidewalk",)


# ----------------------------------------------------------------- generator
class _ProceduralCity(TreePlanting):
    def __init__(self, rng, *, center_lat, center_lon, cell):
        self.rng = rng
        self.cell = float(cell)
        self.epsg = utm_epsg(lat=center_lat, lon=center_lon)
        tr = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(self.epsg), always_xy=True)
        cx, cy = tr.transform(center_lon, center_lat)
        self.W, self.H = WORLD_SIZE
        # Whole-metre corners: the grid lines and every snapped coordinate stay
        # exact multiples of the cell size.
        self.ox = float(round(cx - self.W / 2))                  # south-west corner
        self.oy = float(round(cy + self.H / 2)) - self.H
        self.features = {name: [] for name in (OTHER_SURFACE,) + tuple(REFERENCE_CLASSES)}
        self.landmark_sites = []   # dicts: kind, x, y, and block, normal, rect (the space taken) or span
        self.trees = []
        self.carveouts = {}   # block key -> list of polygons

    # --- coordinates
    def snap(self, v):
        return round(float(v) / self.cell) * self.cell

    def add(self, geom, layer, top, painted_roof=None, **attrs):
        """One surface polygon (or multipolygon: one feature) of a layout class;
        reference features are numbered per class."""
        g = clean(geom)
        if g is None:
            return
        feats = self.features[layer]
        if layer != OTHER_SURFACE:
            attrs.setdefault("id", len(feats) + 1)
        feats.append(LayoutFeature(geometry=g, attributes=dict(attrs), top=float(top), roof=painted_roof))

    # --- streets ----------------------------------------------------------
    def roads(self):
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

    def streets(self):
        x_min, x_max = self.ox, self.ox + self.W
        y_min, y_max = self.oy, self.oy + self.H
        ns, ew = self.ns, self.ew
        # NS roads: segments between the crosswalk bands of the EW roads.
        for i, r in enumerate(ns):
            cuts = [y_min] + [v for e in ew for v in (e["s0"], e["s1"])] + [y_max]
            for a, b in zip(cuts[0::2], cuts[1::2]):
                common = dict(axis="ns", road=i, name=r["name"], width=r["r1"] - r["r0"],
                              centre=r["c"])
                self.add(rect(r["r0"], a, r["r1"], b), "road", 0.0,
                         kind="segment", **common)
                self.add(rect(r["s0"], a, r["r0"], b), "sidewalk", CURB_HEIGHT,
                         kind="sidewalk", side="west", **common)
                self.add(rect(r["r1"], a, r["s1"], b), "sidewalk", CURB_HEIGHT,
                         kind="sidewalk", side="east", **common)
            for j, e in enumerate(ew):
                for a, b, leg in ((e["s0"], e["r0"], "south"), (e["r1"], e["s1"], "north")):
                    self.add(rect(r["r0"], a, r["r1"], b), "crosswalk", 0.0,
                             axis="ns", road=i, leg=leg, edge0=r["r0"], edge1=r["r1"])
                self.add(rect(r["r0"], e["r0"], r["r1"], e["r1"]), "road", 0.0,
                         kind="intersection", axis=None, road=None, name=f"{r['name']} / {e['name']}",
                         width=None, centre=None)
        # EW roads: segments between the crosswalk bands of the NS roads; the
        # sidewalk strips include the corner squares.
        for j, e in enumerate(ew):
            cuts = [x_min] + [v for r in ns for v in (r["s0"], r["s1"])] + [x_max]
            for a, b in zip(cuts[0::2], cuts[1::2]):
                common = dict(axis="ew", road=len(ns) + j, name=e["name"],
                              width=e["r1"] - e["r0"], centre=e["c"])
                self.add(rect(a, e["r0"], b, e["r1"]), "road", 0.0,
                         kind="segment", **common)
            wcuts = [x_min] + [v for r in ns for v in (r["r0"], r["r1"])] + [x_max]
            for a, b in zip(wcuts[0::2], wcuts[1::2]):
                common = dict(axis="ew", road=len(ns) + j, name=e["name"],
                              width=e["r1"] - e["r0"], centre=e["c"])
                self.add(rect(a, e["s0"], b, e["r0"]), "sidewalk", CURB_HEIGHT,
                         kind="sidewalk", side="south", **common)
                self.add(rect(a, e["r1"], b, e["s1"]), "sidewalk", CURB_HEIGHT,
                         kind="sidewalk", side="north", **common)
            for i, r in enumerate(ns):
                for a, b, leg in ((r["s0"], r["r0"], "west"), (r["r1"], r["s1"], "east")):
                    self.add(rect(a, e["r0"], b, e["r1"]), "crosswalk", 0.0,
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
        """Block styles, parks, and the landmark sites with the space they take."""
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
            west = rect(r["s0"] - 4.0, yb - 2.5, r["s0"], yb + 2.5)
            east = rect(r["s1"], yb - 2.5, r["s1"] + 4.0, yb + 2.5)
            self.carveouts[(i, m)].append(west)
            self.carveouts[(i + 1, m)].append(east)
            sites.append(dict(kind="footbridge", span=((r["s0"], yb), (r["s1"], yb)),
                              x=r["c"], y=yb))
        else:
            j = int(rng.integers(1, nby))
            k = int(rng.integers(1, nbx + 1))
            e = self.ew[j]
            x0, x1 = self.bx[k]
            xb = self.snap((x0 + x1) / 2 + rng.uniform(-6, 6))
            south = rect(xb - 2.5, e["s0"] - 4.0, xb + 2.5, e["s0"])
            north = rect(xb - 2.5, e["s1"], xb + 2.5, e["s1"] + 4.0)
            self.carveouts[(k, j)].append(south)
            self.carveouts[(k, j + 1)].append(north)
            sites.append(dict(kind="footbridge", span=((xb, e["s0"]), (xb, e["s1"])),
                              x=xb, y=e["c"]))

        # Parks: one landmark in the middle, two near the edges.
        per_park = 3
        for blk in parks:
            x0, y0, x1, y1 = self.block_rect(*blk)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            sites.append(dict(kind=park_pool.pop(0), x=cx, y=cy, block=blk,
                              normal=(0.0, -1.0)))
            sides = [("S", (cx, y0 + 9.0), (0.0, -1.0)), ("N", (cx, y1 - 9.0), (0.0, 1.0)),
                     ("W", (x0 + 9.0, cy), (-1.0, 0.0)), ("E", (x1 - 9.0, cy), (1.0, 0.0))]
            for idx in rng.permutation(4)[:per_park - 1]:
                _, (px, py), nrm = sides[idx]
                sites.append(dict(kind=park_pool.pop(0), x=px, y=py, block=blk,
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
            area = rect(sx[0], sy[0], sx[1], sy[1])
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
                area = rect(t - L / 2, ya, t + L / 2, yb)
                nrm = (0.0, -1.0 if side == "S" else 1.0)
            else:
                t = rng.uniform(y0 + 13, y1 - 13)
                xa, xb = (x0, x0 + depth) if side == "W" else (x1 - depth, x1)
                area = rect(xa, t - L / 2, xb, t + L / 2)
                nrm = (-1.0 if side == "W" else 1.0, 0.0)
            area = rect(*[self.snap(v) for v in area.bounds])
            c = area.centroid
            cx, cy = c.x, c.y
        if any(area.buffer(3.0).intersects(o) for o in self.carveouts[blk]):
            return None
        return dict(kind=kind, rect=area, x=cx, y=cy, block=blk, normal=nrm)

    # --- block contents ---------------------------------------------------
    def blocks(self):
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
        R = rect(x0, y0, x1, y1)
        faces = self.faces(*blk)
        v = self._verges(blk, style)
        carve = unary_union(self.carveouts[blk]) if self.carveouts[blk] else None
        fx0, fx1, fy0, fy1 = x0 + v["W"], x1 - v["E"], y0 + v["S"], y1 - v["N"]
        verge_parts = []
        if v["S"]:
            verge_parts.append(rect(x0, y0, x1, fy0))
        if v["N"]:
            verge_parts.append(rect(x0, fy1, x1, y1))
        if v["W"]:
            verge_parts.append(rect(x0, y0, fx0, y1))
        if v["E"]:
            verge_parts.append(rect(fx1, y0, x1, y1))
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
                lots += [(rect(a, fy0, b, min(fy0 + depth["S"], fy1)), "x")
                         for a, b in self._lots(fx0, fx1)]
            if faces["N"]:
                lots += [(rect(a, max(fy1 - depth["N"], fy0), b, fy1), "x")
                         for a, b in self._lots(fx0, fx1)]
            lo, hi = max(s_top, fy0), min(n_bot, fy1)
            if hi - lo > 6:
                if faces["W"]:
                    lots += [(rect(fx0, a, min(fx0 + depth["W"], fx1), b), "y")
                             for a, b in self._lots(lo, hi)]
                if faces["E"]:
                    lots += [(rect(max(fx1 - depth["E"], fx0), a, fx1, b), "y")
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
                    lots.append((rect(bx0, by0, bx0 + w, by0 + h), "x" if w >= h else "y"))
            paved = False
        else:   # green corner piece
            paved = False

        base_h = rng.uniform(9.0, 17.0)
        placed = []
        for lot, axis in lots:
            lot = rect(*[self.snap(c) for c in lot.bounds])
            geom = lot.difference(carve) if carve is not None else lot
            geom = clean(geom, min_area=1.0)
            if geom is None or geom.area < 30.0:
                continue
            self._add_building(geom, lot, axis, base_h)
            placed.append(geom)

        used = [g for g in ([verge] if verge is not None else []) + placed + ([carve] if carve is not None else []) if g is not None]
        court = R.difference(unary_union(used)) if used else R
        court = clean(court, min_area=0.5)
        if court is not None:
            if paved:
                self.add(court, OTHER_SURFACE, 0.1, kind="courtyard")
            else:
                self.add(court, "vegetation", 0.05, kind="courtyard" if style != "green" else "grass")
        if verge is not None:
            self.add(clean(verge), "vegetation", 0.1, kind="verge")
        for c in self.carveouts[blk]:
            self.add(c, "sidewalk", CURB_HEIGHT, kind="plaza",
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
        bid = BUILDING_ID0 + len(self.features["building"])   # the painter's object id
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
                    room = rect(px, py, px + bw, py + bh)
                else:
                    px = rng.uniform(minx + 1.5, maxx - 1.5 - bh)
                    py = rng.uniform(miny + 1.5, maxy - 1.5 - bw)
                    room = rect(px, py, px + bh, py + bw)
                # Plant rooms stay within the building height range.
                dh = min(float(rng.uniform(1.0, 2.2)), BUILDING_HEIGHT[1] + 0.35 - h)
                if dh >= 0.8:
                    boxes.append((room, dh))
        roof = Roof(shape="gable" if gable else "flat", ridge=axis if gable else "", rise=float(rise),
                    frame=lot.bounds, plant_rooms=boxes)
        self.add(geom, "building", round(h, 2), painted_roof=roof, id=bid, height=round(h, 2),
                 roof=roof.shape, ridge=roof.ridge, material=material, facade=facade)

    def _park(self, blk):
        rng = self.rng
        x0, y0, x1, y1 = self.block_rect(*blk)
        R = rect(x0, y0, x1, y1)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        w = rng.uniform(2.5, 3.0)
        paths = [LineString([(x0, y0), (x1, y1)]).buffer(w / 2, cap_style=2),
                 LineString([(x0, y1), (x1, y0)]).buffer(w / 2, cap_style=2),
                 circle(cx, cy, 6.5)]
        path = unary_union(paths).intersection(R)
        path = clean(path, 0.5)
        green = clean(R.difference(path), 0.5)
        self.add(green, "vegetation", 0.05, kind="park")
        self.add(path, "sidewalk", 0.1, kind="path", axis="", road=-1,
                 name="", width=0.0, centre=0.0, side="")
        avoid = [path] + [circle(s["x"], s["y"], 5.0) for s in self.landmark_sites
                          if s.get("block") == blk]
        n = int(rng.integers(14, 24))
        self._scatter_trees(green, n, avoid=avoid, margin=0.8, spacing=6.0)

    # --- trees ------------------------------------------------------------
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

    # --- routes and sites -------------------------------------------------
    def loops(self):
        """For every rectangle of k x l blocks, the sidewalk centreline around
        it at LOOP_OFFSET from the curb, crossing on the crosswalks."""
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

    def sites(self):
        """The landmark sites as the painter reads them."""
        out = []
        for d in self.landmark_sites:
            nx, ny = d.get("normal", (0.0, -1.0))
            if abs(nx) > 0 and abs(ny) > 0:     # plaza corner: face the EW street
                nx, ny = 0.0, math.copysign(1.0, ny)
            out.append(LandmarkSite(kind=d["kind"], x=float(d["x"]), y=float(d["y"]), facing=(nx, ny),
                                    span=d.get("span")))
        return out


def procedural_layout(seed: int, *, center_lat: float = 58.38, center_lon: float = 26.72,
                      cell: float = 0.25, rng=None, irregular: bool = False) -> Layout:
    """The seeded procedural city around (center_lat, center_lon), coordinates
    snapped to ``cell``; ``irregular``: the irregular city of
    ``layout_irregular.py`` instead of the grid.

    ``rng`` (numpy Generator, default ``numpy.random.default_rng(seed)``) is
    the one stream everything is drawn from; ``generate_world`` hands the same
    generator on to the painter afterwards."""
    if irregular:
        return irregular_layout(seed, center_lat=center_lat, center_lon=center_lon, cell=cell, rng=rng)
    city = _ProceduralCity(np.random.default_rng(int(seed)) if rng is None else rng,
                           center_lat=center_lat, center_lon=center_lon, cell=cell)
    city.roads()
    city.allocate()
    city.streets()
    city.blocks()
    return Layout(crs_epsg=city.epsg, extent=(city.ox, city.oy, city.ox + city.W, city.oy + city.H),
                  features=city.features, trees=city.trees, landmarks=city.sites(), loops=city.loops(),
                  burn_order=SIDEWALKS_ON_TOP)
