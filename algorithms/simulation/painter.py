"""The painter: any ``Layout`` -> a rasterised 2.5D ``World``.

The layout's surface polygons are burnt in one ``rasterio.features.rasterize``
call into a shape index that lookup tables turn into class, height and
building id; roofs, landmark bodies and tree crowns are then painted per
object in their own small windows. ``World.features`` are the layout's
polygons with the landmark footprints cut out, so the reference layers agree
with the class raster. The painter reads only the layout: where it came from
(the procedural generator, real data) makes no difference here.
"""
from __future__ import annotations

import math

import numpy as np
from rasterio import features as rfeatures
from rasterio.transform import Affine
from scipy.ndimage import binary_erosion
from shapely.ops import unary_union

from ..classes import CLASS_CODES, REFERENCE_CLASSES
from .landmarks import GROUND, LANDMARK_COLOURS, landmark_shape
from .layout import Layout, Roof
from .noise import value_noise
from .shapes import clean
from .world_model import Landmark, World

BUILDING_ID0 = 1000                # object_id of a layout's first building
PARAPET = 0.35                     # a flat roof's deck below its rim, metres
# Surface heights of features whose layout gives none, metres.
CURB_HEIGHT = 0.15                 # sidewalk top above the road
DEFAULT_TOPS = {"sidewalk": CURB_HEIGHT, "vegetation": 0.05}
DEFAULT_BUILDING_HEIGHT = 10.0     # a building with neither a top nor a "height" attribute

VEGETATION, OTHER = CLASS_CODES["vegetation"], CLASS_CODES["other"]


def paint(layout: Layout, *, seed: int, rng=None, cell: float = 0.25) -> World:
    """Rasterise ``layout`` into a World of ``cell``-metre cells.

    ``rng`` (numpy Generator) draws the landmarks' colours and shape
    parameters and the crowns' leafy relief; by default
    ``numpy.random.default_rng(seed)``. ``seed`` is also stored on the World
    (the orthophoto and the renderers seed their own noise from it)."""
    canvas = _Canvas(layout, cell=cell, rng=np.random.default_rng(int(seed)) if rng is None else rng)
    canvas.burn_ground()
    canvas.shape_roofs()
    landmarks, overhangs, footprints = canvas.paint_landmarks()
    canvas.paint_trees()
    canvas.paint_overhangs(overhangs)
    return World(seed=int(seed), crs_epsg=layout.crs_epsg, origin_x=canvas.origin_x,
                 origin_y=canvas.origin_y, cell=canvas.cell,
                 ground_height=canvas.ground_height, ground_class=canvas.ground_class,
                 overhang_bottom=canvas.overhang_bottom, overhang_top=canvas.overhang_top,
                 overhang_class=canvas.overhang_class, object_id=canvas.object_id,
                 landmark_id=canvas.landmark_id, landmarks=landmarks, trees=list(layout.trees),
                 features=_reference_features(layout, footprints), loops=list(layout.loops))


def _burn_list(layout):
    """(layout class, feature) in burn order: later ones are painted on top."""
    return [(name, f) for name in layout.burn_order for f in layout.features.get(name, [])]


def _top(name, feature):
    if feature.top is not None:
        return float(feature.top)
    if name == "building":
        return float(feature.attributes.get("height", DEFAULT_BUILDING_HEIGHT))
    return DEFAULT_TOPS.get(name, 0.0)


def _reference_features(layout, footprints):
    """World.features: the layout's reference polygons, landmark footprints cut
    out, buildings carrying their object id, every feature an ``id``."""
    out = {name: [] for name in REFERENCE_CLASSES}
    foot = unary_union(footprints) if footprints else None
    for name in REFERENCE_CLASSES:
        for n, f in enumerate(layout.features.get(name, []), start=1):
            attrs = dict(f.attributes)
            if name == "building":
                attrs["id"] = BUILDING_ID0 + n - 1
            attrs.setdefault("id", n)
            g = f.geometry
            if foot is not None and g.intersects(foot):
                g = clean(g.difference(foot), 0.05)
                if g is None:
                    continue
            out[name].append((g, attrs))
    return out


