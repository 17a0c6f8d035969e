"""The improved method's default matcher: the query image projected onto the
ground with the monocular depth model (``ground.GroundProjector``), north-up
with each heading tried, matched by masked NCC against the tile map's ground
map: in two stages (``ground_search.GroundSearch``: a descriptor shortlist of
places near the mapped route, exact NCC around them), or over the whole map
(``ground.GroundMatcher``). The peaks are camera positions directly."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..progress import SILENT
from .candidates import Candidates, landmark_term
from .ground import GroundMatcher, GroundProjector
from .ground_search import GroundSearch


class GroundCandidates:
    def __init__(self, tilemap, *, top_k, landmark_weight, exhaustive=False):
        """``landmark_weight``: of the landmark agreement term (0: off); ``exhaustive``:
        match over the whole map, not the two-stage search."""
        self.tm, self.top_k, self.landmark_weight = tilemap, top_k, landmark_weight
        self.projector = GroundProjector.for_tilemap(tilemap.info)
        xy = (tilemap.tiles["x"].astype(float), tilemap.tiles["y"].astype(float))
        if exhaustive:
            self.matcher = GroundMatcher(tilemap.ground, self.projector.half_m)
        else:
            self.matcher = GroundSearch(tilemap.ground, xy, self.projector.half_m, stored=tilemap.ground_index)
        self.tree = cKDTree(np.column_stack(xy))

    def query_items(self, paths, progress=SILENT):
        """Per query: (image, depth), None where the image does not decode."""
        imgs, depths, ok = self.projector.images(paths, progress)
        return [(im, d) if o else None for im, d, o in zip(imgs, depths, ok)]

    def candidates(self, item, headings, seen=()):
        img, depth = item
        return self.candidates_of([self.projector.project(img, depth, h) for h in headings], seen)

    def candidates_of(self, proj, seen=()):
        """Candidates of ground projections ``proj`` ((rgb, seen) per heading tried, or one
        pooled square of several frames: ``stitch.pooled``)."""
        s, _, cx, cy = self.matcher.candidates(proj, self.top_k)
        nearest = self.tree.query(np.column_stack([cx, cy]))[1] if len(cx) else np.zeros(0, int)
        nearest = np.asarray(nearest, int)
        return Candidates(tile=nearest, score=s + landmark_term(self.tm, nearest, seen, weight=self.landmark_weight),
                          x=cx, y=cy)
