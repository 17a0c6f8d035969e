"""Train the landmark segmentation model (small U-Net, the world's landmarks
as classes, see street2sat_data) and export it to ONNX with its contract;
evaluates mask mAP50 on frames of held-out worlds (seeds 1-99).

The street images see what a ride sees: street furniture, parked and moving
traffic and the camera's effects (``make_pairs(distractors=True)``), the
training worlds one cache file each (seeds 1000 + k), the validation worlds
1024-1025. By default training starts from the model in the output folder
(``STREET2SAT_LM_INIT=scratch``: from random weights; the norms are then
learnt, else kept as exported) and the new model replaces it only when its
mask mAP50 on the validation worlds is higher. Single torch thread, MINUTES of
training. The net has a full-resolution head (REFINE channels; a shipped model
without one is loaded with the head at zero) and small landmarks weigh more in
the loss (``pixel_weights``): small landmarks were most of the misses
(``diagnose_landmarks``, docs/models.md). The model's input is INPUT_PX (256, the shipped
model's: the render itself; ``STREET2SAT_LM_PX=128`` for the earlier size, which localises
as well at a sixth of the cost but finds fewer small landmarks, docs/models.md), independent
of the generator's STREET_PX; it is judged on maps brought to MAP_PX (``LandmarkModel``'s one
resize), from the mean of the image's and its mirror image's probabilities (INSTANCE_FLIP).
A new model gets its second stage (``second_stage``: the class hypotheses' scorer, fitted on
the STAGE_SEEDS worlds, which the net never saw). ``STREET2SAT_LM_HELDOUT=0``: a trial run
that chooses on validation only and does not look at the held-out worlds."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ..algorithms.model_contract import ModelContract
from ..algorithms.progress import UserError
from ..algorithms.street2sat.landmarks import INSTANCE_FLIP, MAP_PX, fit_images, fit_maps
from .export import export_onnx

NAME = "landmark_segmentation.onnx"
EVAL_SEEDS = [5, 6, 7]       # held-out worlds for the mAP50 figure
EVAL_FRAMES = 60             # per world and season
TRAIN_SEEDS = list(range(1000, 1022))   # the net's worlds (STREET2SAT_LM_WORLDS: how many); 24 more (1038-1061) did
                                        # not raise the validation figure (docs/models.md)
STAGE_SEEDS = list(range(1026, 1038))   # the second stage's: worlds the net never saw, so its regions there are
                                        # what it makes of a new world (on its own worlds it is overconfident)
TRAIN_FRAMES = 60            # per world and season
VAL_SEEDS, VAL_FRAMES = [1024, 1025], 30
CURVE_FRAMES = 40            # validation frames of the curve's per-round pixel figures (a 256 px pass is slow)
MINUTES = 35                 # training budget (STREET2SAT_LM_MINUTES overrides)
REFINE = 16                  # channels of the full-resolution head (LandmarkUNet ``refine``)
BACKGROUND_WEIGHT = 0.03     # background is ~99 % of the pixels
INSTANCE_HIDDEN, INSTANCE_STEPS, INSTANCE_MEMBERS = 8, 3000, 5   # the second stage's MLPs (fit_instance_scorer)
SMALL_PIXELS = 150           # a landmark of n < SMALL_PIXELS px (at MAP_PX) weighs sqrt(SMALL_PIXELS / n) (at most 4)
CROP = 128    # training crops of the INPUT_PX frames (the net is fully convolutional): a step costs what a
              # 128 px frame did, and crops are centred on a landmark (``random_crops``) most of the time
INPUT_PX = int(os.environ.get("STREET2SAT_LM_PX", "256"))   # the model's input (the render's size): docs/models.md


def pixel_weights(masks, k):
    """Per-pixel loss weights: background BACKGROUND_WEIGHT, a landmark's pixels
    sqrt(SMALL_PIXELS / its size) clipped to [1, 4], so small landmarks (most of
    the misses) count as much as a few times their pixels (sizes counted at MAP_PX)."""
    out = np.empty(masks.shape, np.float32)
    area = (masks.shape[-1] / MAP_PX) ** 2
    for i, m in enumerate(masks):
        n = np.bincount(m.ravel(), minlength=k).astype(np.float32) / area
        lut = np.clip(np.sqrt(SMALL_PIXELS / np.maximum(n, 1)), 1.0, 4.0)
        lut[0] = BACKGROUND_WEIGHT
        out[i] = lut[m]
    return out


def random_crops(street, masks, weights, size, rng, on_landmark=0.7):
    """Square crops of ``size`` px of (street, masks, weights): with probability ``on_landmark``
    (when the frame shows one) around a pixel of one of its landmarks, the landmark drawn
    uniformly (small ones as often as large), else anywhere."""
    n, h, w = masks.shape
    if size >= h and size >= w:
        return street, masks, weights
    out = (np.empty((n, size, size, 3), street.dtype), np.empty((n, size, size), masks.dtype),
           np.empty((n, size, size), weights.dtype))
    for i in range(n):
        classes = np.unique(masks[i])[1:]
        if classes.size and rng.random() < on_landmark:
            ys, xs = np.nonzero(masks[i] == rng.choice(classes))
            j = rng.integers(len(ys))
            y0 = ys[j] - size // 2 + rng.integers(-size // 4, size // 4 + 1)
            x0 = xs[j] - size // 2 + rng.integers(-size // 4, size // 4 + 1)
        else:
            y0, x0 = rng.integers(0, h - size + 1), rng.integers(0, w - size + 1)
        y0, x0 = int(np.clip(y0, 0, h - size)), int(np.clip(x0, 0, w - size))
        for o, a in zip(out, (street, masks, weights)):
            o[i] = a[i, y0:y0 + size, x0:x0 + size]
    return out


def landmark_contract(info, classes, px=INPUT_PX):
    return ModelContract(
        task="landmark_segmentation",
        inputs=[{"name": "street", "shape": [-1, 3, px, px], "channels": ["R", "G", "B"],
                 "normalisation": {"scale": 1 / 255, "mean": [0.5] * 3, "std": [0.5] * 3}}],
        outputs=[{"name": "logits", "shape": [-1, len(classes), px, px],
                  "meaning": "per-pixel logits of the landmark classes (argmax = class, 0 = none); "
                             "a class is a landmark colour, unique within a world"}],
        classes={str(k): v for k, v in classes.items()}, training_data=info, version="1")


def predict(model, street, torch, batch=16, px=INPUT_PX, out_px=MAP_PX, flip=INSTANCE_FLIP):
    """The torch model's probabilities as ``LandmarkModel.probabilities`` gives the exported one's:
    street images of any size fitted to its input ``px``, the mean with the mirror image's
    (``flip``), maps brought to ``out_px``."""
    out = []
    with torch.no_grad():
        for i in range(0, len(street), batch):
            s = fit_images(street[i:i + batch], px)
            x = torch.from_numpy(s.astype(np.float32).transpose(0, 3, 1, 2) / 127.5 - 1)
            p = torch.softmax(model(x), 1)
            if flip:
                p = 0.5 * (p + torch.softmax(model(torch.flip(x, [3])), 1).flip(3))
            out.append(fit_maps(p.numpy(), out_px))
    return np.concatenate(out)


def landmark_pairs(seeds, frames, evaluation=False, cached=True):
    """(street at the render's 256 px, landmark classes at MAP_PX: the metric's truth) of
    worlds with distractors, cached unless ``cached=False`` (one render serves every model
    input size; the trainer, its second stage and the bench score the same way)."""
    from .street2sat_data import RENDER_PX, cached_pairs, make_pairs, masks_at
    from .train_street2sat_generator import CACHE
    if not cached:
        s, _, m = make_pairs(seeds, frames, progress=lambda *_: None, evaluation=evaluation, distractors=True,
                             px=RENDER_PX)
    else:
        s, _, m = cached_pairs(CACHE, seeds, frames, distractors=True, evaluation=evaluation, px=RENDER_PX)
    return s, masks_at(m, MAP_PX)


def _validation_pairs(quick):
    return landmark_pairs([1024], 2) if quick else landmark_pairs(VAL_SEEDS, VAL_FRAMES)


def _heldout_map50(prob_fn, quick, heldout, scorer=None):
    """(seeds, frames, mAP50, per class, precision, recall) on the held-out worlds, or NaNs
    and no frames when ``heldout`` is off (a trial run)."""
    seeds = EVAL_SEEDS[:1] if quick else EVAL_SEEDS
    if not heldout:
        return seeds, 0, float("nan"), {}, float("nan"), float("nan")
    street, truth = landmark_pairs(seeds, 6 if quick else EVAL_FRAMES, evaluation=True, cached=not quick)
    return (seeds, len(street)) + tuple(evaluate_map50(prob_fn, street, truth, scorer=scorer))


def evaluate_map50(prob_fn, street, truth, scorer=None):
    """Mask mAP50 (mAP, per class, precision, recall) of the instances of ``prob_fn``'s
    probabilities: the argmax's regions (``instances``) or, with ``scorer`` (an
    ``InstanceScorer``), the second stage's. ``street`` at any size (the render's 256 px),
    ``truth`` at MAP_PX; ``prob_fn`` gives maps at MAP_PX (``LandmarkModel.probabilities``,
    ``predict``)."""
    from ..algorithms.street2sat.landmarks import mask_map50
    preds = []
    for i in range(0, len(street), 64):     # in batches: a frame's maps are 2 MB
        preds += [_instances(p, scorer) for p in prob_fn(street[i:i + 64])]
    return mask_map50(preds, list(truth))


def _instances(prob, scorer=None):
    """One frame's instances: the argmax's regions, or the second stage's with ``scorer``."""
    from ..algorithms.street2sat.landmarks import instances
    return scorer(prob) if scorer is not None else instances(prob.argmax(0), prob)


