"""street2gis:raster_to_polygons (issue 5): the class raster of a simulated
world -> polygons -> rasterised back; formats, CRS, fields, filters, bad input."""
import os

import numpy as np
import pytest

from .conftest import read_band, write_like, qgis_process_json, run_processing


def _layer(path):
    from osgeo import ogr
    ds = ogr.Open(str(path))
    assert ds is not None, path
    return ds, ds.GetLayer(0)


def _no_temp_files(folder):
    return [p for p in os.listdir(folder) if ".tmp" in p]


@pytest.mark.parametrize("ext", ["gpkg", "shp"])
def test_polygons_rasterise_back_to_the_class_raster(world_dir, tmp_path, ext):
    from street2gis.algorithms.gis.metrics import class_scores, rasterize_reference
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    classes = world_dir / "classes.tif"
    out = tmp_path / f"polygons.{ext}"
    stats = raster_to_polygons(classes, out)
    assert out.exists() and (tmp_path / "polygons.qml").exists()
    assert _no_temp_files(tmp_path) == []
    ds, lyr = _layer(out)
    assert ds.GetDriver().GetName() == ("ESRI Shapefile" if ext == "shp" else "GPKG")
    defn = lyr.GetLayerDefn()
    names = [defn.GetFieldDefn(i).GetName() for i in range(defn.GetFieldCount())]
    assert names == ["class", "code", "area_m2", "confidence"]
    srs = lyr.GetSpatialRef()
    srs.AutoIdentifyEPSG()
    assert srs.GetAuthorityCode(None) == "32635"
    assert lyr.GetFeatureCount() == stats.n_polygons > 100
    for f in lyr:
        from street2gis.algorithms.classes import CLASS_NAMES
        assert f.GetField("class") == CLASS_NAMES[f.GetField("code")]
        assert f.GetField("area_m2") == pytest.approx(f.GetGeometryRef().GetArea(), abs=0.01)
        assert f.IsFieldNull("confidence")          # no confidence raster beside classes.tif
    ds = None
    truth, _ = read_band(classes)
    back = rasterize_reference(str(out), str(classes))
    scores = class_scores(back, truth)
    for name, s in scores["classes"].items():
        assert s["iou"] > 0.97, (name, s)


def test_min_area_and_class_filters(world_dir, tmp_path):
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    classes = world_dir / "classes.tif"
    small = raster_to_polygons(classes, tmp_path / "all.gpkg", min_area_m2=0)
    big = raster_to_polygons(classes, tmp_path / "big.gpkg", min_area_m2=60)
    assert big.n_polygons < small.n_polygons
    _, lyr = _layer(tmp_path / "big.gpkg")
    assert min(f.GetGeometryRef().GetArea() for f in lyr) >= 60
    default = raster_to_polygons(classes, tmp_path / "default.gpkg")
    # a tiny memory budget: 64-row strips and a temporary label GeoTIFF, same result
    lowmem = raster_to_polygons(classes, tmp_path / "lowmem.gpkg", memory_mb=1)
    assert lowmem.n_polygons == default.n_polygons
    assert lowmem.classes == default.classes
    assert _no_temp_files(tmp_path) == []
    only = raster_to_polygons(classes, tmp_path / "buildings.gpkg", classes=[3])
    assert set(only.classes) == {"building"}
    _, lyr = _layer(tmp_path / "buildings.gpkg")
    assert {f.GetField("code") for f in lyr} == {3}


@pytest.mark.parametrize("ext", ["gpkg", "shp"])
def test_confidence_is_the_mean_vote_share_of_the_cells(world_dir, tmp_path, ext):
    """A confidence raster beside the class raster (as street_to_gis writes it):
    each polygon's confidence is the mean of its cells' vote shares, nodata left out."""
    import shutil
    from rasterio.features import geometry_mask
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    truth, prof = read_band(world_dir / "classes.tif")
    classes = tmp_path / "classes.tif"
    shutil.copyfile(world_dir / "classes.tif", classes)
    rng = np.random.default_rng(3)
    share = np.where(truth == 3, 90, rng.integers(40, 80, truth.shape)).astype(np.uint8)   # buildings sure
    share[:20, :20] = 255                                                                  # nodata: skipped
    write_like(tmp_path / "classes_confidence.tif", share, prof)
    out = tmp_path / f"p.{ext}"
    raster_to_polygons(classes, out, smooth_sigma_px=0, closing_px=0, opening_px=0, simplify_m=0,
                       min_area_m2=0)
    ds, lyr = _layer(out)
    import rasterio
    with rasterio.open(classes) as src:
        transform = src.transform
    checked = 0
    for f in lyr:
        conf = f.GetField("confidence")
        assert conf is not None and 0 <= conf <= 100
        if f.GetField("code") == 3:
            assert conf == pytest.approx(90.0)
        elif checked < 30 and f.GetField("area_m2") > 5:
            import json
            inside = ~geometry_mask([json.loads(f.GetGeometryRef().ExportToJson())], truth.shape, transform)
            inside &= share != 255
            assert conf == pytest.approx(share[inside].mean(), abs=0.05)
            assert set(np.unique(truth[inside])) == {f.GetField("code")}
            checked += 1
    assert checked >= 10
    del lyr, ds
    # an explicit raster off the grid: a warning and empty confidence, not a failure
    off = write_like(tmp_path / "off.tif", share[:-8, :-8], prof, height=share.shape[0] - 8,
                     width=share.shape[1] - 8)
    r = raster_to_polygons(classes, tmp_path / "off.gpkg", confidence_raster_path=off)
    assert any("not on the class raster's grid" in w for w in r.warnings)


