"""Tests of the seeded simulated city, its orthophoto and its GIS files."""
import hashlib
import os

import numpy as np
import pytest
import rasterio
from rasterio import features as rfeatures
from shapely import wkb as shapely_wkb

from street2gis.algorithms.simulation.orthophoto import (cast_shadow, orthophoto, sun_angles,
                                                          surface_albedo)
from street2gis.algorithms.simulation.landmarks import LANDMARK_KINDS
from street2gis.algorithms.simulation.layout import LandmarkSite, Layout, LayoutFeature
from street2gis.algorithms.simulation.layout_procedural import N_LANDMARKS, procedural_layout
from street2gis.algorithms.simulation.painter import paint
from street2gis.algorithms.simulation.shapes import rect
from street2gis.algorithms.simulation.world import (choose_loop, generate_world,
                                                     loop_length)
from street2gis.algorithms.simulation.world_files import (POLYGON_LAYERS,
                                                           write_world)
from street2gis.algorithms.classes import CLASS_CODES, CLASS_COLORS
from street2gis.algorithms.simulation.world_model import Tree

ROAD, SIDEWALK, BUILDING, VEGETATION, CROSSWALK = 1, 2, 3, 4, 5
SEED = 7


@pytest.fixture(scope="module")
def world():
    return generate_world(SEED)


@pytest.fixture(scope="module")
def written(world, tmp_path_factory):
    folder = tmp_path_factory.mktemp("world_a")
    return write_world(world, str(folder), "summer")


@pytest.fixture(scope="module")
def ortho(world):
    return {s: orthophoto(world, s) for s in ("summer", "winter")}


def _gpkg_content(path):
    """{layer: [(attributes, geometry wkb)]}: what a GeoPackage holds, without
    its timestamps."""
    from osgeo import ogr
    ds = ogr.Open(path)
    out = {}
    for i in range(ds.GetLayerCount()):
        lyr = ds.GetLayerByIndex(i)
        rows = []
        for f in lyr:
            g = f.GetGeometryRef()
            rows.append((f.items(), bytes(g.ExportToWkb()) if g is not None else None))
        out[lyr.GetName()] = rows
    ds = None
    return out


def _arrays(w):
    return (w.ground_height, w.ground_class, w.overhang_bottom, w.overhang_top,
            w.overhang_class, w.object_id, w.landmark_id)



# ------------------------------------------------------------------ painter
def _hand_layout():
    """A 40 x 30 m street corner typed by hand, as a real-data source would give it."""
    x0, y0 = 659000.0, 6474000.0
    feats = {
        "road": [LayoutFeature(geometry=rect(x0, y0, x0 + 40, y0 + 8), attributes={"name": "Riia"})],
        "sidewalk": [LayoutFeature(geometry=rect(x0, y0 + 8, x0 + 40, y0 + 11))],
        "building": [LayoutFeature(geometry=rect(x0 + 5, y0 + 14, x0 + 25, y0 + 26),
                                   attributes={"height": 12.0, "osm_id": 987654})],
        "vegetation": [LayoutFeature(geometry=rect(x0 + 28, y0 + 11, x0 + 40, y0 + 30))],
    }
    return Layout(crs_epsg=3301, extent=(x0, y0, x0 + 40, y0 + 30), features=feats,
                  trees=[Tree(x=x0 + 34, y=y0 + 20, crown_radius=3.0, crown_bottom=3.0, crown_top=8.0)],
                  landmarks=[LandmarkSite(kind="statue", x=x0 + 15, y=y0 + 12.5, name="town_statue")])


