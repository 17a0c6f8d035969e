"""street2sat through Processing on a held-out seed: map the clockwise
recording, query the counter-clockwise one; both methods end to end, the
report, and bad input."""
import json

import cv2
import numpy as np
import pytest

from .conftest import run_processing

SEED = 7             # held out (training uses seeds >= 1000)
LOOP_M = 200.0       # a short loop: about 45 frames per direction

# The targets; on this seed the improved method (ground map, no GNSS prior) measured
# median 1.85 m, mean 4.8 m; with smoothing p95 5.0 m; with a 15 m prior p95 8.3 m
# (scripts/eval_street2sat.py, docs/street2sat_eval.json). Pooled over seeds 3, 4, 7, 9: mean 6.11 m,
# median 1.85 m, smoothed p95 8.97 m (docs/models.md).
IMPROVED_MEDIAN_M = 3.0
IMPROVED_MEAN_M = 8.0
SMOOTHED_P95_M = 10.0
PRIOR_P95_M = 10.0


@pytest.fixture(scope="module")
def app(qgis_app):
    return qgis_app


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    from street2gis.algorithms.simulation.street2sat_pairs import make_pair
    return make_pair(tmp_path_factory.mktemp("s2s"), SEED, LOOP_M)


@pytest.fixture(scope="module")
def tilemap(app, pair, tmp_path_factory):
    out = tmp_path_factory.mktemp("tm") / "map.gpkg"
    res = run_processing("street2gis:build_tilemap", {"INPUT": str(pair.map), "OUTPUT": str(out)})
    assert res["TILES"] > 30
    return out


def _localize(pair, tilemap, tmp_path, method, **extra):
    params = {"INPUT": str(pair.query), "TILEMAP": str(tilemap), "METHOD": method,
              "TRUTH": str(pair.query_truth), "OUTPUT": str(tmp_path / f"{method}.gpkg"),
              "REPORT": str(tmp_path / f"{method}.json")}
    params.update(extra)
    res = run_processing("street2gis:localize_images", params)
    return res, json.loads((tmp_path / f"{method}.json").read_text())


def test_tilemap_contract(tilemap):
    from street2gis.algorithms.street2sat.tilemap import load_tilemap, tiles_folder
    tm = load_tilemap(tilemap)
    assert (tiles_folder(tilemap) / "mosaic.png").is_file()
    assert tm.info["format"] == "street2gis-tilemap" and tm.count == len(tm.views_north)
    assert {"tile", "frame", "host_time_ns", "heading", "landmarks", "lat", "lon"} <= set(tm.tiles)
    assert sum(1 for s in tm.landmarks if s) > tm.count // 4   # landmarks are seen along the loop
    # the ground map: georeferenced in the tile map's CRS, covering every mapped camera
    import rasterio
    with rasterio.open(tiles_folder(tilemap) / "ground_map.tif") as ds:
        assert ds.count == 4 and ds.crs.to_epsg() == int(tm.info["crs_epsg"])
        seen = ds.read(4)
        for x, y in zip(tm.tiles["x"], tm.tiles["y"]):
            r, c = ds.index(x, y)
            assert seen[max(r - 20, 0):r + 20, max(c - 20, 0):c + 20].max() > 0
    assert tm.ground is not None and tm.ground.count.max() >= 2


