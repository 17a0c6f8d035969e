"""Issue #17: bad input never crashes a reader or invents data. One test per
defect of the issue (each failed before its fix), on small inputs built by
scripts/fuzz.py's sample makers and on the real device samples."""
import importlib.util
import json
import os
import stat
import struct
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from street2gis.algorithms.io import gnss as G
from street2gis.algorithms.io.datapoints import read_datapoints
from street2gis.algorithms.io.gpx import read_gpx
from street2gis.algorithms.io.recording_reader import import_recording, read_recording
from street2gis.algorithms.progress import UserError

from .conftest import ROOT, SHARED_DATA

_spec = importlib.util.spec_from_file_location("fuzz", ROOT / "scripts" / "fuzz.py")
fuzz = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fuzz)

DAY_NS = 86_400 * 10**9


def _nav_pvt_at(data: bytes, k: int) -> int:
    """Byte offset of the k-th NAV-PVT message of a UBX log built by fuzz.ubx_log."""
    return k * len(fuzz.nav_pvt(fuzz.T0, 0.0, 0.0))


# ---------------------------------------------------------------- 1. positions off the Earth
def test_1_ubx_position_off_the_earth_is_dropped():
    pts = fuzz.walk(20)
    msgs = [fuzz.nav_pvt(t, la, lo) for t, la, lo in pts]
    msgs[7] = fuzz.nav_pvt(pts[7][0], 95.0, pts[7][2])
    msgs[12] = fuzz.nav_pvt(pts[12][0], pts[12][1], -200.5)     # int32 1e-7 deg reaches 214.7
    r = G.read_gnss(b"".join(msgs))
    v = r.track.valid
    assert np.all(np.abs(r.track.lat[v]) <= 90) and np.all(np.abs(r.track.lon[v]) <= 180)
    assert r.report.records == 18 and r.report.dropped["position off the Earth"] == 2


def test_1_nmea_position_off_the_earth_is_dropped():
    pts = fuzz.walk(10)
    log = b"".join(fuzz.nmea_epoch(t, 95.5 if i == 4 else la, lo) for i, (t, la, lo) in enumerate(pts))
    r = G.read_gnss(log)
    v = r.track.valid
    assert np.all(np.abs(r.track.lat[v]) <= 90) and r.report.records == 9


def test_1_gpx_position_off_the_earth_is_dropped(tmp_path):
    pts = [(t.strftime("%Y-%m-%dT%H:%M:%SZ"), la, lo) for t, la, lo in fuzz.walk(10)]
    pts[3] = (pts[3][0], 95.0, pts[3][2])
    pts[6] = (pts[6][0], pts[6][1], 226.7)
    (tmp_path / "t.gpx").write_text(fuzz.gpx_text(pts))
    r = read_gpx(tmp_path / "t.gpx")
    assert np.all(np.abs(r.track.lat) <= 90) and np.all(np.abs(r.track.lon) <= 180)
    assert r.report.records == 8 and r.report.n_dropped == 2


def test_1_exif_position_off_the_earth_is_not_a_fix(tmp_path, monkeypatch):
    from street2gis.algorithms.io import exif_images as E
    for i in range(3):
        (tmp_path / f"{i}.jpg").write_bytes(b"")

    def fake_exif(path):
        k = int(Path(path).stem)
        return E.ImageInfo(path=str(path), utc_ns=1_700_000_000 * 10**9 + k * 10**9,
                           lat=95.0 if k == 1 else 58.38, lon=26.72)
    monkeypatch.setattr(E, "read_exif", fake_exif)
    r = E.read_image_folder(tmp_path, check_decode=False)
    assert all(not (abs(i.lat) > 90) for i in r.info)
    assert len(r.gnss.track) == 2 and r.report.dropped["EXIF position off the Earth"] == 1


