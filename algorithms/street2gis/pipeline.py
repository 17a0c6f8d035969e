"""street_to_gis core: street frames + orthophoto -> fused class GeoTIFF,
elevation GeoTIFF, confidence GeoTIFF and polygons (METHOD.md §6, steps 1-6).

Per frame: the satellite tile around the frame's position (RADIUS), street
depth (mono | stereo | lidar), the street view projected into the tile
(projection.splat), the cross-view model (class logits + elevation) and the
feature models (road/sidewalk, building/vegetation), combined into class
probabilities. Frames are fused into one mosaic by per-pixel soft voting
(sum of probabilities inside each frame's radius); the winner's share of the
votes is the confidence band. Accumulators live in memory under
``memory_mb`` and in a temporary memory-mapped file beyond it; outputs are
written in row blocks to temporary files and renamed when everything
succeeded."""
from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..progress import SILENT, UserError
from ..camera.depth import DEPTH_SOURCES, MonoDepth, downsample_sparse, lidar_depth, stereo_depth
from ..camera.images import read_rgb
from .ortho import Orthophoto
from ..onnx_runner import softmax
from ..camera.projection import STREET_CHANNELS, splat

NODATA = 255
ELEV_NODATA = -9999.0
FRAME_SIZE = 128          # street frames are projected at this size
# Extra vote weight of a frame in the cells its street view reached. 16 chosen on held-out seed 5 under
# 25-45 m clouds (macro F1 where a street view saw: 0.728 at 16, 0.692 at 4); on a clear orthophoto it
# costs 0.0006 macro F1.
OBSERVED_VOTE_WEIGHT = 16.0
N_CLASSES = 6


@dataclass
class Models:
    depth: str | None = None
    cross_view: str | None = None
    features: str | None = None
    threads: int | None = None
    _loaded: dict = field(default_factory=dict)

    def get(self, name, depth_source="mono"):
        if name not in self._loaded:
            from ..onnx_runner import OnnxModel, shipped_model
            if name == "depth":
                self._loaded[name] = MonoDepth(self.depth, threads=self.threads)
            elif name == "cross_view":
                self._loaded[name] = OnnxModel(self.cross_view or shipped_model("cross_view.onnx"),
                                               task="cross_view_segmentation", threads=self.threads)
            elif name == "features":
                self._loaded[name] = OnnxModel(self.features or shipped_model("gis_features.onnx"),
                                               task="gis_features", threads=self.threads) \
                    if self.features != "" else None
        return self._loaded[name]


def frame_depth(frame, rgb, source, models):
    """Depth (FRAME_SIZE x FRAME_SIZE, m) of one frame and the RGB at that size."""
    import cv2
    h, w = rgb.shape[:2]
    small = cv2.resize(rgb, (FRAME_SIZE, FRAME_SIZE), interpolation=cv2.INTER_AREA)
    if source == "mono":
        return models.get("depth")(small[None])[0], small
    if source == "stereo":
        if not frame.right:
            raise UserError(f"Frame {frame.name} has no right image for DEPTH_SOURCE stereo.")
        d = stereo_depth(rgb, read_rgb(frame.right), frame.intrinsics[0], frame.baseline_m)
    else:
        if not frame.lidar:
            raise UserError(f"Frame {frame.name} has no matched LiDAR scan for DEPTH_SOURCE lidar.")
        from ..sensors.pointcloud import read_scan
        fx, fy, cx, cy = frame.intrinsics
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        d = lidar_depth(read_scan(frame.lidar)["xyz"], *frame.lidar_to_camera, K, (h, w))
    k = h // FRAME_SIZE
    d = downsample_sparse(d, k) if k > 1 and h == k * FRAME_SIZE and w == k * FRAME_SIZE else \
        cv2.resize(d, (FRAME_SIZE, FRAME_SIZE), interpolation=cv2.INTER_NEAREST)
    return d, small


