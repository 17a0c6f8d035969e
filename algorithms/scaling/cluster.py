"""WORKERS and SCHEDULER as a Dask client.

``WORKERS`` 1 and no ``SCHEDULER``: no client, the work runs in-process as it
always did. ``WORKERS`` > 1: a LocalCluster of that many single-threaded
worker processes on this machine. ``SCHEDULER`` (``tcp://host:8786``): an
existing cluster. Before any task, every worker is asked to import what the
tasks need, so a worker without the packages is named up front."""
from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import sys
from dataclasses import dataclass

from ..progress import UserError

# What a worker imports to run the tasks: the project's core (tasks.py) and the libraries it calls.
POLL_S = 0.25   # how long a runner waits for tasks before it looks at cancel again
WORKER_MODULES = (__name__.rsplit(".", 1)[0] + ".tasks", "numpy", "onnxruntime", "cv2", "rasterio", "pyproj")
# A LocalCluster's settings (the same for a cluster's workers: docs/scaling.md), each measured on this project's frames:
# - Dask starts a nanny's worker with MALLOC_TRIM_THRESHOLD_=65536 (distributed.nanny.pre-spawn-environ). Setting it
#   turns off glibc's adaptive mmap threshold: every array over 128 kB becomes a fresh mmap, zeroed page by page, and
#   a frame cost 1.5x the CPU (0.176 -> 0.262 CPU s, 23x the page faults). Local workers keep glibc's defaults, as
#   the in-process run has.
# - No dashboard here, so no statistical profiler sampling each worker's stack every 10 ms and no 20 ms event-loop
#   tick or 0.5 s system monitor in each process: idle, these took 16 % of a core (client and two workers), 4.5 %
#   without; a run pays that for every second it lasts, more so on a loaded machine.
# - No work stealing and no active memory manager: tasks are queued on the scheduler and handed to a worker when it
#   has a free thread (distributed.scheduler.worker-saturation), so there is nothing to steal, and no result is
#   replicated; both are periodic scheduler callbacks. With them and the memory monitors below off, a cluster of
#   two idle workers and its client take 0.018-0.026 CPU s a second instead of 0.041-0.045 (measured at load 6).
LOCAL_CLUSTER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                        "distributed.worker.profile.enabled": False,
                        "distributed.admin.tick.interval": "1s",
                        "distributed.admin.system-monitor.interval": "2s",
                        "distributed.scheduler.work-stealing": False,
                        "distributed.scheduler.active-memory-manager.start": False}
# A LocalCluster's workers get no memory limit: with one, the nanny (in this process) and each worker poll the
# worker's memory every 100 ms (distributed.worker.memory.monitor-interval), half of an idle cluster's CPU. The
# tasks' memory is bounded by the run itself (votes.FRAMES_AHEAD); a cluster's workers: `--memory-limit 0`.
LOCAL_MEMORY_LIMIT = 0


@dataclass(frozen=True)
class DaskSettings:
    workers: int = 1                 # 1 = in-process (no Dask); more = a LocalCluster of that many processes
    scheduler: str | None = None     # address of an existing scheduler, e.g. tcp://host:8786
    tile_cells: int = 512            # map tile side (cells) of street_to_gis's per-tile merge
    frames_per_task: int | None = None   # street_to_gis's frames to a task (None: votes.frames_per_task)
    connect_timeout_s: float = 10.0

    @property
    def distributed(self):
        return bool(self.scheduler) or self.workers > 1


def onnx_threads(settings):
    """ONNX threads per task: this machine's cores shared by the local workers; one on a cluster,
    whose workers run one single-threaded process per core (docs/scaling.md)."""
    if settings.scheduler:
        return 1
    return max(1, (os.cpu_count() or 1) // max(settings.workers, 1))


@contextlib.contextmanager
def dask_client(settings):
    """A distributed.Client for ``settings`` (None when it runs in-process), closed on exit."""
    if not settings.distributed:
        yield None
        return
    try:
        from distributed import Client
    except ImportError as err:
        raise UserError("WORKERS > 1 and SCHEDULER need Dask distributed: install the packages 'dask' and "
                        f"'distributed' (requirements.txt) into the Python that runs QGIS ({err}).") from err
    with contextlib.ExitStack() as stack:
        if settings.scheduler:
            try:
                client = Client(settings.scheduler, timeout=settings.connect_timeout_s)
            except (OSError, TimeoutError, ValueError) as err:
                raise UserError(f"Cannot reach the Dask scheduler at {settings.scheduler} within "
                                f"{settings.connect_timeout_s:.0f} s ({err}). Start it with `dask scheduler` on "
                                "that machine and check the address and port, or leave SCHEDULER empty to run "
                                "on this machine.") from err
            stack.enter_context(client)
        else:
            client = stack.enter_context(local_cluster_client(settings.workers))
        check_workers(client)
        yield client


@contextlib.contextmanager
def local_cluster_client(workers):
    """A Client of a LocalCluster of ``workers`` single-threaded processes on this machine, closed on exit
    (dask_client's, and the bench's cluster of one worker)."""
    import dask
    from distributed import Client, LocalCluster
    _python_for_workers()
    # a frame whose worker died twice is given up (and named), not retried forever
    with dask.config.set({"distributed.scheduler.allowed-failures": 1, **LOCAL_CLUSTER_CONFIG}), \
            dask.config.set({"distributed.worker.multiprocessing-method": _start_method()}), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                         memory_limit=LOCAL_MEMORY_LIMIT) as cluster, \
            Client(cluster) as client:
        yield client


