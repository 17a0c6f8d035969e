"""Geometry of the generated satellite view (one definition for the training
pairs, the tile map and the query).

The view is **heading-aligned**: a square of VIEW_SIDE_M metres whose centre
lies VIEW_AHEAD_M metres in front of the camera, forward = up. Why not the
thesis's north-aligned square around the GNSS fix: a street camera sees only
what is in front of it, so a north-aligned square makes the generator guess
the heading and hallucinate everything behind the camera; a heading-aligned
square ahead of the camera is what the image actually shows. With the
heading (GNSS course or IMU) a view is turned north-up for matching, and a
mapping run and a query run in the opposite direction then see the same
ground.
"""
from __future__ import annotations

import cv2
import numpy as np

VIEW_PX = 64            # generated view: 64 x 64 RGB
VIEW_SIDE_M = 32.0      # ground side of the square, metres (0.5 m / px)
VIEW_AHEAD_M = 14.0     # centre of the square in front of the camera, metres
STREET_PX = 128         # street image fed to the models: 128 x 128 RGB (from the 256 x 256 stereo left)


def forward_right(heading_deg):
    h = np.radians(heading_deg)
    return np.array([np.sin(h), np.cos(h)]), np.array([np.cos(h), -np.sin(h)])


def footprint_centre(x, y, heading_deg, ahead=VIEW_AHEAD_M):
    """World x, y of the view square's centre for a camera at (x, y)."""
    f, _ = forward_right(heading_deg)
    return x + ahead * f[0], y + ahead * f[1]


def camera_from_footprint(cx, cy, heading_deg, ahead=VIEW_AHEAD_M):
    f, _ = forward_right(heading_deg)
    return cx - ahead * f[0], cy - ahead * f[1]


def satellite_view(ortho, origin_x, origin_y, cell, x, y, heading_deg,
                   size=VIEW_PX, side=VIEW_SIDE_M, ahead=VIEW_AHEAD_M):
    """The heading-aligned square of an orthophoto (rows, cols, 3) in front of a
    camera at world (x, y): the training target of the generator."""
    res = side / size
    f, r = forward_right(heading_deg)
    k = np.arange(size, dtype=np.float64) - (size - 1) / 2.0
    right = k[None, :] * res                     # columns: right
    fwd = -k[:, None] * res + ahead              # rows: top = far ahead
    wx = x + right * r[0] + fwd * f[0]
    wy = y + right * r[1] + fwd * f[1]
    map_x = ((wx - origin_x) / cell - 0.5).astype(np.float32)
    map_y = ((origin_y - wy) / cell - 0.5).astype(np.float32)
    return cv2.remap(ortho, map_x, map_y, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def to_north_up(view, heading_deg):
    """Turn a heading-aligned view (forward = up) north-up about its centre."""
    size = view.shape[0]
    centre = ((size - 1) / 2.0, (size - 1) / 2.0)
    m = cv2.getRotationMatrix2D(centre, -float(heading_deg), 1.0)
    return cv2.warpAffine(view, m, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def disc_mask(size=VIEW_PX, margin=1.0):
    """Pixels inside the inscribed circle: the part of a view that is covered
    whatever the rotation."""
    k = np.arange(size) - (size - 1) / 2.0
    return (k[None, :] ** 2 + k[:, None] ** 2) <= ((size / 2.0) - margin) ** 2


def street_input(rgb):
    """A street image (H, W, 3) uint8 -> the models' STREET_PX square input."""
    if rgb.shape[0] != STREET_PX or rgb.shape[1] != STREET_PX:
        rgb = cv2.resize(rgb, (STREET_PX, STREET_PX), interpolation=cv2.INTER_AREA)
    return rgb
