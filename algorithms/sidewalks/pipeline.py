"""street2gis:segment_sidewalks, the core: per-frame walkable masks (sidewalk,
crosswalk) of each sensor of a session (the wide camera, the stereo camera's
left image, the LiDAR's reflectivity + range image), written as PNGs and
listed in the session's ``sidewalk_masks_<sensor>`` layer; the masks
projected into the map (project.py) and fused into a polygon layer (through
algorithms/gis/raster_to_polygons.py) and a coverage raster; scored against
the world's truth when the session is simulated (evaluate.py)."""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, atomic_write_text, scratch_dir
from ..outputs import check_output_path
from ..progress import SILENT, UserError
from .evaluate import confusion, scores
from .masks import SENSORS, SidewalkModel
from .project import (Fusion, camera_ground, doppler_positions, imu_headings, lidar_ground, track_headings,
                      track_positions, walkable_ground_depth)
from .register import FrameCells, register, shifted

FUSION_ORDER = ("lidar", "stereo", "camera")     # the most exact geometry first (Fusion.combined)
TRACK_SMOOTHING_S = 1.0      # s either side: the fixes a frame's position is fitted to (track_positions)
DOPPLER_ANCHOR_S = 60.0      # s either side: the fixes the integrated velocity is anchored to (doppler_positions;
                             # about a standalone fix's error correlation time; chosen on tuning rides 17-20, 27)
IMU_OFFSET_S = 60.0          # s either side: the IMU yaw's offset to the track's course (imu_headings)

SENSOR_CHOICES = SENSORS + ("all",)
DEPTH_CHOICES = ("ground", "mono", "stereo", "lidar")
MASK_LAYER = "sidewalk_masks_{}"
WALKABLE_CODE = 2            # the class table's sidewalk: the polygons' class (sidewalks and crosswalks)


@dataclass
class SensorRun:
    sensor: str
    model: str
    frames: list = field(default_factory=list)     # per frame: {frame, file, walkable_percent, scores...}
    confusion: list = field(default_factory=lambda: [0, 0, 0, 0])
    seconds: dict = field(default_factory=lambda: {"mask": 0.0, "projection": 0.0, "read": 0.0})

    def summary(self):
        out = {"sensor": self.sensor, "model": self.model, "frames": len(self.frames),
               "seconds_per_frame": {k: v / max(len(self.frames), 1) for k, v in self.seconds.items()}}
        scored = [f for f in self.frames if "dice" in f]
        if scored:
            out["pooled"] = scores(*self.confusion)
            out["mean_per_frame"] = {k: float(np.mean([f[k] for f in scored]))
                                     for k in ("dice", "fw_accuracy", "mean_iou")}
            worst = min(scored, key=lambda f: f["dice"])
            out["worst_frame"] = {"frame": worst["frame"], "dice": worst["dice"]}
            out["frames_scored"] = len(scored)
        return out


@dataclass
class SidewalkResult:
    output: str
    coverage: str | None
    masks: str
    runs: list
    n_polygons: int
    area_m2: float
    crs: str
    truth: str | None = None
    polygon_iou: dict | None = None
    report: str | None = None
    log: list = field(default_factory=list)
    registration: dict | None = None        # the shifts applied to register the frames to ORTHOPHOTO
    frame_shifts: dict | None = None        # (sensor, frame) -> (dE, dN) m
    frame_cells: dict | None = None         # keep_frame_cells: {"records": [FrameCells], "grid": Fusion, "epsg"}

    def summary(self):
        return {"output": self.output, "coverage": self.coverage, "masks": self.masks, "crs": self.crs,
                "polygons": self.n_polygons, "walkable_area_m2": self.area_m2, "truth": self.truth,
                "polygon_iou": self.polygon_iou, "sensors": [r.summary() for r in self.runs],
                "registration": self.registration}


