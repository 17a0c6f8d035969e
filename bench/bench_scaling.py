"""Many sessions at once (issue 19): street_to_gis of 4 simulated rides
in-process (WORKERS=1 as shipped: ONNX on one thread; and on ONNX's default
threads, every core), on a LocalCluster of 1 worker (what Dask itself costs)
and of 2 workers (the speed-up, against the faster of the two in-process runs;
target >= 1.7x on two cores), the per-task overhead against the per-frame
work, and a check that the class raster is the same cell for cell. The rides (one simulated ride of seed 3 cut into four
sessions) are kept in .build/bench_scaling/ for the next run.

The machine is shared: the runs are alternated (in-process, 2 workers,
in-process on every core, twice over) and each time is the best of its runs;
besides the wall times, the CPU seconds per frame of every process of a run
(this one and its workers) show what Dask adds whatever the load, and the
load average is printed. Results also go to .build/bench_scaling.json."""
import json
import os
import resource
import shutil
import time
from pathlib import Path

import numpy as np

from bench.common import Figure

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".build" / "bench_scaling"
SEED, ROUTE_M, RIDES = 3, 60.0, 4
OPTIONS = dict(radius_m=70.0, frame_spacing_m=0.0)
ROUNDS = 2     # alternated rounds of the in-process and 2-worker runs


def rides():
    """Four sessions (quarters of one simulated ride) and the orthophoto."""
    from osgeo import ogr
    from street2gis.algorithms.io.recording_reader import import_recording
    from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
    sim = WORK / f"seed{SEED}_{int(ROUTE_M)}"
    sessions = [WORK / f"ride{k}.gpkg" for k in range(RIDES)]
    if not all(p.is_file() for p in sessions):
        shutil.rmtree(WORK, ignore_errors=True)
        simulate_recording(sim, SimulationOptions(seed=SEED, route_length_m=ROUTE_M))
        whole = WORK / "whole.gpkg"
        import_recording(str(sim / "recording"), str(whole))
        ds = ogr.Open(str(whole))
        n = ds.GetLayerByName("frames_stereo").GetFeatureCount()
        ds = None
        for k, path in enumerate(sessions):
            shutil.copy(whole, path)
            ds = ogr.Open(str(path), 1)
            ds.ExecuteSQL(f"DELETE FROM frames_stereo WHERE fid <= {k * n // RIDES} OR fid > {(k + 1) * n // RIDES}")
            ds = None
    return [str(p) for p in sessions], str(sim / "world" / "orthophoto.tif")


class _CpuMeter:
    """CPU seconds of this process and of every process below it while it runs (a LocalCluster's workers, the
    server they are forked from): the descendants are sampled every SAMPLE_S on a thread, so that a worker that
    ended with its cluster counts with its last sample (its idle last fraction of a second is lost)."""
    SAMPLE_S = 0.25

    def __init__(self):
        import threading
        self._seen, self._base, self._stop = {}, {}, threading.Event()
        self._sample(self._base)
        self._own = self._own_cpu()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def _own_cpu():
        own = resource.getrusage(resource.RUSAGE_SELF)
        return own.ru_utime + own.ru_stime

    @staticmethod
    def _sample(into):
        import psutil
        for child in psutil.Process().children(recursive=True):
            try:
                times = child.cpu_times()
                into[(child.pid, child.create_time())] = times.user + times.system
            except psutil.Error:
                pass

    def _run(self):
        while not self._stop.wait(self.SAMPLE_S):
            self._sample(self._seen)

    def stop(self):
        """CPU seconds since the start, every process together."""
        self._stop.set()
        self._thread.join()
        self._sample(self._seen)
        return (self._own_cpu() - self._own
                + sum(cpu - self._base.get(key, 0.0) for key, cpu in self._seen.items()))


