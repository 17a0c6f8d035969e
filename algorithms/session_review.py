"""What the desktop review dialogs read from and save into a session, as calls
into the core (``algorithms/session.py``, ``sync.py``, ``calibration.py``).
No QGIS here: the dialogs in ``plugin/`` only display and forward.

Sync review: the camera's clock offset (``clock:camera`` in the calibration
layer; camera host time = device time - offset), the camera frame that a
stereo frame matches under an offset, and saving a reviewed offset: the
camera frames re-timed and re-geotagged, the row replaced, then
``sync_streams(camera_method="none")`` rebuilds the ``sync`` layer from the
new times (and times the GNSS fixes again from their kept ``arrival_ns``: the
same measurement times, the ``gnss_latency`` row replaced by an equal one;
the camera clock here is read by its name, other rows pass through).

Calibration review: the LiDAR-camera extrinsics (``lidar_to_camera`` row or a
``calibrate_lidar_camera`` JSON), an adjusted pose from slider deltas, its
reprojection RMS over the stored correspondences, the overlay image, and
saving the reviewed pose into the calibration layer.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import session as S
from .progress import SILENT, UserError

CAMERA_CLOCK = "clock:camera"
EXTRINSICS = "lidar_to_camera"
REVIEW_METHOD = "reviewed in the Street2GIS desktop"


def _now():
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def recording_folder(gpkg) -> Path:
    """The recording the session was imported from (frame files are relative to it)."""
    info = S.read_info(gpkg)
    folder = info.get("recording") or info.get("source")
    if not folder:
        raise UserError(f"{gpkg} does not say which recording it was imported from.")
    return Path(folder)


def frame_files(gpkg, stream) -> list:
    """Absolute image (or scan) paths of a frame stream, in frame order."""
    frames = S.read_layer(gpkg, S.frames_layer(stream))
    folder = recording_folder(gpkg) / stream
    return [str(folder / str(f)) for f in frames["file"]]


# ------------------------------------------------------------------ sync review
@dataclass
class CameraClock:
    offset_ns: int          # camera device time - host time
    method: str
    confidence: float


def camera_clock(gpkg) -> CameraClock | None:
    rows = [r for r in S.read_calibration(gpkg) if r["name"] == CAMERA_CLOCK]
    if not rows:
        return None
    r = rows[-1]
    return CameraClock(int(r["offset_ns"]), str(r["method"]), float(r["confidence"]))


@dataclass
class SyncStreams:
    reference_ns: np.ndarray      # host times of the reference (stereo) frames
    reference_files: list
    camera_device_ns: np.ndarray  # the camera's own clock
    camera_files: list
    camera_period_ns: int


def sync_streams_of(gpkg, reference="stereo") -> SyncStreams:
    ref = S.read_layer(gpkg, S.frames_layer(reference))
    cam = S.read_layer(gpkg, S.frames_layer("camera"))
    if "device_time_ns" not in cam:
        raise UserError(f"{gpkg}: frames_camera has no device_time_ns (the camera's own clock).")
    device = np.asarray(cam["device_time_ns"], np.int64)
    period = int(np.median(np.diff(np.sort(device)))) if len(device) > 1 else 1
    return SyncStreams(np.asarray(ref["host_time_ns"], np.int64), frame_files(gpkg, reference),
                       device, frame_files(gpkg, "camera"), period)


def matched_camera_frame(streams: SyncStreams, reference_index: int, offset_ns: int):
    """(camera frame index, gap ms) matched to one reference frame under an offset."""
    from .sync import associate
    host = streams.camera_device_ns - int(offset_ns)
    a = associate(streams.reference_ns[[reference_index]], host)  # the gap is shown, not judged
    return int(a.index[0]), float(a.gap_ns[0]) / 1e6


def save_camera_offset(gpkg, offset_ns: int, reference="stereo", max_track_gap_s=5.0, progress=SILENT):
    """Re-time and re-geotag the camera frames with a reviewed offset, store it
    as ``clock:camera`` and rebuild the ``sync`` layer."""
    from .sync import geotag, sync_streams
    cam = S.read_layer(gpkg, S.frames_layer("camera"))
    traj = S.read_layer(gpkg, S.TRAJECTORY)
    host = np.asarray(cam["device_time_ns"], np.int64) - int(offset_ns)
    lat, lon, flag, heading = geotag(traj["host_time_ns"], traj["lat"], traj["lon"], host,
                                     max_gap_s=max_track_gap_s, heading=traj.get("heading"))
    columns, lonlat = S.rewritable({**cam, "host_time_ns": host, "geotag": flag, "heading": heading,
                                    "clock_offset_ns": np.full(len(host), int(offset_ns), np.int64)}, lat, lon)
    old = camera_clock(gpkg)
    row = {"name": CAMERA_CLOCK, "kind": "clock_offset", "stream": "camera", "reference": "host",
           "offset_ns": int(offset_ns), "confidence": 1.0, "method": REVIEW_METHOD, "created_utc": _now(),
           "value": {"estimated_offset_ns": old.offset_ns if old else None,
                     "estimated_method": old.method if old else None}}
    S.update_session(gpkg, replace_layers={S.frames_layer("camera"): (columns, lonlat)}, calibration=[row],
                     progress=progress.sub(0, 0.5))
    return sync_streams(gpkg, reference=reference, camera_method="none", max_track_gap_s=max_track_gap_s,
                        progress=progress.sub(0.5, 1.0))


# ----------------------------------------------------------- calibration review
@dataclass
class Extrinsics:
    """X_cam = R X_lidar + t, with what the RMS and overlay need."""
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    object_points: np.ndarray     # LiDAR-side correspondences (may be empty)
    image_points: np.ndarray
    scenes: list                  # [(pcd path, image path)] the calibration used
    value: dict                   # everything else the source held


def _extrinsics(value: dict) -> Extrinsics:
    obj = np.asarray(value.get("object_points", []), float).reshape(-1, 3)
    img = np.asarray(value.get("image_points", []), float).reshape(-1, 2)
    return Extrinsics(np.asarray(value["R"], float), np.asarray(value["t"], float).ravel(),
                      np.asarray(value["K"], float), np.asarray(value.get("dist", np.zeros(5)), float).ravel(),
                      obj, img, [tuple(p) for p in value.get("scenes_files", [])], value)


def extrinsics_from_json(path) -> Extrinsics:
    """An extrinsics JSON written by calibrate_lidar_camera."""
    return _extrinsics(json.loads(Path(path).read_text()))


def session_extrinsics(gpkg) -> Extrinsics | None:
    rows = [r for r in S.read_calibration(gpkg) if r["name"] == EXTRINSICS and r.get("value")]
    return _extrinsics(rows[-1]["value"]) if rows else None


def adjusted(base: Extrinsics, rotation_deg=(0.0, 0.0, 0.0), translation_m=(0.0, 0.0, 0.0)) -> Extrinsics:
    """The pose with small rotations about the camera's x, y, z axes (applied
    after the base rotation) and a translation added in camera coordinates."""
    from scipy.spatial.transform import Rotation
    delta = Rotation.from_euler("xyz", rotation_deg, degrees=True).as_matrix()
    return Extrinsics(delta @ base.R, delta @ base.t + np.asarray(translation_m, float), base.K, base.dist,
                      base.object_points, base.image_points, base.scenes, base.value)


def reprojection_rms(ex: Extrinsics) -> float | None:
    """RMS (px) of the stored correspondences reprojected with this pose."""
    if len(ex.object_points) == 0:
        return None
    import cv2
    rvec = cv2.Rodrigues(ex.R)[0]
    uv, _ = cv2.projectPoints(ex.object_points, rvec, ex.t.reshape(3, 1), ex.K, ex.dist)
    return float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - ex.image_points) ** 2, axis=1))))


def overlay(ex: Extrinsics, image_path, pcd_path):
    """The scan projected into the image with this pose (RGB uint8), by the core's overlay."""
    from .calibration import overlay_image
    from .camera.images import read_rgb
    from .sensors.pointcloud import read_scan
    scan = read_scan(pcd_path)
    return overlay_image(read_rgb(image_path), scan["xyz"], ex.R, ex.t, ex.K, ex.dist, radius=1)


