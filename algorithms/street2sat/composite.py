"""The generated map: every tile's north-up view pasted at its ground square
into one georeferenced raster (COMPOSITE_RES m/px, overlaps averaged). The
improved method slides a query's north-up view over it (normalised
cross-correlation, FFT inside OpenCV's matchTemplate), so a query is not
limited to the squares single mapping frames happened to look at (corners,
where a run in the other direction looked down the other street). Written as
``generated_map.tif`` (RGB + coverage band) in the tile folder."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import rasterio
from rasterio.transform import from_origin

from ..atomic import atomic_path
from .views import disc_mask

COMPOSITE_RES = 1.0     # m / px
MARGIN_M = 40.0
MIN_COVERAGE = 0.6      # share of a template window that must be mapped


def inner_px(view_px, view_res):
    """Side (composite px) of the axis-aligned square that a rotated view always covers."""
    side_m = view_px * view_res / np.sqrt(2.0)
    return int(np.floor(side_m / COMPOSITE_RES)) - 1


@dataclass
class Composite:
    rgb: np.ndarray        # (H, W, 3) float32
    coverage: np.ndarray   # (H, W) float32 summed weights
    x0: float              # world x of the left edge
    y1: float              # world y of the top edge
    res: float = COMPOSITE_RES
    template_px: int = 0
    valid: np.ndarray = None   # (H-t+1, W-t+1) bool: window mapped enough

    def prepare(self, template_px):
        self.template_px = template_px
        cov = (self.coverage > 0.05).astype(np.float32)
        share = cv2.boxFilter(cov, -1, (template_px, template_px), normalize=True,
                              anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        self.valid = share[:cov.shape[0] - template_px + 1, :cov.shape[1] - template_px + 1] >= MIN_COVERAGE
        return self

    def window_centre(self, row, col):
        """World x, y of the centre of the template window whose top-left is (row, col)."""
        t = self.template_px
        return self.x0 + (col + t / 2.0) * self.res, self.y1 - (row + t / 2.0) * self.res


def build_composite(views_north, fx, fy, view_res):
    px = views_north.shape[1]
    n_px = int(round(px * view_res / COMPOSITE_RES))
    x0 = float(np.floor(np.min(fx) - MARGIN_M))
    y1 = float(np.ceil(np.max(fy) + MARGIN_M))
    w = int(np.ceil((np.max(fx) + MARGIN_M - x0) / COMPOSITE_RES))
    h = int(np.ceil((y1 - np.min(fy) + MARGIN_M) / COMPOSITE_RES))
    acc = np.zeros((h, w, 3), np.float32)
    cnt = np.zeros((h, w), np.float32)
    weight = disc_mask(n_px, margin=1.0).astype(np.float32)
    for v, cx, cy in zip(views_north, fx, fy):
        small = cv2.resize(v, (n_px, n_px), interpolation=cv2.INTER_AREA).astype(np.float32)
        c0 = int(round((cx - x0) / COMPOSITE_RES - n_px / 2.0))
        r0 = int(round((y1 - cy) / COMPOSITE_RES - n_px / 2.0))
        acc[r0:r0 + n_px, c0:c0 + n_px] += small * weight[..., None]
        cnt[r0:r0 + n_px, c0:c0 + n_px] += weight
    rgb = acc / np.maximum(cnt, 1e-6)[..., None]
    return Composite(rgb, cnt, x0, y1)


def write_map_raster(path, data, epsg, x0, y1, res, descriptions):
    """A north-up georeferenced map (bands, rows, cols) as a GeoTIFF, written
    atomically (the generated map, the ground map)."""
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", width=data.shape[2], height=data.shape[1], count=len(data),
                           dtype=data.dtype.name, crs=f"EPSG:{epsg}", compress="deflate",
                           transform=from_origin(x0, y1, res, res)) as ds:
            ds.write(data)
            for band, text in descriptions.items():
                ds.set_band_description(band, text)


def read_map_raster(path):
    """(data (bands, rows, cols), x0, y1, res) of a map written by ``write_map_raster``."""
    with rasterio.open(path) as ds:
        data = ds.read()
        t = ds.transform
    return data, float(t.c), float(t.f), float(t.a)


def write_composite(path, comp, epsg):
    data = np.concatenate([np.clip(comp.rgb, 0, 255).astype(np.uint8).transpose(2, 0, 1),
                           np.clip(comp.coverage * 10, 0, 255).astype(np.uint8)[None]])
    write_map_raster(path, data, epsg, comp.x0, comp.y1, comp.res, {4: "coverage (summed tile weights x 10)"})


def read_composite(path):
    data, x0, y1, res = read_map_raster(path)
    return Composite(data[:3].transpose(1, 2, 0).astype(np.float32), data[3].astype(np.float32) / 10.0, x0, y1, res)


def match(comp, templates, top_k=20, nms_px=3):
    """NCC (TM_CCOEFF_NORMED) of each (t, t, 3) template over the composite; the
    best ``top_k`` local maxima over all templates: arrays (score, template index, x, y)."""
    def scores():
        for t in templates:
            r = cv2.matchTemplate(comp.rgb, np.ascontiguousarray(t, dtype=np.float32), cv2.TM_CCOEFF_NORMED)
            yield np.where(comp.valid & np.isfinite(r), r, -1.0)
    best, arg = best_of(scores())
    rows, cols, fr, fc = peaks(best, top_k, nms_px)
    x, y = comp.window_centre(fr, fc)
    return best[rows, cols], arg[rows, cols], np.asarray(x), np.asarray(y)


def best_of(score_maps):
    """Per-pixel maximum over score maps of one shape (None entries skipped) and
    the index of the map that gave it; (None, None) when there is none."""
    best, arg = None, None
    for k, r in enumerate(score_maps):
        if r is None:
            continue
        if best is None:
            best, arg = r, np.full(r.shape, k, np.int16)
        else:
            better = r > best
            best = np.where(better, r, best)
            arg[better] = k
    return best, arg


def peaks(score, top_k, nms_px=3):
    """The best ``top_k`` local maxima (> -1) of a score map: integer rows, cols and
    their sub-pixel positions (a parabola through each peak's neighbours)."""
    keep = (score >= cv2.dilate(score, np.ones((2 * nms_px + 1, 2 * nms_px + 1), np.uint8))) & (score > -1)
    rows, cols = np.nonzero(keep)
    order = np.argsort(-score[rows, cols])[:top_k]
    rows, cols = rows[order], cols[order]
    fr, fc = rows.astype(float), cols.astype(float)
    h, w = score.shape
    for i, (r, c) in enumerate(zip(rows, cols)):
        if 0 < r < h - 1:
            a, b, d = score[r - 1, c], score[r, c], score[r + 1, c]
            den = a - 2 * b + d
            fr[i] += 0.5 * (a - d) / den if den < 0 else 0.0
        if 0 < c < w - 1:
            a, b, d = score[r, c - 1], score[r, c], score[r, c + 1]
            den = a - 2 * b + d
            fc[i] += 0.5 * (a - d) / den if den < 0 else 0.0
    return rows, cols, fr, fc


def match_windows(comp, templates, cx, cy, radius_m, top_k=20):
    """``match`` restricted to windows of +-radius_m around world points (cx, cy)."""
    t = comp.template_px
    out = []
    r = int(np.ceil(radius_m / comp.res))
    h, w = comp.valid.shape
    for x, y in zip(cx, cy):
        c = int(round((x - comp.x0) / comp.res - t / 2.0))
        rr = int(round((comp.y1 - y) / comp.res - t / 2.0))
        r0, r1, c0, c1 = max(rr - r, 0), min(rr + r + 1, h), max(c - r, 0), min(c + r + 1, w)
        if r1 <= r0 or c1 <= c0:
            continue
        sub = Composite(comp.rgb[r0:r1 + t - 1, c0:c1 + t - 1], comp.coverage[r0:r1 + t - 1, c0:c1 + t - 1],
                        comp.x0 + c0 * comp.res, comp.y1 - r0 * comp.res, comp.res, t, comp.valid[r0:r1, c0:c1])
        out.append(match(sub, templates, top_k=top_k))
    if not out:
        return np.zeros(0), np.zeros(0, int), np.zeros(0), np.zeros(0)
    s, k, x, y = (np.concatenate(v) for v in zip(*out))
    order = np.argsort(-s)[:top_k]
    return s[order], k[order], x[order], y[order]