def test_painter_paints_any_layout():
    layout = _hand_layout()
    w = paint(layout=layout, seed=3, cell=0.25)
    assert w.shape == (120, 160) and w.crs_epsg == 3301 and w.loops == []
    assert (w.origin_x, w.origin_y) == (659000.0, 6474030.0)

    def at(dx, dy):
        r, c = w.to_cell(659000.0 + dx, 6474000.0 + dy)
        return int(r), int(c)

    assert w.ground_class[at(20, 4)] == ROAD and w.ground_height[at(20, 4)] == 0.0
    assert w.ground_class[at(35, 9.5)] == SIDEWALK and np.isclose(w.ground_height[at(35, 9.5)], 0.15)
    # A building without a roof: flat, 12 m rim around a deck 0.35 m lower, object id 1000.
    assert w.ground_class[at(10, 20)] == BUILDING and w.object_id[at(10, 20)] == 1000
    assert np.isclose(w.ground_height[at(10, 20)], 12.0 - 0.35)
    assert np.isclose(w.ground_height[at(5.1, 20)], 12.0)
    (_, attrs), = w.features["building"]
    assert attrs["id"] == 1000 and attrs["osm_id"] == 987654
    assert [a["id"] for _, a in w.features["road"]] == [1]
    # The tree's crown hangs over the grass; the landmark keeps its name.
    assert w.overhang_class[at(34, 22)] == VEGETATION and w.overhang_top[at(34, 22)] > 5.0
    (lm,) = w.landmarks
    assert lm.name == "town_statue" and lm.id == 1 and lm.kind == "statue"
    assert w.landmark_id[at(15, 12.5)] == 1 and w.ground_class[at(15, 12.5)] == 0
    assert paint(layout=layout, seed=3, cell=0.25).landmarks == w.landmarks


def test_landmark_kinds_table():
    layout = procedural_layout(seed=SEED)
    assert {s.kind for s in layout.landmarks} <= set(LANDMARK_KINDS)
    layout = _hand_layout()
    layout.landmarks = [LandmarkSite(kind="windmill", x=659010.0, y=6474012.0)]
    with pytest.raises(ValueError, match="windmill"):
        paint(layout=layout, seed=3)