def hypothesis_table(prob_fn, street, truth):
    """Every hypothesis (``landmarks.hypotheses``) of ``prob_fn``'s probabilities on frames with
    known truth: features (N, F) and whether it is its class's landmark mask at IoU >= 0.5 (a
    landmark under MIN_PIXELS counts as no landmark, as in the metric)."""
    from ..algorithms.street2sat.landmarks import MIN_PIXELS, hypotheses
    feats, hit = [], []
    for i in range(0, len(street), 32):
        for p, t in zip(prob_fn(street[i:i + 32]), truth[i:i + 32]):
            for c, m, f in hypotheses(p):
                g = t == c
                n = int(g.sum())
                feats.append(f)
                hit.append(n >= MIN_PIXELS and (m & g).sum() / (m | g).sum() >= 0.5)
    return np.array(feats, np.float32), np.array(hit, np.float32)


def fit_instance_scorer(feats, hit, model_path, hidden=INSTANCE_HIDDEN, steps=INSTANCE_STEPS,
                        members=INSTANCE_MEMBERS):
    """The second stage (``InstanceScorer``) fitted on a hypothesis table: ``members`` MLPs (seeds
    0, 1, ...), each two hidden ReLU layers, binary cross-entropy on the IoU >= 0.5 hit, Adam 3e-3,
    weight decay 1e-3, one thread."""
    import hashlib
    import torch
    from ..algorithms.street2sat.landmarks import FLOOR, INSTANCE_FEATURES, TOP, InstanceScorer
    torch.set_num_threads(1)
    mean, std = feats.mean(0), feats.std(0) + 1e-4
    nn = torch.nn
    x, h = torch.from_numpy((feats - mean) / std), torch.from_numpy(hit)
    fitted = []
    for seed in range(members):
        torch.manual_seed(seed)
        net = nn.Sequential(nn.Linear(feats.shape[1], hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                            nn.Linear(hidden, 1))
        opt = torch.optim.Adam(net.parameters(), 3e-3, weight_decay=1e-3)
        gen = torch.Generator().manual_seed(seed)
        for _ in range(steps):
            idx = torch.randint(0, len(x), (512,), generator=gen)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x[idx])[:, 0], h[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        fitted.append([[m.weight.detach().numpy().tolist(), m.bias.detach().numpy().tolist()]
                       for m in net if isinstance(m, nn.Linear)])
    params = {"features": INSTANCE_FEATURES, "top": TOP, "floor": FLOOR, "one_per_class": True,
              "mean": mean.tolist(), "std": std.tolist(), "members": fitted,
              "model": Path(model_path).name,
              "model_sha256": hashlib.sha256(Path(model_path).read_bytes()).hexdigest(),
              "training_hypotheses": int(len(feats)), "training_hits": int(hit.sum())}
    return InstanceScorer(params)


def _seed_ranges(seeds):
    """[1000, 1001, 1002, 1038] -> '1000-1002, 1038'."""
    runs = []
    for s in sorted(seeds):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs)


