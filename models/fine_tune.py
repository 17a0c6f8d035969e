"""Fine-tuning the Street2GIS models on a user's own data (issue 15): sessions,
their orthophoto and a municipal reference. The same training loops as
``make train`` (train_cross_view.train_cross_view), started from any model
that carries the contract (onnx_weights.py), on tiles cut through the mapping
pipeline's own steps (algorithms/training/tiles.py).

The truth is held out as whole blocks (algorithms/training/holdout.py); the
before/after figures are street_to_gis itself, run with the base and with the
fine-tuned models, scored by algorithms/gis/metrics.py on the validation area
only. Everything is made in a scratch folder and moved into place at the end:
cancel (or any error) leaves nothing behind, no best checkpoint either."""
from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..algorithms.atomic import atomic_path, scratch_dir
from ..algorithms.classes import NODATA
from ..algorithms.gis.metrics import class_scores
from ..algorithms.onnx_runner import shipped_model
from ..algorithms.progress import SILENT, UserError
from ..algorithms.training import holdout as ho
from ..algorithms.training.reference import check_reference, reference_raster
from ..algorithms.training.report import class_table, summary, write_report
from ..algorithms.training.tiles import CROP, LabelGrid, cross_view_tiles

FINE_TUNE_LR = 1e-3         # peak learning rate from a trained model (make train: 3e-3 from scratch)
EVAL_CODES_4 = (1, 2, 3, 4)  # the bench's classes (bench_street2gis), crosswalk left out
CURVE_TILES = 32            # validation tiles of the training curve (the figures come from whole mapping runs)


@dataclass
class FineTuneOptions:
    sessions: list                        # session GeoPackages
    orthophoto: str
    reference: str                        # per-class GeoPackage, one layer + class_field/class_map, or class raster
    output: str                           # the fine-tuned cross-view .onnx
    output_features: str = ""             # the fine-tuned feature models (default <output stem>_features.onnx)
    output_validation_area: str = ""      # GeoPackage of the held-out blocks
    report: str = ""                      # HTML (+ .json and PNGs beside it)
    class_field: str = ""
    class_map: str = ""
    base_model: str = ""                  # cross-view ONNX to start from (default the shipped one)
    base_features: str = ""               # feature models ONNX to start from (default the shipped one)
    depth_model: str = ""                 # monocular depth used for the street view (default shipped)
    depth_source: str = "mono"
    validation_fraction: float = 0.3
    block_m: float = ho.BLOCK_M
    time_limit_min: float = 15.0          # tiles + training; the before/after runs come on top
    max_steps: int = 100000               # the time limit ends training first unless set low (tests)
    radius_m: float = 70.0
    frame_spacing_m: float = 4.0          # of the before/after street_to_gis runs
    max_tiles: int = 800
    seed: int = 0
    threads: int = 2

    def features_path(self):
        return self.output_features or str(Path(self.output).with_name(Path(self.output).stem + "_features.onnx"))


@dataclass
class FineTuneResult:
    model: str
    features: str
    validation_area: str | None
    report: dict                          # paths: json, html, curves, predictions
    before: dict                          # summary() of the validation scores
    after: dict
    steps: int
    seconds: dict                         # tiles, training, evaluation
    train_tiles: int
    validation_frames: int
    device: str
    warnings: list = field(default_factory=list)


def torch_setup(seed, threads):
    """torch seeded, ``threads`` CPU threads, and the device: the GPU when torch sees one."""
    import torch
    torch.set_num_threads(max(int(threads), 1))
    torch.manual_seed(seed)
    return torch, ("cuda" if torch.cuda.is_available() else "cpu")


