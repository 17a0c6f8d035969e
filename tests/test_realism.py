"""Realism knobs of the simulated world: traffic and people, the outdated
orthophoto (its changes layer), camera effects and the wide camera's lens."""
import hashlib
import math
from dataclasses import asdict

import cv2
import numpy as np
import pytest
from rasterio import features as rfeatures
from rasterio.transform import Affine

from street2gis.algorithms.io.camera_images import read_camera_image
from street2gis.algorithms.progress import UserError
from street2gis.algorithms.simulation.camera_effects import LensDistortion
from street2gis.algorithms.simulation.changes import CLASS_CHANGES
from street2gis.algorithms.simulation.orthophoto import orthophoto, surface_albedo
from street2gis.algorithms.simulation.realism import build_scene
from street2gis.algorithms.simulation.recording import SimulationOptions
from street2gis.algorithms.simulation.render import CameraFrame, CameraIntrinsics, render_camera, render_lidar
from street2gis.algorithms.simulation.world import generate_world
from street2gis.algorithms.simulation.world_files import write_world

SEED = 4
OTHER = 0


@pytest.fixture(scope="module")
def world():
    return generate_world(SEED)


def _digest(world):
    h = hashlib.sha256()
    for a in (world.ground_height, world.ground_class, world.overhang_top, world.object_id):
        h.update(a.tobytes())
    return h.hexdigest()


def _looking_at(solid, distance):
    """Camera pose `distance` behind a solid along its long axis, facing it."""
    yaw = math.radians(solid.yaw_deg)
    return solid.x - distance * math.sin(yaw), solid.y - distance * math.cos(yaw), solid.yaw_deg


def _seen(world, albedo, solid, movers, distance=7.0):
    """(label, depth) straight ahead at 1 m above ground, and the LiDAR's
    nearly level beams straight ahead (labels, ranges)."""
    x, y, heading = _looking_at(solid, distance)
    k = CameraIntrinsics.from_fov(64, 64, 60.0)
    f = render_camera(world, albedo, x, y, 1.2, heading, k, solids=movers)
    v = int(round(k.cy + 0.2 * k.fy / distance))       # 0.2 m below the camera's height
    scan = render_lidar(world, x, y, 1.2, heading, np.array([2.0, 0.0, -2.0]), columns=256, solids=movers)
    return f.labels[v, 32], float(f.depth[v, 32]), scan.labels[:, 0], scan.range_m[:, 0]


@pytest.fixture(scope="module")
def busy(world):
    before = _digest(world)
    scene = build_scene(world, seed=SEED, traffic="busy")
    assert _digest(world) == before, "the class raster's world must stay as it is"
    return scene


@pytest.mark.parametrize("kind", ["car", "pedestrian"])
def test_busy_traffic_is_seen_as_other_where_none_has_nothing(world, busy, kind):
    none = build_scene(world, seed=SEED, traffic="none")
    assert none.ride is world and not none.traffic.movers and not none.traffic.parked
    kinds = {m.solid.kind for m in busy.traffic.movers}
    assert {"car", "cyclist", "pedestrian"} <= kinds and len(busy.traffic.parked) > 20
    t = 3.0
    movers = busy.traffic.at(t)
    pool = busy.traffic.parked if kind == "car" else [s for s in movers if s.kind == "pedestrian"]
    albedo_busy, albedo_none = surface_albedo(busy.ride, "summer"), surface_albedo(world, "summer")
    hits = 0
    for solid in pool[:12]:
        others = [s for s in movers if s is not solid] if kind == "car" else movers
        lb, db, llb, rb = _seen(busy.ride, albedo_busy, solid, others)
        ln, dn, lln, rn = _seen(world, albedo_none, solid, None)
        near = abs(db - 7.0) < 3.0
        if lb == OTHER and near and (ln != OTHER or abs(dn - db) > 1.0):
            lidar = (llb == OTHER) & (np.abs(rb - 7.0) < 3.0) & ((lln != OTHER) | (np.abs(rn - rb) > 1.0))
            hits += bool(lidar.any())
    assert hits >= 3, f"only {hits} of the {kind}s seen in both the street view and the LiDAR"


