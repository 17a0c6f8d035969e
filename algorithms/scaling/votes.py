"""street_to_gis on Dask: tasks of a few frames each, and per map tile a chain
of merges that add the frames' votes as they come.

The output grid is cut into tiles of ``tile_cells``. A tile takes the votes of
every frame whose tile (side x side cells around it) reaches it: the frames
whose position lies in the tile grown by a halo of half a frame tile, so no
frame's footprint is split between tiles. Each tile's sums are made on the
workers by a chain of merges, each adding the next frames of the tile (at
least FOLD_FRAMES, or the last ones) to the sums of the merge before, in the
frames' order: the order the single-process loop adds them in, so each cell
is the same sum of the same float32 terms and the mosaic equals the
in-process one bit for bit. Only a tile's finished sums come back to this
process; a frame's votes stay on the workers and are dropped once every tile
that needs them has merged them.

Frames go to the workers in tile order, ``frames_per_task`` to a task (by
default as many as keep 16 tasks per worker thread, at most
MAX_FRAMES_PER_TASK). A frame that raises is mapped again once, then named in
the log and left out; a worker that dies has its tasks run again elsewhere
(the merges that its sums fed are recomputed from their inputs), and a task
whose worker died twice leaves its frames out, named. A UserError (bad input)
stops the run as it does in-process. Cancel stops the tasks; nothing is
written before every tile is merged."""
from __future__ import annotations

import concurrent.futures
import contextlib
import math
from dataclasses import dataclass, field

from ..progress import UserError
from ..street2gis.models import Models
from ..street2gis.pipeline import Accumulated, street_to_gis
from . import tasks
from .cluster import Ends, dask_client, onnx_threads

# WORKERS=1 maps the frames in this process with ONNX on one thread: a second thread (ONNX's default: every core)
# made the bench's 91 frames 0.95-1.01x as fast on a quiet machine and 2-2.2x slower on a loaded one, its spinning
# threads doubling the CPU a frame costs (docs/scaling.md).
IN_PROCESS_ONNX_THREADS = 1

FRAMES_AHEAD = 8            # frames queued per worker thread ahead of the results
FOLD_FRAMES = 8             # frames one merge adds to a tile's sums (fewer for the tile's last)
TASKS_PER_THREAD = 16       # frames_per_task by default: the frames cut into this many tasks per worker thread ...
MAX_FRAMES_PER_TASK = 8     # ... but no more frames than this to a task


def run_street_to_gis(*, frames, settings, **options):
    """pipeline.street_to_gis of ``frames`` (any number of sessions) with ``settings`` (cluster.DaskSettings):
    in-process for one worker and no scheduler, else on Dask. ``options``: street_to_gis's other arguments.
    On Dask, the cluster starts (and its workers load the models) on a thread while this one prepares the run;
    a start that fails (no Dask, no scheduler, workers without the packages) raises before any frame is mapped."""
    if not settings.distributed:
        options["models"] = in_process_models(options.get("models"))
        return street_to_gis(frames=frames, **options)
    with ClientStart(settings, lambda client: warm_up(client, settings, **options)) as start:
        return street_to_gis(frames=frames, accumulate=lambda **run: DaskVotes(start.client(), settings)(**run),
                             **options)


class ClientStart:
    """dask_client(settings) entered on a thread, then ``ready(client)`` called there; ``client()`` waits for it
    and raises what the start raised. Leaving the ``with`` waits for a start under way and closes the client, on
    that thread.
    Started so, the cluster's 0.3 s start (1.8 s at load 8; more for this process's first cluster, whose fork
    server starts) overlaps this process's preparation of the run (frames, orthophoto, its model check)."""
    def __init__(self, settings, ready):
        self._stack = contextlib.ExitStack()
        self._thread = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="street2gis-cluster-start")
        self._started = self._thread.submit(self._start, settings, ready)

    def _start(self, settings, ready):
        client = self._stack.enter_context(dask_client(settings))
        ready(client)
        return client

    def client(self):
        return self._started.result()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:   # closed on the thread that entered it (Dask's client context is the thread's)
            self._thread.submit(self._stack.close).result()
        finally:
            self._thread.shutdown()
        return False


