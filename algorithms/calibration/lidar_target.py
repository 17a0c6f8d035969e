"""The target in a LiDAR scan: the low-reflectivity blob of the organised
scan (connected components on the range image, cropped by range/azimuth to
the blob); its plane fitted with RANSAC (skimage.measure.ransac) and least
squares over the square and the board around it; every pair of adjacent rays
that straddles the square's border gives an edge sample (the mid-point of
both rays' intersections with the plane); a square of the known side is
fitted to those samples (scipy least_squares) -> 4 corners."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from skimage.measure import ransac

from ..progress import UserError
from .corners import clockwise_from_top_left


class PlaneModel:
    """A plane n·x = d for skimage.measure.ransac (estimate / residuals)."""

    def __init__(self):
        self.params = None

    def estimate(self, data):
        c = data.mean(axis=0)
        _, _, vt = np.linalg.svd(data - c, full_matrices=False)
        n = vt[-1]
        self.params = (n, float(n @ c))
        return True

    def residuals(self, data):
        n, d = self.params
        return np.abs(data @ n - d)


@dataclass
class LidarTarget:
    corners: np.ndarray        # (4, 3) TL, TR, BR, BL (as seen from the sensor), metres
    normal: np.ndarray         # unit normal, pointing to the sensor
    offset: float              # n·x = offset
    plane_rms_m: float
    n_square: int              # returns on the square
    n_edge: int                # edge samples used in the square fit
    edge_rms_m: float          # RMS distance of edge samples to the fitted square
    centre: np.ndarray = field(default=None)
    border_in: np.ndarray = field(default=None)    # (N, 3) inner ray of each straddling pair, on the plane
    border_out: np.ndarray = field(default=None)   # (N, 3) its outer neighbour, on the plane


def _plane_axes(n):
    up = np.array([0.0, 0.0, 1.0])
    ev = up - (up @ n) * n
    if np.linalg.norm(ev) < 1e-6:
        ev = np.array([1.0, 0.0, 0.0]) - n[0] * n
    ev /= np.linalg.norm(ev)
    eu = np.cross(ev, n)   # with n towards the sensor: eu points to the sensor's right? fixed below
    return eu / np.linalg.norm(eu), ev


def detect_target_lidar(xyz, reflectivity, side_m: float, dark_max: float | None = None,
                        min_points: int = 12) -> LidarTarget:
    """Find the black square in an organised scan ``xyz`` (H, W, 3) with its
    ``reflectivity`` (H, W); returns its corners in the LiDAR frame."""
    xyz = np.asarray(xyz, dtype=np.float64)
    refl = np.asarray(reflectivity, dtype=np.float64)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or refl.shape != xyz.shape[:2]:
        raise UserError("The LiDAR scan must be organised (beams x columns) with reflectivity.")
    rng = np.linalg.norm(xyz, axis=2)
    valid = np.isfinite(rng) & (rng > 0.3)
    if valid.sum() < 100:
        raise UserError("The LiDAR scan has almost no returns.")
    rng = np.where(valid, rng, 0.0)
    if dark_max is None:
        dark_max = max(0.3 * float(np.median(refl[valid])), 8.0)
    dark = valid & (refl <= dark_max)
    n_lab, lab = cv2.connectedComponents(dark.astype(np.uint8), connectivity=8)
    best = None
    for k in range(1, n_lab):
        m = lab == k
        if m.sum() < min_points:
            continue
        pts = xyz[m]
        c = pts.mean(axis=0)
        _, s, vt = np.linalg.svd(pts - c, full_matrices=False)
        plane_rms = s[-1] / math.sqrt(len(pts))
        extent = np.ptp((pts - c) @ vt[:2].T, axis=0)
        # a flat blob about the size of the square (sampling shrinks it a little)
        if plane_rms > 0.03 or not (0.5 * side_m <= extent.max() <= 1.6 * side_m * math.sqrt(2)):
            continue
        score = m.sum()
        if best is None or score > best[0]:
            best = (score, m)
    if best is None:
        raise UserError(f"No black square of side {side_m} m found in the LiDAR scan (no flat "
                        f"low-reflectivity blob of that size; reflectivity threshold {dark_max:.0f}). "
                        "Is the target in the LiDAR's view and closer than the background?")
    sq = best[1]
    # crop by range/azimuth: the blob's rows/columns plus a margin
    rows, cols = np.nonzero(sq)
    r0, r1 = max(rows.min() - 6, 0), min(rows.max() + 7, xyz.shape[0])
    span = cols.max() - cols.min()
    c0, c1 = max(cols.min() - span // 2 - 3, 0), min(cols.max() + span // 2 + 4, xyz.shape[1])
    win = np.zeros_like(valid)
    win[r0:r1, c0:c1] = True
    sq_pts = xyz[sq]
    model0 = PlaneModel()
    model0.estimate(sq_pts)
    n0, d0 = model0.params
    near = win & valid & (np.abs(np.einsum("ijk,k->ij", np.nan_to_num(xyz), n0) - d0) < 0.05)
    cand = xyz[near]
    if len(cand) >= 3 * min_points:
        model, inl = ransac(cand, PlaneModel, min_samples=3, residual_threshold=0.01,
                            max_trials=200, random_state=0)
        on_plane_pts = cand[inl]
    else:
        on_plane_pts = sq_pts
    model = PlaneModel()
    model.estimate(on_plane_pts)
    n, d = model.params
    if d < 0:  # normal towards the sensor (the origin): n·x = d < 0 means origin on +n side
        n, d = -n, -d
    n, d = -n, -d                                 # now n points from the plane to the sensor
    plane_rms = float(np.sqrt(np.mean((on_plane_pts @ n - d) ** 2)))
    on_plane = valid & win & (np.abs(np.einsum("ijk,k->ij", np.nan_to_num(xyz), n) - d) < max(4 * plane_rms, 0.02))
    inside = sq & on_plane

    # rays of every cell, intersected with the plane
    with np.errstate(invalid="ignore", divide="ignore"):
        dirs = np.nan_to_num(xyz) / np.where(rng > 0, rng, 1.0)[..., None]
        s = d / np.einsum("ijk,k->ij", dirs, n)
        hitp = dirs * np.nan_to_num(s, nan=0.0, posinf=0.0, neginf=0.0)[..., None]
    usable = valid & win & np.isfinite(s) & (s > 0)
    pairs_in, pairs_out = [], []
    for a, b in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                 ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        ia, ib = inside[a], inside[b]
        straddle = (ia != ib) & usable[a] & usable[b]
        pa, pb = hitp[a][straddle], hitp[b][straddle]
        a_in = ia[straddle][:, None]
        pairs_in.append(np.where(a_in, pa, pb))
        pairs_out.append(np.where(a_in, pb, pa))
    p_in, p_out = np.concatenate(pairs_in), np.concatenate(pairs_out)
    if len(p_in) < 8:
        raise UserError("The square's border is seen by too few LiDAR rays to fit it.")
    eu, ev = _plane_axes(n)
    origin = n * d
    basis = np.stack([eu, ev])
    q_in, q_out = (p_in - origin) @ basis.T, (p_out - origin) @ basis.T
    q_mid = 0.5 * (q_in + q_out)
    in2 = (xyz[inside] - origin) @ basis.T
    rect = cv2.minAreaRect(in2.astype(np.float32))
    theta0 = math.radians(rect[2])
    c_init = np.asarray(rect[0], dtype=np.float64)
    half = side_m / 2

    def linf(p, q):
        cu, cv_, th = p
        ct, st = math.cos(th), math.sin(th)
        q = q - (cu, cv_)
        return np.maximum(np.abs(ct * q[:, 0] + st * q[:, 1]), np.abs(-st * q[:, 0] + ct * q[:, 1])) - half

    def resid_mid(p):
        return linf(p, q_mid)

    # Each straddling ray pair brackets the border: the inner ray inside, the
    # outer one outside. Fitting the mid-points first, then the brackets as
    # dead-zone constraints (zero cost while the border lies between the two
    # rays) with a weak pull to the mid-points, narrows the border to where
    # the brackets of rows/columns of different phase overlap.
    def resid_bracket(p):
        return np.concatenate([np.maximum(linf(p, q_in), 0.0), np.maximum(-linf(p, q_out), 0.0),
                               0.05 * linf(p, q_mid)])

    best_fit = None
    for dth in (0.0, math.pi / 4):   # two starts: minAreaRect's angle is ambiguous by 90°
        fit = least_squares(resid_mid, x0=(c_init[0], c_init[1], theta0 + dth), loss="soft_l1",
                            f_scale=0.02)
        if best_fit is None or fit.cost < best_fit.cost:
            best_fit = fit
    fit = least_squares(resid_bracket, x0=best_fit.x, method="trf", x_scale=(0.01, 0.01, 0.01))
    cu, cv_, th = fit.x
    edge_rms = float(np.sqrt(np.mean(resid_mid(fit.x) ** 2)))
    edge_pts = p_in
    ct, st = math.cos(th), math.sin(th)
    ax_u = np.array([ct, st])
    ax_v = np.array([-st, ct])
    local = [(-1, 1), (1, 1), (1, -1), (-1, -1)]
    corners = np.array([origin + ((cu, cv_) + half * (i * ax_u + j * ax_v)) @ basis
                        for i, j in local])
    centre = origin + np.array([cu, cv_]) @ basis
    return LidarTarget(corners=order_corners_lidar(corners), normal=n, offset=float(d),
                       plane_rms_m=plane_rms, n_square=int(inside.sum()), n_edge=len(edge_pts),
                       edge_rms_m=edge_rms, centre=centre, border_in=p_in, border_out=p_out)


def order_corners_lidar(corners):
    """TL, TR, BR, BL as seen from the LiDAR (x forward, y left, z up)."""
    az = np.arctan2(corners[:, 1], corners[:, 0])
    el = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    return corners[clockwise_from_top_left(np.stack([-az, -el], axis=1))]
