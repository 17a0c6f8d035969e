"""An analytic scene for target-based LiDAR-camera calibration (METHOD.md §3).

Everything is exact ray-plane intersection (no rasterised world): flat ground,
a black square target on a white board (or alone), and a backdrop wall. The
scene is defined in the LiDAR frame (x forward, y left, z up, origin at the
sensor); the camera is placed by the extrinsics ``X_cam = R @ X_lidar + t``.
The true target corners are returned in both sensor frames and in pixels, so
a calibration can be checked against ground truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .render import OS1_64_BEAM_ALTITUDES_DEG, CameraIntrinsics, LidarScan

TARGET_SIDE = 0.8   # black square side, metres
TARGET_SIDE_M = TARGET_SIDE

# Surfaces: grey level in the image and LiDAR reflectivity (the black square
# absorbs at 865 nm too, which is what makes it findable in the cloud).
_NONE, _SQUARE, _BOARD, _WALL, _GROUND = range(5)
_GREY = np.array([0.0, 18.0, 235.0, 172.0, 118.0], dtype=np.float32)
_REFL = np.array([0, 4, 190, 70, 40], dtype=np.float32)
_CLASS = np.array([255, 0, 0, 3, 2], dtype=np.uint8)  # wall = building, ground = sidewalk


@dataclass
class TargetPose:
    """Pose of the target in the LiDAR frame.

    ``centre`` (x, y, z) of the black square; ``yaw_deg`` turns it about the
    vertical axis (0: facing the sensor, normal -x); ``pitch_deg`` tilts it
    about its horizontal axis (positive: top leans away from the sensor)."""
    centre: tuple
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0

    def rotation(self) -> np.ndarray:
        """Columns: board normal (towards the sensor at yaw 0), horizontal
        in-plane axis (sensor's left at yaw 0), up in-plane axis."""
        y, p = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
        Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
        base = np.array([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]).T  # normal, left, up
        return Rz @ Ry @ base


@dataclass
class CalibrationScene:
    rgb: np.ndarray               # uint8 (h, w, 3)
    scan: LidarScan
    corners_lidar: np.ndarray     # (4, 3) TL, TR, BR, BL as seen from the sensors
    corners_camera: np.ndarray    # (4, 3) the same in the camera frame
    corners_px: np.ndarray        # (4, 2) their exact projections (u, v)
    plane_lidar: tuple            # (unit normal (3,), offset d): n . X = d
    target_pose: TargetPose
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    camera_labels: np.ndarray     # uint8 (h, w): 1 square, 2 board, 3 wall, 4 ground, 0 sky


def default_target_poses() -> list:
    """Six well-conditioned target poses 3-5 m ahead, tilted differently (yaw
    left / right, pitch back / forward), around the LiDAR height. Three are not
    enough: with a level LiDAR the square's edges fall at the same ray phase on
    every scan line, so each pose places an edge only to half a ray spacing
    (1-3 cm); six poses average that down below 1 cm and 0.2 degrees."""
    return [TargetPose((3.0, 0.35, -0.10), yaw_deg=25.0, pitch_deg=0.0),
            TargetPose((4.0, -0.40, 0.05), yaw_deg=-20.0, pitch_deg=20.0),
            TargetPose((5.0, 0.10, -0.15), yaw_deg=10.0, pitch_deg=-25.0),
            TargetPose((3.5, -0.3, 0.2), yaw_deg=-30.0, pitch_deg=-15.0),
            TargetPose((4.5, 0.5, -0.3), yaw_deg=15.0, pitch_deg=30.0),
            TargetPose((3.2, 0.0, 0.0), yaw_deg=35.0, pitch_deg=10.0)]


def default_extrinsics(yaw_deg=0.6, pitch_deg=-0.8, roll_deg=0.4,
                       camera_in_lidar=(0.06, 0.02, -0.12)):
    """A plausible LiDAR-to-camera transform (R, t), X_cam = R X_lidar + t:
    the camera a little ahead of and below the LiDAR, nearly aligned."""
    R0 = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # lidar axes -> cam axes
    a, b, c = (math.radians(v) for v in (yaw_deg, pitch_deg, roll_deg))
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    R = Rz @ Rx @ Ry @ R0
    t = -R @ np.asarray(camera_in_lidar, dtype=float)
    return R, t


def _intersect(origin, d, pose: TargetPose, board_side, wall_distance, ground_z,
               wall_height=5.0, wall_half_width=12.0):
    """Nearest hit of rays ``origin + s d`` (d (N, 3), lidar frame): (s, surface)."""
    N = d.shape[0]
    best = np.full(N, np.inf)
    surf = np.zeros(N, dtype=np.uint8)
    o = np.asarray(origin, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        # Ground z = ground_z.
        s = (ground_z - o[2]) / d[:, 2]
        ok = (s > 1e-9) & (s < best)
        best[ok], surf[ok] = s[ok], _GROUND
        # Backdrop wall x = wall_distance, limited in height and width.
        s = (wall_distance - o[0]) / d[:, 0]
        p = o + s[:, None] * d
        ok = ((s > 1e-9) & (s < best) & (p[:, 2] <= ground_z + wall_height)
              & (p[:, 2] >= ground_z) & (np.abs(p[:, 1]) <= wall_half_width))
        best[ok], surf[ok] = s[ok], _WALL
        # Target plane: n . (X - c) = 0, local coordinates on the in-plane axes.
        Rb = pose.rotation()
        n, eu, ev = Rb[:, 0], Rb[:, 1], Rb[:, 2]
        c = np.asarray(pose.centre, dtype=np.float64)
        s = ((c - o) @ n) / (d @ n)
        p = o + s[:, None] * d - c
        lu, lv = p @ eu, p @ ev
        half = TARGET_SIDE / 2
        sq = (np.abs(lu) <= half) & (np.abs(lv) <= half)
        outer = max(board_side or 0.0, TARGET_SIDE) / 2
        bd = (np.abs(lu) <= outer) & (np.abs(lv) <= outer)
        ok = (s > 1e-9) & (s < best) & bd
        best[ok] = s[ok]
        surf[ok] = np.where(sq[ok], _SQUARE, _BOARD)
    return best, surf


def render_calibration_scene(target_pose: TargetPose, camera_intrinsics: CameraIntrinsics,
                             T_lidar_to_camera, lidar_height_above_ground: float = 1.0,
                             beam_altitudes_deg=None, columns: int = 1024, *,
                             board_side: float | None = 1.2, wall_distance: float = 8.0,
                             supersample: int = 3, range_noise_m: float = 0.0,
                             seed: int = 0, max_range: float = 120.0) -> CalibrationScene:
    """Camera image and LiDAR scan of the calibration target by exact ray-plane
    intersection. ``T_lidar_to_camera`` is (R, t) with X_cam = R X_lidar + t.
    ``board_side=None`` leaves the black square alone. Pixel colours are
    averaged over ``supersample``² sub-pixels so square edges are sub-pixel
    exact. LiDAR ranges are quantised to millimetres (plus optional Gaussian
    ``range_noise_m``)."""
    R = np.asarray(T_lidar_to_camera[0], dtype=np.float64)
    t = np.asarray(T_lidar_to_camera[1], dtype=np.float64).reshape(3)
    Kc = camera_intrinsics
    ground_z = -float(lidar_height_above_ground)
    # ---- camera: rays through sub-pixel centres, in the LiDAR frame.
    w, h, ss = int(Kc.width), int(Kc.height), max(1, int(supersample))
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    uu = (np.arange(w)[:, None] + sub[None, :]).ravel()
    vv = (np.arange(h)[:, None] + sub[None, :]).ravel()
    U, V = np.meshgrid(uu, vv)                   # (h*ss, w*ss)
    dc = np.stack([(U - Kc.cx) / Kc.fx, (V - Kc.cy) / Kc.fy, np.ones_like(U)], axis=-1)
    dl = dc.reshape(-1, 3) @ R                   # = (R^T dc^T)^T
    cam_origin = -R.T @ t
    s, surf = _intersect(cam_origin, dl, target_pose, board_side, wall_distance, ground_z)
    grey = _GREY[surf]
    # Sky for rays that hit nothing: a vertical gradient by ray elevation.
    sky = surf == _NONE
    if sky.any():
        el = dl[sky, 2] / np.linalg.norm(dl[sky], axis=1)
        grey_sky = np.clip(el, 0, 1)[:, None] * np.array([-110.0, -70.0, -20.0]) + [205.0, 218.0, 230.0]
    rgb_sub = np.repeat(grey[:, None], 3, axis=1)
    # Mild colour tints so the image looks like a scene, not a mask.
    rgb_sub[surf == _WALL] *= np.array([1.04, 1.0, 0.93], dtype=np.float32)
    rgb_sub[surf == _GROUND] *= np.array([1.0, 1.0, 0.95], dtype=np.float32)
    if sky.any():
        rgb_sub[sky] = grey_sky
    rgb = rgb_sub.reshape(h, ss, w, ss, 3).mean(axis=(1, 3))
    rgb = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
    # Label at the pixel centre sample (middle sub-pixel when ss is odd).
    cl = surf.reshape(h, ss, w, ss)[:, ss // 2, :, ss // 2]

    # ---- LiDAR: Ouster conventions as in render.render_lidar.
    alt = np.asarray(OS1_64_BEAM_ALTITUDES_DEG if beam_altitudes_deg is None
                     else beam_altitudes_deg, dtype=np.float64)
    e = np.radians(alt)[:, None]
    theta = -2.0 * np.pi * np.arange(columns) / columns
    d = np.stack(np.broadcast_arrays(np.cos(e) * np.cos(theta), np.cos(e) * np.sin(theta),
                                     np.sin(e) * np.ones_like(theta)), axis=-1).reshape(-1, 3)
    rng_m, lsurf = _intersect(np.zeros(3), d, target_pose, board_side, wall_distance, ground_z)
    hit = np.isfinite(rng_m) & (rng_m <= max_range)
    if range_noise_m > 0:
        rng_m = rng_m + np.random.default_rng(seed).normal(0.0, range_noise_m, rng_m.shape)
    rng_m = np.where(hit, np.round(rng_m * 1000.0) / 1000.0, 0.0)
    refl = np.where(hit, _REFL[lsurf], 0)
    shape = (alt.size, columns)
    rng_img = rng_m.reshape(shape).astype(np.float32)
    xyz = (rng_img[..., None] * d.reshape(shape + (3,))).astype(np.float32)
    scan = LidarScan(range_m=rng_img, reflectivity=refl.reshape(shape).astype(np.uint8),
                     xyz=xyz, azimuth_rad=theta, beam_altitudes_deg=alt.copy(),
                     labels=np.where(hit, _CLASS[lsurf], 255).reshape(shape).astype(np.uint8),
                     landmarks=np.zeros(shape, dtype=np.uint8), pose=(0.0, 0.0, 0.0, 0.0))

    # ---- ground truth
    Rb = target_pose.rotation()
    c = np.asarray(target_pose.centre, dtype=np.float64)
    half = TARGET_SIDE / 2
    local = np.array([[half, half], [-half, half], [-half, -half], [half, -half]])  # TL TR BR BL
    corners_l = c + local[:, :1] * Rb[:, 1] + local[:, 1:] * Rb[:, 2]
    corners_c = corners_l @ R.T + t
    px = corners_c @ Kc.K.T
    px = px[:, :2] / px[:, 2:3]
    n = Rb[:, 0]
    return CalibrationScene(rgb=rgb, scan=scan, corners_lidar=corners_l, corners_camera=corners_c,
                            corners_px=px, plane_lidar=(n, float(n @ c)), target_pose=target_pose,
                            K=Kc.K, R=R, t=t, camera_labels=cl.astype(np.uint8))
