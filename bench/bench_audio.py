"""Audio event figures (issue 18): time per minute of audio of the whole
detect_audio_events core (features, onsets, classifier) against the log-mel
features alone, on a simulated street soundscape; and the evaluation on
simulated recordings not used in training (``--evaluate``: seeds 11-15,
written to docs/audio_eval.json and quoted in docs/audio.md)."""
import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from .common import Figure, best_time

EVAL_SEEDS = (11, 12, 13, 14, 15)     # training uses seeds 1000 and up
EVAL_ROUTE_M = 300.0                  # ridden both ways: about 2.5 minutes of audio each
BENCH_MINUTES = 3.0


def soundscape(minutes=BENCH_MINUTES, seed=7):
    from street2gis.algorithms.simulation.audio_sim import simulate_street_audio
    from street2gis.models.train_audio_events import random_listener
    listener = random_listener(np.random.default_rng(seed), minutes * 60.0)
    recorder, _, truth = simulate_street_audio(minutes * 60.0, listener, seed=seed, camera_rate=None)
    return recorder.astype(np.float32) / 32768.0, truth["recorder_rate"]


def run():
    from street2gis.algorithms.audio.classify import AudioEventClassifier
    from street2gis.algorithms.audio.events import find_events
    from street2gis.algorithms.audio.features import log_mel
    samples, rate = soundscape()
    classifier = AudioEventClassifier()
    minutes = samples.size / rate / 60.0
    whole = best_time(lambda: find_events(samples, rate, classifier)) / minutes
    features = best_time(lambda: log_mel(samples, rate)) / minutes
    return [Figure(f"detect audio events ({minutes:.0f} min at {rate} Hz), per minute of audio", whole, "s",
                   "log-mel features alone", features, target="well under real time (60 s)")]


def evaluation_recording(seed, folder):
    """A simulated recording whose audio is the full street soundscape; the
    image and LiDAR streams are kept small (audio does not depend on them)."""
    from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
    return simulate_recording(folder, SimulationOptions(
        seed=seed, route_length_m=EVAL_ROUTE_M, stereo_fps=0.25, camera_fps=0.25, lidar_hz=0.1,
        stereo_size=(64, 64), camera_size=(96, 72), lidar_columns=256))


def truth_events(truth):
    """The true onsets (s on the recorder), classes and the rider's position at each."""
    audio = truth["audio"]
    onsets = np.array([e["onset_s"] for e in audio["events"]])
    host = truth["host_epoch_ns"] + np.round((audio["recorder_start_host_s"] + onsets) * 1e9)
    traj = truth["trajectory"]
    t = np.asarray(traj["host_time_ns"], float)
    return (onsets, [e["kind"] for e in audio["events"]], np.interp(host, t, traj["lat"]),
            np.interp(host, t, traj["lon"]))


def evaluate_recording(seed, folder, model=None):
    from street2gis.algorithms.audio.evaluate import evaluate_events
    from street2gis.algorithms.audio.events import detect_audio_events
    from street2gis.algorithms.io.recording_reader import import_recording
    sim = evaluation_recording(seed, Path(folder) / f"seed{seed}")
    session = Path(folder) / f"seed{seed}.gpkg"
    import_recording(sim.recording, session, check_images=False)
    events = detect_audio_events(session=session, model=model)
    onsets, classes, lat, lon = truth_events(json.loads(Path(sim.truth).read_text()))
    scores = evaluate_events(true_onsets_s=onsets, true_classes=classes, true_lat=lat, true_lon=lon,
                             found_onsets_s=events.start_s, found_top5=[[n for n, _ in row] for row in events.top()],
                             found_lat=events.lat, found_lon=events.lon)
    return dict(scores, seed=seed, audio_s=events.duration_s)


def evaluate(seeds=EVAL_SEEDS, model=None):
    with tempfile.TemporaryDirectory(prefix="s2g-audio-eval-") as folder:
        per_seed = [evaluate_recording(seed, folder, model) for seed in seeds]
    keys = ("recall", "precision", "top1", "top5")
    worst = {k: min(r[k] for r in per_seed) for k in keys}
    worst["position_error_m_max"] = max(r["position_error_m_max"] for r in per_seed)
    pooled = {k: float(np.average([r[k] for r in per_seed], weights=[r["matched"] if k.startswith("top") else
                                                                   r["true_events"] for r in per_seed]))
              for k in ("recall", "top1", "top5")}
    return {"seeds": list(seeds), "recordings": per_seed, "worst": worst, "pooled": pooled}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--evaluate", action="store_true", help="score the evaluation recordings")
    parser.add_argument("--output", default=str(Path(__file__).resolve().parents[1] / "docs" / "audio_eval.json"))
    args = parser.parse_args(argv)
    if args.evaluate:
        from street2gis.algorithms.atomic import atomic_write_text
        result = evaluate()
        atomic_write_text(args.output, json.dumps(result, indent=1))
        for r in result["recordings"]:
            print(f"seed {r['seed']}: {r['true_events']} events, recall {r['recall']:.3f}, precision "
                  f"{r['precision']:.3f}, top-1 {r['top1']:.3f}, top-5 {r['top5']:.3f}, position error "
                  f"max {r['position_error_m_max']:.2f} m")
        print("worst:", result["worst"])
    else:
        for figure in run():
            print(figure.line())


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / ".build" / "pkg"))
    main()
