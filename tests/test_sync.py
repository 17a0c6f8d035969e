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
    # every arrival stamp is kept; host_time_ns is the measurement time (test_gnss_fixes_at_...)
    assert np.array_equal(tr["arrival_ns"], np.array(ep["host_time_ns"], dtype=np.int64))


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


# ------------------------------------------------------------------ GNSS measurement times
def _true_measurement_ns(tr, truth):
    """A fix's true measurement time on the host clock: its UTC + the simulated host - UTC."""
    return np.asarray(tr["utc_ns"], np.int64) + int(round(truth["clocks"]["host_minus_utc_s"] * 1e9))


def test_gnss_fixes_at_their_measurement_times(synced):
    """The simulated receiver delivers a fix 40 ms + the serial transfer + jitter after it
    measured it (about 50 ms); sync puts it back at its measurement, by a latency estimated
    against the IMU (the 40 m rides: one start and stop each way, no turn, so the lag is known
    to ~15 ms only: test_gnss_latency_on_a_ride_with_turns shows a few ms)."""
    out, result, truth = synced
    tr = S.read_layer(out, "trajectory")
    cal = {r["name"]: r for r in S.read_calibration(out)}
    row = cal["gnss_latency"]
    assert row["kind"] == "gnss_latency" and row["reference"] == "imu" and "IMU" in row["method"]
    sigma_ms = row["value"]["sigma_ms"]
    assert 0 < sigma_ms < 25 and 0 < row["confidence"] < 1
    true_ns = _true_measurement_ns(tr, truth)
    before = np.median(tr["arrival_ns"] - true_ns) / 1e6
    after = np.median(tr["host_time_ns"] - true_ns) / 1e6
    assert 45 < before < 60                         # what the arrival stamps were off
    assert abs(after) < max(3 * sigma_ms, 5.0) and abs(after) < before / 2.5
    # the jitter is gone: the measurement times are as regular as the receiver's epochs
    assert np.std((tr["host_time_ns"] - true_ns) / 1e6) < 0.2 < np.std((tr["arrival_ns"] - true_ns) / 1e6)
    assert any(line.startswith("GNSS latency") and "against the IMU" in line for line in result.log)
    assert row["offset_ns"] == pytest.approx(np.median(tr["arrival_ns"] - tr["host_time_ns"]), abs=4e6)


def test_frames_placed_where_the_fixes_were(synced):
    """The frames' geotags follow the re-timed fixes: interpolated at the frames' times on the
    fixes at their TRUE measurement times, the same fixes give the timing-free position; the
    synced geotags are closer to it than geotags on the arrival stamps."""
    out, _, truth = synced
    tr = S.read_layer(out, "trajectory")
    fr = S.read_layer(out, "frames_stereo")
    t = np.asarray(fr["host_time_ns"], np.int64)
    ideal = Y.geotag(_true_measurement_ns(tr, truth), tr["lat"], tr["lon"], t)
    by_arrival = Y.geotag(tr["arrival_ns"], tr["lat"], tr["lon"], t)
    lat0 = np.radians(np.nanmean(tr["lat"]))

    def rms_m(lat, lon):
        dn = (lat - ideal[0]) * np.pi / 180 * 6371000.0
        de = (lon - ideal[1]) * np.pi / 180 * 6371000.0 * np.cos(lat0)
        return float(np.sqrt(np.nanmean(dn ** 2 + de ** 2)))

    ours, old = rms_m(fr["lat"], fr["lon"]), rms_m(*by_arrival[:2])
    print(f"frame placement from timing: {old:.3f} m by arrival, {ours:.3f} m synced")
    assert old > 0.1 and ours < old / 2
    assert np.all(fr["geotag"][1:-1] == "interpolated")


def test_sync_twice_subtracts_the_latency_once(synced, tmp_path):
    """A second sync (and the sync review's save, which re-syncs) starts again from the
    arrival stamps: the same measurement times, one gnss_latency row."""
    from street2gis.algorithms import session_review as R
    out, _, _ = synced
    copy = tmp_path / "again.gpkg"
    copy.write_bytes(out.read_bytes())
    first = S.read_layer(copy, "trajectory")
    Y.sync_streams(copy)
    second = S.read_layer(copy, "trajectory")
    assert np.array_equal(second["host_time_ns"], first["host_time_ns"])
    assert np.array_equal(second["arrival_ns"], first["arrival_ns"])
    R.save_camera_offset(copy, R.camera_clock(copy).offset_ns)
    third = S.read_layer(copy, "trajectory")
    assert np.array_equal(third["host_time_ns"], first["host_time_ns"])
    assert [r["name"] for r in S.read_calibration(copy)].count("gnss_latency") == 1
    assert np.array_equal(S.read_layer(copy, "frames_stereo")["lat"], S.read_layer(out, "frames_stereo")["lat"],
                          equal_nan=True)


