"""Read a whole recording folder (docs/recording-format.md, contract 1) or a
single source file, and import it into a session GeoPackage (contract 2).

``import_recording(input, output_gpkg)`` is the core of
``street2gis:import_recording``: it detects what ``input`` is, reads every
stream with its reader, geotags every frame by interpolating the trajectory
at its host time (no extrapolation: ``geotag`` says why a frame has no
position), and writes the session atomically.
"""
from __future__ import annotations

import csv
import errno
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import session as S
from ..progress import SILENT, UserError
from ..sensors import host_index, witmotion
from ..sensors.byte_stream import read_byte_stream
from ..sensors.pointcloud import read_scan
from ..sync import GEOTAG_NONE, geotag
from .audio import read_wav
from .base import ReadReport, monotonic_mask
from .datapoints import read_datapoints
from .exif_images import decodes, read_image_folder, read_video
from .gnss import FIX_NAMES, read_gnss
from .gpx import read_gpx
from .ouster import read_ouster_pcap

SOURCE_KINDS = ("recording", "ubx", "nmea", "gpx", "datapoints", "images", "pointclouds",
                "ouster", "video", "wav")
GNSS_EXT = (".ubx", ".nmea", ".log", ".bin", ".nma")


@dataclass
class StreamsRead:
    """Every stream read from one input, before the session is written."""
    trajectory: dict | None       # GNSS fixes as columns (None: no GNSS)
    frames: dict                  # stream -> frame columns, geotagged
    imu: dict | None              # IMU samples as columns
    info: dict                    # what the session's info records (source, manifest, ...)
    reports: list                 # ReadReport of each stream


@dataclass
class ImportResult:
    path: str
    kind: str
    reports: list = field(default_factory=list)     # ReadReport of each stream
    counts: dict = field(default_factory=dict)      # layer -> features


# --------------------------------------------------------------- detection
def detect_source(path) -> str:
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p} does not exist.")
    if p.is_dir():
        entries = [e for e in p.iterdir() if not e.name.startswith(".")]
        if not entries:
            raise UserError(f"The folder {p} is empty: nothing to import.")
        if (p / "recording.json").is_file():
            return "recording"
        exts = {e.suffix.lower() for e in entries if e.is_file()}
        if exts & {".jpg", ".jpeg", ".png", ".tif", ".tiff"}:
            return "images"
        if ".pcd" in exts:
            return "pointclouds"
        raise UserError(f"{p} is neither a recording folder (no recording.json) nor a folder of "
                        f"images or PCD point clouds; it holds {', '.join(sorted(exts)) or 'no files'}.")
    ext = p.suffix.lower()
    if p.stat().st_size == 0:
        raise UserError(f"{p} is empty: nothing to import.")
    if ext == ".gpx":
        return "gpx"
    if ext == ".pcap":
        return "ouster"
    if ext == ".wav":
        return "wav"
    if ext in (".mp4", ".mov", ".avi", ".mkv", ".m4v"):
        return "video"
    if ext == ".csv":
        head = p.open("r", encoding="utf-8-sig", errors="replace").readline()
        if "System Timestamp" in head and "GPS Timestamp" in head:
            return "datapoints"
        raise UserError(f"{p} is a CSV but not a Street2GIS datapoints.csv (header: {head.strip()[:80]}).")
    head = p.open("rb").read(4096)
    if b"\xb5\x62" in head:
        return "ubx"
    if b"$G" in head or b"$P" in head:
        return "nmea"
    raise UserError(f"Unknown input format: {p.name}. Import reads a recording folder, a UBX or NMEA "
                    "log, GPX, datapoints.csv, a folder of geotagged JPEGs, an Ouster pcap with its "
                    "metadata JSON, a folder of PCD scans, an image folder, a video or a WAV.")


