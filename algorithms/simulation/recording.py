"""Render a complete recording folder (contract 1) of a ride through a
simulated world, plus its ground truth.

Everything goes to a hidden staging folder first and is moved into place at
the end, so a failed or cancelled run leaves nothing half-written.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pyproj import Transformer

from ..atomic import atomic_write_text, new_scratch_dir
from ..progress import SILENT, UserError
from ..sensors import host_index, pointcloud
from . import audio_sim, calibration_scene, gnss_sim, imu_sim
from .orthophoto import surface_albedo
from .realism import build_scene
from .render import CameraIntrinsics
from .route import plan_route
from .trajectory import DIRECTIONS, MotionProfile, simulate_motion
from .world import generate_world, layout_world, read_layout
from .world_files import write_world
from .traffic import TRAFFIC_LEVELS
from .world_model import SEASONS

FORMAT_VERSION = 1
# Host clock at t=0 of the ride (2024-09-22T09:00:00Z, the thesis's capture day).
HOST_EPOCH_NS = 1_726_995_600 * 1_000_000_000


@dataclass
class SimulationOptions:
    seed: int = 1
    route_length_m: float = 600.0
    season: str = "summer"
    direction: str = "both"
    stereo_fps: float = 2.0
    stereo_size: tuple = (256, 256)      # width, height
    stereo_hfov_deg: float = 90.0
    camera_fps: float = 2.0
    camera_size: tuple = (384, 288)
    camera_hfov_deg: float = 120.0
    lidar_hz: float = 1.0
    lidar_columns: int = 1024
    lidar_beams: int = 64
    gnss_hz: float = 10.0
    gnss_noise_m: float = 1.0
    imu_hz: float = 100.0
    audio_rate: int = 48000
    camera_audio_rate: int = 44100
    camera_height_m: float = 1.2
    # Realism (algorithms/simulation/realism.py); the defaults give the plain world.
    traffic: str = "none"                # none, light, busy
    furniture: bool = False              # lamps, poles, signs, bins, benches, bollards, fences, hedges
    orthophoto_changes: float = 0.0      # % of objects that differ in the orthophoto's epoch (0-50)
    camera_effects: bool = False         # exposure/white balance drift, blur, noise, JPEG, wide lens distortion
    motion: MotionProfile = field(default_factory=MotionProfile)
    layout: str = ""                     # a real layout file (.osm.pbf, .osm, .gpkg); "" = the procedural city
    extent: tuple | None = None          # (xmin, ymin, xmax, ymax, crs) of the layout to build; None = default
    route: str = ""                      # a line file to ride; "" = a planned loop of route_length_m
    irregular: bool = False              # the procedural city: curved and diagonal streets instead of the grid

    def validate(self):
        if self.route_length_m is None or not np.isfinite(self.route_length_m) or self.route_length_m <= 0:
            raise UserError(f"ROUTE_LENGTH must be a positive number of metres, not {self.route_length_m}.")
        if self.season not in SEASONS:
            raise UserError(f"SEASON must be one of {', '.join(SEASONS)}, not {self.season!r}.")
        if self.direction not in DIRECTIONS:
            raise UserError(f"DIRECTION must be one of {', '.join(DIRECTIONS)}, not {self.direction!r}.")
        if self.seed < 0:
            raise UserError(f"SEED must be 0 or more, not {self.seed}.")
        if self.traffic not in TRAFFIC_LEVELS:
            raise UserError(f"TRAFFIC must be one of {', '.join(TRAFFIC_LEVELS)}, not {self.traffic!r}.")
        if not 0.0 <= float(self.orthophoto_changes) <= 50.0:
            raise UserError(f"ORTHOPHOTO_CHANGES must be 0-50 %, not {self.orthophoto_changes}.")
        if not 0.3 <= float(self.camera_height_m) <= 5.0:
            raise UserError(f"CAMERA_HEIGHT must be 0.3-5 m, not {self.camera_height_m}.")
        if not 30.0 <= float(self.stereo_hfov_deg) <= 150.0:
            raise UserError(f"STEREO_HFOV must be 30-150 degrees, not {self.stereo_hfov_deg}.")
        if self.irregular and self.layout:
            raise UserError("CITY irregular is a procedural city: leave LAYOUT empty, or CITY at grid.")


def lidar_to_camera(seed):
    """Seeded LiDAR→camera extrinsics (X_cam = R·X_lidar + t). Both sensors are
    mounted level; the LiDAR sits above the camera, yawed by a small angle."""
    rng = np.random.default_rng([seed, 7])
    yaw = np.radians(rng.uniform(-3.0, 3.0))
    # LiDAR axes (x forward, y left, z up) in camera axes (x right, y down, z forward).
    perm = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    c, s = np.cos(-yaw), np.sin(-yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rotation = perm @ rz
    translation = np.array([rng.uniform(-0.05, 0.05), -rng.uniform(0.25, 0.35), -rng.uniform(0.0, 0.1)])
    return rotation, translation, float(np.degrees(yaw))


def beam_altitudes(beams):
    return np.linspace(22.5, -22.5, beams)


def _rig_axes(heading_deg):
    h = np.radians(heading_deg)
    forward = np.array([np.sin(h), np.cos(h), 0.0])
    right = np.array([np.cos(h), -np.sin(h), 0.0])
    return forward, right


def _camera_to_world(position, heading_deg, offset_cam):
    """A point given in the camera frame (x right, y down, z forward) in world."""
    forward, right = _rig_axes(heading_deg)
    up = np.array([0.0, 0.0, 1.0])
    return position + offset_cam[0] * right - offset_cam[1] * up + offset_cam[2] * forward


@dataclass
class SimulatedRecording:
    """The paths a simulation wrote."""
    world: str             # the truth folder
    recording: str         # the recording folder (contract 1)
    truth: str             # world/truth.json
    orthophoto: str
    classes: str
    reference: str         # the municipal-style reference layers (GeoPackage)


def simulate_recording(output, options=None, progress=SILENT) -> SimulatedRecording:
    """Write ``output/world`` and ``output/recording``; return their paths."""
    options = options or SimulationOptions()
    options.validate()
    # A bad layout or extent is refused before anything is written.
    layout = (read_layout(options.layout, extent=options.extent, seed=options.seed, progress=progress)
              if options.layout else None)
    output = Path(output)
    try:
        output.mkdir(parents=True, exist_ok=True)
        staging = new_scratch_dir(output, "street2gis-sim")   # PID-named: swept after a kill
    except OSError as err:
        raise UserError(f"Cannot write to the output folder {output}: {err.strerror}. "
                        "Choose a folder you can write to.") from err
    try:
        _simulate_into(staging, options, progress, layout)
        for name in ("world", "recording"):
            target = output / name
            if target.exists():
                shutil.rmtree(target)
            os.replace(staging / name, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    world_dir = output / "world"
    return SimulatedRecording(world=str(world_dir), recording=str(output / "recording"),
                              truth=str(world_dir / "truth.json"),
                              orthophoto=str(world_dir / "orthophoto.tif"),
                              classes=str(world_dir / "classes.tif"),
                              reference=str(world_dir / "reference.gpkg"))


def _simulate_into(root, opt, progress, layout=None):
    world_dir, rec = root / "world", root / "recording"
    world_dir.mkdir()
    rec.mkdir()
    rng = np.random.default_rng([opt.seed, 1])

    progress(0.0, "generating the world")
    world = (layout_world(layout, seed=opt.seed) if layout is not None
             else generate_world(opt.seed, irregular=opt.irregular))
    progress(0.08, "planning the route")
    route = plan_route(world=world, walkways=layout.walkways if layout is not None else [],
                       route_path=opt.route, length_m=opt.route_length_m, direction=opt.direction,
                       progress=progress)
    traj = simulate_motion(route, opt.motion)
    progress(0.09, "traffic, furniture and the orthophoto's epoch")
    scene = build_scene(world, seed=opt.seed, traffic=opt.traffic, furniture=opt.furniture,
                        orthophoto_changes=opt.orthophoto_changes, camera_effects=opt.camera_effects,
                        route_xy=route)
    scene.traj = traj
    world_paths = write_world(world, world_dir, opt.season, orthophoto_world=scene.orthophoto_world,
                              changes=scene.changes)
    albedo = surface_albedo(scene.ride, opt.season)
    to_wgs84 = Transformer.from_crs(world.crs_epsg, 4326, always_xy=True)

    # Clocks (all estimated later by sync_streams, never read from here).
    host_minus_utc_s = float(rng.uniform(-0.5, 0.5))
    camera_minus_host_s = float(rng.uniform(-4000.0, -100.0))
    audio_start_s = -float(rng.uniform(0.5, 1.5))      # recorder starts before the ride
    camera_start_s = -float(rng.uniform(0.2, 1.0))     # camera video starts before the ride
    host_ns = lambda t: HOST_EPOCH_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731

    manifest = {"format": "street2gis-recording", "format_version": FORMAT_VERSION,
                "created_utc": "2024-09-22T11:00:00Z", "simulated": True,
                "host": {"name": "simulated-jetson", "clock": "CLOCK_REALTIME",
                         "time_base": "host_time_ns"},
                "sensors": {}}
    truth = {"format": "street2gis-truth", "format_version": FORMAT_VERSION, "seed": opt.seed,
             # The layout knobs only when used: the procedural city's truth stays as it was.
             "options": {k: v for k, v in asdict(opt).items()
                         if k != "motion" and (v or k not in ("layout", "extent", "route", "irregular"))},
             "crs_epsg": world.crs_epsg, "host_epoch_ns": HOST_EPOCH_NS,
             "clocks": {"host_minus_utc_s": host_minus_utc_s,
                        "camera_device_minus_host_s": camera_minus_host_s},
             "world_files": {k: os.path.basename(v) for k, v in world_paths.items()}}

    # --- GNSS and IMU byte streams --------------------------------------------------
    progress(0.1, "encoding GNSS and IMU")
    _write_gnss(rec, manifest, truth, traj, to_wgs84, opt, host_minus_utc_s)
    _write_imu(rec, manifest, truth, traj, opt)

    # --- cameras and LiDAR ----------------------------------------------------------
    rotation, translation, lidar_yaw = lidar_to_camera(opt.seed)
    stereo_k = CameraIntrinsics.from_hfov(*opt.stereo_size, opt.stereo_hfov_deg)
    camera_k = scene.wide_intrinsics(CameraIntrinsics.from_hfov(*opt.camera_size, opt.camera_hfov_deg),
                                     opt.camera_hfov_deg)
    truth["extrinsics"] = {"lidar_to_camera": {"R": rotation.tolist(), "t": translation.tolist(),
                                               "yaw_deg": lidar_yaw, "convention": "X_cam = R X_lidar + t"},
                           "stereo_baseline_m": 0.12,
                           "camera_height_m": opt.camera_height_m}
    truth["intrinsics"] = {"stereo": asdict(stereo_k), "camera": asdict(camera_k)}
    if scene.lens is not None:
        truth["intrinsics"]["camera_distortion"] = scene.lens_metadata()
    if scene.ride is not world or opt.camera_effects:
        truth["realism"] = scene.truth()
    _write_stereo(rec, world_dir, manifest, truth, scene, albedo, traj, stereo_k, opt, host_ns,
                  progress.sub(0.15, 0.55))
    _write_camera(rec, world_dir, manifest, truth, scene, albedo, traj, camera_k, opt,
                  camera_start_s, camera_minus_host_s, progress.sub(0.55, 0.75))
    _write_lidar(rec, manifest, truth, scene, traj, rotation, translation, lidar_yaw, opt, host_ns,
                 progress.sub(0.75, 0.93))

    # --- audio, calibration, truth --------------------------------------------------
    progress(0.93, "audio and calibration scene")
    _write_audio(rec, manifest, truth, traj, opt, audio_start_s, camera_start_s,
                 camera_minus_host_s, host_ns)
    _write_calibration(rec, truth, stereo_k, rotation, translation, opt)
    truth["trajectory"] = _trajectory_truth(traj, to_wgs84, host_ns)
    truth["landmarks"] = _landmark_truth(world, to_wgs84)
    _write_json(world_dir / "truth.json", truth)
    _write_json(rec / "recording.json", manifest)
    progress(1.0, "done")


def _rounded(obj, decimals=9):
    """Floats rounded to 1e-9: the last bit of a float differs between
    processes (BLAS/libm paths), and the same seed must give the same bytes."""
    if isinstance(obj, float):
        return round(obj, decimals)
    if isinstance(obj, dict):
        return {k: _rounded(v, decimals) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v, decimals) for v in obj]
    return obj


def _write_json(path, obj):
    atomic_write_text(path, json.dumps(_rounded(obj), indent=1))


def _write_gnss(rec, manifest, truth, traj, to_wgs84, opt, host_minus_utc_s):
    folder = rec / "gnss"
    folder.mkdir()
    epochs = np.arange(0.0, traj.duration, 1.0 / opt.gnss_hz)
    state = traj.at(epochs)
    lon, lat = to_wgs84.transform(state["x"], state["y"])
    utc = HOST_EPOCH_NS / 1e9 - host_minus_utc_s + epochs
    streams = gnss_sim.simulate_gnss(
        utc, np.asarray(lat), np.asarray(lon), np.full_like(epochs, 62.0), state["speed"],
        state["heading_deg"], rate_hz=opt.gnss_hz, noise_m=opt.gnss_noise_m, seed=opt.seed,
        host_offset_s=host_minus_utc_s, latency_s=0.04)
    streams.write(folder)
    manifest["sensors"]["gnss"] = {"model": "u-blox ZED-F9P (simulated)", "serial": f"SIM-F9P-{opt.seed:04d}",
                                   "rate_hz": opt.gnss_hz, "files": ["gnss/gnss.ubx", "gnss/gnss.nmea"]}
    truth["gnss"] = streams.truth()


def _write_imu(rec, manifest, truth, traj, opt):
    folder = rec / "imu"
    folder.mkdir()
    data, index_rows, imu_truth = imu_sim.simulate_imu(
        traj.t, traj.heading_deg, traj.speed, rate_hz=opt.imu_hz, seed=opt.seed,
        host_epoch_ns=HOST_EPOCH_NS)
    (folder / "imu.witmotion").write_bytes(data)
    host_index.write_byte_index(folder / "imu.witmotion.index.csv", index_rows)
    manifest["sensors"]["imu"] = {"model": "WitMotion HWT901B (simulated)", "serial": f"SIM-WT-{opt.seed:04d}",
                                  "rate_hz": opt.imu_hz, "baud": 115200, "files": ["imu/imu.witmotion"]}
    truth["imu"] = imu_truth


def _frame_times(duration, fps, phase=0.0):
    return np.arange(phase, duration, 1.0 / fps)


def _save_truth_images(folder, name, frame):
    cv2.imwrite(str(folder / f"{name}_depth.tif"), frame.depth.astype(np.float32))
    cv2.imwrite(str(folder / f"{name}_labels.png"), frame.labels)
    cv2.imwrite(str(folder / f"{name}_landmarks.png"), frame.landmarks)


def _write_stereo(rec, world_dir, manifest, truth, scene, albedo, traj, k, opt, host_ns, progress):
    left_dir, right_dir = rec / "stereo" / "left", rec / "stereo" / "right"
    left_dir.mkdir(parents=True)
    right_dir.mkdir(parents=True)
    truth_dir = world_dir / "truth" / "stereo_left"
    truth_dir.mkdir(parents=True)
    times = _frame_times(traj.duration, opt.stereo_fps)
    state = traj.at(times)
    rows, frames = [], []
    for i, t in enumerate(times):
        position = np.array([state["x"][i], state["y"][i], opt.camera_height_m])
        heading = state["heading_deg"][i]
        right_pos = _camera_to_world(position, heading, np.array([0.12, 0.0, 0.0]))
        left = scene.shoot("stereo_left", albedo, position, heading, k, t, i)
        right = scene.shoot("stereo_right", albedo, right_pos, heading, k, t, i)
        name = f"{i:06d}"
        cv2.imwrite(str(left_dir / f"{name}.png"), left.rgb[:, :, ::-1])
        cv2.imwrite(str(right_dir / f"{name}.png"), right.rgb[:, :, ::-1])
        _save_truth_images(truth_dir, name, left)
        rows.append((i, int(host_ns(t)), f"left/{name}.png", f"right/{name}.png"))
        frames.append({"frame": i, "t": float(t), "x": float(position[0]), "y": float(position[1]),
                       "z": float(position[2]), "heading_deg": float(heading)})
        progress((i + 1) / len(times), f"stereo frame {i + 1}/{len(times)}")
    host_index.write_csv(rec / "stereo" / "index.csv", ("frame", "host_time_ns", "left", "right"), rows)
    manifest["sensors"]["stereo"] = {
        "model": "ZED2i-style pinhole stereo pair (simulated)", "serial": f"SIM-ZED-{opt.seed:04d}",
        "fps": opt.stereo_fps, "width": k.width, "height": k.height, "baseline_m": 0.12,
        "mount_height_m": opt.camera_height_m, "intrinsics": asdict(k), "files": ["stereo/index.csv"]}
    truth["frames_stereo"] = frames


def _write_camera(rec, world_dir, manifest, truth, scene, albedo, traj, k, opt,
                  camera_start_s, camera_minus_host_s, progress):
    folder = rec / "camera"
    folder.mkdir()
    truth_dir = world_dir / "truth" / "camera"
    truth_dir.mkdir(parents=True)
    # Its own frame phase: its frames never coincide with the stereo frames.
    phase = float(np.random.default_rng([opt.seed, 3]).uniform(0.1, 0.9)) / opt.camera_fps
    times = _frame_times(traj.duration, opt.camera_fps, phase)
    state = traj.at(times)
    rows, frames = [], []
    for i, t in enumerate(times):
        heading = state["heading_deg"][i]
        position = _camera_to_world(np.array([state["x"][i], state["y"][i], opt.camera_height_m]),
                                    heading, np.array([0.06, 0.15, 0.05]))
        frame = scene.shoot("camera", albedo, position, heading, k, t, i)
        name = f"{i:06d}"
        cv2.imwrite(str(folder / f"{name}.jpg"), frame.rgb[:, :, ::-1],
                    [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality(i)])
        _save_truth_images(truth_dir, name, frame)
        device_ns = HOST_EPOCH_NS + int(round((t + camera_minus_host_s) * 1e9))
        rows.append((i, device_ns, f"{name}.jpg"))
        frames.append({"frame": i, "t": float(t), "x": float(position[0]), "y": float(position[1]),
                       "z": float(position[2]), "heading_deg": float(heading)})
        progress((i + 1) / len(times), f"camera frame {i + 1}/{len(times)}")
    host_index.write_csv(folder / "index.csv", ("frame", "device_time_ns", "file"), rows)
    manifest["sensors"]["camera"] = {
        "model": "wide-angle action camera (simulated)", "serial": f"SIM-CAM-{opt.seed:04d}",
        "clock": "own", "fps": opt.camera_fps, "width": k.width, "height": k.height,
        "mount_height_m": round(opt.camera_height_m - 0.15, 3),     # 0.15 m below the stereo camera (above)
        "intrinsics": asdict(k), "files": ["camera/index.csv", "camera/audio.wav"]}
    if scene.lens is not None:
        manifest["sensors"]["camera"]["distortion"] = scene.lens_metadata()
    truth["frames_camera"] = frames


def _write_lidar(rec, manifest, truth, scene, traj, rotation, translation, lidar_yaw, opt, host_ns, progress):
    folder = rec / "lidar"
    (folder / "scans").mkdir(parents=True)
    altitudes = beam_altitudes(opt.lidar_beams)
    metadata = {"product": "OS1-64 (simulated)", "serial": f"SIM-OS1-{opt.seed:04d}",
                "beams": opt.lidar_beams, "columns_per_frame": opt.lidar_columns,
                "frequency_hz": opt.lidar_hz, "beam_altitude_angles": altitudes.tolist(),
                "beam_azimuth_angles": [0.0] * opt.lidar_beams,
                "column_azimuth": "theta_j = -2*pi*j/columns (clockwise from +x)",
                "frame": "x forward, y left, z up; range in mm"}
    _write_json(folder / "metadata.json", metadata)
    times = _frame_times(traj.duration, opt.lidar_hz, 0.5 / opt.lidar_hz)
    state = traj.at(times)
    rows, frames = [], []
    for i, t in enumerate(times):
        heading = state["heading_deg"][i]
        camera = np.array([state["x"][i], state["y"][i], opt.camera_height_m])
        position = _camera_to_world(camera, heading, translation)
        scan = scene.scan(position, heading + lidar_yaw, altitudes, opt.lidar_columns, t)
        name = f"{i:06d}.pcd"
        pointcloud.write_scan(folder / "scans" / name, scan.xyz,
                              np.round(scan.range_m * 1000).astype(np.uint32), scan.reflectivity)
        rows.append((i, int(host_ns(t)), int(round(t * 1e9)), f"scans/{name}"))
        frames.append({"frame": i, "t": float(t), "x": float(position[0]), "y": float(position[1]),
                       "z": float(position[2]), "heading_deg": float(heading + lidar_yaw)})
        progress((i + 1) / len(times), f"LiDAR scan {i + 1}/{len(times)}")
    host_index.write_csv(folder / "index.csv", ("scan", "host_time_ns", "sensor_time_ns", "file"), rows)
    manifest["sensors"]["lidar"] = {"model": "Ouster OS1-64 (simulated)", "serial": metadata["serial"],
                                    "beams": opt.lidar_beams, "columns": opt.lidar_columns,
                                    "rate_hz": opt.lidar_hz,
                                    "files": ["lidar/metadata.json", "lidar/index.csv"]}
    truth["frames_lidar"] = frames


def _write_audio(rec, manifest, truth, traj, opt, audio_start_s, camera_start_s, camera_minus_host_s, host_ns):
    folder = rec / "audio"
    folder.mkdir()
    duration = traj.duration - audio_start_s
    # The rider's ears on the recorder's clock (its sample 0 is ride time audio_start_s).
    listener = audio_sim.Listener(t_s=traj.t - audio_start_s, x=traj.x, y=traj.y)
    # events from a second into the ride, once GNSS has its first fix (the recorder starts earlier)
    events = audio_sim.street_events(duration, listener, seed=opt.seed, margin_s=1.0 - audio_start_s)
    # The camera track starts (camera_start_s - audio_start_s) after the recorder's.
    lag_s = camera_start_s - audio_start_s
    recorder, camera, audio_truth = audio_sim.simulate_street_audio(
        duration, listener, events, recorder_rate=opt.audio_rate, camera_rate=opt.camera_audio_rate,
        lag_s=lag_s, seed=opt.seed)
    audio_sim.write_wav(folder / "recorder.wav", recorder, opt.audio_rate)
    audio_sim.write_wav(rec / "camera" / "audio.wav", camera, opt.camera_audio_rate)
    host_index.write_csv(folder / "index.csv", ("host_time_ns", "sample"), [(int(host_ns(audio_start_s)), 0)])
    camera_audio_device_ns = HOST_EPOCH_NS + int(round((camera_start_s + camera_minus_host_s) * 1e9))
    manifest["sensors"]["audio"] = {"model": "Tascam DR-07X (simulated)", "sample_rate": opt.audio_rate,
                                    "channels": 1, "files": ["audio/recorder.wav", "audio/index.csv"]}
    manifest["sensors"]["camera"]["audio_start_device_time_ns"] = camera_audio_device_ns
    manifest["sensors"]["camera"]["audio_sample_rate"] = opt.camera_audio_rate
    truth["audio"] = dict(audio_truth, recorder_start_host_s=audio_start_s,
                          camera_audio_start_host_s=camera_start_s, camera_lag_s=lag_s)


def _write_calibration(rec, truth, k, rotation, translation, opt):
    folder = rec / "calibration"
    folder.mkdir()
    altitudes = beam_altitudes(opt.lidar_beams)
    scenes = []
    for i, pose in enumerate(calibration_scene.default_target_poses()):
        result = calibration_scene.render_calibration_scene(
            pose, k, (rotation, translation), opt.camera_height_m - translation[1], altitudes,
            opt.lidar_columns)
        scene_dir = folder / f"scene_{i:02d}"
        scene_dir.mkdir()
        cv2.imwrite(str(scene_dir / "camera.png"), result.rgb[:, :, ::-1])
        pointcloud.write_scan(scene_dir / "lidar.pcd", result.scan.xyz,
                              np.round(result.scan.range_m * 1000).astype(np.uint32), result.scan.reflectivity)
        scenes.append({"scene": scene_dir.name, "corners_camera": np.asarray(result.corners_camera).tolist(),
                       "corners_lidar": np.asarray(result.corners_lidar).tolist()})
    _write_json(folder / "target.json", {"shape": "square", "side_m": calibration_scene.TARGET_SIDE_M,
                                         "color": "black", "scenes": [s["scene"] for s in scenes],
                                         "camera": "stereo left"})
    truth["calibration"] = scenes


def _trajectory_truth(traj, to_wgs84, host_ns, rate_hz=10.0):
    t = np.arange(0.0, traj.duration, 1.0 / rate_hz)
    state = traj.at(t)
    lon, lat = to_wgs84.transform(state["x"], state["y"])
    return {"rate_hz": rate_hz, "t": t.round(4).tolist(), "host_time_ns": host_ns(t).tolist(),
            "x": np.round(state["x"], 4).tolist(), "y": np.round(state["y"], 4).tolist(),
            "lat": np.round(lat, 9).tolist(), "lon": np.round(lon, 9).tolist(),
            "heading_deg": np.round(state["heading_deg"], 4).tolist(),
            "speed": np.round(state["speed"], 4).tolist()}


def _landmark_truth(world, to_wgs84):
    out = []
    for lm in world.landmarks:
        lon, lat = to_wgs84.transform(lm.x, lm.y)
        out.append({"id": lm.id, "name": lm.name, "kind": lm.kind, "x": lm.x, "y": lm.y,
                    "lat": lat, "lon": lon, "height": lm.height})
    return out