def combine(class_probs, road_sidewalk, building_vegetation):
    """Cross-view probabilities (6, ...) averaged with the feature models'."""
    q = class_probs
    f = np.zeros_like(q)
    road_like = q[1] + q[5] + 1e-6
    f[1] = road_sidewalk[1] * q[1] / road_like
    f[5] = road_sidewalk[1] * q[5] / road_like
    f[2] = road_sidewalk[2]
    f[3] = building_vegetation[1]
    f[4] = building_vegetation[2]
    f[0] = np.clip(1.0 - f[1:].sum(0), 0, None)
    f /= f.sum(0, keepdims=True) + 1e-6
    return 0.5 * (q + f)


class Mosaic:
    """Vote accumulators over the output grid, in RAM or memory-mapped."""
    def __init__(self, rows, cols, memory_mb, workdir):
        self.rows, self.cols = rows, cols
        need = rows * cols * (N_CLASSES + 3) * 4
        self.mapped = need > memory_mb * 1024 * 1024
        if self.mapped:
            self._file = tempfile.NamedTemporaryFile(prefix=".street2gis-votes-", dir=workdir)
            mm = np.memmap(self._file, np.float32, "w+", shape=(N_CLASSES + 3, rows, cols))
            self.votes, self.elev, self.weight, self.seen = (mm[:N_CLASSES], mm[N_CLASSES], mm[N_CLASSES + 1],
                                                             mm[N_CLASSES + 2])
        else:
            self.votes = np.zeros((N_CLASSES, rows, cols), np.float32)
            self.elev = np.zeros((rows, cols), np.float32)
            self.weight = np.zeros((rows, cols), np.float32)
            self.seen = np.zeros((rows, cols), np.float32)

    def add(self, r0, c0, probs, elev, mask, seen=None):
        """Votes of one frame's tile at (r0, c0); ``mask`` its per-cell vote weight,
        ``seen`` (bool) the cells its street view reached."""
        r1, c1 = r0 + probs.shape[1], c0 + probs.shape[2]
        a0, b0 = max(r0, 0), max(c0, 0)
        a1, b1 = min(r1, self.rows), min(c1, self.cols)
        if a1 <= a0 or b1 <= b0:
            return
        sl = (slice(a0 - r0, a1 - r0), slice(b0 - c0, b1 - c0))
        m = mask[sl].astype(np.float32)
        self.votes[:, a0:a1, b0:b1] += probs[(slice(None),) + sl] * m
        self.elev[a0:a1, b0:b1] += elev[sl] * m
        self.weight[a0:a1, b0:b1] += m
        if seen is not None:
            self.seen[a0:a1, b0:b1] += seen[sl] & (m > 0)

    def block(self, r0, r1):
        w = np.asarray(self.weight[r0:r1])
        v = np.asarray(self.votes[:, r0:r1])
        cls = v.argmax(0).astype(np.uint8)
        conf = np.where(w > 0, v.max(0) / np.maximum(w, 1e-6), 0)
        cls[w <= 0] = NODATA
        conf = np.where(w > 0, np.round(100 * np.clip(conf, 0, 1)), NODATA).astype(np.uint8)
        elev = np.where(w > 0, np.asarray(self.elev[r0:r1]) / np.maximum(w, 1e-6), ELEV_NODATA)
        seen = np.where(w > 0, np.minimum(np.asarray(self.seen[r0:r1]), 254), NODATA).astype(np.uint8)
        return cls, conf, elev.astype(np.float32), seen


def _tmp_name(path):
    p = Path(path)
    return str(p.with_name(f".{p.stem}.tmp-{os.getpid()}{p.suffix}"))


