"""Street2GIS core (issue 5): depth sources against the world's exact depth on
held-out seeds, the contract refusals of the depth step, projection geometry."""
import numpy as np
import pytest

from street2gis.algorithms.progress import UserError
from street2gis.algorithms.simulation.orthophoto import surface_albedo
from street2gis.algorithms.simulation.render import CameraIntrinsics, render_camera, render_lidar
from street2gis.algorithms.simulation.world import generate_world

HELD_OUT = 2
IOU_MIN, F1_MIN = 0.80, 0.92   # targets of issue 5 (held-out district)
K256 = CameraIntrinsics.from_fov(256, 256, 90.0)
CHANGED_GAIN_MIN = 0.05   # issue 13: accuracy gain over out-of-date orthophoto cells a street view saw (measured 0.058)
HIDDEN_GAIN_MIN = 0.05    # accuracy gain under an orthophoto hidden where the street view reached (measured 0.055)


@pytest.fixture(scope="module")
def world():
    w = generate_world(HELD_OUT)
    return w, surface_albedo(w, "summer")


def _poses(w, n=12):
    from street2gis.models.street2gis_data import sample_poses
    return sample_poses(w, np.random.default_rng(5), n)


def absrel(pred, true, valid):
    return float(np.mean(np.abs(pred[valid] - true[valid]) / true[valid]))


def test_mono_depth_model_on_held_out_frames(world):
    from street2gis.algorithms.camera.depth import MonoDepth
    from street2gis.algorithms.street2gis.pipeline import FRAME_SIZE
    w, albedo = world
    depth = MonoDepth()
    errs = []
    for x, y, h in _poses(w):
        f = render_camera(w, albedo, x, y, 1.2, h, K256)
        pred = depth(f.rgb[None])[0]
        assert pred.shape == (FRAME_SIZE, FRAME_SIZE)
        true = f.depth[1::2, 1::2]
        errs.append(absrel(pred, true, (true > 0) & (true < 80)))
    err = float(np.mean(errs))
    print(f"mono depth AbsRel on seed {HELD_OUT}: {err:.3f}")
    assert err < 0.15


def test_stereo_sgbm_depth(world):
    from street2gis.algorithms.camera.depth import stereo_depth
    w, albedo = world
    errs, cover = [], []
    for x, y, h in _poses(w, 6):
        left = render_camera(w, albedo, x, y, 1.2, h, K256, supersample=3)
        hd = np.radians(h)
        right = render_camera(w, albedo, x + 0.12 * np.cos(hd), y - 0.12 * np.sin(hd), 1.2, h, K256, supersample=3)
        d = stereo_depth(left.rgb, right.rgb, K256.fx, 0.12)
        valid = (d > 0) & (left.depth > 0) & (left.depth < 15)
        cover.append(valid.sum() / max(((left.depth > 0) & (left.depth < 15)).sum(), 1))
        errs.append(np.median(np.abs(d[valid] - left.depth[valid]) / left.depth[valid]))
    print(f"SGBM median AbsRel < 15 m: {np.mean(errs):.3f}, coverage {np.mean(cover):.2f}")
    assert np.mean(errs) < 0.08 and np.mean(cover) > 0.5


def test_lidar_projected_depth(world):
    from street2gis.algorithms.simulation.recording import _camera_to_world, beam_altitudes, lidar_to_camera
    from street2gis.algorithms.camera.depth import lidar_depth
    w, albedo = world
    R, t, yaw = lidar_to_camera(HELD_OUT)
    errs = []
    for x, y, h in _poses(w, 6):
        cam = np.array([x, y, 1.2])
        pos = _camera_to_world(cam, h, t)
        scan = render_lidar(w, *pos, h + yaw, beam_altitudes(64))
        frame = render_camera(w, albedo, x, y, 1.2, h, K256)
        d = lidar_depth(scan.xyz, R, t, K256.K, (256, 256))
        valid = (d > 0) & (frame.depth > 0)
        assert valid.sum() > 500
        errs.append(np.median(np.abs(d[valid] - frame.depth[valid]) / frame.depth[valid]))
    print(f"LiDAR projected median AbsRel: {np.mean(errs):.4f}")
    assert np.mean(errs) < 0.02


def _tiny_onnx(path, task, channels=3, meaning="log_depth_m"):
    import torch
    from street2gis.algorithms.model_contract import ModelContract
    from street2gis.models.contract import attach_contract
    model = torch.nn.Conv2d(channels, 1, 1)
    torch.onnx.export(model, (torch.zeros(1, channels, 32, 32),), str(path), input_names=["image"],
                      output_names=["out"], dynamic_axes={"image": {0: "b"}, "out": {0: "b"}}, dynamo=False)
    attach_contract(path, ModelContract(
        task=task, inputs=[{"name": "image", "shape": [-1, 3, 32, 32], "channels": ["r", "g", "b"]}],
        outputs=[{"name": "out", "shape": [-1, 1, 32, 32], "meaning": meaning}]))
    return path


