"""Train the three sidewalk mask models (wide camera, stereo left camera,
LiDAR reflectivity + range image) on simulated rides with traffic, street
furniture and camera effects (models/sidewalk_data.py; seeds 1000 and up,
TRAIN_SEEDS; validation on seeds 1900 and up, VAL_SEEDS) and
export models/sidewalk_<sensor>.onnx with the contract (algorithms/sidewalks/masks.py). A small U-Net per sensor
(models/street2gis_nets.py), BCE + soft Dice loss on random crops, one torch
thread, a wall-clock budget per model (BUDGET_MINUTES; STREET2GIS_SIDEWALK_MINUTES
sets one for all). STREET2GIS_SIDEWALK_CACHE: a folder of the rendered samples, one
.npz per world (world_cached), made once and reused; STREET2GIS_SIDEWALK_SENSORS: a
comma list of the sensors to train.
A model already in the output folder is the start (STREET2GIS_SIDEWALK_INIT=scratch
starts afresh): its weights are loaded (models/onnx_weights.py, norms kept as
exported), and the new model replaces it only when its validation Dice is higher;
the state with the best validation Dice along the run is the one exported. Then the model's
decision threshold (the mask's, in the contract's output entry) is chosen on the validation worlds
as the plugin runs it (decision_threshold), also for a model kept as it was."""
from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import numpy as np

from ..algorithms.model_contract import ModelContract
from ..algorithms.sidewalks.masks import MASK_CLASSES, SENSORS, TASK, WALKABLE_CLASSES, shipped_name
from .export import export_onnx
from .street2gis_train_common import Curve, WallClockSchedule, torch_single_thread

# The training worlds (seed % 2 picks the irregular city) and validation worlds: WORLD_SEEDS the stereo
# camera's and the LiDAR's since 2026-12-25 (1000-1006 and 1900 before) and the first of the camera's. The
# 16 worlds (6 grid, 10 irregular: the camera's worst evaluation worlds were irregular) leave out 1013 and 1019,
# whose irregular cities the layout generator failed on when the shipped model was trained (a shapely
# TopologicalError in layout_irregular.streetscape, since fixed); kept so that `make train` remakes it.
WORLD_SEEDS = tuple(range(1000, 1012)) + (1015, 1017, 1021, 1023)
# The wide camera (since the second run of 2026-12-25) on 24 worlds more and two validation worlds more:
# its errors on validation world 1901 were snowed-over yards beside the sidewalks (both packed snow in
# winter), a cue it learns only from more winter rides; 24 more again (1048-1071) on the third run.
CAMERA_SEEDS = WORLD_SEEDS + tuple(range(1024, 1072))
TRAIN_SEEDS = {"camera": CAMERA_SEEDS, "stereo": WORLD_SEEDS, "lidar": WORLD_SEEDS}
VAL_SEEDS = {"camera": (1900, 1901, 1902, 1903), "stereo": (1900, 1901), "lidar": (1900, 1901)}
FRAMES_PER_WORLD = 32
MEAN, STD = [0.5, 0.5, 0.5], [0.25, 0.25, 0.25]
CROPS = {"camera": (160, 224), "stereo": (160, 160), "lidar": (64, 256)}    # (h, w) training crops
# The cameras' nets see the frame at half its size (the input pooled 2x2, the logits upsampled back in the
# graph): four times less work per step on the shared CPU; the LiDAR's 64 rows are kept.
HALF = {"camera": True, "stereo": True, "lidar": False}
WIDTHS = {"camera": (8, 16, 32, 48, 64), "stereo": (8, 16, 32, 48, 64), "lidar": (12, 24, 32, 48, 64)}
BATCH = 8
# after the data (rendering: 5-60 s a world and sensor, once with the cache); each budget is the run that
# made the shipped model from the one before (2026-12-25, on a quiet machine): the camera's 21,274 steps
# on its 64 worlds (two torch threads; one thread makes about 14,000 in that time), the stereo camera's
# 21,908 and the LiDAR's 5,949 (one thread each)
BUDGET_MINUTES = {"camera": 36.0, "stereo": 30.0, "lidar": 30.0}
# The loss weighs each pixel by the ground distance it sees (GROUND_WEIGHT_M: weight 1 there, clipped to
# GROUND_WEIGHT_CLIP): in the map a far pixel decides a cell almost alone where tens of near ones share
# theirs, and the far sidewalks were where the fused polygons failed (docs/sidewalks.md). The stereo
# camera's rows by the flat ground under the level camera, the LiDAR's pixels by their range; the wide
# camera (its lens distorts the rows) unweighted.
GROUND_WEIGHT_M = 10.0
GROUND_WEIGHT_CLIP = (0.25, 2.0)