# ------------------------------------------------------------------ layout
def test_same_seed_same_world(world):
    again = generate_world(SEED)
    for a, b in zip(_arrays(world), _arrays(again)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert world.landmarks == again.landmarks
    assert world.trees == again.trees
    assert len(world.loops) == len(again.loops)
    assert all(np.array_equal(a, b) for a, b in zip(world.loops, again.loops))
    for name in POLYGON_LAYERS:
        fa, fb = world.features[name], again.features[name]
        assert [a for _, a in fa] == [a for _, a in fb]
        assert [g.wkb for g, _ in fa] == [g.wkb for g, _ in fb]


def test_other_seed_other_world(world):
    other = generate_world(SEED + 1)
    assert other.shape == world.shape
    assert np.mean(other.ground_class != world.ground_class) > 0.2
    assert [(l.x, l.y) for l in other.landmarks] != [(l.x, l.y) for l in world.landmarks]


def test_georeference(world):
    from pyproj import Transformer
    assert world.crs_epsg == 32635
    rows, cols = world.shape
    assert (rows, cols) == (1200, 1440) and world.cell == 0.25
    x, y = Transformer.from_crs(4326, 32635, always_xy=True).transform(26.72, 58.38)
    x0, y0, x1, y1 = world.bounds
    assert abs((x0 + x1) / 2 - x) < 1.0 and abs((y0 + y1) / 2 - y) < 1.0
    assert world.ground_height.dtype == np.float32 and world.object_id.dtype == np.uint16
    assert world.landmark_id.dtype == np.uint8 and world.ground_class.dtype == np.uint8


def test_all_classes_present(world):
    counts = np.bincount(world.ground_class.ravel(), minlength=6) / world.ground_class.size
    assert all(counts[c] > 0.005 for c in (1, 2, 3, 4, 5)), counts
    assert counts[0] < 0.1
    assert set(np.unique(world.ground_class)) <= {0, 1, 2, 3, 4, 5}


def test_heights_by_class(world):
    gc, gh = world.ground_class, world.ground_height
    assert np.allclose(gh[gc == ROAD], 0.0) and np.allclose(gh[gc == CROSSWALK], 0.0)
    assert np.allclose(gh[gc == SIDEWALK][np.isin(gh[gc == SIDEWALK], [0.15])], 0.15)
    assert np.mean(np.isclose(gh[gc == SIDEWALK], 0.15)) > 0.9
    b = gh[gc == BUILDING]
    assert b.min() >= 2.0 and b.max() <= 25.5


def _runs(line, value):
    """(start, stop) of runs of `value` in a 1-D array."""
    m = np.concatenate([[0], (line == value).astype(np.int8), [0]])
    d = np.diff(m)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def test_sidewalks_on_both_sides_of_roads(world):
    cls = world.ground_class
    lo, hi = int(6.5 / world.cell), int(9.5 / world.cell)
    checked = 0
    for grid in (cls, cls.T):             # rows cross NS roads, columns cross EW roads
        for line in grid[::3]:
            starts, stops = _runs(line, ROAD)
            for a, b in zip(starts, stops):
                if not (lo <= b - a <= hi) or a == 0 or b == line.size:
                    continue
                left, right = line[a - 1], line[b]
                if CROSSWALK in (left, right):
                    continue                  # a row through an intersection box
                assert left == SIDEWALK and right == SIDEWALK
                checked += 1
    assert checked > 500


def test_canopy_over_sidewalks_keeps_ground_class(world):
    canopy = (world.overhang_top > 0) & (world.overhang_class == VEGETATION)
    under = canopy & (world.ground_class == SIDEWALK)
    assert under.sum() * world.cell ** 2 > 200.0          # m² of shaded sidewalk
    ob, ot = world.overhang_bottom[canopy], world.overhang_top[canopy]
    assert ob.min() >= 2.4 and ot.max() <= 11.0 and np.all(ot > ob)
    # Overhangs always float above their ground column.
    has = world.overhang_top > 0
    assert np.all(world.overhang_bottom[has] >= world.ground_height[has] - 1e-4)
    assert 100 < len(world.trees)
    r = np.array([t.crown_radius for t in world.trees])
    assert r.min() >= 2.5 and r.max() <= 4.0


def test_buildings(world):
    feats = world.features["building"]
    ids = [a["id"] for _, a in feats]
    assert len(ids) == len(set(ids)) > 60 and min(ids) >= 1000
    present = set(np.unique(world.object_id)) - {0}
    assert present == set(ids)
    assert np.all(world.ground_class[world.object_id > 0] == BUILDING)
    hs = np.array([a["height"] for _, a in feats])
    assert hs.min() >= 6.0 and hs.max() <= 25.0 and hs.std() > 2.0
    # Courtyards: building blocks hold non-building cells inside.
    assert any(a.get("kind") == "courtyard" for _, a in world.features["vegetation"])


def test_landmarks(world):
    lms = world.landmarks
    assert 20 <= len(lms) <= 30 and len(lms) == N_LANDMARKS
    ids = [l.id for l in lms]
    assert ids == list(range(1, len(lms) + 1))
    assert len({l.name for l in lms}) == len(lms)
    assert len({tuple(l.color) for l in lms}) == len(lms)
    kinds = {l.kind for l in lms}
    for k in ("statue", "tower", "clock_tower", "kiosk", "fountain", "obelisk", "water_tower",
              "bus_shelter", "footbridge", "sign_board"):
        assert k in kinds
    counts = np.bincount(world.landmark_id.ravel(), minlength=len(lms) + 1)
    assert np.all(counts[1:] > 0) and counts.size == len(lms) + 1
    x0, y0, x1, y1 = world.bounds
    for l in lms:
        assert x0 < l.x < x1 and y0 < l.y < y1 and l.height > 2.0
        r, c = world.to_cell(l.x, l.y)
        win = world.landmark_id[int(r) - 8:int(r) + 9, int(c) - 8:int(c) + 9]
        assert (win == l.id).any(), l.name
    body = (world.landmark_id > 0) & (world.overhang_top <= 0) & (world.ground_height > 0.3)
    assert np.all(world.ground_class[body] == 0)
    # The footbridge spans a road through the overhang layer.
    fb = next(l for l in lms if l.kind == "footbridge")
    deck = (world.landmark_id == fb.id) & (world.overhang_top > 0)
    assert (world.ground_class[deck] == ROAD).sum() > 50


def test_loops(world):
    cls = world.ground_class
    assert len(world.loops) >= 20
    sidewalk = total = 0
    for lp in world.loops:
        assert lp.ndim == 2 and lp.shape[1] == 2 and lp.shape[0] >= 4
        assert np.hypot(*(lp[0] - lp[-1])) > 0.5          # not repeated
        x, y = lp[:, 0], lp[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0      # CCW
        closed = np.vstack([lp, lp[:1]])
        seg = np.diff(closed, axis=0)
        n = np.maximum((np.hypot(seg[:, 0], seg[:, 1]) / 0.5).astype(int), 1)
        pts = np.vstack([closed[i] + seg[i] * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))])
        r, c = world.to_cell(pts[:, 0], pts[:, 1])
        k = cls[r.astype(int), c.astype(int)]
        assert np.all(np.isin(k, (SIDEWALK, CROSSWALK)))
        assert np.mean(k == SIDEWALK) > 0.85
        sidewalk += int((k == SIDEWALK).sum())
        total += k.size
    assert sidewalk / total > 0.9
    lengths = np.array([loop_length(lp) for lp in world.loops])
    for target in (200.0, 600.0, 1000.0):
        got = loop_length(choose_loop(world, target))
        assert np.isclose(abs(got - target), np.min(np.abs(lengths - target)))


