"""Worlds on real layouts: the Helsinki OpenStreetMap extract, a municipal
GeoPackage in Web Mercator, user routes, and the bad layouts refused."""
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rasterio
from osgeo import gdal, ogr, osr
from pyproj import Transformer
from shapely import wkb
from shapely.errors import WKBReadingError
from shapely.geometry import LineString, box
from shapely.ops import transform

from street2gis.algorithms.classes import CLASS_CODES
from street2gis.algorithms.progress import Progress, UserError
from street2gis.algorithms.simulation.layout_derive import true_area
from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
from street2gis.algorithms.simulation.route import plan_route
from street2gis.algorithms.simulation.trajectory import simulate_motion
from street2gis.algorithms.simulation.world import layout_world, read_layout

from .conftest import ROOT, qgis_process_json

HELSINKI = ROOT / "data" / "layouts" / "helsinki-centre.osm.pbf"
WALKABLE = (CLASS_CODES["sidewalk"], CLASS_CODES["crosswalk"])
# Light rates (as tests/sim_cache.py keeps them small): the layout is under test, not the sensors.
LIGHT = dict(seed=4, route_length_m=80.0, direction="clockwise", stereo_fps=1.0, camera_fps=1.0,
             lidar_hz=0.5, imu_hz=50.0, gnss_hz=5.0)
RUN = """
import json, resource, sys, time
sys.path.insert(0, {pkg!r})
from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
t = time.perf_counter()
simulate_recording({out!r}, SimulationOptions(layout={layout!r}, **json.loads({options!r})))
print(json.dumps(dict(seconds=time.perf_counter() - t,
                      peak_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)))
"""


def _digests(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file() and p.suffix != ".gpkg"}


@pytest.fixture(scope="module")
def helsinki(tmp_path_factory):
    """The Helsinki extract, default extent, recorded in a process of its own (its peak memory)."""
    out = tmp_path_factory.mktemp("helsinki")
    code = RUN.format(pkg=str(ROOT / ".build" / "pkg"), out=str(out),
                      layout=str(HELSINKI), options=json.dumps(LIGHT))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return out, json.loads(done.stdout.strip().splitlines()[-1])


def _osm_buildings(bounds, epsg):
    """The extract's buildings clipped to ``bounds`` (EPSG:epsg), read independently."""
    to_utm = Transformer.from_crs(4326, epsg, always_xy=True)
    frame = box(*bounds)
    gdal.PushErrorHandler("CPLQuietErrorHandler")
    ds = ogr.Open(str(HELSINKI))
    out = []
    for f in ds.GetLayerByName("multipolygons"):
        if f.GetField("building") in (None, "no") or f.GetGeometryRef() is None:
            continue
        try:
            g = wkb.loads(bytes(f.GetGeometryRef().ExportToWkb()))
        except WKBReadingError:       # a ring cut by the extract, as the reader skips it
            continue
        g = transform(lambda x, y, z=None: to_utm.transform(x, y), g)
        g = g if g.is_valid else g.buffer(0)
        clipped = g.intersection(frame)
        if clipped.area > 0.05:
            out.append(clipped)
    gdal.PopErrorHandler()
    return out


def test_helsinki_built_rendered_recorded_within_memory(helsinki):
    out, run = helsinki
    assert (out / "recording" / "recording.json").is_file() and (out / "world" / "orthophoto.tif").is_file()
    stereo = list((out / "recording" / "stereo" / "left").glob("*.png"))
    assert len(stereo) >= 10
    assert run["peak_bytes"] <= 6 * 1024 ** 3, run


def test_helsinki_buildings_match_osm(helsinki):
    out, _ = helsinki
    with rasterio.open(out / "world" / "classes.tif") as src:
        bounds, epsg = tuple(src.bounds), src.crs.to_epsg()
    expected = _osm_buildings(bounds, epsg)
    ds = ogr.Open(str(out / "world" / "reference.gpkg"))
    got = [wkb.loads(bytes(f.GetGeometryRef().ExportToWkb())) for f in ds.GetLayerByName("building")]
    assert len(expected) > 50
    assert abs(len(got) - len(expected)) <= 0.02 * len(expected)
    area_got, area_expected = sum(g.area for g in got), sum(g.area for g in expected)
    assert abs(area_got - area_expected) <= 0.02 * area_expected