def save_extrinsics(gpkg, ex: Extrinsics, stream="lidar", reference="stereo"):
    """Store the reviewed pose as the session's ``lidar_to_camera`` row."""
    import cv2
    value = dict(ex.value)
    value.update(R=ex.R.tolist(), t=ex.t.tolist(), rvec=cv2.Rodrigues(ex.R)[0].ravel().tolist(), K=ex.K.tolist(),
                 dist=ex.dist.tolist(), rms_px=reprojection_rms(ex), reviewed=True)
    row = {"name": EXTRINSICS, "kind": "extrinsics", "stream": stream, "reference": reference, "offset_ns": 0,
           "confidence": 1.0, "method": REVIEW_METHOD, "created_utc": _now(), "value": value}
    return S.update_session(gpkg, calibration=[row])


# ------------------------------------------------------------------ frame viewer
MAX_LIDAR_GAP_NS = 250_000_000   # as frames_from_session: a scan farther away is not "this" frame's


@dataclass
class FrameView:
    """What the panel's frame viewer shows for one reference frame."""
    caption: str
    left: str | None
    right: str | None
    camera: str | None
    lidar_overlay: np.ndarray | None   # RGB: the matched scan projected into the left image
    lidar_note: str


def frame_view(gpkg, frame, reference="stereo") -> FrameView:
    """The stereo pair, the camera frame at the same host time and the LiDAR scan
    projected through the session's calibration, for frame number ``frame``."""
    from .sync import associate
    streams = S.frame_streams(gpkg)
    ref = S.read_layer(gpkg, S.frames_layer(reference))
    index = int(np.flatnonzero(np.asarray(ref["frame"]) == int(frame))[0])
    folder = recording_folder(gpkg)
    t = np.asarray(ref["host_time_ns"], np.int64)[[index]]
    left = str(folder / reference / str(ref["file"][index]))
    right = str(folder / reference / str(ref["file_right"][index])) if ref.get("file_right") is not None else None
    nearest = {}
    for stream in ("camera", "lidar"):
        if stream in streams:
            other = S.read_layer(gpkg, S.frames_layer(stream))
            a = associate(t, np.asarray(other["host_time_ns"], np.int64))
            nearest[stream] = (str(folder / stream / str(other["file"][a.index[0]])), abs(int(a.gap_ns[0])))
    camera = nearest["camera"][0] if "camera" in nearest else None
    overlay_rgb, note = None, "no LiDAR stream"
    ex = session_extrinsics(gpkg)
    if "lidar" in nearest:
        scan, gap_ns = nearest["lidar"]
        if ex is None:
            note = "no LiDAR-camera calibration in the session yet (calibration review saves one)"
        elif gap_ns > MAX_LIDAR_GAP_NS:
            note = f"nearest scan {gap_ns / 1e6:.0f} ms away"
        else:
            overlay_rgb, note = overlay(ex, left, scan), f"scan {Path(scan).name}, {gap_ns / 1e6:.0f} ms away"
    caption = f"{reference} frame {int(frame)} · {ref['time_utc'][index] if 'time_utc' in ref else ''}"
    return FrameView(caption, left, right, camera, overlay_rgb, note)