# --------------------------------------------------------------- helpers
def trajectory_columns(track) -> dict:
    v = track.valid
    return {"host_time_ns": track.host_time_ns[v], "utc_ns": track.utc_ns[v],
            "lat": track.lat[v], "lon": track.lon[v], "height": track.height[v],
            "fix_type": track.fix_type[v].astype(np.int64),
            "fix": np.array([FIX_NAMES.get(int(f), str(f)) for f in track.fix_type[v]], dtype=object),
            "rtk": track.rtk[v].astype(np.int64), "h_acc": track.h_acc[v], "v_acc": track.v_acc[v],
            "speed": track.speed[v], "heading": track.heading[v],
            "num_sv": track.num_sv[v].astype(np.int64), "dop": track.dop[v],
            "source": np.full(int(v.sum()), track.message, dtype=object)}


def _geotag_frames(cols: dict, traj: dict | None, max_gap_s: float) -> dict:
    t = np.asarray(cols["host_time_ns"], np.int64)
    if traj is None or len(traj["host_time_ns"]) == 0:
        cols["lat"] = np.full(len(t), np.nan)
        cols["lon"] = np.full(len(t), np.nan)
        cols["heading"] = np.full(len(t), np.nan)
        cols["geotag"] = np.full(len(t), GEOTAG_NONE, dtype=object)
        return cols
    known = t > 0
    lat, lon, flag, head = geotag(traj["host_time_ns"], traj["lat"], traj["lon"], np.where(known, t, 0),
                                  max_gap_s=max_gap_s, heading=traj["heading"])
    flag[~known] = "clock not synced"
    lat[~known] = lon[~known] = head[~known] = np.nan
    cols["lat"], cols["lon"], cols["heading"], cols["geotag"] = lat, lon, head, flag
    return cols


def _monotonic(cols: dict, stream: str, report: ReadReport, key="host_time_ns") -> dict:
    t = np.asarray(cols[key], np.int64)
    keep = monotonic_mask(t)
    if not keep.all():
        first = int(np.flatnonzero(~keep)[0])
        back_ms = (int(np.max(t[:first])) - int(t[first])) / 1e6
        report.drop("time jumps backwards", int((~keep).sum()))
        report.note(f"{stream}: {int((~keep).sum())} records dropped: the time jumps backwards at "
                    f"record {first} (by {back_ms:.1f} ms) - a clock step or a bad index")
        cols = {k: np.asarray(v)[keep] for k, v in cols.items()}
    return cols


def _read_csv(path) -> dict:
    try:
        return host_index.read_csv(path)
    except (ValueError, csv.Error, OSError) as err:
        raise UserError(f"{path} is not a readable index CSV: {err}. Re-export it from the "
                        "capture, or remove the stream's folder to import the rest.") from err


# The columns each frame stream's index.csv must have, and which are integers.
FRAME_COLUMNS = {"stereo": ("frame", "host_time_ns", "left", "right"),
                 "camera": ("frame", "device_time_ns", "file"),
                 "lidar": ("scan", "host_time_ns", "sensor_time_ns", "file")}
INTEGER_COLUMNS = ("frame", "scan", "host_time_ns", "device_time_ns", "sensor_time_ns")


def _integer_columns(cols: dict, report: ReadReport) -> dict:
    """The index's integer columns as int64; a row with a value that is not an
    integer (text, a number beyond int64) is dropped and counted."""
    n = len(next(iter(cols.values()))) if cols else 0
    ok = np.ones(n, bool)
    for name in INTEGER_COLUMNS:
        if name not in cols or cols[name].dtype == np.int64:
            continue
        values = np.zeros(n, np.int64)
        for i, v in enumerate(cols[name]):
            try:
                values[i] = int(str(v).strip())
            except (ValueError, OverflowError):
                ok[i] = False
        cols[name] = values
    if not ok.all():
        report.drop("value not an integer", int((~ok).sum()))
    return {k: np.asarray(v)[ok] for k, v in cols.items()}


