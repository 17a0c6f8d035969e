"""The simulated recording against its own truth, end to end.

One short recording is made through qgis_process (the headless command a
user runs) and a second, identical one in-process: same seed, same bytes.
"""
import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pyproj import Geod
from scipy import signal

from street2gis.algorithms.progress import Progress, UserError, Cancelled
from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording

from .conftest import qgis_process_json

SEED, LENGTH, DIRECTION = 3, 90.0, "clockwise"
GEOD = Geod(ellps="WGS84")


@pytest.fixture(scope="session")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim_qgis_process")
    rc, data, log = qgis_process_json(
        "run", "street2gis:simulate_recording", "--", f"OUTPUT={out}", f"SEED={SEED}",
        f"ROUTE_LENGTH={LENGTH}", "SEASON=summer", f"DIRECTION={DIRECTION}", "TRAFFIC=none")
    assert rc == 0, log
    results = data["results"]
    assert Path(results["RECORDING"]).is_dir() and Path(results["TRUTH"]).is_file()
    return out


@pytest.fixture(scope="session")
def truth(sim):
    return json.loads((sim / "world" / "truth.json").read_text())


def _digests(folder):
    out = {}
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file() and path.suffix != ".gpkg":
            out[str(path.relative_to(folder))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def test_layout_of_the_output(sim):
    rec, world = sim / "recording", sim / "world"
    for rel in ("recording.json", "gnss/gnss.ubx", "gnss/gnss.nmea", "gnss/gnss.ubx.index.csv",
                "imu/imu.witmotion", "imu/imu.witmotion.index.csv", "stereo/index.csv",
                "camera/index.csv", "camera/audio.wav", "audio/recorder.wav", "lidar/metadata.json",
                "lidar/index.csv", "calibration/target.json"):
        assert (rec / rel).is_file(), rel
    for rel in ("orthophoto.tif", "classes.tif", "heights.tif", "reference.gpkg", "truth.json"):
        assert (world / rel).is_file(), rel
    assert not list(sim.glob(".street2gis-sim-*")), "staging folder left behind"


def test_same_seed_same_bytes(sim, tmp_path):
    simulate_recording(tmp_path, SimulationOptions(seed=SEED, route_length_m=LENGTH, direction=DIRECTION))
    for sub in ("recording", "world"):
        a, b = _digests(sim / sub), _digests(tmp_path / sub)
        assert a.keys() == b.keys()
        assert [k for k in a if a[k] != b[k]] == []


def test_gnss_bytes_give_true_positions_within_the_noise(sim, truth):
    from pynmeagps import NMEAReader
    from pyubx2 import UBXReader
    traj = truth["trajectory"]
    t_true = np.array(traj["t"])
    host0 = truth["host_epoch_ns"] / 1e9 - truth["clocks"]["host_minus_utc_s"]

    def error_m(utc_s, lat, lon):
        t = np.asarray(utc_s) - host0
        keep = (t >= t_true[0]) & (t <= t_true[-1])
        tl = np.interp(t[keep], t_true, traj["lat"])
        tn = np.interp(t[keep], t_true, traj["lon"])
        return GEOD.inv(tn, tl, np.asarray(lon)[keep], np.asarray(lat)[keep])[2]

    with open(sim / "recording" / "gnss" / "gnss.ubx", "rb") as stream:
        pvts = [msg for _, msg in UBXReader(stream, quitonerror=2) if msg.identity == "NAV-PVT"]
    assert len(pvts) > 5
    fixed = [m for m in pvts if m.fixType == 3]
    from datetime import datetime, timezone
    utc = [datetime(m.year, m.month, m.day, m.hour, m.min, m.second, tzinfo=timezone.utc).timestamp()
           + m.nano * 1e-9 for m in fixed]
    err = error_m(utc, [m.lat for m in fixed], [m.lon for m in fixed])
    noise = truth["options"]["gnss_noise_m"]
    assert np.sqrt(np.mean(err ** 2)) < 2.5 * noise
    assert err.max() < 6 * noise

    with open(sim / "recording" / "gnss" / "gnss.nmea", "rb") as stream:
        msgs = [msg for _, msg in NMEAReader(stream, quitonerror=2)]
    ggas = [m for m in msgs if m.msgID == "GGA" and m.quality > 0]
    assert {m.msgID for m in msgs} >= {"GGA", "RMC", "VTG"}
    assert abs(len(ggas) - len(fixed)) <= 1
    lat = np.array([m.lat for m in ggas])
    assert np.all(np.abs(lat - 58.38) < 0.01)


def test_imu_packets_checksum_and_true_motion(sim, truth):
    from street2gis.algorithms.sensors.witmotion import decode_stream
    data = (sim / "recording" / "imu" / "imu.witmotion").read_bytes()
    packets, stats = decode_stream(data)
    assert stats["bad_checksum"] == 0 and stats["skipped_bytes"] == 0
    assert len(data) % 11 == 0 and stats["packets"] == len(data) // 11
    rate = truth["options"]["imu_hz"]
    duration = truth["trajectory"]["t"][-1]
    assert abs(len(packets["gyro"]) - duration * rate) < rate * 2
    # The yaw rate about z equals the true turn rate (WitMotion: counter-clockwise positive).
    imu_truth = truth["imu"]
    gyro_z = np.asarray(packets["gyro"])[:, 2]
    true_z = np.asarray(imu_truth["gyro_z_dps"])
    n = min(len(gyro_z), len(true_z))
    assert np.abs(gyro_z[:n] - true_z[:n]).max() < 0.5


def test_rendered_depth_matches_ray_geometry(sim, truth):
    k = truth["intrinsics"]["stereo"]
    cam_h = truth["extrinsics"]["camera_height_m"]
    checked = 0
    for frame in truth["frames_stereo"][::5]:
        base = sim / "world" / "truth" / "stereo_left" / f"{frame['frame']:06d}"
        depth = cv2.imread(str(base) + "_depth.tif", cv2.IMREAD_UNCHANGED)
        labels = cv2.imread(str(base) + "_labels.png", cv2.IMREAD_UNCHANGED)
        v = np.arange(depth.shape[0])[:, None].repeat(depth.shape[1], 1)
        road = (labels == 1) & (v > k["cy"] + 2)
        # Pixel centres at integer coordinates (cx, cy = (size - 1) / 2).
        expected = cam_h * k["fy"] / (v[road] - k["cy"])
        if road.any():
            np.testing.assert_allclose(depth[road], expected, rtol=2e-3)
            checked += road.sum()
        sky = labels == 255
        assert np.all(depth[sky] == 0)
    assert checked > 1000


def test_lidar_ranges_match_the_world(sim, truth):
    from street2gis.algorithms.sensors.pointcloud import read_scan
    from street2gis.algorithms.simulation.world import generate_world
    world = generate_world(truth["seed"])
    frame = truth["frames_lidar"][len(truth["frames_lidar"]) // 2]
    scan = read_scan(sim / "recording" / "lidar" / "scans" / f"{frame['frame']:06d}.pcd")
    xyz = scan["xyz"].reshape(-1, 3).astype(float)
    rng = scan["range"].reshape(-1) / 1000.0
    hit = rng > 0
    assert hit.mean() > 0.4
    np.testing.assert_allclose(np.linalg.norm(xyz[hit], axis=1), rng[hit], atol=2e-3)
    # Ground returns: points that land below 0.3 m in world height are on the ground/curb plane.
    h = np.radians(frame["heading_deg"])
    fwd, left = np.array([np.sin(h), np.cos(h)]), np.array([-np.cos(h), np.sin(h)])
    wx = frame["x"] + xyz[hit, 0] * fwd[0] + xyz[hit, 1] * left[0]
    wy = frame["y"] + xyz[hit, 0] * fwd[1] + xyz[hit, 1] * left[1]
    wz = frame["z"] + xyz[hit, 2]
    low = wz < 0.3
    assert low.sum() > 1000

    def ground(dx, dy):
        row, col = world.to_cell(wx[low] + dx, wy[low] + dy)
        return world.ground_height[row.astype(int), col.astype(int)]
    # A low return lies on the top of its cell (road 0 m, sidewalk 0.15 m), or on
    # a curb face: between the heights of the cells 1 cm either side of it.
    around = np.stack([ground(dx, dy) for dx in (-0.01, 0.01) for dy in (-0.01, 0.01)])
    lo, hi = around.min(0), around.max(0)
    on_top = np.abs(wz[low] - hi) < 0.005
    on_face = (hi - lo > 0.01) & (wz[low] > lo - 0.005) & (wz[low] < hi + 0.005)
    assert (on_top | on_face).mean() > 0.995


def test_audio_lag_equals_truth(sim, truth):
    import wave
    def read(path):
        with wave.open(str(path)) as w:
            return np.frombuffer(w.readframes(w.getnframes()), np.int16).astype(float), w.getframerate()
    rec, r_rate = read(sim / "recording" / "audio" / "recorder.wav")
    cam, c_rate = read(sim / "recording" / "camera" / "audio.wav")
    cam = signal.resample_poly(cam, r_rate, c_rate)
    corr = signal.correlate(cam, rec, mode="full", method="fft")
    lag_samples = np.argmax(corr) - (len(rec) - 1)
    assert abs(-lag_samples / r_rate - truth["audio"]["camera_lag_s"]) <= 1.0 / r_rate


def test_bad_input_gives_clear_messages(tmp_path):
    with pytest.raises(UserError, match="ROUTE_LENGTH"):
        simulate_recording(tmp_path / "a", SimulationOptions(route_length_m=-5))
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(UserError, match="Cannot write"):
        simulate_recording(blocker / "out", SimulationOptions(route_length_m=50))


def test_cancel_leaves_nothing_half_written(tmp_path):
    calls = []
    progress = Progress(lambda f, m: calls.append(f), lambda: len(calls) > 3)
    with pytest.raises(Cancelled):
        simulate_recording(tmp_path, SimulationOptions(seed=2, route_length_m=40), progress=progress)
    assert list(tmp_path.iterdir()) == []
