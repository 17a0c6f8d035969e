"""Sidewalk segmentation figures (issue 18): time per frame of
segment_sidewalks' core (masks of one sensor, then projection and fusion)
against the mask model alone, on a simulated session; and the evaluation on
simulated rides whose worlds no training used (``--evaluate``: seeds 11-15 and 41-52,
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
# 41-44 were added on 2026-12-25 as a blind check, recorded and scored once after every choice of that
# round had been made on the tuning rides (11-15 had been seen by then); 45-48 (the conditions 11-44 had
# least: light winter, a busy summer irregular city) on the second round of 2026-12-25, recorded before the
# wide camera's retraining and scored once after it; 49-52 (busy winter and light summer, each city) on
# 2026-12-25's third round, recorded before the frames' Doppler positions were tried and scored once after
EVAL_WORLDS = ((11, "light", "summer", False), (12, "busy", "summer", False), (13, "busy", "winter", False),
               (14, "light", "summer", True), (15, "busy", "winter", True),
               (41, "busy", "winter", False), (42, "light", "summer", True), (43, "light", "summer", False),
               (44, "busy", "winter", True),
               (45, "light", "winter", False), (46, "light", "winter", True), (47, "busy", "summer", True),
               (48, "busy", "winter", False),
               (49, "busy", "winter", False), (50, "busy", "winter", True), (51, "light", "summer", False),
               (52, "light", "summer", True))
EVAL_ROUTE_M = 300.0
SENSORS = ("camera", "stereo", "lidar")


def evaluation_session(seed, traffic, season, irregular, folder, fps=0.5, route_m=EVAL_ROUTE_M, orthophoto_changes=0.0):
    """A simulated ride (traffic, camera effects; the orthophoto ``orthophoto_changes`` % out of date)
    imported, synchronised and LiDAR-camera calibrated (from the recording's calibration scenes): the
    session GeoPackage."""
    from street2gis.algorithms.io.recording_reader import import_recording
    from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
    from street2gis.algorithms.sync import sync_streams
    folder = Path(folder)
    gpkg = folder / "session.gpkg"
    if gpkg.is_file():
        return calibrated(with_mount_heights(gpkg))
    simulate_recording(folder, SimulationOptions(
        seed=seed, route_length_m=route_m, direction="clockwise", season=season, traffic=traffic,
        camera_effects=True, irregular=irregular, stereo_fps=fps, camera_fps=fps, lidar_hz=fps,
        orthophoto_changes=orthophoto_changes))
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


EVAL_FPS = 2.0       # frames (and LiDAR scans) per second of the evaluation rides: the recorder's default


def cache_of(fps):
    """The evaluation sessions' folder for a frame rate (0.5 fps: the first rounds' ``sidewalk_eval``)."""
    return CACHE if fps == 0.5 else ROOT / ".build" / f"sidewalk_eval_{fps:g}fps"


def newer_than_the_models(path, code=False):
    """Whether a kept result exists and is newer than every mask model (and with ``code``, than the
    sidewalk pipeline's modules): one made before a retraining is made again."""
    inputs = list((ROOT / "models").glob("sidewalk_*.onnx"))
    if code:
        inputs += list((ROOT / "algorithms" / "sidewalks").glob("*.py"))
    return Path(path).is_file() and Path(path).stat().st_mtime > max(p.stat().st_mtime for p in inputs)


def make_sessions(fps=EVAL_FPS):
    out = []
    for spec in EVAL_WORLDS:
        start = time.time()
        out.append((world_name(*spec), evaluation_session(*spec, cache_of(fps) / world_name(*spec), fps=fps)))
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
            per = [confusion(nets[s].mask(p), t) for p, t in zip(prob, y)]
            pooled = scores(*np.sum(per, axis=0).tolist())
            frames_scores = [scores(*c) for c in per]
            entry["sensors"][s] = {"pooled": pooled, "mean_per_frame": {
                k: float(np.mean([f[k] for f in frames_scores])) for k in ("dice", "fw_accuracy", "mean_iou")},
                "worst_frame_dice": float(min(f["dice"] for f in frames_scores)), "frames": len(x)}
        out.append(entry)
        print(f"   seed {seed} {ride}: " + ", ".join(
            f"{s} {v['pooled']['dice']:.4f}" for s, v in entry["sensors"].items()), flush=True)
    return out


def shipped_digests():
    """{sensor: SHA-256 of the shipped mask model}: which models the recorded figures are of (the test
    of the record, tests/test_sidewalks_record.py, holds them to the files)."""
    import hashlib

    from street2gis.algorithms.sidewalks.masks import shipped_name
    return {s: hashlib.sha256((ROOT / "models" / shipped_name(s)).read_bytes()).hexdigest() for s in SENSORS}


def evaluate(sessions, output=ROOT / "docs" / "sidewalks_eval.json", orthophoto=True, history=None, fps=None):
    """Every sensor and the fusion of all on each evaluation world; the worst world per figure. With
    ``orthophoto`` the frames are registered to the world's orthophoto (the polygons' figures), and
    the same frames' polygons without it are scored too (``polygon_iou_gnss``), with the frames'
    position error against the truth before and after. ``history``: earlier rounds' rows kept."""
    import tempfile

    from street2gis.algorithms.atomic import atomic_write_text
    from street2gis.algorithms.sidewalks import pipeline as P
    from street2gis.algorithms.simulation.sidewalk_truth import SimulatedTruth
    worlds = []
    for name, gpkg in sessions:
        done = gpkg.parent / ("sidewalks_world_ortho.json" if orthophoto else "sidewalks_world.json")
        if newer_than_the_models(done, code=True):
            worlds.append(json.loads(done.read_text()))
            continue
        truth = SimulatedTruth.of(gpkg)
        start = time.time()
        tag = "sidewalks_ortho" if orthophoto else "sidewalks"     # the GNSS-only outputs are kept
        result = P.segment_sidewalks(gpkg, "all", "ground", output=gpkg.parent / f"{tag}.gpkg",
                                     coverage=gpkg.parent / f"{tag}_coverage.tif",
                                     report=gpkg.parent / f"{tag}_report.html", truth=truth,
                                     masks=gpkg.parent / f"{tag}_masks" if orthophoto else None,
                                     update_session=not orthophoto,
                                     orthophoto=orthophoto_of(gpkg) if orthophoto else None,
                                     keep_frame_cells=orthophoto)
        got = result.frame_cells
        entry = {"world": name, "truth": result.truth, "polygon_iou": result.polygon_iou,
                 "sensors": {r.sensor: {k: v for k, v in r.summary().items() if k != "model"} for r in result.runs},
                 "seconds": round(time.time() - start, 1)}
        iou = result.polygon_iou
        entry["polygon_iou"]["precision"] = iou["intersection_m2"] / max(iou["polygons_m2"], 1e-9)
        entry["polygon_iou"]["recall"] = iou["intersection_m2"] / max(iou["reference_m2"], 1e-9)
        if orthophoto and got:
            reg = dict(result.registration)
            with tempfile.TemporaryDirectory() as tmp:
                entry["polygon_iou_gnss"] = scored_shifts(gpkg, got, {}, tmp)
                cell = got["grid"].cell
                applied = {k: (int(round(-v[1] / cell)), int(round(v[0] / cell))) for k, v in result.frame_shifts.items()}
                entry["polygon_iou"]["position_rms_m"] = scored_shifts(gpkg, got, applied, tmp)["position_rms_m"]
            entry["registration"] = reg
        worlds.append(entry)
        atomic_write_text(done, json.dumps(entry, indent=1))
        print(f"   {name}: " + ", ".join(f"{s} Dice {v['pooled']['dice']:.4f} (per frame {v['mean_per_frame']['dice']:.4f})"
                                        for s, v in entry["sensors"].items())
              + f"; polygons IoU {result.polygon_iou['iou']:.3f}"
              + (f" (GNSS positions as recorded: {entry['polygon_iou_gnss']['iou']:.3f})" if "polygon_iou_gnss" in entry
                 else ""), flush=True)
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
                           "worst_iou": float(np.min(ious)), "registered_to_orthophoto": bool(orthophoto)}
    if all("polygon_iou_gnss" in w for w in worlds):
        gnss = [w["polygon_iou_gnss"]["iou"] for w in worlds]
        summary["polygons_gnss_positions"] = {"mean_iou": float(np.mean(gnss)), "worst_iou": float(np.min(gnss)),
                                              "worst_world": worlds[int(np.argmin(gnss))]["world"]}
    cache = CACHE / "masks_in_memory.json"
    if newer_than_the_models(cache):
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
    data = {"eval_worlds": [w["world"] for w in worlds], "frames_per_second": fps, "training_seeds": training,
            "models": shipped_digests(), "summary": summary, "worlds": worlds, "masks_in_memory": masks}
    if history:
        data["history"] = history
    atomic_write_text(output, json.dumps(data, indent=1))
    return data


