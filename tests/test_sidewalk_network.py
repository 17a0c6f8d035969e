"""Sidewalk network (issue 13): sidewalk and crosswalk centrelines from a class
raster, joined where they meet, with widths; scored against reference
centrelines from the truth polygons (vector medial axis)."""
import os

import numpy as np
import pytest
from rasterio.transform import Affine

from .conftest import read_band, run_processing, write_like

CELL = 0.5
T = Affine(CELL, 0, 500000.0, 0, -CELL, 6500000.0)


def _crossing():
    """Two sidewalks (3.0 m and 2.0 m wide) along a 10 m road, a 4 m crosswalk
    between them, and a side sidewalk (2.5 m) off the first."""
    c = np.zeros((200, 200), np.uint8)          # 100 x 100 m
    c[40:60] = 1                                # road, rows 40-59 (10 m)
    c[34:40, 10:190] = 2                        # sidewalk north, 3.0 m
    c[60:64, 10:190] = 2                        # sidewalk south, 2.0 m
    c[40:60, 96:104] = 5                        # crosswalk, 4 m wide, across the road
    c[64:180, 140:145] = 2                      # side sidewalk south, 2.5 m
    return c


def test_lines_are_joined_and_widths_measured():
    from street2gis.algorithms.gis import sidewalk_network as sn
    net = sn.network_from_classes(_crossing(), T)
    lines = net.lines()
    assert net.components() == 1
    kinds = [ln["f_type"] for ln in lines]
    assert kinds.count("crosswalk") == 1
    cw = next(ln for ln in lines if ln["f_type"] == "crosswalk")
    assert cw["width_m"] == pytest.approx(4.0, abs=0.3)
    assert 8.0 <= cw["length_m"] <= 16.0           # the road, plus up to the sidewalks' centrelines
    assert sn.crosswalks_joined(net) == 1.0
    # every line end is a node; the crosswalk's ends are junctions shared with sidewalk lines
    deg = net.degree()
    assert deg[cw["from_node"]] == 3 and deg[cw["to_node"]] == 3
    ends = {tuple(np.round(ln["xy"][0], 6)) for ln in lines} | {tuple(np.round(ln["xy"][-1], 6)) for ln in lines}
    assert len(ends) == len(net.nodes)
    widths = sorted(round(ln["width_m"] * 2) / 2 for ln in lines if ln["f_type"] == "sidewalk" and ln["length_m"] > 20)
    assert set(widths) <= {2.0, 2.5, 3.0} and {2.0, 3.0} <= set(widths), widths


def _polygons(classes):
    from street2gis.algorithms.gis import sidewalk_network as sn
    return sn.polygons_of_classes(classes, T)


def test_reference_and_scores_can_fail():
    from street2gis.algorithms.gis import sidewalk_network as sn
    c = _crossing()
    ref = sn.reference_network(*_polygons(c))
    net = sn.network_from_classes(c, T)
    s = sn.score_network(net, ref, 1.0)
    assert s["recall"] > 0.97 and s["precision"] > 0.97 and s["width_error_median_m"] <= 0.3, s
    # the network moved 2 m east-north: neither within 1 m any more where the lines run across the shift
    for e in net.edges:
        e.xy = e.xy + 2.0
        if hasattr(e, "simple"):
            e.simple = e.simple + 2.0
    moved = sn.score_network(net, ref, 1.0)
    assert moved["recall"] < 0.2 and moved["precision"] < 0.2
    # widths off by a metre are seen
    wide = sn.network_from_classes(np.where(np.isin(np.roll(c, 2, axis=0), (2, 5)) | np.isin(c, (2, 5)), 2, 0), T)
    assert sn.score_network(wide, ref, 1.0)["width_error_median_m"] >= 0.7


