"""Corner order shared by both sensors' target detection: TL, TR, BR, BL."""
from __future__ import annotations

import numpy as np


def clockwise_from_top_left(uv):
    """Indices ordering 4 points clockwise on screen (v down), starting at the
    top-left one (smallest u + v)."""
    c = uv.mean(axis=0)
    ang = np.arctan2(uv[:, 1] - c[1], uv[:, 0] - c[0])
    order = np.argsort(ang)                      # increasing angle with v down = clockwise
    start = int(np.argmin((uv[order, 0] + uv[order, 1])))
    return np.roll(order, -start)
