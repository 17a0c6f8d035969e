"""Sensor byte formats and simulators: what is written through the field's
libraries reads back through them, exactly (fast: well under 30 s)."""
from __future__ import annotations

import datetime as dt
import io
import json
import os

import numpy as np
import pytest

from street2gis.algorithms.sensors import witmotion as wm
from street2gis.algorithms.sensors.host_index import (
    IndexAppender, ByteStreamIndexer, check_byte_index, host_time_of_offsets,
    read_byte_index, read_csv, write_byte_index, write_csv)
from street2gis.algorithms.sensors.pointcloud import read_scan, write_scan
from street2gis.algorithms.simulation.audio_sim import (
    SoundEvent, random_events, read_wav, simulate_audio, write_wav)
from street2gis.algorithms.simulation.gnss_sim import (
    _radii, gps_to_utc_s, simulate_gnss, utc_to_gps_ms)
from street2gis.algorithms.simulation.imu_sim import (
    SAMPLE_BYTES, heading_to_yaw, simulate_imu, yaw_to_heading)

from .conftest import SHARED_DATA

pyubx2 = pytest.importorskip("pyubx2")
pynmeagps = pytest.importorskip("pynmeagps")

T0 = 1727002800.0          # 2024-09-22T11:00:00Z
NOISE_M = 1.1


def _route(duration_s=150.0, step=0.1):
    """A short scooter route near Tartu: straight, a left turn, straight."""
    t = T0 + np.arange(0.0, duration_s, step)
    s = t - T0
    speed = np.clip(s * 0.8, 0, 4.0)
    course = 40.0 - np.clip((s - 60.0) * 9.0, 0, 90.0)       # 90 deg left turn
    r_m, r_n = _radii(58.38)
    vn = speed * np.cos(np.radians(course))
    ve = speed * np.sin(np.radians(course))
    lat = 58.38 + np.degrees(np.cumsum(vn) * step / r_m)
    lon = 26.72 + np.degrees(np.cumsum(ve) * step / (r_n * np.cos(np.radians(58.38))))
    alt = 60.0 + 0.01 * s
    return t, lat, lon, alt, speed, course


@pytest.fixture(scope="module")
def gnss():
    t, lat, lon, alt, speed, course = _route()
    return simulate_gnss(t, lat, lon, alt, speed, course, rate_hz=1.0, noise_m=NOISE_M,
                         seed=11, host_offset_s=123.456, latency_s=0.04, nofix_epochs=3)


def _ubx_messages(data):
    r = pyubx2.UBXReader(io.BytesIO(data), protfilter=pyubx2.UBX_PROTOCOL,
                         validate=pyubx2.VALCKSUM, quitonerror=pyubx2.ERR_RAISE)
    return [(raw, p) for raw, p in r]


def _nmea_messages(data):
    r = pynmeagps.NMEAReader(io.BytesIO(data), validate=pynmeagps.VALCKSUM,
                             quitonerror=pynmeagps.ERR_RAISE)
    return [(raw, p) for raw, p in r]


