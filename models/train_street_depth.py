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


def prep_images(rgb):
    """uint8 RGB (n, S, S, 3) -> the model's normalised input tensor (n, 3, S, S)."""
    import torch
    mean = np.array(MEAN, np.float32)[None, :, None, None]
    std = np.array(STD, np.float32)[None, :, None, None]
    return torch.from_numpy((np.moveaxis(rgb, -1, 1).astype(np.float32) / 255 - mean) / std)


def absrel(pred, depth):
    """Mean |pred - d| / d over the pixels with a depth under 80 m (0 = none: sky, no LiDAR return)."""
    valid = (depth > 0) & (depth < 80)
    return float(np.mean(np.abs(pred[valid] - depth[valid]) / depth[valid]))


def train_street_depth(model, x_all, y_all, xv, dv, *, rng, budget_s, max_steps, log_every, curve, mask=None,
                       max_lr=3e-3, batch=8, freeze_norm=False, device="cpu", progress=None, ema_decay=None):
    """The training loop of the depth model, shared by ``make train`` (exact simulated depth,
    from scratch) and fine-tuning (a session's LiDAR or stereo depth, from a model).
    ``x_all``/``xv``: normalised images (n, 3, S, S); ``y_all``: log-depth targets (n, 1, S, S);
    ``mask``: where a target exists (sparse LiDAR; None = everywhere); ``dv``: validation depth (m).
    ``ema_decay``: validate and end with the exponential moving average of the weights (Polyak
    averaging): AbsRel swings with the few frames facing a wall or a car a metre away, whose depth
    the last steps flip between near and far. Returns the number of steps run."""
    import copy
    import torch
    from .onnx_weights import freeze_norms
    ema = copy.deepcopy(model) if ema_decay else None
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    sched = WallClockSchedule(opt, max_lr, budget_s, max_steps)
    running = []
    step = 0
    while not sched.done():
        step += 1
        model.train()
        if freeze_norm:
            freeze_norms(model)
        idx = torch.from_numpy(rng.integers(0, len(x_all), batch))
        x, y = x_all[idx], y_all[idx]
        m = mask[idx] if mask is not None else None
        if rng.random() < 0.5:
            x, y = x.flip(-1), y.flip(-1)
            m = m.flip(-1) if m is not None else None
        # colour jitter: brightness/contrast per sample
        x = x * torch.from_numpy(rng.uniform(0.8, 1.2, (batch, 1, 1, 1)).astype(np.float32)) + \
            torch.from_numpy(rng.uniform(-0.3, 0.3, (batch, 1, 1, 1)).astype(np.float32))
        error = (model(x.to(device)) - y.to(device)).abs()
        loss = error.mean() if m is None else (error * m.to(device)).sum() / m.sum().clamp_min(1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if ema is not None:
            with torch.no_grad():
                for a, b in zip(ema.state_dict().values(), model.state_dict().values()):
                    if a.is_floating_point():
                        a.mul_(ema_decay).add_(b, alpha=1 - ema_decay)
        running.append(loss.item())
        if progress is not None:
            progress(sched.fraction(), step)
        if step % log_every == 0 or sched.done():
            judged = ema if ema is not None else model
            judged.eval()
            with torch.no_grad():
                pred = np.exp(torch.cat([judged(xv[i:i + 16].to(device)).cpu()
                                         for i in range(0, len(xv), 16)]).numpy()[:, 0])
            curve.add(step, train_l1_log=np.mean(running), val_absrel=absrel(pred, dv))
            running = []
    if ema is not None:
        model.load_state_dict(ema.state_dict())
    return step


def base_model(output_dir):
    """The model this training continues from: ``output_dir``'s or the shipped street_depth.onnx
    (the grid-city model of issue 5), or None (then the grid-city stage runs first)."""
    for p in (Path(output_dir) / "street_depth.onnx", Path(__file__).resolve().parent / "street_depth.onnx"):
        if p.is_file():
            return p
    return None


def grid_stage(torch, rng, quick):
    """Issue 5's recipe from scratch on the grid city (seeds 1000-1011): the starting point of the mix."""
    from .street2gis_nets import StreetDepth
    seeds = TRAIN_SEEDS[:1] if quick else TRAIN_SEEDS
    images, depths = dataset(seeds, 4 if quick else 60, rng)
    val_images, val_depths = dataset(VAL_SEEDS[:1], 4 if quick else 20, rng)
    model = StreetDepth()
    train_street_depth(model, prep_images(images), torch.from_numpy(target(depths))[:, None], prep_images(val_images),
                       val_depths, rng=rng, budget_s=15 if quick else BUDGET_S, max_steps=20 if quick else 4000,
                       log_every=10 if quick else 100, curve=Curve("street_depth_grid"), batch=8)
    return model


MIX_BUDGET_S = 1200  # the mix stage's wall-clock seconds (one thread)
MIX_LR = 5e-4       # peak learning rate of the mix stage, from the grid-city model
MIX_EMA = 0.995     # the mix stage ends with the moving average of its weights (about 200 steps)
QUICK_MIX = [("grid", 1000, None, "light", 20.0, True)]


def with_camera_look(images, rng):
    """A copy of each frame as a real camera would write it (camera_effects.CameraLook: exposure and
    white balance drift, motion blur from speed and turning, noise, JPEG): half the mix's worlds are
    rendered clean, and users' cameras are not."""
    from ..algorithms.simulation.camera_effects import CameraLook, walking_camera_frame
    look = CameraLook(np.random.default_rng(int(rng.integers(1 << 30))), fps=1.0)
    return np.stack([walking_camera_frame(look, rgb, rng, SIZE / 2.0) for rgb in images])


def main(output_dir: Path, quick: bool = False) -> Path:
    """Two stages: the grid-city model (the shipped one, or issue 5's recipe when there is none), then
    the mix of issue 13 (street2gis_data.mix_training_worlds: Helsinki training areas, irregular and
    grid seeds >= 1000, traffic, camera effects, both seasons) from it."""
    torch = torch_single_thread(0)
    from .onnx_weights import load_onnx_weights
    from .street2gis_data import MIX_VAL, mix_dataset, mix_training_worlds, mix_world_names
    from .street2gis_nets import StreetDepth
    rng = np.random.default_rng(0)
    t0 = time.time()
    base = base_model(output_dir)
    if base is not None:
        model = load_onnx_weights(StreetDepth(), base, [torch.zeros(1, 3, SIZE, SIZE)])
    else:
        model = grid_stage(torch, rng, quick)
    specs = QUICK_MIX if quick else mix_training_worlds()
    kw = {"per_season": 4, "seasons": ("summer",)} if quick else {}
    train = mix_dataset(specs, **kw)
    val = mix_dataset(QUICK_MIX if quick else MIX_VAL, per_season=4 if quick else 12,
                      **({"seasons": ("summer",)} if quick else {}))
    # every frame twice: as rendered and through a camera's look (users' cameras add it; the bench scores depth through it)
    images = np.concatenate([train["rgb"], with_camera_look(train["rgb"], rng)])
    depths = np.concatenate([train["depth"], train["depth"]])
    val_images = np.concatenate([val["rgb"], with_camera_look(val["rgb"], rng)])
    val_depths = np.concatenate([val["depth"], val["depth"]])
    print(f"data: {len(images)} train, {len(val_images)} val frames in {time.time() - t0:.0f} s", flush=True)
    x_all, y_all = prep_images(images), torch.from_numpy(target(depths))[:, None]
    batch = 8
    curve = Curve("street_depth")
    step = train_street_depth(model, x_all, y_all, prep_images(val_images), val_depths, rng=rng,
                              budget_s=15 if quick else MIX_BUDGET_S, max_steps=20 if quick else 4000,
                              log_every=10 if quick else 100, curve=curve, batch=batch, max_lr=MIX_LR,
                            # weights read back from ONNX carry their BatchNorm folded into the convolutions
                            freeze_norm=base is not None, ema_decay=MIX_EMA)
    curve.save(quick)
    out = Path(output_dir) / "street_depth.onnx"
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    names = mix_world_names(specs)
    info = (f"simulated world seeds 1000-1011 (grid city, issue 5: "
            f"{'continued from ' + base.name if base is not None else 'trained first'}), then the mix of "
            f"{len(specs)} worlds seeds >= 1000 ({', '.join(names)}), traffic, camera effects, summer+winter, "
            f"{len(images) // 2} frames 256x256 90deg along walkable lines, downsampled to {SIZE}, each also through "
            f"a camera's look (exposure, blur, noise, JPEG); exact depth; "
            f"{step} steps Adam batch {batch}, moving average {MIX_EMA:g}; val AbsRel {curve.rows[-1]['val_absrel']:.3f} "
            f"({', '.join(f'{c}-s{s}' for c, s, *_ in (QUICK_MIX if quick else MIX_VAL))})")
    return export_onnx(model, example_inputs=[torch.zeros(1, 3, SIZE, SIZE)], path=out, contract=contract(info))