def inside_folder(folder: Path, name) -> bool:
    """True when ``name`` (from a manifest or an index) is a relative path that
    stays inside ``folder``: no absolute path, no ``..`` out of it."""
    rel = Path(str(name))
    if rel.is_absolute() or not str(name).strip():
        return False
    try:
        return (folder / rel).resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError, ValueError):      # a symlink loop on the way, a NUL in the name
        return False


def _check_manifest(folder: Path, manifest) -> dict:
    """The manifest's sensors, refused when they are not what the format says
    or name files outside the recording."""
    where = f"{folder}/recording.json"
    if not isinstance(manifest, dict):
        raise UserError(f"{where} is not a Street2GIS recording manifest (a JSON object).")
    sensors = manifest.get("sensors", {})
    if not isinstance(sensors, dict) or not all(isinstance(v, dict) for v in sensors.values()):
        raise UserError(f"{where}: 'sensors' must map each sensor name to its entry "
                        f"(docs/recording-format.md), not {type(sensors).__name__}: fix or re-capture it.")
    for name, entry in sensors.items():
        files = entry.get("files", [])
        if not isinstance(files, list):
            raise UserError(f"{where}: sensors.{name}.files must be a list of paths.")
        outside = [f for f in files if not inside_folder(folder, f)]
        if outside:
            raise UserError(f"{where}: sensors.{name}.files names files outside the recording folder "
                            f"({', '.join(map(str, outside[:3]))}); a recording only refers to its "
                            "own files. Refused.")
    return sensors


def _link_problems(folder: Path, depth: int = 2) -> list:
    """Symbolic links in the recording that loop or lead nowhere."""
    problems = []

    def walk(d, level):
        try:
            entries = list(os.scandir(d))
        except OSError:
            return
        for e in entries:
            if e.is_symlink():
                try:
                    os.stat(e.path)
                except OSError as err:
                    kind = "a symlink loop" if err.errno == errno.ELOOP else "a link to nothing"
                    problems.append(f"{Path(e.path).relative_to(folder)} is {kind}: ignored")
                    continue
            if level < depth and e.is_dir(follow_symlinks=False):
                walk(e.path, level + 1)
    walk(folder, 0)
    return problems


def _check_frames(folder: Path, files, report: ReadReport, decode: bool):
    ok = np.ones(len(files), bool)
    for i, f in enumerate(files):
        p = folder / str(f)
        if not inside_folder(folder.parent, Path(folder.name) / str(f)):
            ok[i] = False
            report.drop("file outside the recording")
        elif not p.is_file():
            ok[i] = False
            report.drop("file missing")
        elif decode and not decodes(p):
            ok[i] = False
            report.drop("image does not decode")
    return ok