def check_workers(client, modules=WORKER_MODULES):
    """Refuse a cluster with no worker, or with a worker that cannot import ``modules``."""
    def import_all():
        import importlib
        failed = []
        for name in modules:
            try:
                importlib.import_module(name)
            except Exception as err:  # noqa: BLE001 - any failure to import is reported by name
                failed.append(f"{name} ({type(err).__name__}: {err})")
        return failed
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    if not workers:
        raise UserError("The Dask cluster has no worker: start at least one with "
                        "`dask worker <scheduler address> --nthreads 1`.")
    try:
        answers = client.run(import_all)
    except Exception as err:  # noqa: BLE001 - a worker that cannot even run the check
        raise UserError(f"The Dask workers could not run the package check ({type(err).__name__}: {err}). "
                        "Every worker needs the same Python packages as this machine's core "
                        "(docs/scaling.md).") from err
    bad = {address: failed for address, failed in answers.items() if failed}
    if bad:
        lines = "; ".join(f"{address}: {', '.join(failed)}" for address, failed in sorted(bad.items()))
        raise UserError(f"{len(bad)} of {len(answers)} Dask workers lack packages the tasks need: {lines}. "
                        "Install the plugin's core and requirements.txt there and put the plugin's parent "
                        "folder on the workers' PYTHONPATH (docs/scaling.md).")


class Ends:
    """The ends of the futures given to ``watch``, as they come (each future's done-callback puts it here), so
    that a loop can sleep until one ends, or POLL_S passes to look at cancel. Waiting costs Dask's event loop
    nothing: distributed.wait on the pending futures, each turn of such a loop, made the loop register a waiter
    per future with Dask's event loop every time."""
    def __init__(self):
        self._ended = queue.SimpleQueue()

    def watch(self, future):
        future.add_done_callback(self._ended.put)
        return future

    def wait(self):
        """Until a watched future ends (at once if one has since the last wait), or POLL_S passes."""
        try:
            self._ended.get(timeout=POLL_S)
        except queue.Empty:
            return
        with contextlib.suppress(queue.Empty):
            while True:
                self._ended.get_nowait()


def _start_method():
    """How local workers start: where the platform can, forked from a server process that imported the workers'
    modules once (multiprocessing's forkserver, started by the first cluster and kept while this process lives):
    each new worker then costs 0.15 CPU s instead of 1.4 (every worker importing Dask, ONNX Runtime, OpenCV,
    rasterio and the core) and a cluster of 2 starts in about 1 s on a loaded machine instead of 6-10 s. Elsewhere
    (Windows), spawned. The server keeps the plugin's code of its start: restart QGIS after updating the plugin."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return "spawn"
    import dask
    from distributed.utils import get_mp_context
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        context = get_mp_context()      # Dask's preload (distributed and its packages) first, then ours added
    preload = ["distributed"] + [m for m in WORKER_MODULES if m != "distributed"]
    context.set_forkserver_preload(preload)   # no effect once the server runs
    return "forkserver"


def _python_for_workers():
    """Local workers are new processes of this Python. Embedded in QGIS, sys.executable is a guess from
    PATH (another Python, or QGIS itself): start them with the interpreter of this installation."""
    here = os.path.join(sys.exec_prefix, "bin", f"python{sys.version_info.major}.{sys.version_info.minor}")
    if os.path.isfile(here) and os.path.realpath(here) != os.path.realpath(sys.executable or ""):
        multiprocessing.set_executable(here)
