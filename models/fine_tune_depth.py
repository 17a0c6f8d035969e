"""train_depth's core: fine-tune the monocular depth model on a user's own
camera, with the session's LiDAR projected through its calibration as the
target (the stereo pair's SGBM depth when there is no calibrated LiDAR). The
loop is make train's (train_street_depth.train_street_depth), with the loss
where a target exists. Frames standing in the held-out blocks
(algorithms/training/holdout.py) measure AbsRel before and after. Made in a
scratch folder and moved into place at the end: cancel keeps nothing."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..algorithms.atomic import scratch_dir
from ..algorithms.camera.depth import MonoDepth
from ..algorithms.camera.images import read_rgb
from ..algorithms.geo import utm_epsg
from ..algorithms.onnx_runner import shipped_model
from ..algorithms.progress import SILENT, UserError
from ..algorithms.training import holdout as ho
from ..algorithms.training.report import write_report
from .fine_tune import FINE_TUNE_LR, evenly, place_output, place_report, torch_setup

TARGETS = ("auto", "lidar", "stereo")


@dataclass
class DepthFineTuneOptions:
    sessions: list
    output: str                       # the fine-tuned street depth .onnx
    report: str = ""                  # HTML (+ .json and curves PNG beside it)
    base_model: str = ""              # default the shipped one
    target: str = "auto"              # lidar (through the session's calibration), stereo (SGBM), auto
    validation_fraction: float = 0.3
    block_m: float = ho.BLOCK_M
    time_limit_min: float = 15.0      # reading the targets and training
    max_steps: int = 100000
    max_frames: int = 1500
    seed: int = 0
    threads: int = 2


@dataclass
class DepthFineTuneResult:
    model: str
    report: dict
    target: str
    absrel_before: float
    absrel_after: float
    steps: int
    train_frames: int
    validation_frames: int
    device: str
    warnings: list = field(default_factory=list)


def session_target(gpkg, target):
    """The depth target of one session: lidar when it has LiDAR frames and the LiDAR-camera
    calibration (auto), else stereo; a target the session cannot give is refused."""
    from ..algorithms import session
    if target not in TARGETS:
        raise UserError(f"TARGET must be one of {', '.join(TARGETS)}, not {target!r}.")
    streams = session.frame_streams(gpkg)
    calibrated = any(r["name"] == "lidar_to_camera" and r.get("value") for r in session.read_calibration(gpkg))
    if target == "auto":
        target = "lidar" if "lidar" in streams and calibrated else "stereo"
    if target == "stereo" and "stereo" not in streams:
        raise UserError(f"The session {gpkg} has neither a calibrated LiDAR nor a stereo stream: train_depth "
                        "needs one as the depth target (run 'Calibrate LiDAR to camera' first).")
    return target


def depth_samples(frames, *, target, progress):
    """Frame images at the model's 128 px and their target depth (m, 0 = none)."""
    from ..algorithms.street2gis.pipeline import frame_depth
    images, depths = [], []
    for n, f in enumerate(frames):
        progress.check()
        depth, small = frame_depth(f, read_rgb(f.image), target, None)
        images.append(small)
        depths.append(depth)
        progress((n + 1) / len(frames), f"depth target {n + 1}/{len(frames)}")
    return np.stack(images), np.stack(depths).astype(np.float32)