def test_helsinki_trajectory_on_walkable_cells(helsinki):
    out, _ = helsinki
    truth = json.loads((out / "world" / "truth.json").read_text())
    with rasterio.open(out / "world" / "classes.tif") as src:
        classes = src.read(1)
        rows, cols = rasterio.transform.rowcol(src.transform, truth["trajectory"]["x"], truth["trajectory"]["y"])
    on = np.isin(classes[np.asarray(rows), np.asarray(cols)], WALKABLE)
    assert on.mean() >= 0.95


def test_same_seed_same_layout_same_bytes(tmp_path):
    # A 250 m part of the extract (EXTENT in its UTM zone) keeps the two runs short.
    options = dict(LIGHT, route_length_m=60.0, extent=(385820.0, 6672180.0, 386070.0, 6672430.0, "EPSG:32635"))
    for run in ("a", "b"):
        simulate_recording(tmp_path / run, SimulationOptions(layout=str(HELSINKI), **options))
    for sub in ("recording", "world"):
        a, b = _digests(tmp_path / "a" / sub), _digests(tmp_path / "b" / sub)
        assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    truth = json.loads((tmp_path / "a" / "world" / "truth.json").read_text())
    assert truth["options"]["layout"] == str(HELSINKI) and truth["crs_epsg"] == 32635


def test_helsinki_planned_loop_of_route_length_stays_walkable():
    layout = read_layout(HELSINKI, seed=2)
    world = layout_world(layout, seed=2)
    route = plan_route(world=world, walkways=layout.walkways, route_path="", length_m=600.0,
                       direction="clockwise")
    sweep = np.hypot(*np.diff(route, axis=0).T).sum()
    assert 400.0 <= sweep <= 800.0
    traj = simulate_motion(route)
    t = np.arange(0.0, traj.duration, 0.1)
    state = traj.at(t)
    r, c = world.to_cell(state["x"], state["y"])
    on = np.isin(world.ground_class[r.astype(int), c.astype(int)], WALKABLE)
    assert on.mean() >= 0.95


# ------------------------------------------------------------ municipal GeoPackage in Web Mercator
TARTU_UTM = (32635, 385500.0, 6471000.0)   # EPSG, a south-west corner in metres


def _write_gpkg(path, layers, epsg=3857):
    """{name: [(shapely geometry in UTM 35N, attrs)]} -> a GeoPackage in EPSG:epsg."""
    to = Transformer.from_crs(TARTU_UTM[0], epsg, always_xy=True)
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(epsg)
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(path))
    for name, rows in layers.items():
        kind = ogr.wkbLineString if rows and rows[0][0].geom_type == "LineString" else ogr.wkbPolygon
        layer = ds.CreateLayer(name, srs, kind)
        for field in sorted({k for _, a in rows for k in a}):
            layer.CreateField(ogr.FieldDefn(field, ogr.OFTReal))
        for geom, attrs in rows:
            f = ogr.Feature(layer.GetLayerDefn())
            f.SetGeometry(ogr.CreateGeometryFromWkb(transform(lambda x, y, z=None: to.transform(x, y), geom).wkb))
            for k, v in attrs.items():
                f.SetField(k, v)
            layer.CreateFeature(f)
    ds = None
    return path


def _town():
    """A 3 x 3 street grid of 200 m, 8 m roads, one building per block (UTM metres)."""
    _, x0, y0 = TARTU_UTM
    roads = [(LineString([(x0 + i * 100, y0), (x0 + i * 100, y0 + 200)]), {"width": 8.0}) for i in range(3)]
    roads += [(LineString([(x0, y0 + j * 100), (x0 + 200, y0 + j * 100)]), {"width": 8.0}) for j in range(3)]
    buildings = [(box(x0 + i * 100 + 20, y0 + j * 100 + 25, x0 + i * 100 + 70 + 5 * i, y0 + j * 100 + 60),
                  {"height": 12.0} if i else {}) for i in range(2) for j in range(2)]
    return {"roads": roads, "buildings": buildings}


