"""Train the sound event classifier on simulated street soundscapes (seeds
1000 and up; the evaluation recordings of docs/audio.md use seeds below
100) and export it to ONNX with its contract.

Each training soundscape is a minute of the street (algorithms/simulation/
audio_sim.py: the twelve classes at varied distances over traffic, heard by
a rider moving at 0-5 m/s) run through the real detector: a window starts
at the onset the detector found (or the true one where it found none, and
twice more jittered by up to 50 ms), exactly as detect_audio_events cuts it."""
from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..algorithms.atomic import atomic_write_text
from ..algorithms.audio.classify import SHIPPED_MODEL, TASK, Window, window_features
from ..algorithms.audio.event_classes import AUDIO_EVENT_CLASSES
from ..algorithms.audio.features import LogMelSpec, log_mel
from ..algorithms.audio.onsets import detect_segments
from ..algorithms.model_contract import ModelContract
from .export import export_onnx

FIRST_SEED = 1000
SOUNDSCAPE_S = 60.0
FRAMES = 128                   # 1.28 s windows
WINDOW = Window()
MATCH_S = 0.25


def random_listener(rng, duration_s):
    """A rider's path: speed 0-5 m/s, turning now and then (recorder time)."""
    from ..algorithms.simulation.audio_sim import Listener
    t = np.arange(-2.0, duration_s + 2.0, 0.1)
    speed = np.clip(rng.uniform(0.0, 5.0) + np.cumsum(rng.normal(0.0, 0.05, t.size)), 0.0, 6.0)
    heading = rng.uniform(0, 2 * np.pi) + np.cumsum(rng.normal(0.0, 0.03, t.size))
    x = np.cumsum(speed * np.sin(heading) * 0.1)
    y = np.cumsum(speed * np.cos(heading) * 0.1)
    return Listener(t_s=t, x=x, y=y)


def soundscape_windows(seed: int):
    """(windows (N, 1, 64, 128) float32, labels (N,)) of one training soundscape."""
    from ..algorithms.simulation.audio_sim import simulate_street_audio, street_events
    rng = np.random.default_rng(seed)
    listener = random_listener(rng, SOUNDSCAPE_S)
    events = street_events(SOUNDSCAPE_S, listener, seed=seed, gap_s=(1.5, 3.0))
    recorder, _, truth = simulate_street_audio(SOUNDSCAPE_S, listener, events, seed=seed, camera_rate=None,
                                               traffic_level=float(rng.uniform(0.005, 0.012)))
    spec = LogMelSpec()
    mel_db = log_mel(recorder.astype(np.float32) / 32768.0, truth["recorder_rate"], spec)
    found = np.array([s.onset_frame for s in detect_segments(mel_db, spec.hop_s)]) * spec.hop_s
    onsets, labels = [], []
    for e in truth["events"]:
        near = found[np.abs(found - e["onset_s"]) <= MATCH_S] if found.size else found
        start = float(near[np.argmin(np.abs(near - e["onset_s"]))]) if near.size else e["onset_s"]
        for jitter in (0.0, *rng.uniform(-0.05, 0.05, 2)):
            onsets.append(start + jitter)
            labels.append(e["code"])
    x = window_features(mel_db, np.round(np.array(onsets) / spec.hop_s), FRAMES,
                        int(round(WINDOW.start_s / spec.hop_s)), WINDOW)
    return x, np.array(labels, np.int64)