def _sensors(gpkg, sensor):
    from .. import session as S
    streams = S.frame_streams(gpkg)
    if sensor not in SENSOR_CHOICES:
        raise UserError(f"SENSOR must be one of {', '.join(SENSOR_CHOICES)}, not {sensor!r}.")
    if sensor == "all":
        found = [s for s in SENSORS if s in streams]
        if not found:
            raise UserError(f"The session {gpkg} has none of the layers frames_camera, frames_stereo, "
                            "frames_lidar; import a recording with a camera, stereo camera or LiDAR.")
        return found
    if sensor not in streams:
        raise UserError(f"SENSOR {sensor}: the session {gpkg} has no frames_{sensor} layer; it has "
                        f"{', '.join('frames_' + s for s in streams) or 'no frame layer'}.")
    return [sensor]


def mount_height(manifest_sensors, sensor, default):
    """The camera's height above the road: the rig manifest's ``mount_height_m`` of the sensor
    (the recorder writes it), else ``default`` (the rig's usual 1.2 m)."""
    try:
        value = float((manifest_sensors.get(sensor) or {}).get("mount_height_m") or default)
    except (TypeError, ValueError):
        return default
    return value if 0.3 <= value <= 5.0 else default


def _frame_id(frame):
    return int(str(frame.name).split()[-1])


def _lidar_frames(gpkg):
    """(frame id, host_time_ns, lon, lat, heading, scan path) of the session's LiDAR scans with a position."""
    from .. import session as S
    info = S.read_info(gpkg)
    rec = Path(info.get("recording") or "")
    t = S.read_layer(gpkg, S.frames_layer("lidar"))
    heading = t["heading"] if "heading" in t else np.full(len(t["frame"]), np.nan)
    out = [(int(t["frame"][i]), int(t["host_time_ns"][i]), float(t["geom_lon"][i]), float(t["geom_lat"][i]),
            float(heading[i]), rec / "lidar" / str(t["file"][i])) for i in range(len(t["frame"]))
           if np.isfinite(t["geom_lon"][i]) and np.isfinite(t["geom_lat"][i]) and np.isfinite(heading[i])]
    if not out:
        raise UserError(f"No LiDAR scan of {gpkg} has a position and heading; run Sync streams first.")
    return out


def _calibration(gpkg):
    from .. import session as S
    rows = [r for r in S.read_calibration(gpkg) if r["name"] == "lidar_to_camera" and r.get("value")]
    if not rows:
        return None
    v = rows[-1]["value"]
    return np.array(v["R"], float), np.array(v["t"], float)


def camera_frames(gpkg, stream, depth):
    """(Frame, host_time_ns) of a camera stream's frames with a position (frames_from_session)."""
    from .. import session as S
    from ..street2gis.frames import frames_from_session
    try:
        frames = frames_from_session(gpkg, depth_source="mono" if depth in ("ground", "mono") else depth,
                                     stream=stream)
    except UserError as err:
        if "position" in str(err):
            raise UserError(f"{err} The {stream} frames are placed by their time on the track: run Sync "
                            "streams on the session first.") from err
        raise
    t = S.read_layer(gpkg, S.frames_layer(stream))
    host = dict(zip((int(v) for v in t["frame"]), (int(v) for v in t["host_time_ns"])))
    return [(f, host.get(_frame_id(f), 0)) for f in frames]


def lidar_image(scan):
    """A scan (read_scan dict) -> the LiDAR model's input (2, beams, columns): reflectivity, range (m)."""
    if "reflectivity" not in scan:
        raise UserError("The LiDAR scans carry no reflectivity field; the LiDAR sidewalk model needs it.")
    rng = scan["range"].astype(np.float32) / 1000.0 if "range" in scan else np.linalg.norm(scan["xyz"], axis=-1)
    return np.stack([scan["reflectivity"].astype(np.float32), rng.astype(np.float32)])


