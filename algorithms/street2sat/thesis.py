"""The thesis's matcher (METHOD.md §5, as published): the landmarks seen in
the query give the tile set V (tiles that saw any of them); the generated
view S is matched against the heading-aligned mosaic by normalised
cross-correlation R(x, y) = sum S*I / sqrt(sum S^2 * sum I^2) (OpenCV
TM_CCORR_NORMED), searched only at positions inside V's tiles (the whole
mosaic when no landmark is seen: flagged); the best (x, y) gives
TileNumber = (y // step) * row_steps + x // step + 1, and the lookup layer
gives its position."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class TileMatch:
    tile: int          # 1-based tile number
    score: float       # NCC
    whole_map: bool    # no tile shares a landmark with the query: the whole mosaic was searched


def thesis_match(tilemap, view, seen):
    """The tile of one query's generated view ``view`` that saw landmarks ``seen``."""
    step, rs = int(tilemap.info["step"]), int(tilemap.info["row_steps"])
    img = tilemap.mosaic.astype(np.float32)
    r = cv2.matchTemplate(img, view.astype(np.float32), cv2.TM_CCORR_NORMED)
    ys, xs = np.mgrid[0:r.shape[0], 0:r.shape[1]]
    number = (ys // step) * rs + xs // step + 1
    valid = number <= tilemap.count
    tile_set = [i + 1 for i, lms in enumerate(tilemap.landmarks) if lms & set(seen)]
    if tile_set:
        valid &= np.isin(number, tile_set)
    r = np.where(valid, r, -np.inf)
    y, x = np.unravel_index(int(np.argmax(r)), r.shape)
    return TileMatch(tile=int((y // step) * rs + x // step + 1), score=float(r[y, x]), whole_map=not tile_set)
