"""The irregular procedural city (layout_irregular.py): curved and diagonal
streets, T-junctions and dead ends, sidewalks of varying width on both, one
or no side, some behind a verge or a parking lane; built, rendered, ridden;
the grid city unchanged."""
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
from shapely.ops import unary_union

from street2gis.algorithms.classes import CLASS_CODES
from street2gis.algorithms.simulation.layout_irregular import WORLD_SIZE
from street2gis.algorithms.simulation.layout_procedural import procedural_layout
from street2gis.algorithms.simulation.orthophoto import orthophoto
from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
from street2gis.algorithms.simulation.shapes import polygon_parts
from street2gis.algorithms.simulation.world import generate_world

from .conftest import qgis_process_json

SEED = 3
WALKABLE = (CLASS_CODES["sidewalk"], CLASS_CODES["crosswalk"])
STREET_KINDS = ("segment", "street", "turning_head")
# Light rates: the city is under test, not the sensors.
LIGHT = dict(seed=SEED, route_length_m=150.0, direction="clockwise", stereo_fps=1.0, camera_fps=1.0,
             lidar_hz=0.5, imu_hz=50.0, gnss_hz=5.0, irregular=True)
# generate_world(1) of the grid city before the irregular one existed (rasters, landmarks, trees, features, loops).
GRID_SEED1_DIGEST = "a1a67f7846403fde5659c37e074fa0554a7f3b358515c1e7687abf3a8840d682"


@pytest.fixture(scope="module")
def layout():
    return procedural_layout(SEED, irregular=True)


@pytest.fixture(scope="module")
def world():
    return generate_world(SEED, irregular=True)


@pytest.fixture(scope="module")
def rides(tmp_path_factory):
    """Two recordings of the same seed and options."""
    out = tmp_path_factory.mktemp("irregular")
    for run in ("a", "b"):
        simulate_recording(out / run, SimulationOptions(**LIGHT))
    return out


def _roads(layout, kinds):
    return [f for f in layout.features["road"] if f.attributes.get("kind") in kinds]


def _digests(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file() and p.suffix != ".gpkg"}


def test_built_and_rendered(world):
    assert world.shape == (int(WORLD_SIZE[1] / world.cell), int(WORLD_SIZE[0] / world.cell))
    shares = np.bincount(world.ground_class.ravel(), minlength=6) / world.ground_class.size
    for name in ("road", "sidewalk", "building", "vegetation", "crosswalk"):
        assert shares[CLASS_CODES[name]] > 0.002, (name, shares)
    assert len(world.landmarks) >= 15 and len(world.trees) >= 30 and world.loops
    image = orthophoto(world, "summer")
    assert image.shape == world.shape + (3,) and image.std() > 10


def test_streets_not_all_axis_aligned(layout):
    """Curb length by direction: a share of it runs at angles other than 0/90 degrees."""
    total = off_axis = 0.0
    for f in _roads(layout, ("segment", "street")):
        for part in polygon_parts(f.geometry):
            xy = np.asarray(part.exterior.coords)
            d = np.diff(xy, axis=0)
            length = np.hypot(d[:, 0], d[:, 1])
            angle = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 90.0
            off = (angle > 5.0) & (angle < 85.0)
            total += length.sum()
            off_axis += length[off].sum()
    assert off_axis / total >= 0.2, off_axis / total


def _legs(layout, square):
    """The roads leaving a junction square: the parts of the street
    carriageways (crosswalks included) in a ring around it."""
    streets = unary_union([f.geometry for f in _roads(layout, STREET_KINDS)]
                          + [f.geometry for f in layout.features["crosswalk"]])
    ring = square.buffer(4.0).difference(square.buffer(1.0))
    return len([p for p in polygon_parts(streets.intersection(ring)) if p.area >= 1.0])


def test_t_junctions_and_dead_ends(layout):
    squares = _roads(layout, ("intersection",))
    legs = [_legs(layout, f.geometry) for f in squares]
    assert 3 in legs and 4 in legs, legs
    assert [f.attributes["legs"] for f in squares] == legs
    heads = _roads(layout, ("turning_head",))
    assert heads
    others = [f for f in _roads(layout, STREET_KINDS + ("intersection",))]
    for head in heads:
        # A dead end: the turning head touches its own street's road and nothing else.
        touching = {f.attributes["name"] for f in others if f is not head and f.geometry.distance(head.geometry) < 0.5}
        assert touching == {head.attributes["name"]}


