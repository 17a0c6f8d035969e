"""Sidewalk segmentation figures (issue 18): time per frame of
segment_sidewalks' core (masks of one sensor, then projection and fusion)
against the mask model alone, on a simulated session; and the evaluation on
simulated rides whose worlds no training used (``--evaluate``: seeds 11-15,
traffic and camera effects, written to docs/sidewalks_eval.json and quoted
in docs/sidewalks.md). Training uses seeds 1000 and up (models/train_sidewalks.py)."""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .common import Figure, best_time

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".build" / "sidewalk_eval"
# (seed, traffic, season, irregular city): every one with camera effects
EVAL_WORLDS = ((11, "light", "summer", False), (12, "busy", "summer", False), (13, "busy", "winter", False),
               (14, "light", "summer", True), (15, "busy", "winter", True))
EVAL_ROUTE_M = 300.0
SENSORS = ("camera", "stereo", "lidar")


def evaluation_session(seed, traffic, season, irregular, folder, fps=0.5, route_m=EVAL_ROUTE_M):
    """A simulated ride (traffic, camera effects) imported, synchronised and LiDAR-camera calibrated
    (from the recording's calibration scenes): the session GeoPackage."""
    from street2gis.algorithms.io.recording_reader import import_recording
    from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
    from street2gis.algorithms.sync import sync_streams
    folder = Path(folder)
    gpkg = folder / "session.gpkg"
    if gpkg.is_file():
        return calibrated(with_mount_heights(gpkg))
    simulate_recording(folder, SimulationOptions(
        seed=seed, route_length_m=route_m, direction="clockwise", season=season, traffic=traffic,
        camera_effects=True, irregular=irregular, stereo_fps=fps, camera_fps=fps, lidar_hz=fps))
    tmp = folder / "session.tmp.gpkg"
    import_recording(folder / "recording", tmp)
    sync_streams(tmp)
    tmp.replace(gpkg)
    return calibrated(gpkg)


def with_mount_heights(gpkg):
    """A simulated session recorded before the recorder wrote the cameras' ``mount_height_m``: the
    values it writes now (stereo camera at the rig's camera height, the wide camera 0.15 m lower:
    algorithms/simulation/recording.py) put into the session's manifest and the recording's; the
    images are those the recorder makes now."""
    from street2gis.algorithms import session as S
    info = S.read_info(gpkg)
    manifest = info.get("manifest") or {}
    sensors = manifest.get("sensors", {})
    want = {"stereo": 0.0, "camera": 0.15}
    if all("mount_height_m" in sensors.get(s, {}) for s in want if s in sensors):
        return gpkg
    truth = json.loads((Path(info["recording"]).parent / "world" / "truth.json").read_text())
    height = float(truth["options"]["camera_height_m"])
    for s, below in want.items():
        if s in sensors:
            sensors[s]["mount_height_m"] = round(height - below, 3)
    rec_json = Path(info["recording"]) / "recording.json"
    on_disk = json.loads(rec_json.read_text())
    for s in want:
        if s in on_disk.get("sensors", {}) and s in sensors:
            on_disk["sensors"][s]["mount_height_m"] = sensors[s]["mount_height_m"]
    rec_json.write_text(json.dumps(on_disk, indent=1))
    S.update_session(gpkg, info={"manifest": manifest})
    return gpkg


def calibrated(gpkg):
    """The session with its lidar_to_camera row (calibrate_lidar_camera on its recording's scenes)."""
    from street2gis.algorithms import session as S
    from street2gis.algorithms.calibration import calibrate_lidar_camera
    if not any(r["name"] == "lidar_to_camera" for r in S.read_calibration(gpkg)):
        calibrate_lidar_camera(None, Path(gpkg).with_name("extrinsics.json"), session_gpkg=gpkg)
    return gpkg


def world_name(seed, traffic, season, irregular):
    return f"{'irregular' if irregular else 'grid'}-s{seed}-{traffic}-{season}"


