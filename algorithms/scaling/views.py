"""street2sat on Dask: the generated views (generator + landmark model) of a
tile map's or a localization's images, one task per batch of BATCH images
(the ground projection and the matching stay in the calling process).
The batches are those frames.generate_views makes in-process, so the models
see the same inputs and the views are the same. A batch that fails twice
stops the run (a tile map with holes would not be the same map)."""
from __future__ import annotations

import numpy as np

from ..street2sat.build import build_tilemap
from ..street2sat.localize import run_localization
from ..street2sat.frames import GeneratedViews
from . import tasks
from .cluster import Ends, check_workers, dask_client

BATCH = 32   # frames.generate_views's default batch
# what tasks.generated_views imports besides the worker's usual modules (asked for before any batch)
VIEW_MODULES = (__name__.rsplit(".", 2)[0] + ".street2sat.frames", __name__.rsplit(".", 2)[0] + ".street2sat.models")


class DaskViews:
    """A ``generate`` for street2sat.build.build_tilemap that makes the views on ``client``."""
    def __init__(self, client):
        self.client = client
        check_workers(client, VIEW_MODULES)

    def __call__(self, paths, *, generator, landmarks, progress):
        n = len(paths)
        starts = list(range(0, n, BATCH))
        ends = Ends()
        futures = [ends.watch(self.client.submit(tasks.generated_views, [str(p) for p in paths[s:s + BATCH]],
                                                 generator=str(generator.model.path),
                                                 landmarks=str(landmarks.model.path), retries=1, pure=False))
                   for s in starts]
        try:
            while not all(f.done() for f in futures):
                done = sum(f.done() for f in futures)
                progress(done / len(futures), f"generated views: batch {done}/{len(futures)}")
                ends.wait()
            parts = self.client.gather(futures)   # a batch that failed twice raises here
        except BaseException:
            self.client.cancel(futures)
            raise
        progress(1.0, f"generated {n}/{n} views")
        return GeneratedViews(ok=np.concatenate([p.ok for p in parts]) if parts else np.zeros(0, bool),
                              views=np.concatenate([p.views for p in parts]) if parts else
                              np.zeros((0, generator.px, generator.px, 3), np.uint8),
                              seen=[s for p in parts for s in p.seen])


def run_build_tilemap(*, sessions, output_gpkg, settings, **options):
    """street2sat.build.build_tilemap of ``sessions`` with ``settings`` (cluster.DaskSettings)."""
    with dask_client(settings) as client:
        generate = DaskViews(client) if client is not None else None
        return build_tilemap(sessions, output_gpkg, generate=generate, **options)


def run_localize_images(*, source, tilemap_path, settings, **options):
    """street2sat.localize.run_localization of ``source`` (one query or a list of sessions) with ``settings``:
    the views on Dask, the matching in this process."""
    with dask_client(settings) as client:
        generate = DaskViews(client) if client is not None else None
        return run_localization(source, tilemap_path, generate=generate, **options)