def in_process_models(models):
    """``models`` (street2gis.models.Models, None: the shipped ones) with ONNX on IN_PROCESS_ONNX_THREADS threads
    unless they name a number of threads (or are loaded already)."""
    return (models or Models()).on_threads(IN_PROCESS_ONNX_THREADS)


def warm_up(client, settings, *, orthophoto, models=None, **_):
    """Have each worker load the models and open the orthophoto while this process prepares the run."""
    from distributed import fire_and_forget
    spec = models_spec(models or Models(), settings)
    for address in client.scheduler_info(n_workers=-1)["workers"]:
        fire_and_forget(client.submit(tasks.warm_up, orthophoto=str(orthophoto), models=spec, workers=[address],
                                      allow_other_workers=False, pure=False, priority=2))


def models_spec(models, settings):
    """What a worker needs to load ``models`` (street2gis.models.Models): (name, value) pairs."""
    return (("depth", models.depth), ("cross_view", models.cross_view), ("features", models.features),
            ("threads", onnx_threads(settings)))


def frames_per_task(n_frames, threads):
    """Frames to a task: few for a short run (every worker busy to the end), up to MAX_FRAMES_PER_TASK
    for a long one (the per-task cost spread over more frames)."""
    return max(1, min(MAX_FRAMES_PER_TASK, n_frames // max(TASKS_PER_THREAD * threads, 1)))


@dataclass
class _Tile:
    window: tuple                     # r0, r1, c0, c1 on the output grid
    frames: list                      # indices into the jobs, in vote order
    folded: int = 0                   # how many of ``frames`` the merges submitted so far add
    last: object = None               # future of the last merge submitted (the tile's sums)
    done: bool = False


@dataclass
class _Run:
    batches: list = field(default_factory=list)         # per task, its job indices (in tile order)
    futures: dict = field(default_factory=dict)         # task -> future (until every merge that needs it is submitted)
    finished: set = field(default_factory=set)          # tasks that ended
    failed: dict = field(default_factory=dict)          # job index -> error text
    users: dict = field(default_factory=dict)           # task -> (frame, tile) pairs still to be merged
    frames_done: int = 0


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
        spec = models_spec(models, self.settings)
        footprints = [grid.tile_corner(job.x, job.y) + (grid.side,) for job in jobs]
        tiles = map_tiles(mosaic.rows, mosaic.cols, self.settings.tile_cells, footprints)
        order = list(dict.fromkeys(j for tile in tiles for j in tile.frames))   # frames in tile order
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info(n_workers=-1)["workers"].values())
        per_task = self.settings.frames_per_task or frames_per_task(len(order), threads)
        run = _Run(batches=[order[s:s + per_task] for s in range(0, len(order), per_task)])
        where = {j: (b, p) for b, batch in enumerate(run.batches) for p, j in enumerate(batch)}
        home = {}                                                              # the tile that reports a frame's seconds
        for k, tile in enumerate(tiles):
            for j in tile.frames:
                home.setdefault(j, k)
                run.users[where[j][0]] = run.users.get(where[j][0], 0) + 1
        ahead = max(math.ceil(FRAMES_AHEAD * threads / per_task), 2 * threads)
        seconds = dict.fromkeys(tasks.SECONDS, 0.0)
        self.ends = Ends()
        submitted, merged = 0, 0
        try:
            while merged < len(tiles):
                progress.check()
                while submitted < len(run.batches) and submitted - len(run.finished) < ahead:
                    run.futures[submitted] = self.ends.watch(client.submit(
                        tasks.frame_votes, [jobs[j] for j in run.batches[submitted]], grid=grid,
                        orthophoto=ortho.path, models=spec, retries=1, pure=False))
                    submitted += 1
                changed = self._collect_batches(run, jobs, progress)
                for k, tile in enumerate(tiles):
                    if not tile.done:
                        self._fold(run, tile, k, where, home)
                for tile in tiles:
                    if not tile.done and tile.folded == len(tile.frames) and (tile.last is None or tile.last.done()):
                        self._paste(mosaic, tile, run, jobs, seconds, progress)
                        merged += 1
                        changed = True
                if changed:
                    progress((run.frames_done + merged) / (len(jobs) + len(tiles)),
                             f"frame {run.frames_done}/{len(jobs)}, map tile {merged}/{len(tiles)}")
                self.ends.wait()
        except BaseException:
            client.cancel(list(run.futures.values()) + [t.last for t in tiles if t.last is not None])
            raise
        mapped = len(jobs) - len(run.failed)
        if not mapped:
            raise UserError(f"Every frame failed on the Dask workers; the first: {next(iter(run.failed.values()))}")
        warnings = [f"Frame {jobs[j].frame.name} of {jobs[j].frame.session or 'the input'} failed twice on the "
                    f"Dask workers and was left out: {error}" for j, error in sorted(run.failed.items())]
        return Accumulated(frames_mapped=mapped, seconds=seconds, warnings=warnings)

    def _collect_batches(self, run, jobs, progress):
        """Note the tasks that ended; True when one did."""
        changed = False
        for b, future in run.futures.items():
            if b in run.finished or not future.done():
                continue
            run.finished.add(b)
            run.frames_done += len(run.batches[b])
            changed = True
            if future.status == "error":       # its worker died twice under it, or it could not even start
                error = future.exception()
                if isinstance(error, UserError):
                    raise error
                for j in run.batches[b]:
                    self._failed(run, jobs, j, f"{type(error).__name__}: {error}", progress)
        return changed

    def _fold(self, run, tile, k, where, home):
        """Submit the merge of the tile's next frames once FOLD_FRAMES of them (or its last) have been mapped."""
        n = tile.folded
        while n < len(tile.frames) and where[tile.frames[n]][0] in run.finished:
            n += 1
        if n == tile.folded or (n - tile.folded < FOLD_FRAMES and n < len(tile.frames)):
            return
        new, tile.folded = tile.frames[tile.folded:n], n
        ok = [j for j in new if j not in run.failed]
        used = list(dict.fromkeys(where[j][0] for j in ok))
        if ok:
            picks = [(used.index(where[j][0]), where[j][1], j, home[j] == k) for j in ok]
            tile.last = self.ends.watch(self.client.submit(tasks.merge_tile, tile.window, tile.last,
                                                           [run.futures[b] for b in used], picks,
                                                           retries=1, pure=False, priority=1))
        for j in new:
            b = where[j][0]
            run.users[b] -= 1
            if run.users[b] == 0:
                run.futures.pop(b, None)    # the merges hold what they need; the workers may drop the rest

    def _paste(self, mosaic, tile, run, jobs, seconds, progress):
        tile.done = True
        if tile.last is None:            # every frame of the tile failed
            return
        part = tile.last.result()        # a merge that failed twice raises here: the run cannot be whole
        tile.last = None
        r0, r1, c0, c1 = tile.window
        mosaic.votes[:, r0:r1, c0:c1] = part["votes"]
        mosaic.elev[r0:r1, c0:c1] = part["elev"]
        mosaic.weight[r0:r1, c0:c1] = part["weight"]
        mosaic.seen[r0:r1, c0:c1] = part["seen"]
        for key, value in part["seconds"].items():
            seconds[key] += value
        for j, error in part["failed"].items():
            if j not in run.failed:
                self._failed(run, jobs, j, error, progress)

    @staticmethod
    def _failed(run, jobs, j, error, progress):
        run.failed[j] = error
        progress.log(f"Frame {jobs[j].frame.name} ({jobs[j].frame.session}) failed twice on the Dask "
                     f"workers and is left out: {error}")