def segment_sidewalks(session, sensor="all", depth_source="ground", output=None, coverage=None, masks=None,
                      report=None, models=None, truth=None, update_session=True, max_frames=None,
                      truth_masks=False, orthophoto=None, keep_frame_cells=False, progress=SILENT):
    """Masks, projection, fusion, polygons (module doc). ``models``: {sensor: ONNX path} (default the
    shipped ones); ``masks``: the folder of the PNG masks (default ``<session>_sidewalks`` beside it);
    ``max_frames``: at most this many frames per sensor, evenly spaced (None: all); ``truth``: a
    simulated session's truth (algorithms/simulation/sidewalk_truth.py SimulatedTruth) to score against;
    ``truth_masks``: the truth's labels instead of the models' masks (the geometry's ceiling, bench only);
    ``orthophoto``: a raster of the area; the frames' positions are then registered to it before the
    fusion (register.py) and the shifts applied are in the result and the report; ``keep_frame_cells``:
    every frame's cells (before any shift), the grid and the EPSG code in ``result.frame_cells``
    (the bench scores other shifts of the same frames with them)."""
    from .. import session as S

    if not session or not Path(session).is_file():
        raise UserError(f"INPUT: the session GeoPackage {session} does not exist.")
    S.open_session(session)
    if depth_source not in DEPTH_CHOICES:
        raise UserError(f"DEPTH_SOURCE must be one of {', '.join(DEPTH_CHOICES)}, not {depth_source!r}.")
    if output is None or not str(output).lower().endswith(".gpkg"):
        raise UserError(f"OUTPUT must be a GeoPackage (.gpkg), not {Path(str(output)).name}.")
    output = check_output_path(output)
    if coverage:
        if not str(coverage).lower().endswith((".tif", ".tiff")):
            raise UserError(f"OUTPUT_COVERAGE must be a GeoTIFF (.tif), not {Path(coverage).name}.")
        coverage = check_output_path(coverage, parameter="OUTPUT_COVERAGE")
    sensors = _sensors(session, sensor)
    if orthophoto and not Path(orthophoto).is_file():
        raise UserError(f"ORTHOPHOTO: the raster {orthophoto} does not exist.")
    if truth_masks and truth is None:
        raise UserError("truth_masks needs the simulated session's truth.")
    models = dict(models or {})
    if depth_source in ("stereo", "lidar") and sensor == "camera":
        raise UserError(f"DEPTH_SOURCE {depth_source} is the stereo camera's (its pair, or the LiDAR through the "
                        "LiDAR-camera calibration); the wide camera has neither. Use ground or mono.")
    nets = {s: SidewalkModel(s, models.get(s)) for s in sensors}     # a bad model is refused before any work
    masks = Path(masks) if masks else Path(session).with_name(Path(session).stem + "_sidewalks")
    check_output_path(masks, parameter="OUTPUT_MASKS", folder=True)
    with scratch_dir(masks, "street2gis-masks") as stage:
        result, layers = _segment(session, sensors, depth_source, output, coverage, masks, Path(stage), nets,
                                  truth, max_frames, truth_masks, progress, orthophoto, keep_frame_cells)
        for s in sensors:        # the masks go into place once everything else is written
            (masks / s).mkdir(exist_ok=True)
            for png in sorted((Path(stage) / s).glob("*.png")):
                os.replace(png, masks / s / png.name)
    if update_session:
        S.update_session(session, replace_layers=layers)
    if report:
        result.report = write_report(report, result)
    progress(1.0, "sidewalks done")
    return result