# ------------------------------------------------------------------ pictures
def test_albedo_and_orthophoto_shapes(world, ortho):
    g, o = surface_albedo(world, "summer")
    assert g.shape == o.shape == world.shape + (3,) and g.dtype == o.dtype == np.uint8
    for s in ("summer", "winter"):
        assert ortho[s].shape == world.shape + (3,) and ortho[s].dtype == np.uint8
    assert np.array_equal(ortho["summer"], orthophoto(world, "summer"))


def test_seasons_differ_on_vegetation(world, ortho):
    veg = (world.ground_class == VEGETATION) & (world.overhang_top <= 0)
    s = ortho["summer"][veg].astype(float)
    w = ortho["winter"][veg].astype(float)
    assert np.abs(s - w).mean() > 30
    # Summer grass is green; winter grass is snow (near grey, bright where lit).
    assert s[:, 1].mean() > s[:, 0].mean() + 15 and s[:, 1].mean() > s[:, 2].mean() + 15
    assert abs(w[:, 1].mean() - w[:, 0].mean()) < 15
    crown = (world.overhang_top > 0) & (world.overhang_class == VEGETATION)
    assert np.abs(ortho["summer"][crown].astype(float) - ortho["winter"][crown]).mean() > 20


def test_shadows_on_the_anti_sun_side(world, ortho):
    az, el = sun_angles(world, "summer")
    g, _ = surface_albedo(world, "summer")
    lum = ortho["summer"].astype(float).mean(axis=2) / np.maximum(g.astype(float).mean(axis=2), 1.0)
    dr, dc = np.cos(np.radians(az)), -np.sin(np.radians(az))   # shadow direction in (row, col)
    step = int(3.0 / world.cell)
    tall = np.isin(world.object_id, [a["id"] for _, a in world.features["building"] if a["height"] > 14])
    assert tall.sum() > 1000
    flat_ground = (world.ground_class != BUILDING) & (world.overhang_top <= 0) & (world.landmark_id == 0)

    def shifted(mask, sr, sc):
        return np.roll(np.roll(mask, int(round(sr)), axis=0), int(round(sc)), axis=1)

    shade_side = shifted(tall, dr * step, dc * step) & flat_ground
    sun_side = shifted(tall, -dr * step, -dc * step) & flat_ground
    assert shade_side.sum() > 200 and sun_side.sum() > 200
    assert lum[shade_side].mean() < 0.8 * lum[sun_side].mean()
    # Winter's low sun casts longer shadows.
    sw = cast_shadow(world.surface_height(), world.cell, *sun_angles(world, "winter"))
    ss = cast_shadow(world.surface_height(), world.cell, az, el)
    assert sw.mean() > 2 * ss.mean()


