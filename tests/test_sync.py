"""Association, geotagging, audio lag and camera clock: unit tests and the
simulated truth."""
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from street2gis.algorithms import session as S
from street2gis.algorithms import sync as Y
from street2gis.algorithms.progress import UserError

from .sim_cache import simulated

SEEDS = (1, 2, 3)


# ------------------------------------------------------------------ unit tests
def test_associate_equals_brute_force_and_kdtree():
    rng = np.random.default_rng(0)
    ref = np.sort(rng.integers(0, 10**12, 3000))
    t = rng.integers(0, 10**12, 1000)                    # unsorted on purpose
    a = Y.associate(ref, t, max_gap_ms=1e9)
    brute = np.argmin(np.abs(t[None, :] - ref[:, None]), axis=1)
    assert np.array_equal(np.abs(t[a.index] - ref), np.abs(t[brute] - ref))
    _, kd = cKDTree(t[:, None].astype(float)).query(ref[:, None].astype(float))
    assert np.array_equal(np.abs(t[a.index] - ref), np.abs(t[kd] - ref))
    assert np.array_equal(a.gap_ns, t[a.index] - ref)


def test_associate_marks_gaps_beyond_max():
    ref = np.array([0, 100, 200]) * 10**6
    t = np.array([10, 160]) * 10**6
    a = Y.associate(ref, t, max_gap_ms=50)
    assert list(a.index) == [0, 1, 1] and list(a.matched) == [True, False, True]
    assert list(a.gap_ns) == [10 * 10**6, 60 * 10**6, -40 * 10**6]
    empty = Y.associate(ref, [], 50)
    assert not empty.matched.any() and list(empty.index) == [-1, -1, -1]


def test_association_at_delta_scale_equals_a_kd_tree():
    """91,411 reference frames against LiDAR, camera, GNSS and IMU at the thesis's
    counts: the same nearest neighbours as scipy's cKDTree (the speed of both is
    a `make bench` figure, bench/bench_sync.py)."""
    from scipy.spatial import cKDTree
    from street2gis.bench.bench_sync import delta_scale_times
    ref, streams = delta_scale_times()
    rf = (ref - ref[0]).astype(np.float64)[:, None] / 1e9
    for name, times in streams.items():
        ours = Y.associate(ref, times, 50.0)
        dist, _ = cKDTree((times - ref[0]).astype(np.float64)[:, None] / 1e9).query(rf)
        # Same distance (ties may pick either neighbour): to a nanosecond.
        np.testing.assert_allclose(np.abs(ours.gap_ns) / 1e9, dist, atol=2e-9, err_msg=name)


def test_geotag_interpolates_and_never_extrapolates():
    t = np.array([0, 1, 2, 10, 11]) * 10**9
    lat = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    q = np.array([-1, 0.5, 1.5, 5, 10.5, 12]) * 10**9
    la, lo, flag = Y.geotag(t, lat, lat * 2, q.astype(np.int64), max_gap_s=5)
    assert la[1] == pytest.approx(0.5) and lo[2] == pytest.approx(3.0) and la[4] == pytest.approx(10.5)
    assert list(flag) == ["outside track", "interpolated", "interpolated", "track gap", "interpolated",
                          "outside track"]
    assert np.isnan(la[[0, 3, 5]]).all()


def test_heading_interpolates_across_north():
    t = np.array([0, 2]) * 10**9
    *_, head = Y.geotag(t, [0, 0], [0, 0], np.array([10**9]), heading=[350.0, 10.0])
    assert head[0] == pytest.approx(0.0, abs=1e-9) or head[0] == pytest.approx(360.0)


def test_monotonic_mask_drops_backwards_jumps():
    t = np.array([1, 2, 3, 2, 4, 5, 1, 6])
    assert list(Y.monotonic_mask(t)) == [True, True, True, False, True, True, False, True]
    assert list(Y.backwards_jumps(t)) == [3, 6]


def _tone_track(rate, start, dur, events, rng):
    n = int(dur * rate)
    tt = np.arange(n) / rate + start
    x = 0.02 * rng.standard_normal(n)
    for te, f in events:
        m = (tt >= te) & (tt < te + 0.3)
        x[m] += np.sin(2 * np.pi * f * (tt[m] - te)) * np.exp(-(tt[m] - te) * 8)
    return x.astype(np.float32)


@pytest.mark.parametrize("lag", [0.0, 0.25, 1.2345678, -0.8])
def test_audio_lag_within_one_sample(lag):
    rng = np.random.default_rng(1)
    events = [(rng.uniform(0, 28), rng.uniform(300, 2500)) for _ in range(12)]
    rec = _tone_track(48000, 0.0, 30.0, events, rng)
    cam = _tone_track(44100, lag, 28.0, events, rng)
    r = Y.audio_lag(rec, 48000, cam, 44100) if lag >= 0 else Y.audio_lag(rec, 48000, cam, 44100)
    assert r.rate == 48000
    assert abs(r.lag_s - lag) * 48000 <= 1.0
    assert r.confidence > 0.5


