"""The seeded simulated city: ``generate_world(seed)`` is the procedural
layout (``layout_procedural.py``: streets, blocks, parks, trees, landmark
sites as vector data) painted into a georeferenced 2.5D ``World``
(``painter.py``: rasters, heights, roofs, crowns, landmark bodies).

Both draw from one ``numpy`` generator, the layout first, so the world depends
on the seed alone. ``docs/simulation.md`` (section "World") describes the
knobs and how another layout source plugs into the painter.

A real layout (``read_layout``: an OpenStreetMap extract or a municipal
GeoPackage, ``docs/layouts.md``) is painted by ``layout_world``.
"""
from __future__ import annotations

import numpy as np

from pathlib import Path

from ..progress import SILENT, UserError
from .layout import Layout
from .layout_gpkg import read_gpkg_layout
from .layout_osm import read_osm_layout
from .layout_procedural import procedural_layout
from .painter import paint
from .world_model import World

OSM_SUFFIXES = (".pbf", ".osm")
GPKG_SUFFIXES = (".gpkg",)


def loop_length(loop: np.ndarray) -> float:
    """Perimeter of a closed loop (first vertex not repeated)."""
    d = np.diff(np.vstack([loop, loop[:1]]), axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum())


def choose_loop(world: World, length_m: float) -> np.ndarray:
    """The sidewalk loop whose perimeter is closest to ``length_m``."""
    if not world.loops:
        raise ValueError("world has no sidewalk loops")
    lengths = np.array([loop_length(lp) for lp in world.loops])
    return world.loops[int(np.argmin(np.abs(lengths - float(length_m))))].copy()


def generate_world(seed: int, center_lat: float = 58.38, center_lon: float = 26.72,
                   cell: float = 0.25, irregular: bool = False) -> World:
    """Build the seeded simulated city around (center_lat, center_lon): the
    grid city, or with ``irregular`` the city of curved and diagonal streets
    (``layout_irregular.py``).

    Deterministic: the same seed (and centre, cell) gives identical arrays,
    landmarks, trees, features and loops."""
    rng = np.random.default_rng(int(seed))
    layout = procedural_layout(seed=seed, center_lat=center_lat, center_lon=center_lon, cell=cell, rng=rng,
                               irregular=irregular)
    return paint(layout=layout, seed=seed, rng=rng, cell=cell)


def read_layout(path, *, extent=None, seed: int, cell: float = 0.25, progress=SILENT) -> Layout:
    """The Layout of a real layout file within ``extent`` (xmin, ymin, xmax,
    ymax, crs; None: the default window): ``.osm.pbf``/``.osm`` through the
    OpenStreetMap source, ``.gpkg`` through the municipal one."""
    suffix = Path(path).suffix.lower()
    if suffix in OSM_SUFFIXES:
        return read_osm_layout(path, extent=extent, seed=seed, cell=cell, progress=progress)
    if suffix in GPKG_SUFFIXES:
        return read_gpkg_layout(path, extent=extent, seed=seed, cell=cell, progress=progress)
    raise UserError(f"LAYOUT {path} is neither an OpenStreetMap extract (.osm.pbf, .osm) nor a "
                    "GeoPackage of municipal layers (.gpkg).")


def layout_world(layout: Layout, *, seed: int, cell: float = 0.25) -> World:
    """Paint a real layout; its seeded parts (heights, colours) come from ``seed``."""
    return paint(layout=layout, seed=seed, rng=np.random.default_rng([int(seed), 13]), cell=cell)
