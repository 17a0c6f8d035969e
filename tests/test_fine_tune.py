"""Fine-tuning on a user's data (issue 15), core side, as tiny smokes on the
40 m simulated ride: torch modules from the shipped ONNX, the reference as a
per-class GeoPackage or one layer with CLASS_FIELD/CLASS_MAP (same result),
bad input refused with nothing written, cancel keeps nothing, and the three
fine-tunings write models the pipeline accepts."""
import json
import shutil

import numpy as np
import pytest

from tests.sim_cache import simulated

torch = pytest.importorskip("torch")

# municipal words for the classes, as a city's own layer would have them
MUNICIPAL = {"road": "asphalt", "sidewalk": "pavement", "crosswalk": "zebra", "building": "house",
             "vegetation": "park"}
CLASS_MAP = ";".join(f"{word}={name}" for name, word in MUNICIPAL.items())
# small and fast: a 20 m radius, frames 8 m apart mapped, 10 m blocks, 4 steps
SMOKE = dict(radius_m=20.0, frame_spacing_m=8.0, block_m=10.0, max_steps=4, max_tiles=8, time_limit_min=30.0,
             threads=1)


@pytest.fixture(scope="module")
def ride(tmp_path_factory):
    from street2gis.algorithms.io.recording_reader import import_recording
    root = simulated(1)
    folder = tmp_path_factory.mktemp("ride")
    gpkg = folder / "session.gpkg"
    import_recording(str(root / "recording"), str(gpkg))
    return root, gpkg, folder


@pytest.fixture(scope="module")
def municipal_layer(ride):
    """The simulator's per-class reference.gpkg as one layer 'landuse' with a field 'type'."""
    from osgeo import ogr
    root, _, folder = ride
    src = ogr.Open(str(root / "world" / "reference.gpkg"))
    path = folder / "landuse.gpkg"
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(path))
    layer = None
    for name, word in MUNICIPAL.items():
        lyr = src.GetLayerByName(name)
        if layer is None:
            layer = ds.CreateLayer("landuse", lyr.GetSpatialRef(), ogr.wkbMultiPolygon)
            layer.CreateField(ogr.FieldDefn("type", ogr.OFTString))
        for feat in lyr:
            out = ogr.Feature(layer.GetLayerDefn())
            out.SetField("type", word)
            out.SetGeometry(feat.GetGeometryRef().Clone())
            layer.CreateFeature(out)
    ds = None
    return path


def _options(ride, out, **kw):
    from street2gis.models.fine_tune import FineTuneOptions
    root, gpkg, _ = ride
    base = dict(sessions=[str(gpkg)], orthophoto=str(root / "world" / "orthophoto.tif"),
                reference=str(root / "world" / "reference.gpkg"), output=str(out / "cross_view.onnx"),
                output_validation_area=str(out / "validation.gpkg"), report=str(out / "report.html"), **SMOKE)
    base.update(kw)
    return FineTuneOptions(**base)


def _weights(path):
    import onnx
    from onnx import numpy_helper
    return [numpy_helper.to_array(t) for t in onnx.load(str(path)).graph.initializer]


def test_torch_modules_from_the_shipped_onnx_compute_the_same():
    from street2gis.algorithms.onnx_runner import OnnxModel, shipped_model
    from street2gis.models.onnx_weights import load_onnx_weights
    from street2gis.models.street2gis_nets import CrossView
    sat, street = torch.randn(1, 3, 48, 48), torch.rand(1, 6, 48, 48)
    model = load_onnx_weights(CrossView(), shipped_model("cross_view.onnx"), [sat, street]).eval()
    with torch.no_grad():
        logits, elev = model(sat, street)
    ref = OnnxModel(shipped_model("cross_view.onnx")).run({"satellite": sat.numpy(), "street": street.numpy()},
                                                          normalise=False)
    assert np.abs(ref["class_logits"] - logits.numpy()).max() < 1e-4
    assert np.abs(ref["elevation"] - elev.numpy()).max() < 1e-4


def test_class_field_and_map_give_the_per_class_geopackage_result(ride, municipal_layer, tmp_path):
    from street2gis.algorithms.training.reference import reference_raster
    from street2gis.models.fine_tune import fine_tune_street_to_gis
    import rasterio
    root = ride[0]
    with rasterio.open(root / "world" / "classes.tif") as ds:
        grid = (ds.crs.to_wkt(), ds.transform, (ds.height, ds.width))
    per_class = reference_raster(str(root / "world" / "reference.gpkg"), grid=grid)
    one_layer = reference_raster(str(municipal_layer), grid=grid, class_field="type", class_map=CLASS_MAP)
    assert (per_class == one_layer).all() and len(np.unique(per_class)) >= 4
    a = fine_tune_street_to_gis(_options(ride, tmp_path / "a"))
    b = fine_tune_street_to_gis(_options(ride, tmp_path / "b", reference=str(municipal_layer), class_field="type",
                                         class_map=CLASS_MAP))
    same = [json.dumps(x, sort_keys=True) == json.dumps(y, sort_keys=True)   # NaN (a class absent) compares as text
            for x, y in ((a.before, b.before), (a.after, b.after))]
    assert all(same) and a.steps == b.steps == 4
    assert all(np.array_equal(x, y) for x, y in zip(_weights(a.model), _weights(b.model)))


