"""The tile map (DESIGN.md contract 3): the generated satellite view of every
mapped frame as a tile of a mosaic, in capture order, plus a lookup layer.

Files: ``<map>.gpkg`` with the point layer ``tiles`` (EPSG:4326; tile number,
frame, time, heading, landmarks seen, metric x/y) and the table
``tilemap_info`` (key -> JSON), and the folder ``<map>_tiles/`` beside it with
``mosaic.png`` (the views as generated, heading-aligned: the thesis's mosaic)
and ``mosaic_north.png`` (the same tiles turned north-up with the frame's
heading). Tile n (1-based) sits at row (n-1) // row_steps, column
(n-1) % row_steps, so TileNumber = (y // step) * row_steps + x // step + 1.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import session as ses
from ..camera.images import read_rgb
from ..geo import utm_epsg
from ..geopackage import atomic_gpkg, ogr_modules, write_columns
from ..progress import SILENT, UserError
from .views import footprint_centre, to_north_up

FORMAT = "street2gis-tilemap"
FORMAT_VERSION = 1
TILES = "tiles"
INFO = "tilemap_info"


def tiles_folder(gpkg):
    gpkg = Path(gpkg)
    return gpkg.with_name(gpkg.stem + "_tiles")


def metric_crs(lat, lon):
    return utm_epsg(lat=float(np.nanmedian(lat)), lon=float(np.nanmedian(lon)))


def session_frames(session_gpkg, stream="stereo"):
    """Frames of a session's ``frames_<stream>`` layer: dict with path, frame,
    time_ns, heading, lat, lon (NaN without a position)."""
    info = ses.read_info(session_gpkg)
    name = ses.frames_layer(stream)
    if name not in ses.layer_names(session_gpkg):
        raise UserError(f"{session_gpkg} has no layer {name}: street2sat needs the street images of "
                        f"the '{stream}' stream (import a recording with a stereo camera).")
    cols = ses.read_layer(session_gpkg, name)
    recording = Path(info.get("recording", Path(session_gpkg).parent))
    folder = recording / stream if (recording / stream).is_dir() else recording
    n = len(cols["frame"])
    lat = cols.get("lat", cols.get("geom_lat", np.full(n, np.nan)))
    lon = cols.get("lon", cols.get("geom_lon", np.full(n, np.nan)))
    return {"path": [folder / str(f) for f in cols["file"]], "frame": cols["frame"],
            "time_ns": cols["host_time_ns"], "heading": cols.get("heading", np.full(n, np.nan)),
            "lat": np.asarray(lat, float), "lon": np.asarray(lon, float)}


def run_models(paths, generator, landmarks, progress=SILENT, batch=32):
    """Decode, generate and segment. Returns (ok mask, views, landmark lists)."""
    from .landmarks import landmarks_seen
    n = len(paths)
    ok = np.zeros(n, bool)
    views = np.zeros((n, generator.px, generator.px, 3), np.uint8)
    seen = [[] for _ in range(n)]
    for start in range(0, n, batch):
        idx, imgs, imgs_lm = [], [], []
        for i in range(start, min(start + batch, n)):
            img = read_rgb(paths[i], generator.input_px, skip_bad=True)
            if img is None:
                continue
            idx.append(i)
            imgs.append(img)
            if landmarks is not None:
                imgs_lm.append(img if landmarks.input_px == generator.input_px
                               else read_rgb(paths[i], landmarks.input_px, skip_bad=True))
        if idx:
            ok[idx] = True
            views[idx] = generator(np.stack(imgs))
            if landmarks is not None:
                for i, cmap in zip(idx, landmarks(np.stack(imgs_lm))):
                    seen[i] = landmarks_seen(cmap)
        progress(min(start + batch, n) / max(n, 1), f"generated {min(start + batch, n)}/{n} views")
    return ok, views, seen


def mosaic(views, row_steps):
    n, px = len(views), views.shape[1]
    rows = max(1, math.ceil(n / row_steps))
    out = np.zeros((rows * px, row_steps * px, 3), np.uint8)
    for i, v in enumerate(views):
        r, c = divmod(i, row_steps)
        out[r * px:(r + 1) * px, c * px:(c + 1) * px] = v
    return out


def unmosaic(image, count, px, row_steps):
    out = np.zeros((count, px, px, 3), np.uint8)
    for i in range(count):
        r, c = divmod(i, row_steps)
        out[i] = image[r * px:(r + 1) * px, c * px:(c + 1) * px]
    return out


def build_tilemap(session_gpkg, output_gpkg, generator_path=None, landmarks_path=None,
                  stream="stereo", progress=SILENT):
    """Build the tile map of a mapping run; returns a summary dict."""
    from pyproj import Transformer

    from .models import Generator, LandmarkModel
    output_gpkg = Path(output_gpkg)
    if output_gpkg.suffix.lower() != ".gpkg":
        raise UserError(f"The tile map must be a GeoPackage (.gpkg), not {output_gpkg.name}.")
    gen, lm = Generator(generator_path), LandmarkModel(landmarks_path)
    fr = session_frames(session_gpkg, stream)
    placed = np.isfinite(fr["lat"]) & np.isfinite(fr["lon"]) & np.isfinite(fr["heading"])
    if not placed.any():
        raise UserError(f"No frame of {session_gpkg} has a position and heading: a mapping run needs "
                        "geotagged frames (GNSS).")
    keep = np.nonzero(placed)[0]
    progress(0.02, f"{len(keep)} of {len(placed)} frames have a position")
    ok, views, seen = run_models([fr["path"][i] for i in keep], gen, lm, progress.sub(0.02, 0.85))
    bad = int((~ok).sum())
    if not ok.any():
        raise UserError(f"None of the {len(keep)} images of {session_gpkg} decodes; check the recording "
                        f"folder {Path(fr['path'][0]).parent}.")
    keep, views, seen = keep[ok], views[ok], [s for s, o in zip(seen, ok) if o]
    lat, lon, heading = fr["lat"][keep], fr["lon"][keep], fr["heading"][keep]
    epsg = metric_crs(lat, lon)
    x, y = Transformer.from_crs(4326, epsg, always_xy=True).transform(lon, lat)
    fx, fy = footprint_centre(np.asarray(x), np.asarray(y), heading, gen.ahead_m)
    north = np.stack([to_north_up(v, h) for v, h in zip(views, heading)])
    n = len(keep)
    row_steps = max(1, math.ceil(math.sqrt(n)))
    folder = tiles_folder(output_gpkg)
    folder.mkdir(parents=True, exist_ok=True)
    for name, arr in (("mosaic.png", mosaic(views, row_steps)), ("mosaic_north.png", mosaic(north, row_steps))):
        tmp = folder / f".{name}.tmp.png"
        cv2.imwrite(str(tmp), arr[:, :, ::-1])
        tmp.replace(folder / name)
    from .composite import build_composite, write_composite
    write_composite(folder / "generated_map.tif",
                    build_composite(north, fx, fy, gen.side_m / gen.px), epsg)
    progress(0.85, "projecting the ground")
    from .ground import GROUND_RES, GroundProjector, build_ground_map, write_ground_map
    projector = GroundProjector()
    imgs, depths, _ = projector.images([fr["path"][i] for i in keep])
    write_ground_map(folder / "ground_map.tif", build_ground_map(
        [projector.project(im, d, h) for im, d, h in zip(imgs, depths, heading)], x, y, GROUND_RES,
        projector.half_m), epsg)
    progress(0.9, "writing the lookup layer")
    tile = np.arange(1, n + 1)
    cols = {"tile": tile, "frame": fr["frame"][keep], "host_time_ns": fr["time_ns"][keep],
            "heading": heading, "landmarks": np.array([",".join(map(str, s)) for s in seen], dtype=object),
            "n_landmarks": np.array([len(s) for s in seen]), "x": np.asarray(x, float), "y": np.asarray(y, float),
            "footprint_x": fx, "footprint_y": fy, "mosaic_row": (tile - 1) // row_steps,
            "mosaic_col": (tile - 1) % row_steps, "lat": lat, "lon": lon,
            "file": np.array([str(fr["path"][i]) for i in keep], dtype=object)}
    info = {"format": FORMAT, "format_version": FORMAT_VERSION, "count": n, "tile_px": gen.px,
            "step": gen.px, "row_steps": row_steps, "crs_epsg": epsg, "view": gen.info()["view"],
            "mosaic": f"{folder.name}/mosaic.png", "mosaic_north": f"{folder.name}/mosaic_north.png",
            "generated_map": f"{folder.name}/generated_map.tif",
            "ground_map": f"{folder.name}/ground_map.tif",
            "ground": projector.settings(),
            "generator": gen.info(), "landmarks": lm.info(), "source": str(session_gpkg), "stream": stream,
            "skipped_no_position": int((~placed).sum()), "skipped_undecodable": bad}
    ogr, _ = ogr_modules()
    with atomic_gpkg(output_gpkg) as tmp:
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(tmp))
        try:
            write_columns(ds, TILES, cols, (lon, lat))
            keys = list(info)
            write_columns(ds, INFO, {"key": np.array(keys, dtype=object),
                                        "value": np.array([json.dumps(info[k]) for k in keys], dtype=object)},
                             None, time_field="")
        finally:
            ds = None
    progress(1.0, f"tile map of {n} tiles")
    return {"tiles": n, "skipped_no_position": info["skipped_no_position"], "skipped_undecodable": bad,
            "mosaic": str(folder / "mosaic.png"), "output": str(output_gpkg)}


@dataclass
class TileMap:
    info: dict
    tiles: dict              # columns of the lookup layer
    landmarks: list          # per tile: set of landmark classes
    mosaic: np.ndarray       # heading-aligned (thesis)
    views_north: np.ndarray  # (N, px, px, 3)
    composite: object = None  # composite.Composite: the generated map
    ground: object = None     # ground.GroundMap: the projected ground (None in tile maps made before it)

    @property
    def count(self):
        return len(self.tiles["tile"])


def load_tilemap(gpkg):
    from ..session import open_geopackage
    gpkg = Path(gpkg)
    ds = open_geopackage(gpkg, "Tile map", "Build tile map", (TILES, INFO))
    info = {f.GetField("key"): json.loads(f.GetField("value")) for f in ds.GetLayerByName(INFO)}
    layer = ds.GetLayerByName(TILES)
    defn = layer.GetLayerDefn()
    names = [defn.GetFieldDefn(i).GetName() for i in range(defn.GetFieldCount())]
    rows = [[f.GetField(n) for n in names] for f in layer]
    ds = None
    if not rows:
        raise UserError(f"Tile map {gpkg} holds no tiles: the mapping run had no usable frame.")
    text = ("landmarks", "file", "time_utc")
    tiles = {n: np.array([r[i] for r in rows], dtype=object if n in text else float)
             for i, n in enumerate(names)}
    tiles["tile"] = tiles["tile"].astype(int)
    order = np.argsort(tiles["tile"])
    tiles = {k: v[order] for k, v in tiles.items()}
    folder = gpkg.parent
    images = {}
    for key in ("mosaic", "mosaic_north"):
        path = folder / info[key]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise UserError(f"The tile map's mosaic {path} is missing or does not decode; rebuild the tile map.")
        images[key] = np.ascontiguousarray(img[:, :, ::-1])
    px, rs = int(info["tile_px"]), int(info["row_steps"])
    lms = [set(int(v) for v in str(s or "").split(",") if v) for s in tiles["landmarks"]]
    from .composite import read_composite
    comp_path = folder / info.get("generated_map", "")
    if not comp_path.is_file():
        raise UserError(f"The tile map's generated map {comp_path} is missing; rebuild the tile map.")
    ground = None
    if info.get("ground_map"):
        from .ground import read_ground_map
        ground_path = folder / info["ground_map"]
        if not ground_path.is_file():
            raise UserError(f"The tile map's ground map {ground_path} is missing; rebuild the tile map.")
        ground = read_ground_map(ground_path)
    return TileMap(info, tiles, lms, images["mosaic"], unmosaic(images["mosaic_north"], len(order), px, rs),
                   read_composite(comp_path), ground)