def fine_tune_depth(options: DepthFineTuneOptions, progress=SILENT) -> DepthFineTuneResult:
    from pyproj import Transformer
    from ..algorithms.street2gis.frames import frames_from_session
    from .export import export_onnx
    from .onnx_weights import load_onnx_weights
    from .street2gis_nets import StreetDepth
    from .street2gis_train_common import Curve
    from .train_street_depth import MAX_DEPTH, MIN_DEPTH, SIZE, absrel, contract, prep_images, train_street_depth
    t_start = time.time()
    if not options.sessions:
        raise UserError("INPUT names no session GeoPackage.")
    if not options.output:
        raise UserError("OUTPUT (the fine-tuned .onnx) is not set.")
    targets = {gpkg: session_target(gpkg, options.target) for gpkg in options.sessions}
    frames = [f for gpkg in options.sessions for f in frames_from_session(gpkg, depth_source=targets[gpkg])]
    epsg = utm_epsg(lat=float(np.median([f.lat for f in frames])), lon=float(np.median([f.lon for f in frames])))
    to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    split = ho.spatial_holdout([to_utm.transform(f.lon, f.lat) for f in frames], fraction=options.validation_fraction,
                               seed=options.seed, block_m=options.block_m)
    train_idx = evenly(split.train_frames, options.max_frames)
    val_idx = evenly(split.validation_frames, max(options.max_frames // 4, ho.MIN_FRAMES))
    base = options.base_model or str(shipped_model("street_depth.onnx"))
    by_target = {}
    for i in train_idx + val_idx:
        by_target.setdefault(targets[frames[i].session], []).append(i)
    images, depths = {}, {}
    for target, idx in by_target.items():
        im, d = depth_samples([frames[i] for i in idx], target=target, progress=progress.sub(0.0, 0.15))
        images.update(zip(idx, im))
        depths.update(zip(idx, d))
    x_train = np.stack([images[i] for i in train_idx])
    d_train = np.stack([depths[i] for i in train_idx])
    x_val = np.stack([images[i] for i in val_idx])
    d_val = np.stack([depths[i] for i in val_idx])
    if not (d_val > 0).any() or not (d_train > 0).any():
        raise UserError("The depth target is empty on the frames (no LiDAR point or stereo match in the "
                        "images): check the session's calibration.")
    before = absrel(MonoDepth(base, threads=options.threads)(x_val), d_val)
    torch, device = torch_setup(options.seed, options.threads)
    model = load_onnx_weights(StreetDepth(), base, [torch.zeros(1, 3, SIZE, SIZE)]).to(device)
    valid = (d_train > 0) & (d_train < MAX_DEPTH)
    y = torch.from_numpy(np.log(np.clip(np.where(valid, d_train, 1.0), MIN_DEPTH, MAX_DEPTH)).astype(np.float32))
    budget = max(options.time_limit_min * 60.0 - (time.time() - t_start), 1.0)
    training = progress.sub(0.15, 0.95)
    t0 = time.time()

    def on_step(fraction, step):
        training(fraction, f"training step {step}: about {max(budget - (time.time() - t0), 0) / 60:.1f} min left")
    curve = Curve("fine_tune_street_depth", log=progress.log)
    steps = train_street_depth(model, prep_images(x_train), y[:, None], prep_images(x_val), d_val,
                               mask=torch.from_numpy(valid.astype(np.float32))[:, None], rng=np.random.default_rng(
                                   options.seed), budget_s=budget, max_steps=options.max_steps,
                               log_every=max(min(options.max_steps // 10, 100), 1), curve=curve,
                               max_lr=FINE_TUNE_LR, freeze_norm=True, device=device, progress=on_step)
    model.cpu()
    kind = "+".join(sorted(set(targets.values())))
    info = (f"fine-tuned from {Path(base).name} on {len(options.sessions)} session(s), {len(train_idx)} frames, "
            f"{kind} depth as the target, {steps} steps, seed {options.seed}; "
            f"held-out AbsRel {curve.rows[-1]['val_absrel']:.3f}")
    out_dir = Path(options.output).resolve().parent
    with scratch_dir(out_dir, "street2gis-finetune") as work:
        staged = work / "street_depth.onnx"
        export_onnx(model, example_inputs=[torch.zeros(1, 3, SIZE, SIZE)], path=staged, contract=contract(info))
        after = absrel(MonoDepth(str(staged), threads=options.threads)(x_val), d_val)
        figures = {"title": "train_depth", "base_model": base, "sessions": list(options.sessions), "target": kind,
                   "device": device, "steps": steps, "train_frames": len(train_idx), "validation_frames": len(val_idx),
                   "validation_blocks": len(split.validation_blocks), "block_m": options.block_m,
                   "absrel_before": before, "absrel_after": after, "absrel_ratio": after / before,
                   "time_limit_min": options.time_limit_min, "seconds_total": round(time.time() - t_start, 1),
                   "seed": options.seed}
        written = write_report(work / "report.html", figures=figures, curves={"street_depth": curve.rows},
                               title="Fine-tuning the street depth model",
                               headline=f"AbsRel on the held-out frames ({kind} depth, under 80 m): {before:.3f} "
                                        f"before, {after:.3f} after ({after / before:.2f} x).")
        progress.check()
        place_output(staged, options.output)
        report = place_report(written, options.report)
    progress(1.0, "done")
    return DepthFineTuneResult(model=options.output, report=report, target=kind, absrel_before=before,
                               absrel_after=after, steps=steps, train_frames=len(train_idx),
                               validation_frames=len(val_idx), device=device)