# Tuning rides of the orthophoto registration and the fusion (never the evaluation worlds 11-15): seed
# 16's 40 m ride of the tests, three 300 m rides of street2sat's benchmark cache (seeds 21, 24: grid; 33:
# irregular; their stereo camera at 2 fps, the wide camera and LiDAR at 0.2), and 300 m grid rides with
# every sensor made by evaluation_session: seed 17 at 1 fps (light, winter), 18 at 2 fps (busy, summer)
# and 19 at 2 fps (light, winter; the check of the round that chose the Markov track and range weights);
# since 2026-12-25 also 20 (grid, its orthophoto 20 % out of date) and 27 (irregular, busy), 2 fps
TUNE_RIDES = (("seed16-40m", ROOT / ".build" / "sw_register_tune" / "seed16-ride" / "session.gpkg", "all"),
              ("grid-s21-300m", ROOT / ".build" / "cache" / "s2s_eval" / "grid-s21-300m_clockwise" / "session.gpkg", "stereo"),
              ("grid-s24-300m-winter-busy", ROOT / ".build" / "cache" / "s2s_eval" / "grid-s24-300m-winter-busy_clockwise" / "session.gpkg", "stereo"),
              ("irregular-s33-300m-busy", ROOT / ".build" / "cache" / "s2s_eval" / "irregular-s33-300m-busy_clockwise" / "session.gpkg", "stereo"),
              ("grid-s17-1fps", ROOT / ".build" / "sw_register_tune" / "s17-1fps" / "session.gpkg", "all"),
              ("grid-s18-2fps-busy", ROOT / ".build" / "sw_tune3" / "s18-2fps" / "session.gpkg", "all"),
              ("grid-s19-2fps-winter", ROOT / ".build" / "sw_tune3" / "s19-2fps" / "session.gpkg", "all"),
              ("grid-s20-2fps-changes20", ROOT / ".build" / "sw_tune3" / "s20-2fps-changes20" / "session.gpkg", "all"),
              ("irregular-s27-2fps-busy", ROOT / ".build" / "sw_tune3" / "s27-2fps-irregular" / "session.gpkg", "all"))