def make_data(seeds, workers):
    """Windows, labels and the soundscape (index into ``seeds``) of each."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        parts = list(pool.map(soundscape_windows, seeds))
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([np.full(len(p[1]), k) for k, p in enumerate(parts)]))


def audio_contract(mean, std, info):
    spec = LogMelSpec()
    return ModelContract(
        task=TASK,
        inputs=[{"name": "log_mel", "shape": [-1, 1, spec.n_mels, FRAMES], "channels": ["log_mel_db"],
                 "normalisation": {"mean": [float(mean)], "std": [float(std)]},
                 "log_mel": spec.to_dict(),
                 "window": {"start_s": WINDOW.start_s, "reference": WINDOW.reference,
                            "floor_db": WINDOW.floor_db}}],
        outputs=[{"name": "logits", "shape": [-1, len(AUDIO_EVENT_CLASSES)], "role": "class_logits",
                  "activation": "softmax",
                  "meaning": "logits of the sound event classes for the window starting at an onset"}],
        classes={str(c): name for c, name in enumerate(AUDIO_EVENT_CLASSES)}, training_data=info, version="1")


def main(output_dir: Path, quick: bool = False) -> Path:
    import torch

    from .audio_events_nets import AudioEventNet
    threads = int(os.environ.get("STREET2GIS_AUDIO_THREADS", "2"))
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    # the whole run, data included: 10 minutes on two cores at most
    budget_s = 20.0 if quick else float(os.environ.get("STREET2GIS_AUDIO_MINUTES", "9")) * 60.0
    n_train, n_val = (2, 1) if quick else (int(os.environ.get("STREET2GIS_AUDIO_SOUNDSCAPES", "90")), 10)
    start = time.time()
    seeds = list(range(FIRST_SEED, FIRST_SEED + n_train + n_val))
    # STREET2GIS_AUDIO_CACHE: an .npz of the windows, made once and reused (while tuning the training)
    cache = os.environ.get("STREET2GIS_AUDIO_CACHE")
    if cache and Path(cache).is_file():
        with np.load(cache) as stored:
            x, y, scape = stored["x"], stored["y"], stored["scape"]
    else:
        x, y, scape = make_data(seeds, workers=threads)
        if cache:
            np.savez(cache, x=x, y=y, scape=scape)
    train = scape < n_train
    x_train, y_train, x_val, y_val = x[train], y[train], x[~train], y[~train]
    mean, std = float(x_train.mean()), float(x_train.std() or 1.0)
    data_s = time.time() - start
    print(f"   {len(x_train)} training and {len(x_val)} validation windows in {data_s:.0f} s", flush=True)
    normalise = lambda a: torch.from_numpy((a - mean) / std)  # noqa: E731
    model = AudioEventNet(len(AUDIO_EVENT_CLASSES))
    epochs = 1 if quick else int(os.environ.get("STREET2GIS_AUDIO_EPOCHS", "24"))
    max_lr = 3e-3
    optimiser = torch.optim.AdamW(model.parameters(), lr=max_lr, weight_decay=1e-3)
    steps, step = epochs * ((len(x_train) + 63) // 64), 0
    train_budget_s = max(budget_s - data_s, 1.0)
    loss_fn = torch.nn.CrossEntropyLoss(label_smoothing=0.05)
    rng = np.random.default_rng(0)
    curves = []
    for epoch in range(epochs):
        model.train()
        order = rng.permutation(len(x_train))
        for i in range(0, len(order), 64):
            idx = order[i:i + 64]
            batch = x_train[idx].copy()
            # a random gain in dB below the peak and a shift of the floor: distance and traffic vary
            batch = np.maximum(batch - rng.uniform(0.0, 6.0, (len(idx), 1, 1, 1)).astype(np.float32),
                               -WINDOW.floor_db)
            # warm-up, then cosine decay to zero by the last epoch or the end of the budget
            done = max(step / steps, (time.time() - start - data_s) / train_budget_s)
            for group in optimiser.param_groups:
                group["lr"] = max_lr * min(1.0, (step + 1) / 50) * 0.5 * (1 + np.cos(np.pi * min(done, 1.0)))
            step += 1
            optimiser.zero_grad()
            loss = loss_fn(model(normalise(batch)), torch.from_numpy(y_train[idx]))
            loss.backward()
            optimiser.step()
        model.eval()
        with torch.no_grad():
            val = model(normalise(x_val)).numpy()
        top1 = float(np.mean(val.argmax(1) == y_val))
        top5 = float(np.mean([label in row for label, row in zip(y_val, np.argsort(-val, 1)[:, :5])]))
        curves.append({"epoch": epoch + 1, "loss": loss.item(), "val_top1": top1, "val_top5": top5,
                       "elapsed_s": time.time() - start})
        print(f"   epoch {epoch + 1}: loss {loss.item():.3f}, validation top-1 {top1:.3f}, top-5 {top5:.3f}",
              flush=True)
        if time.time() - start > budget_s:
            break
    info = (f"simulated street soundscapes, seeds {FIRST_SEED}-{seeds[-1]} ({n_train} x {SOUNDSCAPE_S:.0f} s "
            f"for training, {n_val} for validation), {len(x_train)} windows, {len(curves)} epochs; "
            "synthesised sounds only (docs/audio.md)")
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    path = export_onnx(model, example_inputs=[normalise(x_val[:2])], path=output_dir / SHIPPED_MODEL,
                       contract=audio_contract(mean, std, info))
    if not quick:
        atomic_write_text(output_dir / "audio_events.curves.json", json.dumps(curves, indent=1))
    return path
