"""The session GeoPackage: layers, CRS, round trip, atomic writes."""
import numpy as np
import pytest

from street2gis.algorithms import session as S
from street2gis.algorithms.io.recording_reader import import_recording
from street2gis.algorithms.progress import Cancelled, Progress, UserError

from .conftest import SHARED_DATA

T0 = 1_726_995_600 * 10**9


def _traj(n=11):
    t = T0 + np.arange(n, dtype=np.int64) * 10**9
    return {"host_time_ns": t, "lat": 58.38 + np.arange(n) * 1e-5, "lon": 26.72 + np.arange(n) * 2e-5,
            "fix_type": np.full(n, 3, np.int64), "h_acc": np.full(n, 1.5),
            "heading": np.full(n, 45.0), "source": np.full(n, "NAV-PVT", dtype=object)}


def _frames(n=5):
    t = T0 + 500_000_000 + np.arange(n, dtype=np.int64) * 2 * 10**9
    return {"stereo": {"frame": np.arange(n, dtype=np.int64), "host_time_ns": t,
                       "file": np.array([f"left/{i:06d}.png" for i in range(n)], dtype=object),
                       "lat": np.full(n, 58.38), "lon": np.full(n, 26.72),
                       "geotag": np.full(n, "interpolated", dtype=object)}}


def test_write_and_read_back(tmp_path):
    from osgeo import ogr
    out = tmp_path / "s.gpkg"
    S.write_session(out, _traj(), _frames(), imu={"sample": np.arange(3), "host_time_ns": T0 + np.arange(3),
                                                   "ax": np.zeros(3)},
                    info={"source": "test"})
    ds = ogr.Open(str(out))
    names = {ds.GetLayerByIndex(i).GetName() for i in range(ds.GetLayerCount())}
    assert {"trajectory", "frames_stereo", "imu", "sync", "calibration", "audio_events", "session"} <= names
    lyr = ds.GetLayerByName("trajectory")
    assert lyr.GetSpatialRef().GetAuthorityCode(None) == "4326"
    assert lyr.GetFeatureCount() == 11
    f = lyr.GetNextFeature()
    assert f.GetGeometryRef().GetX() == pytest.approx(26.72) and f.GetGeometryRef().GetY() == pytest.approx(58.38)
    assert f.GetFieldAsString("time_utc").startswith("2024/09/22 09:00:00")
    back = S.read_layer(out, "trajectory")
    assert np.array_equal(back["host_time_ns"], _traj()["host_time_ns"])   # int64 ns exact
    assert S.read_info(out)["format_version"] == S.FORMAT_VERSION
    assert S.frame_streams(out) == ["stereo"]


def test_update_is_atomic_and_keeps_the_rest(tmp_path):
    out = tmp_path / "s.gpkg"
    S.write_session(out, _traj(), _frames())
    S.update_session(out, calibration=[{"name": "clock:camera", "kind": "clock_offset", "offset_ns": 5,
                                        "value_json": {"a": 1}}],
                     frame_columns={"stereo": {"clock_offset_ns": np.arange(5, dtype=np.int64) * 7}})
    cal = S.read_calibration(out)
    assert cal[0]["name"] == "clock:camera" and cal[0]["value"] == {"a": 1}
    assert list(S.read_layer(out, "frames_stereo")["clock_offset_ns"]) == [0, 7, 14, 21, 28]
    assert len(S.read_layer(out, "trajectory")["host_time_ns"]) == 11
    assert [p.name for p in tmp_path.iterdir()] == ["s.gpkg"]


def test_cancelled_write_leaves_nothing(tmp_path):
    out = tmp_path / "s.gpkg"
    calls = {"n": 0}

    def cancel():
        calls["n"] += 1
        return calls["n"] > 3
    with pytest.raises(Cancelled):
        S.write_session(out, _traj(2000), _frames(), progress=Progress(is_cancelled=cancel))
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_old_file(tmp_path):
    out = tmp_path / "s.gpkg"
    S.write_session(out, _traj(), _frames())
    before = out.read_bytes()
    bad = _frames()
    bad["stereo"]["frame"] = np.arange(3)            # wrong length: fails mid-write
    with pytest.raises(ValueError):
        S.write_session(out, _traj(), bad)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["s.gpkg"]