def _segment(session, sensors, depth_source, output, coverage, masks, stage, nets, truth, max_frames, truth_masks,
             progress, orthophoto=None, keep_frame_cells=False):
    from pyproj import Transformer

    from .. import session as S
    from ..camera.depth import MonoDepth, lidar_depth, stereo_depth
    from ..camera.images import read_rgb
    from ..geo import utm_epsg
    from ..io.camera_images import Undistorter
    from ..sensors.pointcloud import read_scan
    info = S.read_info(session)
    manifest_sensors = (info.get("manifest") or {}).get("sensors", {})
    traj = S.read_layer(session, S.TRAJECTORY)
    lat0 = float(np.nanmean(traj["geom_lat"])) if len(traj.get("geom_lat", [])) else None
    lon0 = float(np.nanmean(traj["geom_lon"])) if lat0 is not None else None
    if lat0 is None or not np.isfinite(lat0):
        raise UserError(f"The session {session} has no trajectory fixes to place the frames on the map.")
    epsg = utm_epsg(lat=lat0, lon=lon0)
    to_map = Transformer.from_crs(4326, epsg, always_xy=True)
    east, north = to_map.transform(traj["geom_lon"], traj["geom_lat"])
    ok = np.isfinite(east) & np.isfinite(north)
    grid = Fusion.around(np.asarray(east)[ok], np.asarray(north)[ok])
    fusions = {}
    track_ns = traj["host_time_ns"][ok]
    east, north = np.asarray(east)[ok], np.asarray(north)[ok]
    velocity = None          # the receiver's speed and heading of motion, where the track has them
    if "speed" in traj and "heading" in traj and np.isfinite(np.asarray(traj["heading"], float)[ok]).any():
        velocity = (np.asarray(traj["speed"], float)[ok], np.asarray(traj["heading"], float)[ok])
    imu = S.read_layer(session, "imu") if "imu" in S.layer_names(session) else {}
    if not ("yaw" in imu and "host_time_ns" in imu and len(imu["yaw"]) > 1):
        imu = None
    mono = MonoDepth() if depth_source == "mono" else None
    calib = _calibration(session)
    runs, layers, log = [], {}, []
    records = []         # every frame's cells, for the registration to the orthophoto
    for si, s in enumerate(sensors):
        sub = progress.sub(si / len(sensors), (si + 1) / len(sensors))
        run = SensorRun(s, nets[s].name)
        fusion = fusions[s] = grid.empty_like()
        folder = stage / s
        folder.mkdir(parents=True, exist_ok=True)
        depth = depth_source if s == "stereo" or depth_source in ("ground", "mono") else "ground"
        if s == "lidar":
            items = _lidar_frames(session)
        else:
            if depth != depth_source:
                log.append(f"{s}: DEPTH_SOURCE {depth_source} is the stereo camera's; the {s} frames are "
                           "projected on the ground plane")
            items = camera_frames(session, s, depth)
        if max_frames and len(items) > max_frames:
            items = [items[i] for i in np.linspace(0, len(items) - 1, max_frames).round().astype(int)]
        # headings from the track itself (standing still, GNSS course over ground is noise), steadied by
        # the IMU's yaw where the session has one
        course = track_headings(track_ns, east, north, [it[1] for it in items])
        if imu is not None:
            steady = imu_headings(imu["host_time_ns"], imu["yaw"], track_ns, east, north, [it[1] for it in items],
                                  IMU_OFFSET_S)
            course = np.where(np.isfinite(steady), steady, course)
        # positions: the receiver's velocity integrated, anchored to the fixes of the minute around the
        # frame (the fixes' slowly wandering error shared by neighbouring frames); without velocities the
        # fixes near the frame's time, their noise averaged out
        times = [it[1] for it in items]
        place = (doppler_positions(track_ns, east, north, *velocity, times, DOPPLER_ANCHOR_S, TRACK_SMOOTHING_S)
                 if velocity is not None else track_positions(track_ns, east, north, times, TRACK_SMOOTHING_S))
        undistort = Undistorter(manifest_sensors.get(s, {})) if s == "camera" else None
        rows = {"frame": [], "host_time_ns": [], "file": [], "walkable_percent": [], "dice": []}
        lonlat = ([], [])
        for k, item in enumerate(items):
            progress.check()
            t0 = time.perf_counter()
            if s == "lidar":
                fid, host, lon, lat, heading, path = item
                scan = read_scan(path)
                x_in = lidar_image(scan)
            else:
                frame, host = item
                fid, lon, lat, heading, path = _frame_id(frame), frame.lon, frame.lat, frame.heading_deg, frame.image
                height = mount_height(manifest_sensors, s, frame.camera_height_m)
                rgb = read_rgb(path)
                x_in = rgb
            read_s = time.perf_counter() - t0
            true = None
            if truth is not None:
                true = truth.lidar_labels(fid) if s == "lidar" else truth.camera_labels(s, path)
            if truth_masks and true is None:
                continue
            t1 = time.perf_counter()        # rendering the truth's labels is no part of the step's time
            prob = true.astype(np.float32) if truth_masks else nets[s](x_in[None])[0]
            t2 = time.perf_counter()
            mask = nets[s].mask(prob)        # the truth's labels are 0 / 1: any threshold keeps them
            name = f"{fid:06d}.png"
            _write_png(folder / name, mask)
            x, y = to_map.transform(lon, lat)
            if track_ns[0] <= host <= track_ns[-1]:
                x, y = float(place[0][k]), float(place[1][k])
            if np.isfinite(course[k]):
                heading = float(course[k])
            if s == "lidar":
                pe, pn, pp = lidar_ground(scan["xyz"], prob, x, y, heading, calib)
            else:
                pinhole_prob, pinhole_rgb = (undistort(prob), undistort(rgb)) if undistort is not None else (prob, rgb)
                h, w = prob.shape
                if depth == "ground":
                    z = walkable_ground_depth(pinhole_prob, frame.intrinsics, height)
                elif depth == "mono":
                    import cv2
                    z = cv2.resize(mono(pinhole_rgb[None])[0], (w, h), interpolation=cv2.INTER_NEAREST)
                elif depth == "stereo":
                    z = stereo_depth(rgb, read_rgb(frame.right), frame.intrinsics[0], frame.baseline_m)
                else:
                    fx, fy, cx, cy = frame.intrinsics
                    R, tr = frame.lidar_to_camera
                    z = lidar_depth(read_scan(frame.lidar)["xyz"], R, tr,
                                        np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), (h, w))
                pe, pn, pp = camera_ground(pinhole_prob, z, frame.intrinsics, x, y, height, heading)
            cells = fusion.frame_cells(pe, pn, pp)
            fusion.add_cells(*cells, weight=fusion.range_weights(cells[0], cells[1], x, y))
            if orthophoto or keep_frame_cells:
                records.append(FrameCells(s, fid, host, *cells, x=x, y=y))
            t3 = time.perf_counter()
            run.seconds["read"] += read_s
            run.seconds["mask"] += t2 - t1
            run.seconds["projection"] += t3 - t2
            entry = {"frame": fid, "file": str(masks / s / name), "walkable_percent": float(100 * mask.mean())}
            if true is not None:
                if true.shape == mask.shape:
                    c = confusion(mask, true)
                    run.confusion = [a + b for a, b in zip(run.confusion, c)]
                    entry.update(scores(*c))
            run.frames.append(entry)
            rows["frame"].append(fid)
            rows["host_time_ns"].append(host)
            rows["file"].append(_relative(masks / s / name, Path(session).parent))
            rows["walkable_percent"].append(entry["walkable_percent"])
            rows["dice"].append(entry.get("dice", np.nan))
            lonlat[0].append(lon)
            lonlat[1].append(lat)
            sub((k + 1) / len(items), f"{s} frame {k + 1}/{len(items)}")
        layers[MASK_LAYER.format(s)] = ({k: np.asarray(v, dtype=np.int64 if k in ("frame", "host_time_ns") else
                                                        (object if k == "file" else np.float64))
                                         for k, v in rows.items()}, (np.asarray(lonlat[0]), np.asarray(lonlat[1])))
        runs.append(run)
        summ = run.summary()
        line = f"{s}: {len(run.frames)} frames masked ({run.model})"
        if "pooled" in summ:
            line += (f"; against the world's truth: Dice {summ['pooled']['dice']:.4f} pooled, "
                     f"{summ['mean_per_frame']['dice']:.4f} mean per frame (worst frame {summ['worst_frame']['frame']}: "
                     f"{summ['worst_frame']['dice']:.4f})")
        log.append(line)
    registration = None
    if orthophoto and records:
        progress(0.97, "registering the frames to the orthophoto")
        shifts, registration = register(records, grid, epsg, orthophoto, progress=progress)
        fusions.update(shifted(records, shifts, grid))
        for run in runs:           # the report lists each frame's shift
            for entry in run.frames:
                entry["shift_m"] = list(registration.shift_m.get((run.sensor, entry["frame"]), (0.0, 0.0)))
        r = registration.summary()
        log.append(f"orthophoto: {r['frames_shifted']} of {r['frames']} frames shifted (mean "
                   f"{r['mean_shift_m'][0]:+.2f} m east, {r['mean_shift_m'][1]:+.2f} m north, at most "
                   f"{r['max_shift_m']:.2f} m); the whole ride's best shift {registration.whole_ride.get('shift_m')}")
    # the most exact geometry first: the LiDAR's own points, then the stereo camera, then the wide camera
    fusion = Fusion.combined([fusions[s] for s in FUSION_ORDER if s in fusions])
    if not int(fusion.seen.max()):
        raise UserError("No frame's walkable surface reached the map (no ground pixels in range); nothing to fuse.")
    n_poly, area = _write_outputs(fusion, epsg, output, coverage)
    result = SidewalkResult(output=output, coverage=coverage, masks=str(masks), runs=runs, n_polygons=n_poly,
                            area_m2=area, crs=f"EPSG:{epsg}", truth=truth.name() if truth else None, log=log,
                            registration=registration.summary() if registration else None,
                            frame_shifts=registration.shift_m if registration else None,
                            frame_cells={"records": records, "grid": grid, "epsg": epsg} if keep_frame_cells else None)
    if truth is not None:
        result.polygon_iou = truth.polygon_iou(output, coverage=coverage)
        log.append(f"polygons: IoU {result.polygon_iou['iou']:.3f} with the world's sidewalks and crosswalks "
                   f"within {result.polygon_iou['corridor_m']:.0f} m of the route"
                   + (f" ({100 * result.polygon_iou['reference_seen_share']:.0f} % of them seen by a frame)"
                      if "reference_seen_share" in result.polygon_iou else ""))
    return result, layers