def test_audio_lag_of_a_long_recording_within_one_sample():
    """25 min at 48 kHz against 44.1 kHz (its time is a `make bench` figure)."""
    from street2gis.bench.bench_sync import long_audio
    rec, cam, lag = long_audio(minutes=25)
    r = Y.audio_lag(rec, 48000, cam, 44100)
    assert abs(r.lag_s - lag) * 48000 <= 1.0


def test_image_offset_recovers_a_shift():
    rng = np.random.default_rng(3)
    # a slowly varying appearance signal: random walk of descriptors
    n, d = 120, 64
    walk = np.cumsum(rng.standard_normal((n, d)), axis=0)
    ref_t = (np.arange(n) * 0.5e9).astype(np.int64)
    true_off = int(-123.37e9)
    cam_host = ref_t[5:-5] + int(0.21e9)
    j = np.searchsorted(ref_t, cam_host) - 1
    w = ((cam_host - ref_t[j]) / 0.5e9)[:, None]
    cam_desc = (1 - w) * walk[j] + w * walk[j + 1] + 0.3 * rng.standard_normal((len(j), d))
    norm = lambda a: (a - a.mean(1, keepdims=True)) / np.linalg.norm(a - a.mean(1, keepdims=True), axis=1, keepdims=True)  # noqa: E731
    r = Y.image_clock_offset(ref_t, norm(walk), cam_host + true_off, norm(cam_desc),
                             prior_offset_ns=true_off + int(7e9), window_s=20)
    assert abs(r.offset_ns - true_off) < 0.5e9 / 2


# ------------------------------------------------------------------ simulated truth
@pytest.fixture(scope="module", params=SEEDS)
def synced(request, tmp_path_factory):
    root = simulated(request.param)
    out = tmp_path_factory.mktemp(f"sync{request.param}") / "session.gpkg"
    from street2gis.algorithms.io.recording_reader import import_recording
    import_recording(root / "recording", out)
    result = Y.sync_streams(out)
    truth = json.loads((root / "world" / "truth.json").read_text())
    return out, result, truth


def test_trajectory_error_equals_the_injected_noise(synced):
    out, _, truth = synced
    tr = S.read_layer(out, "trajectory")
    ep = truth["gnss"]["epochs"]
    assert len(tr["lat"]) == len(ep["lat"])
    # the imported positions are the encoded ones (1e-7 deg) ...
    assert np.max(np.abs(tr["lat"] - np.array(ep["lat"]))) < 1.5e-7
    # ... so their error against the true path is the injected noise
    lat0 = np.radians(np.mean(tr["lat"]))
    north = (tr["lat"] - np.array(ep["true_lat"])) * np.pi / 180 * 6371000.0
    east = (tr["lon"] - np.array(ep["true_lon"])) * np.pi / 180 * 6371000.0 * np.cos(lat0)
    assert np.allclose(north, ep["err_n_m"], atol=0.03) and np.allclose(east, ep["err_e_m"], atol=0.03)
    assert np.array_equal(tr["host_time_ns"], np.array(ep["host_time_ns"], dtype=np.int64))


def test_audio_lag_and_camera_clock(synced):
    out, _, truth = synced
    cal = {r["name"]: r for r in S.read_calibration(out)}
    lag = cal["audio_lag:camera"]["value"]
    assert abs(lag["lag_s"] - truth["audio"]["camera_lag_s"]) * lag["rate"] <= 1.0
    off = cal["clock:camera"]["offset_ns"] / 1e9
    period = 1.0 / truth["options"]["camera_fps"]
    assert abs(off - truth["clocks"]["camera_device_minus_host_s"]) < period
    assert cal["clock:camera"]["method"] == "audio cross-correlation"


def test_every_association_equals_the_truth(synced):
    out, result, truth = synced
    sync = S.read_layer(out, "sync")
    stereo_t = np.array([f["t"] for f in truth["frames_stereo"]])
    for stream in ("camera", "lidar"):
        true_t = np.array([f["t"] for f in truth[f"frames_{stream}"]])
        true_nearest = np.argmin(np.abs(true_t[None, :] - stereo_t[:, None]), axis=1)
        rows = sync["stream"] == stream
        ours = np.where(sync["matched"][rows], sync["frame"][rows], -1)
        gap = np.abs(true_t[true_nearest] - stereo_t)
        expect = np.where(gap <= 0.050, true_nearest, -1)
        assert np.array_equal(ours, expect), stream
    cam = S.read_layer(out, "frames_camera")
    assert np.all(cam["geotag"][1:-1] == "interpolated")


def test_sync_bad_reference(synced):
    out, _, _ = synced
    with pytest.raises(UserError, match="no frames_zed"):
        Y.sync_streams(out, reference="zed")
