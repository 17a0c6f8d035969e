"""What a real camera does to a clean render: auto-exposure and white-balance
drift, motion blur from speed and turning, sensor noise, JPEG compression,
and (on the wide camera) lens distortion in OpenCV's model.

``CameraLook`` keeps one camera's exposure and white balance from frame to
frame (seeded); ``apply`` turns a rendered RGB frame into what the sensor
writes. ``LensDistortion`` renders through a real lens: the renderer draws a
wider pinhole frame (``source_intrinsics``) and ``distort`` resamples it into
the distorted image, with the truth images (depth, labels, landmark ids)
resampled by nearest neighbour so they stay exact per pixel. Readers undo it
with ``cv2.undistort`` and the coefficients in the recording's metadata
(``algorithms/io/camera_images.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .render import CameraFrame, CameraIntrinsics

# A moderate wide-angle (action camera) lens: barrel distortion, monotonic
# over the whole image (checked in LensDistortion).
WIDE_LENS = (-0.22, 0.045, 0.0006, -0.0004, -0.003)   # k1, k2, p1, p2, k3
TARGET_MEAN = 118.0          # auto-exposure's target mean grey
BASE_EXPOSURE_S = 1.0 / 200  # at gain 1; darker scenes get longer exposures


@dataclass
class LensDistortion:
    intrinsics: CameraIntrinsics          # of the distorted image (what the recording states)
    coefficients: tuple                   # OpenCV k1, k2, p1, p2, k3

    @classmethod
    def wide(cls, width, height, hfov_deg, rng=None, tries=20):
        """A lens whose distorted image spans ``hfov_deg`` across; the
        coefficients vary a little per seeded camera. A draw whose model does
        not invert over the whole image (the radial polynomial folds back in
        the corners) is drawn again; the nominal lens after ``tries`` draws."""
        for _ in range(tries if rng is not None else 0):
            lens = cls._with(width, height, hfov_deg, np.array(WIDE_LENS) * (1.0 + rng.uniform(-0.08, 0.08, 5)))
            try:
                lens._maps()
                return lens
            except ValueError:
                continue
        return cls._with(width, height, hfov_deg, np.array(WIDE_LENS))

    @classmethod
    def _with(cls, width, height, hfov_deg, k):
        half = math.tan(math.radians(hfov_deg) / 2.0)
        r2 = half * half
        scale = 1.0 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 ** 3      # radial factor at the edge
        fx = (width / 2.0) / (half * scale)
        intr = CameraIntrinsics(int(width), int(height), float(fx), float(fx),
                                (width - 1) / 2.0, (height - 1) / 2.0)
        return cls(intrinsics=intr, coefficients=tuple(float(v) for v in k))

    @property
    def dist(self):
        return np.array(self.coefficients, np.float64)

    def metadata(self):
        return {"model": "opencv", "coefficients": list(self.coefficients),
                "names": ["k1", "k2", "p1", "p2", "k3"]}

    def _maps(self):
        cache = getattr(self, "_cache", None)
        if cache is not None:
            return cache
        K = self.intrinsics
        u, v = np.meshgrid(np.arange(K.width, dtype=np.float64), np.arange(K.height, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], axis=1)[:, None, :]
        und = cv2.undistortPointsIter(pts, K.K, self.dist, None, None,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
        xu, yu = und[:, 0, 0].reshape(u.shape), und[:, 0, 1].reshape(u.shape)
        # round trip: the model must map these back onto the pixels (monotonic lens)
        back, _ = cv2.projectPoints(np.stack([xu.ravel(), yu.ravel(), np.ones(xu.size)], axis=1),
                                    np.zeros(3), np.zeros(3), K.K, self.dist)
        err = float(np.abs(back[:, 0, :] - pts[:, 0, :]).max())
        if err > 0.05:
            raise ValueError(f"lens model does not invert over the image (max error {err:.3f} px)")
        margin = 2
        half_w = int(math.ceil(np.abs(xu).max() * K.fx)) + margin
        half_h = int(math.ceil(np.abs(yu).max() * K.fy)) + margin
        src = CameraIntrinsics(2 * half_w + 1, 2 * half_h + 1, K.fx, K.fy, float(half_w), float(half_h))
        map_x = (xu * src.fx + src.cx).astype(np.float32)
        map_y = (yu * src.fy + src.cy).astype(np.float32)
        self._cache = (src, map_x, map_y)
        return self._cache

    def source_intrinsics(self) -> CameraIntrinsics:
        """The pinhole frame to render: same focal length, wide enough to cover the lens."""
        return self._maps()[0]

    def distort(self, frame: CameraFrame) -> CameraFrame:
        _, mx, my = self._maps()
        near = dict(interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        rgb = cv2.remap(frame.rgb, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return CameraFrame(rgb=rgb, depth=cv2.remap(frame.depth, mx, my, borderValue=0, **near),
                           labels=cv2.remap(frame.labels, mx, my, borderValue=255, **near),
                           landmarks=cv2.remap(frame.landmarks, mx, my, borderValue=0, **near),
                           intrinsics=self.intrinsics, pose=frame.pose)


class CameraLook:
    """Exposure and white balance of one camera, drifting from frame to frame."""

    def __init__(self, rng, fps: float):
        self.rng = rng
        self.fps = float(fps)
        self.gain = 1.0
        self.white = np.ones(3, np.float32)

    def apply(self, rgb: np.ndarray, *, speed: float, yaw_rate_deg: float, fx: float,
              noise_rng=None) -> np.ndarray:
        """The frame as the sensor gives it: exposure, white balance, motion
        blur, noise (uint8 RGB in, uint8 RGB out)."""
        rng = self.rng
        img = rgb.astype(np.float32)
        mean = float(img.mean()) + 1.0
        # auto-exposure lags behind the scene's brightness
        target = float(np.clip(TARGET_MEAN / mean, 0.6, 1.8))
        self.gain += 0.4 * (target - self.gain) + float(rng.normal(0.0, 0.03))
        self.gain = float(np.clip(self.gain, 0.5, 2.0))
        step = 1.0 / max(self.fps, 1e-6)
        self.white = np.clip(self.white + rng.normal(0.0, 0.006 * math.sqrt(step), 3), 0.92, 1.08).astype(np.float32)
        img = img * (self.gain * self.white)[None, None, :]
        # motion blur over the exposure: turning smears sideways, speed and the
        # road's vibration a little in every direction
        exposure = BASE_EXPOSURE_S * self.gain
        sideways = fx * math.radians(abs(yaw_rate_deg)) * exposure
        shake = float(rng.uniform(0.0, 0.8)) * min(speed / 4.0, 1.5)
        img = _line_blur(img, sideways + 0.3 * speed * exposure * fx / 5.0, shake)
        noise_rng = noise_rng or rng
        sigma = np.sqrt(0.06 * np.clip(img, 0, 255) + 1.2)
        img = img + noise_rng.standard_normal(img.shape).astype(np.float32) * sigma
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _line_blur(img, dx_px, dy_px):
    length = math.hypot(dx_px, dy_px)
    if length < 0.5:
        return img
    n = int(math.ceil(length)) | 1
    kernel = np.zeros((n, n), np.float32)
    c = n // 2
    for s in np.linspace(-0.5, 0.5, 4 * n):
        kernel[int(round(c + s * dy_px)), int(round(c + s * dx_px))] += 1.0
    kernel /= kernel.sum()
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)


def walking_camera_frame(look: CameraLook, rgb: np.ndarray, rng, fx: float) -> np.ndarray:
    """``rgb`` as a walking rider's camera writes it: through ``look`` at a speed (0.8-2 m/s) and a
    turn rate (sd 8 deg/s) drawn from ``rng``, then JPEG at the wide camera's quality."""
    rgb = look.apply(rgb, speed=float(rng.uniform(0.8, 2.0)), yaw_rate_deg=float(rng.normal(0, 8)), fx=fx,
                     noise_rng=rng)
    ok, enc = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality(rng)])
    return cv2.imdecode(enc, cv2.IMREAD_COLOR)[:, :, ::-1]


def jpeg_quality(rng) -> int:
    """The wide camera's JPEG quality of one frame (bit-rate control varies it)."""
    return int(rng.integers(72, 89))