class _Canvas:
    """The World's rasters while they are painted."""

    def __init__(self, layout, *, cell, rng):
        self.layout = layout
        self.rng = rng
        self.cell = float(cell)
        xmin, ymin, xmax, ymax = layout.extent
        self.origin_x, self.origin_y = float(xmin), float(ymax)
        self.cols = int(math.ceil((xmax - xmin) / self.cell - 1e-6))
        self.rows = int(math.ceil((ymax - ymin) / self.cell - 1e-6))
        self.transform = Affine(self.cell, 0.0, self.origin_x, 0.0, -self.cell, self.origin_y)

    # --- windows
    def window(self, bounds):
        """(row slice, col slice, x centres, y centres) of the cells under bounds."""
        c0 = max(int(math.floor((bounds[0] - self.origin_x) / self.cell)), 0)
        c1 = min(int(math.ceil((bounds[2] - self.origin_x) / self.cell)), self.cols)
        r0 = max(int(math.floor((self.origin_y - bounds[3]) / self.cell)), 0)
        r1 = min(int(math.ceil((self.origin_y - bounds[1]) / self.cell)), self.rows)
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

    # --- ground
    def burn_ground(self):
        shape = (self.rows, self.cols)
        burn = _burn_list(self.layout)
        idx = rfeatures.rasterize(((f.geometry, i) for i, (_, f) in enumerate(burn)), out_shape=shape,
                                  transform=self.transform, fill=len(burn), dtype="int32")
        cls_lut = np.array([CLASS_CODES[name] for name, _ in burn] + [OTHER], dtype=np.uint8)
        z_lut = np.array([_top(name, f) for name, f in burn] + [0.0], dtype=np.float32)
        # Buildings are numbered in their list order (burnt as one run of the list).
        is_building = np.array([name == "building" for name, _ in burn] + [False])
        oid_lut = np.where(is_building, BUILDING_ID0 + np.cumsum(is_building) - 1, 0).astype(np.uint16)
        self.ground_class = cls_lut[idx]
        self.ground_height = z_lut[idx]
        self.object_id = oid_lut[idx]
        self.overhang_bottom = np.zeros(shape, np.float32)
        self.overhang_top = np.zeros(shape, np.float32)
        self.overhang_class = np.zeros(shape, np.uint8)
        self.landmark_id = np.zeros(shape, np.uint8)

    def shape_roofs(self):
        """Gable ridges, parapets and plant rooms on the burnt building footprints."""
        for k, f in enumerate(self.layout.features.get("building", [])):
            roof = f.roof or Roof()
            frame = roof.frame or f.geometry.bounds
            win = self.window(frame)
            if win is None:
                continue
            rs, cs, xs, ys = win
            sel = self.object_id[rs, cs] == BUILDING_ID0 + k
            if not sel.any():
                continue
            z = self.ground_height[rs, cs]
            minx, miny, maxx, maxy = frame
            h = _top("building", f)
            if roof.shape == "gable":
                if roof.ridge == "x":
                    d = np.abs(ys - (miny + maxy) / 2) / ((maxy - miny) / 2)
                else:
                    d = np.abs(xs - (minx + maxx) / 2) / ((maxx - minx) / 2)
                ridge = np.broadcast_to(h - roof.rise * np.clip(d, 0, 1), sel.shape)
                z[sel] = ridge[sel]
            else:
                rim = sel & ~binary_erosion(sel, iterations=1, border_value=0)
                z[sel] = h - PARAPET
                z[rim] = h
                for room, dh in roof.plant_rooms:
                    m = self.mask(room, win) & sel
                    z[m] = h - PARAPET + dh

    # --- landmarks
    def paint_landmarks(self):
        """Ground parts now (roofs and crowns must not cover them); returns the
        Landmarks, the overhang parts to paint after the crowns, and the
        ground footprints."""
        sites = self.layout.landmarks
        if len(sites) > len(LANDMARK_COLOURS):
            raise ValueError(f"{len(sites)} landmark sites, but only {len(LANDMARK_COLOURS)} distinct colours")
        colours = [LANDMARK_COLOURS[i] for i in self.rng.permutation(len(LANDMARK_COLOURS))]
        landmarks, overhangs, footprints = [], [], []
        for lid, site in enumerate(sites, start=1):
            cname, rgb = colours[lid - 1]
            shape = landmark_shape(site=site, rng=self.rng)
            for part in shape.parts:
                if part.layer == GROUND:
                    self._paint_part(part, lid)
                    footprints.append(part.geometry)
                else:
                    overhangs.append((part, lid))
            landmarks.append(Landmark(id=lid, name=site.name or f"{cname}_{site.kind}", kind=site.kind,
                                      x=float(site.x), y=float(site.y), height=round(float(shape.top), 2),
                                      color=tuple(int(c) for c in (site.color or rgb))))
        return landmarks, overhangs, footprints

    def _paint_part(self, part, lid):
        win = self.window(part.geometry.bounds)
        if win is None:
            return
        rs, cs, xs, ys = win
        m = self.mask(part.geometry, win)
        if not m.any():
            return
        top = _values(part.top, xs, ys, m.shape)
        if part.layer == GROUND:
            self.ground_height[rs, cs][m] = top[m]
            self.ground_class[rs, cs][m] = OTHER
            self.object_id[rs, cs][m] = 0
        else:
            bottom = _values(part.bottom, xs, ys, m.shape)
            self.overhang_bottom[rs, cs][m] = bottom[m]
            self.overhang_top[rs, cs][m] = top[m]
            self.overhang_class[rs, cs][m] = OTHER
        self.landmark_id[rs, cs][m] = lid

    def paint_overhangs(self, overhangs):
        for part, lid in overhangs:
            self._paint_part(part, lid)
        # An overhang buried in its own ground column is no overhang.
        gone = (self.overhang_top > 0) & (self.ground_height >= self.overhang_top)
        self.overhang_top[gone] = 0.0
        self.overhang_bottom[gone] = 0.0
        self.overhang_class[gone] = 0
        # One resting on its column (a ball on its plinth) starts at the column's top.
        has = self.overhang_top > 0
        np.copyto(self.overhang_bottom, np.maximum(self.overhang_bottom, self.ground_height), where=has)

    # --- canopy
    def paint_trees(self):
        ob, ot, oc = self.overhang_bottom, self.overhang_top, self.overhang_class
        trees = self.layout.trees
        for t in trees:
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
        noise = value_noise(rng=self.rng, shape=(self.rows, self.cols), scale_cells=0.75 / self.cell, octaves=2)
        crown = (ot > 0) & (oc == VEGETATION)
        ot[crown] = np.maximum(ot[crown] + 0.45 * noise[crown], ob[crown] + 0.3)
        # Crowns never cut into roofs or landmark bodies: drop those cells.
        cut = crown & (self.ground_height >= ob - 0.1)
        ot[cut] = 0.0
        ob[cut] = 0.0
        oc[cut] = 0
        # Trunks: a thin ground column of vegetation up to the crown.
        for t in trees:
            win = self.window((t.x - 0.3, t.y - 0.3, t.x + 0.3, t.y + 0.3))
            if win is None:
                continue
            rs, cs, xs, ys = win
            m = np.hypot(xs - t.x, ys - t.y) <= max(0.22, 0.6 * self.cell)
            self.ground_height[rs, cs][m] = t.crown_bottom
            self.ground_class[rs, cs][m] = VEGETATION


def _values(spec, xs, ys, shape):
    """A part's height: a constant or a height field f(xs, ys), over a window."""
    if callable(spec):
        return np.broadcast_to(spec(xs, ys), shape)
    return np.full(shape, float(spec), np.float32)