def contract(sensor, norm, info):
    lidar = sensor == "lidar"
    return ModelContract(
        task=TASK,
        inputs=[{"name": "lidar" if lidar else "image", "shape": [-1, 2 if lidar else 3, -1, -1],
                 "channels": ["reflectivity", "range_m"] if lidar else ["red", "green", "blue"],
                 "normalisation": norm, "sensor": sensor, "walkable_classes": list(WALKABLE_CLASSES)}],
        outputs=[{"name": "walkable_logit", "shape": [-1, 1, -1, -1], "role": "walkable_logit",
                  "activation": "sigmoid",
                  "meaning": "logit that the pixel is walkable (sidewalk or crosswalk) in the sensor's own view"}],
        classes=dict(MASK_CLASSES), training_data=info, version="1")


def normalisation(sensor, x):
    if sensor != "lidar":
        return {"scale": 1 / 255, "mean": MEAN, "std": STD}
    return {"scale": 1.0, "mean": [float(x[:, c].mean()) for c in range(2)],
            "std": [float(x[:, c].std() or 1.0) for c in range(2)]}


def to_input(sensor, x, norm):
    """Samples -> normalised float32 NCHW (as OnnxModel.normalise does)."""
    x = np.asarray(x, np.float32)
    if sensor != "lidar":
        x = np.moveaxis(x, -1, 1)
    x = x * norm["scale"]
    return ((x - np.array(norm["mean"], np.float32)[None, :, None, None])
            / np.array(norm["std"], np.float32)[None, :, None, None]).astype(np.float32)


def dice(prob, truth, weight=None):
    p, t = prob > 0.5, truth.astype(bool)
    w = np.ones(p.shape, np.float32) if weight is None else np.broadcast_to(weight, p.shape)
    return float(2 * (w * (p & t)).sum() / max((w * p).sum() + (w * t).sum(), 1e-9))


def pixel_weights(sensor, x):
    """(n, h, w) loss weights of the samples ``x`` (as rendered): the ground distance each pixel sees
    over GROUND_WEIGHT_M, clipped (GROUND_WEIGHT_CLIP; rows above the horizon and LiDAR pixels without a
    return take the lower bound); the wide camera's all 1."""
    from ..algorithms.sidewalks.project import ground_depth
    from ..algorithms.simulation.recording import SimulationOptions
    from ..algorithms.simulation.render import CameraIntrinsics
    lo, hi = GROUND_WEIGHT_CLIP
    if sensor == "lidar":
        ground = np.asarray(x[:, 1], np.float32)
    elif sensor == "stereo":
        opt = SimulationOptions()
        k = CameraIntrinsics.from_hfov(*opt.stereo_size, opt.stereo_hfov_deg)
        n, h, w = np.asarray(x).shape[:3]
        ground = np.broadcast_to(ground_depth((h, w), (k.fx, k.fy, k.cx, k.cy), opt.camera_height_m,
                                              max_range=1e9), (n, h, w))
    else:
        return np.ones(np.asarray(x).shape[:3], np.float32)
    return np.clip(ground / GROUND_WEIGHT_M, lo, hi).astype(np.float32)