def _write_rasters(mosaic, transform, crs, paths, progress, block_rows=512):
    """Write classes / confidence / elevation GeoTIFFs to temporary names; returns them."""
    import rasterio
    from rasterio.enums import Resampling
    from ..classes import CLASS_COLORS
    tmps = {k: _tmp_name(v) for k, v in paths.items() if v}
    profile = dict(driver="GTiff", width=mosaic.cols, height=mosaic.rows, count=1, crs=crs,
                   transform=transform, tiled=True, blockxsize=256, blockysize=256, compress="deflate",
                   BIGTIFF="IF_SAFER")
    opened = {}
    try:
        opened["classes"] = rasterio.open(tmps["classes"], "w", dtype="uint8", nodata=NODATA, **profile)
        opened["confidence"] = rasterio.open(tmps["confidence"], "w", dtype="uint8", nodata=NODATA,
                                             **{**profile, "count": 2})
        if "elevation" in tmps:
            opened["elevation"] = rasterio.open(tmps["elevation"], "w", dtype="float32", nodata=ELEV_NODATA,
                                                **profile)
        opened["classes"].write_colormap(1, {c: rgb + (255,) for c, rgb in CLASS_COLORS.items()})
        counts = np.zeros(256, np.int64)
        for r0 in range(0, mosaic.rows, block_rows):
            r1 = min(r0 + block_rows, mosaic.rows)
            cls, conf, elev, seen = mosaic.block(r0, r1)
            counts += np.bincount(cls.ravel(), minlength=256)
            win = rasterio.windows.Window(0, r0, mosaic.cols, r1 - r0)
            opened["classes"].write(cls, 1, window=win)
            opened["confidence"].write(conf, 1, window=win)
            opened["confidence"].write(seen, 2, window=win)
            if "elevation" in opened:
                opened["elevation"].write(elev, 1, window=win)
            progress(r1 / mosaic.rows, "writing rasters")
        opened["classes"].set_band_description(1, "class code")
        opened["confidence"].set_band_description(1, "vote share of the winning class (%)")
        opened["confidence"].set_band_description(2, "street views that saw the cell (frames)")
        if "elevation" in opened:
            opened["elevation"].set_band_description(1, "surface height above street level (m)")
    finally:
        for ds in opened.values():
            ds.close()
    # overviews once the files (and the palette) are complete
    factors = [f for f in (2, 4, 8, 16, 32, 64) if min(mosaic.rows, mosaic.cols) // f >= 32] or [2]
    if min(mosaic.rows, mosaic.cols) >= 4:
        for k, path in tmps.items():
            with rasterio.open(path, "r+") as ds:
                ds.build_overviews(factors, Resampling.mode if k != "elevation" else Resampling.average)
    return tmps, counts


def _remove(paths):
    for p in paths:
        try:
            os.remove(p)
        except OSError:
            pass


def street_to_gis(frames, orthophoto, output_classes, output_elevation=None, output_polygons=None,
                  radius_m=70.0, depth_source="mono", models=None, use_street=True, memory_mb=512,
                  polygon_options=None, frame_spacing_m=0.0, progress=SILENT):
    """Map ``frames`` (list of frames.Frame) on ``orthophoto`` (path).

    Writes ``output_classes`` (uint8 codes, nodata 255, + .qml), its
    confidence band ``<name>_confidence.tif``, ``output_elevation`` (float32,
    m above street level, nodata -9999, + .qml) and ``output_polygons``
    (GeoPackage, or Shapefile by extension, via algorithms.gis.raster_to_polygons).
    ``use_street=False`` maps from the satellite tile alone (the ablation).
    ``frame_spacing_m`` > 0 maps only frames at least that far from the last
    mapped one (a walk at 2 fps gives frames 0.7 m apart).
    Returns a dict of paths, counts, timings (s per frame: depth, cross_view,
    features, other) and warnings."""
    from pyproj import Transformer
    from ..styles import classes_qml, heights_qml
    if depth_source not in DEPTH_SOURCES:
        raise UserError(f"DEPTH_SOURCE must be one of {', '.join(DEPTH_SOURCES)}, not {depth_source!r}.")
    if not radius_m or radius_m <= 0 or not math.isfinite(radius_m):
        raise UserError(f"RADIUS must be a positive number of metres, not {radius_m}.")
    if not frames:
        raise UserError("No frames to map.")
    models = models or Models()
    cross = models.get("cross_view")
    feats = models.get("features")
    cell = float(cross.input_spec("satellite").get("cell_m", 0.5))
    t_start = time.perf_counter()
    ortho = Orthophoto(orthophoto)
    warnings = []
    if ortho.reprojected:
        warnings.append(f"The orthophoto is in a geographic CRS ({ortho.src.crs.to_string()}); it is "
                        f"reprojected on the fly to EPSG:{ortho.crs.to_epsg()}, the outputs' CRS.")
    try:
        to_work = Transformer.from_crs("EPSG:4326", ortho.crs, always_xy=True)
        pos = [to_work.transform(f.lon, f.lat) for f in frames]
        inside = [i for i, (x, y) in enumerate(pos) if ortho.contains(x, y)]
        if len(inside) < len(frames):
            warnings.append(f"{len(frames) - len(inside)} of {len(frames)} frames lie outside the "
                            "orthophoto and were skipped.")
        if not inside:
            left, bottom, right, top = ortho.bounds
            raise UserError(f"No frame lies on the orthophoto (its extent in EPSG:{ortho.crs.to_epsg()} is "
                            f"{left:.1f}, {bottom:.1f} - {right:.1f}, {top:.1f}; the first frame is at "
                            f"{pos[0][0]:.1f}, {pos[0][1]:.1f}). Choose the orthophoto that covers the route.")
        if frame_spacing_m and frame_spacing_m > 0:
            kept, last = [], None
            for i in inside:
                if last is None or math.hypot(pos[i][0] - last[0], pos[i][1] - last[1]) >= frame_spacing_m:
                    kept.append(i)
                    last = pos[i]
            inside = kept
        # output grid: union of the frames' tiles, clipped to the orthophoto, snapped to the cell
        half = int(math.ceil(radius_m / cell))
        side = int(math.ceil(2 * half / 16.0) * 16)
        xs = np.array([pos[i][0] for i in inside])
        ys = np.array([pos[i][1] for i in inside])
        left, bottom, right, top = ortho.bounds
        gx0 = math.floor(max(xs.min() - radius_m, left) / cell) * cell
        gx1 = math.ceil(min(xs.max() + radius_m, right) / cell) * cell
        gy0 = math.floor(max(ys.min() - radius_m, bottom) / cell) * cell
        gy1 = math.ceil(min(ys.max() + radius_m, top) / cell) * cell
        rows, cols = int(round((gy1 - gy0) / cell)), int(round((gx1 - gx0) / cell))
        from rasterio.transform import from_origin
        transform = from_origin(gx0, gy1, cell, cell)
        out_dir = os.path.dirname(os.path.abspath(output_classes))
        os.makedirs(out_dir, exist_ok=True)
        mosaic = Mosaic(rows, cols, memory_mb, out_dir)
        timing = {"depth": 0.0, "cross_view": 0.0, "features": 0.0, "other": 0.0}
        yy, xx = np.mgrid[0:side, 0:side]
        n = len(inside)
        inf_progress = progress.sub(0.0, 0.85)
        for count, i in enumerate(inside):
            inf_progress.check()
            f = frames[i]
            x, y = pos[i]
            t0 = time.perf_counter()
            # tile grid: the frame's position at the tile's centre, snapped to the output grid
            c0 = int(round((x - gx0) / cell)) - side // 2
            r0 = int(round((gy1 - y) / cell)) - side // 2
            tx0, ty0 = gx0 + c0 * cell, gy1 - r0 * cell
            sat, valid = ortho.read(tx0, ty0, cell, side, side)
            circle = (xx + 0.5 - (x - tx0) / cell) ** 2 + (yy + 0.5 - (ty0 - y) / cell) ** 2 <= (radius_m / cell) ** 2
            mask = valid & circle
            street = np.zeros((len(STREET_CHANNELS), side, side), np.float32)
            t1 = time.perf_counter()
            if use_street:
                rgb = read_rgb(f.image)
                h, w = rgb.shape[:2]
                t1 = time.perf_counter()
                depth, small = frame_depth(f, rgb, depth_source, models)
                t2 = time.perf_counter()
                timing["depth"] += t2 - t1
                s = FRAME_SIZE / w
                fx, fy, cx, cy = f.intrinsics
                k = (fx * s, fy * FRAME_SIZE / h, (cx + 0.5) * s - 0.5, (cy + 0.5) * FRAME_SIZE / h - 0.5)
                street = splat(small, depth, k, x, y, f.camera_height_m, f.heading_deg, tx0, ty0, cell,
                               (side, side))
                t1 = time.perf_counter()
            out = cross.run({"satellite": sat[None], "street": street[None]})
            t3 = time.perf_counter()
            timing["cross_view"] += t3 - t1
            probs = softmax(out["class_logits"][0])
            elev = out["elevation"][0, 0] * 10.0
            if feats is not None:
                fo = feats.run({"satellite": sat[None], "classes": probs[None], "elevation": elev[None, None] / 10.0})
                probs = combine(probs, softmax(fo["road_sidewalk"][0]), softmax(fo["building_vegetation"][0]))
            t4 = time.perf_counter()
            timing["features"] += t4 - t3
            # a frame that saw a cell from the street outvotes the frames that only guess it from the tile
            weight = mask * (1.0 + OBSERVED_VOTE_WEIGHT * street[5])
            mosaic.add(r0, c0, probs, elev, weight, street[5] > 0)
            timing["other"] += (time.perf_counter() - t4) + (t1 - t0 if not use_street else 0.0)
            inf_progress((count + 1) / n, f"frame {count + 1}/{n}")
        total = time.perf_counter() - t_start
        timing["other"] = max(total - timing["depth"] - timing["cross_view"] - timing["features"], 0.0)
        per_frame = {k: v / n for k, v in timing.items()}
        if float(np.asarray(mosaic.weight).max()) <= 0:
            raise UserError("The frames' tiles hold no orthophoto pixels (nodata there): nothing was mapped.")
        stem = os.path.splitext(os.path.abspath(output_classes))[0]
        paths = {"classes": os.path.abspath(output_classes), "confidence": stem + "_confidence.tif",
                 "elevation": os.path.abspath(output_elevation) if output_elevation else None}
        try:
            tmps, counts = _write_rasters(mosaic, transform, ortho.crs, paths, progress.sub(0.85, 0.9))
        except BaseException:
            _remove(_tmp_name(v) for v in paths.values() if v)
            raise
    finally:
        ortho.close()
    done = []
    try:
        result = {"frames": len(frames), "frames_mapped": n, "crs": ortho.crs.to_string(),
                  "cell_m": cell, "shape": (rows, cols), "bounds": (gx0, gy0, gx1, gy1),
                  "class_pixels": {int(c): int(counts[c]) for c in range(N_CLASSES) if counts[c]},
                  "seconds_per_frame": per_frame, "depth_source": depth_source,
                  "use_street": use_street, "warnings": warnings, "mapped_memory": mosaic.mapped}
        if output_polygons:
            from ..gis.raster_to_polygons import raster_to_polygons
            opts = dict(polygon_options or {})
            stats = raster_to_polygons(tmps["classes"], output_polygons, progress=progress.sub(0.9, 1.0), **opts)
            result["polygons"] = stats.get("output", output_polygons)
            result["n_polygons"] = stats.get("n_polygons")
            warnings.extend(stats.get("warnings", []))
        for k, tmp in tmps.items():
            os.replace(tmp, paths[k])
            done.append(paths[k])
        with open(stem + ".qml", "w") as fh:
            fh.write(classes_qml())
        if output_elevation:
            with open(os.path.splitext(paths["elevation"])[0] + ".qml", "w") as fh:
                fh.write(heights_qml())
        result.update({k: v for k, v in paths.items() if v})
        return result
    except BaseException:
        _remove(list(tmps.values()))
        raise