def test_1_an_impossible_jump_is_dropped():
    pts = fuzz.walk(20)
    msgs = [fuzz.nav_pvt(t, la, lo) for t, la, lo in pts]
    msgs[9] = fuzz.nav_pvt(pts[9][0], pts[9][1] + 1.0, pts[9][2])       # 111 km in a second
    r = G.read_gnss(b"".join(msgs))
    assert r.report.records == 19 and r.report.dropped["implausible speed"] == 1


# ---------------------------------------------------------------- 2. one bad UBX length field
def test_2_a_lying_ubx_length_costs_one_message():
    log = fuzz.ubx_log(485)
    at = 10_000
    bad = log[:at] + b"\xb5\x62\x01\x07\xff\xff" + log[at:]
    r = G.read_gnss(bad)
    assert r.report.records >= 484, r.report.summary()


def test_2_a_lying_length_inside_a_message_costs_that_message():
    log = bytearray(fuzz.ubx_log(300))
    at = _nav_pvt_at(log, 100)
    log[at + 4: at + 6] = b"\xff\xff"             # the length field of epoch 100
    r = G.read_gnss(bytes(log))
    assert r.report.records == 299, r.report.summary()


def test_2_garbage_between_messages_costs_no_epoch():
    log = fuzz.ubx_log(50)
    at = _nav_pvt_at(log, 20)
    r = G.read_gnss(log[:at] + bytes(range(256)) * 3 + log[at:])
    assert r.report.records == 50


# ---------------------------------------------------------------- 3. time order
def test_3_nmea_sentence_out_of_order_is_no_midnight_rollover():
    pts = fuzz.walk(30)
    epochs = [fuzz.nmea_epoch(t, la, lo) for t, la, lo in pts]
    gga_only = [e.split(b"\r\n")[0] + b"\r\n" for e in epochs]   # no date in the log
    log = b"".join(gga_only[:20] + [gga_only[5]] + gga_only[20:])
    r = G.read_gnss(log)
    v = r.track.valid
    span = r.track.utc_ns[v].max() - r.track.utc_ns[v].min()
    assert span < 60 * 10**9, f"trajectory spans {span / 1e9:.0f} s"
    assert np.all(np.diff(r.track.utc_ns[v]) > 0)
    assert r.report.dropped["time goes backwards"] == 1


def test_3_nmea_real_midnight_rollover_is_kept():
    t0 = datetime(2024, 9, 22, 23, 59, 50, tzinfo=timezone.utc)
    from datetime import timedelta
    body = b"".join(fuzz.nmea_epoch(t0 + timedelta(seconds=i), 58.3859 + i * 1e-5, 26.7252)
                    .split(b"\r\n")[0] + b"\r\n" for i in range(20))
    r = G.read_gnss(body)
    assert r.report.records == 20 and np.all(np.diff(r.track.utc_ns) == 10**9)


def test_3_single_ubx_file_drops_an_earlier_duplicated_epoch(tmp_path):
    pts = fuzz.walk(20)
    msgs = [fuzz.nav_pvt(t, la, lo) for t, la, lo in pts]
    (tmp_path / "log.ubx").write_bytes(b"".join(msgs[:15] + [msgs[3]] + msgs[15:]))
    res = import_recording(tmp_path / "log.ubx", tmp_path / "s.gpkg")
    from street2gis.algorithms import session as S
    t = S.read_layer(tmp_path / "s.gpkg", S.TRAJECTORY)["host_time_ns"]
    assert len(t) == 20 and np.all(np.diff(t) > 0)
    assert res.reports[0].dropped["time goes backwards"] == 1


# ---------------------------------------------------------------- 4. GPX times
def test_4_gpx_one_bad_timestamp_costs_one_point(tmp_path):
    pts = [(t.strftime("%Y-%m-%dT%H:%M:%SZ"), la, lo) for t, la, lo in fuzz.walk(10)]
    pts[4] = ("2024-13-22T11:00:04Z", pts[4][1], pts[4][2])
    (tmp_path / "t.gpx").write_text(fuzz.gpx_text(pts))
    r = read_gpx(tmp_path / "t.gpx")
    assert r.report.records == 9 and r.report.n_dropped == 1