def test_soft_raster_is_stretched_blurred_and_thresholded(world_dir, tmp_path):
    from street2gis.algorithms.gis.metrics import class_scores, rasterize_reference
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    truth, prof = read_band(world_dir / "classes.tif")
    rng = np.random.default_rng(0)
    # scores in 0.2..0.6 (needing the stretch), noisy
    soft = np.stack([(truth == c) * 0.4 + 0.2 + rng.normal(0, 0.08, truth.shape)
                     for c in range(6)]).astype(np.float32)
    path = write_like(tmp_path / "soft.tif", soft, prof, nodata=None, photometric=None)
    import rasterio
    with rasterio.open(path, "r+") as ds:
        for b, name in enumerate(("other", "road", "sidewalk", "building", "vegetation", "crosswalk")):
            ds.set_band_description(b + 1, name)
    raster_to_polygons(path, tmp_path / "soft.gpkg", smooth_sigma_px=1.5)
    back = rasterize_reference(str(tmp_path / "soft.gpkg"), str(path))
    scores = class_scores(back, truth)
    assert scores["macro_iou"] > 0.9, scores["classes"]


def test_empty_and_bad_rasters_give_clear_messages(world_dir, tmp_path):
    from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons
    from street2gis.algorithms.progress import Cancelled, Progress, UserError
    truth, prof = read_band(world_dir / "classes.tif")
    zeros = write_like(tmp_path / "zeros.tif", np.zeros_like(truth), prof)
    stats = raster_to_polygons(zeros, tmp_path / "empty.gpkg")
    assert stats.n_polygons == 0 and "empty" in stats.warnings[0]
    ds, lyr = _layer(tmp_path / "empty.gpkg")   # keep ds: a layer dies with its dataset
    assert lyr.GetFeatureCount() == 0
    del lyr, ds
    nodata = write_like(tmp_path / "nodata.tif", np.full_like(truth, 255), prof)
    with pytest.raises(UserError, match="no valid pixel"):
        raster_to_polygons(nodata, tmp_path / "nd.gpkg")
    nocrs = write_like(tmp_path / "nocrs.tif", truth, prof, crs=None)
    with pytest.raises(UserError, match="no CRS"):
        raster_to_polygons(nocrs, tmp_path / "nocrs.gpkg")
    with pytest.raises(Cancelled):
        raster_to_polygons(world_dir / "classes.tif", tmp_path / "cancelled.shp",
                           progress=Progress(is_cancelled=lambda: True))
    for name in ("nd.gpkg", "nocrs.gpkg", "cancelled.shp", "cancelled.dbf"):
        assert not (tmp_path / name).exists()
    assert _no_temp_files(tmp_path) == []


def test_through_processing_and_qgis_process(qgis_app, world_dir, tmp_path):
    from qgis.core import QgsProcessingException, QgsVectorLayer
    out = tmp_path / "proc.shp"
    res = run_processing("street2gis:raster_to_polygons",
                         {"INPUT": str(world_dir / "classes.tif"), "CLASSES": [1, 3],
                          "OUTPUT": str(out)})
    layer = QgsVectorLayer(res["OUTPUT"], "p", "ogr")
    assert layer.isValid() and layer.featureCount() == res["POLYGONS"] > 10
    assert layer.crs().authid() == "EPSG:32635"
    assert {f["code"] for f in layer.getFeatures()} == {1, 3}
    with pytest.raises(QgsProcessingException, match="no CRS|not a raster|Could not load"):
        truth, prof = read_band(world_dir / "classes.tif")
        nocrs = write_like(tmp_path / "nocrs.tif", truth, prof, crs=None)
        run_processing("street2gis:raster_to_polygons", {"INPUT": str(nocrs),
                                                          "OUTPUT": str(tmp_path / "x.gpkg")})
    rc, data, log = qgis_process_json("run", "street2gis:raster_to_polygons", "--",
                                      f"INPUT={world_dir / 'classes.tif'}",
                                      f"OUTPUT={tmp_path / 'qp.gpkg'}", "MIN_AREA=10")
    assert rc == 0, log
    assert data["results"]["POLYGONS"] > 100
    assert (tmp_path / "qp.gpkg").exists() and (tmp_path / "qp.qml").exists()
