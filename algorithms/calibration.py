"""Target-based LiDAR-camera calibration (METHOD.md §3), automatic.

The target is a black square of known side (on a white board or alone). For
each scene (one LiDAR scan + one camera image of the target):

* LiDAR: the square is the low-reflectivity blob of the organised scan
  (connected components on the range image, cropped by range/azimuth to the
  blob); its plane is fitted with RANSAC (skimage.measure.ransac) and least
  squares over the square and the board around it; every pair of adjacent
  rays that straddles the square's border gives an edge sample (the
  mid-point of both rays' intersections with the plane); a square of the
  known side is fitted to those samples (scipy least_squares) -> 4 corners.
* Image: the darkest convex quadrilateral (Otsu + contours + approxPolyDP);
  each side is refined to sub-pixel by the 50 % grey-level crossing along
  its normal, a line fitted per side, and the corners are their
  intersections.

The 3D corners and their pixels from all scenes go to OpenCV's
``solvePnPRansac`` and then ``solvePnPRefineLM``; the result is X_cam = R
X_lidar + t with the reprojection RMS in pixels. Correspondences can also
be given by hand (the thesis's way) as a CSV of x,y,z,u,v.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .progress import SILENT, UserError


def _cv2():
    import cv2
    return cv2


# ------------------------------------------------------------------ LiDAR side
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
    cv2 = _cv2()
    from scipy.optimize import least_squares
    from skimage.measure import ransac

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


def _clockwise_from_top_left(uv):
    """Indices ordering 4 points clockwise on screen (v down), starting at the
    top-left one (smallest u + v)."""
    c = uv.mean(axis=0)
    ang = np.arctan2(uv[:, 1] - c[1], uv[:, 0] - c[0])
    order = np.argsort(ang)                      # increasing angle with v down = clockwise
    start = int(np.argmin((uv[order, 0] + uv[order, 1])))
    return np.roll(order, -start)


def order_corners_lidar(corners):
    """TL, TR, BR, BL as seen from the LiDAR (x forward, y left, z up)."""
    az = np.arctan2(corners[:, 1], corners[:, 0])
    el = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    return corners[_clockwise_from_top_left(np.stack([-az, -el], axis=1))]


# ------------------------------------------------------------------ image side
@dataclass
class ImageTarget:
    corners: np.ndarray        # (4, 2) TL, TR, BR, BL, pixels
    contrast: float            # outside − inside grey level
    n_edge: int
    line_rms_px: float


def detect_target_image(image, min_area_px: float = 60.0) -> ImageTarget:
    """Find the black square in a camera image and its corners to sub-pixel."""
    cv2 = _cv2()
    from scipy.ndimage import map_coordinates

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
    level = 0.5 * (dark + bright)
    quad = quad[_clockwise_from_top_left(quad)]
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


# ------------------------------------------------------------------ solving
@dataclass
class CalibrationResult:
    R: np.ndarray              # X_cam = R X_lidar + t
    t: np.ndarray
    rms_px: float              # reprojection RMS over the inliers
    residuals_px: np.ndarray   # per correspondence
    inliers: np.ndarray        # bool per correspondence
    object_points: np.ndarray
    image_points: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    method: str = "automatic target detection + solvePnPRansac + solvePnPRefineLM"
    scenes: list = field(default_factory=list)   # per-scene detection summaries

    def as_dict(self) -> dict:
        rvec = _cv2().Rodrigues(self.R)[0].ravel()
        return {"convention": "X_cam = R X_lidar + t (metres)", "R": self.R.tolist(),
                "t": self.t.tolist(), "rvec": rvec.tolist(), "rms_px": self.rms_px,
                "n_points": int(len(self.object_points)), "n_inliers": int(self.inliers.sum()),
                "residuals_px": self.residuals_px.tolist(), "K": self.K.tolist(),
                "dist": self.dist.ravel().tolist(), "method": self.method,
                "object_points": self.object_points.tolist(),
                "image_points": self.image_points.tolist(), "scenes": self.scenes}


def solve_pnp(object_points, image_points, K, dist=None, ransac_px: float = 3.0) -> CalibrationResult:
    cv2 = _cv2()
    obj = np.ascontiguousarray(np.asarray(object_points, np.float64).reshape(-1, 3))
    img = np.ascontiguousarray(np.asarray(image_points, np.float64).reshape(-1, 2))
    K = np.asarray(K, np.float64)
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    if len(obj) < 6:
        raise UserError(f"Calibration needs at least 6 correspondences, got {len(obj)}.")
    ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, K, dist, reprojectionError=ransac_px,
                                             iterationsCount=500, confidence=0.999,
                                             flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inl is None or len(inl) < 6:
        raise UserError("solvePnPRansac found no consistent LiDAR-camera pose: check that the "
                        "correspondences belong together and the intrinsics are right.")
    mask = np.zeros(len(obj), bool)
    mask[inl.ravel()] = True
    rvec, tvec = cv2.solvePnPRefineLM(obj[mask], img[mask], K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    res = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
    R = cv2.Rodrigues(rvec)[0]
    return CalibrationResult(R=R, t=tvec.ravel(), rms_px=float(np.sqrt(np.mean(res[mask] ** 2))),
                             residuals_px=res, inliers=mask, object_points=obj, image_points=img,
                             K=K, dist=dist)


def refine_with_planes(result: CalibrationResult, lidar_targets, image_targets, side_m: float,
                       corner_weight: float = 0.05):
    """Joint refinement of (R, t) that uses what each sensor measures best.

    For a candidate pose, the camera rays through the sub-pixel image corners
    are intersected with the LiDAR-fitted target plane (plane fits are good to
    ~0.01°, LiDAR in-plane borders only to half a ray spacing). The resulting
    quadrilateral must (1) have sides of the known length and (2) contain the
    inner ray and exclude the outer ray of every LiDAR pair that straddles the
    square's border (dead-zone residuals, zero while satisfied). A weak term
    keeps the LiDAR-corner reprojection, so flat directions stay put. All
    scenes share the one pose, so the brackets of every target narrow it
    together. Hand-written: no library solves this mixed point/plane problem.
    """
    cv2 = _cv2()
    from scipy.optimize import least_squares

    K, dist = result.K, result.dist
    Kinv = np.linalg.inv(K)
    rays_cam = []
    for it in image_targets:
        und = cv2.undistortPoints(it.corners.reshape(-1, 1, 2).astype(np.float64), K, dist, P=K).reshape(-1, 2)
        rays_cam.append(np.c_[und, np.ones(4)] @ Kinv.T)
    rvec0 = cv2.Rodrigues(result.R)[0].ravel()
    x0 = np.r_[rvec0, result.t]
    obj, img = result.object_points, result.image_points

    def residuals(x):
        R = cv2.Rodrigues(x[:3])[0]
        t = x[3:]
        centre = -R.T @ t
        out = []
        for lt, rc in zip(lidar_targets, rays_cam):
            dirs = rc @ R                                    # rows: R^T ray
            lam = (lt.offset - lt.normal @ centre) / (dirs @ lt.normal)
            quad = centre + lam[:, None] * dirs              # (4, 3) on the plane, LiDAR frame
            sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
            out.append(sides - side_m)
            # signed distance to the convex quad: max over its edges (inside < 0)
            edge_dir = np.roll(quad, -1, axis=0) - quad
            normals = np.cross(edge_dir, lt.normal)
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            qc = quad.mean(axis=0)
            flip = np.sign(np.sum(normals * (quad - qc), axis=1))
            normals *= flip[:, None]                         # outward
            offs = np.sum(normals * quad, axis=1)
            sd_in = np.max(lt.border_in @ normals.T - offs, axis=1)
            sd_out = np.max(lt.border_out @ normals.T - offs, axis=1)
            out.append(np.maximum(sd_in, 0.0))
            out.append(np.maximum(-sd_out, 0.0))
        proj, _ = cv2.projectPoints(obj, x[:3], x[3:], K, dist)
        out.append(corner_weight * 0.003 * (proj.reshape(-1, 2) - img).ravel())  # px -> ~m at 0.003 m/px
        return np.concatenate(out)

    fit = least_squares(residuals, x0, method="trf", x_scale=np.r_[np.full(3, 1e-3), np.full(3, 1e-2)])
    R = cv2.Rodrigues(fit.x[:3])[0]
    t = fit.x[3:]
    proj, _ = cv2.projectPoints(obj, fit.x[:3], t, K, dist)
    res = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
    return CalibrationResult(R=R, t=t, rms_px=float(np.sqrt(np.mean(res[result.inliers] ** 2))),
                             residuals_px=res, inliers=result.inliers, object_points=obj,
                             image_points=img, K=K, dist=dist,
                             method=result.method + " + plane/border refinement", scenes=result.scenes)


def calibrate_from_scenes(scenes, K, dist=None, side_m: float = 0.8, refine: bool = True, progress=SILENT) -> CalibrationResult:
    """``scenes``: list of (xyz (H, W, 3), reflectivity (H, W), image). Detects
    the target in both sensors of every scene, then solves."""
    obj, img, summaries, lts, its = [], [], [], [], []
    for i, (xyz, refl, image) in enumerate(scenes):
        progress(i / max(len(scenes), 1), f"detecting the target in scene {i + 1}/{len(scenes)}")
        lt = detect_target_lidar(xyz, refl, side_m)
        it = detect_target_image(image)
        obj.append(lt.corners)
        img.append(it.corners)
        lts.append(lt)
        its.append(it)
        summaries.append({"scene": i, "lidar_plane_rms_m": lt.plane_rms_m, "lidar_square_returns": lt.n_square,
                          "lidar_edge_samples": lt.n_edge, "lidar_edge_rms_m": lt.edge_rms_m,
                          "image_contrast": it.contrast, "image_edge_samples": it.n_edge,
                          "image_line_rms_px": it.line_rms_px,
                          "corners_lidar": lt.corners.tolist(), "corners_px": it.corners.tolist()})
    obj, img = np.concatenate(obj), np.concatenate(img)
    result = solve_pnp(obj, img, K, dist)
    if result.rms_px > 2.0:  # corner order ambiguous (target rolled ~45°): try the other starts
        for shift in (1, 2, 3):
            alt = np.concatenate([np.roll(img[k:k + 4], -shift, axis=0) for k in range(0, len(img), 4)])
            try:
                cand = solve_pnp(obj, alt, K, dist)
            except UserError:
                continue
            if cand.rms_px < result.rms_px:
                result = cand
    result.scenes = summaries
    if refine and result.rms_px <= 2.0:
        # image corners in the order the solution used
        order_img = result.image_points
        for k, it in enumerate(its):
            it.corners = order_img[4 * k: 4 * k + 4]
        result = refine_with_planes(result, lts, its, side_m)
    progress(1.0, "calibration solved")
    return result


def read_correspondences(path):
    """CSV with columns x, y, z (LiDAR, m) and u, v (pixels)."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as err:
        raise UserError(f"Cannot read the correspondences {path}: {err}") from err
    need = ("x", "y", "z", "u", "v")
    if not rows or any(k not in rows[0] for k in need):
        raise UserError(f"{path} must be a CSV with the columns {', '.join(need)} (one 3D point ↔ pixel per row).")
    try:
        arr = np.array([[float(r[k]) for k in need] for r in rows])
    except ValueError as err:
        raise UserError(f"{path}: a value is not a number ({err}).") from err
    return arr[:, :3], arr[:, 3:]