def _run(sessions, ortho, mode, out):
    """street_to_gis of the sessions: mode 'in_process' (WORKERS=1 as shipped: votes.run_street_to_gis, ONNX on
    1 thread), 'in_process_all_threads' (pipeline.street_to_gis with ONNX on its default threads, every core),
    'one_worker' (a LocalCluster of one worker, ONNX on every core) or 'two_workers' (WORKERS=2 as shipped:
    votes.run_street_to_gis). Returns wall seconds, CPU seconds of every process, the result."""
    from street2gis.algorithms.scaling import cluster, votes
    from street2gis.algorithms.street2gis.frames import frames_from_sessions
    from street2gis.algorithms.street2gis.models import Models
    from street2gis.algorithms.street2gis.pipeline import street_to_gis
    frames = frames_from_sessions(gpkgs=sessions)
    options = dict(frames=frames, orthophoto=ortho, output_classes=str(out / "classes.tif"), **OPTIONS)
    start, meter = time.perf_counter(), _CpuMeter()
    if mode == "in_process":
        result = votes.run_street_to_gis(settings=cluster.DaskSettings(), **options)
    elif mode == "in_process_all_threads":
        result = street_to_gis(models=Models(), **options)
    elif mode == "two_workers":
        result = votes.run_street_to_gis(settings=cluster.DaskSettings(workers=2), **options)
    else:
        with cluster.local_cluster_client(1) as client:
            cluster.check_workers(client)
            result = street_to_gis(accumulate=votes.DaskVotes(client, cluster.DaskSettings(workers=1)), **options)
    cpu = meter.stop()
    return time.perf_counter() - start, cpu, result


def _cluster_start(workers):
    from street2gis.algorithms.scaling.cluster import DaskSettings, dask_client
    start = time.perf_counter()
    with dask_client(DaskSettings(workers=workers)):
        return time.perf_counter() - start


def _round_trip(n=100):
    """Seconds per task of a no-op task that returns one frame's votes (2.7 MB): submit, run, gather."""
    from street2gis.algorithms.scaling.cluster import DaskSettings, dask_client
    with dask_client(DaskSettings(workers=2)) as client:
        client.gather(client.map(np.zeros, [(9, 288, 288)] * 4, dtype=np.float32, pure=False))   # warm
        start = time.perf_counter()
        client.gather(client.map(np.zeros, [(9, 288, 288)] * n, dtype=np.float32, pure=False))
        return (time.perf_counter() - start) / n


def measure():
    import rasterio
    sessions, ortho = rides()
    runs, loads = {}, [os.getloadavg()[0]]
    plan = ["in_process", "two_workers", "in_process_all_threads"] * ROUNDS + ["one_worker"]
    for mode in plan:
        folder = WORK / f"out_{mode}"
        folder.mkdir(exist_ok=True)
        seconds, cpu, result = _run(sessions, ortho, mode, folder)
        loads.append(os.getloadavg()[0])
        with rasterio.open(result.classes) as ds:
            classes = ds.read(1)
        runs.setdefault(mode, []).append({"seconds": seconds, "cpu_s": cpu, "frames": result.frames_mapped,
                                          "classes": classes, "seconds_per_frame": result.seconds_per_frame})
    out = {mode: min(r, key=lambda one: one["seconds"]) for mode, r in runs.items()}
    out["two_workers_first_s"] = runs["two_workers"][0]["seconds"]   # this process's first cluster: its worker server starts
    for mode, r in runs.items():
        out[mode] = dict(out[mode], all_seconds=[one["seconds"] for one in r],
                         cpu_s=min(one["cpu_s"] for one in r))
    out["load_average"] = {"1_min_after_each_run": loads[1:], "before": loads[0], "5_min_at_end": os.getloadavg()[1]}
    out["cluster_start_s"] = _cluster_start(2)
    out["round_trip_s"] = _round_trip()
    summary = {k: {kk: vv for kk, vv in v.items() if kk != "classes"} if isinstance(v, dict) else v
               for k, v in out.items()}
    summary["cells_differing"] = {k: int(sum((one["classes"] != out["in_process"]["classes"]).sum() for one in runs[k]))
                                  for k in runs if k != "in_process"}
    (ROOT / ".build" / "bench_scaling.json").write_text(json.dumps(summary, indent=1))
    return summary