def _worlds(seeds, frames, px=MAP_PX):
    """(street at the render's 256 px, landmarks at ``px``) of worlds with distractors, one cache
    file per world (made when missing)."""
    from .street2sat_data import RENDER_PX, cached_pairs, masks_at
    from .train_street2sat_generator import CACHE
    parts = [cached_pairs(CACHE, [seed], frames, distractors=True, px=RENDER_PX) for seed in seeds]
    return np.concatenate([p[0] for p in parts]), masks_at(np.concatenate([p[2] for p in parts]), px)


def _training_worlds(quick, px=MAP_PX):
    """(seeds, street, landmarks at ``px``) of the net's training worlds (``STREET2SAT_LM_WORLDS``
    worlds at most)."""
    want = int(os.environ.get("STREET2SAT_LM_WORLDS", str(len(TRAIN_SEEDS))))
    seeds = [1000] if quick else TRAIN_SEEDS[:want]
    return (seeds,) + _worlds(seeds, 4 if quick else TRAIN_FRAMES, px)


def main(output_dir: Path, quick: bool = False) -> Path:
    import torch
    from .onnx_weights import freeze_norms, load_onnx_weights
    from .street2sat_data import LANDMARK_CLASSES
    from .street2sat_nets import LandmarkUNet
    torch.set_num_threads(1)
    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    budget = 12.0 if quick else 60.0 * float(os.environ.get("STREET2SAT_LM_MINUTES", str(MINUTES)))
    px = INPUT_PX
    seeds, tr_s, tr_m = _training_worlds(quick, px)    # masks at the input size (exact from the render)
    tr_s = fit_images(tr_s, px)
    va_s, va_m = _validation_pairs(quick)
    heldout = os.environ.get("STREET2SAT_LM_HELDOUT", "1") != "0"
    output_dir = Path(output_dir)
    previous = output_dir / NAME
    k = len(LANDMARK_CLASSES)
    model = LandmarkUNet(k, refine=REFINE)
    example = [torch.zeros(1, 3, px, px)]
    init = os.environ.get("STREET2SAT_LM_INIT", "previous")
    init_path = Path(init) if init not in ("scratch", "previous") else previous
    from_previous = init != "scratch" and init_path.is_file()
    if from_previous:     # fully convolutional: a 128 px model's weights load into a 256 px one
        from ..algorithms.onnx_runner import OnnxModel
        init_px = OnnxModel(init_path, task="landmark_segmentation").input_spec()["shape"][-1]
        init_example = [torch.zeros(1, 3, init_px, init_px)]
        try:
            load_onnx_weights(model, init_path, init_example)
        except UserError:   # a model without the full-resolution head: its layers, the head at zero
            base = LandmarkUNet(k)
            load_onnx_weights(base, init_path, init_example)
            model.load_state_dict(base.state_dict(), strict=False)
    lr0 = float(os.environ.get("STREET2SAT_LM_LR", "1e-3" if from_previous else "4e-3"))
    opt = torch.optim.Adam(model.parameters(), lr=lr0)
    ce = torch.nn.CrossEntropyLoss(reduction="none")
    curves, start, epoch, done, batch = [], time.time(), 0, False, min(16, len(tr_s))
    crop = int(os.environ.get("STREET2SAT_LM_CROP", str(CROP)))
    last_log = start   # a curve point every 1/12 of the budget (a "round")
    while not done:
        epoch += 1
        done = time.time() - start > budget
        model.train()
        if from_previous:
            freeze_norms(model)    # the exported model's norms are folded: kept as they are
        total, count = 0.0, 0
        # frames that show a landmark are drawn 3x as often (most frames show none)
        has = (tr_m.reshape(len(tr_m), -1) > 0).any(axis=1)
        p = np.where(has, 3.0, 1.0)
        draw = rng.choice(len(tr_s), size=len(tr_s), p=p / p.sum())
        for idx in (draw[i:i + batch] for i in range(0, len(draw) - batch + 1, batch)):
            elapsed = time.time() - start
            if elapsed > budget:
                done = True
                break
            for g in opt.param_groups:
                g["lr"] = lr0 * min(1.0, 2.0 * (1.0 - elapsed / budget))
            w = pixel_weights(tr_m[idx], k)      # on the whole frame: a landmark cut by a crop is not small
            s, m, w = random_crops(tr_s[idx], tr_m[idx], w, min(crop, px), rng)
            s = s.astype(np.float32) / 127.5 - 1
            flip = rng.random(len(idx)) < 0.5
            s[flip], m[flip], w[flip] = s[flip][:, :, ::-1], m[flip][:, :, ::-1], w[flip][:, :, ::-1]
            s = np.clip((s + 1) * rng.uniform(0.85, 1.15, (len(idx), 1, 1, 1)) - 1, -1, 1).astype(np.float32)
            x = torch.from_numpy(np.ascontiguousarray(s.transpose(0, 3, 1, 2)))
            y = torch.from_numpy(np.ascontiguousarray(m).astype(np.int64))
            w = torch.from_numpy(np.ascontiguousarray(w))
            loss = (ce(model(x), y) * w).sum() / w.sum()
            opt.zero_grad(); loss.backward(); opt.step()
            total += loss.item(); count += 1
            if time.time() - last_log >= budget / 12.0:
                break
        last_log = time.time()
        if count == 0:      # the budget ran out at the start of a round: no new curve point
            break
        model.eval()
        pred = predict(model, va_s[:CURVE_FRAMES], torch, px=px, flip=False).argmax(1)
        truth = va_m[:CURVE_FRAMES]
        fg = truth > 0
        row = {"round": epoch, "frames": count * batch, "seconds": round(time.time() - start, 1), "train_ce": total / max(count, 1),
               "val_pixel_acc_landmarks": float((pred[fg] == truth[fg]).mean()) if fg.any() else float("nan"),
               "val_false_landmark_px": float((pred[~fg] > 0).mean())}
        curves.append(row)
        print(f"   epoch {epoch}: {json.dumps(row)}", flush=True)
    seconds = time.time() - start
    model.eval()
    val_new = evaluate_map50(lambda s: predict(model, s, torch, px=px), va_s, va_m)[0]
    val_old = None
    if previous.is_file():
        from ..algorithms.street2sat.models import LandmarkModel
        val_old = evaluate_map50(LandmarkModel(previous, flip=INSTANCE_FLIP).probabilities, va_s, va_m)[0]
    print(f"   validation mask mAP50 (seeds {VAL_SEEDS}): new {val_new:.3f}, previous {val_old}", flush=True)
    ev_seeds, ev_n, m50, per_class, precision, recall = _heldout_map50(
        lambda s: predict(model, s, torch, px=px), quick, heldout)
    output_dir.mkdir(parents=True, exist_ok=True)
    start_from = (f"fine-tuned from {init_path.name} (norms kept)" if from_previous else "from random weights")
    info = (f"small U-Net on simulated worlds with street furniture, traffic and camera effects, seeds "
            f"{_seed_ranges(seeds)} (both seasons, {len(tr_s)} frames, exact landmark masks from the renderer), "
            f"{start_from}, {sum(r['frames'] for r in curves) / len(tr_s):.1f} epochs, {seconds:.0f} s on one "
            f"CPU thread, {px} px input; validation mask mAP50 {val_new:.3f} on seeds {VAL_SEEDS}"
            + (f"; held-out mask mAP50 {m50:.3f} on seeds {ev_seeds} (with distractors)" if heldout else ""))
    better = val_old is None or val_new > val_old
    target = output_dir / NAME if better else output_dir / (NAME + ".rejected.onnx")
    path = export_onnx(model, example_inputs=example, path=target,
                       contract=landmark_contract(info, LANDMARK_CLASSES, px))
    report = {"model": NAME, "training_data": info, "curves": curves,
              "validation": {"seeds": VAL_SEEDS, "frames": len(va_s), "mask_map50": val_new,
                             "previous_model_mask_map50": val_old, "replaced_previous": better},
              "heldout": {"seeds": ev_seeds, "frames": ev_n, "distractors": True, "mask_map50": m50,
                          "mask_precision": precision, "mask_recall": recall,
                          "ap50_per_class": {LANDMARK_CLASSES[c]: a for c, a in per_class.items()}}}
    curves_path = output_dir / ("landmark_segmentation.curves.json" if better
                                else "landmark_segmentation.rejected.curves.json")
    curves_path.write_text(json.dumps(report, indent=1))
    print(f"   {'replaced' if better else 'kept'} {previous}; held-out mask mAP50 {m50:.3f}", flush=True)
    if not quick and better:
        plot_curves(curves)
    if better:   # the previous model's second stage was fitted on the previous model
        second_stage(output_dir, quick=quick, heldout=heldout)
    return path


