"""Build the tile map of a mapping run: every geotagged frame through the
generator and the landmark model (its tile and the landmarks it saw), the
north-up views pasted into the generated map, every street image projected
onto the ground into the ground map; written by ``tilemap.write_tilemap``."""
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
from .tilemap import MOSAIC, metric_crs, tiles_folder, write_tilemap
from .views import footprint_centre, to_north_up


@dataclass
class TilemapSummary:
    tiles: int
    skipped_no_position: int    # frames without a position or heading
    skipped_undecodable: int    # images that do not decode
    mosaic: str                 # path of mosaic.png
    output: str                 # the tile map GeoPackage


def build_tilemap(session_gpkg, output_gpkg, *, generator_path=None, landmarks_path=None, stream="stereo",
                  generate=None, progress=SILENT):
    """The tile map of the mapping run ``session_gpkg`` (a path, or a list of sessions mapped one after
    the other), written to ``output_gpkg``. ``generate``: how the views are made (default
    frames.generate_views; algorithms/scaling makes them on Dask)."""
    output_gpkg = Path(output_gpkg)
    if output_gpkg.suffix.lower() != ".gpkg":
        raise UserError(f"The tile map must be a GeoPackage (.gpkg), not {output_gpkg.name}.")
    gen, lm = Generator(generator_path), LandmarkModel(landmarks_path)
    sessions = [session_gpkg] if isinstance(session_gpkg, (str, Path)) else list(session_gpkg)
    frames = _sessions_frames(sessions, stream)
    session_gpkg = ";".join(map(str, sessions))
    placed = np.isfinite(frames.lat) & np.isfinite(frames.lon) & np.isfinite(frames.heading)
    if not placed.any():
        raise UserError(f"No frame of {session_gpkg} has a position and heading: a mapping run needs "
                        "geotagged frames (GNSS).")
    keep = np.nonzero(placed)[0]
    progress(0.02, f"{len(keep)} of {len(placed)} frames have a position")
    generated = (generate or generate_views)([frames.paths[i] for i in keep], generator=gen, landmarks=lm,
                                             progress=progress.sub(0.02, 0.85))
    ok = generated.ok
    if not ok.any():
        raise UserError(f"None of the {len(keep)} images of {session_gpkg} decodes; check the recording "
                        f"folder {Path(frames.paths[0]).parent}.")
    keep, views, seen = keep[ok], generated.views[ok], [s for s, o in zip(generated.seen, ok) if o]
    lat, lon, heading = frames.lat[keep], frames.lon[keep], frames.heading[keep]
    paths = [frames.paths[i] for i in keep]
    epsg = metric_crs(lat, lon)
    x, y = (np.asarray(v, float) for v in Transformer.from_crs(4326, epsg, always_xy=True).transform(lon, lat))
    fx, fy = footprint_centre(x, y, heading, gen.ahead_m)
    north = np.stack([to_north_up(v, h) for v, h in zip(views, heading)])
    composite = build_composite(north, fx, fy, gen.side_m / gen.px)
    progress(0.85, "projecting the ground")
    projector = GroundProjector()
    imgs, depths, _ = projector.images(paths)
    ground_map = build_ground_map([projector.project(im, d, h) for im, d, h in zip(imgs, depths, heading)],
                                  x, y, GROUND_RES, projector.half_m)
    progress(0.9, "writing the lookup layer")
    tiles = {"frame": frames.frame[keep], "host_time_ns": frames.time_ns[keep], "heading": heading,
             "landmarks": np.array([",".join(map(str, s)) for s in seen], dtype=object),
             "n_landmarks": np.array([len(s) for s in seen]), "x": x, "y": y, "footprint_x": fx, "footprint_y": fy,
             "lat": lat, "lon": lon, "file": np.array([str(p) for p in paths], dtype=object)}
    skipped_no_position, skipped_undecodable = int((~placed).sum()), int((~ok).sum())
    write_tilemap(output_gpkg, tiles=tiles, lon=lon, lat=lat, views=views, views_north=north, composite=composite,
                  ground_map=ground_map, crs_epsg=epsg, view=gen.info()["view"],
                  about={"ground": projector.settings(), "generator": gen.info(), "landmarks": lm.info(),
                         "source": str(session_gpkg), "stream": stream, "skipped_no_position": skipped_no_position,
                         "skipped_undecodable": skipped_undecodable})
    progress(1.0, f"tile map of {len(keep)} tiles")
    return TilemapSummary(tiles=len(keep), skipped_no_position=skipped_no_position,
                          skipped_undecodable=skipped_undecodable, mosaic=str(tiles_folder(output_gpkg) / MOSAIC),
                          output=str(output_gpkg))


def _sessions_frames(sessions, stream):
    """The frames of ``sessions``, one after the other."""
    parts = [session_frames(s, stream=stream) for s in sessions]
    if len(parts) == 1:
        return parts[0]
    return StreetFrames(paths=[p for part in parts for p in part.paths],
                        **{k: np.concatenate([getattr(part, k) for part in parts])
                           for k in ("frame", "time_ns", "heading", "lat", "lon")})
