"""What runs on a Dask worker: plain functions of the core (no QGIS). Each worker
process opens an orthophoto and loads a model set once and keeps them for the
tasks that follow."""
from __future__ import annotations

from ..street2gis.models import Models
from ..street2gis.ortho import Orthophoto
from ..street2gis.pipeline import Mosaic, add_votes, map_frame
from ..street2sat.frames import generate_views
from ..street2sat.models import Generator, LandmarkModel

_OPEN = {}   # per worker process: (kind, settings) -> an open orthophoto or loaded models


def _kept(key, make):
    if key not in _OPEN:
        _OPEN[key] = make()
    return _OPEN[key]


def frame_votes(job, *, grid, orthophoto, models):
    """One frame's votes (pipeline.FrameVotes); ``models``: Models' settings as (name, value) pairs."""
    ortho = _kept(("orthophoto", orthophoto), lambda: Orthophoto(orthophoto))
    loaded = _kept(("street2gis models", models), lambda: Models(**dict(models)))
    return map_frame(job, grid=grid, ortho=ortho, models=loaded)


def merge_tile(window, votes, timed):
    """The accumulators of one map tile (rows r0:r1, cols c0:c1 of the output grid) from the
    votes of every frame whose tile reaches it, added in the frames' order, as the single-process
    mosaic adds them. ``timed``: which of ``votes`` this tile reports the seconds of."""
    r0, r1, c0, c1 = window
    tile = Mosaic(r1 - r0, c1 - c0, memory_mb=float("inf"), workdir=None)
    seconds = {"depth": 0.0, "cross_view": 0.0, "features": 0.0}
    for one, report in zip(votes, timed):
        add_votes(tile, one, row_offset=r0, col_offset=c0)
        if report:
            for key, value in one.seconds.items():
                seconds[key] += value
    return {"votes": tile.votes, "elev": tile.elev, "weight": tile.weight, "seen": tile.seen, "seconds": seconds}


def generated_views(paths, *, generator, landmarks):
    """street2sat's generated views of one batch of images (frames.GeneratedViews)."""
    gen = _kept(("generator", generator), lambda: Generator(generator))
    lm = _kept(("landmarks", landmarks), lambda: LandmarkModel(landmarks))
    return generate_views(paths, generator=gen, landmarks=lm, batch=max(len(paths), 1))
