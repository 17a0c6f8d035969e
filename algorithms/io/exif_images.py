"""Images and video: geotagged JPEG EXIF (exifread), image folders and video
files (OpenCV).

EXIF GPS gives a UTC time (GPSDateStamp + GPSTimeStamp), the position, the
altitude, the speed and the track; ``DateTimeOriginal`` is the camera's local
clock, whose offset to the GPS time is reported. Images that do not decode
are counted as dropped, never silently kept.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..progress import SILENT, UserError
from .base import NS, ReadReport, datetime_to_ns, on_earth, plausible_time_ns
from .gnss import GnssRead, GnssTrack

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".m4v")
_SPEED_UNIT = {"K": 1000.0 / 3600.0, "M": 1609.344 / 3600.0, "N": 1852.0 / 3600.0}


def _cv2():
    try:
        import cv2
    except ImportError as err:  # pragma: no cover
        raise UserError("Reading images needs OpenCV: `pip install opencv-python-headless`.") from err
    return cv2


def _exifread():
    try:
        import exifread
    except ImportError as err:  # pragma: no cover
        raise UserError("Reading EXIF tags needs the Python package exifread: `pip install exifread`.") from err
    return exifread


def _ratio(v):
    return float(v.num) / float(v.den) if getattr(v, "den", 1) else float("nan")


def _dms(tag):
    d, m, s = (_ratio(x) for x in tag.values[:3])
    return d + m / 60.0 + s / 3600.0


@dataclass
class ImageInfo:
    path: str
    utc_ns: int | None = None       # from EXIF GPS date/time
    local_ns: int | None = None     # DateTimeOriginal (+SubSec) read as if UTC
    lat: float = float("nan")
    lon: float = float("nan")
    alt: float = float("nan")
    speed: float = float("nan")     # m/s
    track: float = float("nan")     # deg from north
    dop: float = float("nan")
    width: int = 0
    height: int = 0


def read_exif(path) -> ImageInfo:
    exifread = _exifread()
    with open(path, "rb") as fh:
        tags = exifread.process_file(fh, details=False)
    info = ImageInfo(path=str(path))
    try:
        lat, lon = _dms(tags["GPS GPSLatitude"]), _dms(tags["GPS GPSLongitude"])
        if str(tags.get("GPS GPSLatitudeRef", "N")).strip().upper() == "S":
            lat = -lat
        if str(tags.get("GPS GPSLongitudeRef", "E")).strip().upper() == "W":
            lon = -lon
        info.lat, info.lon = lat, lon
    except (KeyError, ValueError, ZeroDivisionError, IndexError):
        pass
    if "GPS GPSAltitude" in tags:
        alt = _ratio(tags["GPS GPSAltitude"].values[0])
        ref = tags.get("GPS GPSAltitudeRef")
        info.alt = -alt if ref is not None and ref.values and ref.values[0] == 1 else alt
    if "GPS GPSSpeed" in tags:
        unit = str(tags.get("GPS GPSSpeedRef", "K")).strip().upper()
        info.speed = _ratio(tags["GPS GPSSpeed"].values[0]) * _SPEED_UNIT.get(unit, 1000 / 3600)
    if "GPS GPSTrack" in tags:
        info.track = _ratio(tags["GPS GPSTrack"].values[0])
    if "GPS GPSDOP" in tags:
        info.dop = _ratio(tags["GPS GPSDOP"].values[0])
    if "GPS GPSDate" in tags and "GPS GPSTimeStamp" in tags:
        try:
            d = datetime.strptime(str(tags["GPS GPSDate"]).strip(), "%Y:%m:%d")
            h, m, s = (_ratio(x) for x in tags["GPS GPSTimeStamp"].values[:3])
            info.utc_ns = datetime_to_ns(d.replace(tzinfo=timezone.utc)) + int(round((h * 3600 + m * 60 + s) * NS))
        except ValueError:
            pass
    stamp = tags.get("EXIF DateTimeOriginal") or tags.get("Image DateTime")
    if stamp is not None:
        try:
            local = datetime.strptime(str(stamp).strip(), "%Y:%m:%d %H:%M:%S")
            info.local_ns = datetime_to_ns(local.replace(tzinfo=timezone.utc))
            sub = tags.get("EXIF SubSecTimeOriginal")
            if sub is not None and str(sub).strip().isdigit():
                info.local_ns += int(round(float("0." + str(sub).strip()) * NS))
        except ValueError:
            pass
    for key, attr in (("EXIF ExifImageWidth", "width"), ("EXIF ExifImageLength", "height")):
        if key in tags:
            setattr(info, attr, int(tags[key].values[0]))
    return info


def decodes(path) -> bool:
    """True when OpenCV can decode the image (read at 1/8 size: fast)."""
    cv2 = _cv2()
    img = cv2.imread(str(path), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    return img is not None and img.size > 0


def list_images(folder) -> list:
    folder = Path(folder)
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


def _validate_exif(info: ImageInfo, report: ReadReport) -> None:
    """An EXIF position off the Earth or a GPS time no recording can have is
    no fix: cleared (the image stays, without a position) and counted."""
    if np.isfinite(info.lat) or np.isfinite(info.lon):
        if not on_earth(info.lat, info.lon):
            report.drop("EXIF position off the Earth")
            info.lat = info.lon = float("nan")
    if info.utc_ns is not None and not plausible_time_ns(info.utc_ns):
        report.drop("EXIF time out of range")
        info.utc_ns = None
    if info.local_ns is not None and not plausible_time_ns(info.local_ns):
        info.local_ns = None


@dataclass
class ImageFolderRead:
    files: list                    # kept image paths, in time (else name) order
    info: list                     # ImageInfo of each kept file
    gnss: GnssRead | None          # EXIF GPS fixes as a track (None when no image has one)
    report: ReadReport
    local_minus_utc_s: float | None = None   # camera's local clock minus GPS UTC (median)


def read_image_folder(folder, check_decode: bool = True, progress=SILENT) -> ImageFolderRead:
    """A folder of images: EXIF of each (JPEG/TIFF), decode check, GPS fixes."""
    folder = Path(folder)
    report = ReadReport(source=str(folder), kind="images")
    files = list_images(folder)
    if not files:
        raise UserError(f"{folder} holds no image ({', '.join(IMAGE_EXTENSIONS)}).")
    kept, infos = [], []
    for i, p in enumerate(files):
        progress(i / len(files), f"image {i + 1}/{len(files)}")
        if check_decode and not decodes(p):
            report.drop("image does not decode")
            continue
        try:
            info = read_exif(p) if p.suffix.lower() in (".jpg", ".jpeg", ".tif", ".tiff") else ImageInfo(str(p))
        except Exception:  # exifread on a damaged header: keep the image, no tags
            info = ImageInfo(str(p))
            report.note(f"{p.name}: EXIF unreadable")
        _validate_exif(info, report)
        kept.append(p)
        infos.append(info)
    if not kept:
        raise UserError(f"None of the {len(files)} images in {folder} decodes: are they images?")
    report.records = len(kept)
    geo = [(k, inf) for k, inf in enumerate(infos) if inf.utc_ns is not None and np.isfinite(inf.lat)]
    gnss = None
    offset = None
    if geo:
        rows = [{"utc_ns": inf.utc_ns, "lat": inf.lat, "lon": inf.lon, "height": inf.alt,
                 "speed": inf.speed, "heading": inf.track, "dop": inf.dop, "fix_type": 3,
                 "rtk": 0, "valid": True, "offset": k} for k, inf in geo]
        rows.sort(key=lambda r: r["utc_ns"])
        grep = ReadReport(source=str(folder), kind="exif")
        track = GnssTrack.from_rows(rows, "EXIF", grep)
        track.host_time_ns = track.utc_ns.copy()
        grep.records = len(track)
        grep.set_span(track.host_time_ns)
        gnss = GnssRead(track, grep, {"exif_gps": len(rows)})
        for reason, n in grep.dropped.items():
            report.drop(f"EXIF GPS: {reason}", n)
        diffs = [inf.local_ns - inf.utc_ns for _, inf in geo if inf.local_ns is not None]
        if diffs:
            offset = float(np.median(diffs)) / NS
            report.note(f"camera clock (DateTimeOriginal) minus GPS UTC: {offset:+.0f} s "
                        f"({offset / 3600:+.2f} h)")
    report.skip("image without EXIF GPS", len(kept) - len(geo))
    times = [inf.utc_ns for inf in infos]
    if all(t is not None for t in times):
        order = np.argsort(times, kind="stable")
        kept, infos = [kept[i] for i in order], [infos[i] for i in order]
        report.set_span(times)
    return ImageFolderRead(files=kept, info=infos, gnss=gnss, report=report, local_minus_utc_s=offset)


@dataclass
class VideoRead:
    path: str
    fps: float
    frames: int
    width: int
    height: int
    report: ReadReport = field(default=None)


def read_video(path, progress=SILENT) -> VideoRead:
    """Frame count, rate and size of a video (OpenCV). Frame i is at i / fps s
    of video time; the video has no clock of its own."""
    cv2 = _cv2()
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UserError(f"OpenCV cannot open the video {path}: is it a video file?")
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        ok, _ = cap.read()
        if not ok:
            raise UserError(f"The video {path} has no decodable frame.")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    report = ReadReport(source=str(path), kind="video", records=n)
    if fps <= 0:
        raise UserError(f"The video {path} has no frame rate in its header.")
    report.note(f"{n} frames at {fps:g} fps, {width}x{height}; no clock: frame i at i/fps s")
    return VideoRead(str(path), fps, n, width, height, report)