def test_depth_step_refuses_mismatched_models(tmp_path):
    from street2gis.algorithms.camera.depth import MonoDepth
    from street2gis.algorithms.street2gis.models import Models
    # graph has 4 input channels, the contract says 3
    with pytest.raises(UserError, match="dimension 1"):
        MonoDepth(_tiny_onnx(tmp_path / "bad_channels.onnx", "street_depth", channels=4))
    # relative (inverse) depth cannot place the street view
    with pytest.raises(UserError, match="log_depth_m"):
        MonoDepth(_tiny_onnx(tmp_path / "inverse.onnx", "street_depth", meaning="inverse_depth_relative"))
    # a depth model offered as the cross-view model
    with pytest.raises(UserError, match="cross_view_segmentation"):
        Models(cross_view=str(_tiny_onnx(tmp_path / "d.onnx", "street_depth"))).get("cross_view")
    # a user's metric depth model is accepted, at its own input size
    ok = MonoDepth(_tiny_onnx(tmp_path / "metric.onnx", "street_depth", meaning="depth_m"))
    assert ok(np.zeros((1, 64, 64, 3), np.uint8)).shape == (1, 32, 32)


def test_splat_places_ground_points():
    from street2gis.algorithms.camera.projection import splat
    # a flat ground seen by a level camera at 1.2 m looking north
    k = CameraIntrinsics.from_fov(128, 128, 90.0)
    v = np.arange(128)[:, None].repeat(128, 1).astype(np.float32)
    ydown = (v - k.cy) / k.fy
    depth = np.where(ydown > 0.02, 1.2 / np.maximum(ydown, 1e-6), 0).astype(np.float32)
    rgb = np.full((128, 128, 3), 200, np.uint8)
    out = splat(rgb, depth, (k.fx, k.fy, k.cx, k.cy), 100.0, 100.0, 1.2, 0.0, 50.0, 150.0, 0.5, (200, 200))
    cov = out[3] > 0
    rows, cols = np.nonzero(cov)
    # everything projected lies north of the camera (rows above row 100) and on the ground (height ~0)
    assert rows.max() <= 100 and rows.min() >= 100 - 61
    assert np.allclose(out[4][cov], 0, atol=0.02)
    assert np.allclose(out[0][cov], 200 / 255, atol=1e-3)


def test_held_out_district_with_and_without_street_view(tmp_path):
    """A reduced version of bench/bench_street2gis.py (frames every 16 m, one
    season): the figures it asserts are what the shipped models reach."""
    from street2gis.algorithms.simulation.street2gis_evaluation import evaluate_seed
    res = evaluate_seed(7, "summer", (True, False), spacing_m=16.0, workdir=tmp_path)
    w, wo = res["with_street"], res["without_street"]
    print({k: round(v, 3) for k, v in w["iou"].items()}, round(w["macro_f1"], 3),
          "canopy sidewalk recall", round(w["canopy_sidewalk_recall"], 3), "vs", round(wo["canopy_sidewalk_recall"], 3))
    assert all(v >= IOU_MIN for v in w["iou"].values()), w["iou"]
    assert w["macro_f1"] >= F1_MIN
    # sidewalks under tree crowns are mapped as sidewalk (the municipal truth), and the
    # street view never makes the map worse. Measured: in the simulated world the
    # orthophoto alone already reaches this (docs/models.md, ablation).
    assert w["canopy_sidewalk_recall"] >= 0.85
    assert w["macro_f1"] >= wo["macro_f1"] - 0.01


def _cross_view_accuracy(satellite, street, labels, where):
    """The shipped cross-view model's accuracy over the ``where`` cells, with the
    street channels and with them zeroed (no street view)."""
    from street2gis.algorithms.onnx_runner import OnnxModel, shipped_model
    model = OnnxModel(shipped_model("cross_view.onnx"), task="cross_view_segmentation")

    def accuracy(street_channels):
        pred = model.run({"satellite": satellite, "street": street_channels.astype(np.float32)},
                         batch_size=4)["class_logits"].argmax(1)
        return float((pred[where] == labels[where]).mean())
    return accuracy(street), accuracy(np.zeros_like(street))


