"""Build the tile map of a mapping run: every geotagged frame through the
generator and the landmark model (its tile and the landmarks it saw), the
north-up views pasted into the generated map, every street image projected
onto the ground into the ground map; written by ``tilemap.write_tilemap``.

``append=True`` extends an existing tile map with another ride: only the new
ride's frames go through the models and the depth projection; its tiles are
numbered after the map's, the generated map is pasted again from all the
north-up views, the two ground maps are merged cell by cell
(``ground.merge_ground_maps``) and the shortlist index is fitted again on the
result. The map and the ride must fit together (same format, metric CRS,
models, projection settings and stream; no frame twice); the whole tile map
is written anew under temporary names and renamed into place at the end, so
a failed append leaves the map as it was."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pyproj import Transformer

from ..progress import SILENT, UserError
from .composite import build_composite
from .frames import StreetFrames, generate_views, session_frames
from .ground import GROUND_RES, GroundProjector, build_ground_map
from .models import Generator, LandmarkModel
from .ground import merge_ground_maps
from .tilemap import FORMAT, FORMAT_VERSION, MOSAIC, load_tilemap, metric_crs, tiles_folder, unmosaic, write_tilemap
from .views import footprint_centre, to_north_up


@dataclass
class TilemapSummary:
    tiles: int
    skipped_no_position: int    # frames without a position or heading
    skipped_undecodable: int    # images that do not decode
    mosaic: str                 # path of mosaic.png
    output: str                 # the tile map GeoPackage
    appended_to: int = 0        # tiles the map had before this ride was appended (0: a new map)


def build_tilemap(session_gpkg, output_gpkg, *, generator_path=None, landmarks_path=None, stream="stereo",
                  generate=None, append=False, progress=SILENT):
    """The tile map of the mapping run ``session_gpkg`` (a path, or a list of sessions mapped one after
    the other), written to ``output_gpkg``. ``generate``: how the views are made (default
    frames.generate_views; algorithms/scaling makes them on Dask). ``append``: extend the tile map
    ``output_gpkg`` with these runs when it exists (module doc); a new map when it does not."""
    output_gpkg = Path(output_gpkg)
    if output_gpkg.suffix.lower() != ".gpkg":
        raise UserError(f"The tile map must be a GeoPackage (.gpkg), not {output_gpkg.name}.")
    gen, lm = Generator(generator_path), LandmarkModel(landmarks_path)
    base = load_tilemap(output_gpkg) if append and output_gpkg.exists() else None
    sessions = [session_gpkg] if isinstance(session_gpkg, (str, Path)) else list(session_gpkg)
    frames = _sessions_frames(sessions, stream)
    session_gpkg = ";".join(map(str, sessions))
    placed = np.isfinite(frames.lat) & np.isfinite(frames.lon) & np.isfinite(frames.heading)
    if not placed.any():
        raise UserError(f"No frame of {session_gpkg} has a position and heading: a mapping run needs "
                        "geotagged frames (GNSS).")
    keep = np.nonzero(placed)[0]
    projector = GroundProjector()
    if base is not None:     # before the models run: a ride that does not fit fails at once
        check_appendable(base, output_gpkg, gen=gen, lm=lm, ground=projector.settings(), stream=stream,
                         epsg=metric_crs(frames.lat[keep], frames.lon[keep]),
                         files=[str(frames.paths[i]) for i in keep], source=session_gpkg)
    progress(0.02, f"{len(keep)} of {len(placed)} frames have a position")
    generated = (generate or generate_views)([frames.paths[i] for i in keep], generator=gen, landmarks=lm,
                                             progress=progress.sub(0.02, 0.8))
    ok = generated.ok
    if not ok.any():
        raise UserError(f"None of the {len(keep)} images of {session_gpkg} decodes; check the recording "
                        f"folder {Path(frames.paths[0]).parent}.")
    keep, views, seen = keep[ok], generated.views[ok], [s for s, o in zip(generated.seen, ok) if o]
    lat, lon, heading = frames.lat[keep], frames.lon[keep], frames.heading[keep]
    paths = [frames.paths[i] for i in keep]
    epsg = base.crs_epsg if base is not None else metric_crs(lat, lon)
    x, y = (np.asarray(v, float) for v in Transformer.from_crs(4326, epsg, always_xy=True).transform(lon, lat))
    fx, fy = footprint_centre(x, y, heading, gen.ahead_m)
    north = np.stack([to_north_up(v, h) for v, h in zip(views, heading)])
    progress(0.8, "projecting the ground")
    imgs, depths, _ = projector.images(paths)
    ground_map = build_ground_map([projector.project(im, d, h) for im, d, h in zip(imgs, depths, heading)],
                                  x, y, GROUND_RES, projector.half_m)
    progress(0.9, "writing the lookup layer")
    tiles = {"frame": frames.frame[keep], "host_time_ns": frames.time_ns[keep], "heading": heading,
             "landmarks": np.array([",".join(map(str, s)) for s in seen], dtype=object),
             "n_landmarks": np.array([len(s) for s in seen]), "x": x, "y": y, "footprint_x": fx, "footprint_y": fy,
             "lat": lat, "lon": lon, "file": np.array([str(p) for p in paths], dtype=object)}
    skipped_no_position, skipped_undecodable = int((~placed).sum()), int((~ok).sum())
    source, before = str(session_gpkg), 0
    if base is not None:
        before = base.count
        old = base.columns
        tiles = {k: np.concatenate([np.asarray(old[k]).astype(np.asarray(v).dtype, copy=False), v])
                 for k, v in tiles.items()}
        views = np.concatenate([unmosaic(base.mosaic, base.count, int(base.info["tile_px"]),
                                         int(base.info["row_steps"])), views])
        north = np.concatenate([base.views_north, north])
        ground_map = merge_ground_maps(base.ground, ground_map)
        lat, lon, fx, fy = tiles["lat"], tiles["lon"], tiles["footprint_x"], tiles["footprint_y"]
        source = f"{base.info.get('source', '')};{source}"
        skipped_no_position += int(base.info.get("skipped_no_position", 0))
        skipped_undecodable += int(base.info.get("skipped_undecodable", 0))
    composite = build_composite(north, fx, fy, gen.side_m / gen.px)
    write_tilemap(output_gpkg, tiles=tiles, lon=lon, lat=lat, views=views, views_north=north, composite=composite,
                  ground_map=ground_map, crs_epsg=epsg, view=gen.info()["view"],
                  about={"ground": projector.settings(), "generator": gen.info(), "landmarks": lm.info(),
                         "source": source, "stream": stream, "skipped_no_position": skipped_no_position,
                         "skipped_undecodable": skipped_undecodable})
    n = len(tiles["x"])
    progress(1.0, f"tile map of {n} tiles" + (f" ({before} + {n - before} appended)" if base is not None else ""))
    return TilemapSummary(tiles=n, skipped_no_position=skipped_no_position,
                          skipped_undecodable=skipped_undecodable, mosaic=str(tiles_folder(output_gpkg) / MOSAIC),
                          output=str(output_gpkg), appended_to=before)


def check_appendable(base, path, *, gen, lm, ground, stream, epsg, files, source):
    """Raise a UserError saying why the ride cannot extend the tile map ``base`` (read from
    ``path``): another format, no ground map, other models or projection settings, another
    stream, another metric CRS, or frames already in the map."""
    info = base.info
    rebuild = "build a new tile map of both rides at once (INPUT 'a.gpkg;b.gpkg') or append to another OUTPUT"
    if info.get("format") != FORMAT or info.get("format_version") != FORMAT_VERSION:
        raise UserError(f"{path} is tile map format {info.get('format')!r} version {info.get('format_version')}; "
                        f"this version appends to {FORMAT!r} version {FORMAT_VERSION} only: {rebuild}.")
    if base.ground is None:
        raise UserError(f"{path} was built before tile maps had a ground map; it cannot be extended: {rebuild}.")

    def model_differs(what, stored, used, keys, parameter):
        differs = [k for k in keys if stored.get(k) != used.get(k)]
        if differs:
            raise UserError(f"{path} was built with the {what} {stored.get('file')!r} (version {stored.get('version')}), "
                            f"this run uses {used.get('file')!r} (version {used.get('version')}; differs in "
                            f"{', '.join(differs)}): tiles of two models do not match each other. Append with "
                            f"the map's model ({parameter}) or {rebuild}.")
    model_differs("generator", info.get("generator", {}), gen.info(), ("file", "task", "version", "training_data",
                                                                        "view"), "GENERATOR")
    model_differs("landmark model", info.get("landmarks", {}), lm.info(), ("file", "task", "version", "classes"),
                  "LANDMARKS")
    stored_ground = info.get("ground", {})
    differs = [k for k in ground if stored_ground.get(k) != ground[k]]
    if differs:
        raise UserError(f"{path}'s ground map was projected with other settings ({', '.join(differs)}: "
                        f"{ {k: stored_ground.get(k) for k in differs} } against { {k: ground[k] for k in differs} }): "
                        f"{rebuild}.")
    if info.get("stream", "stereo") != stream:
        raise UserError(f"{path} maps the {info.get('stream')!r} images, this run the {stream!r} ones: {rebuild}.")
    if int(info["crs_epsg"]) != int(epsg):
        raise UserError(f"{source} lies in EPSG:{epsg}, the tile map {path} in EPSG:{info['crs_epsg']} (another "
                        f"UTM zone): the two rides do not make one metric map; build a tile map for each.")
    already = set(map(str, base.tiles["file"])).intersection(files)
    if already:
        raise UserError(f"{len(already)} of the {len(files)} frames of {source} are in the tile map {path} already "
                        f"(e.g. {sorted(already)[0]}): a ride is appended once.")


def _sessions_frames(sessions, stream):
    """The frames of ``sessions``, one after the other."""
    parts = [session_frames(s, stream=stream) for s in sessions]
    if len(parts) == 1:
        return parts[0]
    return StreetFrames(paths=[p for part in parts for p in part.paths],
                        **{k: np.concatenate([getattr(part, k) for part in parts])
                           for k in ("frame", "time_ns", "heading", "lat", "lon")})
