"""The thesis's alignment and similarity of a generated map against a reference
image (METHOD.md §6 item 7), with OpenCV and scikit-image:

ORB keypoints -> brute-force Hamming matching with Lowe's ratio test (τ) ->
RANSAC homography -> warp -> ECC refinement (``cv2.findTransformECC``,
sub-pixel) -> SSIM on grayscale (``skimage.metrics.structural_similarity``,
Gaussian window σ = 1.5, K1 = 0.01, K2 = 0.03) with its SSIM map. ``align``
runs the thesis's grid search over N_ORB 500–2000, τ 0.6–0.8 and the RANSAC
threshold 1–5 px and keeps the homography with the best SSIM (the identity is
always a candidate, so a map that is already aligned is never made worse).

Class rasters become grayscale through ``class_gray`` (one well-separated grey
level per class code; nodata -> 0 and masked). Homographies map *moving*
(generated) pixel coordinates to *fixed* (reference) pixel coordinates (x =
column, y = row), at full resolution, whatever scale the search ran at.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..progress import SILENT, Progress
from ..classes import NODATA

N_ORB_GRID = (500, 1000, 1500, 2000)
RATIO_GRID = (0.6, 0.7, 0.75, 0.8)
RANSAC_GRID = (1.0, 2.0, 3.0, 4.0, 5.0)
# grey level of each class code for alignment and SSIM: well apart, so every
# class boundary is an edge ORB and ECC can use
GRAY_LEVELS = {0: 0.50, 1: 0.15, 2: 0.85, 3: 0.35, 4: 0.65, 5: 1.00}


def class_gray(classes, nodata=NODATA):
    """Class raster -> (float32 grey image in 0..1, bool valid mask)."""
    lut = np.full(256, 0.5, np.float32)
    for code, v in GRAY_LEVELS.items():
        lut[code] = v
    lut[nodata] = 0.0
    classes = np.asarray(classes)
    return lut[classes], classes != nodata


def ssim(fixed, moving, mask=None):
    """SSIM of two grey images in 0..1 (the thesis's settings) -> (score, map).
    ``score`` is the mean of the map over ``mask`` (all pixels when None)."""
    from skimage.metrics import structural_similarity
    score, smap = structural_similarity(
        np.asarray(fixed, np.float64), np.asarray(moving, np.float64), data_range=1.0,
        gaussian_weights=True, sigma=1.5, use_sample_covariance=False, K1=0.01, K2=0.03,
        full=True)
    if mask is not None:
        score = float(smap[mask].mean()) if mask.any() else float("nan")
    return float(score), smap.astype(np.float32)


def ssim_fast(fixed, moving, mask=None):
    """The same SSIM as ``ssim`` (Gaussian σ = 1.5, 11-px window, reflect
    border, K1 = 0.01, K2 = 0.03, population covariance) computed with
    OpenCV in float32: ~10x faster than scikit-image, used to score the grid
    search's many candidates; the reported SSIM and map come from ``ssim``.
    Hand-written because no library offers a fast SSIM; a test checks it
    against scikit-image."""
    import cv2
    x = np.asarray(fixed, np.float32)
    y = np.asarray(moving, np.float32)

    def g(a):
        return cv2.GaussianBlur(a, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    ux, uy = g(x), g(y)
    vx = g(x * x) - ux * ux
    vy = g(y * y) - uy * uy
    vxy = g(x * y) - ux * uy
    smap = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    if mask is not None:
        return (float(smap[mask].mean()) if mask.any() else float("nan")), smap
    return float(smap.mean()), smap


def warp(image, H, shape, nearest=False, border=0.0):
    """Warp ``image`` (moving) onto the fixed grid of ``shape`` with H."""
    import cv2
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpPerspective(image, np.asarray(H, np.float64), (shape[1], shape[0]), flags=flags,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=border)


def _u8(gray):
    return np.clip(np.asarray(gray) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def orb_matches(moving_u8, fixed_u8, n_orb):
    """ORB on both images and the two nearest Hamming neighbours of every
    moving descriptor: (kp_moving, kp_fixed, knn matches)."""
    import cv2
    orb = cv2.ORB_create(nfeatures=int(n_orb))
    kp1, d1 = orb.detectAndCompute(moving_u8, None)
    kp2, d2 = orb.detectAndCompute(fixed_u8, None)
    if d1 is None or d2 is None or len(kp1) < 2 or len(kp2) < 2:
        return kp1, kp2, []
    bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False)
    return kp1, kp2, bf.knnMatch(d1, d2, k=2)


def ratio_homography(kp1, kp2, knn, ratio, ransac_px):
    """Lowe ratio test then a RANSAC homography: (H or None, n_good, n_inliers)."""
    import cv2
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < 4:
        return None, len(good), 0
    src = np.float32([kp1[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
    dst = np.float32([kp2[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
    H, inl = cv2.findHomography(src, dst, cv2.RANSAC, float(ransac_px))
    if H is None or not np.all(np.isfinite(H)):
        return None, len(good), 0
    return H, len(good), int(inl.sum()) if inl is not None else 0


def ecc_refine(moving, fixed, H_init, motion="homography", iterations=100, eps=1e-6,
               mask=None, gauss=5):
    """ECC refinement of H (moving -> fixed); returns (H, correlation) or
    (H_init, None) when ECC does not converge."""
    import cv2
    mtype = {"homography": cv2.MOTION_HOMOGRAPHY, "affine": cv2.MOTION_AFFINE,
             "euclidean": cv2.MOTION_EUCLIDEAN, "translation": cv2.MOTION_TRANSLATION}[motion]
    inv = np.linalg.inv(np.asarray(H_init, np.float64))    # ECC warps fixed coords -> moving
    inv /= inv[2, 2]
    w = inv.astype(np.float32) if mtype == cv2.MOTION_HOMOGRAPHY else inv[:2].astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iterations), float(eps))
    m = None if mask is None else mask.astype(np.uint8)
    try:
        cc, w = cv2.findTransformECC(np.asarray(fixed, np.float32), np.asarray(moving, np.float32),
                                     w, mtype, criteria, m, gauss)
    except cv2.error:
        return np.asarray(H_init, np.float64), None
    W = np.eye(3)
    W[:w.shape[0]] = w
    H = np.linalg.inv(W)
    return H / H[2, 2], float(cc)


@dataclass
class AlignResult:
    H: np.ndarray                     # moving -> fixed, full-resolution pixels
    ssim_before: float                # identity
    ssim_after: float                 # at the search scale, after ECC
    best: dict                        # n_orb, ratio, ransac_px, good, inliers ("identity" if none)
    ecc_correlation: float | None
    scale: float                      # search scale (1: full resolution)
    grid: list = field(default_factory=list)   # one dict per combination tried


def _scaled(img, s, nearest=False):
    import cv2
    if s == 1.0:
        return img
    h, w = img.shape
    return cv2.resize(img, (max(1, int(round(w * s))), max(1, int(round(h * s)))),
                      interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def align(moving_gray, fixed_gray, moving_mask=None, fixed_mask=None, n_orb_grid=N_ORB_GRID,
          ratio_grid=RATIO_GRID, ransac_grid=RANSAC_GRID, ecc=True, ecc_motion="homography",
          max_side=512, ecc_full_max_side=3072, progress: Progress = SILENT) -> AlignResult:
    """Align ``moving_gray`` to ``fixed_gray`` (same-size grey images in 0..1)
    by the thesis's grid search, then ECC. Returns an AlignResult."""
    h, w = fixed_gray.shape
    s = min(1.0, float(max_side) / max(h, w))
    mv = _scaled(np.asarray(moving_gray, np.float32), s)
    fx = _scaled(np.asarray(fixed_gray, np.float32), s)
    mm = np.ones(mv.shape, bool) if moving_mask is None else _scaled(moving_mask.astype(np.uint8), s, True) > 0
    fm = np.ones(fx.shape, bool) if fixed_mask is None else _scaled(fixed_mask.astype(np.uint8), s, True) > 0
    mv_u8, fx_u8 = _u8(mv), _u8(fx)

    def score(Hs):
        wm = warp(mv, Hs, fx.shape)
        wmask = warp(mm.astype(np.uint8), Hs, fx.shape, nearest=True) > 0
        return ssim_fast(fx, wm, wmask & fm)[0]

    base = score(np.eye(3))
    best_H, best_s = np.eye(3), base
    best = dict(n_orb=None, ratio=None, ransac_px=None, good=0, inliers=0, method="identity")
    grid, seen = [], {}
    n_steps = len(n_orb_grid) * len(ratio_grid) * len(ransac_grid)
    k = 0
    for n in n_orb_grid:
        kp1, kp2, knn = orb_matches(mv_u8, fx_u8, n)
        for tau in ratio_grid:
            for thr in ransac_grid:
                k += 1
                progress.sub(0.0, 0.8)(k / n_steps, "alignment grid search")
                Hs, n_good, n_inl = ratio_homography(kp1, kp2, knn, tau, thr)
                row = dict(n_orb=n, ratio=tau, ransac_px=thr, good=n_good, inliers=n_inl,
                           ssim=float("nan"))
                if Hs is not None:
                    key = tuple(np.round(Hs.ravel(), 4))
                    if key not in seen:
                        seen[key] = score(Hs)
                    row["ssim"] = seen[key]
                    if row["ssim"] > best_s:
                        best_s, best_H = row["ssim"], Hs
                        best = dict(n_orb=n, ratio=tau, ransac_px=thr, good=n_good,
                                    inliers=n_inl, method="orb+ransac")
                grid.append(row)
    cc = None
    ecc_used = False
    if ecc:
        progress(0.85, "ECC refinement")
        He, cc = ecc_refine(mv, fx, best_H, motion=ecc_motion, mask=fm)
        if cc is not None:
            se = score(He)
            if se >= best_s:
                ecc_used = True
                best_s, best_H = se, He
                best = dict(best, method=best["method"] + "+ecc")
    S = np.diag([s, s, 1.0])
    H_full = np.linalg.inv(S) @ best_H @ S
    if ecc_used and s < 1.0 and max(h, w) <= ecc_full_max_side:
        # sub-pixel at full resolution, from the search-scale result
        progress(0.92, "ECC refinement at full resolution")
        fmask = None if fixed_mask is None else fixed_mask
        Hf, ccf = ecc_refine(np.asarray(moving_gray, np.float32), np.asarray(fixed_gray, np.float32),
                             H_full, motion=ecc_motion, mask=fmask, iterations=30)
        if ccf is not None:
            H_full, cc = Hf, ccf
    progress(1.0, "aligned")
    return AlignResult(H=H_full / H_full[2, 2], ssim_before=base, ssim_after=best_s, best=best,
                       ecc_correlation=cc, scale=s, grid=grid)
