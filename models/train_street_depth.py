"""Train the monocular street depth model (small U-Net, log-depth L1 loss) on
the simulated world's exact depth and export models/street_depth.onnx.
Seeds >= 1000 only; one torch thread."""
import time
from pathlib import Path

import numpy as np

from ..algorithms.model_contract import ModelContract
from .street2gis_data import render_frames, sample_poses, world_bundle
from .export import export_onnx
from .street2gis_train_common import Curve, WallClockSchedule, torch_single_thread

SIZE = 128
MAX_DEPTH = 150.0
MIN_DEPTH = 0.5
MEAN, STD = [0.5, 0.5, 0.5], [0.25, 0.25, 0.25]
TRAIN_SEEDS = range(1000, 1012)
BUDGET_S = 600  # training wall-clock seconds after the data (one thread)
VAL_SEEDS = (1900, 1901)


def contract(training_data):
    return ModelContract(
        task="street_depth",
        inputs=[{"name": "image", "shape": [-1, 3, SIZE, SIZE], "channels": ["red", "green", "blue"],
                 "normalisation": {"scale": 1 / 255, "mean": MEAN, "std": STD}}],
        outputs=[{"name": "log_depth", "shape": [-1, 1, SIZE, SIZE],
                  "meaning": "log_depth_m: natural log of z-depth along the optical axis in metres "
                             f"(sky and beyond {MAX_DEPTH:.0f} m -> log({MAX_DEPTH:.0f})); level pinhole "
                             "camera, 90 deg horizontal field of view"}],
        training_data=training_data, version="1")


def dataset(seeds, per_world, rng):
    images, depths = [], []
    for seed in seeds:
        for season in ("summer", "winter"):
            world, albedo = world_bundle(seed, season)
            rgb, depth = render_frames(world, albedo, sample_poses(world, rng, per_world), rng, SIZE)
            images.append(rgb)
            depths.append(depth)
    return np.concatenate(images), np.concatenate(depths)


def target(depth):
    d = np.where(depth > 0, depth, MAX_DEPTH)
    return np.log(np.clip(d, MIN_DEPTH, MAX_DEPTH)).astype(np.float32)


def main(output_dir: Path, quick: bool = False) -> Path:
    torch = torch_single_thread(0)
    from .street2gis_nets import StreetDepth
    rng = np.random.default_rng(0)
    t0 = time.time()
    seeds = TRAIN_SEEDS[:1] if quick else TRAIN_SEEDS
    per_world = 4 if quick else 60
    images, depths = dataset(seeds, per_world, rng)
    val_images, val_depths = dataset(VAL_SEEDS[:1], 4 if quick else 20, rng)
    print(f"data: {len(images)} train, {len(val_images)} val frames in {time.time() - t0:.0f} s", flush=True)
    mean = np.array(MEAN, np.float32)[None, :, None, None]
    std = np.array(STD, np.float32)[None, :, None, None]

    def prep(rgb):
        return torch.from_numpy((np.moveaxis(rgb, -1, 1).astype(np.float32) / 255 - mean) / std)

    x_all, y_all = prep(images), torch.from_numpy(target(depths))[:, None]
    xv, dv = prep(val_images), val_depths
    model = StreetDepth()
    steps = 20 if quick else 4000
    batch = 8
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    sched = WallClockSchedule(opt, 3e-3, 15 if quick else BUDGET_S, steps)
    curve = Curve("street_depth")
    running = []
    step = 0
    while not sched.done():
        step += 1
        model.train()
        idx = torch.from_numpy(rng.integers(0, len(x_all), batch))
        x, y = x_all[idx], y_all[idx]
        if rng.random() < 0.5:
            x, y = x.flip(-1), y.flip(-1)
        # colour jitter: brightness/contrast per sample
        x = x * torch.from_numpy(rng.uniform(0.8, 1.2, (batch, 1, 1, 1)).astype(np.float32)) + \
            torch.from_numpy(rng.uniform(-0.3, 0.3, (batch, 1, 1, 1)).astype(np.float32))
        loss = (model(x) - y).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if step % (10 if quick else 100) == 0 or sched.done():
            model.eval()
            with torch.no_grad():
                pred = np.exp(torch.cat([model(xv[i:i + 16]) for i in range(0, len(xv), 16)]).numpy()[:, 0])
            valid = (dv > 0) & (dv < 80)
            absrel = float(np.mean(np.abs(pred[valid] - dv[valid]) / dv[valid]))
            curve.add(step, train_l1_log=np.mean(running), val_absrel=absrel)
            running = []
    curve.save(quick)
    out = Path(output_dir) / "street_depth.onnx"
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    info = (f"simulated world seeds {seeds.start}-{seeds.stop - 1}, summer+winter, {len(images)} frames "
            f"256x256 90deg rendered along sidewalk loops, downsampled to {SIZE}; exact depth; "
            f"{step} steps Adam batch {batch}; val AbsRel {curve.rows[-1]['val_absrel']:.3f} (seeds {VAL_SEEDS[0]})")
    return export_onnx(model, example_inputs=[torch.zeros(1, 3, SIZE, SIZE)], path=out, contract=contract(info))
