"""street2gis:street_to_gis through Processing and qgis_process on a held-out
seed: outputs open with rasterio/OGR with the right CRS, extent, nodata and
classes (GeoPackage and Shapefile); bad input gives clear messages and
leaves nothing behind."""
import json
import os

import numpy as np
import pytest

from tests.conftest import qgis_process_json, run_processing
from tests.sim_cache import simulated


@pytest.fixture(scope="module")
def app(qgis_app):
    return qgis_app


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from street2gis.algorithms.io.recording_reader import import_recording
    root = simulated(1)
    gpkg = tmp_path_factory.mktemp("s2g") / "session.gpkg"
    import_recording(str(root / "recording"), str(gpkg))
    return root, gpkg


def _check_outputs(classes, elevation, polygons, ortho):
    import rasterio
    from osgeo import ogr
    with rasterio.open(ortho) as o, rasterio.open(classes) as c, rasterio.open(elevation) as e:
        assert c.crs == o.crs and e.crs == o.crs
        assert c.dtypes[0] == "uint8" and c.nodata == 255 and e.dtypes[0] == "float32"
        assert c.overviews(1), "class GeoTIFF without overviews"
        b, ob = c.bounds, o.bounds
        assert ob.left <= b.left < b.right <= ob.right and ob.bottom <= b.bottom < b.top <= ob.top
        data = c.read(1)
        codes = set(np.unique(data).tolist())
        assert codes <= {0, 1, 2, 3, 4, 5, 255} and {1, 2, 3} <= codes
        assert (data != 255).mean() > 0.3
    assert os.path.isfile(os.path.splitext(classes)[0] + ".qml")
    assert os.path.isfile(os.path.splitext(classes)[0] + "_confidence.tif")
    ds = ogr.Open(polygons)
    layer = ds.GetLayer(0)
    assert layer.GetFeatureCount() > 0
    names = [layer.GetLayerDefn().GetFieldDefn(i).GetName() for i in range(layer.GetLayerDefn().GetFieldCount())]
    assert "class" in names and "code" in names
    assert "32635" in layer.GetSpatialRef().ExportToWkt() or layer.GetSpatialRef().GetAuthorityCode(None) == "32635"


def test_session_through_processing(app, session, tmp_path):
    root, gpkg = session
    ortho = str(root / "world" / "orthophoto.tif")
    res = run_processing("street2gis:street_to_gis", {
        "INPUT": str(gpkg), "ORTHOPHOTO": ortho, "DEPTH_SOURCE": "mono", "FRAME_SPACING": 4.0,
        "OUTPUT_CLASSES": str(tmp_path / "classes.tif"), "OUTPUT_ELEVATION": str(tmp_path / "elev.tif"),
        "OUTPUT_POLYGONS": str(tmp_path / "polygons.gpkg")})
    assert res["FRAMES"] >= 5
    _check_outputs(res["OUTPUT_CLASSES"], res["OUTPUT_ELEVATION"], res["OUTPUT_POLYGONS"], ortho)


def test_stereo_source_and_shapefile(app, session, tmp_path):
    root, gpkg = session
    ortho = str(root / "world" / "orthophoto.tif")
    res = run_processing("street2gis:street_to_gis", {
        "INPUT": str(gpkg), "ORTHOPHOTO": ortho, "DEPTH_SOURCE": "stereo", "FRAME_SPACING": 8.0,
        "RADIUS": 40, "OUTPUT_CLASSES": str(tmp_path / "c.tif"), "OUTPUT_ELEVATION": str(tmp_path / "e.tif"),
        "OUTPUT_POLYGONS": str(tmp_path / "poly.shp")})
    assert res["OUTPUT_POLYGONS"].endswith(".shp")
    _check_outputs(res["OUTPUT_CLASSES"], res["OUTPUT_ELEVATION"], res["OUTPUT_POLYGONS"], ortho)


def _one_image(root):
    truth = json.loads((root / "world" / "truth.json").read_text())
    f = truth["frames_stereo"][10]
    from pyproj import Transformer
    lon, lat = Transformer.from_crs(truth["crs_epsg"], 4326, always_xy=True).transform(f["x"], f["y"])
    return str(root / "recording" / "stereo" / "left" / "000010.png"), lat, lon, f["heading_deg"]


def test_one_image_through_qgis_process(session, tmp_path):
    root, _ = session
    image, lat, lon, heading = _one_image(root)
    rc, data, log = qgis_process_json(
        "run", "street2gis:street_to_gis", "--", f"INPUT={image}", f"ORTHOPHOTO={root / 'world' / 'orthophoto.tif'}",
        f"LATITUDE={lat}", f"LONGITUDE={lon}", f"HEADING={heading}", "RADIUS=30",
        f"OUTPUT_CLASSES={tmp_path / 'c.tif'}", f"OUTPUT_ELEVATION={tmp_path / 'e.tif'}",
        f"OUTPUT_POLYGONS={tmp_path / 'p.shp'}")
    assert rc == 0, log[-3000:]
    assert data["results"]["FRAMES"] == 1
    _check_outputs(str(tmp_path / "c.tif"), str(tmp_path / "e.tif"), str(tmp_path / "p.shp"),
                   str(root / "world" / "orthophoto.tif"))