# ---------------------------------------------------------------- GNSS / UBX
def test_ubx_nav_pvt_round_trip(gnss):
    ep = gnss.epochs
    msgs = _ubx_messages(gnss.ubx)
    assert len(msgs) == len(ep["t_utc_s"]) > 100
    assert all(p.identity == "NAV-PVT" for _, p in msgs)
    for raw, _ in msgs:                       # checksum by hand, too
        ck_a = ck_b = 0
        for b in raw[2:-2]:
            ck_a = (ck_a + b) & 0xFF
            ck_b = (ck_b + ck_a) & 0xFF
        assert raw[-2:] == bytes((ck_a, ck_b))
    lat = np.array([p.lat for _, p in msgs])
    lon = np.array([p.lon for _, p in msgs])
    hmsl = np.array([p.hMSL for _, p in msgs]) / 1000.0
    fix = np.array([p.fixType for _, p in msgs])
    np.testing.assert_array_equal(fix, ep["fix_type"])
    assert list(fix[:3]) == [0, 0, 0] and np.all(fix[3:] == 3)
    np.testing.assert_array_equal(np.rint(lat * 1e7), np.rint(ep["lat"] * 1e7))
    np.testing.assert_array_equal(np.rint(lon * 1e7), np.rint(ep["lon"] * 1e7))
    np.testing.assert_allclose(hmsl, ep["alt"], atol=1e-9)
    ok = fix == 3
    r_m, r_n = _radii(ep["true_lat"][ok])
    de = np.radians(lon[ok] - ep["true_lon"][ok]) * r_n * np.cos(np.radians(ep["true_lat"][ok]))
    dn = np.radians(lat[ok] - ep["true_lat"][ok]) * r_m
    herr = np.hypot(de, dn)
    assert herr.max() < 4 * NOISE_M                       # ~4 sigma (2D)
    assert 0.4 * NOISE_M < np.sqrt(np.mean(herr ** 2)) < 1.8 * NOISE_M   # realistic ~1 m
    assert np.abs(hmsl[ok] - ep["true_alt"][ok]).max() < 4 * 1.5 * NOISE_M
    p = msgs[10][1]
    assert p.validDate == 1 and p.validTime == 1 and p.gnssFixOk == 1 and p.numSV >= 8
    assert abs(p.hAcc / 1000.0 - NOISE_M) < 0.3 * NOISE_M
    assert p.height - p.hMSL == 18000
    speed = np.array([q.gSpeed for _, q in msgs]) / 1000.0
    np.testing.assert_allclose(speed[ok], ep["true_speed_mps"][ok], atol=0.3)
    # no-fix epochs carry no position
    assert msgs[0][1].lat == 0 and msgs[0][1].gnssFixOk == 0 and msgs[0][1].invalidLlh == 1