def test_4_gpx_year_2525_is_dropped_not_an_overflow(tmp_path):
    pts = [(t.strftime("%Y-%m-%dT%H:%M:%SZ"), la, lo) for t, la, lo in fuzz.walk(10)]
    pts[9] = ("2525-09-22T11:00:09Z", pts[9][1], pts[9][2])
    (tmp_path / "t.gpx").write_text(fuzz.gpx_text(pts))
    r = read_gpx(tmp_path / "t.gpx")
    assert r.report.records == 9 and r.report.dropped["time out of range"] == 1


# ---------------------------------------------------------------- 5. raw exceptions from recording folders
@pytest.fixture
def recording(tmp_path):
    return fuzz.recording_folder(tmp_path / "rec")


def _only_user_errors(fn):
    try:
        return fn()
    except UserError as err:
        assert str(err)
        return err


def test_5_stereo_index_without_left_column(recording):
    idx = recording / "stereo" / "index.csv"
    idx.write_text(idx.read_text().replace("left", "links"))
    out = _only_user_errors(lambda: read_recording(recording))
    if not isinstance(out, UserError):
        assert "stereo" not in out.frames
        rep = next(r for r in out.reports if r.kind == "frames_stereo")
        assert any("left" in n for n in rep.notes)


def test_5_non_numeric_time(recording):
    idx = recording / "stereo" / "index.csv"
    lines = idx.read_text().split("\n")
    lines[2] = lines[2].replace(lines[2].split(",")[1], "soon")
    idx.write_text("\n".join(lines))
    out = _only_user_errors(lambda: read_recording(recording))
    assert not isinstance(out, UserError) and len(out.frames["stereo"]["frame"]) == 5


def test_5_nineteen_digit_index_value(recording):
    idx = recording / "gnss" / "gnss.ubx.index.csv"
    lines = idx.read_text().split("\n")
    lines[3] = "9999999999999999999," + ",".join(lines[3].split(",")[1:])
    idx.write_text("\n".join(lines))
    out = _only_user_errors(lambda: read_recording(recording))
    assert not isinstance(out, UserError) and out.trajectory is not None


def test_5_manifest_sensors_as_a_list(recording):
    man = json.loads((recording / "recording.json").read_text())
    man["sensors"] = ["gnss", "stereo", "audio"]
    (recording / "recording.json").write_text(json.dumps(man))
    from street2gis.algorithms.sensors import host_index
    (recording / "audio").mkdir()
    host_index.write_csv(recording / "audio" / "index.csv", ("sample", "host_time_ns"), [(0, 10**18)])
    with pytest.raises(UserError, match="sensors"):
        read_recording(recording)


def test_5_symlink_loop(recording):
    os.symlink("loop_b", recording / "gnss" / "loop_a")
    os.symlink("loop_a", recording / "gnss" / "loop_b")
    (recording / "gnss" / "gnss.ubx").unlink()
    os.symlink("gnss.ubx", recording / "gnss" / "gnss.ubx")      # a link to itself
    err = _only_user_errors(lambda: read_recording(recording))
    if isinstance(err, UserError):
        assert "loop" in str(err)
    else:
        assert any("loop" in n for r in err.reports for n in r.notes)


def test_5_wav_with_a_bad_data_chunk(tmp_path):
    from street2gis.algorithms.io.audio import read_wav
    for chunk, size in ((b"RIFF", 0), (b"fmt ", 0xFFFFFFFF)):   # scipy: UnboundLocalError
        data = bytearray(fuzz.wav_bytes())
        at = data.find(chunk) + 4
        data[at: at + 4] = struct.pack("<I", size)
        (tmp_path / "a.wav").write_bytes(bytes(data))
        with pytest.raises(UserError, match="a.wav"):
            read_wav(tmp_path / "a.wav")


