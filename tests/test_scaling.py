"""Many sessions at once (issue 19): four short rides mapped in-process and on
Dask (two local workers, map tiles small enough that every frame reaches
several) give the same class raster, confidence, elevation and polygons; a
worker killed mid-run changes nothing; a session outside the orthophoto, an
unreachable scheduler and workers without the packages each get a clear
message. A tile map of two rides made on two workers is the in-process one."""
import os
import shutil
import signal

import numpy as np
import pytest

from tests.conftest import read_band, run_processing
from tests.sim_cache import simulated

RIDES = 4
OPTIONS = dict(radius_m=40.0, frame_spacing_m=4.0)
SMALL_TILES = 48     # cells: a 40 m frame tile (160 cells) reaches up to 16 map tiles


@pytest.fixture(scope="module")
def rides(tmp_path_factory):
    """The simulated ride of seed 1 cut into four sessions, one quarter of its frames each."""
    from osgeo import ogr
    from street2gis.algorithms.io.recording_reader import import_recording
    root = simulated(1)
    whole = tmp_path_factory.mktemp("whole") / "session.gpkg"
    import_recording(str(root / "recording"), str(whole))
    folder = tmp_path_factory.mktemp("rides")
    ds = ogr.Open(str(whole))
    n = ds.GetLayerByName("frames_stereo").GetFeatureCount()
    ds = None
    paths = []
    for k in range(RIDES):
        path = folder / f"ride{k}.gpkg"
        shutil.copy(whole, path)
        ds = ogr.Open(str(path), 1)
        first, last = k * n // RIDES, (k + 1) * n // RIDES
        ds.ExecuteSQL(f"DELETE FROM frames_stereo WHERE fid <= {first} OR fid > {last}")
        ds = None
        paths.append(str(path))
    return root, folder, paths


def _frames(paths):
    from street2gis.algorithms.street2gis.frames import frames_from_sessions
    return frames_from_sessions(gpkgs=paths)


def _map(root, frames, out, settings=None, progress=None):
    from street2gis.algorithms.progress import SILENT
    from street2gis.algorithms.scaling.cluster import DaskSettings
    from street2gis.algorithms.scaling.votes import run_street_to_gis
    out.mkdir(parents=True, exist_ok=True)
    return run_street_to_gis(frames=frames, settings=settings or DaskSettings(), progress=progress or SILENT,
                             orthophoto=str(root / "world" / "orthophoto.tif"), output_classes=str(out / "classes.tif"),
                             output_elevation=str(out / "elevation.tif"), output_polygons=str(out / "polygons.gpkg"),
                             **OPTIONS)


def _polygons(path):
    from osgeo import ogr
    ds = ogr.Open(str(path))   # held while its layer is read
    return sorted((f.GetField("code"), f.GetField("class"), f.GetGeometryRef().ExportToWkt())
                  for f in ds.GetLayer(0))


def _assert_same_outputs(a, b):
    for key in ("classes", "confidence", "elevation"):
        data_a, profile_a = read_band(getattr(a, key))
        data_b, profile_b = read_band(getattr(b, key))
        assert profile_a["transform"] == profile_b["transform"] and profile_a["crs"] == profile_b["crs"]
        assert np.array_equal(data_a, data_b), f"{key} differs in {(data_a != data_b).sum()} cells"
    assert a.class_pixels == b.class_pixels and a.frames_mapped == b.frames_mapped
    assert _polygons(a.polygons) == _polygons(b.polygons)


@pytest.fixture(scope="module")
def in_process(rides, tmp_path_factory):
    root, _, paths = rides
    return _map(root, _frames(paths), tmp_path_factory.mktemp("one"))


def test_two_workers_give_the_in_process_map(rides, in_process, tmp_path):
    from street2gis.algorithms.scaling.cluster import DaskSettings
    root, _, paths = rides
    assert len({f.session for f in _frames(paths)}) == RIDES and in_process.frames_mapped >= 8
    # three frames to a task: a tile's frames come from several tasks, and a task's frames reach several tiles
    two = _map(root, _frames(paths), tmp_path, DaskSettings(workers=2, tile_cells=SMALL_TILES, frames_per_task=3))
    _assert_same_outputs(in_process, two)
    assert not two.warnings


