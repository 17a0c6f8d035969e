"""The fine-tuning algorithms through Processing (issue 15): registered, a tiny
train_street_to_gis run whose models street_to_gis takes, messages for bad
input with nothing written, the simulator's rig parameters, and the shipped
graphical model fine_tune_and_map.model3 valid."""
import json

import pytest

from tests.conftest import ROOT, run_processing
from tests.sim_cache import simulated

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def app(qgis_app):
    return qgis_app


@pytest.fixture(scope="module")
def ride(tmp_path_factory):
    from street2gis.algorithms.io.recording_reader import import_recording
    root = simulated(1)
    gpkg = tmp_path_factory.mktemp("ride") / "session.gpkg"
    import_recording(str(root / "recording"), str(gpkg))
    return root, gpkg


def test_registered_with_their_parameters(app):
    from qgis.core import QgsApplication
    registry = QgsApplication.processingRegistry()
    for alg_id in ("train_street_to_gis", "train_depth", "train_street2sat"):
        alg = registry.algorithmById(f"street2gis:{alg_id}")
        assert alg is not None, alg_id
        names = {p.name() for p in alg.parameterDefinitions()}
        assert {"INPUT", "VALIDATION_FRACTION", "TIME_LIMIT", "OUTPUT", "REPORT", "BLOCK_SIZE"} <= names
    names = {p.name() for p in registry.algorithmById("street2gis:train_street_to_gis").parameterDefinitions()}
    assert {"ORTHOPHOTO", "REFERENCE", "CLASS_FIELD", "CLASS_MAP", "BASE_MODEL", "OUTPUT_VALIDATION_AREA"} <= names
    sim = registry.algorithmById("street2gis:simulate_recording")
    assert sim.parameterDefinition("CAMERA_HEIGHT").defaultValue() == 1.2
    assert sim.parameterDefinition("STEREO_HFOV").defaultValue() == 90.0


def test_train_street_to_gis_then_street_to_gis_takes_its_models(app, ride, tmp_path):
    root, gpkg = ride
    ortho = str(root / "world" / "orthophoto.tif")
    res = run_processing("street2gis:train_street_to_gis", {
        "INPUT": str(gpkg), "ORTHOPHOTO": ortho, "REFERENCE": str(root / "world" / "reference.gpkg"),
        "BLOCK_SIZE": 10.0, "TIME_LIMIT": 0.1, "OUTPUT": str(tmp_path / "cv.onnx"),
        "OUTPUT_VALIDATION_AREA": str(tmp_path / "validation.gpkg"), "REPORT": str(tmp_path / "report.html")})
    assert 0 <= res["MACRO_F1_BEFORE"] <= 1 and 0 <= res["MACRO_F1_AFTER"] <= 1
    assert json.loads(open(res["REPORT_JSON"]).read())["macro_f1_after"] == res["MACRO_F1_AFTER"]
    mapped = run_processing("street2gis:street_to_gis", {
        "INPUT": str(gpkg), "ORTHOPHOTO": ortho, "FRAME_SPACING": 8.0, "RADIUS": 20.0,
        "CROSS_VIEW_MODEL": res["OUTPUT"], "FEATURES_MODEL": res["OUTPUT_FEATURES"],
        "OUTPUT_CLASSES": str(tmp_path / "classes.tif"), "OUTPUT_ELEVATION": str(tmp_path / "elev.tif"),
        "OUTPUT_POLYGONS": str(tmp_path / "polygons.gpkg")})
    assert mapped["FRAMES"] >= 3


def test_too_few_frames_is_a_message_and_nothing_is_written(app, ride, tmp_path):
    from qgis.core import QgsProcessingException
    root, gpkg = ride
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(QgsProcessingException, match="Too few frames to hold out a validation area"):
        run_processing("street2gis:train_depth", {
            "INPUT": str(gpkg), "TARGET": "stereo", "BLOCK_SIZE": 5000.0, "OUTPUT": str(out / "depth.onnx"),
            "REPORT": str(out / "depth.html")})
    assert list(out.iterdir()) == []


def test_fine_tune_and_map_model_is_valid(app):
    from qgis.core import QgsProcessingModelAlgorithm
    model = QgsProcessingModelAlgorithm()
    assert model.fromFile(str(ROOT / "models" / "fine_tune_and_map.model3"))
    ok, problems = model.validate()
    assert ok, problems
    assert [c.algorithmId() for c in sorted(model.childAlgorithms().values(), key=lambda c: c.position().x())] == [
        "street2gis:train_street_to_gis", "street2gis:street_to_gis", "street2gis:raster_to_polygons"]


def test_fine_tune_and_map_model_runs_headless(ride, tmp_path):
    from tests.conftest import qgis_process_json
    root, gpkg = ride
    out = {name: tmp_path / name for name in ("cv.onnx", "features.onnx", "validation.gpkg", "report.html",
                                                "classes.tif", "elevation.tif", "polygons.gpkg")}
    rc, data, log = qgis_process_json(
        "run", str(ROOT / "models" / "fine_tune_and_map.model3"), "--", f"SESSIONS={gpkg}",
        f"ORTHOPHOTO={root / 'world' / 'orthophoto.tif'}", f"REFERENCE={root / 'world' / 'reference.gpkg'}",
        "BLOCK_SIZE=10", "TIME_LIMIT=0.1", f"train_street_to_gis:MODEL={out['cv.onnx']}",
        f"train_street_to_gis:FEATURES_MODEL={out['features.onnx']}",
        f"train_street_to_gis:VALIDATION_AREA={out['validation.gpkg']}",
        f"train_street_to_gis:REPORT={out['report.html']}", f"street_to_gis:CLASSES={out['classes.tif']}",
        f"street_to_gis:ELEVATION={out['elevation.tif']}", f"raster_to_polygons:POLYGONS={out['polygons.gpkg']}")
    assert rc == 0, log[-3000:]
    assert data["results"]["raster_to_polygons:POLYGONS"] == str(out["polygons.gpkg"])
    assert all(path.is_file() for path in out.values())
