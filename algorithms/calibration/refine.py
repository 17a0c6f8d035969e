"""Joint pose refinement against the LiDAR-fitted target planes and borders."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from .result import CalibrationResult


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
    return replace(result, R=R, t=t, rms_px=float(np.sqrt(np.mean(res[result.inliers] ** 2))),
                   residuals_px=res, method=result.method + " + plane/border refinement")