def run():
    r = measure()
    n = r["in_process"]["frames"]
    single, every = r["in_process"]["seconds"], r["in_process_all_threads"]["seconds"]
    one, two, start = r["one_worker"]["seconds"], r["two_workers"]["seconds"], r["cluster_start_s"]
    best = min(single, every)
    best_name = "1 ONNX thread" if single <= every else f"ONNX on {os.cpu_count()} threads"
    cpu = {k: r[k]["cpu_s"] / n for k in ("in_process", "in_process_all_threads", "one_worker", "two_workers")}
    threads = single / every        # what ONNX's second thread gives in-process
    loads = r["load_average"]["1_min_after_each_run"]
    return [
        Figure(f"4 sessions ({n} frames), WORKERS=1 (in-process as shipped, ONNX on 1 thread)", single, "s"),
        Figure(f"4 sessions, WORKERS=1 with ONNX on its default {os.cpu_count()} threads", every, "s",
               "1 thread", single),
        Figure("4 sessions, LocalCluster of 1 worker", one, "s", "in-process, faster", best),
        Figure("4 sessions, WORKERS=2", two, "s", "in-process, faster", best),
        Figure("4 sessions, WORKERS=2, the first run in this process (the workers' fork server starts)",
               r["two_workers_first_s"], "s", "in-process, faster", best),
        Figure(f"speed-up WORKERS=2 over the faster in-process run ({best_name})", best / two, "x",
               target=">= 1.7", lower_is_better=False),
        Figure("speed-up WORKERS=2 over in-process on 1 ONNX thread (WORKERS=1 as shipped)", single / two, "x",
               lower_is_better=False),
        Figure(f"speed-up WORKERS=2 over in-process on ONNX's {os.cpu_count()} threads", every / two, "x",
               lower_is_better=False),
        Figure("speed-up WORKERS=2 over a 1-worker cluster", one / two, "x", lower_is_better=False),
        Figure(f"speed-up of in-process from ONNX's default threads ({os.cpu_count()} threads / 1)", threads, "x",
               lower_is_better=False),
        Figure("Dask overhead per frame task (1-worker cluster - in-process, faster - cluster start; wall, "
               "load-prone)", max(one - best - start, 0.0) / n, "s", "per-frame work (in-process, faster)", best / n),
        Figure("Dask's CPU per frame (WORKERS=2, all processes, - in-process on 1 ONNX thread; load-proof)",
               cpu["two_workers"] - cpu["in_process"], "s", "per-frame CPU (in-process, 1 thread)",
               cpu["in_process"]),
        Figure("CPU s per frame, all processes, WORKERS=2", cpu["two_workers"], "s",
               "in-process on 1 ONNX thread", cpu["in_process"]),
        Figure("most WORKERS=2 can give over in-process on 1 thread on 2 idle cores, by CPU seconds "
               "(2 x their ratio; serial parts aside)", 2 * cpu["in_process"] / cpu["two_workers"], "x",
               lower_is_better=False),
        Figure(f"CPU s per frame, all processes, in-process on ONNX's {os.cpu_count()} threads (they spin)",
               cpu["in_process_all_threads"], "s", "in-process on 1 ONNX thread", cpu["in_process"]),
        Figure("no-op task returning one frame's votes (2.7 MB), round trip", r["round_trip_s"], "s",
               "per-frame work (in-process, faster)", best / n),
        Figure("LocalCluster start (2 workers)", start, "s", "WORKERS=2 run", two),
        Figure("class cells differing from in-process (every other run)", sum(r["cells_differing"].values()),
               "cells", target="0"),
        Figure(f"load average, 1 min, after each run (on {os.cpu_count()} cores; above 2 the speed-up cannot show): "
               + " ".join(f"{x:.1f}" for x in loads), float(np.median(loads)), "(median)"),
    ]