def test_a_worker_killed_mid_run_changes_nothing(rides, in_process, tmp_path):
    from distributed import default_client
    from street2gis.algorithms.progress import Progress
    from street2gis.algorithms.scaling.cluster import DaskSettings
    root, _, paths = rides
    killed = []

    def kill_one_worker(fraction, message):
        if not killed and message and message.startswith("frame ") and fraction > 0.1:
            pid = sorted(default_client().run(os.getpid).values())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
    result = _map(root, _frames(paths), tmp_path, DaskSettings(workers=2, tile_cells=SMALL_TILES),
                  Progress(kill_one_worker))
    assert killed, "no worker was killed"
    _assert_same_outputs(in_process, result)


def test_cancel_stops_the_tasks_and_writes_nothing(rides, tmp_path):
    from street2gis.algorithms.progress import Cancelled, Progress
    from street2gis.algorithms.scaling.cluster import DaskSettings
    root, _, paths = rides
    ticks = []
    with pytest.raises(Cancelled):
        _map(root, _frames(paths), tmp_path, DaskSettings(workers=2, tile_cells=SMALL_TILES),
             Progress(lambda fraction, message: ticks.append(fraction), lambda: len(ticks) >= 3))
    assert not list(tmp_path.iterdir()), list(tmp_path.iterdir())


def test_sessions_folder_through_processing_with_two_workers(qgis_app, rides, in_process, tmp_path):
    root, folder, _ = rides
    res = run_processing("street2gis:street_to_gis", {
        "INPUT": str(folder / "*.gpkg"), "ORTHOPHOTO": str(root / "world" / "orthophoto.tif"), "WORKERS": 2,
        "RADIUS": OPTIONS["radius_m"], "FRAME_SPACING": OPTIONS["frame_spacing_m"],
        "OUTPUT_CLASSES": str(tmp_path / "classes.tif"), "OUTPUT_ELEVATION": str(tmp_path / "elevation.tif"),
        "OUTPUT_POLYGONS": str(tmp_path / "polygons.gpkg")})
    assert res["FRAMES"] == in_process.frames_mapped
    assert np.array_equal(read_band(res["OUTPUT_CLASSES"])[0], read_band(in_process.classes)[0])
    assert _polygons(res["OUTPUT_POLYGONS"]) == _polygons(in_process.polygons)


def test_tile_map_of_two_rides_on_two_workers_is_the_in_process_one(rides, tmp_path):
    from osgeo import ogr
    from street2gis.algorithms.scaling.cluster import DaskSettings
    from street2gis.algorithms.scaling.views import run_build_tilemap
    _, _, paths = rides
    made = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}" / "tilemap.gpkg"
        out.parent.mkdir()
        summary = run_build_tilemap(sessions=paths[:2], output_gpkg=str(out), settings=DaskSettings(workers=workers))
        ds = ogr.Open(str(out))
        tiles = [(f.GetField("frame"), f.GetField("x"), f.GetField("y"), f.GetField("landmarks"))
                 for f in ds.GetLayerByName("tiles")]
        ds = None
        files = {p.name: p.read_bytes() for p in (out.parent / "tilemap_tiles").iterdir()}
        made[workers] = (summary.tiles, tiles, files)
    assert made[1][0] > 0 and made[1][:2] == made[2][:2]
    assert made[1][2].keys() == made[2][2].keys() and all(made[1][2][k] == made[2][2][k] for k in made[1][2])


def test_a_session_outside_the_orthophoto_is_named(rides, tmp_path):
    root, _, paths = rides
    frames = _frames(paths[:2])
    for f in frames:
        if f.session == paths[1]:
            f.lat += 0.05    # 5.5 km north, off the simulated district
    result = _map(root, frames, tmp_path)
    assert any(paths[1] in w and "outside the orthophoto" in w for w in result.warnings), result.warnings


