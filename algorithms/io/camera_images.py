"""Camera frames as the pipeline wants them: pinhole images.

A recording's manifest may give a camera's lens distortion beside its
intrinsics (``sensors.<camera>.distortion``: ``{"model": "opencv",
"coefficients": [k1, k2, p1, p2, k3]}``, docs/recording-format.md).
``read_camera_image`` reads a frame and undoes the distortion with OpenCV, so
the result follows the pinhole model of ``sensors.<camera>.intrinsics``
(same size and K; the corners the lens does not reach are black).
"""
from __future__ import annotations

import cv2
import numpy as np

from ..camera.images import read_rgb
from ..progress import UserError


def lens_of(sensor: dict):
    """(K 3x3, distortion coefficients) of a manifest sensor entry, or None
    when it states no distortion."""
    dist = (sensor or {}).get("distortion")
    if not dist:
        return None
    if dist.get("model") != "opencv":
        raise UserError(f"Unknown lens distortion model {dist.get('model')!r}; only 'opencv' is read.")
    k = sensor.get("intrinsics") or {}
    try:
        K = np.array([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]], np.float64)
    except KeyError as err:
        raise UserError(f"The camera's distortion needs its intrinsics; {err.args[0]} is missing.") from err
    return K, np.asarray(dist["coefficients"], np.float64)


class Undistorter:
    """Undistorts frames of one camera (the remap tables are built once)."""

    def __init__(self, sensor: dict):
        self.lens = lens_of(sensor)
        self._maps = {}

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        if self.lens is None:
            return rgb
        h, w = rgb.shape[:2]
        if (w, h) not in self._maps:
            K, dist = self.lens
            self._maps[(w, h)] = cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_32FC1)
        mx, my = self._maps[(w, h)]
        return cv2.remap(rgb, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def read_camera_image(path, sensor: dict, undistorter: Undistorter | None = None) -> np.ndarray:
    """A camera frame as uint8 RGB, undistorted when ``sensor`` (its manifest
    entry) gives a lens distortion."""
    undistort = undistorter or Undistorter(sensor)
    return undistort(read_rgb(path))