def test_street_view_maps_what_the_orthophoto_hides():
    """Where clouds hide the orthophoto, the cross-view model's street branch
    carries the prediction (held-out seed 7 tiles, orthophoto hidden wherever
    the street view reached): the class is right more often with the street
    view than from the hidden tile alone. Measured 0.906 against 0.851 (the
    shipped models of 2026-12-25). The hidden cells follow the depth model's
    coverage: with issue 5's depth the same test gave 0.861 against 0.745
    (bound +0.08 then); the 2026-12-25 depth alone, with the cross-view model
    of before, gives 0.896 against 0.846, so the narrower gap is the cells,
    not the street branch."""
    from street2gis.algorithms.street2gis.occlusion import hide_where_seen
    from street2gis.algorithms.onnx_runner import OnnxModel, shipped_model
    from street2gis.models.train_cross_view import make_samples
    rng = np.random.default_rng(3)
    depth = OnnxModel(shipped_model("street_depth.onnx"), task="street_depth")
    sat, street, labels, _ = make_samples([7], 12, depth, rng, ("summer",))
    hidden = [hide_where_seen(s, st[5] > 0, rng) for s, st in zip(sat, street)]
    sat_hidden = np.stack([h[0] for h in hidden])
    where = np.stack([h[1] for h in hidden]) & (street[:, 5] > 0)
    with_street, without = _cross_view_accuracy(sat_hidden, street, labels, where)
    print("accuracy under the hidden cells: with street view", round(with_street, 3), "without", round(without, 3))
    assert with_street >= 0.8 and with_street >= without + HIDDEN_GAIN_MIN


def _doctored(tmp_path, shipped, change):
    """A copy of a shipped model whose contract metadata ``change`` (a function of
    the metadata dict) rewrote; the graph is untouched."""
    import json
    import onnx
    from street2gis.algorithms.onnx_runner import shipped_model
    model = onnx.load(str(shipped_model(shipped)))
    meta = {p.key: p.value for p in model.metadata_props}
    change(meta, json)
    del model.metadata_props[:]
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    path = tmp_path / shipped
    onnx.save(model, str(path))
    return str(path)


def test_cross_view_model_with_other_classes_is_refused(tmp_path):
    from street2gis.algorithms.street2gis.models import Models

    def other_classes(meta, json):
        classes = json.loads(meta["classes"])
        classes["5"] = "zebra"
        classes["6"] = "tram"
        meta["classes"] = json.dumps(classes)
    with pytest.raises(UserError, match=r"cross_view.onnx: its classes .* differ from the class table .*"
                                        r"code 5 is 'zebra' there, 'crosswalk' in the table; "
                                        r"code 6 \('tram'\) is not in the table"):
        Models(cross_view=_doctored(tmp_path, "cross_view.onnx", other_classes)).get("cross_view")


def test_cross_view_model_with_a_missing_or_renamed_output_is_refused(tmp_path):
    from street2gis.algorithms.street2gis.models import Models

    def renamed(meta, json):        # the contract names an output the graph does not have
        outputs = json.loads(meta["outputs"])
        outputs[1]["name"] = "height"
        meta["outputs"] = json.dumps(outputs)

    def no_elevation(meta, json):   # the contract no longer says which output is the elevation
        meta["outputs"] = json.dumps(json.loads(meta["outputs"])[:1])
    with pytest.raises(UserError, match=r"cross_view.onnx: the contract names output 'height' but the graph "
                                        r"has \['class_logits', 'elevation'\]"):
        Models(cross_view=_doctored(tmp_path, "cross_view.onnx", renamed)).get("cross_view")
    with pytest.raises(UserError, match="cross_view.onnx: this step needs an output with role 'elevation'"):
        Models(cross_view=_doctored(tmp_path, "cross_view.onnx", no_elevation)).get("cross_view")


def test_feature_models_that_leave_a_class_unscored_are_refused(tmp_path):
    from street2gis.algorithms.street2gis.models import Models

    def no_vegetation(meta, json):
        outputs = json.loads(meta["outputs"])
        outputs[1]["channel_classes"] = [[], ["building"], []]
        meta["outputs"] = json.dumps(outputs)
    with pytest.raises(UserError, match=r"gis_features.onnx: its outputs score the classes .*; combining needs "
                                        r"each of .*'vegetation'"):
        Models(features=_doctored(tmp_path, "gis_features.onnx", no_vegetation)).get("features")


def test_shipped_models_are_read_through_their_contracts():
    from street2gis.algorithms.street2gis.models import Models
    models = Models()
    cross, features = models.get("cross_view"), models.get("features")
    assert (cross.logits_name, cross.elevation_name, cross.elevation_scale) == ("class_logits", "elevation", 10.0)
    assert features.elevation_scale == 10.0
    assert features.groups == [("road_sidewalk", [[], [1, 5], [2]]), ("building_vegetation", [[], [3], [4]])]


