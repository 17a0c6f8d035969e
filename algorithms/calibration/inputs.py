"""What the step reads: calibration scenes (PCD + image), the intrinsics,
hand correspondences."""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..progress import UserError
from ..sensors.pointcloud import read_scan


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


def parse_intrinsics(text):
    try:
        fx, fy, cx, cy = (float(v) for v in str(text).replace(";", ",").split(","))
    except ValueError as err:
        raise UserError(f"INTRINSICS must be 'fx,fy,cx,cy' in pixels, not {text!r}.") from err
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def find_scenes(folder: Path):
    """(pcd, image) pairs of a recording or calibration folder, and its root."""
    cal = folder / "calibration" if (folder / "calibration").is_dir() else folder
    scenes = sorted(d for d in cal.iterdir() if d.is_dir() and (d / "lidar.pcd").is_file())
    pairs = [(d / "lidar.pcd", d / "camera.png") for d in scenes]
    if not pairs and (cal / "lidar.pcd").is_file():
        pairs = [(cal / "lidar.pcd", cal / "camera.png")]
    if not pairs:
        raise UserError(f"{folder} holds no calibration scene (calibration/scene_NN/lidar.pcd + camera.png).")
    return pairs, cal


@dataclass
class CalibrationInputs:
    pairs: list            # (pcd path, image path) of each scene
    scans: list            # read_scan() of each scene
    images: list           # BGR image of each scene
    K: np.ndarray          # camera matrix
    side_m: float          # target square side


def load_inputs(input_path, image=None, intrinsics=None, side_m=None,
                need_reflectivity: bool = True) -> CalibrationInputs:
    """The scenes of a recording or calibration folder (or one scan with its
    IMAGE), the intrinsics (given, else the stereo camera's in
    recording.json) and the target side (given, else target.json, else 0.8 m)."""
    src = Path(input_path)
    if not src.exists():
        raise UserError(f"{src} does not exist.")
    manifest = None
    if src.is_dir():
        pairs, cal = find_scenes(src)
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
        if "reflectivity" not in scan and need_reflectivity:
            raise UserError(f"{pcd} has no reflectivity field: the target cannot be found automatically; "
                            "give CORRESPONDENCES.")
        scans.append(scan)
        images.append(img)
    return CalibrationInputs(pairs=pairs, scans=scans, images=images, K=K, side_m=side_m)
