"""The improved method's generated-view matcher (``use_ground=False``, and tile
maps without a ground map): the query's generated view is turned north-up
with its heading (GNSS course / IMU; without one, 8 headings are tried) so a
query running the other way sees the same ground as the mapping frame, and
slid over the generated map (``composite.py``) by NCC. Each tile is a
zero-mean, unit-norm descriptor of its north-up view (a 16 x 16 disc), so one
matrix product gives the Pearson NCC against every tile (``index.py``: an
IVF index keeps it sub-linear on big maps). The position of a window is the
centre of the ground square it shows, so the camera is put back
``ahead_m`` behind it along the query heading."""
from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .candidates import Candidates, landmark_term
from .composite import inner_px, match, match_windows
from .index import DescriptorIndex
from .views import camera_from_footprint, disc_mask, to_north_up

DESC_PX = 16


def descriptors(views_north, px=DESC_PX):
    """(N, s, s, 3) north-up views -> (N, D) zero-mean unit-norm descriptors of the inscribed disc."""
    small = np.stack([cv2.resize(v, (px, px), interpolation=cv2.INTER_AREA) for v in views_north])
    mask = disc_mask(px, margin=0.5)
    d = small[:, mask, :].reshape(len(small), -1).astype(np.float32)
    d -= d.mean(axis=1, keepdims=True)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
    return d


class GeneratedViewMatcher:
    """Candidates of one query view. Small maps: NCC of the north-up view over
    the whole generated map (exact; FFT in OpenCV). Maps whose generated map
    exceeds GLOBAL_MAX_PX: the descriptor index (IVF above IVF_MIN_TILES tiles)
    picks the best ``coarse_k`` tiles, and the NCC runs in windows of the
    generated map around them only."""
    GLOBAL_MAX_PX = 2_000_000
    WINDOW_M = 24.0
    COARSE_K = 8

    def __init__(self, tilemap, *, top_k, landmark_weight, desc=None):
        """``landmark_weight``: of the landmark agreement term (0: off); ``desc``: the
        tiles' descriptors when already computed."""
        self.tm, self.top_k, self.landmark_weight = tilemap, top_k, landmark_weight
        self.ahead = float(tilemap.info["view"]["ahead_m"])
        view_res = float(tilemap.info["view"]["side_m"]) / int(tilemap.info["tile_px"])
        self.comp = tilemap.composite
        self.t_px = inner_px(int(tilemap.info["tile_px"]), view_res)
        self.comp.prepare(self.t_px)
        self.n_small = int(round(int(tilemap.info["tile_px"]) * view_res / self.comp.res))
        self.lo = (self.n_small - self.t_px) // 2
        self.fx = tilemap.tiles["footprint_x"].astype(float)
        self.fy = tilemap.tiles["footprint_y"].astype(float)
        self.tree = cKDTree(np.column_stack([self.fx, self.fy]))
        self.index = None
        self.coarse_k = self.COARSE_K
        if self.comp.rgb.shape[0] * self.comp.rgb.shape[1] > self.GLOBAL_MAX_PX:
            self.index = DescriptorIndex(descriptors(tilemap.views_north) if desc is None else desc)

    def candidates(self, view, headings, seen=()):
        north = [to_north_up(view, h) for h in headings]
        templates = [cv2.resize(v, (self.n_small, self.n_small), interpolation=cv2.INTER_AREA)
                     [self.lo:self.lo + self.t_px, self.lo:self.lo + self.t_px] for v in north]
        if self.index is None:
            s, which, px_, py_ = match(self.comp, templates, top_k=self.top_k)
        else:
            ids, sc = self.index.scores(descriptors(north))
            best = ids[np.argsort(-sc.max(axis=0))[:self.coarse_k]]
            s, which, px_, py_ = match_windows(self.comp, templates, self.fx[best], self.fy[best],
                                               self.WINDOW_M, top_k=self.top_k)
        hq = np.asarray(headings, float)[which]
        cx, cy = camera_from_footprint(px_, py_, hq, self.ahead)   # camera put back behind the square
        nearest = self.tree.query(np.column_stack([px_, py_]))[1] if len(px_) else np.zeros(0, int)
        nearest = np.asarray(nearest, int)
        return Candidates(tile=nearest, score=s + landmark_term(self.tm, nearest, seen, weight=self.landmark_weight),
                          x=cx, y=cy)
