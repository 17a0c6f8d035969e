"""The pose from LiDAR-camera correspondences: OpenCV solvePnPRansac then
solvePnPRefineLM; over detected scenes, then the plane/border refinement."""
from __future__ import annotations

import cv2
import numpy as np

from ..progress import SILENT, UserError
from .image_target import detect_target_image
from .lidar_target import detect_target_lidar
from .refine import refine_with_planes
from .result import CalibrationResult


def solve_pnp(object_points, image_points, K, dist=None, ransac_px: float = 3.0) -> CalibrationResult:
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
