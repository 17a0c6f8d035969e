"""The tile map format (DESIGN.md contract 3, docs/tilemap-format.md): the
generated satellite view of every mapped frame as a tile of a mosaic, in
capture order, plus a lookup layer. Reading and writing only; ``build.py``
makes one.

Files: ``<map>.gpkg`` with the point layer ``tiles`` (EPSG:4326; tile number,
frame, time, heading, landmarks seen, metric x/y) and the table
``tilemap_info`` (key -> JSON), and the folder ``<map>_tiles/`` beside it with
``mosaic.png`` (the views as generated, heading-aligned: the thesis's mosaic),
``mosaic_north.png`` (the same tiles turned north-up with the frame's
heading), ``generated_map.tif`` (``composite.py``), ``ground_map.tif``
(``ground.py``) and ``ground_index.npz``: the shortlist index of the ground
search (``ground_search.GroundSearch.arrays``: anchors, PCA basis,
descriptors, IVF lists), fitted once when the map is written instead of on
every load; a tile map without it, or fitted with other settings, has it
rebuilt on load. Tile n (1-based) sits at row (n-1) // row_steps, column
(n-1) % row_steps, so TileNumber = (y // step) * row_steps + x // step + 1.
"""
from __future__ import annotations

import contextlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pyproj import Transformer

from ..atomic import atomic_path
from ..geo import utm_epsg
from ..geopackage import atomic_gpkg, ogr_modules, open_geopackage, write_columns
from ..progress import UserError
from .composite import Composite, read_composite, write_composite
from .ground import HALF_M, GroundMap, read_ground_map, write_ground_map
from .ground_search import GroundSearch, index_settings

FORMAT = "street2gis-tilemap"
FORMAT_VERSION = 1
TILES = "tiles"
INFO = "tilemap_info"
MOSAIC, MOSAIC_NORTH = "mosaic.png", "mosaic_north.png"
GENERATED_MAP, GROUND_MAP, GROUND_INDEX = "generated_map.tif", "ground_map.tif", "ground_index.npz"
TEXT_COLUMNS = ("landmarks", "file", "time_utc")


def tiles_folder(gpkg):
    gpkg = Path(gpkg)
    return gpkg.with_name(gpkg.stem + "_tiles")


def metric_crs(lat, lon):
    """EPSG code of the tile map's metric CRS: the UTM zone of the mapped frames."""
    return utm_epsg(lat=float(np.nanmedian(lat)), lon=float(np.nanmedian(lon)))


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


@dataclass
class TileMap:
    info: dict
    tiles: dict              # columns of the lookup layer
    landmarks: list          # per tile: set of landmark classes
    mosaic: np.ndarray       # heading-aligned (thesis)
    views_north: np.ndarray  # (N, px, px, 3)
    composite: Composite = None  # the generated map
    ground: GroundMap = None     # the projected ground (None in tile maps made before it)
    ground_index: dict = None    # the stored shortlist index (GroundSearch.arrays); None: fitted on use
    columns: dict = None         # the lookup layer as stored (read_tile_columns: integers kept), for an append

    @property
    def count(self):
        return len(self.tiles["tile"])

    @property
    def crs_epsg(self):
        return int(self.info["crs_epsg"])

    def to_metric(self, lat, lon):
        x, y = Transformer.from_crs(4326, self.crs_epsg, always_xy=True).transform(lon, lat)
        return np.asarray(x, float), np.asarray(y, float)

    def to_wgs84(self, x, y):
        lon, lat = Transformer.from_crs(self.crs_epsg, 4326, always_xy=True).transform(x, y)
        return np.asarray(lat, float), np.asarray(lon, float)


TILE_COLUMNS = ("tile", "frame", "host_time_ns", "heading", "landmarks", "n_landmarks", "x", "y", "footprint_x",
                "footprint_y", "mosaic_row", "mosaic_col", "lat", "lon", "file")