def frames_on_orthophoto(sessions, orthophoto, depth_source, progress=SILENT):
    """Frames of the sessions and their positions in the orthophoto's working CRS;
    a session with no frame on the orthophoto is refused by name."""
    from pyproj import Transformer
    from ..algorithms.street2gis.frames import frames_from_session
    from ..algorithms.street2gis.ortho import Orthophoto
    if not sessions:
        raise UserError("INPUT names no session GeoPackage.")
    ortho = Orthophoto(orthophoto)
    try:
        to_work = Transformer.from_crs("EPSG:4326", ortho.crs, always_xy=True)
        frames, positions, warnings = [], [], []
        for gpkg in sessions:
            progress.check()
            session_frames = frames_from_session(gpkg, depth_source=depth_source)
            pos = [to_work.transform(f.lon, f.lat) for f in session_frames]
            inside = [i for i, (x, y) in enumerate(pos) if ortho.contains(x, y)]
            if not inside:
                left, bottom, right, top = ortho.bounds
                raise UserError(f"The session {gpkg} lies outside the orthophoto (its extent in "
                                f"EPSG:{ortho.crs.to_epsg()} is {left:.1f}, {bottom:.1f} - {right:.1f}, {top:.1f}): "
                                "remove it from INPUT or choose the orthophoto that covers its route. "
                                "Nothing was written.")
            if len(inside) < len(pos):
                warnings.append(f"{len(pos) - len(inside)} of the {len(pos)} frames of {gpkg} lie outside the "
                                "orthophoto and were left out.")
            frames += [session_frames[i] for i in inside]
            positions += [pos[i] for i in inside]
        return frames, positions, ortho.crs.to_wkt(), warnings
    finally:
        ortho.close()


def _map(frames, options, models, folder, name, progress):
    """street_to_gis into ``folder``: (classes array, rasterio transform, crs wkt)."""
    import rasterio
    from ..algorithms.street2gis.pipeline import street_to_gis
    out = Path(folder) / f"{name}.tif"
    street_to_gis(frames=frames, orthophoto=options.orthophoto, output_classes=str(out), radius_m=options.radius_m,
                  depth_source=options.depth_source, models=models, frame_spacing_m=options.frame_spacing_m,
                  progress=progress)
    with rasterio.open(out) as ds:
        return ds.read(1), ds.transform, ds.crs.to_wkt()


def _scores(pred, labels, where, codes=None):
    m = where & (pred != NODATA) & (labels != NODATA)
    return class_scores(pred[m], labels[m]) if codes is None else class_scores(pred[m], labels[m], codes)