def test_thesis_and_improved(pair, tilemap, tmp_path):
    _, thesis = _localize(pair, tilemap, tmp_path, "thesis")
    res, improved = _localize(pair, tilemap, tmp_path, "improved", SMOOTH=False)   # single frame
    _, smoothed = _localize(pair, tilemap, tmp_path, "improved", SMOOTH=True)
    _, prior = _localize(pair, tilemap, tmp_path, "improved", PRIOR_RADIUS=15.0)
    print("thesis", {k: thesis.get(k) for k in ("mean_m", "median_m", "p95_m")})
    print("improved", {k: improved.get(k) for k in ("mean_m", "median_m", "p95_m")})
    print("smoothed", {k: smoothed.get(k) for k in ("mean_m", "median_m", "p95_m")})
    for rep in (thesis, improved, smoothed):
        assert rep["evaluated"] == rep["queries"] > 30
        for key in ("mean_m", "median_m", "std_m", "mae_lat_deg", "rmse_lon_deg", "share_under_10m"):
            assert np.isfinite(rep[key])
        assert (tmp_path / "thesis.html").read_text().count("<svg") == 1
    assert improved["median_m"] <= IMPROVED_MEDIAN_M
    assert improved["mean_m"] <= IMPROVED_MEAN_M
    # with multi-frame queries (stitch.py) single frame measured mean 1.47 m here and smoothing the same:
    # smoothing must not make it worse
    assert smoothed["p95_m"] <= SMOOTHED_P95_M and smoothed["mean_m"] <= improved["mean_m"] + 0.5
    assert prior["p95_m"] <= PRIOR_P95_M
    assert improved["median_m"] < thesis["median_m"]
    assert res["MEDIAN_M"] == pytest.approx(improved["median_m"])
    from osgeo import ogr
    ds = ogr.Open(str(tmp_path / "improved.gpkg"))   # keep the dataset alive while its layer is used
    layer = ds.GetLayerByName("localized")
    assert layer.GetFeatureCount() == improved["queries"]
    assert {"score", "tile", "error_m", "flag"} <= {layer.GetLayerDefn().GetFieldDefn(i).GetName()
                                                     for i in range(layer.GetLayerDefn().GetFieldCount())}


def test_session_smoothed_by_default_with_confidence(pair, tilemap, tmp_path):
    """SMOOTH left at its default: a time-ordered session is smoothed; every point has a
    confidence in [0, 1] and an ambiguous flag; the report draws the reliability diagram.
    The stored shortlist index is what a rebuild on load would fit."""
    from osgeo import ogr
    from street2gis.algorithms.street2sat.ground_candidates import GroundCandidates
    from street2gis.algorithms.street2sat.tilemap import load_tilemap
    _, default = _localize(pair, tilemap, tmp_path, "improved")
    (tmp_path / "s").mkdir()
    _, smoothed = _localize(pair, tilemap, tmp_path / "s", "improved", SMOOTH=True)
    assert default["smooth"] == "auto" and default["errors_m"] == smoothed["errors_m"]
    ds = ogr.Open(str(tmp_path / "improved.gpkg"))
    rows = [(f.GetField("confidence"), f.GetField("ambiguous"), f.GetField("error_m"))
            for f in ds.GetLayerByName("localized")]
    ds = None
    conf = np.array([r[0] for r in rows], float)
    assert np.all((conf >= 0) & (conf <= 1)) and {r[1] for r in rows} <= {0, 1}
    assert 0 <= default["confident_share"] <= 1 and "reliability" in default
    assert (tmp_path / "improved_reliability.png").is_file()
    assert "reliability diagram" in (tmp_path / "improved.html").read_text()
    tm = load_tilemap(tilemap)
    assert tm.ground_index is not None
    stored = GroundCandidates(tm, top_k=40, landmark_weight=0.05).matcher.arrays()
    tm.ground_index = None
    for key, value in GroundCandidates(tm, top_k=40, landmark_weight=0.05).matcher.arrays().items():
        assert np.array_equal(value, stored[key]), key


def test_multi_frame_queries_by_default_and_turned_off(pair, tilemap, tmp_path):
    """MULTI_FRAME (Advanced) on by default; off, a session's frames are matched one by one and the
    report says which it was."""
    from street2gis.algorithms.street2sat.stitch import STITCH_AHEAD_M, STITCH_BACK_M
    _, pooled = _localize(pair, tilemap, tmp_path, "improved", SMOOTH=False)
    (tmp_path / "single").mkdir()
    _, single = _localize(pair, tilemap, tmp_path / "single", "improved", SMOOTH=False, MULTI_FRAME=False)
    assert pooled["multi_frame"] == {"before_m": STITCH_BACK_M, "after_m": STITCH_AHEAD_M} and STITCH_BACK_M > 0
    assert single["multi_frame"] == {"before_m": 0, "after_m": 0}
    assert pooled["errors_m"] != single["errors_m"]
    # smoothing still mends single-frame queries strictly (the bound test_thesis_and_improved held before
    # multi-frame queries, where single frame and smoothed now come out alike)
    (tmp_path / "single_smoothed").mkdir()
    _, single_smoothed = _localize(pair, tilemap, tmp_path / "single_smoothed", "improved", SMOOTH=True,
                                   MULTI_FRAME=False)
    assert single_smoothed["mean_m"] < single["mean_m"]


