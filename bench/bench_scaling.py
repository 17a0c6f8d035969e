"""Many sessions at once (issue 19): street_to_gis of 4 simulated rides
in-process (WORKERS=1, as before), on a LocalCluster of 1 worker (what Dask
itself costs) and of 2 workers (the speed-up; target >= 1.7x on two cores),
the per-task overhead against the per-frame work, and a check that the class
raster is the same cell for cell. The rides (one simulated ride of seed 3 cut
into four sessions) are kept in .build/bench_scaling/ for the next run.
Results also go to .build/bench_scaling.json."""
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from bench.common import Figure

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".build" / "bench_scaling"
SEED, ROUTE_M, RIDES = 3, 60.0, 4
OPTIONS = dict(radius_m=70.0, frame_spacing_m=0.0)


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


def _run(sessions, ortho, workers, out):
    from street2gis.algorithms.scaling.cluster import DaskSettings
    from street2gis.algorithms.scaling.votes import run_street_to_gis
    from street2gis.algorithms.street2gis.frames import frames_from_sessions
    frames = frames_from_sessions(gpkgs=sessions)
    start = time.perf_counter()
    result = run_street_to_gis(frames=frames, settings=DaskSettings(workers=workers), orthophoto=ortho,
                               output_classes=str(out / "classes.tif"), **OPTIONS)
    return time.perf_counter() - start, result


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
    out = {}
    for name, workers in (("in_process", 1), ("one_worker", -1), ("two_workers", 2)):
        folder = WORK / f"out_{name}"
        folder.mkdir(exist_ok=True)
        if workers == -1:
            seconds, result = _run_one_worker(sessions, ortho, folder)
        else:
            seconds, result = _run(sessions, ortho, workers, folder)
        with rasterio.open(result.classes) as ds:
            classes = ds.read(1)
        out[name] = {"seconds": seconds, "frames": result.frames_mapped, "classes": classes,
                     "seconds_per_frame": result.seconds_per_frame}
    out["load_average"] = os.getloadavg()[1]   # the last 5 minutes: what else ran on the cores meanwhile
    out["cluster_start_s"] = _cluster_start(2)
    out["round_trip_s"] = _round_trip()
    summary = {k: {kk: vv for kk, vv in v.items() if kk != "classes"} if isinstance(v, dict) else v
               for k, v in out.items()}
    summary["cells_differing"] = {k: int((out[k]["classes"] != out["in_process"]["classes"]).sum())
                                  for k in ("one_worker", "two_workers")}
    (ROOT / ".build" / "bench_scaling.json").write_text(json.dumps(summary, indent=1))
    return summary


def _run_one_worker(sessions, ortho, out):
    """street_to_gis on a LocalCluster of one worker (WORKERS=1 itself runs in-process)."""
    from distributed import Client, LocalCluster
    from street2gis.algorithms.scaling import cluster, votes
    from street2gis.algorithms.street2gis.frames import frames_from_sessions
    from street2gis.algorithms.street2gis.pipeline import street_to_gis
    frames = frames_from_sessions(gpkgs=sessions)
    start = time.perf_counter()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as local, \
            Client(local) as client:
        result = street_to_gis(frames=frames, orthophoto=ortho, output_classes=str(out / "classes.tif"),
                               accumulate=votes.DaskVotes(client, cluster.DaskSettings(workers=1)), **OPTIONS)
    return time.perf_counter() - start, result


def run():
    r = measure()
    n = r["in_process"]["frames"]
    one, two, local = r["one_worker"]["seconds"], r["two_workers"]["seconds"], r["in_process"]["seconds"]
    per_frame = local / n
    overhead = max(one - local, 0.0) / n
    return [
        Figure(f"4 sessions ({n} frames), WORKERS=1 (in-process)", local, "s"),
        Figure("4 sessions, LocalCluster of 1 worker", one, "s", "in-process", local),
        Figure("4 sessions, WORKERS=2", two, "s", "in-process", local),
        Figure("speed-up WORKERS=2 over in-process", local / two, "x", target=">= 1.7", lower_is_better=False),
        Figure("speed-up WORKERS=2 over a 1-worker cluster", one / two, "x", target=">= 1.7", lower_is_better=False),
        Figure("Dask overhead per frame task (1-worker cluster - in-process)", overhead, "s",
               "per-frame work (in-process)", per_frame),
        Figure("no-op task returning one frame's votes (2.7 MB), round trip", r["round_trip_s"], "s",
               "per-frame work (in-process)", per_frame),
        Figure("LocalCluster start (2 workers)", r["cluster_start_s"], "s"),
        Figure("class cells differing from in-process (2 workers)", r["cells_differing"]["two_workers"], "cells",
               target="0"),
        Figure(f"load average over the runs (on {os.cpu_count()} cores; above it the speed-up cannot show)",
               r["load_average"], ""),
    ]