# name: ((seed, traffic, season, irregular), frames per second, orthophoto out of date by %)
TUNE_SESSIONS = {"grid-s17-1fps": ((17, "light", "winter", False), 1.0, 0.0),
                 "grid-s18-2fps-busy": ((18, "busy", "summer", False), 2.0, 0.0),
                 "grid-s19-2fps-winter": ((19, "light", "winter", False), 2.0, 0.0),
                 "grid-s20-2fps-changes20": ((20, "light", "summer", False), 2.0, 20.0),
                 "irregular-s27-2fps-busy": ((27, "busy", "summer", True), 2.0, 0.0)}


def orthophoto_of(gpkg):
    """A simulated session's orthophoto (its world folder), the one a user would bring."""
    from street2gis.algorithms.simulation.sidewalk_truth import SimulatedTruth
    truth = SimulatedTruth.of(gpkg)
    return truth.world_dir / truth.truth["world_files"]["orthophoto"]


def captured_frames(gpkg, sensor, folder):
    """segment_sidewalks' per-frame cells of a ride (with the shipped models), kept in ``folder``
    until a mask model or the pipeline changes."""
    import pickle
    import tempfile

    from street2gis.algorithms.sidewalks.pipeline import segment_sidewalks
    cache = Path(folder) / "frames.pkl"
    if newer_than_the_models(cache, code=True):
        return pickle.loads(cache.read_bytes())
    with tempfile.TemporaryDirectory() as tmp:
        got = segment_sidewalks(gpkg, sensor, "ground", output=Path(tmp) / "s.gpkg", masks=Path(tmp) / "m",
                                update_session=False, keep_frame_cells=True).frame_cells
    Path(folder).mkdir(parents=True, exist_ok=True)
    cache.write_bytes(pickle.dumps(got))
    return got


def scored_shifts(gpkg, got, shifts, tmp):
    """Polygons of the captured frames under ``shifts``: IoU, precision, recall, and the frames'
    position error (RMS, m) against the world's truth."""
    from street2gis.algorithms.sidewalks.pipeline import FUSION_ORDER, _write_outputs
    from street2gis.algorithms.sidewalks.project import Fusion
    from street2gis.algorithms.sidewalks.register import shifted
    from street2gis.algorithms.simulation.sidewalk_truth import SimulatedTruth
    truth = SimulatedTruth.of(gpkg)
    fusions = shifted(got["records"], shifts, got["grid"])
    fusion = Fusion.combined([fusions[s] for s in FUSION_ORDER if s in fusions])
    out = Path(tmp) / f"p{len(list(Path(tmp).glob('*.gpkg')))}.gpkg"
    _write_outputs(fusion, got["epsg"], out, None)
    iou = truth.polygon_iou(out)
    err = []
    cell = got["grid"].cell
    for f in got["records"]:
        true = truth.truth[f"frames_{f.sensor}"][f.frame]
        dr, dc = shifts.get((f.sensor, f.frame), (0, 0))
        err.append(np.hypot(f.x + dc * cell - true["x"], f.y - dr * cell - true["y"]))
    return {"iou": round(iou["iou"], 4), "precision": round(iou["intersection_m2"] / max(iou["polygons_m2"], 1e-9), 4),
            "recall": round(iou["intersection_m2"] / max(iou["reference_m2"], 1e-9), 4),
            "position_rms_m": round(float(np.sqrt(np.mean(np.square(err)))), 3)}


