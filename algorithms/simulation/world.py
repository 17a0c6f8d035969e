"""The seeded simulated city: ``generate_world(seed)`` is the procedural
layout (``layout_procedural.py``: streets, blocks, parks, trees, landmark
sites as vector data) painted into a georeferenced 2.5D ``World``
(``painter.py``: rasters, heights, roofs, crowns, landmark bodies).

Both draw from one ``numpy`` generator, the layout first, so the world depends
on the seed alone. ``docs/simulation.md`` (section "World") describes the
knobs and how another layout source plugs into the painter.
"""
from __future__ import annotations

import numpy as np

from .layout_procedural import procedural_layout
from .painter import paint
from .world_model import World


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
                   cell: float = 0.25) -> World:
    """Build the seeded simulated city around (center_lat, center_lon).

    Deterministic: the same seed (and centre, cell) gives identical arrays,
    landmarks, trees, features and loops."""
    rng = np.random.default_rng(int(seed))
    layout = procedural_layout(seed=seed, center_lat=center_lat, center_lon=center_lon, cell=cell, rng=rng)
    return paint(layout=layout, seed=seed, rng=rng, cell=cell)
