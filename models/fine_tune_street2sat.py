"""train_street2sat's core: fine-tune the street-to-satellite generator on a
user's mapped rides (frames with positions and headings) and their
orthophoto: each street image paired with the heading-aligned orthophoto
square ahead of the camera (algorithms/street2sat/views.py), as make train
pairs simulated ones. The loop is make train's
(train_street2sat_generator.train_generator), from the base generator and a
fresh discriminator. Frames in the held-out blocks measure the view L1 before
and after. Made in a scratch folder and moved into place: cancel keeps nothing."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..algorithms.atomic import scratch_dir
from ..algorithms.camera.images import read_rgb
from ..algorithms.onnx_runner import shipped_model
from ..algorithms.progress import SILENT, UserError
from ..algorithms.street2sat.views import VIEW_AHEAD_M, VIEW_SIDE_M, satellite_view, street_input
from ..algorithms.training import holdout as ho
from ..algorithms.training.report import write_report
from .fine_tune import evenly, frames_on_orthophoto, place_output, place_report, torch_setup


@dataclass
class Street2SatFineTuneOptions:
    sessions: list
    orthophoto: str
    output: str                       # the fine-tuned generator .onnx
    report: str = ""
    base_model: str = ""              # default the shipped generator
    validation_fraction: float = 0.3
    block_m: float = ho.BLOCK_M
    time_limit_min: float = 15.0      # cutting the pairs and training
    max_frames: int = 3000
    seed: int = 0
    threads: int = 2


@dataclass
class Street2SatFineTuneResult:
    model: str
    report: dict
    l1_before: float
    l1_after: float
    train_pairs: int
    validation_pairs: int
    device: str
    warnings: list = field(default_factory=list)


def view_pairs(frames, positions, indices, *, ortho, progress):
    """(street u8 (n, 128, 128, 3), satellite view u8 (n, 64, 64, 3)) of the frames of ``indices``."""
    cell = abs(ortho.ds.transform.a)
    half = VIEW_AHEAD_M + VIEW_SIDE_M          # the square ahead lies within this of the camera
    side = int(np.ceil(2 * half / cell))
    streets, views = [], []
    for n, i in enumerate(indices):
        progress.check()
        x, y = positions[i]
        x0, y0 = x - half, y + half
        rgb, _ = ortho.read(x0=x0, y0=y0, cell=cell, rows=side, cols=side)
        views.append(satellite_view(np.ascontiguousarray(np.moveaxis(rgb, 0, -1)), x0, y0, cell, x, y,
                                    frames[i].heading_deg))
        streets.append(street_input(read_rgb(frames[i].image)))
        progress((n + 1) / len(indices), f"pair {n + 1}/{len(indices)}")
    return np.stack(streets), np.stack(views)


def fine_tune_street2sat(options: Street2SatFineTuneOptions, progress=SILENT) -> Street2SatFineTuneResult:
    from ..algorithms.street2gis.ortho import Orthophoto
    from .export import export_onnx
    from .onnx_weights import load_onnx_weights
    from .street2sat_nets import PatchDiscriminator, UNetGenerator
    from .train_street2sat_generator import STREET_PX, generator_contract, train_generator, validation_l1
    t_start = time.time()
    if not options.output:
        raise UserError("OUTPUT (the fine-tuned .onnx) is not set.")
    frames, positions, _, warnings = frames_on_orthophoto(options.sessions, options.orthophoto, "mono", progress)
    split = ho.spatial_holdout(positions, fraction=options.validation_fraction, seed=options.seed,
                               block_m=options.block_m)
    train_idx = evenly(split.train_frames, options.max_frames)
    val_idx = evenly(split.validation_frames, max(options.max_frames // 4, ho.MIN_FRAMES))
    ortho = Orthophoto(options.orthophoto)
    try:
        train = view_pairs(frames, positions, train_idx, ortho=ortho, progress=progress.sub(0.0, 0.1))
        val = view_pairs(frames, positions, val_idx, ortho=ortho, progress=progress.sub(0.1, 0.15))
    finally:
        ortho.close()
    base = options.base_model or str(shipped_model("street2sat_generator.onnx"))
    torch, device = torch_setup(options.seed, options.threads)
    rng = np.random.default_rng(options.seed)
    example = [torch.zeros(1, 3, STREET_PX, STREET_PX)]
    gen = load_onnx_weights(UNetGenerator(), base, example).to(device)
    disc = PatchDiscriminator().to(device)
    before = validation_l1(gen, *val, rng, torch, device)
    training = progress.sub(0.15, 0.95)
    budget = max(options.time_limit_min * 60.0 - (time.time() - t_start), 1.0)
    t0 = time.time()

    def on_round(fraction, epoch):
        training(fraction, f"round {epoch}: about {max(budget - (time.time() - t0), 0) / 60:.1f} min left")
    curves = train_generator(gen, disc, train, val, rng=rng, torch=torch, budget=budget, freeze_norm=True,
                             device=device, progress=on_round, log=progress.log)
    gen.cpu()
    after = curves[-1]["val_l1"]
    info = (f"fine-tuned from {Path(base).name} on {len(options.sessions)} session(s), {len(train_idx)} pairs of "
            f"street image -> orthophoto view, seed {options.seed}; held-out view L1 {before:.4f} -> {after:.4f}")
    out_dir = Path(options.output).resolve().parent
    with scratch_dir(out_dir, "street2gis-finetune") as work:
        staged = work / "street2sat_generator.onnx"
        export_onnx(gen, example_inputs=example, path=staged, contract=generator_contract(info))
        figures = {"title": "train_street2sat", "base_model": base, "sessions": list(options.sessions),
                   "device": device, "train_pairs": len(train_idx), "validation_pairs": len(val_idx),
                   "validation_blocks": len(split.validation_blocks), "l1_before": before, "l1_after": after,
                   "time_limit_min": options.time_limit_min, "seconds_total": round(time.time() - t_start, 1),
                   "seed": options.seed}
        written = write_report(work / "report.html", figures=figures, curves={"generator": curves},
                               title="Fine-tuning the street2sat generator",
                               headline=f"View L1 on the held-out frames: {before:.4f} before, {after:.4f} after.")
        progress.check()
        place_output(staged, options.output)
        report = place_report(written, options.report)
    progress(1.0, "done")
    return Street2SatFineTuneResult(model=options.output, report=report, l1_before=before, l1_after=after,
                                    train_pairs=len(train_idx), validation_pairs=len(val_idx), device=device,
                                    warnings=warnings)