def test_ubx_time_fields_and_leap_seconds(gnss):
    ep = gnss.epochs
    for _, p in _ubx_messages(gnss.ubx)[::7]:
        utc = dt.datetime(p.year, p.month, p.day, p.hour, p.min, p.second,
                          tzinfo=dt.timezone.utc).timestamp() + p.nano * 1e-9
        week = int((utc - 315964800 + 18) // 604800)
        itow_from_utc = round((utc - 315964800 + 18 - week * 604800) * 1000)
        assert p.iTOW == itow_from_utc                    # GPS = UTC + 18 s
        assert abs(gps_to_utc_s(week, p.iTOW) - utc) < 1e-3
    assert np.any(ep["nano_ns"] < 0)                      # like real receivers
    # a fixed point: 2024-09-22T00:00:00Z is GPS week 2333, TOW 18 s
    wk, tow = utc_to_gps_ms(int(dt.datetime(2024, 9, 22, tzinfo=dt.timezone.utc).timestamp() * 1000))
    assert (int(wk), int(tow)) == (2333, 18_000)


@pytest.mark.skipif(SHARED_DATA is None, reason="shared real data not found")
def test_leap_seconds_agree_with_real_receiver():
    """A real ZED-F9P NAV-PVT: its iTOW and UTC fields obey the same relation
    (18 leap seconds, signed nano) that the simulator writes."""
    with open(SHARED_DATA / "gnss" / "ubx-pygpsdata-NAV.log", "rb") as fh:
        msgs = [p for _, p in pyubx2.UBXReader(fh, protfilter=pyubx2.UBX_PROTOCOL)]
    pvt = next(p for p in msgs if p.identity == "NAV-PVT")
    tgps = next(p for p in msgs if p.identity == "NAV-TIMEGPS")
    assert tgps.leapS == 18
    utc = dt.datetime(pvt.year, pvt.month, pvt.day, pvt.hour, pvt.min, pvt.second,
                      tzinfo=dt.timezone.utc).timestamp() + pvt.nano * 1e-9
    wk, tow = utc_to_gps_ms(round(utc * 1000))
    assert int(wk) == tgps.week and int(tow) == pvt.iTOW


def test_nmea_round_trip(gnss):
    ep = gnss.epochs
    msgs = _nmea_messages(gnss.nmea)
    n = len(ep["t_utc_s"])
    assert [p.msgID for _, p in msgs] == ["GGA", "RMC", "VTG"] * n
    assert all(p.talker == "GN" for _, p in msgs)
    gga = [p for _, p in msgs if p.msgID == "GGA"]
    rmc = [p for _, p in msgs if p.msgID == "RMC"]
    vtg = [p for _, p in msgs if p.msgID == "VTG"]
    ok = ep["fix_type"] == 3
    prec = 1e-5 / 60.0 / 2 + 1e-9                         # 5 decimals of minutes
    for i in np.flatnonzero(ok):
        assert gga[i].quality == 1 and rmc[i].status == "A" and vtg[i].posMode == "A"
        assert abs(gga[i].lat - ep["lat"][i]) <= prec and abs(gga[i].lon - ep["lon"][i]) <= prec
        assert abs(rmc[i].lat - ep["lat"][i]) <= prec and abs(rmc[i].lon - ep["lon"][i]) <= prec
        assert abs(gga[i].alt - ep["alt"][i]) <= 0.05 + 1e-9
        assert abs(rmc[i].spd / (3600 / 1852) - ep["speed_mps"][i]) < 1e-3
        assert abs(vtg[i].sogk / 3.6 - ep["speed_mps"][i]) < 1e-3
        t = dt.datetime.fromtimestamp(ep["t_utc_s"][i], dt.timezone.utc)
        assert gga[i].time == t.time().replace(tzinfo=None)
        assert rmc[i].date == t.date()
    for i in np.flatnonzero(~ok):
        assert gga[i].quality == 0 and gga[i].lat == "" and rmc[i].status == "V"
    # NMEA and UBX describe the same epochs
    ubx = [p for _, p in _ubx_messages(gnss.ubx)]
    for i in np.flatnonzero(ok)[::9]:
        assert (ubx[i].hour, ubx[i].min, ubx[i].second) == \
            (gga[i].time.hour, gga[i].time.minute, gga[i].time.second)


def test_gnss_host_index(gnss, tmp_path):
    for data, idx, per_epoch in ((gnss.ubx, gnss.ubx_index, 1), (gnss.nmea, gnss.nmea_index, 3)):
        assert idx.shape == (per_epoch * len(gnss.epochs["t_utc_s"]), 3)
        assert check_byte_index(idx, len(data)) == []
        assert np.all(np.diff(idx[:, 0]) > 0)
    delay = gnss.ubx_index[:, 0] / 1e9 - gnss.epochs["t_utc_s"] - 123.456
    assert np.all(delay > 0.04) and np.all(delay < 0.2)
    # every row is exactly one message
    for o, n in gnss.nmea_index[:, 1:]:
        s = gnss.nmea[o:o + n]
        assert s.startswith(b"$GN") and s.endswith(b"\r\n") and s.count(b"$") == 1
    paths = gnss.write(tmp_path / "gnss")
    json.dumps(gnss.truth())
    assert paths["ubx"].read_bytes() == gnss.ubx
    np.testing.assert_array_equal(read_byte_index(paths["nmea_index"]), gnss.nmea_index)
    assert not [p for p in os.listdir(tmp_path / "gnss") if p.endswith(".tmp")]


def test_gnss_10hz_grid():
    t, lat, lon, alt, speed, course = _route(20.0)
    g = simulate_gnss(t, lat, lon, alt, speed, course, rate_hz=10, noise_m=0.5, seed=3)
    assert np.all(np.diff(g.epochs["unix_ms"]) == 100)
    msgs = _ubx_messages(g.ubx)
    assert len(msgs) == len(g.epochs["unix_ms"])
    assert {round(p.nano, -6) for _, p in msgs[:10]} == {k * 100_000_000 for k in range(10)}


def test_heading_of_motion_is_dropped_at_a_standstill():
    """A rig that stands 10 s and sets off: the course the receiver reports at rest is velocity
    noise, so the reader drops it (UBX: by the receiver's headAcc; NMEA, which has none: by
    speed) and keeps every moving epoch's course, within a few degrees of the truth."""
    from street2gis.algorithms.io import gnss as G
    t, lat, lon, alt, _, course = _route(40.0)
    speed = np.clip((t - T0 - 10.0) * 0.8, 0, 4.0)
    g = simulate_gnss(t, lat, lon, alt, speed, course, rate_hz=1.0, noise_m=NOISE_M, seed=5)
    true_speed, true_course = g.epochs["true_speed_mps"], g.epochs["true_course_deg"]
    for stream in (g.ubx, g.nmea):
        track = G.read_gnss(stream).track
        assert len(track) == len(true_speed)
        still = true_speed < 0.05
        assert still.sum() >= 10 and np.all(np.isnan(track.heading[still]))
        fast = true_speed >= 1.5
        error = (track.heading[fast] - true_course[fast] + 180.0) % 360.0 - 180.0
        assert fast.sum() >= 15 and np.all(np.isfinite(error)) and np.abs(error).max() < 5.0
    # a real ZED-F9P at rest reports headAcc 30-180 deg: no heading
    real = G.read_gnss(SHARED_DATA / "gnss" / "ubx-pygpsdata-NAV.log").track
    assert len(real) == 1 and real.speed[0] < 0.1 and np.isnan(real.heading[0])


# ---------------------------------------------------------------- WitMotion
@pytest.fixture(scope="module")
def imu():
    t, _, _, _, speed, course = _route(80.0, 0.05)      # includes the left turn
    return simulate_imu(t, course, speed, rate_hz=100, seed=5, host_offset_s=123.456,
                        device_time_offset_s=-2.5, drift_ppm=30.0)


def _truth(imu):
    return {k: (np.asarray(v) if isinstance(v, list) else v) for k, v in imu[2].items()}


def test_imu_truth_is_json_ready(imu):
    json.dumps(imu[2])


def test_witmotion_packets_and_values(imu):
    data, index, _ = imu
    truth = _truth(imu)
    n = len(truth["t_s"])
    assert len(data) == n * SAMPLE_BYTES
    pk = np.frombuffer(data, np.uint8).reshape(-1, 11)
    assert np.all(pk[:, 0] == 0x55)
    assert np.all((pk[:, :10].sum(axis=1) & 0xFF) == pk[:, 10])      # every checksum
    assert list(pk[:5, 1]) == [0x50, 0x51, 0x52, 0x53, 0x54]
    arr, stats = wm.decode_stream(data)
    assert stats["packets"] == 5 * n and stats["skipped_bytes"] == 0 and stats["bad_checksum"] == 0
    assert wm.COLUMNS["gyro"] == ("wx", "wy", "wz", "temp_c")
    for name, scale, key in (("accel", wm.ACCEL_SCALE_G, "accel_g"),
                             ("gyro", wm.GYRO_SCALE_DPS, "gyro_dps")):
        assert arr[name].shape == (n, 4)
        np.testing.assert_allclose(arr[name][:, :3], truth[key], rtol=0, atol=scale / 2 + 1e-12)
    d = (arr["angle"][:, :3] - truth["angle_deg"] + 180) % 360 - 180
    assert np.abs(d).max() <= wm.ANGLE_SCALE_DEG / 2 + 1e-12
    assert np.abs(arr["mag"][:, :3] - truth["mag"]).max() <= 0.5
    np.testing.assert_allclose(arr["accel"][:, 3], truth["temp_c"], atol=0.005 + 1e-9)
    np.testing.assert_allclose(arr["time"][:, 0], truth["device_time_s"], atol=5e-4)
    np.testing.assert_array_equal(arr["accel_offset"], truth["offset"] + 11)
    # physics of the level scooter: gravity on +z, yaw = -heading, centripetal v*omega
    assert abs(np.median(arr["accel"][:, 2]) - 1.0) < 0.01
    dh = (yaw_to_heading(arr["angle"][:, 2]) - truth["heading_deg"] + 180) % 360 - 180
    assert np.abs(dh).max() < 0.5 and truth["heading_deg"].min() < 5 and truth["heading_deg"].max() > 355
    turn = np.abs(truth["yaw_rate_dps"]) > 5
    assert turn.sum() > 100 and np.all(truth["yaw_rate_dps"][turn] > 0)   # left turn: CCW, yaw up
    np.testing.assert_allclose(truth["accel_g_clean"][turn, 1],
                               truth["speed_mps"][turn] * np.radians(truth["yaw_rate_dps"][turn]) / wm.G0,
                               atol=0.03)
    np.testing.assert_allclose(arr["gyro"][:, 2], truth["gyro_z_dps"], atol=0.5)
    assert heading_to_yaw(90.0) == -90.0 and heading_to_yaw(270.0) == 90.0


def test_imu_host_index(imu):
    data, index, _ = imu
    truth = _truth(imu)
    assert check_byte_index(index, len(data)) == []
    gaps = np.diff(index[:, 0]) / 1e6
    assert gaps.min() >= 4.0 and gaps.max() <= 21.0                # 5-20 ms USB reads
    assert np.any(index[:, 2] % 11 != 0)                         # chunks split packets
    delay = truth["host_time_ns"] / 1e9 - truth["t_s"] - 123.456
    assert delay.min() > 0.0048 and delay.max() < 0.030   # UART burst + read gap
    # drift: 30 ppm faster device clock than true time
    dur_true = truth["t_s"][-1] - truth["t_s"][0]
    dur_dev = truth["device_time_s"][-1] - truth["device_time_s"][0]
    assert abs(dur_dev / dur_true - 1 - 30e-6) < 1e-7


def test_imu_host_epoch():
    """Host-relative truth times + a host epoch, as the recording simulator calls it."""
    t = np.arange(0.0, 5.0, 0.1)
    epoch = 1_726_995_600 * 1_000_000_000
    data, index, truth = simulate_imu(t, np.full(t.size, 90.0), np.full(t.size, 2.0),
                                      rate_hz=50, seed=1, host_epoch_ns=epoch)
    assert 0 < index[0, 0] - epoch < 30_000_000
    arr, _ = wm.decode_stream(data)
    assert abs(arr["time"][0, 0] - epoch / 1e9) < 1e-3 and arr["time"][0, 1] == 2024
    np.testing.assert_allclose(arr["angle"][:, 2], -90.0, atol=0.5)


def test_witmotion_streaming_equals_whole(imu):
    data = imu[0][:30000]
    arr, stats = wm.decode_stream(data)
    p = wm.WitMotionParser()
    rng = np.random.default_rng(0)
    pk, i = [], 0
    while i < len(data):
        k = int(rng.integers(1, 120))
        pk += p.feed(data[i:i + k])
        i += k
    pk += p.flush()
    assert len(pk) == stats["packets"] == p.stats.packets
    acc = [q for q in pk if q.kind == "accel"]
    np.testing.assert_array_equal([q.values["ax"] for q in acc], arr["accel"][:, 0])
    np.testing.assert_array_equal([q.offset for q in acc], arr["accel_offset"])
    assert p.stats.as_dict() == stats
    p2 = wm.WitMotionParser()
    parts = [p2.feed_arrays(data[i:i + 999]) for i in range(0, len(data), 999)]
    np.testing.assert_array_equal(np.concatenate([q["gyro"] for q in parts]), arr["gyro"])


def test_witmotion_resync_after_garbage(imu):
    data = imu[0][: 200 * 11]
    clean, _ = wm.decode_stream(data)
    rng = np.random.default_rng(1)
    non55 = np.array([b for b in range(256) if b != 0x55], np.uint8)
    out, garbage, fakes = bytearray(), 0, 0
    for j in range(200):
        out += data[11 * j: 11 * j + 11]
        if j % 17 == 3:                       # a run of random bytes
            g = rng.choice(non55, int(rng.integers(1, 30))).tobytes()
            out += g
            garbage += len(g)
        if j % 29 == 5:                       # a header with a bad checksum
            f = bytearray(wm.encode_packet(0x51, rng.choice(non55, 8).tobytes()))
            f[10] = (f[10] + 1) & 0xFF
            if f[10] == 0x55:
                f[10] = 0x56
            out += f
            garbage += 11
            fakes += 1
    arr, stats = wm.decode_stream(bytes(out))
    assert stats["packets"] == 200
    assert stats["skipped_bytes"] == garbage and stats["bad_checksum"] == fakes
    for k in ("time", "accel", "gyro", "angle", "mag"):
        np.testing.assert_array_equal(arr[k], clean[k])
    # a packet cut short mid-stream costs that packet only
    cut = data[:55] + data[55 + 4: 11 * 40]
    arr2, st2 = wm.decode_stream(cut)
    assert st2["packets"] == 39 and st2["skipped_bytes"] == 7
    # streaming sees the same
    p = wm.WitMotionParser()
    for i in range(0, len(out), 7):
        p.feed(bytes(out[i:i + 7]))
    p.flush()
    assert p.stats.as_dict() == stats


def test_witmotion_truncated_stream(imu):
    data = imu[0][: 50 * 11]
    arr, st = wm.decode_stream(data[:-5])
    assert st["packets"] == 49 and st["truncated_bytes"] == 6 and st["skipped_bytes"] == 0
    p = wm.WitMotionParser()
    got = p.feed(data[:-5])
    assert len(got) == 49 and p.pending == 6
    got2 = p.feed(data[-5:])
    assert len(got2) == 1 and p.pending == 0 and got2[0].offset == 49 * 11


def test_witmotion_encode_scales_and_commands():
    b = wm.encode_packets(accel_g=[[1.0, -2.0, 16.5]], temp_c=25.3)
    assert b[:2] == b"\x55\x51" and wm.packet_checksum_ok(b)
    w = np.frombuffer(b[2:10], "<i2")
    assert list(w) == [2048, -4096, 32767, 2530]                      # clipped at +16 g
    b = wm.encode_packets(angle_deg=[[180.0, -90.0, 45.0]])
    assert list(np.frombuffer(b[2:10], "<i2")[:3]) == [-32768, -16384, 8192]
    b = wm.encode_packets(device_time_s=[dt.datetime(2024, 9, 22, 11, 0, 5, 250000,
                                                     tzinfo=dt.timezone.utc).timestamp()])
    assert b[2:10] == bytes([24, 9, 22, 11, 0, 5, 250, 0])
    assert wm.cmd_unlock() == bytes.fromhex("FFAA6988B5")
    assert wm.cmd_save() == bytes.fromhex("FFAA000000")
    assert wm.cmd_set_rate(100) == bytes.fromhex("FFAA030900")
    assert wm.cmd_set_rate(200) == bytes.fromhex("FFAA030B00")
    assert wm.cmd_set_baud(115200) == bytes.fromhex("FFAA040600")
    assert wm.cmd_set_baud(9600) == bytes.fromhex("FFAA040200")
    assert wm.cmd_set_output(["time", "accel", "gyro", "angle", "mag"]) == bytes.fromhex("FFAA021F00")
    seq = wm.configuration_commands(rate_hz=100, baud=115200)
    assert seq[0] == wm.cmd_unlock() and seq[-1] == wm.cmd_save() and len(seq) == 4
    with pytest.raises(ValueError):
        wm.cmd_set_rate(33)


# ---------------------------------------------------------------- PCD
def test_pcd_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    beams, cols = 64, 256
    xyz = rng.normal(0, 10, (beams, cols, 3)).astype(np.float32)
    rmm = rng.integers(0, 120000, (beams, cols)).astype(np.uint32)
    rmm[3, :17] = 0
    refl = rng.integers(0, 256, (beams, cols)).astype(np.uint16)
    path = write_scan(tmp_path / "scans" / "000001.pcd", xyz, rmm, refl)
    head = path.read_bytes()[:300].decode("ascii", "replace")
    assert "FIELDS x y z range reflectivity ring column" in head
    assert f"WIDTH {cols}\n" in head and f"HEIGHT {beams}\n" in head and "DATA binary\n" in head
    s = read_scan(path)
    expect = xyz.copy()
    expect[rmm == 0] = np.nan
    assert s["xyz"].dtype == np.float32 and s["xyz"].shape == (beams, cols, 3)
    np.testing.assert_array_equal(s["xyz"], expect)               # NaN == NaN here
    np.testing.assert_array_equal(s["range"], rmm)
    np.testing.assert_array_equal(s["reflectivity"], refl)
    assert s["ring"][10, 20] == 10 and s["column"][10, 20] == 20
    assert os.listdir(tmp_path / "scans") == ["000001.pcd"]          # no temp left


# ---------------------------------------------------------------- audio
@pytest.mark.parametrize("lag_s, seed", [(1.23456, 3), (-0.4321, 8)])
def test_audio_lag_by_cross_correlation(lag_s, seed, tmp_path):
    from scipy.signal import correlate, correlation_lags, resample_poly
    rec, cam, truth = simulate_audio(12.0, lag_s=lag_s, seed=seed)
    assert rec.dtype == np.int16 and cam.dtype == np.int16
    assert len(truth["events"]) >= 4 and {e["kind"] for e in truth["events"]} == \
        {"clap", "horn", "bell", "door_slam"}
    write_wav(tmp_path / "rec.wav", rec, 48000)
    write_wav(tmp_path / "cam.wav", cam, 44100)
    rec2, r1 = read_wav(tmp_path / "rec.wav")
    cam2, r2 = read_wav(tmp_path / "cam.wav")
    assert (r1, r2) == (48000, 44100)
    np.testing.assert_array_equal(rec2, rec)
    cam48 = resample_poly(cam2.astype(np.float64), 160, 147)      # 44.1 -> 48 kHz
    c = correlate(rec2.astype(np.float64), cam48, mode="full", method="fft")
    lag = correlation_lags(rec2.size, cam48.size, mode="full")[np.argmax(c)]
    assert abs(lag - truth["lag_samples_recorder_rate"]) <= 1.0


def test_random_events_and_explicit_events():
    ev = random_events(60.0, seed=4)
    assert len(ev) >= 4 and all(0 < e.time_s < 60 for e in ev)
    assert np.all(np.diff([e.time_s for e in ev]) >= 0.8)
    rec, cam, truth = simulate_audio(3.0, events=[SoundEvent(1.0, "clap", 0.8, 1)],
                                     lag_s=0.5, seed=0)
    assert truth["events"][0]["camera_time_s"] == pytest.approx(0.5)
    onset_rec = np.argmax(np.abs(rec) > 0.3 * np.abs(rec).max()) / 48000
    onset_cam = np.argmax(np.abs(cam) > 0.3 * np.abs(cam).max()) / 44100
    assert abs(onset_rec - 1.0) < 0.005 and abs(onset_cam - 0.5) < 0.005


# ---------------------------------------------------------------- host index
def test_host_index_helpers(tmp_path):
    rows = np.array([[1727002800123456789, 0, 10], [1727002800133456789, 10, 5],
                     [1727002800133456790, 15, 7]], np.int64)
    write_byte_index(tmp_path / "x.index.csv", rows)
    assert (tmp_path / "x.index.csv").read_text().splitlines()[0] == "host_time_ns,offset,length"
    np.testing.assert_array_equal(read_byte_index(tmp_path / "x.index.csv"), rows)
    assert check_byte_index(rows, 22) == []
    bad = rows.copy()
    bad[2, 1] = 16
    bad[1, 0] = 0
    assert len(check_byte_index(bad, 22)) == 3
    np.testing.assert_array_equal(host_time_of_offsets(rows, [0, 9, 10, 21, 22]),
                                  [rows[0, 0], rows[0, 0], rows[1, 0], rows[2, 0], -1])
    write_csv(tmp_path / "f.csv", ["frame", "host_time_ns", "file"],
                [(0, 1727002800123456789, "000000.png"), (1, 1727002800623456789, "000001.png")])
    d = read_csv(tmp_path / "f.csv")
    assert d["host_time_ns"].dtype == np.int64 and d["host_time_ns"][1] == 1727002800623456789
    assert list(d["file"]) == ["000000.png", "000001.png"]
    with ByteStreamIndexer(tmp_path / "s.index.csv", flush_every=1) as bi:
        bi.add(5, 3)
        bi.add(6, 4)
    np.testing.assert_array_equal(read_byte_index(tmp_path / "s.index.csv"), [[5, 0, 3], [6, 3, 4]])
    with IndexAppender(tmp_path / "a.csv", ["scan", "host_time_ns"]) as ap:
        ap.append(0, 10**18 + 1)
    assert read_csv(tmp_path / "a.csv")["host_time_ns"][0] == 10**18 + 1
