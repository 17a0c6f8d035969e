"""Readers against the real device files in shared/data/real (read in place)."""
import shutil
from datetime import datetime, timezone

import numpy as np
import pytest

from street2gis.algorithms.io import gnss as G
from street2gis.algorithms.io.datapoints import read_datapoints
from street2gis.algorithms.io.exif_images import read_exif, read_image_folder
from street2gis.algorithms.io.gpx import read_gpx
from street2gis.algorithms.progress import UserError

from .conftest import SHARED_DATA

pytestmark = pytest.mark.skipif(SHARED_DATA is None, reason="shared/data/real not found")
GNSS = SHARED_DATA / "gnss" if SHARED_DATA else None

import pyubx2  # noqa: E402
import pynmeagps  # noqa: E402


def bare_pyubx2(path):
    """What pyubx2 itself reports: NAV-PVT messages and those with a valid fix."""
    total = fixes = 0
    with open(path, "rb") as fh:
        for _, msg in pyubx2.UBXReader(fh, protfilter=7, quitonerror=pyubx2.ERR_IGNORE):
            if msg is not None and msg.identity == "NAV-PVT":
                total += 1
                fixes += int(msg.gnssFixOk and msg.fixType in (2, 3, 4))
    return total, fixes


@pytest.mark.parametrize("name", ["ubx-pygpsdata-NAV.log", "ubx-pygpsdata-MIXED2.log",
                                  "ubx-pygpsdata-BADCK2.log", "ubx-pygpsdata-BADEOF1.log",
                                  "nmea-pygpsdata-mixed.log"])
def test_ubx_fix_counts_equal_pyubx2(name):
    r = G.read_gnss(GNSS / name)
    total, fixes = bare_pyubx2(GNSS / name)
    assert r.track.message == "NAV-PVT"
    assert len(r.track) == total and total > 0
    assert r.report.records == fixes


