"""The shipped graphical model models/street2gis_pipeline.model3 (import ->
sync -> street_to_gis -> raster_to_polygons -> evaluate_gis) is valid and runs
headless with qgis_process on a small simulated recording."""
import json

from .conftest import ROOT, qgis_process_json
from .sim_cache import simulated

MODEL = ROOT / "models" / "street2gis_pipeline.model3"


def test_model_lists_the_five_steps():
    text = MODEL.read_text()
    for alg in ("import_recording", "sync_streams", "street_to_gis", "raster_to_polygons", "evaluate_gis"):
        assert f"street2gis:{alg}" in text, alg


def test_model_runs_headless(tmp_path):
    from street2gis.algorithms.session import read_layer
    root = simulated(1)
    rc, data, log = qgis_process_json(
        "run", str(MODEL), "--", f"RECORDING={root / 'recording'}", f"ORTHOPHOTO={root / 'world' / 'orthophoto.tif'}",
        f"REFERENCE={root / 'world' / 'reference.gpkg'}", "FRAME_SPACING=20", "RADIUS=25", "ALIGN=false",
        f"import_recording:SESSION={tmp_path / 'session.gpkg'}", f"street_to_gis:CLASSES={tmp_path / 'classes.tif'}",
        f"street_to_gis:ELEVATION={tmp_path / 'elevation.tif'}",
        f"raster_to_polygons:POLYGONS={tmp_path / 'polygons.gpkg'}", f"evaluate_gis:REPORT={tmp_path / 'report'}")
    assert rc == 0, log[-3000:]
    assert data["results"]["raster_to_polygons:POLYGONS"] == str(tmp_path / "polygons.gpkg")
    assert len(read_layer(tmp_path / "session.gpkg", "sync")["stream"]) > 0      # sync ran on the session
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["scores"]["macro_f1"] is not None
