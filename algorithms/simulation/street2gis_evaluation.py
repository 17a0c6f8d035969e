"""Evaluation of street_to_gis on a simulated world (held-out seeds only,
1-99): frames rendered along a sidewalk loop in both directions, mapped
through the real pipeline (files on disk, street_to_gis), compared with the
world's municipal class raster (classes.tif, where a sidewalk under a tree
crown stays sidewalk) resampled by mode onto the output grid.

``evaluate_world`` does the same on the real-layout worlds of issue 13
(EVAL_WORLDS: Helsinki areas and irregular seeds never trained on) with
traffic and an orthophoto of an older epoch (``ORTHOPHOTO_CHANGES``); its
frames and world files are rendered once into a cache folder."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from ..progress import SILENT

EVAL_CODES = (1, 2, 3, 4)


def loop_poses(loop, spacing_m, speed_mps=1.4):
    """Poses every ``spacing_m`` along a closed ``loop`` (N x 2, metres), walked
    both ways (the way back offset by half a spacing): (x, y, heading in degrees,
    time in s at ``speed_mps``)."""
    closed = np.vstack([loop, loop[:1]])
    seg = np.diff(closed, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    keep = lengths > 1e-6                        # repeated vertices would divide by zero
    closed = np.vstack([closed[:-1][keep], closed[-1:]])
    seg, lengths = seg[keep], lengths[keep]
    cum = np.concatenate([[0], np.cumsum(lengths)])
    for direction in (1, -1):
        for s in np.arange(spacing_m / 2 if direction < 0 else 0, cum[-1], spacing_m):
            i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
            p = closed[i] + (s - cum[i]) / lengths[i] * seg[i]
            d = direction * seg[i] / lengths[i]
            heading = float(np.degrees(np.arctan2(d[0], d[1])) % 360)
            yield p[0], p[1], heading, (s if direction > 0 else cum[-1] + s) / speed_mps


def simulated_frames(seed, season, folder, spacing_m=4.0, loop_length_m=400.0, hfov=90.0, size=256):
    """Render frames every ``spacing_m`` along a loop (both directions), write
    PNGs and the world files into ``folder``; returns (frames, world, paths)."""
    import cv2
    from pyproj import Transformer
    from .orthophoto import surface_albedo
    from .render import CameraIntrinsics, render_camera
    from .world import choose_loop, generate_world
    from .world_files import write_world
    from ..camera.projection import intrinsics_from_fov
    from ..street2gis.frames import Frame
    folder = Path(folder)
    world = generate_world(seed)
    paths = write_world(world, str(folder / "world"), season)
    albedo = surface_albedo(world, season)
    loop = choose_loop(world, loop_length_m)
    k = CameraIntrinsics.from_fov(size, size, hfov)
    to_wgs = Transformer.from_crs(world.crs_epsg, 4326, always_xy=True)
    frames = []
    (folder / "frames").mkdir(parents=True, exist_ok=True)
    for x, y, heading, _t in loop_poses(loop, spacing_m):
        f = render_camera(world, albedo, x, y, 1.2, heading, k)
        name = folder / "frames" / f"{len(frames):05d}.png"
        cv2.imwrite(str(name), f.rgb[:, :, ::-1])
        lon, lat = to_wgs.transform(x, y)
        frames.append(Frame(str(name), lon, lat, heading, intrinsics_from_fov(size, size, hfov),
                            name=name.name))
    return frames, world, paths


# Orthophoto degradations of the ablation: (blobs per hectare, radius range in metres)
OCCLUSIONS = {"blobs": (4.0, (3.0, 15.0)),     # small cloud / shadow patches: context can fill them
              "clouds": (0.6, (25.0, 45.0))}   # large clouds (or missing imagery): it cannot


def occluded_orthophoto(orthophoto_tif, out_tif, seed, blobs_per_ha=4.0, radius_m=(3.0, 15.0)):
    """A copy of the orthophoto with cloud / shadow blobs (``radius_m``) and the
    mask of the hidden pixels (same grid)."""
    import rasterio
    from ..street2gis.occlusion import occlude
    with rasterio.open(orthophoto_tif) as src:
        rgb = src.read()
        profile = src.profile
        res = abs(src.transform.a)
    area_ha = rgb.shape[1] * rgb.shape[2] * res * res / 1e4
    n = int(round(blobs_per_ha * area_ha))
    rng = np.random.default_rng([seed, 99])
    out = occlude(rgb, rng, (n, n), (radius_m[0] / res, radius_m[1] / res))
    hidden = (out != rgb).any(0)
    with rasterio.open(out_tif, "w", **profile) as dst:
        dst.write(out)
    return out_tif, hidden


def reference_on_grid(classes_tif, out_tif):
    """The reference class raster resampled (mode) onto the output's grid."""
    import rasterio
    from rasterio.enums import Resampling
    from rasterio.warp import reproject
    with rasterio.open(out_tif) as dst:
        pred = dst.read(1)
        ref = np.full(pred.shape, 255, np.uint8)
        with rasterio.open(classes_tif) as src:
            reproject(src.read(1), ref, src_transform=src.transform, src_crs=src.crs, src_nodata=255,
                      dst_transform=dst.transform, dst_crs=dst.crs, dst_nodata=255,
                      resampling=Resampling.mode)
        transform = dst.transform
    return pred, ref, transform