# ------------------------------------------------------------------ outputs
def overlay_image(image, xyz, R, t, K, dist=None, max_range: float | None = None, radius: int = 1):
    """The cloud projected into the image (projectPoints), coloured by range
    (turbo colormap), like the thesis's Figure 19."""
    cv2 = _cv2()
    out = np.array(image, copy=True)
    if out.ndim == 2:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)
    pts = np.asarray(xyz, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1) & (np.linalg.norm(pts, axis=1) > 0)]
    cam = pts @ np.asarray(R).T + np.asarray(t).ravel()
    front = cam[:, 2] > 0.1
    pts, cam = pts[front], cam[front]
    if len(pts) == 0:
        return out
    rvec = cv2.Rodrigues(np.asarray(R, np.float64))[0]
    uv, _ = cv2.projectPoints(pts, rvec, np.asarray(t, np.float64).reshape(3, 1), np.asarray(K, np.float64),
                              np.zeros(5) if dist is None else np.asarray(dist, np.float64))
    uv = uv.reshape(-1, 2)
    h, w = out.shape[:2]
    ins = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    uv, rng = uv[ins], np.linalg.norm(pts[ins], axis=1)
    if len(rng) == 0:
        return out
    top = max_range or float(np.percentile(rng, 98))
    level = np.clip(rng / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    colours = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)
    for (u, v), col in zip(np.round(uv).astype(int), colours):
        cv2.circle(out, (int(u), int(v)), radius, tuple(int(c) for c in col), -1)
    return out


