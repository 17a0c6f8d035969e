"""street_to_gis on Dask: one task per frame, one merge task per map tile.

The output grid is cut into tiles of ``tile_cells``. A tile's merge takes the
votes of every frame whose tile (side x side cells around it) reaches the
tile: the frames whose position lies in the tile grown by a halo of half a
frame tile, so no frame's footprint is split between merges. The merge adds
them in the frames' order, the order the single-process loop adds them in, so
each cell is the same sum of the same float32 terms and the mosaic equals
the in-process one bit for bit. Frames are submitted in tile order, and a
frame's votes are released once every tile that needs them has merged.

A task that raises is retried once; a worker that dies has its tasks run
again elsewhere. A frame that fails twice is named in the log and left out;
a UserError (bad input) stops the run as it does in-process. Cancel stops the
tasks; nothing is written before every tile is merged."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..progress import UserError
from ..street2gis.pipeline import Accumulated, street_to_gis
from . import tasks
from .cluster import dask_client, onnx_threads, wait_a_little

FRAMES_PER_WORKER = 8   # frame tasks queued per worker thread ahead of the results


def run_street_to_gis(*, frames, settings, **options):
    """pipeline.street_to_gis of ``frames`` (any number of sessions) with ``settings`` (cluster.DaskSettings):
    in-process for one worker and no scheduler, else on Dask. ``options``: street_to_gis's other arguments."""
    with dask_client(settings) as client:
        accumulate = DaskVotes(client, settings) if client is not None else None
        return street_to_gis(frames=frames, accumulate=accumulate, **options)


@dataclass
class _Tile:
    window: tuple                     # r0, r1, c0, c1 on the output grid
    frames: list                      # indices into the jobs, in vote order
    future: object = None
    done: bool = False


@dataclass
class _Run:
    frame_futures: dict = field(default_factory=dict)   # job index -> future (until its last tile merged)
    finished: set = field(default_factory=set)           # job indices whose task ended
    failed: dict = field(default_factory=dict)           # job index -> error text
    users_of: dict = field(default_factory=dict)         # job index -> tiles still to merge it


def map_tiles(rows, cols, tile_cells, footprints):
    """The tiles of a rows x cols grid that frames reach; ``footprints``: (r0, c0, side) per frame."""
    n_r, n_c = math.ceil(rows / tile_cells), math.ceil(cols / tile_cells)
    members = {}
    for j, (r0, c0, side) in enumerate(footprints):
        for tr in range(max(r0 // tile_cells, 0), min((r0 + side - 1) // tile_cells, n_r - 1) + 1):
            for tc in range(max(c0 // tile_cells, 0), min((c0 + side - 1) // tile_cells, n_c - 1) + 1):
                members.setdefault((tr, tc), []).append(j)
    return [_Tile(window=(tr * tile_cells, min((tr + 1) * tile_cells, rows),
                          tc * tile_cells, min((tc + 1) * tile_cells, cols)), frames=members[(tr, tc)])
            for tr, tc in sorted(members)]


class DaskVotes:
    """An ``accumulate`` for pipeline.street_to_gis that maps the frames on ``client``."""
    def __init__(self, client, settings):
        self.client, self.settings = client, settings

    def __call__(self, *, mosaic, jobs, grid, ortho, models, progress):
        client = self.client
        spec = (("depth", models.depth), ("cross_view", models.cross_view), ("features", models.features),
                ("threads", onnx_threads(self.settings)))
        footprints = [grid.tile_corner(job.x, job.y) + (grid.side,) for job in jobs]
        tiles = map_tiles(mosaic.rows, mosaic.cols, self.settings.tile_cells, footprints)
        run = _Run()
        order = list(dict.fromkeys(j for tile in tiles for j in tile.frames))   # frames in tile order
        for tile in tiles:
            for j in tile.frames:
                run.users_of[j] = run.users_of.get(j, 0) + 1
        home = {}                                                             # the tile that reports a frame's seconds
        for k, tile in enumerate(tiles):
            for j in tile.frames:
                home.setdefault(j, k)
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info(n_workers=-1)["workers"].values())
        ahead = max(FRAMES_PER_WORKER * threads, 1)
        seconds = {"depth": 0.0, "cross_view": 0.0, "features": 0.0}
        next_frame, merged = 0, 0
        try:
            while merged < len(tiles):
                progress.check()
                while next_frame < len(order) and next_frame - len(run.finished) < ahead:
                    j = order[next_frame]
                    run.frame_futures[j] = client.submit(tasks.frame_votes, jobs[j], grid=grid,
                                                         orthophoto=ortho.path, models=spec, retries=1, pure=False)
                    next_frame += 1
                self._collect_frames(run, jobs, progress)
                for k, tile in enumerate(tiles):
                    if not tile.done and tile.future is None and all(j in run.finished for j in tile.frames):
                        ok = [j for j in tile.frames if j not in run.failed]
                        tile.future = client.submit(tasks.merge_tile, tile.window,
                                                    [run.frame_futures[j] for j in ok],
                                                    [home[j] == k for j in ok], retries=1, pure=False)
                for tile in tiles:
                    if tile.future is not None and not tile.done and tile.future.done():
                        self._paste(mosaic, tile, run, seconds)
                        merged += 1
                        progress((len(run.finished) + merged) / (len(jobs) + len(tiles)),
                                 f"frame {len(run.finished)}/{len(jobs)}, map tile {merged}/{len(tiles)}")
                self._wait(run, tiles)
        except BaseException:
            client.cancel(list(run.frame_futures.values()) + [t.future for t in tiles if t.future is not None])
            raise
        mapped = len(jobs) - len(run.failed)
        if not mapped:
            raise UserError(f"Every frame failed on the Dask workers; the first: {next(iter(run.failed.values()))}")
        warnings = [f"Frame {jobs[j].frame.name} of {jobs[j].frame.session or 'the input'} failed twice on the "
                    f"Dask workers and was left out: {error}" for j, error in sorted(run.failed.items())]
        return Accumulated(frames_mapped=mapped, seconds=seconds, warnings=warnings)

    @staticmethod
    def _collect_frames(run, jobs, progress):
        for j, future in run.frame_futures.items():
            if j in run.finished or not future.done():
                continue
            run.finished.add(j)
            if future.status == "error":
                error = future.exception()
                if isinstance(error, UserError):
                    raise error
                run.failed[j] = f"{type(error).__name__}: {error}"
                progress.log(f"Frame {jobs[j].frame.name} ({jobs[j].frame.session}) failed twice on the Dask "
                             f"workers and is left out: {run.failed[j]}")

    @staticmethod
    def _paste(mosaic, tile, run, seconds):
        part = tile.future.result()     # a merge that failed twice raises here: the run cannot be whole
        r0, r1, c0, c1 = tile.window
        mosaic.votes[:, r0:r1, c0:c1] = part["votes"]
        mosaic.elev[r0:r1, c0:c1] = part["elev"]
        mosaic.weight[r0:r1, c0:c1] = part["weight"]
        mosaic.seen[r0:r1, c0:c1] = part["seen"]
        for key, value in part["seconds"].items():
            seconds[key] += value
        tile.done, tile.future = True, None
        for j in tile.frames:
            run.users_of[j] -= 1
            if run.users_of[j] == 0:
                run.frame_futures.pop(j, None)    # the workers may drop these votes now

    @staticmethod
    def _wait(run, tiles):
        pending = [f for j, f in run.frame_futures.items() if j not in run.finished]
        wait_a_little(pending + [t.future for t in tiles if t.future is not None])
