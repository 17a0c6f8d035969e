"""What the step writes: the extrinsics JSON and the overlay of the cloud
projected into the image."""
from __future__ import annotations

import json

import cv2
import numpy as np

from ..atomic import atomic_write_bytes, atomic_write_text
from .result import CalibrationResult


def overlay_image(image, xyz, R, t, K, dist=None, max_range: float | None = None, radius: int = 1):
    """The cloud projected into the image (projectPoints), coloured by range
    (turbo colormap), like the thesis's Figure 19."""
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


def write_extrinsics(path, result: CalibrationResult, extra: dict | None = None) -> str:
    data = result.as_dict()
    data.update(extra or {})
    atomic_write_text(path, json.dumps(data, indent=1))
    return str(path)


def write_overlay(path, image, xyz, result: CalibrationResult) -> None:
    """The overlay PNG of the cloud in the image, by the solved pose."""
    over = overlay_image(image, xyz, result.R, result.t, result.K, result.dist)
    _, buf = cv2.imencode(".png", over)
    atomic_write_bytes(path, buf.tobytes())