def fine_tune_street_to_gis(options: FineTuneOptions, progress=SILENT) -> FineTuneResult:
    """Fine-tune the cross-view and feature models; write the models, the validation
    area and the report only once everything succeeded."""
    from ..algorithms.street2gis.models import Models
    from ..algorithms.street2gis.ortho import Orthophoto
    from .street2gis_nets import CrossView, FeatureNet
    from .street2gis_train_common import Curve
    from .train_cross_view import STREET_CHANNELS, CLASSES, cross_view_contract, features_contract, \
        train_cross_view, validation_set
    from .onnx_weights import load_onnx_weights
    t_start = time.time()
    check_reference(options.reference, options.class_field, options.class_map)
    if not options.output:
        raise UserError("OUTPUT (the fine-tuned .onnx) is not set.")
    if options.output_validation_area and not options.output_validation_area.lower().endswith(".gpkg"):
        raise UserError(f"OUTPUT_VALIDATION_AREA is written as a GeoPackage: give a .gpkg path, not "
                        f"{options.output_validation_area}.")
    frames, positions, _, warnings = frames_on_orthophoto(options.sessions, options.orthophoto,
                                                          options.depth_source, progress)
    split = ho.spatial_holdout(positions, fraction=options.validation_fraction, seed=options.seed,
                               block_m=options.block_m)
    base_cv = options.base_model or str(shipped_model("cross_view.onnx"))
    base_ft = options.base_features or str(shipped_model("gis_features.onnx"))
    base = Models(depth=options.depth_model or None, cross_view=base_cv, features=base_ft, threads=options.threads)
    out_dir = Path(options.output).resolve().parent
    with scratch_dir(out_dir, "street2gis-finetune") as work:
        # before: the base models through street_to_gis; its grid is the label grid
        t0 = time.time()
        pred_before, transform, grid_wkt = _map(frames, options, base, work, "before", progress.sub(0.0, 0.12))
        labels = reference_raster(options.reference, grid=(grid_wkt, transform, pred_before.shape),
                                  class_field=options.class_field, class_map=options.class_map)
        validation = split.grid_mask(transform, pred_before.shape)
        evaluated = validation & (pred_before != NODATA) & (labels != NODATA)
        if evaluated.sum() < 100:
            raise UserError(f"Too few frames to hold out a validation area: only {int(evaluated.sum())} mapped, "
                            "labelled cells fall in the validation blocks. Add rides or change VALIDATION_FRACTION.")
        seconds = {"evaluation": time.time() - t0}
        grid = LabelGrid(classes=labels, gx0=transform.c, gy1=transform.f, cell=transform.a)
        rng = np.random.default_rng(options.seed)
        train_idx = evenly(split.train_frames, options.max_tiles)
        val_idx = evenly(split.validation_frames, CURVE_TILES)
        t0 = time.time()
        ortho = Orthophoto(options.orthophoto)
        try:
            train = cross_view_tiles(frames, positions, train_idx, labels=grid, usable=~validation, ortho=ortho,
                                     models=base, depth_source=options.depth_source, rng=rng,
                                     progress=progress.sub(0.12, 0.25))
            val = cross_view_tiles(frames, positions, val_idx, labels=grid, usable=validation, ortho=ortho,
                                   models=base, depth_source=options.depth_source, rng=rng,
                                   progress=progress.sub(0.25, 0.3))
        finally:
            ortho.close()
        seconds["tiles"] = time.time() - t0
        torch, device = torch_setup(options.seed, options.threads)
        sat0 = torch.zeros(1, 3, 64, 64)
        model = load_onnx_weights(CrossView(), base_cv, [sat0, torch.zeros(1, len(STREET_CHANNELS), 64, 64)])
        feats = load_onnx_weights(FeatureNet(), base_ft, [sat0, torch.zeros(1, len(CLASSES), 64, 64),
                                                          torch.zeros(1, 1, 64, 64)])
        model.to(device)
        feats.to(device)
        budget = max(options.time_limit_min * 60.0 - seconds["tiles"], 1.0)
        training = progress.sub(0.3, 0.85)
        t0 = time.time()

        def on_step(fraction, step):
            left = max(budget - (time.time() - t0), 0.0)
            training(fraction, f"training step {step}: about {left / 60:.1f} min of training left, "
                               "then one mapping run to measure it")
        curve = Curve("fine_tune_cross_view", log=progress.log)
        steps = train_cross_view(model, feats, (train.satellite, train.street, train.classes, train.elevation),
                                 validation_set(val.satellite, val.street, val.classes), rng=rng, budget_s=budget,
                                 max_steps=options.max_steps, log_every=max(min(options.max_steps // 10, 100), 1),
                                 curve=curve, max_lr=FINE_TUNE_LR, freeze_norm=True, device=device,
                                 progress=on_step)
        seconds["training"] = time.time() - t0
        model.cpu()
        feats.cpu()
        info = (f"fine-tuned from {Path(base_cv).name} + {Path(base_ft).name} on "
                f"{len(options.sessions)} session(s) ({len(train_idx)} tiles of {CROP}x{CROP} cells, "
                f"reference {Path(options.reference).name}), {steps} steps, seed {options.seed}, "
                f"validation area {options.validation_fraction:g} of {split.blocks_with_frames} blocks of "
                f"{options.block_m:g} m")
        cv_tmp, ft_tmp = work / "cross_view.onnx", work / "features.onnx"
        from .export import export_onnx
        export_onnx(model, example_inputs=[sat0, torch.zeros(1, len(STREET_CHANNELS), 64, 64)], path=cv_tmp,
                    contract=cross_view_contract(info), dynamic_hw=True)
        export_onnx(feats, example_inputs=[sat0, torch.zeros(1, len(CLASSES), 64, 64), torch.zeros(1, 1, 64, 64)],
                    path=ft_tmp, contract=features_contract(info), dynamic_hw=True)
        # after: the same run with the fine-tuned models
        t0 = time.time()
        tuned = Models(depth=options.depth_model or None, cross_view=str(cv_tmp), features=str(ft_tmp),
                       threads=options.threads)
        pred_after, _, _ = _map(frames, options, tuned, work, "after", progress.sub(0.85, 0.97))
        seconds["evaluation"] += time.time() - t0
        before, after = _scores(pred_before, labels, validation), _scores(pred_after, labels, validation)
        figures = {"title": "train_street_to_gis", "base_model": base_cv, "base_features": base_ft,
                   "sessions": list(options.sessions), "reference": options.reference, "device": device,
                   "steps": steps, "train_tiles": len(train_idx), "validation_frames": len(split.validation_frames),
                   "validation_blocks": len(split.validation_blocks), "blocks_with_frames": split.blocks_with_frames,
                   "block_m": options.block_m, "validation_cells": int(evaluated.sum()),
                   "time_limit_min": options.time_limit_min,
                   "seconds_tiles": round(seconds["tiles"], 1), "seconds_training": round(seconds["training"], 1),
                   "seconds_evaluation": round(seconds["evaluation"], 1),
                   "seconds_total": round(time.time() - t_start, 1), "seed": options.seed,
                   "macro_f1_before": before["macro_f1"], "macro_f1_after": after["macro_f1"],
                   "macro_f1_4_classes_before": _scores(pred_before, labels, validation, EVAL_CODES_4)["macro_f1"],
                   "macro_f1_4_classes_after": _scores(pred_after, labels, validation, EVAL_CODES_4)["macro_f1"],
                   "before": summary(before), "after": summary(after), "warnings": warnings}
        progress(0.98, "writing the report and the models")
        staged = work / "report.html"
        written = write_report(staged, figures=figures, curves={"cross_view": curve.rows},
                               title="Fine-tuning street_to_gis",
                               table=class_table(figures["before"], figures["after"]),
                               headline=f"Macro F1 on the held-out validation area: {before['macro_f1']:.3f} before, "
                                        f"{after['macro_f1']:.3f} after.",
                               maps={"reference": labels, "base model": pred_before, "fine-tuned": pred_after},
                               validation=validation)
        if options.output_validation_area:
            ho.write_validation_area(work / "validation.gpkg", split, crs_wkt=grid_wkt,
                                     extent=(transform.c, transform.f + transform.e * pred_before.shape[0],
                                             transform.c + transform.a * pred_before.shape[1], transform.f))
        progress.check()
        # everything made: move into place (each a rename within the output's file system, or a copy)
        place_output(cv_tmp, options.output)
        place_output(ft_tmp, options.features_path())
        area = place_output(work / "validation.gpkg", options.output_validation_area) \
            if options.output_validation_area else None
        report = place_report(written, options.report)
    return FineTuneResult(model=options.output, features=options.features_path(), validation_area=area, report=report,
                          before=figures["before"], after=figures["after"], steps=steps, seconds=seconds,
                          train_tiles=len(train_idx), validation_frames=len(split.validation_frames), device=device,
                          warnings=warnings)


def evenly(indices, count):
    """At most ``count`` of ``indices``, spread evenly along them (the ride's order)."""
    if len(indices) <= count:
        return list(indices)
    return [indices[int(i)] for i in np.linspace(0, len(indices) - 1, count).round()]


def place_report(written, report_path):
    """The scratch report files (report.html, report.json, report_*.png) moved
    beside ``report_path`` under its stem; {} when no report was asked for."""
    if not report_path:
        return {}
    stem = os.path.splitext(report_path)[0]
    return {key: place_output(path, stem + Path(path).name[len("report"):]) for key, path in written.items()}


def place_output(src, dst):
    """Move a finished file from the scratch folder onto its output path (atomically on one file system)."""
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
    return str(dst)