def tune_registration(rides=TUNE_RIDES, grid=None, folder=ROOT / ".build" / "sw_register_tune"):
    """IoU of the tuning rides' polygons without and with the registration, for each parameter set
    in ``grid`` (dicts of register()'s keywords; default: the shipped ones)."""
    import tempfile

    from street2gis.algorithms.sidewalks.register import register
    grid = grid or [{}]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, gpkg, sensor in rides:
            if not gpkg.is_file() and name in TUNE_SESSIONS:
                spec, fps, changes = TUNE_SESSIONS[name]
                gpkg = evaluation_session(*spec, gpkg.parent, fps=fps, orthophoto_changes=changes)
            if not gpkg.is_file():
                print(f"   {name}: no session {gpkg}", flush=True)
                continue
            got = captured_frames(gpkg, sensor, gpkg.parent if name in TUNE_SESSIONS else Path(folder) / name)
            base = scored_shifts(gpkg, got, {}, tmp)
            print(f"   {name} ({sensor}, {len(got['records'])} frames): without {base}", flush=True)
            for params in grid:
                start = time.time()
                shifts, reg = register(got["records"], got["grid"], got["epsg"], orthophoto_of(gpkg), **params)
                r = scored_shifts(gpkg, got, shifts, tmp)
                rows.append({"ride": name, "params": params, "without": base, "with": r,
                             "whole_ride": reg.whole_ride, "seconds": round(time.time() - start, 1)})
                print(f"      {params}: {r} whole {reg.whole_ride} ({rows[-1]['seconds']} s)", flush=True)
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sessions", action="store_true", help="only make the evaluation sessions")
    parser.add_argument("--evaluate", action="store_true", help="score the evaluation worlds (docs/sidewalks_eval.json)")
    parser.add_argument("--made", action="store_true", help="with --evaluate: only the sessions already made")
    parser.add_argument("--tune", action="store_true", help="the orthophoto registration on the tuning rides")
    parser.add_argument("--fps", type=float, default=EVAL_FPS, help="frame rate of the evaluation rides")
    parser.add_argument("--no-orthophoto", action="store_true", help="GNSS positions only (no registration)")
    parser.add_argument("--output", default="", help="the figures' JSON (default docs/sidewalks_eval.json)")
    parser.add_argument("--history", default="", help="keep the figures now in docs/sidewalks_eval.json as a "
                        "history row with this label")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / ".build" / "pkg"))
    if args.sessions:
        make_sessions(args.fps)
    if args.tune:
        tune_registration()
    if args.evaluate:
        made = [(world_name(*w), cache_of(args.fps) / world_name(*w) / "session.gpkg") for w in EVAL_WORLDS]
        old = ROOT / "docs" / "sidewalks_eval.json"
        history = None
        if old.is_file():
            before = json.loads(old.read_text())
            history = before.get("history", [])
            if args.history:
                history = history + [{"label": args.history, "summary": before["summary"], "polygons": {
                    w["world"]: {"iou": w["polygon_iou"]["iou"],
                                 "precision": w["polygon_iou"]["intersection_m2"] / max(w["polygon_iou"]["polygons_m2"], 1e-9),
                                 "recall": w["polygon_iou"]["intersection_m2"] / max(w["polygon_iou"]["reference_m2"], 1e-9),
                                 "reference_seen_share": w["polygon_iou"].get("reference_seen_share"),
                                 "iou_gnss_positions": w.get("polygon_iou_gnss", {}).get("iou"),
                                 "shift_summary": {k: w.get("registration", {}).get(k)
                                                   for k in ("mean_shift_m", "max_shift_m", "whole_ride")}}
                    for w in before["worlds"]}}]
        evaluate([m for m in made if m[1].is_file()] if args.made else make_sessions(args.fps),
                 orthophoto=not args.no_orthophoto, history=history, fps=args.fps,
                 output=Path(args.output) if args.output else ROOT / "docs" / "sidewalks_eval.json")