def test_a_model_whose_contract_does_not_fit(app, pair, tmp_path):
    import onnx
    from onnx import TensorProto, helper
    from qgis.core import QgsProcessingException
    from street2gis.algorithms.model_contract import ModelContract
    from street2gis.models.contract import attach_contract
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "tiny",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 8, 8])])
    bare = tmp_path / "bare.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(bare))
    with pytest.raises(QgsProcessingException, match="carries no Street2GIS model contract"):
        run_processing("street2gis:build_tilemap", {"INPUT": str(pair.map), "GENERATOR": str(bare),
                                                    "OUTPUT": str(tmp_path / "m.gpkg")})
    depth = tmp_path / "depth.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(depth))
    attach_contract(depth, ModelContract("street_depth", [{"name": "x", "shape": [1, 3, 8, 8]}],
                                         [{"name": "y", "shape": [1, 3, 8, 8]}]))
    with pytest.raises(QgsProcessingException, match="'street_depth' model; this step needs a 'street_to_satellite'"):
        run_processing("street2gis:build_tilemap", {"INPUT": str(pair.map), "GENERATOR": str(depth),
                                                    "OUTPUT": str(tmp_path / "m.gpkg")})
    assert not (tmp_path / "m.gpkg").exists()


def test_empty_tilemap(app, pair, tmp_path):
    from osgeo import ogr
    from qgis.core import QgsProcessingException
    from street2gis.algorithms.geopackage import write_columns
    empty = tmp_path / "empty.gpkg"
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(empty))
    write_columns(ds, "tiles", {"tile": np.zeros(0, np.int64)}, (np.zeros(0), np.zeros(0)))
    write_columns(ds, "tilemap_info", {"key": np.array(["format"], dtype=object),
                                          "value": np.array(['"street2gis-tilemap"'], dtype=object)}, None,
                     time_field="")
    ds = None
    with pytest.raises(QgsProcessingException, match="holds no tiles"):
        run_processing("street2gis:localize_images", {"INPUT": str(pair.query), "TILEMAP": str(empty),
                                                      "METHOD": "improved", "OUTPUT": str(tmp_path / "o.gpkg")})


def test_undecodable_and_landmark_free_images(app, pair, tilemap, tmp_path):
    from osgeo import ogr
    from qgis.core import QgsProcessingException
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "000.png").write_bytes(b"not a png at all")
    with pytest.raises(QgsProcessingException, match="None of the 1 query images decodes"):
        run_processing("street2gis:localize_images", {"INPUT": str(bad), "TILEMAP": str(tilemap),
                                                      "METHOD": "thesis", "OUTPUT": str(tmp_path / "o.gpkg")})
    # one broken file, a street image in which the landmark model sees no landmark, one that shows one
    from street2gis.algorithms.camera.images import read_rgb
    from street2gis.algorithms.street2sat.landmarks import landmarks_seen
    from street2gis.algorithms.street2sat.models import LandmarkModel
    model = LandmarkModel()
    frames = sorted((pair.query.parent / "recording" / "stereo" / "left").glob("*.png"))
    seen = [landmarks_seen(model(read_rgb(f, model.input_px)[None])[0]) for f in frames]
    empty = next(f for f, s in zip(frames, seen) if not s)
    some = next((f for f, s in zip(frames, seen) if s), frames[0])
    cv2.imwrite(str(bad / "001.png"), cv2.imread(str(empty)))
    cv2.imwrite(str(bad / "002.png"), cv2.imread(str(some)))
    for method in ("thesis", "improved"):
        out = tmp_path / f"{method}.gpkg"
        run_processing("street2gis:localize_images", {"INPUT": str(bad), "TILEMAP": str(tilemap),
                                                      "METHOD": method, "OUTPUT": str(out),
                                                      "REPORT": str(tmp_path / f"{method}.json")})
        ds = ogr.Open(str(out))
        flags = [f.GetField("flag") or "" for f in ds.GetLayerByName("localized")]
        ds = None
        assert flags[0] == "image does not decode"
        assert all("does not decode" not in f for f in flags[1:])
        assert "no landmark seen" in flags[1]
        rep = json.loads((tmp_path / f"{method}.json").read_text())
        assert rep["reference"] == "session GNSS" and rep["evaluated"] == 0   # a folder has no GNSS
        assert not any("interpolated" in f for f in flags)   # loose images are not smoothed (SMOOTH default on)