def make_sessions():
    out = []
    for spec in EVAL_WORLDS:
        start = time.time()
        out.append((world_name(*spec), evaluation_session(*spec, CACHE / world_name(*spec))))
        print(f"   {out[-1][0]}: {out[-1][1]} ({time.time() - start:.0f} s)", flush=True)
    return out


def run():
    """Time per frame of each sensor (masks, then projection and fusion) against its mask model alone."""
    import tempfile

    from street2gis.algorithms.sidewalks.pipeline import segment_sidewalks
    figures = []
    with tempfile.TemporaryDirectory() as tmp:
        gpkg = evaluation_session(16, "light", "summer", False, Path(tmp) / "ride", fps=1.0, route_m=60.0)
        for sensor in SENSORS:
            result = segment_sidewalks(gpkg, sensor, "ground", output=Path(tmp) / f"{sensor}.gpkg",
                                       masks=Path(tmp) / "masks", update_session=False)
            s = result.runs[0].summary()["seconds_per_frame"]
            figures.append(Figure(f"segment_sidewalks {sensor} ({len(result.runs[0].frames)} frames), per frame",
                                  sum(s.values()), "s", "the mask model alone", s["mask"],
                                  target="under the frame interval: 0.5 s (2 fps)" if sensor != "lidar" else
                                  "under the simulated scan interval (1 s); a real OS1 turns at 10 Hz"))
    return figures


MASK_EVAL_SEEDS = (11, 12, 13, 14, 15)
MASK_EVAL_FRAMES = 16


def evaluate_masks(seeds=MASK_EVAL_SEEDS, frames=MASK_EVAL_FRAMES):
    """Mask scores of the shipped models on rides rendered in memory exactly as the training samples
    (models/sidewalk_data.py: traffic, furniture on some, camera effects, the recording's sensor
    geometry) but on the evaluation seeds; per world and sensor, pooled and per frame."""
    from street2gis.algorithms.sidewalks.evaluate import confusion, scores
    from street2gis.algorithms.sidewalks.masks import SidewalkModel
    from street2gis.models.sidewalk_data import world_samples
    nets = {s: SidewalkModel(s) for s in SENSORS}
    out = []
    for seed in seeds:
        samples, ride = world_samples(seed, frames)
        entry = {"seed": seed, "ride": ride, "sensors": {}}
        for s in SENSORS:
            x, y = samples[s]
            prob = np.concatenate([nets[s](x[i:i + 4]) for i in range(0, len(x), 4)])
            per = [confusion(p >= 0.5, t) for p, t in zip(prob, y)]
            pooled = scores(*np.sum(per, axis=0).tolist())
            frames_scores = [scores(*c) for c in per]
            entry["sensors"][s] = {"pooled": pooled, "mean_per_frame": {
                k: float(np.mean([f[k] for f in frames_scores])) for k in ("dice", "fw_accuracy", "mean_iou")},
                "worst_frame_dice": float(min(f["dice"] for f in frames_scores)), "frames": len(x)}
        out.append(entry)
        print(f"   seed {seed} {ride}: " + ", ".join(
            f"{s} {v['pooled']['dice']:.4f}" for s, v in entry["sensors"].items()), flush=True)
    return out