def write_tilemap(gpkg, *, tiles, lon, lat, views, views_north, composite, ground_map, crs_epsg, view, about):
    """Write a tile map: the lookup layer ``tiles`` (columns, at lon/lat), the two
    mosaics of the heading-aligned and north-up views, the generated map, the
    ground map and its shortlist index in the tiles folder, and ``tilemap_info``:
    the format's keys, then ``about`` (models, projection settings, source).
    Returns the info written.

    All or nothing: every file is written under a temporary name first and the
    set is renamed into place only once all of them are complete (the
    GeoPackage last), so a failed or cancelled write, a rebuild or an append,
    leaves the tile map that was there as it was."""
    gpkg = Path(gpkg)
    n, px = len(views), views.shape[1]
    row_steps = max(1, math.ceil(math.sqrt(n)))
    folder = tiles_folder(gpkg)
    folder.mkdir(parents=True, exist_ok=True)
    ogr, _ = ogr_modules()
    with contextlib.ExitStack() as stack:
        # entered first, so renamed last: the GeoPackage names the folder's files
        gpkg_tmp = stack.enter_context(atomic_gpkg(gpkg))
        staged = {name: stack.enter_context(atomic_path(folder / name))
                  for name in (MOSAIC, MOSAIC_NORTH, GENERATED_MAP, GROUND_MAP, GROUND_INDEX)}
        for name, arr in ((MOSAIC, mosaic(views, row_steps)), (MOSAIC_NORTH, mosaic(views_north, row_steps))):
            if not cv2.imwrite(str(staged[name]), arr[:, :, ::-1]):
                raise UserError(f"Could not write the tile map's {name} in {folder}.")
        write_composite(staged[GENERATED_MAP], composite, crs_epsg)
        write_ground_map(staged[GROUND_MAP], ground_map, crs_epsg)
        # fitted on the map as it reads back, so a stored index equals one rebuilt on load
        half = float(about.get("ground", {}).get("half_m", HALF_M))
        search = GroundSearch(read_ground_map(staged[GROUND_MAP]), (np.asarray(tiles["x"], float),
                                                                   np.asarray(tiles["y"], float)), half)
        with open(staged[GROUND_INDEX], "wb") as f:
            np.savez(f, **search.arrays())
        tile = np.arange(1, n + 1)
        columns = {"tile": tile, **tiles, "mosaic_row": (tile - 1) // row_steps, "mosaic_col": (tile - 1) % row_steps}
        columns = {k: columns[k] for k in TILE_COLUMNS}
        info = {"format": FORMAT, "format_version": FORMAT_VERSION, "count": n, "tile_px": px,
                "step": px, "row_steps": row_steps, "crs_epsg": crs_epsg, "view": view,
                "mosaic": f"{folder.name}/{MOSAIC}", "mosaic_north": f"{folder.name}/{MOSAIC_NORTH}",
                "generated_map": f"{folder.name}/{GENERATED_MAP}", "ground_map": f"{folder.name}/{GROUND_MAP}",
                "ground_index": f"{folder.name}/{GROUND_INDEX}", "ground_index_settings": index_settings(half),
                **about}
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(gpkg_tmp))
        try:
            write_columns(ds, TILES, columns, (lon, lat))
            keys = list(info)
            write_columns(ds, INFO, {"key": np.array(keys, dtype=object),
                                     "value": np.array([json.dumps(info[k]) for k in keys], dtype=object)},
                          None, time_field="")
        finally:
            ds = None
    return info


def read_tile_columns(ds):
    """The ``tiles`` layer of an open tile map as columns in capture order: integer fields
    as int64 (``frame``, ``host_time_ns``: nanoseconds do not fit a float), text as
    objects, the rest as float."""
    ogr, _ = ogr_modules()
    layer = ds.GetLayerByName(TILES)
    defn = layer.GetLayerDefn()
    fields = [defn.GetFieldDefn(i) for i in range(defn.GetFieldCount())]
    rows = [[f.GetField(fd.GetName()) for fd in fields] for f in layer]
    out = {}
    for i, fd in enumerate(fields):
        name, values = fd.GetName(), [r[i] for r in rows]
        if name in TEXT_COLUMNS or fd.GetType() in (ogr.OFTString, ogr.OFTDateTime):
            out[name] = np.array(values, dtype=object)
        elif fd.GetType() in (ogr.OFTInteger, ogr.OFTInteger64) and None not in values:
            out[name] = np.array(values, dtype=np.int64)
        else:
            out[name] = np.array([np.nan if v is None else v for v in values], dtype=float)
    if rows:
        order = np.argsort(out["tile"], kind="stable")
        out = {k: v[order] for k, v in out.items()}
    return out


def load_tilemap(gpkg):
    gpkg = Path(gpkg)
    ds = open_geopackage(gpkg, "Tile map", "Build tile map", (TILES, INFO))
    info = {f.GetField("key"): json.loads(f.GetField("value")) for f in ds.GetLayerByName(INFO)}
    raw = read_tile_columns(ds)
    ds = None
    if not raw or not len(raw["tile"]):
        raise UserError(f"Tile map {gpkg} holds no tiles: the mapping run had no usable frame.")
    tiles = {n: v if n in TEXT_COLUMNS else v.astype(float) for n, v in raw.items()}
    tiles["tile"] = raw["tile"].astype(int)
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
    comp_path = folder / info.get("generated_map", "")
    if not comp_path.is_file():
        raise UserError(f"The tile map's generated map {comp_path} is missing; rebuild the tile map.")
    ground = None
    if info.get("ground_map"):
        ground_path = folder / info["ground_map"]
        if not ground_path.is_file():
            raise UserError(f"The tile map's ground map {ground_path} is missing; rebuild the tile map.")
        ground = read_ground_map(ground_path)
    return TileMap(info=info, tiles=tiles, landmarks=lms, mosaic=images["mosaic"],
                   views_north=unmosaic(images["mosaic_north"], len(tiles["tile"]), px, rs),
                   composite=read_composite(comp_path), ground=ground, ground_index=_stored_index(folder, info),
                   columns=raw)


def _stored_index(folder, info):
    """The stored shortlist index when the tile map has one fitted with this version's
    settings; None (fitted on use) otherwise."""
    path = folder / str(info.get("ground_index", ""))
    half = float(info.get("ground", {}).get("half_m", HALF_M))
    if not info.get("ground_index") or info.get("ground_index_settings") != index_settings(half) \
            or not path.is_file():
        return None
    try:
        with np.load(path) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError) as err:
        raise UserError(f"The tile map's shortlist index {path} does not read ({err}); rebuild the tile map, "
                        "or delete the file to have it fitted on every load.") from err
