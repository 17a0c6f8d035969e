"""Tree planting shared by the procedural layout sources (the grid city and
the irregular city): crowns drawn from one set of ranges, a minimum spacing
between trunks, trees scattered over an area. A mixin: the source provides
``self.rng`` (numpy Generator) and ``self.trees`` (list of Tree)."""
from __future__ import annotations

import numpy as np
from shapely.geometry import Point
from shapely.ops import unary_union

from .world_model import Tree

CROWN_RADIUS = (2.5, 4.0)
CROWN_BOTTOM = (2.5, 3.5)
CROWN_TOP = (6.0, 10.0)


class TreePlanting:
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

    def _scatter_trees(self, area, n, avoid=(), margin=1.0, spacing=5.0):
        """Up to ``n`` trees inside ``area`` less ``margin``, 1.5 m clear of ``avoid``."""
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
            if not inner.contains(p) or (blockers is not None and blockers.distance(p) < 1.5):
                continue
            if self._too_close(x, y, spacing):
                continue
            self.trees.append(self._new_tree(x, y))
            placed += 1