# --------------------------------------------------------------- recording
def read_recording(folder, check_images: bool = True, max_gap_s: float = 5.0,
                   progress=SILENT) -> StreamsRead:
    """Every stream of a recording folder."""
    folder = Path(folder)
    try:
        manifest = json.loads((folder / "recording.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise UserError(f"{folder}/recording.json is not readable JSON: {err}") from err
    if not isinstance(manifest, dict) or manifest.get("format") != "street2gis-recording":
        raise UserError(f"{folder}/recording.json is not a Street2GIS recording manifest.")
    version = manifest.get("format_version", 0)
    if not isinstance(version, int):
        raise UserError(f"{folder}/recording.json: format_version {version!r} is not a number.")
    if version > 1:
        raise UserError(f"Recording format version {manifest.get('format_version')} is newer than this "
                        "plugin reads (1): update Street2GIS.")
    sensors = _check_manifest(folder, manifest)
    reports, frames, imu = [], {}, None
    links = _link_problems(folder)
    if links:
        rep = ReadReport(source=str(folder), kind="recording")
        for problem in links:
            rep.note(problem)
        reports.append(rep)
    info = {"source": str(folder), "source_kind": "recording", "recording": str(folder.resolve()),
            "manifest": manifest}

    # GNSS: UBX preferred, NMEA when there is no UBX (or it has no fix)
    progress(0.02, "reading GNSS")
    traj_read = None
    for ext in (".ubx", ".nmea"):
        stream = read_byte_stream(folder, "gnss", ext)   # one file, or capture's segments joined
        if not stream.data:
            continue
        source = folder / "gnss" / f"gnss{ext}"
        index = (stream.index[:, 1], stream.index[:, 0]) if len(stream.index) else None
        try:
            r = read_gnss(stream.data, host_index=index, progress=progress.sub(0.02, 0.25))
        except UserError as err:
            rep = ReadReport(source=str(source), kind="gnss")
            rep.note(str(err))
            reports.append(rep)
            continue
        r.report.source = str(source)
        for problem in stream.problems:
            r.report.note(problem)
        if r.report.records == 0:
            reports.append(r.report)
            continue
        if index is None:
            r.report.note("no host index beside the GNSS log: UTC is used as host time")
        traj_read = r
        reports.append(r.report)
        break
    traj = trajectory_columns(traj_read.track) if traj_read is not None else None
    if traj is not None:
        traj = _monotonic(traj, "trajectory", traj_read.report)

    # IMU (WitMotion)
    imu_stream = read_byte_stream(folder, "imu", ".witmotion")
    if imu_stream.data:
        progress(0.3, "reading IMU")
        imu, rep = read_witmotion(imu_stream.data, imu_stream.index if len(imu_stream.index) else None,
                                  source=folder / "imu" / "imu.witmotion")
        for problem in imu_stream.problems:
            rep.note(problem)
        reports.append(rep)

    # frame streams
    progress(0.45, "reading frame indexes")
    for stream in ("stereo", "camera", "lidar"):
        idx = folder / stream / "index.csv"
        if stream not in sensors and not idx.is_file():
            continue
        rep = ReadReport(source=str(idx), kind=f"frames_{stream}")
        if not idx.is_file():
            rep.note(f"{stream}: listed in the manifest but {idx.name} is missing")
            reports.append(rep)
            continue
        cols = _read_csv(idx)
        missing = [c for c in FRAME_COLUMNS[stream] if c not in cols]
        if missing:
            rep.note(f"{stream}: {idx.name} has no column {', '.join(missing)} "
                     f"(expected {', '.join(FRAME_COLUMNS[stream])}): stream not imported")
            reports.append(rep)
            continue
        cols = _integer_columns(cols, rep)
        if stream == "stereo":
            c = {"frame": cols["frame"], "host_time_ns": cols["host_time_ns"],
                 "file": cols["left"].astype(object), "file_right": cols["right"].astype(object),
                 "clock_offset_ns": np.zeros(len(cols["frame"]), np.int64)}
        elif stream == "camera":
            n = len(cols["frame"])
            c = {"frame": cols["frame"], "host_time_ns": np.full(n, -1, np.int64),
                 "device_time_ns": cols["device_time_ns"], "file": cols["file"].astype(object),
                 "clock_offset_ns": np.zeros(n, np.int64)}
            rep.note("camera: own clock; host times are set by Sync streams")
        else:
            c = {"frame": cols["scan"], "host_time_ns": cols["host_time_ns"],
                 "sensor_time_ns": cols["sensor_time_ns"], "file": cols["file"].astype(object),
                 "clock_offset_ns": np.zeros(len(cols["scan"]), np.int64)}
        key = "device_time_ns" if stream == "camera" else "host_time_ns"
        c = _monotonic(c, stream, rep, key=key)
        ok = _check_frames(folder / stream, c["file"], rep, decode=check_images and stream != "lidar")
        if stream == "stereo":
            ok &= _check_frames(folder / stream, c["file_right"], rep, decode=False)
        c = {k: np.asarray(v)[ok] for k, v in c.items()}
        frames[stream] = _geotag_frames(c, traj, max_gap_s)
        rep.records = len(c["frame"])
        rep.set_span(c[key])
        flags = frames[stream]["geotag"]
        for fl in set(flags) - {"interpolated"}:
            rep.skip(f"not geotagged: {fl}", int(np.sum(flags == fl)))
        reports.append(rep)
    # audio and calibration: recorded as info for sync and calibration
    aud = folder / "audio" / "index.csv"
    if aud.is_file():
        rep = ReadReport(source=str(aud), kind="audio")
        a = _integer_columns(_read_csv(aud), rep)
        if {"host_time_ns", "sample"} <= set(a) and len(a["sample"]) and a["host_time_ns"].dtype == np.int64:
            info["audio"] = {"recorder": "audio/recorder.wav", "host_time_ns": int(a["host_time_ns"][0]),
                             "sample": int(a["sample"][0]),
                             "sample_rate": sensors.get("audio", {}).get("sample_rate")}
        else:
            rep.note("audio/index.csv has no sample,host_time_ns row: the audio has no host time")
        reports.append(rep)
    cal = folder / "calibration" / "target.json"
    if cal.is_file():
        try:
            info["calibration_target"] = json.loads(cal.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise UserError(f"{cal} is not readable JSON ({err}): fix it, or remove it to import "
                            "the recording without its calibration target.") from err
    return StreamsRead(trajectory=traj, frames=frames, imu=imu, info=info, reports=reports)


def read_witmotion(data, index_rows=None, source="<bytes>"):
    """Decode a WitMotion byte stream; ``index_rows`` (N, 3) host_time_ns,
    offset, length give each sample its host time."""
    arrays, stats = witmotion.decode_records(data)   # {type: structured array with "offset"}, counters
    rep = ReadReport(source=str(source), kind="imu")
    rep.drop("bad checksum", stats["bad_checksum"])
    rep.drop("truncated packet", 1 if stats["truncated_bytes"] else 0)
    if stats["skipped_bytes"]:
        rep.note(f"{stats['skipped_bytes']} bytes outside valid packets skipped")
    acc = arrays["accel"]
    n = len(acc)
    if n == 0:
        rep.note("no accelerometer packet")
        return None, rep
    off = acc["offset"].astype(np.int64)
    cols = {"sample": np.arange(n, dtype=np.int64), "offset": off,
            "ax": acc["ax"], "ay": acc["ay"], "az": acc["az"]}

    def attach(kind, names, window=5 * witmotion.PACKET_LEN):
        a = arrays[kind]
        if len(a) == 0:
            return
        o = a["offset"].astype(np.int64)
        j = np.searchsorted(o, off)                    # first packet of that kind after the accel packet
        jc = np.clip(j, 0, len(o) - 1)
        near = (j < len(o)) & (o[jc] - off < window)
        for nm in names:
            v = np.full(n, np.nan)
            v[near] = a[nm][jc[near]]
            cols[nm] = v

    attach("gyro", ("wx", "wy", "wz"))
    attach("angle", ("roll", "pitch", "yaw"))
    attach("mag", ("hx", "hy", "hz"))
    t = arrays["time"]
    if len(t):
        o = t["offset"].astype(np.int64)
        j = np.searchsorted(o, off, side="right") - 1
        near = (j >= 0) & (off - o[np.clip(j, 0, None)] <= 2 * witmotion.PACKET_LEN)
        dev = np.full(n, np.nan)
        dev[near] = t["device_time_s"][j[near]]
        cols["device_time_s"] = dev
    if index_rows is not None:
        cols["host_time_ns"] = host_index.host_time_of_messages(index_rows, start=off,
                                                                length=witmotion.PACKET_LEN)
    else:
        rep.note("no host index: IMU samples have no host time")
        cols["host_time_ns"] = np.full(n, -1, np.int64)
    cols = _monotonic(cols, "imu", rep)
    rep.records = len(cols["sample"])
    rep.set_span(cols["host_time_ns"][cols["host_time_ns"] > 0])
    return cols, rep


# --------------------------------------------------------------- single sources
def _single_source(kind, path, metadata, check_images, max_gap_s, progress) -> StreamsRead:
    path = Path(path)
    info = {"source": str(path), "source_kind": kind}
    traj, frames, reports = None, {}, []
    if kind in ("ubx", "nmea"):
        r = read_gnss(path, progress=progress)
        traj = trajectory_columns(r.track)
        reports.append(r.report)
        info["messages"] = r.messages
    elif kind == "gpx":
        r = read_gpx(path)
        traj = trajectory_columns(r.track)
        reports.append(r.report)
    elif kind == "datapoints":
        r = read_datapoints(path)
        traj = trajectory_columns(r.gnss.track)
        # the frame of each row is geotagged by the row itself (its index names the video frame)
        frames["video"] = {"frame": r.frame, "host_time_ns": r.gnss.track.host_time_ns,
                           "video_time_s": r.frame / r.fps, "file": np.array([f"{i:04d}" for i in r.frame], dtype=object),
                           "clock_offset_ns": np.zeros(len(r.frame), np.int64),
                           "lat": r.gnss.track.lat, "lon": r.gnss.track.lon,
                           "heading": r.gnss.track.heading,
                           "geotag": np.full(len(r.frame), "row position", dtype=object)}
        reports.append(r.report)
        info.update(fps=r.fps, video_start_system_s=r.video_start_system_s,
                    anchor_uncertainty_s=r.anchor_uncertainty_s)
    elif kind == "images":
        r = read_image_folder(path, check_decode=check_images, progress=progress)
        reports.append(r.report)
        n = len(r.files)
        t = np.array([i.utc_ns if i.utc_ns is not None else -1 for i in r.info], np.int64)
        frames["images"] = {"frame": np.arange(n, dtype=np.int64), "host_time_ns": t,
                            "file": np.array([Path(f).name for f in r.files], dtype=object),
                            "clock_offset_ns": np.zeros(n, np.int64),
                            "lat": np.array([i.lat for i in r.info]), "lon": np.array([i.lon for i in r.info]),
                            "heading": np.array([i.track for i in r.info]),
                            "geotag": np.array(["exif" if np.isfinite(i.lat) else "no EXIF GPS" for i in r.info], dtype=object)}
        if r.gnss is not None:
            traj = trajectory_columns(r.gnss.track)
        if r.local_minus_utc_s is not None:
            info["camera_local_minus_utc_s"] = r.local_minus_utc_s
    elif kind == "ouster":
        r = read_ouster_pcap(path, metadata, progress=progress)
        reports.append(r.report)
        n = len(r.scans)
        frames["lidar"] = {"frame": np.array([s.frame_id for s in r.scans], np.int64),
                           "host_time_ns": np.array([s.t_first_ns for s in r.scans], np.int64),
                           "sensor_time_ns": np.array([s.t_first_ns for s in r.scans], np.int64),
                           "sensor_time_last_ns": np.array([s.t_last_ns for s in r.scans], np.int64),
                           "valid_columns": np.array([s.valid_columns for s in r.scans], np.int64),
                           "complete": np.array([s.complete for s in r.scans], bool),
                           "points": np.array([s.points for s in r.scans], np.int64),
                           "file": np.full(n, path.name, dtype=object),
                           "clock_offset_ns": np.zeros(n, np.int64)}
        frames["lidar"] = _geotag_frames(frames["lidar"], None, max_gap_s)
        info.update(lidar={"product": r.product, "serial": r.serial, "beams": r.beams,
                           "columns": r.columns, "mode": r.mode, "metadata": r.metadata})
    elif kind == "pointclouds":
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".pcd")
        rep = ReadReport(source=str(path), kind="pointclouds")
        ok = []
        for i, f in enumerate(files):
            progress(i / len(files), f"checking {f.name}")
            try:
                read_scan(f)
                ok.append(f)
            except Exception:  # noqa: BLE001 - a damaged file is counted, not fatal
                rep.drop("unreadable PCD")
        if not ok:
            raise UserError(f"None of the {len(files)} PCD files in {path} is readable.")
        rep.records = len(ok)
        rep.note("no time index: scans are numbered in name order")
        n = len(ok)
        frames["lidar"] = _geotag_frames({"frame": np.arange(n, dtype=np.int64), "host_time_ns": np.full(n, -1, np.int64),
                                          "file": np.array([f.name for f in ok], dtype=object),
                                          "clock_offset_ns": np.zeros(n, np.int64)}, None, max_gap_s)
        reports.append(rep)
    elif kind == "video":
        r = read_video(path)
        reports.append(r.report)
        n = r.frames
        frames["video"] = _geotag_frames({"frame": np.arange(n, dtype=np.int64), "host_time_ns": np.full(n, -1, np.int64),
                                          "video_time_s": np.arange(n) / r.fps,
                                          "file": np.full(n, Path(path).name, dtype=object),
                                          "clock_offset_ns": np.zeros(n, np.int64)}, None, max_gap_s)
        info.update(video={"fps": r.fps, "width": r.width, "height": r.height})
    elif kind == "wav":
        r = read_wav(path)
        reports.append(r.report)
        info.update(audio={"recorder": str(path), "sample_rate": r.rate, "duration_s": r.duration_s})
    return StreamsRead(trajectory=traj, frames=frames, imu=None, info=info, reports=reports)


# --------------------------------------------------------------- entry point
def import_recording(input_path, output_gpkg, metadata=None, check_images: bool = True,
                     max_gap_s: float = 5.0, progress=SILENT) -> ImportResult:
    try:
        return _import(input_path, output_gpkg, metadata, check_images, max_gap_s, progress)
    except OSError as err:      # the file system refused a read: name the file and the cause
        name = err.filename or input_path
        cause = "a symbolic link loop" if err.errno == errno.ELOOP else (err.strerror or str(err))
        raise UserError(f"Cannot read {name}: {cause}. Check the file and its permissions, "
                        "then import again.") from err


def _import(input_path, output_gpkg, metadata, check_images, max_gap_s, progress) -> ImportResult:
    kind = detect_source(input_path)
    progress(0.0, f"importing {kind}")
    read_progress = progress.sub(0.0, 0.7)
    if kind == "recording":
        read = read_recording(input_path, check_images=check_images, max_gap_s=max_gap_s,
                              progress=read_progress)
    else:
        read = _single_source(kind, input_path, metadata, check_images, max_gap_s, read_progress)
    traj, frames, imu, info, reports = read.trajectory, read.frames, read.imu, read.info, read.reports
    if traj is not None and len(traj["host_time_ns"]) == 0:
        gnss_reps = [r for r in reports if r.kind in ("ubx", "nmea", "gnss")]
        dropped = sum(r.n_dropped for r in gnss_reps)
        epochs = sum(r.n_skipped for r in gnss_reps)
        raise UserError(f"The GNSS log has no fix: {epochs} epochs without a position fix, "
                        f"{dropped} records dropped. Nothing to geotag with; record where the "
                        "receiver sees the sky, or import the other streams without GNSS.")
    if traj is None and not frames and kind != "wav":
        raise UserError(f"Nothing importable in {input_path}: " +
                        "; ".join(n for r in reports for n in r.notes) or "no stream found.")
    if traj is None:
        traj = {"host_time_ns": np.zeros(0, np.int64), "lat": np.zeros(0), "lon": np.zeros(0)}
    info["import_reports"] = [r.as_dict() for r in reports]
    progress.check()
    S.write_session(output_gpkg, traj, frames, imu=imu, info=info, progress=progress.sub(0.7, 1.0))
    counts = {"trajectory": int(len(traj["host_time_ns"]))}
    counts.update({S.frames_layer(k): int(len(v["host_time_ns"])) for k, v in frames.items()})
    if imu is not None:
        counts["imu"] = int(len(imu["sample"]))
    return ImportResult(path=str(output_gpkg), kind=kind, reports=reports, counts=counts)
