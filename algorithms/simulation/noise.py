"""Smooth seeded noise fields for the simulated world's textures and relief."""
from __future__ import annotations

import math

import cv2
import numpy as np


def value_noise(rng, shape, scale_cells, octaves=3, persistence=0.5):
    """Smooth fractal noise, roughly N(0, 1): bicubic upsampling of small
    random grids (cheap and vectorised; no per-cell loops)."""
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