def evaluate(sessions, output=ROOT / "docs" / "sidewalks_eval.json"):
    """Every sensor and the fusion of all on each evaluation world; the worst world per figure."""
    from street2gis.algorithms.atomic import atomic_write_text
    from street2gis.algorithms.sidewalks.pipeline import segment_sidewalks
    from street2gis.algorithms.simulation.sidewalk_truth import SimulatedTruth
    worlds = []
    for name, gpkg in sessions:
        done = gpkg.parent / "sidewalks_world.json"       # a world scored before with these models and code
        inputs = list((ROOT / "models").glob("sidewalk_*.onnx")) + list((ROOT / "algorithms" / "sidewalks").glob("*.py"))
        if done.is_file() and done.stat().st_mtime > max(p.stat().st_mtime for p in inputs):
            worlds.append(json.loads(done.read_text()))
            continue
        truth = SimulatedTruth.of(gpkg)
        start = time.time()
        result = segment_sidewalks(gpkg, "all", "ground", output=gpkg.parent / "sidewalks.gpkg",
                                   coverage=gpkg.parent / "sidewalks_coverage.tif",
                                   report=gpkg.parent / "sidewalks_report.html", truth=truth)
        entry = {"world": name, "truth": result.truth, "polygon_iou": result.polygon_iou,
                 "sensors": {r.sensor: {k: v for k, v in r.summary().items() if k != "model"} for r in result.runs},
                 "seconds": round(time.time() - start, 1)}
        worlds.append(entry)
        atomic_write_text(done, json.dumps(entry, indent=1))
        print(f"   {name}: " + ", ".join(f"{s} Dice {v['pooled']['dice']:.4f} (per frame {v['mean_per_frame']['dice']:.4f})"
                                        for s, v in entry["sensors"].items())
              + f"; polygons IoU {result.polygon_iou['iou']:.3f}", flush=True)
    summary = {}
    for sensor in SENSORS:
        pooled = [w["sensors"][sensor]["pooled"]["dice"] for w in worlds]
        per_frame = [w["sensors"][sensor]["mean_per_frame"]["dice"] for w in worlds]
        worst = int(np.argmin(pooled))
        summary[sensor] = {"mean_of_worlds_dice": float(np.mean(pooled)),
                           "mean_of_worlds_dice_per_frame": float(np.mean(per_frame)),
                           "worst_world": worlds[worst]["world"], "worst_dice": pooled[worst]}
    ious = [w["polygon_iou"]["iou"] for w in worlds]
    summary["polygons"] = {"mean_iou": float(np.mean(ious)), "worst_world": worlds[int(np.argmin(ious))]["world"],
                           "worst_iou": float(np.min(ious))}
    cache = CACHE / "masks_in_memory.json"
    if cache.is_file() and cache.stat().st_mtime > max(p.stat().st_mtime for p in (ROOT / "models").glob("sidewalk_*.onnx")):
        masks = json.loads(cache.read_text())
    else:
        masks = evaluate_masks()
        atomic_write_text(cache, json.dumps(masks, indent=1))
    summary["masks_in_memory"] = {s: {"mean_of_worlds_dice": float(np.mean([m["sensors"][s]["pooled"]["dice"]
                                                                             for m in masks])),
                                      "worst_seed": int(min(masks, key=lambda m: m["sensors"][s]["pooled"]["dice"])["seed"]),
                                      "worst_dice": float(min(m["sensors"][s]["pooled"]["dice"] for m in masks))}
                                  for s in SENSORS}
    from street2gis.models.train_sidewalks import TRAIN_SEEDS, VAL_SEEDS, spans
    training = {s: f"{spans(TRAIN_SEEDS[s])} (validation {spans(VAL_SEEDS[s])})" for s in SENSORS}
    data = {"eval_worlds": [w["world"] for w in worlds], "training_seeds": training,
            "summary": summary, "worlds": worlds, "masks_in_memory": masks}
    atomic_write_text(output, json.dumps(data, indent=1))
    return data


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sessions", action="store_true", help="only make the evaluation sessions")
    parser.add_argument("--evaluate", action="store_true", help="score the evaluation worlds (docs/sidewalks_eval.json)")
    parser.add_argument("--made", action="store_true", help="with --evaluate: only the sessions already made")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / ".build" / "pkg"))
    if args.sessions:
        make_sessions()
    if args.evaluate:
        made = [(world_name(*w), CACHE / world_name(*w) / "session.gpkg") for w in EVAL_WORLDS]
        evaluate([m for m in made if m[1].is_file()] if args.made else make_sessions())