def test_fine_tuned_models_are_accepted_by_street_to_gis(ride, tmp_path):
    from osgeo import ogr
    from street2gis.algorithms.street2gis.models import Models
    from street2gis.models.fine_tune import fine_tune_street_to_gis
    res = fine_tune_street_to_gis(_options(ride, tmp_path))
    models = Models(cross_view=res.model, features=res.features)
    assert models.get("cross_view").cell_m == 0.5 and models.get("features") is not None
    report = json.loads(open(res.report["json"]).read())
    assert {"macro_f1_before", "macro_f1_after", "before", "after", "curves"} <= set(report)
    assert 0 <= report["macro_f1_before"] <= 1 and report["validation_cells"] >= 100
    assert open(res.report["html"]).read().count("<tr>") >= 5
    area = ogr.Open(res.validation_area)   # the dataset kept: its layer dies with it
    assert area.GetLayer(0).GetFeatureCount() >= 1
    # the validation area is held out: no training frame stands in it
    assert res.train_tiles > 0 and res.validation_frames >= 4
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def _nothing_written(folder):
    return not folder.exists() or list(folder.iterdir()) == []


@pytest.mark.parametrize("case, message", [
    ("no class field", "CLASS_FIELD"),
    ("unmapped class", "unmapped"),
    ("outside the orthophoto", "lies outside the orthophoto"),
    ("too few frames", "Too few frames to hold out"),
])
def test_bad_input_is_refused_and_nothing_written(ride, municipal_layer, tmp_path, case, message):
    import rasterio
    from street2gis.algorithms.progress import UserError
    from street2gis.models.fine_tune import fine_tune_street_to_gis
    out = tmp_path / "out"
    out.mkdir()
    kw = {}
    if case == "no class field":
        kw = dict(reference=str(municipal_layer))
    elif case == "unmapped class":
        kw = dict(reference=str(municipal_layer), class_field="type",
                  class_map=CLASS_MAP.replace(";zebra=crosswalk", ""))
    elif case == "outside the orthophoto":
        moved = tmp_path / "elsewhere.tif"
        shutil.copyfile(ride[0] / "world" / "orthophoto.tif", moved)
        with rasterio.open(moved, "r+") as ds:
            t = ds.transform   # the same picture 20 km east
            ds.transform = rasterio.Affine(t.a, 0, t.c + 20000, 0, t.e, t.f)
        kw = dict(orthophoto=str(moved))
    else:
        kw = dict(block_m=5000.0)
    with pytest.raises(UserError, match=message):
        fine_tune_street_to_gis(_options(ride, out, **kw))
    assert _nothing_written(out)


def test_cancel_keeps_nothing(ride, tmp_path):
    from street2gis.algorithms.progress import Cancelled, Progress
    from street2gis.models.fine_tune import fine_tune_street_to_gis
    calls = []

    def cancel_in_training(fraction, message):
        calls.append(message or "")
    progress = Progress(cancel_in_training, lambda: any("training step 2" in m for m in calls))
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(Cancelled):
        fine_tune_street_to_gis(_options(ride, out), progress=progress)
    assert _nothing_written(out)


def test_depth_fine_tune_on_lidar_through_the_calibration(ride, tmp_path):
    from street2gis.algorithms import session
    from street2gis.models.fine_tune_depth import DepthFineTuneOptions, fine_tune_depth, session_target
    root, gpkg, _ = ride
    calibrated = tmp_path / "calibrated.gpkg"
    shutil.copyfile(gpkg, calibrated)
    truth = json.loads((root / "world" / "truth.json").read_text())["extrinsics"]["lidar_to_camera"]
    session.update_session(str(calibrated), calibration=[{"name": "lidar_to_camera", "kind": "extrinsics",
                                                          "stream": "lidar", "reference": "stereo",
                                                          "value": {"R": truth["R"], "t": truth["t"]}}])
    assert session_target(str(gpkg), "auto") == "stereo" and session_target(str(calibrated), "auto") == "lidar"
    res = fine_tune_depth(DepthFineTuneOptions(sessions=[str(calibrated)], output=str(tmp_path / "depth.onnx"),
                                               report=str(tmp_path / "depth.html"), block_m=10.0, max_steps=4,
                                               time_limit_min=30.0, threads=1))
    assert res.target == "lidar" and res.steps == 4 and np.isfinite(res.absrel_after)
    from street2gis.algorithms.camera.depth import MonoDepth
    assert MonoDepth(res.model)(np.zeros((1, 128, 128, 3), np.uint8)).shape == (1, 128, 128)
    assert json.loads(open(res.report["json"]).read())["absrel_before"] == res.absrel_before


def test_street2sat_fine_tune_writes_a_generator_localize_accepts(ride, tmp_path):
    from street2gis.algorithms.onnx_runner import OnnxModel
    from street2gis.models.fine_tune_street2sat import Street2SatFineTuneOptions, fine_tune_street2sat
    root, gpkg, _ = ride
    res = fine_tune_street2sat(Street2SatFineTuneOptions(
        sessions=[str(gpkg)], orthophoto=str(root / "world" / "orthophoto.tif"), output=str(tmp_path / "gen.onnx"),
        report=str(tmp_path / "gen.html"), block_m=10.0, time_limit_min=0.05, threads=1))
    assert OnnxModel(res.model, task="street_to_satellite").contract.task == "street_to_satellite"
    assert np.isfinite(res.l1_before) and np.isfinite(res.l1_after) and res.train_pairs > 0