def spans(seeds):
    """1000, 1001, 1002, 1005 -> '1000-1002, 1005'."""
    out, seeds = [], sorted(seeds)
    for s in seeds:
        if out and s == out[-1][1] + 1:
            out[-1][1] = s
        else:
            out.append([s, s])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in out)


def world_cached(seed, frames, sensors, cache=None):
    """(samples of the sensors asked for, the ride) of one world; with a cache folder, one .npz per world
    and frame count (world_<seed>_<frames>.npz), rendered once and extended when a sensor is missing."""
    from .sidewalk_data import world_samples
    path = Path(cache) / f"world_{seed}_{frames}.npz" if cache else None
    have, ride = {}, None
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=True) as z:
            ride = z["ride"].item()
            have = {k: (z[f"{k}_x"], z[f"{k}_y"]) for k in SENSORS if f"{k}_x" in z}
    missing = [k for k in sensors if k not in have]
    if missing:
        new, ride = world_samples(seed, frames, sensors=missing)
        have.update(new)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            arrays = {f"{k}_{j}": have[k][i] for k in have for i, j in enumerate("xy")}
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, ride=np.array(ride, dtype=object), **arrays)
            tmp.replace(path)
    print(f"   world {seed}: {ride}" + (" (cached)" if not missing else ""), flush=True)
    return {k: have[k] for k in sensors}, ride


def load_data(seeds, val_seeds, frames, cache, sensors=SENSORS):
    """{sensor: (x, y)} for training (each sensor its own worlds: seeds[sensor]) and validation, and the
    rides of the training worlds."""
    def collect(by_sensor, n):
        parts, rides = {k: [] for k in sensors}, {}
        for seed in sorted({s for k in sensors for s in by_sensor[k]}):
            wanted = [k for k in sensors if seed in by_sensor[k]]
            samples, rides[seed] = world_cached(seed, n, wanted, cache)
            for k in wanted:
                parts[k].append(samples[k])
        return {k: tuple(np.concatenate([p[j] for p in parts[k]]) for j in range(2)) for k in sensors}, rides
    train, rides = collect(seeds, frames)
    val, _ = collect(val_seeds, max(frames // 4, 4))
    return train, val, rides


# The mask's decision thresholds tried on the validation worlds (decision_threshold), and the gain in
# pooled validation Dice one must show over 0.5 to be taken: a few validation worlds' noise is not a
# better operating point (2026-12-25: the camera's 0.6 gained 0.0004 there and lost on 15 of 17
# evaluation worlds).
THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.30, 0.701, 0.05))
MIN_THRESHOLD_GAIN = 0.001


def decision_threshold(path, sensor, val):
    """Choose the threshold of THRESHOLDS with the best pooled validation Dice of the model at ``path``
    run as the plugin runs it (algorithms/sidewalks/masks.py, its mirror-image mean), 0.5 unless it
    gains MIN_THRESHOLD_GAIN over it, and write it into the model's contract (``decision_threshold`` of
    its output): the mask's operating point. The probabilities themselves, which the map's fusion
    takes, are left as they are. -> (threshold, {threshold: Dice})."""
    import onnx

    from ..algorithms.sidewalks.evaluate import confusion, scores
    from ..algorithms.sidewalks.masks import SidewalkModel
    from .contract import attach_contract
    net = SidewalkModel(sensor, path, threads=1)
    x, y = val
    prob = np.concatenate([net(x[i:i + 4]) for i in range(0, len(x), 4)])
    truth = y.astype(bool)
    by = {t: scores(*confusion(prob >= t, truth))["dice"] for t in THRESHOLDS}
    best = max(THRESHOLDS, key=lambda t: (by[t], -abs(t - 0.5)))      # a tie goes to the nearer to 0.5
    if by[best] < by[0.5] + MIN_THRESHOLD_GAIN:
        best = 0.5
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    c = ModelContract.from_metadata(meta, source=str(path))
    if c.outputs[0].get("decision_threshold", 0.5) != best:
        c.outputs[0]["decision_threshold"] = best
        attach_contract(path, c)
    return best, by


