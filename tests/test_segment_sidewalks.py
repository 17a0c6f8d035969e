"""Sidewalk segmentation (issue 18) without QGIS: the shipped mask models on a
tiny simulated ride with traffic and camera effects (seed 16: neither a
training world, 1000 and up, nor an evaluation world, 11-15) against the
thesis's Dice, the session layer and PNG masks, the geometry of the
projection and fusion, the scores, and the refusals of bad input."""
import json
from pathlib import Path

import numpy as np
import pytest

from street2gis.algorithms.onnx_runner import SHIPPED
from street2gis.algorithms.progress import UserError
from street2gis.algorithms.sidewalks import evaluate as E
from street2gis.algorithms.sidewalks.masks import SENSORS, SidewalkModel, shipped_name, walkable
from street2gis.algorithms.sidewalks.project import (KERB_HEIGHT_M, Fusion, camera_ground, ground_depth,
                                                      doppler_positions, track_headings, track_positions,
                                                      walkable_ground_depth)

# the thesis's Dice (METHOD.md §4): wide camera, ZED stereo, LiDAR reflectivity
DICE_MIN = {"camera": 0.9676, "stereo": 0.9384, "lidar": 0.8452}
SEED = 16
shipped = pytest.mark.skipif(not all((SHIPPED / shipped_name(s)).is_file() for s in SENSORS),
                             reason="models/sidewalk_*.onnx not built (make train)")


_RIDE = {}


def tiny_session(root):
    """A 40 m ride (light traffic, camera effects, 1 frame/s), imported and synchronised; made once
    per test run (under the first ``root`` asked for)."""
    from street2gis.bench.bench_sidewalks import evaluation_session
    if "path" not in _RIDE:
        _RIDE["path"] = evaluation_session(SEED, "light", "summer", False, Path(root) / "ride", fps=1.0,
                                           route_m=40.0)
    return _RIDE["path"]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return tiny_session(str(tmp_path_factory.mktemp("sidewalks")))


@pytest.fixture(scope="module")
def run(session, tmp_path_factory):
    from street2gis.algorithms.sidewalks.pipeline import segment_sidewalks
    from street2gis.algorithms.simulation.sidewalk_truth import SimulatedTruth
    out = tmp_path_factory.mktemp("sidewalks_out")
    return out, segment_sidewalks(session, "all", "ground", output=out / "sidewalks.gpkg",
                                  coverage=out / "coverage.tif", report=out / "report.html",
                                  truth=SimulatedTruth.of(session), max_frames=8)


@shipped
def test_dice_of_each_sensor_against_the_thesis(run):
    _, result = run
    for r in result.runs:
        s = r.summary()
        print(r.sensor, s["pooled"], s["mean_per_frame"])
        assert s["frames_scored"] >= 6
        assert s["pooled"]["dice"] >= DICE_MIN[r.sensor], r.sensor
        assert 0 < s["pooled"]["mean_iou"] <= 1 and 0 < s["pooled"]["fw_accuracy"] <= 1


