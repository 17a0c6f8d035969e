"""Fine-tuning figures (issue 15) on a domain the shipped models never saw: the
Helsinki real-layout world (data/layouts/helsinki-centre.osm.pbf) in winter,
recorded from a backpack (CAMERA_HEIGHT 1.7 m) with a narrower stereo lens
(STEREO_HFOV 70 deg). Shipped against fine-tuned models, measured the same way
on the held-out validation blocks:

* train_street_to_gis: macro F1 of street_to_gis (classes 1-5) on the
  validation area (target: up by >= 0.05, or >= 0.90);
* train_depth: AbsRel on the held-out frames, LiDAR through the session's
  calibration as the target (target: <= 0.7 x the shipped model's).

``make bench`` fine-tunes for S2G_FT_MINUTES (default 4) and
S2G_FT_DEPTH_MINUTES (default 2) minutes on the shared CPU; the issue's
15-minute figure comes from the same code with S2G_FT_MINUTES=15 (its numbers
are in docs/fine-tuning.md). The world is built once into
.build/bench_fine_tune/ (about 5 minutes). Results also go to
.build/bench_fine_tune.json."""
import json
import os
import time
from pathlib import Path

from bench.common import Figure

ROOT = Path(__file__).resolve().parents[1]
WORLD = ROOT / ".build" / "bench_fine_tune"
MINUTES = float(os.environ.get("S2G_FT_MINUTES", "4"))
DEPTH_MINUTES = float(os.environ.get("S2G_FT_DEPTH_MINUTES", "2"))
DOMAIN = dict(seed=4, route_length_m=700.0, season="winter", direction="both", camera_height_m=1.7,
              stereo_hfov_deg=70.0, stereo_fps=1.0, camera_fps=0.5, lidar_hz=2.0, imu_hz=50.0, gnss_hz=5.0,
              layout=str(ROOT / "data" / "layouts" / "helsinki-centre.osm.pbf"))


def prepare_world(folder=WORLD, options=DOMAIN):
    """Simulate, import, sync and calibrate (LiDAR to camera, stored in the session) once;
    returns the session GeoPackage."""
    from street2gis.algorithms import session
    from street2gis.algorithms.calibration import calibrate_lidar_camera
    from street2gis.algorithms.io.recording_reader import import_recording
    from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
    from street2gis.algorithms.sync import sync_streams
    folder = Path(folder)
    gpkg = folder / "session.gpkg"
    if gpkg.is_file():
        return gpkg
    simulate_recording(str(folder), SimulationOptions(**options))
    staged = folder / "staged.gpkg"
    import_recording(str(folder / "recording"), str(staged))
    sync_streams(str(staged))
    calib = calibrate_lidar_camera(input_path=str(folder / "recording"), output_json=str(folder / "extrinsics.json"))
    session.update_session(str(staged), calibration=[{
        "name": "lidar_to_camera", "kind": "extrinsics", "stream": "lidar", "reference": "stereo",
        "method": calib.method, "confidence": 1.0, "value": {"R": calib.R.tolist(), "t": calib.t.tolist(),
                                                            "rms_px": float(calib.rms_px)}}])
    os.replace(staged, gpkg)
    return gpkg


def evaluate(minutes=MINUTES, depth_minutes=DEPTH_MINUTES, folder=WORLD, out=None):
    from street2gis.models.fine_tune import FineTuneOptions, fine_tune_street_to_gis
    from street2gis.models.fine_tune_depth import DepthFineTuneOptions, fine_tune_depth
    gpkg = prepare_world(folder)
    out = Path(out or folder / "out")
    world = Path(folder) / "world"
    t = time.time()
    cv = fine_tune_street_to_gis(FineTuneOptions(
        sessions=[str(gpkg)], orthophoto=str(world / "orthophoto.tif"), reference=str(world / "reference.gpkg"),
        output=str(out / "cross_view.onnx"), output_validation_area=str(out / "validation.gpkg"),
        report=str(out / "street_to_gis.html"), time_limit_min=minutes))
    depth = fine_tune_depth(DepthFineTuneOptions(sessions=[str(gpkg)], output=str(out / "street_depth.onnx"),
                                                 report=str(out / "depth.html"), time_limit_min=depth_minutes))
    res = {"minutes": minutes, "depth_minutes": depth_minutes, "domain": {k: v for k, v in DOMAIN.items()},
           "street_to_gis": json.loads(Path(cv.report["json"]).read_text()),
           "depth": json.loads(Path(depth.report["json"]).read_text()), "seconds": time.time() - t}
    for key in ("street_to_gis", "depth"):
        res[key].pop("curves", None)
    path = ROOT / ".build" / "bench_fine_tune.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(res, indent=1, default=float))
    return res


def run():
    res = evaluate()
    s, d = res["street_to_gis"], res["depth"]
    where = f"Helsinki winter, camera 1.7 m, stereo 70 deg; {res['minutes']:g} min fine-tune"
    figs = [Figure(f"macro F1 on the held-out area, fine-tuned ({where})", s["macro_f1_after"], "", "shipped models",
                   s["macro_f1_before"], ">= shipped + 0.05 or >= 0.90", False),
            Figure("macro F1 (road, sidewalk, building, vegetation) on the held-out area, fine-tuned",
                   s["macro_f1_4_classes_after"], "", "shipped models", s["macro_f1_4_classes_before"], "", False),
            Figure("fine-tuning steps in the time limit", s["steps"], "steps"),
            Figure(f"street depth AbsRel on held-out frames, fine-tuned ({res['depth_minutes']:g} min, LiDAR target)",
                   d["absrel_after"], "", "shipped model", d["absrel_before"], "<= 0.7 x shipped")]
    for cls, c in s["after"]["classes"].items():
        before = s["before"]["classes"][cls]["iou"]
        # a ratio needs a baseline: a class the shipped models never got right (or absent) is named with it
        if before and before == before:
            figs.append(Figure(f"IoU {cls} on the held-out area, fine-tuned", c["iou"], "", "shipped models",
                               before, "", False))
        else:
            figs.append(Figure(f"IoU {cls} on the held-out area, fine-tuned (shipped: {before:.3g}, "
                               f"{s['before']['classes'][cls]['support']} cells)", c["iou"], "", lower_is_better=False))
    return figs