def test_sidewalks_vary_and_some_sides_have_none(layout):
    sidewalks = [f for f in layout.features["sidewalk"] if f.attributes.get("side")]
    widths = sorted({f.attributes["width"] for f in sidewalks})
    assert len(widths) >= 5 and widths[-1] - widths[0] >= 1.5, widths
    # Measured, not only declared: a strip's area over its length (half its perimeter).
    for f in sidewalks:
        g = f.geometry
        if g.geom_type == "Polygon" and g.length > 60.0:
            assert abs(2 * g.area / g.length - f.attributes["width"]) < 0.35, f.attributes
    sides = {}
    for f in sidewalks:
        sides.setdefault(f.attributes["name"], set()).add(f.attributes["side"])
    names = {f.attributes["name"] for f in _roads(layout, ("segment", "street"))}
    counts = [len(sides.get(n, ())) for n in sorted(names)]
    assert 2 in counts and 1 in counts and 0 in counts, counts
    # A street without sidewalks has none along it, away from the junctions.
    bare = [n for n in names if not sides.get(n)]
    junctions = unary_union([f.geometry for f in _roads(layout, ("intersection",))]).buffer(20.0)
    walk = unary_union([f.geometry for f in layout.features["sidewalk"]])
    for n in bare:
        road = unary_union([f.geometry for f in layout.features["road"] if f.attributes.get("name") == n])
        assert road.buffer(4.0).difference(junctions).intersection(walk).area < 1.0


def test_verges_and_parking_lanes_between_road_and_sidewalk(layout):
    verges = [f.geometry for f in layout.features["vegetation"] if f.attributes.get("kind") == "verge"]
    parking = [f.geometry for f in _roads(layout, ("parking",))]
    assert sum(g.area for g in verges) > 100.0 and sum(g.area for g in parking) > 100.0
    carriageway = unary_union([f.geometry for f in _roads(layout, ("segment", "street"))])
    behind = [f for f in layout.features["sidewalk"] if f.attributes.get("side")
              and any(f.geometry.distance(g) < 0.05 for g in verges + parking)
              and f.geometry.distance(carriageway) > 1.4]
    assert behind


def test_a_recording_rides_it_on_sidewalks_and_crosswalks(rides):
    out = rides / "a"
    assert len(list((out / "recording" / "stereo" / "left").glob("*.png"))) >= 10
    truth = json.loads((out / "world" / "truth.json").read_text())
    assert truth["options"]["irregular"] is True
    with rasterio.open(out / "world" / "classes.tif") as src:
        classes = src.read(1)
        assert src.width == WORLD_SIZE[0] / 0.25
        rows, cols = rasterio.transform.rowcol(src.transform, truth["trajectory"]["x"], truth["trajectory"]["y"])
    on = np.isin(classes[np.asarray(rows), np.asarray(cols)], WALKABLE)
    assert on.mean() >= 0.95, on.mean()
    x, y = np.asarray(truth["trajectory"]["x"]), np.asarray(truth["trajectory"]["y"])
    assert np.hypot(np.diff(x), np.diff(y)).sum() >= 100.0


def test_same_seed_same_bytes(rides):
    for sub in ("recording", "world"):
        a, b = _digests(rides / "a" / sub), _digests(rides / "b" / sub)
        assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    one, two = procedural_layout(SEED, irregular=True), procedural_layout(SEED, irregular=True)
    assert [f.geometry.wkb for fs in one.features.values() for f in fs] == \
        [f.geometry.wkb for fs in two.features.values() for f in fs]


def test_grid_city_unchanged():
    world = generate_world(1)
    h = hashlib.sha256()
    for a in (world.ground_class, world.ground_height, world.object_id, world.landmark_id, world.overhang_top,
              world.overhang_bottom, world.overhang_class):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr([(lm.name, lm.x, lm.y, lm.color) for lm in world.landmarks]).encode())
    h.update(repr([(t.x, t.y, t.crown_radius) for t in world.trees]).encode())
    h.update(b"".join(lp.tobytes() for lp in world.loops))
    assert h.hexdigest() == GRID_SEED1_DIGEST
    assert generate_world(1, irregular=False).ground_class.tobytes() == world.ground_class.tobytes()


def test_city_parameter_in_processing():
    rc, data, log = qgis_process_json("help", "street2gis:simulate_recording")
    assert rc == 0, log
    city = data["parameters"]["CITY"]
    assert "irregular" in json.dumps(city) and "grid" in json.dumps(city), city


@pytest.mark.parametrize("seed", [1013, 1019])
def test_seeds_where_geos_gave_up_now_generate(seed):
    """The road union of these seeds once raised shapely's TopologicalError; the layout now
    retries that step on zero-buffered geometry, and the world has roads, sidewalks and buildings."""
    world = generate_world(seed, irregular=True)
    classes = set(np.unique(world.ground_class).tolist())
    assert {CLASS_CODES["road"], CLASS_CODES["sidewalk"]} <= classes
    assert (world.object_id > 0).any()