def _relative(path, base):
    try:
        return str(Path(path).resolve().relative_to(Path(base).resolve()))
    except ValueError:
        return str(path)


def _write_png(path, mask):
    import cv2
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp) + ".png", (mask * 255).astype(np.uint8)):
            raise UserError(f"Cannot write the mask {path}.")
        Path(str(tmp) + ".png").replace(tmp)


def _write_outputs(fusion, epsg, output, coverage):
    """The walkable polygons (GeoPackage) and, when asked, the coverage GeoTIFF."""
    import rasterio
    from rasterio.transform import Affine

    from ..gis.raster_to_polygons import raster_to_polygons
    from ..styles import ramp_qml
    share = fusion.share()
    codes = np.where(np.isnan(share), 255, np.where(share >= 0.5, WALKABLE_CODE, 0)).astype(np.uint8)
    transform = Affine(fusion.cell, 0, fusion.x0, 0, -fusion.cell, fusion.y0)
    profile = dict(driver="GTiff", width=fusion.cols, height=fusion.rows, crs=f"EPSG:{epsg}", transform=transform,
                   compress="deflate")
    with scratch_dir(Path(output).parent, "street2gis-sidewalks") as work:
        tmp = Path(work) / "walkable.tif"
        with rasterio.open(tmp, "w", count=1, dtype="uint8", nodata=255, **profile) as ds:
            ds.write(codes, 1)
        result = raster_to_polygons(tmp, output, classes=[WALKABLE_CODE], smooth_sigma_px=1.0, min_area_m2=2.0,
                                    simplify_m=0.1, confidence_raster_path=None)
    if coverage:
        with atomic_path(coverage) as tmp:
            with rasterio.open(tmp, "w", count=2, dtype="uint16", nodata=65535, **{**profile, "driver": "GTiff"}) as ds:
                ds.write(fusion.seen, 1)
                ds.write(np.where(np.isnan(share), 65535, np.round(100 * np.nan_to_num(share))).astype(np.uint16), 2)
                ds.set_band_description(1, "frames that saw the cell")
                ds.set_band_description(2, "walkable share of those frames (%)")
        vmax = max(int(np.percentile(fusion.seen[fusion.seen > 0], 95)), 2)
        atomic_write_text(Path(coverage).with_suffix(".qml"),
                          ramp_qml([(0, "#ffffff"), (vmax / 2, "#fdae61"), (vmax, "#d7191c")], " frames"))
    area = sum(c.area_m2 for c in result.classes.values())
    return int(result.n_polygons), float(area)