@shipped
def test_outputs_masks_layer_and_report(run, session):
    import cv2
    import rasterio
    from street2gis.algorithms import session as S
    out, result = run
    assert result.n_polygons > 0 and result.area_m2 > 20
    assert 0 <= result.polygon_iou["iou"] <= 1 and result.polygon_iou["intersection_m2"] > 0
    with rasterio.open(out / "coverage.tif") as ds:
        seen, share = ds.read(1), ds.read(2)
        assert ds.count == 2 and ds.crs.to_epsg() == int(result.crs.split(":")[1])
    assert seen.max() >= 2 and share[seen > 0].max() == 100
    rig = S.read_info(session)["manifest"]["sensors"]     # the recorder writes the cameras' mount heights
    assert rig["camera"]["mount_height_m"] == pytest.approx(1.05) and rig["stereo"]["mount_height_m"] == 1.2
    for s in SENSORS:
        layer = S.read_layer(session, f"sidewalk_masks_{s}")
        assert len(layer["frame"]) == len(result.runs[[r.sensor for r in result.runs].index(s)].frames)
        png = cv2.imread(str(Path(session).parent / layer["file"][0]), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint8 and set(np.unique(png)) <= {0, 255}
        assert np.isfinite(layer["dice"]).all()
    report = json.loads((out / "report.json").read_text())
    assert {s["sensor"] for s in report["sensors"]} == set(SENSORS)
    assert "Dice" in (out / "report.html").read_text()


def test_scores_of_a_known_confusion():
    truth = np.zeros((10, 10), bool)
    truth[:5] = True                       # 50 walkable
    pred = truth.copy()
    pred[4] = False                        # 10 missed
    pred[9, :5] = True                     # 5 false
    tp, fp, fn, tn = E.confusion(pred, truth)
    assert (tp, fp, fn, tn) == (40, 5, 10, 45)
    s = E.scores(tp, fp, fn, tn)
    assert s["dice"] == pytest.approx(80 / 95)
    iou_w, iou_o = 40 / 55, 45 / 60
    assert s["mean_iou"] == pytest.approx((iou_w + iou_o) / 2)
    assert s["fw_accuracy"] == pytest.approx(0.5 * iou_w + 0.5 * iou_o)
    assert E.scores(0, 0, 0, 100)["dice"] == 1.0           # nothing walkable, nothing found
    assert list(walkable(np.array([0, 1, 2, 3, 4, 5, 255]))) == [False, False, True, False, False, True, False]


def test_ground_projection_lands_where_the_ground_is():
    """A level camera 1.2 m up looking east: the pixel below the centre at row v lies at
    z = h fy / (v - cy) metres east of it; the grid cell it falls in is walkable."""
    intr = (100.0, 100.0, 63.5, 63.5)
    depth = ground_depth((128, 128), intr, 1.2)
    assert (depth[:64] == 0).all()
    assert depth[100, 64] == pytest.approx(1.2 * 100 / (100 - 63.5))
    prob = np.zeros((128, 128), np.float32)
    prob[100, 63] = 1.0
    e, n, p = camera_ground(prob, depth, intr, 500.0, 1000.0, 1.2, 90.0)
    k = np.argmax(p)
    # half a pixel left of the centre: to the north of a camera looking east
    assert e[k] == pytest.approx(500.0 + depth[100, 63], abs=1e-3)
    assert n[k] == pytest.approx(1000.0 + 0.5 / 100 * depth[100, 63], abs=1e-4)
    prob[96:105, 56:72] = 1.0                 # a walkable patch around it: its cell is all walkable
    e, n, p = camera_ground(prob, depth, intr, 500.0, 1000.0, 1.2, 90.0)
    f = Fusion(480.0, 1020.0, 160, 160)
    f.add(e, n, p)
    f.add(e, n, np.zeros_like(p))            # a second frame that saw it as not walkable: 1/2 still walkable
    r, c = int((1020.0 - n[k]) // 0.25), int((e[k] - 480.0) // 0.25)
    assert f.seen[r, c] == 2 and f.walkable()[r, c]


def test_a_near_view_outweighs_a_far_one():
    """Fusion's range weights: a cell one frame saw from 2 m as walkable and two frames saw from 15 m
    as not walkable is walkable (the near view weighs 1 / (1 + (2/4)^4), the far ones 1 / (1 + (15/4)^4)
    each); with every view alike (power 0) it is not; ``seen`` counts all three frames either way."""
    from street2gis.algorithms.sidewalks.project import RANGE_WEIGHT_M, RANGE_WEIGHT_POWER
    assert RANGE_WEIGHT_POWER > 0 and RANGE_WEIGHT_M > 0
    rows, cols = np.array([40]), np.array([40])
    for power, walkable_after in ((None, True), (0, False)):
        f = Fusion(480.0, 1020.0, 80, 80)
        x, y = 480.0 + 40.5 * 0.25, 1020.0 - 40.5 * 0.25      # the cell's centre
        f.add_cells(rows, cols, np.array([1.0]), weight=f.range_weights(rows, cols, x + 2.0, y, power=power))
        for _ in range(2):
            f.add_cells(rows, cols, np.array([0.0]), weight=f.range_weights(rows, cols, x, y - 15.0, power=power))
        assert f.seen[40, 40] == 3
        assert bool(f.walkable()[40, 40]) is walkable_after
    w = Fusion(0.0, 0.0, 4, 4).range_weights(np.array([0]), np.array([0]), 0.125 + RANGE_WEIGHT_M, -0.125)
    assert w[0] == pytest.approx(0.5)
    assert Fusion(0.0, 0.0, 4, 4).range_weights(np.array([0]), np.array([0]), np.nan, 0.0)[0] == 1.0


def test_walkable_pixels_lie_on_the_kerb_plane_the_others_on_the_road():
    """A sidewalk is a kerb's height above the road: a camera 1.2 m over the road is 1.05 m over it, so a
    walkable pixel at row v lies (h - kerb) fy / (v - cy) ahead, a road pixel of the same row h fy / (v - cy)."""
    intr = (100.0, 100.0, 63.5, 63.5)
    prob = np.zeros((128, 128), np.float32)
    prob[100, :64] = 1.0
    depth = walkable_ground_depth(prob, intr, 1.2)
    assert depth[100, 10] == pytest.approx((1.2 - KERB_HEIGHT_M) * 100 / (100 - 63.5))
    assert depth[100, 100] == pytest.approx(1.2 * 100 / (100 - 63.5))
    assert (depth[:64] == 0).all()
    e, n, p = camera_ground(prob, depth, intr, 0.0, 0.0, 1.2, 0.0)     # looking north
    on_kerb = (p == 1) & (np.abs(n - depth[100, 10]) < 1e-3)
    assert on_kerb.sum() == 64                      # the kerb-plane points are kept as ground


def test_track_positions_average_the_fixes_noise():
    """A straight 4 m/s ride with 0.3 m white noise on 10 Hz fixes: the line fitted to the fixes within
    1 s of each frame is nearer the truth than the fix interpolated at its time."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 60, 0.1) * 1e9
    east_true, north_true = 4.0 * t / 1e9, np.zeros(t.size)
    east, north = east_true + rng.normal(0, 0.3, t.size), north_true + rng.normal(0, 0.3, t.size)
    q = np.arange(2.05, 58, 0.5) * 1e9
    raw = track_positions(t, east, north, q, 0.0)
    fit = track_positions(t, east, north, q, 1.0)
    err = lambda e, n: np.sqrt(np.mean((e - 4.0 * q / 1e9) ** 2 + n ** 2))
    assert err(*fit) < 0.5 * err(*raw)
    np.testing.assert_allclose(raw[0], np.interp(q, t, east))
    sparse = track_positions(t[::20], east[::20], north[::20], q, 1.0)     # 2 s apart: interpolated
    np.testing.assert_allclose(sparse[0], np.interp(q, t[::20], east[::20]))


def test_doppler_positions_share_the_fixes_wandering_error():
    """A curving 4 m/s ride, its 10 Hz fixes off by the simulated receiver's error (a 60 s Gauss-Markov
    wander plus white noise, gnss_sim) and its velocity good to 0.05 m/s: with the integrated velocity
    anchored to the fixes, frames within 10 s of each other share their error (what is left after its
    20 s running mean is taken out, which no registration of a stretch can take out, is far smaller than
    with the fitted fixes). A slow stretch without a heading follows the fixes; a gap cuts the track
    into pieces."""
    from street2gis.algorithms.simulation.gnss_sim import _gauss_markov
    rng = np.random.default_rng(4)
    dt = 0.1
    s = np.arange(0, 180, dt)
    course = 90.0 + 40.0 * np.sin(s / 20.0)                   # compass degrees
    speed = np.where(s < 5, s * 0.8, 4.0)                     # sets off, then rides
    ve, vn = speed * np.sin(np.radians(course)), speed * np.cos(np.radians(course))
    east_true, north_true = np.cumsum(ve) * dt, np.cumsum(vn) * dt
    err = [_gauss_markov(rng, s.size, dt, 0.63, 60.0) + rng.normal(0, 0.3, s.size) for _ in range(2)]
    east, north = east_true + err[0], north_true + err[1]
    noisy_ve, noisy_vn = ve + rng.normal(0, 0.05, s.size), vn + rng.normal(0, 0.05, s.size)
    heading = np.degrees(np.arctan2(noisy_ve, noisy_vn))
    heading[speed < 0.6] = np.nan                              # heading_of_motion drops a slow course
    t = s * 1e9
    q = np.arange(1.05, 179, 0.5) * 1e9
    truth = np.interp(q, t, east_true), np.interp(q, t, north_true)

    def local_error(e, n):
        d = np.column_stack([e - truth[0], n - truth[1]])
        running = np.array([d[np.abs(q - k) <= 10e9].mean(0) for k in q])
        return np.sqrt(((d - running) ** 2).sum(1).mean())
    fitted = track_positions(t, east, north, q, 1.0)
    doppler = doppler_positions(t, east, north, np.hypot(noisy_ve, noisy_vn), heading, q, 60.0, 1.0)
    assert local_error(*doppler) < 0.3 * local_error(*fitted)
    slow = q < 5e9
    assert np.max(np.hypot(doppler[0] - truth[0], doppler[1] - truth[1])[slow]) < 3.0
    # a 10 s gap: the pieces are anchored on their own fixes (a shift of the second piece's fixes moves
    # only the second piece's positions)
    keep = (s < 80) | (s > 90)
    moved_east = east + np.where(s > 90, 5.0, 0.0)
    a = doppler_positions(t[keep], east[keep], north[keep], np.hypot(noisy_ve, noisy_vn)[keep], heading[keep], q)
    b = doppler_positions(t[keep], moved_east[keep], north[keep], np.hypot(noisy_ve, noisy_vn)[keep], heading[keep],
                          q)
    np.testing.assert_allclose(b[0][q < 79e9], a[0][q < 79e9])
    np.testing.assert_allclose(b[0][q > 91e9] - a[0][q > 91e9], 5.0)


def test_mount_height_from_the_rig_manifest():
    from street2gis.algorithms.sidewalks.pipeline import mount_height
    assert mount_height({"camera": {"mount_height_m": 1.05}}, "camera", 1.2) == 1.05
    assert mount_height({"camera": {}}, "camera", 1.2) == 1.2
    assert mount_height({}, "stereo", 1.2) == 1.2
    assert mount_height({"stereo": {"mount_height_m": "n/a"}}, "stereo", 1.2) == 1.2


def test_track_heading_standing_still_takes_the_heading_of_leaving():
    t = np.arange(0, 20, 0.1) * 1e9
    moving = np.clip(np.arange(0, 20, 0.1) - 3.0, 0, None) * 4.0      # still for 3 s, then 4 m/s north-east
    rng = np.random.default_rng(0)
    east = moving / np.sqrt(2) + rng.normal(0, 0.2, t.size)
    north = moving / np.sqrt(2) + rng.normal(0, 0.2, t.size)
    h = track_headings(t, east, north, [0.5e9, 2.0e9, 10e9])
    np.testing.assert_allclose(h, 45.0, atol=8.0)


def test_bad_input_is_refused_with_a_message(session, tmp_path):
    from street2gis.algorithms.sidewalks.pipeline import segment_sidewalks
    out = tmp_path / "s.gpkg"
    with pytest.raises(UserError, match="does not exist"):
        segment_sidewalks(tmp_path / "none.gpkg", output=out)
    with pytest.raises(UserError, match="SENSOR must be one of"):
        segment_sidewalks(session, "radar", output=out)
    with pytest.raises(UserError, match="DEPTH_SOURCE must be one of"):
        segment_sidewalks(session, "stereo", "sonar", output=out)
    with pytest.raises(UserError, match="OUTPUT must be a GeoPackage"):
        segment_sidewalks(session, "stereo", output=tmp_path / "s.shp")
    with pytest.raises(UserError, match="the wide camera has neither"):
        segment_sidewalks(session, "camera", "stereo", output=out)
    with pytest.raises(UserError, match="OUTPUT_COVERAGE must be a GeoTIFF"):
        segment_sidewalks(session, "stereo", output=out, coverage=tmp_path / "c.png")
    assert not out.exists()


@shipped
def test_a_model_for_another_sensor_or_task_is_refused(tmp_path):
    with pytest.raises(UserError, match="trained for the|channels"):
        SidewalkModel("camera", SHIPPED / shipped_name("lidar"))
    with pytest.raises(UserError, match="'street_depth' model"):
        SidewalkModel("stereo", SHIPPED / "street_depth.onnx")
    with pytest.raises(UserError, match="trained for the stereo sensor"):
        SidewalkModel("camera", SHIPPED / shipped_name("stereo"))


@shipped
def test_the_mask_takes_the_models_decision_threshold(tmp_path):
    """The contract's decision_threshold is the mask's operating point (the shipped models carry the one
    chosen on their validation worlds); a model without one masks at 0.5; a threshold that is no
    probability is refused."""
    import json
    import shutil

    import onnx
    from street2gis.models.contract import attach_contract
    from street2gis.algorithms.model_contract import ModelContract

    def with_threshold(value):
        path = tmp_path / f"stereo_{value}.onnx"
        shutil.copy(SHIPPED / shipped_name("stereo"), path)
        c = ModelContract.from_metadata({p.key: p.value for p in onnx.load(str(path)).metadata_props})
        c.outputs[0].pop("decision_threshold", None)
        if value is not None:
            c.outputs[0]["decision_threshold"] = value
        attach_contract(path, c)
        return path
    assert SidewalkModel("stereo").threshold == json.loads(
        {p.key: p.value for p in onnx.load(str(SHIPPED / shipped_name("stereo"))).metadata_props}["outputs"]
    )[0].get("decision_threshold", 0.5)
    prob = np.array([0.45, 0.55, 0.65, 0.75])
    assert SidewalkModel("stereo", with_threshold(None)).mask(prob).tolist() == [False, True, True, True]
    assert SidewalkModel("stereo", with_threshold(0.7)).mask(prob).tolist() == [False, False, False, True]
    for bad in (1.5, "high"):
        with pytest.raises(UserError, match="decision_threshold"):
            SidewalkModel("stereo", with_threshold(bad))


def test_imu_headings_steady_the_course_of_a_noisy_track():
    """A ride east, then a right turn south, fixes 10 Hz with 0.3 m white noise; the IMU's yaw exact
    but 7 degrees off (declination): the IMU heading with its offset to the track's course is within
    a degree where the 4 m chord of the noisy track is several off."""
    from street2gis.algorithms.sidewalks.project import imu_headings
    rng = np.random.default_rng(3)
    t = np.arange(0, 120, 0.1)
    heading = np.where(t < 60, 90.0, np.where(t < 64, 90 + (t - 60) / 4 * 90, 180.0))
    step = 3.0 * 0.1
    e = np.cumsum(step * np.sin(np.radians(heading)))
    n = np.cumsum(step * np.cos(np.radians(heading)))
    ns = (t * 1e9).astype(np.int64)
    noisy_e, noisy_n = e + rng.normal(0, 0.3, len(t)), n + rng.normal(0, 0.3, len(t))
    yaw = -(heading - 7.0)                      # counter-clockwise positive, 7 degrees off north
    query = ns[(t > 5) & (t < 115)][::10]
    true = np.interp(query, ns, heading)
    steady = imu_headings(ns, yaw, ns, noisy_e, noisy_n, query, half_s=60.0)
    chord = track_headings(ns, noisy_e, noisy_n, query)

    def rms(h):
        return float(np.sqrt(np.mean(((h - true + 180) % 360 - 180) ** 2)))
    print(f"heading error RMS: IMU {rms(steady):.2f}, chord {rms(chord):.2f} degrees")
    assert rms(steady) < 1.0 and rms(chord) > 2.5 * rms(steady)
    assert np.isnan(imu_headings(ns[:1], yaw[:1], ns, noisy_e, noisy_n, query)).all()