def write_extrinsics(path, result: CalibrationResult, extra: dict | None = None):
    data = result.as_dict()
    data.update(extra or {})
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)
    return str(path)


def rotation_error_deg(R_est, R_true) -> float:
    dR = np.asarray(R_est) @ np.asarray(R_true).T
    return float(np.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))


# ------------------------------------------------------------------ the whole step
def parse_intrinsics(text):
    try:
        fx, fy, cx, cy = (float(v) for v in str(text).replace(";", ",").split(","))
    except ValueError as err:
        raise UserError(f"INTRINSICS must be 'fx,fy,cx,cy' in pixels, not {text!r}.") from err
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def _find_scenes(folder: Path):
    """(pcd, image) pairs of a recording or calibration folder, and its root."""
    cal = folder / "calibration" if (folder / "calibration").is_dir() else folder
    scenes = sorted(d for d in cal.iterdir() if d.is_dir() and (d / "lidar.pcd").is_file())
    pairs = [(d / "lidar.pcd", d / "camera.png") for d in scenes]
    if not pairs and (cal / "lidar.pcd").is_file():
        pairs = [(cal / "lidar.pcd", cal / "camera.png")]
    if not pairs:
        raise UserError(f"{folder} holds no calibration scene (calibration/scene_NN/lidar.pcd + camera.png).")
    return pairs, cal


