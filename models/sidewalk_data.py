"""Training samples of the sidewalk models (models/train_sidewalks.py), rendered
in memory the way simulate_recording records a ride (algorithms/simulation/
recording.py): a planned route ridden at the motion profile's speed, traffic
and street furniture drawn in, camera effects on (exposure and white balance
drift, blur, noise, the wide camera's lens and JPEG), each sensor at its
place on the rig with the recording's default sizes. The labels are the
renderer's exact per-pixel classes; walkable = sidewalk or crosswalk
(algorithms/sidewalks/masks.py). Training seeds are 1000 and up only
(the evaluation worlds of docs/sidewalks.md use seeds 11-15)."""
from __future__ import annotations

import cv2
import numpy as np

from ..algorithms.sidewalks.masks import walkable
from ..algorithms.simulation.orthophoto import surface_albedo
from ..algorithms.simulation.realism import build_scene
from ..algorithms.simulation.recording import SimulationOptions, beam_altitudes, lidar_to_camera
from ..algorithms.simulation.render import CameraIntrinsics
from ..algorithms.simulation.route import plan_route
from ..algorithms.simulation.trajectory import simulate_motion
from ..algorithms.simulation.world import generate_world

CAMERA_OFFSET = np.array([0.06, 0.15, 0.05])     # the wide camera on the rig (recording.py)


def _camera_to_world(position, heading_deg, offset_cam):
    """A point given in the rig camera's frame (x right, y down, z forward) in the world (as recording.py)."""
    h = np.radians(heading_deg)
    forward, right = np.array([np.sin(h), np.cos(h), 0.0]), np.array([np.cos(h), -np.sin(h), 0.0])
    return position + offset_cam[0] * right - offset_cam[1] * np.array([0.0, 0.0, 1.0]) + offset_cam[2] * forward


def world_samples(seed, frames, rng=None, sensors=("stereo", "camera", "lidar")):
    """One simulated ride's samples: {"stereo": (rgb (n,h,w,3), walk (n,h,w)),
    "camera": (...), "lidar": ((reflectivity, range) (n,2,64,1024) float32, walk)}, of the sensors
    asked for (the others not rendered; each sensor's samples are the same whichever others are)."""
    rng = rng or np.random.default_rng([seed, 901])
    opt = SimulationOptions()
    world = generate_world(seed, irregular=bool(seed % 2))
    route = plan_route(world=world, walkways=[], route_path="", length_m=float(rng.uniform(300, 700)),
                       direction=str(rng.choice(["clockwise", "counterclockwise", "both"])))
    traj = simulate_motion(route)
    traffic = str(rng.choice(["light", "busy"]))
    scene = build_scene(world, seed=seed, traffic=traffic, furniture=bool(rng.random() < 0.5),
                        camera_effects=True, route_xy=route)
    scene.traj = traj
    season = str(rng.choice(["summer", "winter"]))
    albedo = surface_albedo(scene.ride, season)
    stereo_k = CameraIntrinsics.from_hfov(*opt.stereo_size, opt.stereo_hfov_deg)
    camera_k = scene.wide_intrinsics(CameraIntrinsics.from_hfov(*opt.camera_size, opt.camera_hfov_deg),
                                     opt.camera_hfov_deg)
    _, translation, yaw = lidar_to_camera(seed)
    altitudes = beam_altitudes(opt.lidar_beams)
    times = np.sort(rng.uniform(0.0, traj.duration, frames))
    state = traj.at(times)
    out = {k: ([], []) for k in ("stereo", "camera", "lidar") if k in sensors}
    for i, t in enumerate(times):
        heading = float(state["heading_deg"][i])
        rig = np.array([state["x"][i], state["y"][i], opt.camera_height_m + rng.uniform(-0.05, 0.05)])
        if "stereo" in out:
            f = scene.shoot("stereo_left", albedo, rig, heading, stereo_k, float(t), i)
            out["stereo"][0].append(f.rgb)
            out["stereo"][1].append(walkable(f.labels))
        if "camera" in out:
            f = scene.shoot("camera", albedo, _camera_to_world(rig, heading, CAMERA_OFFSET), heading, camera_k,
                            float(t), i)
            ok, jpg = cv2.imencode(".jpg", f.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality(i)])
            out["camera"][0].append(cv2.imdecode(jpg, cv2.IMREAD_COLOR)[:, :, ::-1])
            out["camera"][1].append(walkable(f.labels))
        if "lidar" in out:
            scan = scene.scan(_camera_to_world(rig, heading, translation), heading + yaw, altitudes,
                              opt.lidar_columns, float(t))
            out["lidar"][0].append(np.stack([scan.reflectivity.astype(np.float32), scan.range_m]))
            out["lidar"][1].append(walkable(scan.labels))
    return {k: (np.stack(a), np.stack(b)) for k, (a, b) in out.items()}, \
        {"seed": seed, "irregular": bool(seed % 2), "traffic": traffic, "season": season}


def dataset(seeds, frames, log=print, sensors=("stereo", "camera", "lidar")):
    """Samples of several rides, concatenated per sensor, and what each ride was."""
    parts, rides = [], []
    for seed in seeds:
        samples, ride = world_samples(seed, frames, sensors=sensors)
        parts.append(samples)
        rides.append(ride)
        log(f"   world {seed}: {ride}")
    return {k: tuple(np.concatenate([p[k][j] for p in parts]) for j in range(2)) for k in parts[0]}, rides