def test_unreachable_scheduler_is_a_clear_message():
    from street2gis.algorithms.progress import UserError
    from street2gis.algorithms.scaling.cluster import DaskSettings, dask_client
    with pytest.raises(UserError, match="Cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        with dask_client(DaskSettings(scheduler="tcp://127.0.0.1:9", connect_timeout_s=2)):
            pass


def test_unreachable_scheduler_stops_the_run_with_that_message(rides, tmp_path):
    """The cluster starts on a thread while the run is prepared: its failure still stops the run, with its
    message, before any frame is mapped or anything written."""
    from street2gis.algorithms.progress import UserError
    from street2gis.algorithms.scaling.cluster import DaskSettings
    root, _, paths = rides
    with pytest.raises(UserError, match="Cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        _map(root, _frames(paths[:1]), tmp_path, DaskSettings(scheduler="tcp://127.0.0.1:9", connect_timeout_s=2))
    assert not list(tmp_path.iterdir()), list(tmp_path.iterdir())


def test_in_process_runs_onnx_on_one_thread_unless_told():
    from street2gis.algorithms.scaling.votes import IN_PROCESS_ONNX_THREADS, in_process_models
    from street2gis.algorithms.street2gis.models import Models
    assert IN_PROCESS_ONNX_THREADS == 1
    assert in_process_models(None).threads == 1
    chosen = in_process_models(Models(cross_view="cv.onnx", features=""))
    assert (chosen.threads, chosen.cross_view, chosen.features) == (1, "cv.onnx", "")
    assert in_process_models(Models(threads=2)).threads == 2


def test_workers_without_the_packages_are_named():
    from distributed import Client, LocalCluster
    from street2gis.algorithms.progress import UserError
    from street2gis.algorithms.scaling.cluster import check_workers
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        check_workers(client)
        with pytest.raises(UserError, match="lack packages the tasks need: .*street2gis_core_not_here"):
            check_workers(client, modules=("numpy", "street2gis_core_not_here"))


def test_session_inputs(rides, tmp_path):
    from street2gis.algorithms.progress import UserError
    from street2gis.algorithms.scaling.inputs import session_paths
    _, folder, paths = rides
    assert session_paths(str(folder)) == paths
    assert session_paths(";".join(paths[:2])) == paths[:2]
    assert session_paths(str(folder / "ride*.gpkg")) == paths
    with pytest.raises(UserError, match="do not exist"):
        session_paths(f"{paths[0]};{tmp_path / 'nowhere.gpkg'}")


def test_local_workers_keep_glibcs_malloc_settings():
    """Dask's MALLOC_TRIM_THRESHOLD_ on its workers costs a frame 1.5x the CPU (docs/scaling.md): local workers go
    without it, and without a memory limit."""
    from street2gis.algorithms.scaling.cluster import DaskSettings, dask_client
    with dask_client(DaskSettings(workers=2)) as client:
        env = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
        limits = {w["memory_limit"] for w in client.scheduler_info(n_workers=-1)["workers"].values()}
    assert len(env) == 2 and set(env.values()) == {os.environ.get("MALLOC_TRIM_THRESHOLD_")}, env
    assert limits == {0}, limits     # no memory monitor polling the workers every 100 ms (docs/scaling.md)


def test_frames_per_task_grows_with_the_run():
    from street2gis.algorithms.scaling.votes import MAX_FRAMES_PER_TASK, frames_per_task
    assert frames_per_task(10, 2) == 1 and frames_per_task(91, 2) == 2
    assert frames_per_task(250_000, 64) == MAX_FRAMES_PER_TASK


def test_map_tiles_take_every_frame_whose_footprint_reaches_them():
    from street2gis.algorithms.scaling.votes import map_tiles
    # a 160-cell frame tile at row -10, col 100 on a 200 x 300 grid of 48-cell tiles, and one inside a single tile
    tiles = map_tiles(200, 300, 48, [(-10, 100, 160), (50, 50, 10)])
    reached = {t.window[0] // 48 * 10 + t.window[2] // 48: t.frames for t in tiles}
    first = sorted(k for k, frames in reached.items() if 0 in frames)
    assert first == [r * 10 + c for r in range(4) for c in range(2, 6)]
    assert [k for k, frames in reached.items() if 1 in frames] == [11]
    assert all(t.window[1] <= 200 and t.window[3] <= 300 for t in tiles)