@pytest.mark.parametrize("name", ["../../outside.png", "/etc/passwd"])
def test_5_frame_file_outside_the_recording_is_refused(recording, name):
    (recording.parent / "outside.png").write_bytes(fuzz.png_bytes())
    idx = recording / "stereo" / "index.csv"
    lines = idx.read_text().split("\n")
    parts = lines[1].split(",")
    parts[2] = name
    lines[1] = ",".join(parts)
    idx.write_text("\n".join(lines))
    out = read_recording(recording)
    assert name not in list(out.frames["stereo"]["file"])
    rep = next(r for r in out.reports if r.kind == "frames_stereo")
    assert rep.dropped["file outside the recording"] == 1


def test_5_manifest_naming_files_outside_is_refused(recording):
    man = json.loads((recording / "recording.json").read_text())
    man["sensors"]["gnss"]["files"] = ["../../etc/passwd"]
    (recording / "recording.json").write_text(json.dumps(man))
    with pytest.raises(UserError, match="outside"):
        read_recording(recording)


# ---------------------------------------------------------------- 6. localization without candidates
def test_6_mostly_no_candidate_marks_points_not_localized():
    from street2gis.algorithms.street2sat import localize as L
    from street2gis.algorithms.street2sat.candidates import Estimates
    est = Estimates.empty(10)
    est.x[:], est.y[:] = 1.0, 2.0
    for i in range(8):
        est.flag(i, L.NO_CANDIDATE_IN_PRIOR)
    warnings = L.refuse_positions_outside_prior(est, n_with_prior=10)
    assert warnings and "8 of 10" in warnings[0]
    assert np.isnan(est.x[:8]).all() and np.isfinite(est.x[8:]).all()
    assert all("not localized" in f for f in est.flags[:8])
    few = Estimates.empty(10)
    few.x[:] = 1.0
    few.flag(0, L.NO_CANDIDATE_IN_PRIOR)
    assert not L.refuse_positions_outside_prior(few, n_with_prior=10) and np.isfinite(few.x).all()


# ---------------------------------------------------------------- 7. output locations
@pytest.mark.parametrize("case", ["read-only folder", "output is a folder", "parent is a file"])
def test_7_output_location_checked_with_a_clear_error(tmp_path, case):
    from street2gis.algorithms.outputs import check_output_path
    if case == "read-only folder":
        if os.geteuid() == 0:
            pytest.skip("root writes anywhere")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
        path = ro / "out.tif"
    elif case == "output is a folder":
        path = tmp_path / "out.tif"
        path.mkdir()
    else:
        (tmp_path / "file").write_text("x")
        path = tmp_path / "file" / "out.tif"
    with pytest.raises(UserError, match="OUTPUT"):
        check_output_path(path, parameter="OUTPUT")


def test_7_missing_output_folder_is_created(tmp_path):
    from street2gis.algorithms.outputs import check_output_path
    path = tmp_path / "new" / "deeper" / "elev.tif"
    assert check_output_path(path, parameter="OUTPUT_ELEVATION") == str(path)
    assert path.parent.is_dir()


def test_7_corrupted_session_page_in_sync_streams(tmp_path, recording):
    from street2gis.algorithms.sync import sync_streams
    gpkg = tmp_path / "s.gpkg"
    import_recording(recording, gpkg)
    seed = gpkg.read_bytes()
    rng = np.random.default_rng(3)
    raw_errors = []
    for _ in range(60):          # a damaged page somewhere: sqlite "database disk image is malformed"
        data = bytearray(seed)
        at = int(rng.integers(len(data)))
        data[at: at + 200] = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
        gpkg.write_bytes(bytes(data))
        try:
            sync_streams(gpkg)
        except UserError as err:
            assert "s.gpkg" in str(err)
        except Exception as err:  # noqa: BLE001 - what the test looks for
            raw_errors.append(f"{type(err).__name__}: {err}")
    assert not raw_errors, raw_errors[:3]