def previous_model(path):
    """(the contract's normalisation, its validation Dice from training_data) of a shipped model, or None."""
    import re
    import onnx
    try:
        meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
        c = ModelContract.from_metadata(meta, source=str(path))
    except Exception:       # not a model of this contract: trained afresh
        return None
    m = re.search(r"validation Dice ([0-9.]+)", c.training_data or "")
    return c.inputs[0]["normalisation"], (float(m.group(1)) if m else None)


def train_one(sensor, train, val, budget_s, quick, rng, previous=None):
    torch = torch_single_thread(0)
    from .onnx_weights import freeze_norms, load_onnx_weights
    from .sidewalk_nets import SidewalkNet
    x, y = train
    start = previous_model(previous) if previous is not None and previous.is_file() else None
    norm = start[0] if start else normalisation(sensor, x)
    xt = torch.from_numpy(to_input(sensor, x, norm))
    yt = torch.from_numpy(y.astype(np.float32))[:, None]
    xv = torch.from_numpy(to_input(sensor, val[0], norm))
    wt = torch.from_numpy(pixel_weights(sensor, x))[:, None]
    wv = pixel_weights(sensor, val[0])
    model = SidewalkNet(xt.shape[1], WIDTHS[sensor], half=HALF[sensor])
    if start:
        load_onnx_weights(model, previous, [xt[:1]])
    lr = 1e-3 if start else 3e-3
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = WallClockSchedule(opt, lr, budget_s, 20 if quick else 1000000)
    curve = Curve(f"sidewalk_{sensor}")
    ch, cw = CROPS[sensor]
    n, _, h, w = xt.shape
    step, running = 0, []
    log_every = 5 if quick else 100

    def val_dice():
        model.eval()
        with torch.no_grad():
            pv = torch.sigmoid(torch.cat([model(xv[i:i + 4]) for i in range(0, len(xv), 4)])).numpy()[:, 0]
        return dice(pv, val[1], wv)

    best = (val_dice(), 0, copy.deepcopy(model.state_dict())) if start else (-1.0, 0, None)
    initial = best[0]
    if start:
        curve.add(0, val_dice=initial)
    while not sched.done():
        step += 1
        model.train()
        if start:
            freeze_norms(model)     # the exported model's norms are folded: kept as they are
        idx = rng.integers(0, n, BATCH)
        r0 = rng.integers(0, h - ch + 1, BATCH)
        c0 = rng.integers(0, w - cw + 1, BATCH)
        xb = torch.stack([xt[i, :, r:r + ch, c:c + cw] for i, r, c in zip(idx, r0, c0)])
        yb = torch.stack([yt[i, :, r:r + ch, c:c + cw] for i, r, c in zip(idx, r0, c0)])
        wb = torch.stack([wt[i, :, r:r + ch, c:c + cw] for i, r, c in zip(idx, r0, c0)])
        if rng.random() < 0.5:
            xb, yb, wb = xb.flip(-1), yb.flip(-1), wb.flip(-1)
        logit = model(xb)
        prob = torch.sigmoid(logit)
        bce = (torch.nn.functional.binary_cross_entropy_with_logits(logit, yb, reduction="none") * wb).sum() / wb.sum()
        soft_dice = 1 - (2 * (wb * prob * yb).sum() + 1) / ((wb * prob).sum() + (wb * yb).sum() + 1)
        loss = bce + soft_dice
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if step % log_every == 0 or sched.done():
            d = val_dice()
            curve.add(step, train_loss=np.mean(running), val_dice=d)
            running = []
            if d > best[0]:
                best = (d, step, copy.deepcopy(model.state_dict()))
    curve.save(quick)
    model.load_state_dict(best[2])
    model.eval()
    return model, norm, step, curve, best[0], best[1], initial