def test_not_a_session(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        S.read_info(tmp_path / "none.gpkg")
    with pytest.raises(UserError, match="GeoPackage"):
        S.write_session(tmp_path / "x.shp", _traj(), {})


@pytest.mark.skipif(SHARED_DATA is None, reason="no real data")
def test_import_real_ubx_to_session(tmp_path):
    out = tmp_path / "ubx.gpkg"
    res = import_recording(SHARED_DATA / "gnss" / "ubx-pygpsdata-BADCK2.log", out)
    assert res.kind == "ubx" and res.counts["trajectory"] == 1
    t = S.read_layer(out, "trajectory")
    assert t["lat"][0] == pytest.approx(53.4507228) and t["fix"][0] == "3D"
    rep = S.read_info(out)["import_reports"][0]
    assert rep["dropped"] == {"UBX bad checksum": 1}


@pytest.mark.skipif(SHARED_DATA is None, reason="no real data")
def test_import_exif_folder(tmp_path):
    src = tmp_path / "imgs"
    src.mkdir()
    for name in ("DSC00001.JPG", "DSC00497.JPG"):
        (src / name).symlink_to(SHARED_DATA / "images" / name)
    out = tmp_path / "img.gpkg"
    res = import_recording(src, out)
    fr = S.read_layer(out, "frames_images")
    assert res.counts["frames_images"] == 2 and np.all(np.isfinite(fr["geom_lat"]))


def test_bad_inputs(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="empty"):
        import_recording(tmp_path / "empty", tmp_path / "o.gpkg")
    (tmp_path / "x.xyz").write_bytes(b"hello world")
    with pytest.raises(UserError, match="Unknown input format"):
        import_recording(tmp_path / "x.xyz", tmp_path / "o.gpkg")
    # a UBX log whose epochs have no fix
    import pyubx2
    msg = pyubx2.UBXMessage("NAV", "NAV-PVT", pyubx2.GET, iTOW=1000, year=2024, month=9, day=22, hour=11,
                            validDate=1, validTime=1, fixType=0, gnssFixOk=0)
    (tmp_path / "nofix.ubx").write_bytes(msg.serialize() * 3)
    with pytest.raises(UserError, match="no fix"):
        import_recording(tmp_path / "nofix.ubx", tmp_path / "o.gpkg")
    assert not (tmp_path / "o.gpkg").exists()


def _mini_recording(root):
    """A hand-made recording folder: 6 s of 1 Hz NAV-PVT with a host index,
    4 stereo frames of which one goes back in time and one does not decode."""
    import json

    import cv2
    import pyubx2
    from street2gis.algorithms.sensors.host_index import write_byte_index
    (root / "gnss").mkdir(parents=True)
    (root / "stereo" / "left").mkdir(parents=True)
    msgs = [pyubx2.UBXMessage("NAV", "NAV-PVT", pyubx2.GET, iTOW=i * 1000, year=2024, month=9, day=22,
                              hour=9, second=i, validDate=1, validTime=1, fixType=3, gnssFixOk=1,
                              lat=58.38 + i * 1e-5, lon=26.72, numSV=9, hAcc=900, gSpeed=1000,
                              headMot=0.0).serialize() for i in range(6)]
    (root / "gnss" / "gnss.ubx").write_bytes(b"".join(msgs))
    off = np.cumsum([0] + [len(m) for m in msgs[:-1]])
    write_byte_index(root / "gnss" / "gnss.ubx.index.csv",
                     [(T0 + i * 10**9 + 40_000_000, int(o), len(m)) for i, (o, m) in enumerate(zip(off, msgs))])
    img = np.full((8, 8, 3), 128, np.uint8)
    rows = ["frame,host_time_ns,left,right"]
    times = [T0 + 1.5e9, T0 + 2.5e9, T0 + 2.0e9, T0 + 3.5e9]       # frame 2 goes back
    for i, t in enumerate(times):
        name = f"left/{i:06d}.png"
        if i == 3:
            (root / "stereo" / name).write_bytes(b"not a png")
        else:
            cv2.imwrite(str(root / "stereo" / name), img)
        rows.append(f"{i},{int(t)},{name},{name}")
    (root / "stereo" / "index.csv").write_text("\n".join(rows) + "\n")
    (root / "recording.json").write_text(json.dumps({
        "format": "street2gis-recording", "format_version": 1,
        "sensors": {"gnss": {"files": ["gnss/gnss.ubx"]}, "stereo": {"fps": 1}}}))


def test_recording_with_backwards_time_and_broken_image(tmp_path):
    rec = tmp_path / "rec"
    _mini_recording(rec)
    res = import_recording(rec, tmp_path / "s.gpkg")
    stereo = next(r for r in res.reports if r.kind == "frames_stereo")
    assert stereo.dropped["time jumps backwards"] == 1
    assert stereo.dropped["image does not decode"] == 1
    assert any("jumps backwards at record 2" in n for n in stereo.notes)
    fr = S.read_layer(tmp_path / "s.gpkg", "frames_stereo")
    assert list(fr["frame"]) == [0, 1]
    # geotagged between the fixes at host 1.04 s and 2.04 s etc.
    assert list(fr["geotag"]) == ["interpolated", "interpolated"]
    tr = S.read_layer(tmp_path / "s.gpkg", "trajectory")
    expect = 58.38 + (1.5 - 0.04) * 1e-5
    assert fr["lat"][0] == pytest.approx(expect, abs=1e-9)
    assert tr["host_time_ns"][0] == T0 + 40_000_000
