"""Street frames for street2sat (a session's ``frames_<stream>`` layer or a
folder of images) and what the two models make of them: the generated
satellite view and the landmarks seen."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import session as ses
from ..camera.images import read_rgb
from ..progress import SILENT, UserError
from .landmarks import landmarks_seen

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"}


@dataclass
class StreetFrames:
    paths: list            # the street image files
    frame: np.ndarray      # frame numbers
    time_ns: np.ndarray    # host time, -1 when unknown
    heading: np.ndarray    # degrees from north, NaN when unknown
    lat: np.ndarray        # GNSS position, NaN when unknown
    lon: np.ndarray
    speed: np.ndarray = None   # m/s over ground (the session's GNSS track), NaN when unknown

    def __len__(self):
        return len(self.paths)


def session_frames(session_gpkg, *, stream="stereo"):
    """The frames of a session's ``frames_<stream>`` layer with their interpolated
    positions and headings (NaN without one)."""
    info = ses.read_info(session_gpkg)
    name = ses.frames_layer(stream)
    if name not in ses.layer_names(session_gpkg):
        raise UserError(f"{session_gpkg} has no layer {name}: street2sat needs the street images of "
                        f"the '{stream}' stream (import a recording with a stereo camera).")
    cols = ses.read_layer(session_gpkg, name)
    recording = Path(info.get("recording", Path(session_gpkg).parent))
    folder = recording / stream if (recording / stream).is_dir() else recording
    n = len(cols["frame"])
    lat = cols.get("lat", cols.get("geom_lat", np.full(n, np.nan)))
    lon = cols.get("lon", cols.get("geom_lon", np.full(n, np.nan)))
    return StreetFrames(paths=[folder / str(f) for f in cols["file"]], frame=cols["frame"],
                        time_ns=cols["host_time_ns"], heading=cols.get("heading", np.full(n, np.nan)),
                        lat=np.asarray(lat, float), lon=np.asarray(lon, float),
                        speed=_track_speed(session_gpkg, cols["host_time_ns"]))


def _track_speed(session_gpkg, time_ns):
    """The rig's speed over ground at each frame time: the trajectory's GNSS speed,
    interpolated; NaN without one (or outside the trajectory's time span)."""
    t = np.asarray(time_ns, float)
    out = np.full(len(t), np.nan)
    if ses.TRAJECTORY not in ses.layer_names(session_gpkg):
        return out
    traj = ses.read_layer(session_gpkg, ses.TRAJECTORY)
    if "speed" not in traj or "host_time_ns" not in traj:
        return out
    tt, v = np.asarray(traj["host_time_ns"], float), np.asarray(traj["speed"], float)
    ok = np.isfinite(tt) & np.isfinite(v) & (tt > 0)
    if ok.sum() < 2:
        return out
    order = np.argsort(tt[ok])
    tt, v = tt[ok][order], v[ok][order]
    inside = (t >= tt[0]) & (t <= tt[-1])
    out[inside] = np.interp(t[inside], tt, v)
    return out


def folder_frames(folder):
    """The images of a folder in name order: no time, heading or position."""
    paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise UserError(f"The folder {folder} holds no images (.png, .jpg, .tif, .bmp).")
    n = len(paths)
    nan = np.full(n, np.nan)
    return StreetFrames(paths=paths, frame=np.arange(n), time_ns=np.full(n, -1, np.int64), heading=nan,
                        lat=nan.copy(), lon=nan.copy(), speed=nan.copy())


def query_frames(source, *, stream="stereo"):
    """The query of a localization: a session GeoPackage (its frames_<stream>) or a folder of images."""
    source = Path(source)
    if source.is_dir():
        return folder_frames(source)
    frames = session_frames(source, stream=stream)
    if len(frames) == 0:
        raise UserError(f"{source} has no frames in frames_{stream}.")
    frames.heading = np.asarray(frames.heading, float)
    return frames


@dataclass
class GeneratedViews:
    ok: np.ndarray      # (N,) bool: the image decoded
    views: np.ndarray   # (N, px, px, 3) uint8 heading-aligned generated views (zeros where not ok)
    seen: list          # per frame: sorted landmark classes seen


def generate_views(paths, *, generator, landmarks, progress=SILENT, batch=32):
    """Decode every image, generate its satellite view and list the landmarks it shows."""
    n = len(paths)
    ok = np.zeros(n, bool)
    views = np.zeros((n, generator.px, generator.px, 3), np.uint8)
    seen = [[] for _ in range(n)]
    for start in range(0, n, batch):
        idx, imgs, imgs_lm = [], [], []
        for i in range(start, min(start + batch, n)):
            img = read_rgb(paths[i], generator.input_px, skip_bad=True)
            if img is None:
                continue
            idx.append(i)
            imgs.append(img)
            if landmarks is not None:
                imgs_lm.append(img if landmarks.input_px == generator.input_px
                               else read_rgb(paths[i], landmarks.input_px, skip_bad=True))
        if idx:
            ok[idx] = True
            views[idx] = generator(np.stack(imgs))
            if landmarks is not None:
                for i, cmap in zip(idx, landmarks(np.stack(imgs_lm))):
                    seen[i] = landmarks_seen(cmap)
        progress(min(start + batch, n) / max(n, 1), f"generated {min(start + batch, n)}/{n} views")
    return GeneratedViews(ok=ok, views=views, seen=seen)
