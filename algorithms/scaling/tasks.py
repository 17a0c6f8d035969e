"""What runs on a Dask worker: plain functions of the core (no QGIS). Each worker
process opens an orthophoto and loads a model set once and keeps them for the
tasks that follow."""
from __future__ import annotations

from ..progress import UserError
from ..street2gis.models import Models
from ..street2gis.ortho import Orthophoto
from ..street2gis.pipeline import Mosaic, add_votes, map_frame

_OPEN = {}   # per worker process: (kind, settings) -> an open orthophoto or loaded models
SECONDS = ("depth", "cross_view", "features")


def _kept(key, make):
    if key not in _OPEN:
        _OPEN[key] = make()
    return _OPEN[key]


def _open(orthophoto, models):
    return (_kept(("orthophoto", orthophoto), lambda: Orthophoto(orthophoto)),
            _kept(("street2gis models", models), lambda: Models(**dict(models))))


def warm_up(*, orthophoto, models):
    """Open the orthophoto and load the models before the first task (a failure is left to the tasks to report)."""
    try:
        _, loaded = _open(orthophoto, models)
        for name in ("depth", "cross_view", "features"):
            loaded.get(name)
    except Exception:  # noqa: BLE001 - the first task opens them again and reports what is wrong
        _OPEN.clear()


def frame_votes(jobs, *, grid, orthophoto, models):
    """The votes of a batch of frames (pipeline.FrameJob each), one pipeline.FrameVotes per frame in
    their order; a frame that raised twice has its error text in its place (a UserError, bad input,
    stops the run). ``models``: Models' settings as (name, value) pairs."""
    ortho, loaded = _open(orthophoto, models)
    out = []
    for job in jobs:
        for attempt in (1, 2):
            try:
                out.append(map_frame(job, grid=grid, ortho=ortho, models=loaded))
                break
            except UserError:
                raise
            except Exception as err:  # noqa: BLE001 - the frame is retried once, then named and left out
                if attempt == 2:
                    out.append(f"{type(err).__name__}: {err}")
    return out


def merge_tile(window, start, batches, picks):
    """The running sums of one map tile (rows r0:r1, cols c0:c1 of the output grid) with more
    frames' votes added, in the frames' order, as the single-process mosaic adds them.
    ``start``: the sums so far (a merge_tile result; None: zeros); ``batches``: frame_votes
    results; ``picks``: per frame to add, in order, (batch, place in it, frame index, whether
    this tile reports the frame's seconds). A frame whose place holds an error is left out,
    its error kept under "failed"."""
    r0, r1, c0, c1 = window
    tile = Mosaic(r1 - r0, c1 - c0, memory_mb=float("inf"), workdir=None)
    seconds, failed = dict.fromkeys(SECONDS, 0.0), {}
    if start is not None:   # copied: a retry of this merge must find its start unchanged
        tile.votes, tile.elev, tile.weight, tile.seen = (start[k].copy() for k in ("votes", "elev", "weight", "seen"))
        seconds.update(start["seconds"])
        failed.update(start["failed"])
    for batch, place, index, timed in picks:
        one = batches[batch][place]
        if isinstance(one, str):
            failed[index] = one
            continue
        add_votes(tile, one, row_offset=r0, col_offset=c0)
        if timed:
            for key, value in one.seconds.items():
                seconds[key] += value
    return {"votes": tile.votes, "elev": tile.elev, "weight": tile.weight, "seen": tile.seen, "seconds": seconds,
            "failed": failed}


def generated_views(paths, *, generator, landmarks):
    """street2sat's generated views of one batch of images (frames.GeneratedViews)."""
    from ..street2sat.frames import generate_views      # imported here: street_to_gis's workers do without
    from ..street2sat.models import Generator, LandmarkModel
    gen = _kept(("generator", generator), lambda: Generator(generator))
    lm = _kept(("landmarks", landmarks), lambda: LandmarkModel(landmarks))
    return generate_views(paths, generator=gen, landmarks=lm, batch=max(len(paths), 1))
