"""Street frames to map: from a session GeoPackage (frames with positions,
docs/session-format.md) or from one image with a position and heading."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera.images import read_rgb
from ..camera.projection import intrinsics_from_fov
from ..progress import UserError

DEFAULT_CAMERA_HEIGHT = 1.2   # m, the rig's camera above the ground (DELTA-like backpack)


@dataclass
class Frame:
    image: str
    lon: float
    lat: float
    heading_deg: float
    intrinsics: tuple            # fx, fy, cx, cy at the image's own size
    right: str | None = None     # stereo right image
    baseline_m: float = 0.0
    lidar: str | None = None     # scan file (PCD) matched in time
    lidar_to_camera: tuple | None = None   # (R, t)
    camera_height_m: float = DEFAULT_CAMERA_HEIGHT
    name: str = ""
    notes: list = field(default_factory=list)
    session: str = ""            # the session GeoPackage it comes from (frame spacing and messages per session)


def frame_from_image(path, lat, lon, heading_deg, hfov_deg=90.0, camera_height_m=DEFAULT_CAMERA_HEIGHT):
    for name, v in (("LATITUDE", lat), ("LONGITUDE", lon), ("HEADING", heading_deg)):
        if v is None or not np.isfinite(v):
            raise UserError(f"One image needs {name}; it is missing.")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise UserError(f"LATITUDE/LONGITUDE {lat}, {lon} are not WGS 84 degrees.")
    img = read_rgb(path)
    h, w = img.shape[:2]
    return Frame(str(path), float(lon), float(lat), float(heading_deg) % 360,
                 intrinsics_from_fov(w, h, hfov_deg), camera_height_m=camera_height_m, name=Path(path).name)


def frames_from_session(gpkg, depth_source="mono", max_lidar_gap_s=0.25, progress=None, stream=None):
    """Frames of the session's ``stream`` (default: stereo, else camera/images),
    with the matched LiDAR scan and calibration when ``depth_source == 'lidar'``."""
    from .. import session
    streams = session.frame_streams(gpkg)
    if stream is not None and stream not in streams:
        raise UserError(f"The session {gpkg} has no frames_{stream} layer; it has "
                        f"{', '.join('frames_' + s for s in streams) or 'no frames layer'}.")
    stream = stream or next((s for s in ("stereo", "camera", "images", "video") if s in streams), None)
    if stream is None:
        raise UserError(f"The session {gpkg} has no frames layer with images (frames_stereo, "
                        "frames_camera, frames_images).")
    if depth_source == "stereo" and stream != "stereo":
        raise UserError(f"DEPTH_SOURCE stereo needs a stereo stream; {gpkg} has only {stream} frames.")
    info = session.read_info(gpkg)
    rec = Path(info.get("recording") or "")
    sensors = (info.get("manifest") or {}).get("sensors", {})
    meta = sensors.get(stream, {})
    folder = rec / stream if (rec / stream).is_dir() else rec
    t = session.read_layer(gpkg, session.frames_layer(stream))
    k = meta.get("intrinsics")
    lidar = None
    if depth_source == "lidar":
        if "lidar" not in streams:
            raise UserError(f"DEPTH_SOURCE lidar needs a frames_lidar layer; {gpkg} has none.")
        calib = [r for r in session.read_calibration(gpkg) if r["name"] == "lidar_to_camera"]
        if not calib or not calib[-1].get("value"):
            raise UserError(f"DEPTH_SOURCE lidar needs the LiDAR-camera calibration in {gpkg}: run "
                            "'Calibrate LiDAR to camera' first.")
        value = calib[-1]["value"]
        lidar = (session.read_layer(gpkg, session.frames_layer("lidar")),
                 (np.array(value["R"], float), np.array(value["t"], float)))
    frames = []
    hfov = float(meta.get("hfov_deg", 90.0))
    for i in range(len(t["frame"])):
        lon, lat = t["geom_lon"][i], t["geom_lat"][i]
        heading = t["heading"][i] if "heading" in t else np.nan
        if not (np.isfinite(lon) and np.isfinite(lat) and np.isfinite(heading)):
            continue
        image = folder / str(t["file"][i])
        if k:
            intr = (k["fx"], k["fy"], k["cx"], k["cy"])
        else:
            img = read_rgb(image)
            intr = intrinsics_from_fov(img.shape[1], img.shape[0], hfov)
        f = Frame(str(image), float(lon), float(lat), float(heading), intr, name=f"{stream} {t['frame'][i]}",
                  session=str(gpkg))
        if stream == "stereo" and "file_right" in t and t["file_right"][i]:
            f.right = str(folder / str(t["file_right"][i]))
            f.baseline_m = float(meta.get("baseline_m", 0.12))
        if lidar is not None:
            lt, (R, tr) = lidar
            ht = lt["host_time_ns"]
            j = int(np.argmin(np.abs(ht - t["host_time_ns"][i])))
            if abs(ht[j] - t["host_time_ns"][i]) > max_lidar_gap_s * 1e9:
                continue
            f.lidar = str(rec / "lidar" / str(lt["file"][j]))
            f.lidar_to_camera = (R, tr)
        frames.append(f)
    if not frames:
        raise UserError(f"No frame of {gpkg} has a position and heading"
                        + (" and a LiDAR scan within "
                           f"{max_lidar_gap_s} s" if depth_source == "lidar" else "") + ".")
    return frames


def frames_from_sessions(gpkgs, depth_source="mono", max_lidar_gap_s=0.25, stream=None):
    """The frames of several sessions, one session after the other (each as frames_from_session)."""
    frames = []
    for gpkg in gpkgs:
        frames += frames_from_session(gpkg, depth_source=depth_source, max_lidar_gap_s=max_lidar_gap_s,
                                      stream=stream)
    return frames
