"""street2gis:detect_audio_events through Processing: a session (its
recorder track and trajectory) and a WAV file with a TRAJECTORY, with the
shipped classifier; the point layer's fields, the session's audio_events
layer, the report; a bad model named in the error."""
import json

import numpy as np
import pytest

from street2gis.algorithms.audio.event_classes import AUDIO_EVENT_CLASSES
from street2gis.algorithms.onnx_runner import SHIPPED
from street2gis.algorithms.simulation import audio_sim as A

from .conftest import run_processing

NS = 1_000_000_000
START_NS = 1_727_002_800 * NS          # 2024-09-22T11:00:00Z
pytestmark = pytest.mark.skipif(not (SHIPPED / "audio_events.onnx").is_file(),
                                reason="models/audio_events.onnx not built (make train)")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from street2gis.algorithms import session as S
    folder = tmp_path_factory.mktemp("audio_session")
    t = np.linspace(-2.0, 32.0, 300)
    listener = A.Listener(t_s=t, x=4.5 * np.clip(t, 0, None), y=np.zeros_like(t))
    rec, _, truth = A.simulate_street_audio(30.0, listener, seed=4, camera_rate=None)
    A.write_wav(folder / "recorder.wav", rec, 48000)
    fixes = np.arange(-1.0, 31.0, 0.1)
    traj = {"host_time_ns": START_NS + np.round(fixes * NS).astype(np.int64), "lon": np.full(fixes.size, 26.72),
            "lat": 58.38 + 4.5 * np.clip(fixes, 0, None) / 111_320.0}
    path = folder / "session.gpkg"
    S.write_session(path, traj, {}, info={"recording": str(folder),
                                          "audio": {"recorder": "recorder.wav", "host_time_ns": START_NS, "sample": 0}})
    return path, folder / "recorder.wav", truth


def read_points(path):
    """The audio_events layer of a GeoPackage as {field: array} (+ geom_lat/geom_lon)."""
    from street2gis.algorithms.geopackage import ogr_modules
    ogr, _ = ogr_modules()
    ds = ogr.Open(str(path))
    layer = ds.GetLayerByName("audio_events")
    rows = [(f.items(), f.GetGeometryRef().GetY(), f.GetGeometryRef().GetX()) for f in layer]
    names = [layer.GetLayerDefn().GetFieldDefn(i).GetName() for i in range(layer.GetLayerDefn().GetFieldCount())]
    out = {n: np.array([r[0][n] for r in rows]) for n in names}
    out["geom_lat"], out["geom_lon"] = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
    ds = None
    return out


def test_session_in_points_and_report_out(qgis_app, session, tmp_path):
    path, _, truth = session
    result = run_processing("street2gis:detect_audio_events",
                            {"INPUT": str(path), "OUTPUT": str(tmp_path / "events.gpkg"),
                             "REPORT": str(tmp_path / "report.html")})
    points = read_points(tmp_path / "events.gpkg")
    assert result["EVENTS"] == len(points["class"]) >= 0.9 * len(truth["events"])
    assert set(points["class"]) <= set(AUDIO_EVENT_CLASSES)
    assert np.all((points["confidence"] > 0) & (points["confidence"] <= 1))
    assert np.all(points["end_s"] >= points["start_s"])
    np.testing.assert_array_equal(points["host_time_ns"], START_NS + np.round(points["start_s"] * NS).astype(np.int64))
    assert all(len(t.split("; ")) == 5 for t in points["top5"])
    assert np.all(np.isfinite(points["geom_lat"]))
    session_layer = read_points(path)                  # the session's own layer, replaced
    np.testing.assert_array_equal(session_layer["host_time_ns"], points["host_time_ns"])
    report = json.loads((tmp_path / "report.json").read_text())
    assert len(report["events"]) == len(points["class"])
    assert "<svg" in (tmp_path / "report.html").read_text()


def test_wav_with_a_trajectory(qgis_app, session, tmp_path):
    path, wav, _ = session
    result = run_processing("street2gis:detect_audio_events",
                            {"WAV": str(wav), "TRAJECTORY": str(path), "WAV_START": "2024-09-22T11:00:00Z",
                             "OUTPUT": str(tmp_path / "events.gpkg")})
    points = read_points(tmp_path / "events.gpkg")
    assert result["EVENTS"] == len(points["class"]) > 0
    np.testing.assert_allclose(points["geom_lat"], 58.38 + 4.5 * np.clip(points["start_s"], 0, None) / 111_320.0,
                               atol=1e-6)


def test_a_model_without_the_contract_is_named(qgis_app, session, tmp_path):
    from qgis.core import QgsProcessingException
    path, _, _ = session
    bad = tmp_path / "user.onnx"
    bad.write_bytes((SHIPPED / "street_depth.onnx").read_bytes())
    with pytest.raises(QgsProcessingException, match="'street_depth' model"):
        run_processing("street2gis:detect_audio_events",
                       {"INPUT": str(path), "MODEL": str(bad), "OUTPUT": str(tmp_path / "events.gpkg")})
    assert not (tmp_path / "events.gpkg").exists()