def main(output_dir: Path, quick: bool = False) -> Path:
    torch_single_thread(0)
    rng = np.random.default_rng(0)
    start = time.time()
    seeds = {k: v[:1] for k, v in TRAIN_SEEDS.items()} if quick else TRAIN_SEEDS
    val_seeds = {k: v[:1] for k, v in VAL_SEEDS.items()} if quick else VAL_SEEDS
    frames = 3 if quick else FRAMES_PER_WORLD
    cache = None if quick else os.environ.get("STREET2GIS_SIDEWALK_CACHE")
    minutes = os.environ.get("STREET2GIS_SIDEWALK_MINUTES")
    wanted = os.environ.get("STREET2GIS_SIDEWALK_SENSORS", ",".join(SENSORS)).split(",")
    wanted = [s for s in SENSORS if s in wanted]
    train, val, rides = load_data(seeds, val_seeds, frames, cache, wanted)
    for k in wanted:
        print(f"   {k} data: {len(train[k][0])} frames from worlds {spans(seeds[k])}, "
              f"validation {len(val[k][0])} (seeds {', '.join(map(str, val_seeds[k]))})", flush=True)
    print(f"   data: {time.time() - start:.0f} s", flush=True)
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    path = None
    import torch
    scratch = os.environ.get("STREET2GIS_SIDEWALK_INIT", "previous") == "scratch"
    for sensor in wanted:
        previous = None if scratch else output_dir / shipped_name(sensor)
        val_names = ", ".join(map(str, val_seeds[sensor]))
        model, norm, steps, curve, best, best_step, initial = train_one(
            sensor, train[sensor], val[sensor], 10.0 if quick else
            float(minutes or BUDGET_MINUTES[sensor]) * 60, quick, rng, previous)
        if best_step == 0:
            print(f"   {sensor}: validation Dice {best:.4f} not above the model in {output_dir} "
                  f"({initial:.4f}, seeds {val_names}) after {steps} steps: it is kept", flush=True)
            path = output_dir / shipped_name(sensor)
            _threshold(path, sensor, val[sensor], val_names)
            continue
        prior = previous_model(previous) if previous is not None and previous.is_file() else None
        before = (f"; from the previous model (its training: {prior[1]:.4f}), "
                  f"{initial:.4f} at the start" if prior and prior[1] else "")
        traffic = sorted({rides[s]["traffic"] for s in seeds[sensor]})
        info = (f"simulated rides, worlds {spans(seeds[sensor])} (grid and irregular cities, "
                f"traffic {'/'.join(traffic)}, furniture on some, camera effects), {len(train[sensor][0])} "
                f"{sensor} frames; {steps} steps Adam batch {BATCH} on {CROPS[sensor][0]}x{CROPS[sensor][1]} crops; "
                f"validation Dice {best:.4f} (seed{'s' if len(val_seeds[sensor]) > 1 else ''} {val_names}, "
                f"step {best_step}{', pixels weighted by the ground distance they see' if sensor != 'camera' else ''})"
                f"{before}")
        c = 2 if sensor == "lidar" else 3
        example = torch.zeros(1, c, *train[sensor][1].shape[1:])
        path = export_onnx(model, example_inputs=[example], path=output_dir / shipped_name(sensor),
                           contract=contract(sensor, norm, info), dynamic_hw=True)
        print(f"   {sensor}: {path} ({steps} steps, validation Dice {best:.4f} at step {best_step})", flush=True)
        _threshold(path, sensor, val[sensor], val_names)
    return path


def _threshold(path, sensor, val, val_names):
    best, by = decision_threshold(path, sensor, val)
    print(f"   {sensor}: decision threshold {best:.2f} (validation Dice, seeds {val_names}, with the mirror image: "
          + ", ".join(f"{t:.2f} {d:.4f}" for t, d in by.items()) + ")", flush=True)