def test_street_view_decides_where_the_orthophoto_is_out_of_date():
    """Issue 13: the orthophoto shows an older epoch (ORTHOPHOTO_CHANGES 30 %: buildings built or
    demolished, sidewalks added, crosswalks repainted) and the labels are the ride's truth. On
    held-out seed 7 tiles around poses near such changes, over the changed cells the street view
    reached, the shipped cross-view model is right more often with its street channels than without
    (measured 0.891 against 0.833 with the models of 2026-12-25; 0.899 against 0.806 before)."""
    from shapely.geometry import Point
    from street2gis.algorithms.camera.projection import splat
    from street2gis.algorithms.onnx_runner import OnnxModel, shipped_model
    from street2gis.algorithms.simulation.changes import CLASS_CHANGES
    from street2gis.algorithms.simulation.mix_worlds import build_mix_world, sample_line_poses, walk_lines
    from street2gis.algorithms.simulation.orthophoto import orthophoto
    from street2gis.models.street2gis_data import (CAMERA_HEIGHT, CHANGED, FRAME, downsample_mean,
                                                   downsample_mode, render_scene_frames, special_cells)
    world, scene, walkways = build_mix_world("grid", 7, traffic="none", changes=30.0)
    changed = [c.geometry for c in scene.changes if c.kind in CLASS_CHANGES]
    rng = np.random.default_rng(11)
    poses = [p for p in sample_line_poses(walk_lines(world, walkways), rng, 400)
             if min(g.distance(Point(p[0], p[1])) for g in changed) < 6.0][:12]
    assert len(poses) >= 8
    ortho = downsample_mean(orthophoto(scene.orthophoto_world, "summer").astype(np.float32), 2).astype(np.uint8)
    classes, flags = downsample_mode(world.ground_class, 2), special_cells(world, scene, 2)
    rgb, _ = render_scene_frames(scene, surface_albedo(scene.ride, "summer"), poses, rng)
    depth = np.exp(OnnxModel(shipped_model("street_depth.onnx"), task="street_depth").run(
        {"image": rgb}, batch_size=4)["log_depth"][:, 0])
    k = (FRAME.fx / 2, FRAME.fy / 2, 63.5, 63.5)
    C, cell = 96, 2 * world.cell
    sats, streets, labels, where = [], [], [], []
    for i, (x, y, h) in enumerate(poses):
        r0 = int(np.clip((world.origin_y - y) / cell - C / 2, 0, ortho.shape[0] - C))
        c0 = int(np.clip((x - world.origin_x) / cell - C / 2, 0, ortho.shape[1] - C))
        st = splat(rgb[i], depth[i], k, x, y, CAMERA_HEIGHT, h, world.origin_x + c0 * cell,
                   world.origin_y - r0 * cell, cell, (C, C))
        sats.append(np.moveaxis(ortho[r0:r0 + C, c0:c0 + C], -1, 0))
        streets.append(st)
        labels.append(classes[r0:r0 + C, c0:c0 + C])
        where.append(((flags[r0:r0 + C, c0:c0 + C] & CHANGED) > 0) & (st[5] > 0))
    sats, streets, labels, where = map(np.stack, (sats, streets, labels, where))
    with_street, without = _cross_view_accuracy(sats, streets, labels, where)
    print(f"changed cells a street view saw ({int(where.sum())}): accuracy with street view {with_street:.3f}, "
          f"without {without:.3f}")
    assert where.sum() >= 200
    assert with_street >= without + CHANGED_GAIN_MIN


def test_a_change_seen_in_part_is_scored_whole():
    """The cross-view trainer scores the unseen cells of a change the street view saw part of (a new
    building's lot behind its facade), and leaves out the changes it did not see at all."""
    from street2gis.models.street2gis_data import CANOPY_SIDEWALK, CHANGED
    from street2gis.models.train_cross_view import changes_seen_in_part
    flags = np.zeros((1, 20, 20), np.uint8)
    flags[0, 2:8, 2:8] = CHANGED            # a new building: the street view saw one corner
    flags[0, 12:18, 12:18] = CHANGED        # a change nobody saw
    flags[0, 0:2, 10:12] = CANOPY_SIDEWALK  # not a change
    seen = np.zeros((1, 20, 20), bool)
    seen[0, 7, 7] = True
    seen[0, 0, 10] = True
    part = changes_seen_in_part(flags, seen)
    assert part[0, 2:8, 2:8].all()
    assert part.sum() == 36