def _run_one(root, tmp_path, ortho, **over):
    image, lat, lon, heading = _one_image(root)
    params = {"INPUT": image, "ORTHOPHOTO": ortho, "LATITUDE": lat, "LONGITUDE": lon, "HEADING": heading,
              "RADIUS": 25, "OUTPUT_CLASSES": str(tmp_path / "c.tif"), "OUTPUT_ELEVATION": str(tmp_path / "e.tif"),
              "OUTPUT_POLYGONS": str(tmp_path / "p.gpkg")}
    params.update(over)
    return run_processing("street2gis:street_to_gis", params)


def test_bad_input(app, session, tmp_path):
    import rasterio
    from qgis.core import QgsProcessingException
    root, gpkg = session
    ortho = str(root / "world" / "orthophoto.tif")
    # LiDAR depth needs the session's LiDAR-camera calibration
    with pytest.raises(QgsProcessingException, match="Calibrate LiDAR to camera"):
        run_processing("street2gis:street_to_gis", {
            "INPUT": str(gpkg), "ORTHOPHOTO": ortho, "DEPTH_SOURCE": "lidar",
            "OUTPUT_CLASSES": str(tmp_path / "c.tif"), "OUTPUT_ELEVATION": str(tmp_path / "e.tif"),
            "OUTPUT_POLYGONS": str(tmp_path / "p.gpkg")})
    # a frame outside the orthophoto
    with pytest.raises(QgsProcessingException, match="No frame lies on the orthophoto"):
        _run_one(root, tmp_path, ortho, LATITUDE=59.0, LONGITUDE=25.0)
    # an orthophoto without a CRS
    with rasterio.open(ortho) as src:
        profile = src.profile
        data = src.read()
        profile.pop("crs", None)
        profile.update(transform=rasterio.Affine.identity(), tiled=False)
        profile.pop("blockxsize", None)
        profile.pop("blockysize", None)
    nocrs = tmp_path / "nocrs.tif"
    with rasterio.open(nocrs, "w", **profile) as dst:
        dst.write(data)
    with pytest.raises(QgsProcessingException, match="no CRS"):
        _run_one(root, tmp_path, str(nocrs))
    # an empty result: the orthophoto has only nodata where the frame is
    empty = tmp_path / "zero_ortho.tif"
    with rasterio.open(ortho) as src:
        p = src.profile
        p.update(nodata=0)
        with rasterio.open(empty, "w", **p) as dst:
            dst.write(np.zeros((3, src.height, src.width), np.uint8))
    with pytest.raises(QgsProcessingException, match="nothing was mapped"):
        _run_one(root, tmp_path, str(empty))
    assert not any(n.endswith((".tif", ".gpkg", ".shp")) and n.startswith(("c", "e", "p", ".")) for n in os.listdir(tmp_path)), \
        os.listdir(tmp_path)


def test_orthophoto_in_degrees_is_reprojected(app, session, tmp_path):
    import rasterio
    from rasterio.warp import Resampling, calculate_default_transform, reproject
    root, _ = session
    ortho = str(root / "world" / "orthophoto.tif")
    geo = tmp_path / "ortho4326.tif"
    with rasterio.open(ortho) as src:
        transform, w, h = calculate_default_transform(src.crs, "EPSG:4326", src.width, src.height, *src.bounds)
        p = src.profile
        p.update(crs="EPSG:4326", transform=transform, width=w, height=h, nodata=0)
        with rasterio.open(geo, "w", **p) as dst:
            for b in (1, 2, 3):
                reproject(rasterio.band(src, b), rasterio.band(dst, b), resampling=Resampling.bilinear)
    res = _run_one(root, tmp_path, str(geo))
    with rasterio.open(res["OUTPUT_CLASSES"]) as c:
        assert c.crs.to_epsg() == 32635
        assert set(np.unique(c.read(1)).tolist()) - {255}


def test_memory_budget_gives_the_same_map(session, tmp_path):
    """Accumulators memory-mapped beyond the budget: same result as in RAM."""
    import rasterio
    from street2gis.algorithms.street2gis.frames import frames_from_session
    from street2gis.algorithms.street2gis.pipeline import street_to_gis
    root, gpkg = session
    frames = frames_from_session(str(gpkg))
    ortho = str(root / "world" / "orthophoto.tif")
    maps = []
    for mb in (512, 0.1):
        r = street_to_gis(frames, ortho, str(tmp_path / f"c{mb}.tif"), None, None, radius_m=30,
                          memory_mb=mb, frame_spacing_m=10.0)
        assert r.mapped_memory == (mb < 1)
        with rasterio.open(r.classes) as c:
            maps.append(c.read(1))
    assert np.array_equal(maps[0], maps[1])
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]


