"""Orthophoto degradations the street view can correct (training
augmentation and the occluded-orthophoto ablation): cloud and shadow blobs
that hide what lies under them, as on a real satellite mosaic."""
import numpy as np


def occlude(rgb, rng, count=(1, 4), radius=(6, 30)):
    """rgb uint8 (3, H, W) -> a copy with ``count`` elliptical blobs of clouds
    (flat bright grey) or deep shadow (x0.25); radius in cells."""
    out = rgb.copy()
    _, h, w = out.shape
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(count[0], count[1] + 1))):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(*radius), rng.uniform(*radius)
        m = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1
        if rng.random() < 0.5:
            out[:, m] = np.clip(rng.normal(225, 6, (3, int(m.sum()))), 0, 255).astype(np.uint8)
        else:
            out[:, m] = (out[:, m] * 0.25).astype(np.uint8)
    return out


def hide_where_seen(rgb, seen, rng, grow_cells=(2, 10)):
    """rgb uint8 (3, H, W) -> a copy whose pixels near the street view's coverage
    ``seen`` (bool (H, W)) are under one cloud or shadow, so that only the street
    view tells what lies there (training: the street branch must carry the
    prediction; the satellite-only prior cannot)."""
    import cv2
    g = int(rng.integers(grow_cells[0], grow_cells[1] + 1))
    mask = cv2.dilate(seen.astype(np.uint8), np.ones((2 * g + 1, 2 * g + 1), np.uint8)) > 0
    out = rgb.copy()
    if rng.random() < 0.5:
        out[:, mask] = np.clip(rng.normal(225, 6, (3, int(mask.sum()))), 0, 255).astype(np.uint8)
    else:
        out[:, mask] = (out[:, mask] * rng.uniform(0.15, 0.35)).astype(np.uint8)
    return out, mask