def test_gpkg_in_web_mercator_with_roads_and_buildings_only(tmp_path):
    town = _town()
    path = _write_gpkg(tmp_path / "town.gpkg", town)
    logs = []
    layout = read_layout(path, seed=3, progress=Progress(on_log=logs.append))
    assert layout.crs_epsg == 32635
    world = layout_world(layout, seed=3)
    assert world.features["sidewalk"] and world.features["crosswalk"]
    assert any("derived" in m.lower() for m in logs) and any("Seeded heights" in m for m in logs)
    got = sorted(g.area for g, _ in world.features["building"])
    # True areas from the Web Mercator geometry (measured in its UTM zone), not the inflated 3857 area.
    to_3857 = Transformer.from_crs(32635, 3857, always_xy=True)
    mercator = [transform(lambda x, y, z=None: to_3857.transform(x, y), g) for g, _ in town["buildings"]]
    true = sorted(true_area(g, "EPSG:3857") for g in mercator)
    assert min(m.area for m in mercator) > 3.0 * max(true)      # the layer's own areas are inflated
    assert len(got) == len(true)
    assert all(abs(a - b) <= 0.02 * b for a, b in zip(got, true))
    cells = (world.ground_class == CLASS_CODES["building"]).sum() * world.cell ** 2
    assert abs(cells - sum(true)) <= 0.02 * sum(true)
    route = plan_route(world=world, walkways=layout.walkways, route_path="", length_m=300.0,
                       direction="clockwise")
    r, c = world.to_cell(route[:, 0], route[:, 1])
    assert np.isin(world.ground_class[r.astype(int), c.astype(int)], WALKABLE).mean() >= 0.95


def test_user_route_line_is_ridden(tmp_path):
    path = _write_gpkg(tmp_path / "town.gpkg", _town())
    layout = read_layout(path, seed=3)
    world = layout_world(layout, seed=3)
    _, x0, y0 = TARTU_UTM
    line = LineString([(x0 + 10, y0 + 5.5), (x0 + 90, y0 + 5.5), (x0 + 94.5, y0 + 50)])
    route_file = _write_gpkg(tmp_path / "route.gpkg", {"route": [(line, {})]}, epsg=4326)
    both = plan_route(world=world, walkways=layout.walkways, route_path=str(route_file), length_m=50.0,
                      direction="both")
    assert np.allclose(both[0], line.coords[0], atol=0.01) and np.allclose(both[-1], line.coords[0], atol=0.01)
    assert np.allclose(both[2], line.coords[2], atol=0.01)


# ------------------------------------------------------------ bad layouts
def _refused(tmp_path, match, **options):
    out = tmp_path / "out"
    with pytest.raises(UserError, match=match):
        simulate_recording(out, SimulationOptions(**options))
    assert not out.exists()


def test_empty_layout_files_refused(tmp_path):
    for name in ("empty.osm.pbf", "empty.gpkg"):
        (tmp_path / name).write_bytes(b"")
        _refused(tmp_path, "is empty", layout=str(tmp_path / name))


def test_unreadable_layout_files_refused(tmp_path):
    for name in ("broken.osm.pbf", "broken.gpkg"):
        (tmp_path / name).write_bytes(b"this is not map data\n" * 10)
        _refused(tmp_path, "GDAL cannot open", layout=str(tmp_path / name))
    (tmp_path / "roads.csv").write_text("x,y\n")
    _refused(tmp_path, "neither an OpenStreetMap", layout=str(tmp_path / "roads.csv"))


def test_layout_without_roads_refused(tmp_path):
    path = _write_gpkg(tmp_path / "no_roads.gpkg", {"buildings": _town()["buildings"]})
    _refused(tmp_path, "no 'roads' layer", layout=str(path))


def test_extent_missing_the_layout_refused(tmp_path):
    _refused(tmp_path, "misses", layout=str(HELSINKI), extent=(26.70, 58.37, 26.73, 58.39, "EPSG:4326"))


def test_extent_too_large_for_memory_refused(tmp_path):
    path = _write_gpkg(tmp_path / "big.gpkg", {"roads": [(LineString([(380000, 6460000), (400000, 6480000)]),
                                                        {})]})
    _refused(tmp_path, "budget", layout=str(path), extent=(380000.0, 6460000.0, 400000.0, 6480000.0, "EPSG:32635"))


def test_processing_rides_a_municipal_layout_extent(tmp_path):
    """LAYOUT and EXTENT through qgis_process: the world covers the extent, in the layout's UTM zone."""
    path = _write_gpkg(tmp_path / "town.gpkg", _town())
    out = tmp_path / "out"
    _, x0, y0 = TARTU_UTM
    rc, data, log = qgis_process_json(
        "run", "street2gis:simulate_recording", "--", f"OUTPUT={out}", "SEED=2", "ROUTE_LENGTH=40",
        "DIRECTION=clockwise", f"LAYOUT={path}", f"EXTENT={x0 + 20},{x0 + 180},{y0 + 20},{y0 + 180} [EPSG:32635]")
    assert rc == 0, log
    with rasterio.open(out / "world" / "classes.tif") as src:
        assert src.crs.to_epsg() == 32635
        assert tuple(round(v) for v in src.bounds) == (x0 + 20, y0 + 20, x0 + 180, y0 + 180)