def test_a_frames_layer_uri_picks_its_stream(app, session, tmp_path):
    """INPUT given as session.gpkg|layername=frames_camera maps the camera's
    frames, not the stereo stream the bare session defaults to."""
    import shutil
    from street2gis.algorithms.progress import UserError
    from street2gis.algorithms.street2gis.frames import frames_from_session
    from street2gis.algorithms.sync import sync_streams
    root, session_gpkg = session
    gpkg = tmp_path / "synced.gpkg"      # the camera's frames are placed once its clock is synced
    shutil.copyfile(session_gpkg, gpkg)
    sync_streams(str(gpkg))
    camera = frames_from_session(str(gpkg), stream="camera")
    stereo = frames_from_session(str(gpkg))
    assert camera and all("camera" in f.image for f in camera)
    assert all("stereo" in f.image for f in stereo)
    with pytest.raises(UserError, match="frames_nothing"):
        frames_from_session(str(gpkg), stream="nothing")
    from qgis.core import QgsProcessingException

    def run(layer):
        return run_processing("street2gis:street_to_gis", {
            "INPUT": f"{gpkg}|layername={layer}", "ORTHOPHOTO": str(root / "world" / "orthophoto.tif"),
            "RADIUS": 30, "FRAME_SPACING": 10, "OUTPUT_CLASSES": str(tmp_path / "c.tif"),
            "OUTPUT_ELEVATION": str(tmp_path / "e.tif"), "OUTPUT_POLYGONS": str(tmp_path / "p.gpkg")})
    assert run("frames_camera")["FRAMES"] > 0
    with pytest.raises(QgsProcessingException, match="frames_nothing"):   # the URI's layer reaches the core
        run("frames_nothing")


def test_stereo_and_lidar_depth_on_a_calibrated_session(app, session, tmp_path):
    """calibrate_lidar_camera stores its result in the session's calibration layer;
    street_to_gis then maps the same session with LiDAR depth (through that
    calibration) and with stereo depth, both close to the world's classes."""
    import shutil
    from street2gis.algorithms import session as S
    from street2gis.algorithms.calibration import rotation_error_deg
    from street2gis.algorithms.gis.metrics import class_scores
    from street2gis.algorithms.simulation.street2gis_evaluation import reference_on_grid
    root, session_gpkg = session
    gpkg = tmp_path / "calibrated.gpkg"
    shutil.copyfile(session_gpkg, gpkg)
    assert not [r for r in S.read_calibration(gpkg) if r["name"] == "lidar_to_camera"]
    cal = run_processing("street2gis:calibrate_lidar_camera", {"SESSION": str(gpkg),
                                                               "OUTPUT": str(tmp_path / "ext.json")})
    assert cal["RMS_PX"] <= 0.5
    rows = [r for r in S.read_calibration(gpkg) if r["name"] == "lidar_to_camera"]
    assert len(rows) == 1 and rows[0]["kind"] == "extrinsics"
    truth = json.loads((root / "world" / "truth.json").read_text())["extrinsics"]["lidar_to_camera"]
    assert rotation_error_deg(np.array(rows[0]["value"]["R"]), np.array(truth["R"])) <= 0.2
    assert np.linalg.norm(np.array(rows[0]["value"]["t"]) - np.array(truth["t"])) <= 0.01
    ortho = str(root / "world" / "orthophoto.tif")
    macro = {}
    for source in ("lidar", "stereo"):
        out = tmp_path / source
        res = run_processing("street2gis:street_to_gis", {
            "INPUT": str(gpkg), "ORTHOPHOTO": ortho, "DEPTH_SOURCE": source, "FRAME_SPACING": 8.0,
            "RADIUS": 40, "OUTPUT_CLASSES": str(out / "c.tif"), "OUTPUT_ELEVATION": str(out / "e.tif"),
            "OUTPUT_POLYGONS": str(out / "p.gpkg"), "OUTPUT_SIDEWALK_NETWORK": str(out / "network.gpkg")})
        assert res["FRAMES"] >= 3
        _check_outputs(res["OUTPUT_CLASSES"], res["OUTPUT_ELEVATION"], res["OUTPUT_POLYGONS"], ortho)
        pred, ref, _ = reference_on_grid(str(root / "world" / "classes.tif"), res["OUTPUT_CLASSES"])
        macro[source] = class_scores(pred, ref, (1, 2, 3, 4))["macro_f1"]
        from osgeo import ogr
        ds = ogr.Open(res["OUTPUT_SIDEWALK_NETWORK"])
        assert ds.GetLayer(0).GetFeatureCount() > 0
        ds = None
    assert macro["lidar"] > 0.8 and macro["stereo"] > 0.8, macro
    # a session without the calibration: the message says what to run
    with pytest.raises(Exception, match="Calibrate LiDAR to camera"):
        from street2gis.algorithms.street2gis.frames import frames_from_session
        frames_from_session(str(session_gpkg), depth_source="lidar")