def test_7_second_oserror_does_not_mask_the_first(tmp_path, monkeypatch):
    from street2gis.algorithms.gis import raster_to_polygons as R
    from street2gis.algorithms import atomic
    with pytest.raises(OSError, match="first"):
        with atomic.atomic_path(tmp_path / "x.gpkg") as tmp:
            Path(tmp).write_text("x")
            monkeypatch.setattr(atomic.os, "unlink", _raise_second)
            raise OSError("first")
    assert R is not None


def _raise_second(*_a, **_k):
    raise PermissionError("second")


# ---------------------------------------------------------------- 8. kills: PID temp names, swept
def test_8_temp_names_carry_the_pid_and_dead_ones_are_swept(tmp_path):
    from street2gis.algorithms import atomic
    with atomic.atomic_path(tmp_path / "classes.tif") as tmp:
        assert f"-{os.getpid()}-" in tmp.name
        tmp.write_text("x")
    dead = 2**22 + 12345       # above pid_max's default: no such process
    stale = tmp_path / f".classes.tmp-{dead}-abc12345.tif"
    stale.write_text("x")
    (tmp_path / (stale.name + "-journal")).write_text("x")
    stale_dir = tmp_path / f".street2gis-sim-{dead}-0a1b2c3d"
    (stale_dir / "recording").mkdir(parents=True)
    live = tmp_path / f".other.tmp-{os.getpid()}-def45678.tif"
    live.write_text("x")
    removed = atomic.sweep_stale(tmp_path)
    assert removed == 3
    assert not stale.exists() and not stale_dir.exists() and live.exists()


def test_8_sigterm_is_a_cancel():
    import signal
    from street2gis.algorithms import atomic
    from street2gis.algorithms.progress import Cancelled
    with pytest.raises(Cancelled):
        with atomic.cancel_on_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):
                pass
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


# ---------------------------------------------------------------- 9. datapoints CSV
def test_9_duplicated_rows_are_dropped(tmp_path):
    lines = fuzz.datapoints_csv(20).split("\n")
    lines = lines[:8] + [lines[7], lines[7]] + lines[8:]
    (tmp_path / "d.csv").write_text("\n".join(lines))
    r = read_datapoints(tmp_path / "d.csv")
    assert r.report.records == 20 and r.report.dropped["duplicate row"] == 2


def test_9_fully_reversed_file_is_refused(tmp_path):
    lines = fuzz.datapoints_csv(80).strip().split("\n")
    (tmp_path / "d.csv").write_text("\n".join([lines[0]] + lines[1:][::-1]) + "\n")
    with pytest.raises(UserError, match="backwards"):
        read_datapoints(tmp_path / "d.csv")


# ---------------------------------------------------------------- 10. truncated GeoTIFF
def test_10_truncated_geotiff_is_not_reported_missing(tmp_path, world_dir):
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    from street2gis.algorithms.outputs import check_input_raster
    data = (world_dir / "classes.tif").read_bytes()
    cut = tmp_path / "classes.tif"
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(UserError) as err:
        check_input_raster(cut, parameter="INPUT")
    assert "not found" not in str(err.value) and "does not exist" not in str(err.value)
    assert "truncated" in str(err.value) or "damaged" in str(err.value)
    with pytest.raises(UserError) as err:
        raster_to_polygons(class_raster_path=str(cut), output_path=str(tmp_path / "p.gpkg"))
    assert "does not exist" not in str(err.value)


def test_10_truncated_geotiff_through_processing(qgis_app, tmp_path, world_dir):
    from qgis.core import QgsProcessingException
    from .conftest import run_processing
    data = (world_dir / "classes.tif").read_bytes()
    cut = tmp_path / "classes.tif"
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(QgsProcessingException) as err:
        run_processing("street2gis:raster_to_polygons", {"INPUT": str(cut), "OUTPUT": str(tmp_path / "p.gpkg")})
    assert "not found" not in str(err.value) and "INPUT" in str(err.value)
    assert not (tmp_path / "p.gpkg").exists()
