"""PNG previews of a simulated world and recording, for a person to judge
realism: a street view with its true depth and labels, the wide camera, an
orthophoto crop, the class raster, a LiDAR range image and the whole route
drawn on the orthophoto."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import rasterio

from ..sensors import pointcloud
from ..classes import CLASS_COLORS, NODATA


def colorize_classes(labels):
    rgb = np.zeros(labels.shape + (3,), np.uint8)
    rgb[labels == NODATA] = (135, 190, 235)   # sky / nodata
    for code, color in CLASS_COLORS.items():
        rgb[labels == code] = color
    return rgb


def colorize_depth(depth, max_depth=60.0):
    valid = depth > 0
    scaled = np.clip(depth / max_depth, 0, 1)
    rgb = cv2.applyColorMap((255 * (1 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
    rgb[~valid] = 0
    return rgb


def _save(path, rgb):
    cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1]))
    return str(path)


def write_previews(sim_folder, out_folder, frame=None):
    sim, out = Path(sim_folder), Path(out_folder)
    out.mkdir(parents=True, exist_ok=True)
    truth = json.loads((sim / "world" / "truth.json").read_text())
    n = len(truth["frames_stereo"])
    frame = n // 3 if frame is None else frame
    name = f"{frame:06d}"
    rec, tdir = sim / "recording", sim / "world" / "truth"
    paths = []
    left = cv2.imread(str(rec / "stereo" / "left" / f"{name}.png"))[:, :, ::-1]
    right = cv2.imread(str(rec / "stereo" / "right" / f"{name}.png"))[:, :, ::-1]
    depth = cv2.imread(str(tdir / "stereo_left" / f"{name}_depth.tif"), cv2.IMREAD_UNCHANGED)
    labels = cv2.imread(str(tdir / "stereo_left" / f"{name}_labels.png"), cv2.IMREAD_UNCHANGED)
    paths.append(_save(out / "street_view.png", np.hstack([left, right])))
    paths.append(_save(out / "street_depth.png", colorize_depth(depth)))
    paths.append(_save(out / "street_labels.png", colorize_classes(labels)))
    cam_frames = sorted((rec / "camera").glob("*.jpg"))
    if cam_frames:
        cam = cv2.imread(str(cam_frames[len(cam_frames) // 3]))[:, :, ::-1]
        paths.append(_save(out / "wide_camera.png", cam))

    # Orthophoto crop around the frame's position, with the class raster beside it.
    pose = truth["frames_stereo"][frame]
    with rasterio.open(sim / "world" / "orthophoto.tif") as ortho, \
            rasterio.open(sim / "world" / "classes.tif") as classes:
        row, col = ortho.index(pose["x"], pose["y"])
        half = 200
        window = ((max(row - half, 0), row + half), (max(col - half, 0), col + half))
        crop = np.moveaxis(ortho.read(window=window), 0, -1)
        class_crop = classes.read(1, window=window)
    paths.append(_save(out / "orthophoto_crop.png", np.hstack([crop, colorize_classes(class_crop)])))

    scans = sorted((rec / "lidar" / "scans").glob("*.pcd"))
    if scans:
        scan = pointcloud.read_scan(scans[len(scans) // 3])
        rng = scan["range"].astype(np.float32) / 1000.0
        img = colorize_depth(rng, 60.0)
        img = cv2.resize(img, (img.shape[1], img.shape[0] * 4), interpolation=cv2.INTER_NEAREST)
        refl = scan["reflectivity"].astype(np.float32)
        refl = (255 * refl / max(refl.max(), 1)).astype(np.uint8)
        refl = cv2.resize(np.dstack([refl] * 3), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
        paths.append(_save(out / "lidar_range.png", np.vstack([img, refl])))
    paths.append(route_on_orthophoto(sim / "world" / "orthophoto.tif", truth["trajectory"], out / "route.png"))
    return paths


def route_on_orthophoto(orthophoto, trajectory, path, max_side=1200):
    """The true trajectory (truth.json ``trajectory``: world x, y) drawn on the
    orthophoto, reduced to ``max_side`` pixels, start marked green, end red."""
    with rasterio.open(orthophoto) as ortho:
        scale = max(ortho.width, ortho.height) / max_side
        shape = (max(int(ortho.height / scale), 1), max(int(ortho.width / scale), 1))
        image = np.moveaxis(ortho.read(out_shape=(ortho.count,) + shape), 0, -1)[:, :, :3].copy()
        rows, cols = rasterio.transform.rowcol(ortho.transform, trajectory["x"], trajectory["y"])
    points = np.stack([np.asarray(cols) / scale, np.asarray(rows) / scale], axis=1).astype(np.int32)
    cv2.polylines(image, [points.reshape(-1, 1, 2)], False, (255, 40, 200), 2, cv2.LINE_AA)
    for point, colour in ((points[0], (40, 220, 40)), (points[-1], (230, 30, 30))):
        cv2.circle(image, tuple(int(v) for v in point), 6, colour, -1, cv2.LINE_AA)
    return _save(path, image)