def test_simulated_world_truth(world_dir):
    """The truth raster of a world (seed 11) on a 0.5 m grid against the medial
    axis of the world's sidewalk and crosswalk polygons."""
    import rasterio
    from rasterio.enums import Resampling
    from rasterio.warp import reproject
    from street2gis.algorithms.gis import sidewalk_network as sn
    with rasterio.open(world_dir / "classes.tif") as ds:
        fine, tr, crs = ds.read(1), ds.transform, ds.crs
    ref = sn.reference_network(*sn.polygons_of_classes(fine, tr))
    grid = Affine(0.5, 0, tr.c, 0, -0.5, tr.f)
    coarse = np.full((fine.shape[0] // 2, fine.shape[1] // 2), 255, np.uint8)
    reproject(fine, coarse, src_transform=tr, src_crs=crs, dst_transform=grid, dst_crs=crs,
              resampling=Resampling.mode, src_nodata=255, dst_nodata=255)
    net = sn.network_from_classes(coarse, grid)
    x0, y1 = tr.c, tr.f
    x1, y0 = x0 + fine.shape[1] * tr.a, y1 + fine.shape[0] * tr.e

    def inside(p, m=3.0):
        return (p[:, 0] > x0 + m) & (p[:, 0] < x1 - m) & (p[:, 1] > y0 + m) & (p[:, 1] < y1 - m)
    s = sn.score_network(net, ref, 1.0, inside)
    assert s["recall"] >= 0.95 and s["precision"] >= 0.95 and s["width_error_median_m"] <= 0.3, s
    assert net.components() <= 2 and sn.crosswalks_joined(net) >= 0.9


@pytest.mark.parametrize("ext", ["gpkg", "shp"])
def test_written_layer(tmp_path, ext):
    from osgeo import ogr
    from street2gis.algorithms.gis import sidewalk_network as sn
    prof = dict(driver="GTiff", width=200, height=200, count=1, dtype="uint8", crs="EPSG:32635",
                transform=T, nodata=255)
    src = write_like(tmp_path / "classes.tif", _crossing(), prof)
    out = tmp_path / f"network.{ext}"
    r = sn.sidewalk_network(src, out)
    assert os.path.isfile(out) and os.path.isfile(tmp_path / "network.qml")
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p or p.startswith(".")]
    ds = ogr.Open(str(out))
    lyr = ds.GetLayer(0)
    defn = lyr.GetLayerDefn()
    assert [defn.GetFieldDefn(i).GetName() for i in range(defn.GetFieldCount())] == \
        ["f_type", "width_m", "length_m", "from_node", "to_node"]
    assert lyr.GetFeatureCount() == r.n_lines > 3
    assert lyr.GetSpatialRef().GetAuthorityCode(None) == "32635"
    ds = None
    back = sn.read_network(out)
    assert back.components() == 1
    assert back.length_m() == pytest.approx(r.length_m, rel=1e-3)


def test_bad_input(tmp_path):
    from street2gis.algorithms.gis import sidewalk_network as sn
    from street2gis.algorithms.progress import UserError
    prof = dict(driver="GTiff", width=200, height=200, count=1, dtype="uint8", transform=T, nodata=255)
    nocrs = write_like(tmp_path / "nocrs.tif", _crossing(), prof)
    with pytest.raises(UserError, match="no CRS"):
        sn.sidewalk_network(nocrs, tmp_path / "n.gpkg")
    with pytest.raises(UserError, match="does not exist"):
        sn.sidewalk_network(tmp_path / "missing.tif", tmp_path / "n.gpkg")
    empty = write_like(tmp_path / "zeros.tif", np.zeros((200, 200), np.uint8), dict(prof, crs="EPSG:32635"))
    r = sn.sidewalk_network(empty, tmp_path / "empty.gpkg")
    assert r.n_lines == 0 and "empty" in r.warnings[0]
    assert not (tmp_path / "n.gpkg").exists()


def test_through_processing(qgis_app, world_dir, tmp_path):
    res = run_processing("street2gis:raster_to_polygons", {
        "INPUT": str(world_dir / "classes.tif"), "OUTPUT": str(tmp_path / "p.gpkg"),
        "OUTPUT_SIDEWALK_NETWORK": str(tmp_path / "network.shp")})
    from qgis.core import QgsVectorLayer
    layer = QgsVectorLayer(res["OUTPUT_SIDEWALK_NETWORK"], "n", "ogr")
    assert layer.isValid() and layer.featureCount() > 20
    assert {f["f_type"] for f in layer.getFeatures()} == {"sidewalk", "crosswalk"}
    assert all(0.5 < f["width_m"] < 20 for f in layer.getFeatures())