def test_orthophoto_changes_layer_differs_from_classes(world, tmp_path):
    import rasterio
    from osgeo import ogr
    from shapely import wkb
    scene = build_scene(world, seed=SEED, orthophoto_changes=20)
    n_objects = sum(len(world.features[k]) for k in ("building", "sidewalk", "crosswalk")) + len(world.trees)
    assert 0.12 * n_objects <= len(scene.changes) <= 0.21 * n_objects
    paths = write_world(world, str(tmp_path), "summer", orthophoto_world=scene.orthophoto_world,
                        changes=scene.changes)
    ds = ogr.Open(paths["reference"])
    layer = ds.GetLayerByName("changes")
    rows = [(f["kind"], wkb.loads(bytes(f.GetGeometryRef().ExportToWkb()))) for f in layer]
    ds = None
    assert len(rows) == len(scene.changes) and len({k for k, _ in rows}) >= 5
    with rasterio.open(paths["classes"]) as src:
        classes = src.read(1)
    with rasterio.open(paths["orthophoto"]) as src:
        old_photo = np.moveaxis(src.read(), 0, -1).astype(np.int16)
    new_photo = orthophoto(world, "summer").astype(np.int16)
    assert np.array_equal(classes, world.ground_class), "classes.tif describes the ride's city"
    tr = Affine(world.cell, 0, world.origin_x, 0, -world.cell, world.origin_y)
    inside = np.zeros(world.shape, bool)
    for kind, geom in rows:
        m = rfeatures.rasterize([(geom, 1)], out_shape=world.shape, transform=tr).astype(bool)
        inside |= m
        if kind in CLASS_CHANGES:
            differ = (scene.orthophoto_world.ground_class[m] != classes[m]).mean()
            assert differ > 0.8, (kind, differ)
    change = np.abs(old_photo - new_photo).mean(axis=2)
    assert change[inside].mean() > 5 * max(change[~inside].mean(), 0.5)


def test_camera_effects_are_seeded_and_change_the_frames(world):
    plain = build_scene(world, seed=SEED)
    real = build_scene(world, seed=SEED, camera_effects=True)
    again = build_scene(world, seed=SEED, camera_effects=True)
    k = CameraIntrinsics.from_fov(96, 96, 90.0)
    albedo = surface_albedo(world, "summer")
    loop = world.loops[0]
    pose = (np.array([loop[0][0], loop[0][1], 1.2]), 40.0)
    a = plain.shoot("stereo_left", albedo, *pose, k, 1.0, 0).rgb
    b = real.shoot("stereo_left", albedo, *pose, k, 1.0, 0).rgb
    c = again.shoot("stereo_left", albedo, *pose, k, 1.0, 0).rgb
    assert np.array_equal(b, c) and np.abs(a.astype(int) - b).mean() > 1.0
    wide = real.wide_intrinsics(CameraIntrinsics.from_fov(96, 72, 120.0), 120.0)
    assert real.lens_metadata()["model"] == "opencv" and wide.fx > 96 / 2 / math.tan(math.radians(60))


def _line_rows(img, rows, fy, cy):
    """Sub-pixel row of each dark horizontal line, per column."""
    g = 255.0 - img[..., 0].astype(float)
    out = []
    for yn in rows:
        v0 = yn * fy + cy
        lo, hi = int(max(v0 - 30, 0)), int(min(v0 + 30, img.shape[0]))
        band = g[lo:hi]
        w = band.sum(axis=0)
        ok = w > 300
        centre = lo + (band * np.arange(hi - lo)[:, None]).sum(axis=0)[ok] / w[ok]
        out.append((np.nonzero(ok)[0], centre))
    return out


def _worst_bend(lines):
    worst = 0.0
    for cols, v in lines:
        assert len(cols) > 100
        fit = np.polyval(np.polyfit(cols, v, 1), cols)
        worst = max(worst, float(np.abs(fit - v).max()))
    return worst


def test_wide_lens_distortion_is_undone_by_the_reader(tmp_path):
    lens = LensDistortion.wide(384, 288, 120.0, np.random.default_rng(1))
    src = lens.source_intrinsics()
    K = lens.intrinsics
    # straight lines in the pinhole frame the renderer would draw
    rows = (-0.55, -0.3, 0.3, 0.55)
    pinhole = np.full((src.height, src.width, 3), 255, np.uint8)
    for yn in rows:
        v = int(round(yn * src.fy + src.cy))
        cv2.line(pinhole, (0, v), (src.width - 1, v), (0, 0, 0), 3)
    blank = np.zeros(pinhole.shape[:2], np.uint8)
    distorted = lens.distort(CameraFrame(rgb=pinhole, depth=blank.astype(np.float32), labels=blank,
                                         landmarks=blank)).rgb
    assert _worst_bend(_line_rows(distorted, rows, K.fy, K.cy)) > 5.0
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), distorted[:, :, ::-1])
    sensor = {"intrinsics": asdict(K), "distortion": lens.metadata()}
    straight = read_camera_image(path, sensor)
    assert straight.shape == distorted.shape
    assert _worst_bend(_line_rows(straight, rows, K.fy, K.cy)) < 1.0


def test_bad_realism_options_are_refused():
    with pytest.raises(UserError, match="TRAFFIC"):
        SimulationOptions(traffic="rush hour").validate()
    with pytest.raises(UserError, match="ORTHOPHOTO_CHANGES"):
        SimulationOptions(orthophoto_changes=80).validate()


def test_every_seeded_wide_lens_inverts():
    """A seeded lens draw whose polynomial folds back in the corners is drawn
    again: no seed makes simulate_recording(camera_effects=True) fail."""
    import numpy as np
    from street2gis.algorithms.simulation.camera_effects import LensDistortion
    for seed in (12, 26, 27, 28, 36, 40, 43, 48):   # draws that did not invert before
        lens = LensDistortion.wide(384, 288, 120.0, np.random.default_rng([seed, 41]))
        assert lens.source_intrinsics().width > 384
