"""The calibration result: X_cam = R X_lidar + t with its reprojection
figures, and how far a rotation is from another."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np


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
        rvec = cv2.Rodrigues(self.R)[0].ravel()
        return {"convention": "X_cam = R X_lidar + t (metres)", "R": self.R.tolist(),
                "t": self.t.tolist(), "rvec": rvec.tolist(), "rms_px": self.rms_px,
                "n_points": int(len(self.object_points)), "n_inliers": int(self.inliers.sum()),
                "residuals_px": self.residuals_px.tolist(), "K": self.K.tolist(),
                "dist": self.dist.ravel().tolist(), "method": self.method,
                "object_points": self.object_points.tolist(),
                "image_points": self.image_points.tolist(), "scenes": self.scenes}


def rotation_error_deg(R_est, R_true) -> float:
    dR = np.asarray(R_est) @ np.asarray(R_true).T
    return float(np.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