def test_nav_pvt_fields_and_gps_time_to_utc():
    r = G.read_gnss(GNSS / "ubx-pygpsdata-NAV.log")
    t = r.track
    assert t.lat[0] == pytest.approx(53.4507228) and t.lon[0] == pytest.approx(-2.2402855)
    assert t.fix_type[0] == 3 and t.h_acc[0] == pytest.approx(1.491) and t.num_sv[0] == 26
    assert t.speed[0] == pytest.approx(0.008)
    # NAV-PVT's UTC (…:59 − 361668 ns) equals GPS week/iTOW − leap seconds from NAV-TIMEGPS
    with open(GNSS / "ubx-pygpsdata-NAV.log", "rb") as fh:
        tg = next(m for _, m in pyubx2.UBXReader(fh) if m.identity == "NAV-TIMEGPS")
    via_gps = G.gps_to_utc_ns(tg.week, tg.iTOW, tg.leapS) + tg.fTOW
    assert via_gps == t.utc_ns[0]
    assert datetime.fromtimestamp(t.utc_ns[0] // 10**9, tz=timezone.utc) == \
        datetime(2021, 12, 4, 11, 34, 58, tzinfo=timezone.utc)


def test_corrupt_and_truncated_logs_keep_the_valid_part():
    bad = G.read_gnss(GNSS / "ubx-pygpsdata-BADCK2.log")
    assert bad.report.dropped["UBX bad checksum"] == 1 and bad.report.records == 1
    # every other NAV message of the epoch survives: one fewer than the clean log
    clean = G.read_gnss(GNSS / "ubx-pygpsdata-NAV.log")
    assert sum(bad.messages.values()) < sum(clean.messages.values())
    eof = G.read_gnss(GNSS / "ubx-pygpsdata-BADEOF1.log")
    assert eof.report.dropped["truncated message"] == 1 and eof.report.records == 1
    nm = G.read_gnss(GNSS / "nmea-pygpsdata-nmeabadck.log")
    assert nm.report.dropped["bad checksum"] == 2 and nm.report.records == 1


def bare_pynmeagps_epochs(path):
    """Distinct epochs with a GGA fix (quality > 0) or an RMC 'A', per pynmeagps."""
    epochs = {}
    with open(path, "rb") as fh:
        for _, msg in pynmeagps.NMEAReader(fh, quitonerror=pynmeagps.ERR_IGNORE):
            if msg is None or msg.msgID not in ("GGA", "RMC"):
                continue
            good = (msg.quality > 0) if msg.msgID == "GGA" else (msg.status == "A")
            epochs[msg.time] = epochs.get(msg.time, False) or good
    return sum(epochs.values())


@pytest.mark.parametrize("name", ["nmea-pygpsdata-nmea2.log", "nmea-pygpsdata-nmea4.log",
                                  "nmea-pygpsdata-nmeabadck.log"])
def test_nmea_fix_counts_equal_pynmeagps(name):
    r = G.read_gnss(GNSS / name)
    assert r.track.message == "NMEA"
    assert r.report.records == bare_pynmeagps_epochs(GNSS / name) > 0


def test_nmea_epoch_combines_gga_rmc_vtg():
    r = G.read_gnss(GNSS / "nmea-pygpsdata-nmea2.log")
    t = r.track
    assert len(t) == 2
    assert t.lat[0] == pytest.approx(53 + 27.04024 / 60) and t.lon[0] == pytest.approx(-(2 + 14.4156 / 60))
    assert t.speed[0] == pytest.approx(0.273 * 1852 / 3600)           # RMC knots
    assert t.dop[0] == pytest.approx(1.16) and t.num_sv[0] == 8      # GGA
    assert datetime.fromtimestamp(t.utc_ns[0] / 1e9, tz=timezone.utc) == \
        datetime(2021, 3, 7, 10, 29, 29, tzinfo=timezone.utc)        # RMC date + time
    assert t.utc_ns[1] - t.utc_ns[0] == 10**9


def test_hnr_used_when_there_is_no_nav_pvt():
    r = G.read_gnss(GNSS / "ubx-pygpsdata-HNR.log")
    assert r.track.message == "HNR-PVT" and len(r.track) == 13


def test_logs_without_navigation_say_so():
    for name in ("ubx-pygpsdata-ESF.log", "nmea-septentriox5_nmea.log"):
        with pytest.raises(UserError, match="no navigation epoch"):
            G.read_gnss(GNSS / name)


def test_gpx():
    r = read_gpx(GNSS / "sf_30km_h.gpx")
    assert len(r.track) == 49 and r.report.records == 49
    assert r.track.lat[0] == pytest.approx(37.793585) and r.track.lon[0] == pytest.approx(-122.461396)
    assert np.all(np.diff(r.track.utc_ns) > 0)
    assert r.track.utc_ns[1] - r.track.utc_ns[0] == 2_495_000_000


def test_exif_positions():
    info = read_exif(SHARED_DATA / "images" / "DSC00001.JPG")
    assert info.lat == pytest.approx(45 + 31 / 60 + 0.851 / 3600)
    assert info.lon == pytest.approx(-(122 + 34 / 60 + 21.954 / 3600))
    assert info.alt == pytest.approx(70.3) and info.track == pytest.approx(270.89)
    assert info.speed == pytest.approx(22.95 / 3.6)
    assert datetime.fromtimestamp(info.utc_ns / 1e9, tz=timezone.utc) == \
        datetime(2018, 6, 8, 20, 24, 11, tzinfo=timezone.utc)


def test_image_folder_counts_images_that_do_not_decode(tmp_path):
    for name in ("DSC00001.JPG", "DSC00497.JPG"):
        (tmp_path / name).symlink_to(SHARED_DATA / "images" / name)
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    r = read_image_folder(tmp_path)
    assert r.report.records == 2 and r.report.dropped["image does not decode"] == 1
    assert r.gnss is not None and len(r.gnss.track) == 2
    # the camera's DateTimeOriginal is local time, UTC-7 (Portland, June)
    assert r.local_minus_utc_s == pytest.approx(-7 * 3600, abs=2)


def test_ouster_pcap_yields_its_scans():
    pytest.importorskip("ouster.sdk")
    from street2gis.algorithms.io.ouster import read_ouster_pcap
    r = read_ouster_pcap(SHARED_DATA / "lidar" / "OS-1-32-G_v2.1.1_1024x10.pcap", with_points=True)
    assert r.beams == 32 and r.columns == 1024 and r.product.startswith("OS-1-32")
    assert len(r.scans) == 1 and r.scans[0].frame_id == 638 and r.scans[0].complete
    assert r.scans[0].xyz.shape == (32, 1024, 3) and r.scans[0].points > 20000


def test_pcap_without_metadata(tmp_path):
    from street2gis.algorithms.io.ouster import read_ouster_pcap
    (tmp_path / "capture.pcap").symlink_to(SHARED_DATA / "lidar" / "OS-1-32-G_v2.1.1_1024x10.pcap")
    with pytest.raises(UserError, match="no sensor metadata JSON"):
        read_ouster_pcap(tmp_path / "capture.pcap")


DATAPOINTS = """System Timestamp,GPS Timestamp,Latitude,Longitude,Heading Angle,filename
58:58.1,22/09/2024 11:58,58.3859,26.7251,323.8,0000
59:31.1,22/09/2024 11:59,58.38591,26.72511,323.9,0792
59:59.6,22/09/2024 11:59,58.38592,26.72512,324.0,1476
00:00.6,22/09/2024 12:00,58.38593,26.72513,324.1,1500
01:31.1,22/09/2024 12:01,58.385915,26.7251731,323.87418,3672
01:32.1,22/09/2024 12:01,58.3859138,26.7251724,193.66672,3696
"""


def test_datapoints_rebuilds_a_monotonic_axis_and_geotags_by_index(tmp_path):
    p = tmp_path / "datapoints.csv"
    p.write_text(DATAPOINTS)
    r = read_datapoints(p)
    assert np.all(np.diff(r.system_s) > 0)                  # the 59:59.6 -> 00:00.6 roll-over
    assert r.system_s[3] - r.system_s[2] == pytest.approx(1.0)
    assert r.system_s[-1] - r.system_s[0] == pytest.approx(3600 - 58 * 60 - 58.1 + 92.1)
    # UTC anchored inside every row's GPS minute
    utc = r.gnss.track.utc_ns / 1e9
    minute = np.array([11 * 60 + 58, 11 * 60 + 59, 11 * 60 + 59, 12 * 60, 12 * 60 + 1, 12 * 60 + 1]) * 60
    day = datetime(2024, 9, 22, tzinfo=timezone.utc).timestamp()
    assert np.all(utc - day >= minute - 1e-6) and np.all(utc - day < minute + 60)
    assert r.anchor_uncertainty_s < 30
    # the frame index is the 24 fps video frame: 24 frames per second of system time
    assert list(r.frame[-2:]) == [3672, 3696]
    assert r.video_start_system_s == pytest.approx(r.system_s[0], abs=0.1)
    notes = " ".join(r.report.notes)
    assert "hours lost" in notes and "seconds lost" in notes


def test_datapoints_backwards_jump_is_dropped_and_said(tmp_path):
    p = tmp_path / "datapoints.csv"
    p.write_text(DATAPOINTS.replace("01:32.1", "01:20.0"))
    r = read_datapoints(p)
    assert r.report.dropped["System Timestamp jumps backwards"] == 1
    assert len(r.frame) == 5


def test_nav_pvt_decoder_equals_pyubx2_field_by_field():
    """The import decodes NAV-PVT payloads itself (speed); every field must be
    what pyubx2's own parse gives, on real receiver logs and a simulated stream."""
    import io

    import pyubx2
    from street2gis.algorithms.io import gnss as G
    from street2gis.bench.bench_sync import _ubx_stream
    streams = [p.read_bytes() for p in sorted((SHARED_DATA / "gnss").glob("ubx-*.log"))]
    streams.append(_ubx_stream(500))
    compared = 0
    for data in streams:
        for raw, msg in pyubx2.UBXReader(io.BytesIO(data), quitonerror=pyubx2.ERR_IGNORE):
            if raw is None or raw[2:4] != b"\x01\x07" or len(raw) != 100:
                continue
            ours = G._NavPvt(raw[6:-2])
            for name in G._NavPvt.__slots__:
                assert getattr(ours, name) == pytest.approx(getattr(msg, name), abs=1e-9), name
            compared += 1
    assert compared >= 500 + 3