def _stage_worlds(quick):
    """(seeds, street, landmarks at MAP_PX) of the second stage's worlds."""
    seeds = [1026] if quick else STAGE_SEEDS
    return (seeds,) + _worlds(seeds, 4 if quick else TRAIN_FRAMES)


def second_stage(output_dir, quick=False, heldout=True):
    """Fit the second stage (``InstanceScorer``) for the model in the output folder on its
    hypotheses on the STAGE_SEEDS worlds (which the net never saw), as the plugin runs the model
    (``LandmarkModel``: with its mirror image); stored beside it
    (``landmark_segmentation.instances.json``) only when its validation mask mAP50 beats the
    argmax's regions. Adds both figures, and the held-out ones, to the model's curves file."""
    from ..algorithms.street2sat.landmarks import INSTANCE_SUFFIX, mask_map50
    from ..algorithms.street2sat.models import LandmarkModel
    from .street2sat_data import LANDMARK_CLASSES
    output_dir = Path(output_dir)
    model_path = output_dir / NAME
    probs = LandmarkModel(model_path, flip=INSTANCE_FLIP).probabilities
    seeds, st_s, st_m = _stage_worlds(quick)
    feats, hit = hypothesis_table(probs, st_s, st_m)
    scorer = fit_instance_scorer(feats, hit, model_path, steps=200 if quick else INSTANCE_STEPS)
    scorer.params["training_data"] = (f"hypotheses of {NAME} on seeds {_seed_ranges(seeds)} ({len(st_s)} frames, "
                                      f"{len(feats)} hypotheses, {int(hit.sum())} hits)")
    va_s, va_m = _validation_pairs(quick)
    va_p = probs(va_s)      # once for both figures (120 frames)
    plain = mask_map50([_instances(p) for p in va_p], list(va_m))[0]
    staged = mask_map50([_instances(p, scorer) for p in va_p], list(va_m))[0]
    better = staged > plain
    print(f"   second stage, validation mask mAP50 (seeds {VAL_SEEDS}): {staged:.3f} against {plain:.3f} "
          f"for the argmax's regions", flush=True)
    ev_seeds, ev_n, m50, per_class, precision, recall = _heldout_map50(
        probs, quick, heldout, scorer=scorer if better else None)
    scorer.params["validation"] = {"seeds": VAL_SEEDS, "mask_map50": staged, "argmax_regions_mask_map50": plain}
    target = model_path.with_name(model_path.stem + INSTANCE_SUFFIX)
    if better:
        scorer.to_json(target)
    curves_path = output_dir / "landmark_segmentation.curves.json"
    report = json.loads(curves_path.read_text()) if curves_path.is_file() else {}
    report["second_stage"] = {
        "file": target.name if better else None, "training_data": scorer.params["training_data"],
        "validation": scorer.params["validation"], "kept": better,
        "heldout": {"seeds": ev_seeds, "frames": ev_n, "distractors": True, "mask_map50": m50,
                    "mask_precision": precision, "mask_recall": recall, "with_second_stage": better,
                    "ap50_per_class": {LANDMARK_CLASSES[c]: a for c, a in per_class.items()}}}
    curves_path.write_text(json.dumps(report, indent=1))
    print(f"   second stage {'stored as ' + target.name if better else 'not kept'}; held-out mask mAP50 "
          f"{m50:.3f}", flush=True)
    return scorer if better else None


def plot_curves(curves):
    """docs/curve_landmark_segmentation.png through the trainers' shared Curve (the
    numbers stay in models/landmark_segmentation.curves.json)."""
    from .street2gis_train_common import Curve
    curve = Curve("landmark_segmentation")
    curve.rows = [{"step": r["round"], "seconds": r["seconds"], "train_ce": r["train_ce"],
                   "val_pixel_acc_landmarks": r["val_pixel_acc_landmarks"],
                   "val_false_landmark_px": r["val_false_landmark_px"]} for r in curves]
    curve.plot()


if __name__ == "__main__":   # python -m street2gis.models.train_landmarks --second-stage [output folder]
    import sys
    if sys.argv[1:2] == ["--second-stage"]:
        second_stage(Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent,
                     heldout=os.environ.get("STREET2SAT_LM_HELDOUT", "1") != "0")
    else:
        main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent)