def street_seen(confidence_tif):
    """Cells that at least one frame's street view reached (band 2 of the confidence raster)."""
    import rasterio
    with rasterio.open(confidence_tif) as ds:
        band = ds.read(2)
    return (band > 0) & (band != 255)


def canopy_sidewalk_mask(world, transform, shape):
    """Output-grid cells whose truth is sidewalk under a tree crown."""
    under_crown = (world.ground_class == 2) & (world.overhang_class == 4) & (world.overhang_top > 0)
    return _on_grid(under_crown, world, transform, shape)


def _on_grid(mask_fine, world, transform, shape):
    """A mask on the world's grid sampled at the output grid's cell centres."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    x = transform.c + (cols + 0.5) * transform.a
    y = transform.f + (rows + 0.5) * transform.e
    r, c = world.to_cell(x, y)
    r = np.clip(r.astype(int), 0, world.shape[0] - 1)
    c = np.clip(c.astype(int), 0, world.shape[1] - 1)
    return mask_fine[r, c]


def near_route_mask(frames, transform, shape, crs, within_m):
    from pyproj import Transformer
    from scipy.ndimage import distance_transform_edt
    to = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    on = np.zeros(shape, bool)
    for f in frames:
        x, y = to.transform(f.lon, f.lat)
        c, r = int((x - transform.c) / transform.a), int((y - transform.f) / transform.e)
        if 0 <= r < shape[0] and 0 <= c < shape[1]:
            on[r, c] = True
    return distance_transform_edt(~on) * transform.a <= within_m


def evaluate_seed(seed, season="summer", use_street_options=(True, False), spacing_m=4.0, models=None,
                  workdir=None, near_m=25.0, occluded=None, progress=SILENT):
    """Map a held-out seed with and without the street view; per-class scores
    over the whole mapped area, near the route (``near_m``) and on sidewalks
    under canopy. ``occluded``: a key of OCCLUSIONS (the orthophoto degraded that way;
    adds the scores under the hidden cells). Returns {"with_street": {...}, "without_street": {...}}."""
    from ..gis.metrics import class_scores
    from ..street2gis.models import Models
    from ..street2gis.pipeline import street_to_gis
    if seed >= 1000:
        raise ValueError("evaluation seeds are the held-out ones (< 1000)")
    models = models or Models()
    own = workdir is None
    workdir = Path(workdir or tempfile.mkdtemp(prefix="s2g-eval-"))
    frames, world, paths = simulated_frames(seed, season, workdir, spacing_m)
    ortho_path, hidden_fine = paths["orthophoto"], None
    if occluded:
        per_ha, radius = OCCLUSIONS[occluded]
        ortho_path, hidden_fine = occluded_orthophoto(paths["orthophoto"], str(workdir / "occluded.tif"), seed,
                                                      per_ha, radius)
    results = {}
    seen = None   # cells the street views reached (from the run with street view): the same cells for both
    try:
        for use in use_street_options:
            key = "with_street" if use else "without_street"
            out = workdir / key
            r = street_to_gis(frames=frames, orthophoto=ortho_path, output_classes=str(out / "classes.tif"),
                              output_elevation=str(out / "elevation.tif"), models=models, use_street=use,
                              progress=progress)
            pred, ref, transform = reference_on_grid(paths["classes"], r.classes)
            if use:
                seen = street_seen(r.confidence)
            observed = seen if seen is not None else np.zeros(pred.shape, bool)
            canopy = canopy_sidewalk_mask(world, transform, pred.shape)
            near = near_route_mask(frames, transform, pred.shape, r.crs, near_m)
            all_s = class_scores(pred, ref, EVAL_CODES)
            near_s = class_scores(np.where(near, pred, 255), ref, EVAL_CODES)
            under = canopy & (pred != 255)
            extra = {}
            if hidden_fine is not None:
                hidden = _on_grid(hidden_fine, world, transform, pred.shape)
                hs = class_scores(np.where(hidden & near, pred, 255), ref, EVAL_CODES)
                ho = class_scores(np.where(hidden & observed, pred, 255), ref, EVAL_CODES)
                extra = {"hidden_seen_macro_f1": ho["macro_f1"],
                         "hidden_seen_iou": {n: v["iou"] for n, v in ho["classes"].items()},
                         "hidden_seen_pixels": int((hidden & observed & (pred != 255)).sum()),
                         "hidden_near_route_macro_f1": hs["macro_f1"],
                         "hidden_near_route_iou": {n: v["iou"] for n, v in hs["classes"].items()},
                         "hidden_near_route_pixels": int((hidden & near & (pred != 255)).sum())}
            results[key] = {
                "iou": {n: v["iou"] for n, v in all_s["classes"].items()},
                "f1": {n: v["f1"] for n, v in all_s["classes"].items()},
                "macro_f1": all_s["macro_f1"], "macro_iou": all_s["macro_iou"],
                "near_route_iou": {n: v["iou"] for n, v in near_s["classes"].items()},
                "near_route_macro_f1": near_s["macro_f1"],
                "canopy_sidewalk_recall": float((pred[under] == 2).mean()) if under.any() else float("nan"),
                "canopy_sidewalk_pixels": int(under.sum()),
                "canopy_seen_sidewalk_recall": (float((pred[under & observed] == 2).mean())
                                                if (under & observed).any() else float("nan")),
                "canopy_seen_sidewalk_pixels": int((under & observed).sum()),
                "seconds_per_frame": r.seconds_per_frame, "frames": r.frames_mapped, **extra,
            }
    finally:
        if own:
            import shutil
            shutil.rmtree(workdir, ignore_errors=True)
    return results


# Issue 13's evaluation worlds: Helsinki areas held out of training (models/street2gis_data.py
# HELSINKI_EVAL_AREAS; seeds < 1000) and an irregular seed; never trained or tuned on.
EVAL_WORLDS = (("helsinki", 11, 1), ("helsinki", 13, 3), ("helsinki", 15, 5), ("irregular", 23, None))
EVAL_TRAFFIC, EVAL_CHANGES = "light", 20.0
EVAL_CODES_CROSSWALK = (1, 2, 3, 4, 5)


def _loop(world, walkways, length_m):
    from .route import plan_loop
    from .world import choose_loop
    if walkways:
        x0, y0, x1, y1 = world.bounds
        return plan_loop(walkways, length_m=length_m, centre=((x0 + x1) / 2, (y0 + y1) / 2))
    return choose_loop(world, length_m)


def mix_world_frames(city, seed, area, season, folder, *, traffic=EVAL_TRAFFIC, changes=EVAL_CHANGES,
                     camera_effects=False, spacing_m=8.0, loop_length_m=300.0, hfov=90.0, size=256):
    """Frames every ``spacing_m`` along a loop (both directions) of a world of the mix, rendered
    through its scene (the ride's parked cars, the movers of the instant, walking at 1.4 m/s), the
    world files with the orthophoto of the old epoch and the ``changes`` layer; written once into
    ``folder`` (reused when its frames.json exists). Returns (frames, world, scene, paths)."""
    import json
    import cv2
    from pyproj import Transformer
    from .orthophoto import surface_albedo
    from .render import CameraIntrinsics, render_camera
    from .world_files import write_world
    from ..camera.projection import intrinsics_from_fov
    from ..street2gis.frames import Frame
    from .mix_worlds import build_mix_world
    if seed >= 1000:
        raise ValueError("evaluation seeds are the held-out ones (< 1000)")
    folder = Path(folder)
    world, scene, walkways = build_mix_world(city, seed, area, traffic=traffic, changes=changes,
                                             camera_effects=camera_effects)
    index = folder / "frames.json"
    names = ("orthophoto", "classes", "reference")
    if index.is_file():
        rows = json.loads(index.read_text())
        paths = {k: str(folder / "world" / f"{k}.{'gpkg' if k == 'reference' else 'tif'}") for k in names}
    else:
        paths = write_world(world, str(folder / "world"), season, orthophoto_world=scene.orthophoto_world,
                            changes=scene.changes)
        albedo = surface_albedo(scene.ride, season)
        loop = _loop(world, walkways, loop_length_m)
        k = CameraIntrinsics.from_fov(size, size, hfov)
        to_wgs = Transformer.from_crs(world.crs_epsg, 4326, always_xy=True)
        look = None
        if camera_effects:
            from .camera_effects import CameraLook
            look = CameraLook(np.random.default_rng([seed, 43]), fps=1.0 / max(spacing_m / 1.4, 1e-3))
        noise = np.random.default_rng([seed, 47])
        rows = []
        (folder / "frames").mkdir(parents=True, exist_ok=True)
        for x, y, heading, t in loop_poses(loop, spacing_m):
            movers = scene.traffic.at(t, (x, y)) if scene.traffic.movers else None
            f = render_camera(scene.ride, albedo, x, y, 1.2, heading, k, solids=movers)
            rgb = f.rgb if look is None else look.apply(f.rgb, speed=1.4, yaw_rate_deg=0.0, fx=k.fx,
                                                       noise_rng=noise)
            name = folder / "frames" / f"{len(rows):05d}.png"
            cv2.imwrite(str(name), rgb[:, :, ::-1])
            np.save(folder / "frames" / f"{len(rows):05d}_depth.npy", f.depth.astype(np.float16))
            lon, lat = to_wgs.transform(x, y)
            rows.append({"image": name.name, "lon": lon, "lat": lat, "heading": heading})
        index.write_text(json.dumps(rows))
    frames = [Frame(str(folder / "frames" / Path(r["image"]).name), r["lon"], r["lat"], r["heading"],
                    intrinsics_from_fov(size, size, hfov), name=Path(r["image"]).name) for r in rows]
    return frames, world, scene, paths


def changes_mask(scene, world, transform, shape):
    """Output-grid cells inside a polygon of the ``changes`` layer (the orthophoto shows the old epoch)."""
    from rasterio import features as rfeatures
    if not scene.changes:
        return np.zeros(shape, bool)
    return rfeatures.rasterize([(c.geometry, 1) for c in scene.changes], out_shape=shape, transform=transform,
                               fill=0, dtype="uint8").astype(bool)


def evaluate_world(city, seed, area=None, season="summer", use_street_options=(True, False), models=None,
                   cache=None, spacing_m=8.0, traffic=EVAL_TRAFFIC, changes=EVAL_CHANGES, loop_length_m=300.0,
                   out_dir=None, progress=SILENT):
    """Map a world of EVAL_WORLDS with and without the street view: per-class scores (crosswalk
    too) over the mapped area, macro F1 over the ``changes`` cells a street view saw and elsewhere,
    sidewalk-under-canopy recall. ``cache``: the folder the frames and world files go to (rendered
    once). ``out_dir``: where the mapped rasters go (default: the cache folder). Returns
    {"with_street": {...}, "without_street": {...}}."""
    from ..gis.metrics import class_scores
    from ..street2gis.models import Models
    from ..street2gis.pipeline import street_to_gis
    from .mix_worlds import world_name
    models = models or Models()
    own = cache is None
    root = Path(cache or tempfile.mkdtemp(prefix="s2g-eval-"))
    folder = root / f"{world_name(city, seed, area)}-{traffic}-c{changes:g}-{season}-{spacing_m:g}m-{loop_length_m:g}"
    frames, world, scene, paths = mix_world_frames(city, seed, area, season, folder, traffic=traffic,
                                                   changes=changes, spacing_m=spacing_m, loop_length_m=loop_length_m)
    results, seen = {}, None
    try:
        for use in use_street_options:
            key = "with_street" if use else "without_street"
            out = (Path(out_dir) / folder.name if out_dir else folder) / key
            r = street_to_gis(frames=frames, orthophoto=paths["orthophoto"], output_classes=str(out / "classes.tif"),
                              models=models, use_street=use, progress=progress)
            pred, ref, transform = reference_on_grid(paths["classes"], r.classes)
            if use or seen is None:
                seen = street_seen(r.confidence) if use else np.zeros(pred.shape, bool)
            changed = changes_mask(scene, world, transform, pred.shape)
            canopy = canopy_sidewalk_mask(world, transform, pred.shape)
            all_s = class_scores(pred, ref, EVAL_CODES_CROSSWALK)
            four = class_scores(pred, ref, EVAL_CODES)
            ch = class_scores(np.where(changed & seen, pred, 255), ref, EVAL_CODES)
            rest = class_scores(np.where(~changed, pred, 255), ref, EVAL_CODES)
            under = canopy & (pred != 255)
            results[key] = {
                "iou": {n: v["iou"] for n, v in all_s["classes"].items()},
                "f1": {n: v["f1"] for n, v in all_s["classes"].items()},
                "macro_f1": four["macro_f1"], "macro_iou": four["macro_iou"],
                "changes_seen_macro_f1": ch["macro_f1"],
                "changes_seen_pixels": int((changed & seen & (pred != 255)).sum()),
                "elsewhere_macro_f1": rest["macro_f1"],
                "canopy_sidewalk_recall": float((pred[under] == 2).mean()) if under.any() else float("nan"),
                "canopy_sidewalk_pixels": int(under.sum()),
                "canopy_seen_sidewalk_recall": (float((pred[under & seen] == 2).mean())
                                                if (under & seen).any() else float("nan")),
                "seconds_per_frame": r.seconds_per_frame, "frames": r.frames_mapped,
            }
    finally:
        if own:
            import shutil
            shutil.rmtree(root, ignore_errors=True)
    return results


def mono_depth_absrel(folder, models=None, seed=0, every=3):
    """Mono depth AbsRel (depth < 80 m) on every ``every``-th cached frame of ``folder`` (a
    mix_world_frames folder: traffic in view) with the camera's effects applied (exposure and white
    balance drift, motion blur, noise, JPEG; camera_effects.CameraLook), against the exact depth."""
    import json
    import cv2
    from .camera_effects import CameraLook, jpeg_quality
    from ..camera.depth import MonoDepth
    depth = models.get("depth") if models is not None else MonoDepth()
    rng = np.random.default_rng([seed, 61])
    look = CameraLook(np.random.default_rng([seed, 43]), fps=1.0)
    errs = []
    for row in json.loads((Path(folder) / "frames.json").read_text())[::every]:
        image = Path(folder) / "frames" / Path(row["image"]).name
        rgb = cv2.imread(str(image))[:, :, ::-1]
        true = np.load(image.with_name(image.stem + "_depth.npy")).astype(np.float32)[1::2, 1::2]
        rgb = look.apply(rgb, speed=1.4, yaw_rate_deg=float(rng.normal(0, 8)), fx=128.0, noise_rng=rng)
        ok, enc = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality(rng)])
        pred = depth(np.ascontiguousarray(cv2.imdecode(enc, cv2.IMREAD_COLOR)[:, :, ::-1])[None])[0]
        valid = (true > 0) & (true < 80)
        errs.append(float(np.mean(np.abs(pred[valid] - true[valid]) / true[valid])))
    return float(np.mean(errs))