def write_report(path, result: SidewalkResult):
    """The run's figures as JSON (``<stem>.json``) and an HTML page (``path``)."""
    path = Path(path)
    data = result.summary()
    data["frames"] = {r.sensor: r.frames for r in result.runs}
    atomic_write_text(path.with_suffix(".json"), json.dumps(data, indent=1))
    rows = []
    for s in data["sensors"]:
        pooled, mean = s.get("pooled", {}), s.get("mean_per_frame", {})
        rows.append(f"<tr><td>{s['sensor']}</td><td>{s['frames']}</td>"
                    + "".join(f"<td>{pooled.get(k, float('nan')):.4f}</td>" for k in ("dice", "fw_accuracy", "mean_iou"))
                    + f"<td>{mean.get('dice', float('nan')):.4f}</td>"
                    + f"<td>{s.get('worst_frame', {}).get('dice', float('nan')):.4f}</td>"
                    + f"<td>{1000 * sum(s['seconds_per_frame'].values()):.0f}</td></tr>")
    iou = result.polygon_iou
    html = f"""<!doctype html><html><head><meta charset="utf-8"><title>Sidewalks</title></head><body>
<h1>Sidewalk segmentation</h1>
<p>Session truth: {result.truth or 'none (not a simulated session): masks and polygons only'}</p>
<table border="1" cellpadding="4"><tr><th>sensor</th><th>frames</th><th>Dice (pooled)</th>
<th>frequency-weighted accuracy</th><th>mean IoU</th><th>Dice (mean per frame)</th><th>worst frame Dice</th>
<th>ms per frame</th></tr>
{''.join(rows)}</table>
<p>Polygons: {result.n_polygons} ({result.area_m2:.0f} m²){'' if not iou else
f"; IoU {iou['iou']:.3f} with the reference sidewalks and crosswalks within {iou['corridor_m']:.0f} m of the route"}.</p>
{_registration_html(result.registration)}
</body></html>"""
    atomic_write_text(path, html)
    return str(path)