# ------------------------------------------------------------------ files
def test_rasters(world, written):
    tr = rasterio.transform.Affine.from_gdal(*world.transform)
    with rasterio.open(written["orthophoto"]) as ds:
        assert ds.count == 3 and ds.dtypes == ("uint8",) * 3
        assert ds.crs.to_epsg() == world.crs_epsg and ds.transform.almost_equals(tr)
        assert ds.overviews(1)
    with rasterio.open(written["classes"]) as ds:
        assert ds.count == 1 and ds.dtypes[0] == "uint8" and ds.nodata == 255
        assert ds.crs.to_epsg() == world.crs_epsg and ds.transform.almost_equals(tr)
        assert ds.overviews(1) and ds.colormap(1)[3][:3] == tuple(CLASS_COLORS[3])
        assert np.array_equal(ds.read(1), world.ground_class)
    with rasterio.open(written["heights"]) as ds:
        assert ds.dtypes[0] == "float32" and ds.nodata == -9999.0
        assert np.array_equal(ds.read(1), world.surface_height())
    for key in ("classes_style", "heights_style", "building_style", "landmarks_style"):
        assert os.path.exists(written[key])
    text = open(written["classes_style"], encoding="utf-8").read()
    assert 'type="paletted"' in text and 'label="crosswalk"' in text
    assert not [f for f in os.listdir(os.path.dirname(written["classes"])) if ".tmp" in f]


def test_geopackage(world, written):
    from osgeo import ogr
    ds = ogr.Open(written["reference"])
    for name in POLYGON_LAYERS:
        lyr = ds.GetLayerByName(name)
        assert lyr is not None and lyr.GetGeomType() == ogr.wkbMultiPolygon
        assert lyr.GetFeatureCount() == len(world.features[name])
        assert lyr.GetSpatialRef().GetAuthorityCode(None) == str(world.crs_epsg)
    lyr = ds.GetLayerByName("building")
    heights = {f["id"]: f["height"] for f in lyr}
    assert heights == {a["id"]: a["height"] for _, a in world.features["building"]}
    lm = ds.GetLayerByName("landmarks")
    assert lm.GetGeomType() == ogr.wkbPoint and lm.GetFeatureCount() == len(world.landmarks)
    assert {f["name"] for f in lm} == {l.name for l in world.landmarks}
    trees = ds.GetLayerByName("trees")
    assert trees.GetGeomType() == ogr.wkbPoint and trees.GetFeatureCount() == len(world.trees)
    assert {f.GetField("crown_radius") is not None for f in trees} == {True}
    assert ds.GetLayerByName("layer_styles").GetFeatureCount() == len(POLYGON_LAYERS) + 2
    ds = None


def test_reference_polygons_match_class_raster(written):
    from osgeo import ogr
    with rasterio.open(written["classes"]) as src:
        classes, tr, shape = src.read(1), src.transform, (src.height, src.width)
    ds = ogr.Open(written["reference"])
    for name in POLYGON_LAYERS:
        geoms = [shapely_wkb.loads(bytes(f.GetGeometryRef().ExportToWkb()))
                 for f in ds.GetLayerByName(name)]
        ref = rfeatures.rasterize(((g, 1) for g in geoms), out_shape=shape, transform=tr,
                                  fill=0, dtype="uint8").astype(bool)
        got = classes == CLASS_CODES[name]
        iou = (ref & got).sum() / max((ref | got).sum(), 1)
        assert iou > 0.95, (name, iou)
    ds = None


def test_written_files_reproducible(world, written, tmp_path):
    again = write_world(generate_world(SEED), str(tmp_path), "summer")
    assert set(again) == set(written)
    for key in written:
        if key == "reference":
            continue
        a = hashlib.sha256(open(written[key], "rb").read()).hexdigest()
        b = hashlib.sha256(open(again[key], "rb").read()).hexdigest()
        assert a == b, key
    assert _gpkg_content(written["reference"]) == _gpkg_content(again["reference"])