def calibrate_lidar_camera(input_path, output_json, image=None, intrinsics=None, side_m=None,
                           correspondences=None, overlay_png=None, dist=None, progress=SILENT):
    """Core of street2gis:calibrate_lidar_camera (see the module docstring)."""
    cv2 = _cv2()
    from .sensors.pointcloud import read_scan

    src = Path(input_path)
    if not src.exists():
        raise UserError(f"{src} does not exist.")
    manifest = None
    if src.is_dir():
        pairs, cal = _find_scenes(src)
        root = cal.parent if cal.name == "calibration" else cal
        if (root / "recording.json").is_file():
            manifest = json.loads((root / "recording.json").read_text())
        target = cal / "target.json"
        if side_m is None and target.is_file():
            side_m = float(json.loads(target.read_text()).get("side_m", 0.8))
    else:
        if image is None:
            raise UserError("A single LiDAR scan needs the camera IMAGE of the same target.")
        pairs = [(src, Path(image))]
    side_m = side_m or 0.8
    if intrinsics is not None:
        K = parse_intrinsics(intrinsics)
    elif manifest and manifest.get("sensors", {}).get("stereo", {}).get("intrinsics"):
        k = manifest["sensors"]["stereo"]["intrinsics"]
        K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
    else:
        raise UserError("Give the camera INTRINSICS as 'fx,fy,cx,cy' (no recording.json to read them from).")
    scans, images = [], []
    for pcd, img_path in pairs:
        try:
            scan = read_scan(pcd)
        except Exception as err:  # noqa: BLE001 - pypcd4's own message
            raise UserError(f"{pcd} is not a readable PCD scan: {err}") from err
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if img is None:
            raise UserError(f"The camera image {img_path} does not exist or does not decode.")
        if "reflectivity" not in scan and correspondences is None:
            raise UserError(f"{pcd} has no reflectivity field: the target cannot be found automatically; "
                            "give CORRESPONDENCES.")
        scans.append(scan)
        images.append(img)
    if correspondences:
        obj, px = read_correspondences(correspondences)
        result = solve_pnp(obj, px, K, dist)
        result.method = "hand correspondences + solvePnPRansac + solvePnPRefineLM"
    else:
        result = calibrate_from_scenes([(s["xyz"], s["reflectivity"], im) for s, im in zip(scans, images)],
                                       K, dist, side_m, progress=progress.sub(0, 0.9))
    write_extrinsics(output_json, result, {"side_m": side_m, "scenes_files": [[str(a), str(b)] for a, b in pairs]})
    if overlay_png:
        over = overlay_image(images[0], scans[0]["xyz"], result.R, result.t, K, dist)
        ok, buf = cv2.imencode(".png", over)
        tmp = Path(overlay_png).with_name(f".{Path(overlay_png).name}.tmp")
        tmp.write_bytes(buf.tobytes())
        tmp.replace(overlay_png)
    progress(1.0, "done")
    return result