def test_without_imu_the_latency_is_not_guessed(synced, tmp_path):
    """No IMU: the jitter and the drift still go (lower envelope), the constant latency stays,
    and the log and the calibration row say so."""
    out, _, truth = synced
    tr = S.read_layer(out, "trajectory")
    traj = {k: v for k, v in tr.items() if k not in ("fid", "time_utc", "geom_lon", "geom_lat", "host_time_ns")}
    traj["host_time_ns"] = traj.pop("arrival_ns")          # as import wrote it
    fr = S.read_layer(out, "frames_stereo")
    frames = {"stereo": {k: v for k, v in fr.items() if k not in ("fid", "time_utc", "geom_lon", "geom_lat")}}
    noimu = tmp_path / "noimu.gpkg"
    S.write_session(noimu, traj, frames, imu=None, info={"manifest": {"sensors": {}}})
    result = Y.sync_streams(noimu)
    row = {r["name"]: r for r in S.read_calibration(noimu)}["gnss_latency"]
    assert row["offset_ns"] == 0 and row["confidence"] == 0 and row["value"]["fallback"] == "no IMU in the session"
    assert any("GNSS latency NOT estimated: no IMU" in line for line in result.log)
    got = S.read_layer(noimu, "trajectory")
    err = (got["host_time_ns"] - _true_measurement_ns(got, truth)) / 1e6
    assert np.std(err) < 0.2 and 45 < np.median(err) < 55      # jitter gone, latency not


def _ride(seed, latency_s, poly=None, traj=None):
    """GNSS and IMU alone (no images: ~1 s) along ``poly`` (m) or a ``traj``: the fixes as read, the
    IMU columns and the fixes' true measurement times on the host clock."""
    from street2gis.algorithms.io.gnss import read_gnss
    from street2gis.algorithms.io.recording_reader import read_witmotion
    from street2gis.algorithms.simulation import gnss_sim, imu_sim
    from street2gis.algorithms.simulation.trajectory import simulate_motion
    traj = traj or simulate_motion(np.asarray(poly, float))
    epoch, host_minus_utc = 1_726_995_600, 0.3
    t = np.arange(0, traj.duration, 0.1)
    st = traj.at(t)
    lat = 48 + st["y"] / 111_320.0
    lon = 11 + st["x"] / (111_320.0 * np.cos(np.radians(48)))
    g = gnss_sim.simulate_gnss(epoch - host_minus_utc + t, lat, lon, np.full_like(t, 62.0), st["speed"],
                               st["heading_deg"], rate_hz=10, seed=seed, host_offset_s=host_minus_utc,
                               latency_s=latency_s)
    track = read_gnss(g.ubx, host_index=(g.ubx_index[:, 1], g.ubx_index[:, 0])).track
    track = track.subset(track.valid)
    data, index, _ = imu_sim.simulate_imu(traj.t, traj.heading_deg, traj.speed, rate_hz=100, seed=seed,
                                          host_epoch_ns=epoch * 10**9)
    imu, _ = read_witmotion(data, index)
    return track, imu, track.utc_ns + int(host_minus_utc * 1e9)


TURNS = [(0, 0), (30, 0), (30, 25), (60, 25), (60, -5), (95, -5), (95, 20)]


@pytest.mark.parametrize("seed,latency_s", [(4, 0.04), (5, 0.12)])
def test_gnss_latency_on_a_ride_with_turns(seed, latency_s):
    """A 190 m ride with five corners (slowing and turning): the latency (the receiver's
    ``latency_s`` + 8.7 ms for the 100-byte NAV-PVT at 115200 baud) is estimated within
    a few ms, whatever it is; the GNSS stream alone could not tell it from the host offset.
    (Seeds 1-12 of this ride: errors -8.7..+1.8 ms, RMS 3.8 ms, against a reported 3 ms.)"""
    from street2gis.algorithms.sensors.gnss_latency import gnss_timing
    track, imu, true_ns = _ride(seed, latency_s, TURNS)
    g = gnss_timing(track.host_time_ns, track.utc_ns, track.speed, track.heading, imu, imu_baud=115200)
    assert not g.fallback and g.lag.sigma_s < 0.005
    err_ms = np.median(g.measured_ns - true_ns) / 1e6
    assert abs(err_ms) < 10.0, err_ms
    assert abs(g.latency_ns / 1e9 - (latency_s + 100 * 10 / 115200)) < 0.010
    assert g.lag.channels["course"]["fixes"] > 100 and g.lag.channels["speed"]["segments"] >= 1


def test_gnss_latency_falls_back_without_motion():
    """A rig that never moves: nothing to see the lag by; the fallback says so."""
    from street2gis.algorithms.sensors.gnss_latency import gnss_timing
    from street2gis.algorithms.simulation.trajectory import Trajectory
    t = np.arange(0, 40.0, 0.005)
    z = np.zeros_like(t)
    track, imu, true_ns = _ride(6, 0.04, traj=Trajectory(t, z, z, z + 90.0, z, z, z, z))
    g = gnss_timing(track.host_time_ns, track.utc_ns, track.speed, track.heading, imu, imu_baud=115200)
    assert g.latency_ns == 0 and g.confidence == 0 and g.fallback
    assert "motion" in g.fallback or "overlaps" in g.fallback
    assert np.std((g.measured_ns - true_ns) / 1e6) < 0.2


def test_lower_envelope_removes_positive_jitter_and_drift():
    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0, 600e9, 3000)).astype(np.int64)
    d = (0.25e9 + 20e-6 * t + rng.exponential(3e6, t.size)).astype(np.int64)   # 20 ppm drift
    from street2gis.algorithms.sensors.gnss_latency import lower_envelope
    env = lower_envelope(t, d)
    assert env.slope == pytest.approx(20e-6, abs=0.1e-6)
    assert np.max(np.abs(env(t) - (0.25e9 + 20e-6 * t))) < 0.1e6     # within 0.1 ms
    assert env.jitter_ns.min() > -1 and np.median(env.jitter_ns) == pytest.approx(np.log(2) * 3e6, rel=0.1)