def _half_session(session, folder, first):
    """A copy of a mapping session holding the first (or the second) half of its street frames."""
    import shutil
    from osgeo import ogr
    out = folder / f"{'first' if first else 'second'}_half.gpkg"
    shutil.copyfile(session, out)
    ds = ogr.Open(str(out), 1)
    layer = ds.GetLayerByName("frames_stereo")
    fids = sorted(f.GetFID() for f in layer)
    cut = fids[len(fids) // 2]
    ds.ExecuteSQL(f"DELETE FROM frames_stereo WHERE fid {'>=' if first else '<'} {cut}")
    ds = None
    return out


def test_append_a_ride_to_a_tile_map(app, pair, tilemap, tmp_path):
    """APPEND=true: a tile map of the first half of the mapping ride extended with the second
    half localizes the counter-clockwise queries along the whole loop; it is the map built
    from the whole ride at once (tiles, views and generated map identical; the ground map to
    float32 rounding); a ride that is in the map already is refused and the map is left as it was."""
    from qgis.core import QgsProcessingException
    from street2gis.algorithms.street2sat.tilemap import load_tilemap, tiles_folder
    first, second = (_half_session(pair.map, pair.map.parent, f) for f in (True, False))
    out = tmp_path / "appended.gpkg"
    n1 = run_processing("street2gis:build_tilemap", {"INPUT": str(first), "OUTPUT": str(out)})["TILES"]
    n = run_processing("street2gis:build_tilemap", {"INPUT": str(second), "OUTPUT": str(out), "APPEND": True})["TILES"]
    assert 15 < n1 < n - 15
    a, b = load_tilemap(out), load_tilemap(tilemap)      # b: the whole ride at once
    assert a.count == b.count == n and a.info["source"] == f"{first};{second}"
    for key in ("tile", "frame", "host_time_ns", "heading", "landmarks", "x", "y", "footprint_x", "lat", "file"):
        assert np.array_equal(a.columns[key], b.columns[key]), key
    assert np.array_equal(a.mosaic, b.mosaic) and np.array_equal(a.views_north, b.views_north)
    assert np.array_equal(a.composite.rgb, b.composite.rgb)
    assert (a.ground.x0, a.ground.y1) == (b.ground.x0, b.ground.y1) and np.array_equal(a.ground.count, b.ground.count)
    assert np.allclose(a.ground.rgb, b.ground.rgb, atol=1e-4)
    assert a.ground_index is not None and len(a.ground_index["anchor_rc"]) == len(b.ground_index["anchor_rc"])
    # the queries along the whole loop: those by the first half's tiles and those by the second half's
    _, rep = _localize(pair, out, tmp_path, "improved", SMOOTH=False)
    from osgeo import ogr
    ds = ogr.Open(str(tmp_path / "improved.gpkg"))
    rows = np.array([(f.GetField("error_m"), f.GetField("ref_lat"), f.GetField("ref_lon"))
                     for f in ds.GetLayerByName("localized")], float)
    ds = None
    err = rows[:, 0]
    assert np.median(err) <= IMPROVED_MEDIAN_M
    qx, qy = a.to_metric(rows[:, 1], rows[:, 2])
    tx, ty = a.tiles["x"], a.tiles["y"]
    d1 = np.min(np.hypot(qx[:, None] - tx[None, :n1], qy[:, None] - ty[None, :n1]), 1)
    d2 = np.min(np.hypot(qx[:, None] - tx[None, n1:], qy[:, None] - ty[None, n1:]), 1)
    for near in (d1 < d2, d2 < d1):        # queries by the first ride's tiles, by the appended ride's
        assert near.sum() > 10 and np.median(err[near]) <= IMPROVED_MEDIAN_M
    # the same ride again: refused, nothing changed
    files = sorted(p for p in [out, *tiles_folder(out).iterdir()])
    stamp = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in files}
    with pytest.raises(QgsProcessingException, match="in the tile map .* already"):
        run_processing("street2gis:build_tilemap", {"INPUT": str(second), "OUTPUT": str(out), "APPEND": True})
    assert sorted(p for p in [out, *tiles_folder(out).iterdir()]) == files
    assert {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in files} == stamp
