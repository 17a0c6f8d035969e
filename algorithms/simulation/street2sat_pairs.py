"""Held-out evaluation pairs in the simulated world: a mapping recording
(clockwise) and a query recording (counter-clockwise) of the same loop of a
held-out seed, imported into session GeoPackages."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..io.recording_reader import import_recording
from ..progress import SILENT
from .recording import SimulationOptions, simulate_recording
from .world import choose_loop, generate_world, loop_length


@dataclass
class RecordingPair:
    map: Path            # session GeoPackage of the mapping run (clockwise)
    query: Path          # session GeoPackage of the query run (counter-clockwise)
    map_truth: Path      # the truth.json of each
    query_truth: Path


def loop_route_length(seed, length_m):
    """Perimeter (less 0.5 m) of the loop ``simulate_recording`` picks for
    ``length_m``: both directions then ride the same, whole loop."""
    return loop_length(choose_loop(generate_world(seed), length_m)) - 0.5


def make_pair(folder, seed, length_m=250.0, *, season="summer", light=True, progress=SILENT):
    """The two recordings of ``seed``'s loop under ``folder``, simulated and imported
    unless already there. ``light``: LiDAR, action camera and audio at token rates
    (street2sat reads the stereo frames, GNSS and IMU only; those are the same either way)."""
    folder = Path(folder)
    route = loop_route_length(seed, length_m)
    out = {}
    for i, (role, direction) in enumerate((("map", "clockwise"), ("query", "counterclockwise"))):
        root = folder / f"seed{seed}_{direction}"
        gpkg = root / "session.gpkg"
        if not gpkg.is_file():
            extra = {"lidar_hz": 0.2, "lidar_columns": 256, "camera_fps": 0.2} if light else {}
            simulate_recording(root, SimulationOptions(seed=seed, route_length_m=route, season=season,
                                                       direction=direction, **extra),
                               progress.sub(i / 2, (i + 0.8) / 2))
            import_recording(root / "recording", gpkg)
        out[role] = gpkg
        out[f"{role}_truth"] = root / "world" / "truth.json"
    return RecordingPair(**out)