def _registration_html(reg):
    """The report's paragraph on the frames registered to the orthophoto (none without one)."""
    if not reg:
        return "<p>Frame positions: GNSS as recorded (no ORTHOPHOTO).</p>"
    whole = reg.get("whole_ride") or {}
    markov = (reg.get("parameters") or {}).get("smoother") == "markov"
    rows = "".join(
        f"<tr><td>{w['t_s']:.0f}</td><td>{w['cells']}</td><td>{'yes' if w.get('used') else 'no'}</td>"
        f"<td>{'' if 'best_shift_m' not in w else '%+.2f, %+.2f' % tuple(w['best_shift_m'])}</td>"
        f"<td>{w.get('margin', '')}</td>"
        + (f"<td>{'' if 'smoothed_shift_m' not in w else '%+.2f, %+.2f' % tuple(w['smoothed_shift_m'])}</td>"
           if markov else "") + "</tr>" for w in reg.get("windows", []))
    if markov:
        rule = ("each frame's shift is the track of a slowly wandering offset through every stretch's "
                "evidence (smoothed forward and backward over the ride)")
        cap = (reg.get("parameters") or {}).get("max_departure_m")
        if whole.get("applied") and cap is not None:
            rule += f", held within {cap:g} m of the whole ride's shift"
    else:
        rule = "used where a stretch has no clear peak" if whole.get("applied") else "not clear, not used"
    return (f"<h2>Frames registered to the orthophoto</h2><p>{reg['orthophoto']}: {reg['frames_shifted']} of "
            f"{reg['frames']} frames shifted, on average {reg['mean_shift_m'][0]:+.2f} m east and "
            f"{reg['mean_shift_m'][1]:+.2f} m north, at most {reg['max_shift_m']:.2f} m; the whole ride's best "
            f"shift {whole.get('shift_m')} (margin {whole.get('margin')}; {rule}).</p>"
            "<table border=\"1\" cellpadding=\"4\"><tr><th>stretch (s from the start)</th><th>cells</th>"
            "<th>used</th><th>best shift E, N (m)</th><th>margin</th>"
            + ("<th>track's shift E, N (m)</th>" if markov else "") + "</tr>" + rows + "</table>")
