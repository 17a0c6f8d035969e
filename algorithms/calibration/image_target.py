"""The target in a camera image: the darkest convex quadrilateral (Otsu +
contours + approxPolyDP); each side refined to sub-pixel by the 50 % grey-level
crossing along its normal, a line fitted per side, the corners their
intersections."""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from ..progress import UserError
from .corners import clockwise_from_top_left


@dataclass
class ImageTarget:
    corners: np.ndarray        # (4, 2) TL, TR, BR, BL, pixels
    contrast: float            # outside − inside grey level
    n_edge: int
    line_rms_px: float


def detect_target_image(image, min_area_px: float = 60.0) -> ImageTarget:
    """Find the black square in a camera image and its corners to sub-pixel."""
    img = np.asarray(image)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    grey = grey.astype(np.float32)
    _, binary = cv2.threshold(grey.astype(np.uint8), 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    best = None
    for cnt in contours:
        area = cv2.contourArea(cnt)
        if area < min_area_px:
            continue
        quad = cv2.approxPolyDP(cnt, 0.04 * cv2.arcLength(cnt, True), True)
        if len(quad) != 4 or not cv2.isContourConvex(quad):
            continue
        mask = np.zeros(grey.shape, np.uint8)
        cv2.drawContours(mask, [quad], -1, 255, -1)
        ring = cv2.dilate(mask, np.ones((7, 7), np.uint8)) & ~cv2.dilate(mask, np.ones((3, 3), np.uint8))
        inner = cv2.erode(mask, np.ones((5, 5), np.uint8))
        if inner.sum() == 0 or ring.sum() == 0:
            continue
        contrast = float(np.median(grey[ring > 0]) - np.median(grey[inner > 0]))
        sides = np.linalg.norm(np.roll(quad[:, 0], -1, axis=0) - quad[:, 0], axis=1)
        squareness = sides.min() / sides.max()
        dark_level = float(np.median(grey[inner > 0]))
        h_img, w_img = grey.shape
        touches = (quad[:, 0, 0].min() <= 1 or quad[:, 0, 1].min() <= 1
                   or quad[:, 0, 0].max() >= w_img - 2 or quad[:, 0, 1].max() >= h_img - 2)
        # black: much darker than its border (a grey patch is not the target)
        if contrast < 30 or dark_level > 0.5 * (dark_level + contrast) or squareness < 0.3 or touches:
            continue
        score = contrast * math.sqrt(area)
        if best is None or score > best[0]:
            best = (score, quad[:, 0].astype(np.float64), float(np.median(grey[inner > 0])),
                    float(np.median(grey[ring > 0])), contrast)
    if best is None:
        raise UserError("No black square found in the camera image (no dark convex quadrilateral "
                        "with a lighter border). Is the target in view and lit?")
    _, quad, dark, bright, contrast = best
    quad = quad[clockwise_from_top_left(quad)]
    centre = quad.mean(axis=0)
    lines, n_edge, res = [], 0, []
    side_px = float(np.min(np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)))
    reach = float(np.clip(0.12 * side_px, 1.5, 3.0))   # stay on the board's white border
    for i in range(4):
        p, q = quad[i], quad[(i + 1) % 4]
        length = np.linalg.norm(q - p)
        tdir = (q - p) / length
        nrm = np.array([-tdir[1], tdir[0]])
        if nrm @ (p - centre) < 0:
            nrm = -nrm                                     # outward
        ts = np.linspace(0.12, 0.88, max(int(length * 0.76), 4))
        step = 0.05
        offs = np.arange(-reach, reach + 1e-9, step)
        base = p[None, :] + ts[:, None] * (q - p)[None, :]
        sample = base[:, None, :] + offs[None, :, None] * nrm[None, None, :]
        prof = map_coordinates(grey, [sample[..., 1].ravel(), sample[..., 0].ravel()], order=1,
                               mode="nearest").reshape(sample.shape[:2])
        # The edge from the area under the profile: with levels D inside and B
        # outside, the border is at -reach + integral of (B - I) / (B - D).
        # Unlike a 50 % crossing of interpolated pixels (biased by up to
        # ~0.08 px), this is exact for area-sampled edges.
        inner, outer = offs < -0.5, offs > 0.5
        d_lvl = np.percentile(prof[:, inner], 10, axis=1)
        b_lvl = np.percentile(prof[:, outer], 90, axis=1)   # the white border, not what lies beyond
        good = (b_lvl - d_lvl) > 0.5 * contrast
        frac = np.clip((b_lvl[:, None] - prof) / np.maximum(b_lvl - d_lvl, 1e-6)[:, None], 0.0, 1.0)
        # integrate only between the last fully dark and the first fully white sample
        span = np.maximum(b_lvl - d_lvl, 1e-6)[:, None]
        white = (prof >= b_lvl[:, None] - 0.03 * span) & (offs[None, :] > -0.5)
        first_white = np.where(white.any(axis=1), white.argmax(axis=1), len(offs) - 1)
        blackm = (prof <= d_lvl[:, None] + 0.03 * span) & (offs[None, :] < 0.5)
        last_black = len(offs) - 1 - np.where(blackm.any(axis=1), blackm[:, ::-1].argmax(axis=1), len(offs) - 1)
        idx = np.arange(len(offs))[None, :]
        frac = np.where(idx > first_white[:, None], 0.0, np.where(idx < last_black[:, None], 1.0, frac))
        edge_off = -reach + np.trapz(frac, dx=step, axis=1)
        pts = list((base + edge_off[:, None] * nrm[None, :])[good])
        if len(pts) < 3:
            raise UserError("The square's sides are too short or blurred in the image to refine.")
        pts = np.array(pts)
        n_edge += len(pts)
        c = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - c)
        normal = vt[-1]
        res.append((pts - c) @ normal)
        lines.append((normal, float(normal @ c)))
    corners = []
    for i in range(4):
        (n1, d1), (n2, d2) = lines[(i - 1) % 4], lines[i]
        corners.append(np.linalg.solve(np.stack([n1, n2]), np.array([d1, d2])))
    rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2)))
    return ImageTarget(corners=np.array(corners), contrast=contrast, n_edge=n_edge, line_rms_px=rms)
