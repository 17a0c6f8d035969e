"""Evaluation pairs of street2sat in the simulated world: a mapping recording
(clockwise) and a query recording (counter-clockwise) of the same whole loop,
imported into session GeoPackages. A ``PairWorld`` names the world: the grid
or the irregular procedural city of a seed, or a window of a real layout
(an OpenStreetMap extract), with its season, traffic and camera effects."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..io.recording_reader import import_recording
from ..progress import SILENT
from .recording import SimulationOptions, simulate_recording
from .route import plan_loop
from .world import choose_loop, generate_world, loop_length, read_layout


@dataclass
class RecordingPair:
    map: Path            # session GeoPackage of the mapping run (clockwise)
    query: Path          # session GeoPackage of the query run (counter-clockwise)
    map_truth: Path      # the truth.json of each
    query_truth: Path


@dataclass(frozen=True)
class PairWorld:
    """One world of the evaluation: what is simulated, and its name (the cache folder)."""
    name: str
    seed: int
    length_m: float                  # the loop asked for (the whole loop is ridden)
    city: str = "grid"               # grid, irregular, or layout
    layout: str = ""                 # city "layout": the layout file
    extent: tuple | None = None      # city "layout": (xmin, ymin, xmax, ymax, crs)
    season: str = "summer"
    traffic: str = "none"
    camera_effects: bool = False
    furniture: bool = False

    def options(self, *, route_length_m, direction, light):
        extra = {"lidar_hz": 0.2, "lidar_columns": 256, "camera_fps": 0.2} if light else {}
        return SimulationOptions(seed=self.seed, route_length_m=route_length_m, season=self.season,
                                 direction=direction, traffic=self.traffic, camera_effects=self.camera_effects,
                                 furniture=self.furniture, irregular=self.city == "irregular",
                                 layout=self.layout if self.city == "layout" else "",
                                 extent=self.extent if self.city == "layout" else None, **extra)


def loop_route_length(seed, length_m, *, world=None):
    """Perimeter (less 0.5 m) of the loop ``simulate_recording`` picks for
    ``length_m`` (in the grid city of ``seed``, or in ``world``, a ``PairWorld``):
    both directions then ride the same, whole loop."""
    if world is None or world.city == "grid":
        return loop_length(choose_loop(generate_world(seed), length_m)) - 0.5
    if world.city == "irregular":
        return loop_length(choose_loop(generate_world(seed, irregular=True), length_m)) - 0.5
    layout = read_layout(world.layout, extent=world.extent, seed=seed)
    x0, y0, x1, y1 = layout.extent
    return loop_length(plan_loop(layout.walkways, length_m=length_m, centre=((x0 + x1) / 2, (y0 + y1) / 2))) - 0.5


def make_pair(folder, seed, length_m=250.0, *, season="summer", light=True, world=None, progress=SILENT):
    """The two recordings of a loop under ``folder``, simulated and imported unless
    already there: ``seed``'s grid-city loop, or ``world`` (a ``PairWorld``; then
    ``seed``, ``length_m`` and ``season`` come from it). ``light``: LiDAR, action camera
    and audio at token rates (street2sat reads the stereo frames, GNSS and IMU only;
    those are the same either way)."""
    folder = Path(folder)
    world = world or PairWorld(name=f"seed{seed}", seed=seed, length_m=length_m, season=season)
    route = None
    out = {}
    for i, (role, direction) in enumerate((("map", "clockwise"), ("query", "counterclockwise"))):
        root = folder / f"{world.name}_{direction}"
        gpkg = root / "session.gpkg"
        if not gpkg.is_file():
            route = route or loop_route_length(world.seed, world.length_m, world=world)
            simulate_recording(root, world.options(route_length_m=route, direction=direction, light=light),
                               progress.sub(i / 2, (i + 0.8) / 2))
            import_recording(root / "recording", gpkg)
        out[role] = gpkg
        out[f"{role}_truth"] = root / "world" / "truth.json"
    return RecordingPair(**out)
