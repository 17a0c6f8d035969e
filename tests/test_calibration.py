"""LiDAR-camera calibration from automatic target detection, against the
analytic calibration scene and the simulated recordings."""
import json

import cv2
import numpy as np
import pytest

from street2gis.algorithms import calibration as C
from street2gis.algorithms.progress import UserError
from street2gis.algorithms.simulation import calibration_scene as cs
from street2gis.algorithms.simulation.render import CameraIntrinsics

from .sim_cache import simulated

K = CameraIntrinsics.from_fov(256, 256, 90.0)
ALTS = np.linspace(22.5, -22.5, 64)


def _scene(pose, R, t, ss=3):
    return cs.render_calibration_scene(pose, K, (R, t), 1.2, ALTS, 1024, supersample=ss)


def test_target_found_in_both_sensors():
    R, t = cs.default_extrinsics()
    for pose in cs.default_target_poses()[:3]:
        sc = _scene(pose, R, t)
        lt = C.detect_target_lidar(sc.scan.xyz, sc.scan.reflectivity, cs.TARGET_SIDE)
        n_true, d_true = sc.plane_lidar
        assert abs(abs(lt.normal @ n_true) - 1) < 1e-6               # plane to ~0.01°
        assert np.max(np.linalg.norm(lt.corners - sc.corners_lidar, axis=1)) < 0.03   # < half a ray spacing
        it = C.detect_target_image(sc.rgb[:, :, ::-1].copy())
        assert np.max(np.linalg.norm(it.corners - sc.corners_px, axis=1)) < 0.3


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_six_poses_meet_the_targets(seed):
    """RMS ≤ 0.5 px, rotation ≤ 0.2°, translation ≤ 1 cm with six target poses."""
    R, t = cs.default_extrinsics(yaw_deg=0.7 * seed, pitch_deg=-0.5 * seed, roll_deg=0.3 * seed)
    scenes = []
    for pose in cs.default_target_poses():
        sc = _scene(pose, R, t)
        scenes.append((sc.scan.xyz, sc.scan.reflectivity, sc.rgb[:, :, ::-1].copy()))
    res = C.calibrate_from_scenes(scenes, K.K, None, cs.TARGET_SIDE)
    assert res.rms_px <= 0.5
    assert C.rotation_error_deg(res.R, R) <= 0.2
    assert np.linalg.norm(res.t - t) <= 0.01


@pytest.mark.parametrize("seed", [1, 2])
def test_recording_calibration(seed, tmp_path):
    """From the recording's calibration scenes, fully automatic: RMS ≤ 0.5 px,
    rotation ≤ 0.2°, translation ≤ 1 cm against the simulated truth."""
    root = simulated(seed)
    truth = json.loads((root / "world" / "truth.json").read_text())
    out, png = tmp_path / "ext.json", tmp_path / "overlay.png"
    res = C.calibrate_lidar_camera(root / "recording", out, overlay_png=png)
    R = np.array(truth["extrinsics"]["lidar_to_camera"]["R"])
    t = np.array(truth["extrinsics"]["lidar_to_camera"]["t"])
    assert res.rms_px <= 0.5
    assert C.rotation_error_deg(res.R, R) <= 0.2
    assert np.linalg.norm(res.t - t) <= 0.01
    data = json.loads(out.read_text())
    assert data["rms_px"] == pytest.approx(res.rms_px) and len(data["R"]) == 3
    over = cv2.imread(str(png))
    base = cv2.imread(str(root / "recording" / "calibration" / "scene_00" / "camera.png"))
    assert over.shape == base.shape and np.mean(np.any(over != base, axis=2)) > 0.05


def test_hand_correspondences(tmp_path):
    R, t = cs.default_extrinsics()
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(3, 6, 20), rng.uniform(-1, 1, 20), rng.uniform(-0.5, 0.5, 20)]
    px, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, K.K, np.zeros(5))
    px = px.reshape(-1, 2)
    px[3] += 25  # one wrong click: RANSAC drops it
    csv = tmp_path / "pairs.csv"
    csv.write_text("x,y,z,u,v\n" + "\n".join(",".join(f"{v:.6f}" for v in (*p, *q)) for p, q in zip(pts, px)))
    obj, img = C.read_correspondences(csv)
    res = C.solve_pnp(obj, img, K.K)
    assert not res.inliers[3] and res.inliers.sum() == 19
    assert C.rotation_error_deg(res.R, R) < 0.01 and np.linalg.norm(res.t - t) < 1e-3


def test_no_target_is_a_clear_message():
    R, t = cs.default_extrinsics()
    sc = _scene(cs.default_target_poses()[0], R, t)
    refl = np.full_like(sc.scan.reflectivity, 120)
    with pytest.raises(UserError, match="No black square"):
        C.detect_target_lidar(sc.scan.xyz, refl, cs.TARGET_SIDE)
    with pytest.raises(UserError, match="No black square"):
        C.detect_target_image(np.full((100, 100, 3), 200, np.uint8))


def test_no_input_and_no_session_is_a_clear_message(tmp_path):
    from street2gis.algorithms.progress import UserError
    with pytest.raises(UserError, match="Give the LiDAR scan or calibration folder"):
        C.calibrate_lidar_camera(None, tmp_path / "ext.json")
    assert not (tmp_path / "ext.json").exists()
