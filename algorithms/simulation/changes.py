"""The orthophoto's epoch: the city as it was when the aerial photograph was
taken, a few years before the ride (``ORTHOPHOTO_CHANGES``, 0-50 %).

``orthophoto_epoch(world, share_percent, rng)`` returns a copy of the ride's
World changed in ``share_percent`` of its objects (buildings, trees,
sidewalk stretches, crosswalks) and the list of ``Change`` records. Kinds,
named as seen from the ride (what happened since the photograph):

| kind | at the orthophoto's epoch | at the ride |
| --- | --- | --- |
| built | an empty paved lot | a building |
| demolished | a building | grass |
| tree_felled | a tree | no tree |
| tree_planted | no tree | a tree |
| sidewalk_added | a grass verge | a sidewalk |
| sidewalk_rebuilt | another paving (red blocks, gravel) | concrete pavers |
| repainted | a plain road | a crosswalk |

The ride's World (and so classes.tif and the reference layers) is never
modified: only the orthophoto is made from the old epoch.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from rasterio import features as rfeatures
from rasterio.transform import Affine
from shapely.geometry import Point, box

from ..classes import CLASS_CODES
from .shapes import clean
from .world_model import World

ROAD, SIDEWALK, BUILDING = CLASS_CODES["road"], CLASS_CODES["sidewalk"], CLASS_CODES["building"]
VEGETATION, CROSSWALK, OTHER = CLASS_CODES["vegetation"], CLASS_CODES["crosswalk"], CLASS_CODES["other"]
CHANGE_KINDS = ("built", "demolished", "tree_felled", "tree_planted", "sidewalk_added",
                "sidewalk_rebuilt", "repainted")
# Kinds whose ground class differs between the epochs (the others change the look only,
# or the canopy above the ground).
CLASS_CHANGES = ("built", "demolished", "sidewalk_added", "repainted")
OLD_MATERIALS = ("grey_membrane", "bitumen", "red_tile", "gravel")


@dataclass
class Change:
    kind: str
    geometry: object       # shapely Polygon, world CRS
    before: str            # what the orthophoto shows
    after: str             # what the ride (classes.tif) has


def orthophoto_epoch(world: World, share_percent: float, rng):
    """(old-epoch World, [Change]) for ``share_percent`` % of the objects."""
    share = float(share_percent)
    if not 0.0 <= share <= 50.0:
        raise ValueError(f"orthophoto changes must be 0-50 %, not {share_percent}")
    if share == 0.0:
        return world, []
    epoch = _Epoch(world, rng)
    feats = world.features
    n_objects = (len(feats.get("building", [])) + len(world.trees) + len(feats.get("sidewalk", []))
                 + len(feats.get("crosswalk", [])))
    n = int(round(share / 100.0 * n_objects))
    kinds = rng.choice(len(CHANGE_KINDS), size=n)
    for k in kinds:
        epoch.apply(CHANGE_KINDS[int(k)])
    return epoch.world(), epoch.changes


class _Epoch:
    def __init__(self, world, rng):
        self.ride = world
        self.rng = rng
        self.gh = world.ground_height.copy()
        self.gc = world.ground_class.copy()
        self.ob, self.ot = world.overhang_bottom.copy(), world.overhang_top.copy()
        self.oc = world.overhang_class.copy()
        self.oid = world.object_id.copy()
        self.features = {k: list(v) for k, v in world.features.items()}
        self.changes: list = []
        self.used_buildings: set = set()
        self.used_trees: set = set()
        self.used_features: set = set()
        self.used_crosswalks: set = set()
        self.next_id = int(world.object_id.max()) + 1

    def world(self):
        return replace(self.ride, ground_height=self.gh, ground_class=self.gc, overhang_bottom=self.ob,
                       overhang_top=self.ot, overhang_class=self.oc, object_id=self.oid,
                       features=self.features)

    def cells(self, geom, keep=None):
        """(rows, cols) of the cells whose centres fall in geom (rasterised in
        its own window), filtered by the boolean raster ``keep``."""
        w = self.ride
        minx, miny, maxx, maxy = geom.bounds
        c0, r0 = max(int((minx - w.origin_x) / w.cell) - 1, 0), max(int((w.origin_y - maxy) / w.cell) - 1, 0)
        c1 = min(int((maxx - w.origin_x) / w.cell) + 2, w.shape[1])
        r1 = min(int((w.origin_y - miny) / w.cell) + 2, w.shape[0])
        if c1 <= c0 or r1 <= r0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        tr = Affine(w.cell, 0.0, w.origin_x + c0 * w.cell, 0.0, -w.cell, w.origin_y - r0 * w.cell)
        m = rfeatures.rasterize([(geom, 1)], out_shape=(r1 - r0, c1 - c0), transform=tr, fill=0, dtype="uint8")
        rr, cc = np.nonzero(m)
        rr, cc = rr + r0, cc + c0
        if keep is not None:
            k = keep[rr, cc]
            rr, cc = rr[k], cc[k]
        return rr, cc

    def apply(self, kind):
        getattr(self, "_" + kind)()

    def _pick(self, items, used):
        free = [i for i in range(len(items)) if i not in used]
        if not free:
            return None
        i = free[int(self.rng.integers(len(free)))]
        used.add(i)
        return i

    # --- buildings
    def _built(self):
        blds = self.ride.features.get("building", [])
        i = self._pick(blds, self.used_buildings)
        if i is None:
            return
        geom, attrs = blds[i]
        m = self.cells(geom.buffer(0.5), self.oid == int(attrs["id"]))
        if not m[0].size:
            return
        self.gc[m], self.gh[m], self.oid[m] = OTHER, 0.0, 0
        self.features["building"] = [f for f in self.features["building"] if f[1].get("id") != attrs["id"]]
        self.changes.append(Change("built", geom, before="empty lot", after="building"))

    def _demolished(self):
        w = self.ride
        grass = (self.gc == VEGETATION) & (self.ot <= 0) & (w.landmark_id == 0) & (self.gh < 0.5)
        rr, cc = np.nonzero(grass)
        for _ in range(30):
            if not rr.size:
                return
            j = int(self.rng.integers(rr.size))
            x, y = w.to_world(rr[j], cc[j])
            lx, ly = self.rng.uniform(8.0, 16.0), self.rng.uniform(7.0, 12.0)
            geom = box(x - lx / 2, y - ly / 2, x + lx / 2, y + ly / 2)
            m = self.cells(geom.buffer(1.0))
            if not m[0].size or not grass[m].all():
                continue
            m = self.cells(geom)
            h = float(self.rng.uniform(6.0, 15.0))
            bid = self.next_id
            self.next_id += 1
            self.gc[m], self.gh[m], self.oid[m] = BUILDING, h - 0.35, bid
            material = OLD_MATERIALS[int(self.rng.integers(len(OLD_MATERIALS)))]
            self.features["building"] = self.features["building"] + [
                (geom, {"id": bid, "height": round(h, 2), "roof": "flat", "ridge": "", "material": material})]
            self.changes.append(Change("demolished", geom, before="building", after="grass"))
            return

    # --- trees
    def _tree_planted(self):
        trees = self.ride.trees
        i = self._pick(trees, self.used_trees)
        if i is None:
            return
        t = trees[i]
        geom = Point(t.x, t.y).buffer(t.crown_radius, 16)
        crown = self.cells(geom, self.oc == VEGETATION)
        self.ot[crown], self.ob[crown], self.oc[crown] = 0.0, 0.0, 0
        stem = (self.gc == VEGETATION) & (self.gh > 1.0)
        trunk = self.cells(Point(t.x, t.y).buffer(0.5, 8), stem)
        if trunk[0].size:
            ring = self.cells(Point(t.x, t.y).buffer(1.2, 8), ~stem)
            classes = self.gc[ring]
            self.gc[trunk] = np.bincount(classes).argmax() if classes.size else VEGETATION
            self.gh[trunk] = float(np.median(self.gh[ring])) if classes.size else 0.05
        self.changes.append(Change("tree_planted", geom, before="no tree", after="tree"))

    def _tree_felled(self):
        w = self.ride
        ground = np.isin(self.gc, (VEGETATION, SIDEWALK)) & (self.ot <= 0) & (w.landmark_id == 0) \
            & (self.gh < 0.5)
        rr, cc = np.nonzero(ground)
        for _ in range(30):
            if not rr.size:
                return
            j = int(self.rng.integers(rr.size))
            x, y = (float(v) for v in w.to_world(rr[j], cc[j]))
            radius = float(self.rng.uniform(2.5, 4.0))
            geom = Point(x, y).buffer(radius, 16)
            m = self.cells(geom)
            if not m[0].size or not ground[m].all():
                continue
            bottom, top = float(self.rng.uniform(2.5, 3.5)), float(self.rng.uniform(6.0, 9.5))
            xs, ys = w.to_world(*m)
            q = np.hypot(xs - x, ys - y) / radius
            self.ob[m] = bottom + 0.25 * (top - bottom) * q * q
            self.ot[m] = bottom + (top - bottom) * (0.35 + 0.65 * np.sqrt(np.clip(1 - q * q, 0, 1)))
            self.oc[m] = VEGETATION
            self.changes.append(Change("tree_felled", geom, before="tree", after="no tree"))
            return

    # --- sidewalks and crosswalks
    def _sidewalk_piece(self):
        walks = self.ride.features.get("sidewalk", [])
        i = self._pick(walks, self.used_features)
        if i is None:
            return None, None
        geom, attrs = walks[i]
        if attrs.get("kind", "sidewalk") != "sidewalk":
            return None, None
        minx, miny, maxx, maxy = geom.bounds
        x, y = self.rng.uniform(minx, maxx), self.rng.uniform(miny, maxy)
        half = float(self.rng.uniform(6.0, 15.0))
        return clean(geom.intersection(box(x - half, y - half, x + half, y + half)), 0.5), attrs

    def _sidewalk_added(self):
        piece, _ = self._sidewalk_piece()
        if piece is None:
            return
        m = self.cells(piece, self.gc == SIDEWALK)
        if not m[0].size:
            return
        self.gc[m], self.gh[m] = VEGETATION, 0.05
        self.changes.append(Change("sidewalk_added", piece, before="grass", after="sidewalk"))

    def _sidewalk_rebuilt(self):
        piece, attrs = self._sidewalk_piece()
        if piece is None:
            return
        old = "plaza" if self.rng.random() < 0.6 else "path"
        # burnt last by the orthophoto, so the old paving covers the piece
        self.features["sidewalk"] = self.features["sidewalk"] + [(piece, dict(attrs, kind=old))]
        self.changes.append(Change("sidewalk_rebuilt", piece,
                                   before="red paving blocks" if old == "plaza" else "gravel",
                                   after="concrete pavers"))

    def _repainted(self):
        walks = self.ride.features.get("crosswalk", [])
        i = self._pick(walks, self.used_crosswalks)
        if i is None:
            return
        geom, attrs = walks[i]
        m = self.cells(geom, self.gc == CROSSWALK)
        if not m[0].size:
            return
        self.gc[m] = ROAD
        self.features["crosswalk"] = [f for f in self.features["crosswalk"] if f[1].get("id") != attrs.get("id")]
        self.changes.append(Change("repainted", geom, before="road", after="crosswalk"))


def describe(changes) -> dict:
    """Count of changes per kind (for the log and the truth)."""
    out = {k: 0 for k in CHANGE_KINDS}
    for c in changes:
        out[c.kind] += 1
    return out
