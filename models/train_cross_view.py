"""Train the cross-view segmentation model (CrossMLP1's role) and the feature
models (CrossMLP2/3's role) together, and export models/cross_view.onnx and
models/gis_features.onnx.

Samples: for a pose on a sidewalk loop of a simulated world (seeds >= 1000),
a 112 x 112 tile of 0.5 m cells around the camera: the orthophoto (satellite
RGB), the street frame projected into the tile with the *monocular depth
model's* depth (models/street_depth.onnx, so training sees the depth errors
inference will see), the class raster and the DSM as targets. One torch
thread."""
import os
import time
from pathlib import Path

import numpy as np

from ..algorithms.classes import CLASS_CODES, CLASS_NAMES, NODATA
from ..algorithms.street2gis.occlusion import hide_where_seen, occlude
from ..algorithms.camera.projection import STREET_CHANNELS, splat
from ..algorithms.model_contract import ModelContract
from .street2gis_data import CAMERA_HEIGHT, FRAME, map_layers, render_frames, sample_poses, world_bundle
from .export import export_onnx
from .street2gis_train_common import Curve, WallClockSchedule, torch_single_thread

CELL = 0.5
CROP = 112
CLASSES = {str(code): name for code, name in sorted(CLASS_NAMES.items())}
SAT_MEAN, SAT_STD = [0.5, 0.5, 0.5], [0.25, 0.25, 0.25]
TRAIN_SEEDS = range(1100, 1112)
BUDGET_S = 780  # training wall-clock seconds after the data (one thread)
VAL_SEEDS = (1950,)
STREET_DROPOUT = 0.1
OCCLUSION = 0.3     # share of tiles whose orthophoto gets random cloud/shadow blobs
HIDE_SEEN = 0.35    # share of tiles whose orthophoto is hidden wherever the street view reaches
HIDDEN_WEIGHT = 3.0  # loss weight of the hidden cells: there the street branch must answer
ELEV_SCALE = 10.0   # the models see elevation / ELEV_SCALE (metres)
# Issue 13: the cells only the street view can decide (street2gis_data.special_cells), weighted where
# the street view reached them. Changed cells (the orthophoto shows the old epoch, the label is the
# ride's truth) of a change it did not reach at all are left out of the loss: nothing there tells the
# model the orthophoto is out of date, and teaching it to doubt the orthophoto everywhere would cost the
# clear cells. A change it saw part of is scored whole (CHANGED_PART_WEIGHT on its unseen cells): a new
# building's facade seen from the street says the empty lot behind it is a building now.
CHANGED_WEIGHT = 4.0
CHANGED_PART_WEIGHT = 1.0
CANOPY_WEIGHT = 3.0
UNDER_CAR_WEIGHT = 2.0
STREET_ONLY = 0.1   # share of tiles whose orthophoto is blanked: a street-only auxiliary loss on the seen cells
MIX_BUDGET_S = 3000  # the mix stage's wall-clock seconds (one thread; STREET2GIS_CV_BUDGET_S overrides)
MIX_LR = 5e-4       # peak learning rate of the mix stage, from the grid-city models
# Replay of issue 5's grid-city samples in the mix stage (clean frames, no traffic, no changes, the orthophoto
# hidden where the street view reaches on HIDE_SEEN of them): without them the mix alone made the model forget
# the grid city, and its street branch under a hidden orthophoto with it (held-out seed 7: 0.868 -> 0.740
# after 274 mix steps). GRID_REPLAY_SHARE of each batch is drawn from them.
GRID_REPLAY_SEEDS = range(1100, 1104)
GRID_REPLAY_PER_SEASON = 20
GRID_REPLAY_SHARE = 0.4
# The mix stage's result is blended in weight space with the grid-city models (choose_blend): the largest
# share of the new weights that keeps the grid city's validation figures.
BLEND_ALPHAS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)
GRID_F1_TOLERANCE = 0.005
GRID_HIDDEN_TOLERANCE = 0.02
# The feature models' outputs: per channel the classes it scores (channel 0: none of them). A
# channel of several classes is shared among them by the cross-view probabilities at inference.
FEATURE_GROUPS = {"road_sidewalk": [[], ["road", "crosswalk"], ["sidewalk"]],
                  "building_vegetation": [[], ["building"], ["vegetation"]]}


def cross_view_contract(info):
    return ModelContract(
        task="cross_view_segmentation",
        inputs=[{"name": "satellite", "shape": [-1, 3, -1, -1], "channels": ["red", "green", "blue"],
                 "normalisation": {"scale": 1 / 255, "mean": SAT_MEAN, "std": SAT_STD},
                 "cell_m": CELL},
                {"name": "street", "shape": [-1, len(STREET_CHANNELS), -1, -1], "channels": STREET_CHANNELS,
                 "normalisation": {"scale": 1.0},
                 "meaning": "street frame projected top-down with depth and pose "
                            "(algorithms/camera/projection.py); zeros where no street view"}],
        outputs=[{"name": "class_logits", "shape": [-1, len(CLASSES), -1, -1], "role": "class_logits",
                  "meaning": f"logits of class codes {min(CLASS_NAMES)}-{max(CLASS_NAMES)} (the contract's classes)"},
                 {"name": "elevation", "shape": [-1, 1, -1, -1], "role": "elevation", "scale": ELEV_SCALE,
                  "unit": "m", "meaning": f"surface height above the street (m) / {ELEV_SCALE:g}"}],
        classes=CLASSES, training_data=info, version="1")


def features_contract(info):
    return ModelContract(
        task="gis_features",
        inputs=[{"name": "satellite", "shape": [-1, 3, -1, -1], "channels": ["red", "green", "blue"],
                 "normalisation": {"scale": 1 / 255, "mean": SAT_MEAN, "std": SAT_STD}, "cell_m": CELL},
                {"name": "classes", "shape": [-1, len(CLASSES), -1, -1], "channels": list(CLASSES.values()),
                 "normalisation": {"scale": 1.0}, "meaning": "class probabilities of the cross-view model"},
                {"name": "elevation", "shape": [-1, 1, -1, -1], "channels": ["elevation"],
                 "normalisation": {"scale": 1.0}, "scale": ELEV_SCALE, "unit": "m",
                 "meaning": f"elevation (m) / {ELEV_SCALE:g}"}],
        outputs=[{"name": name, "shape": [-1, len(channels), -1, -1], "role": "class_group_logits",
                  "channel_classes": channels,
                  "meaning": "logits: " + ", ".join(f"{i} {' or '.join(c) or 'neither'}" for i, c in enumerate(channels))}
                 for name, channels in FEATURE_GROUPS.items()],
        classes=CLASSES, training_data=info, version="1")


def make_samples(seeds, per_world, depth_model, rng, seasons=("summer", "winter")):
    """Arrays: sat uint8 (n, 3, S, S), street float16 (n, 6, S, S), classes uint8 (n, S, S),
    dsm float32 (n, S, S) relative to the ground under the camera."""
    sats, streets, labels, dsms = [], [], [], []
    scale = 128 / FRAME.width
    k = (FRAME.fx * scale, FRAME.fy * scale, (128 - 1) / 2.0, (128 - 1) / 2.0)
    for seed in seeds:
        world = None
        for season in seasons:
            world, albedo = world_bundle(seed, season, world)
            ortho, classes, dsm = map_layers(world, season, k=2)
            poses = sample_poses(world, rng, per_world)
            rgb, true_depth = render_frames(world, albedo, poses, rng, 128)
            if depth_model is not None:
                depth = np.exp(depth_model.run({"image": rgb}, batch_size=16)["log_depth"][:, 0])
            else:
                depth = true_depth
            x0, y0 = world.origin_x, world.origin_y
            for i, (x, y, h) in enumerate(poses):
                cr = (y0 - y) / CELL
                cc = (x - x0) / CELL
                r0 = int(np.floor(cr)) - int(rng.integers(20, CROP - 20))
                c0 = int(np.floor(cc)) - int(rng.integers(20, CROP - 20))
                r0 = int(np.clip(r0, 0, ortho.shape[0] - CROP))
                c0 = int(np.clip(c0, 0, ortho.shape[1] - CROP))
                gx0, gy0 = x0 + c0 * CELL, y0 - r0 * CELL
                ground = float(world.ground_height[world.to_cell(x, y)[0].astype(int), world.to_cell(x, y)[1].astype(int)])
                st = splat(rgb[i], depth[i], k, x, y, CAMERA_HEIGHT, h, gx0, gy0, CELL, (CROP, CROP))
                sats.append(np.moveaxis(ortho[r0:r0 + CROP, c0:c0 + CROP], -1, 0))
                streets.append(st.astype(np.float16))
                labels.append(classes[r0:r0 + CROP, c0:c0 + CROP])
                dsms.append(dsm[r0:r0 + CROP, c0:c0 + CROP] - ground)
    return np.stack(sats), np.stack(streets), np.stack(labels), np.stack(dsms).astype(np.float32)


def group_target(y, channels, ignore=None):
    """Class codes -> the channel of a feature group that scores each (0 where none does;
    -100, cross_entropy's ignore index, where ``ignore``)."""
    target = y.new_zeros(y.shape)
    for channel, names in enumerate(channels):
        for name in names:
            target[y == CLASS_CODES[name]] = channel
    if ignore is not None:
        target[ignore] = -100
    return target


def scores(pred, ref, codes=(1, 2, 3, 4)):
    """{code: (IoU, F1)} over the cells with a label (NODATA cells left out)."""
    valid = ref != NODATA
    pred, ref = pred[valid], ref[valid]
    out = {}
    for c in codes:
        tp = np.sum((pred == c) & (ref == c))
        fp = np.sum((pred == c) & (ref != c))
        fn = np.sum((pred != c) & (ref == c))
        out[c] = (tp / max(tp + fp + fn, 1), 2 * tp / max(2 * tp + fp + fn, 1))
    return out


def changes_seen_in_part(flags, seen):
    """(n, H, W) bool: the cells of the connected changed regions (street2gis_data.CHANGED, 8-neighbours)
    of which the tile's street view saw at least one cell."""
    from scipy import ndimage
    from .street2gis_data import CHANGED
    out = np.zeros(flags.shape, bool)
    for j in range(len(flags)):
        regions, n = ndimage.label((flags[j] & CHANGED) > 0, structure=np.ones((3, 3), bool))
        if n:
            hit = np.zeros(n + 1, bool)
            hit[np.unique(regions[seen[j] & (regions > 0)])] = True
            hit[0] = False
            out[j] = hit[regions]
    return out


def validation_set(sat, street, labels, seed=7):
    """(satellite, street, classes, satellite hidden where the street view reaches, hidden cells):
    the hidden copy asks whether the street branch works."""
    vrng = np.random.default_rng(seed)
    hid = [hide_where_seen(v, st[5] > 0, vrng) for v, st in zip(sat, street)]
    return sat, street, labels, np.stack([h[0] for h in hid]), np.stack([h[1] for h in hid]) & (street[:, 5] > 0)


def train_cross_view(model, feats, train, val, *, rng, budget_s, max_steps, log_every, curve, max_lr=3e-3,
                     batch=8, freeze_norm=False, device="cpu", progress=None, sample_p=None):
    """The training loop of the cross-view and feature models, shared by ``make train``
    (simulated worlds, from scratch) and fine-tuning (a user's tiles, from a model).
    ``train``: (satellite u8, street f16, classes u8 with NODATA = no label, elevation m);
    ``val``: validation_set(...). ``freeze_norm`` keeps BatchNorm statistics fixed.
    ``progress(fraction, step)`` is called each step (it may raise Cancelled).
    ``sample_p``: the probability of drawing each training tile (None: uniform);
    ``val[6]``, when given, marks the validation tiles whose hidden-orthophoto accuracy is also logged
    on its own (``val_grid_hidden_accuracy``).
    Returns the number of steps run."""
    import torch
    import torch.nn.functional as F
    from .onnx_weights import freeze_norms
    sat, street, lab, dsm = train[:4]
    flags = train[4] if len(train) > 4 else None
    vsat, vstreet, vlab, vsat_hidden, vhidden = val[:5]
    vflags = val[5] if len(val) > 5 else None
    vgrid = val[6] if len(val) > 6 else None
    mean = torch.tensor(SAT_MEAN)[None, :, None, None]
    std = torch.tensor(SAT_STD)[None, :, None, None]

    def prep_sat(a):
        return ((torch.from_numpy(a.astype(np.float32)) / 255 - mean) / std).to(device)

    params = list(model.parameters()) + list(feats.parameters())
    opt = torch.optim.Adam(params, lr=2e-3)
    sched = WallClockSchedule(opt, max_lr, budget_s, max_steps)
    weights = torch.tensor([2.0, 1.0, 1.5, 1.0, 1.0, 2.0]).to(device)   # loss weight by class code
    running = []
    step = 0
    while not sched.done():
        step += 1
        model.train()
        feats.train()
        if freeze_norm:
            freeze_norms(model)
            freeze_norms(feats)
        idx = rng.integers(0, len(sat), batch) if sample_p is None else rng.choice(len(sat), batch, p=sample_p)
        sb = sat[idx].copy()
        drop_np = rng.random(batch) < STREET_DROPOUT
        pixel_w = np.ones((batch, CROP, CROP), np.float32)
        seen_np = street[idx, 5] > 0
        if flags is not None:
            from .street2gis_data import CANOPY_SIDEWALK, CHANGED, UNDER_CAR
            fl = flags[idx]
            pixel_w[((fl & CHANGED) > 0) & ~seen_np] = 0.0
            pixel_w[changes_seen_in_part(fl, seen_np) & ~seen_np] = CHANGED_PART_WEIGHT
            pixel_w[((fl & UNDER_CAR) > 0) & seen_np] = UNDER_CAR_WEIGHT
            pixel_w[((fl & CANOPY_SIDEWALK) > 0) & seen_np] = CANOPY_WEIGHT
            pixel_w[((fl & CHANGED) > 0) & seen_np] = CHANGED_WEIGHT
            pixel_w[drop_np] = np.where(((fl[drop_np] & CHANGED) > 0), 0.0, 1.0)
        for j in range(batch):
            u = rng.random()
            if flags is not None and u > 1.0 - STREET_ONLY and not drop_np[j]:
                # street-only auxiliary: no orthophoto at all, the seen cells alone are scored
                sb[j] = 128
                pixel_w[j] = np.where(seen_np[j], np.maximum(pixel_w[j], 1.0), 0.0)
            elif u < HIDE_SEEN and not drop_np[j]:
                # the street view alone must say what lies under this cloud
                sb[j], hidden = hide_where_seen(sb[j], street[idx[j], 5] > 0, rng)
                pixel_w[j][hidden & seen_np[j]] = np.maximum(pixel_w[j][hidden & seen_np[j]], HIDDEN_WEIGHT)
            elif u < HIDE_SEEN + OCCLUSION:
                sb[j] = occlude(sb[j], rng)
        unlabelled = lab[idx] == NODATA
        pixel_w[unlabelled] = 0.0
        s, st = prep_sat(sb), torch.from_numpy(street[idx].astype(np.float32)).to(device)
        y = torch.from_numpy(np.where(unlabelled, 0, lab[idx]).astype(np.int64)).to(device)
        e = torch.from_numpy(dsm[idx] / ELEV_SCALE)[:, None].to(device)
        drop = torch.from_numpy(drop_np.astype(np.float32))[:, None, None, None].to(device)
        st = st * (1 - drop)
        pw = torch.from_numpy(pixel_w).to(device)
        ignore = torch.from_numpy(unlabelled).to(device)
        # random 90-degree rotation and flip of the whole tile (top-down: valid)
        r = int(rng.integers(4))
        s, st, y, e, pw, ignore = (torch.rot90(t, r, (-2, -1)) for t in (s, st, y, e, pw, ignore))
        if rng.random() < 0.5:
            s, st, y, e, pw, ignore = (t.flip(-1) for t in (s, st, y, e, pw, ignore))
        s = s * float(rng.uniform(0.85, 1.15)) + float(rng.uniform(-0.2, 0.2))
        logits, elev = model(s, st)
        ce = F.cross_entropy(logits, y, weight=weights, reduction="none")
        loss_cls = (ce * pw).sum() / (weights[y] * pw).sum().clamp_min(1e-6)
        loss_elev = (elev - e).abs().mean()
        probs = torch.softmax(logits, 1).detach()
        rs, bv = feats(s, probs, elev.detach())
        loss_f = F.cross_entropy(rs, group_target(y, FEATURE_GROUPS["road_sidewalk"], ignore)) + \
            F.cross_entropy(bv, group_target(y, FEATURE_GROUPS["building_vegetation"], ignore))
        loss = loss_cls + loss_elev + 0.5 * loss_f
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        running.append((loss_cls.item(), loss_elev.item(), loss_f.item()))
        if progress is not None:
            progress(sched.fraction(), step)
        if step % log_every == 0 or sched.done():
            model.eval()

            def predict(sats):
                with torch.no_grad():
                    return np.concatenate([model(prep_sat(sats[i:i + 16]), torch.from_numpy(
                        vstreet[i:i + 16].astype(np.float32)).to(device))[0].argmax(1).cpu().numpy()
                        for i in range(0, len(sats), 16)])
            pred = predict(vsat)
            sc = scores(pred, vlab)
            seen = vhidden & (vlab != NODATA)
            right = predict(vsat_hidden) == vlab
            hidden_acc = float(right[seen].mean()) if seen.any() else float("nan")
            run = np.mean(running, axis=0)
            extra = {}
            if vgrid is not None:
                gseen = seen & vgrid[:, None, None]
                extra["val_grid_hidden_accuracy"] = float(right[gseen].mean()) if gseen.any() else float("nan")
            if vflags is not None:
                from .street2gis_data import CHANGED
                ch = ((vflags & CHANGED) > 0) & (vstreet[:, 5] > 0)
                extra["val_changed_seen_macro_f1"] = np.mean([v[1] for v in scores(np.where(ch, pred, NODATA),
                                                                                    np.where(ch, vlab, NODATA)).values()])
            curve.add(step, train_ce=run[0], train_elev_l1=run[1], train_features_ce=run[2],
                      val_macro_f1=np.mean([v[1] for v in sc.values()]),
                      val_iou_sidewalk=sc[2][0], val_hidden_accuracy=hidden_acc, **extra)
            running = []
    return step


def mix_street(mix, depth_model):
    """The street channels of the mix's tiles (street2gis_data.mix_samples): each frame's depth from
    ``depth_model`` (the one inference uses), projected into its tile."""
    scale = 128 / FRAME.width
    k = (FRAME.fx * scale, FRAME.fy * scale, (128 - 1) / 2.0, (128 - 1) / 2.0)
    rgb = mix["rgb"]
    depth = np.concatenate([np.exp(depth_model.run({"image": rgb[i:i + 64]}, batch_size=16)["log_depth"][:, 0])
                            for i in range(0, len(rgb), 64)])
    c = mix["sat"].shape[-1]
    return np.stack([splat(rgb[i], depth[i], k, x, y, CAMERA_HEIGHT, h, gx0, gy0, CELL, (c, c)).astype(np.float16)
                     for i, (x, y, h, gx0, gy0) in enumerate(mix["poses"])])


def stack_validation(vmix, vstreet, vgrid):
    """The mix stage's validation: the mix's validation worlds then the grid city's (validation_set, flags,
    which tiles are the grid city's)."""
    vs = [np.concatenate([a, b]) for a, b in zip((vmix["sat"], vstreet, vmix["labels"]), vgrid[:3])]
    return validation_set(*vs) + (np.concatenate([vmix["flags"], vgrid[4]]), np.arange(len(vs[0])) >= len(vstreet))


def validation_figures(cross_view_path, val):
    """An exported cross-view model on the mix stage's validation: macro F1 on the mix's tiles and on the
    grid city's, and the accuracy over the grid tiles' cells hidden where the street view reached."""
    from ..algorithms.onnx_runner import OnnxModel
    vsat, vstreet, vlab, vsat_hidden, vhidden, _, vgrid = val
    m = OnnxModel(cross_view_path, task="cross_view_segmentation", threads=1)

    def pred(s):
        return m.run({"satellite": s, "street": vstreet.astype(np.float32)}, batch_size=8)["class_logits"].argmax(1)
    p, right = pred(vsat), pred(vsat_hidden) == vlab
    seen = vhidden & (vlab != NODATA) & vgrid[:, None, None]
    return {"mix_macro_f1": float(np.mean([v[1] for v in scores(p[~vgrid], vlab[~vgrid]).values()])),
            "grid_macro_f1": float(np.mean([v[1] for v in scores(p[vgrid], vlab[vgrid]).values()])),
            "grid_hidden_accuracy": float(right[seen].mean())}


def choose_blend(trained_dir, anchor_dir, val, output_dir, info, log=print):
    """The mix stage's result blended with the grid-city models it must not forget (blend_models), with the
    largest share of the new weights in BLEND_ALPHAS that keeps, on the validation worlds, the grid city's
    macro F1 within GRID_F1_TOLERANCE and its hidden-orthophoto accuracy within GRID_HIDDEN_TOLERANCE of the
    anchor's. Exported into ``output_dir``; returns (alpha, the chosen figures, the anchor's figures)."""
    import tempfile
    ref = validation_figures(Path(anchor_dir) / "cross_view.onnx", val)
    log(f"blend anchor {anchor_dir}: {ref}")
    with tempfile.TemporaryDirectory(prefix="s2g-blend-") as tmp:
        for alpha in BLEND_ALPHAS:
            d = Path(tmp) / f"a{alpha:g}"
            blend_models(trained_dir, anchor_dir, alpha, d, f"{info}; blended {alpha:g} with the grid-city models")
            fig = validation_figures(d / "cross_view.onnx", val)
            log(f"blend alpha {alpha:g}: {fig}")
            if fig["grid_macro_f1"] >= ref["grid_macro_f1"] - GRID_F1_TOLERANCE and \
                    fig["grid_hidden_accuracy"] >= ref["grid_hidden_accuracy"] - GRID_HIDDEN_TOLERANCE:
                _copy_models(d, output_dir)
                return alpha, fig, ref
    _copy_models(anchor_dir, output_dir)   # no blend keeps the grid city: the anchor stays
    return 0.0, ref, ref


def _copy_models(src, dst):
    import shutil
    Path(dst).mkdir(parents=True, exist_ok=True)
    for name in ("cross_view.onnx", "gis_features.onnx"):
        if (Path(src) / name).resolve() != (Path(dst) / name).resolve():
            shutil.copy(Path(src) / name, Path(dst) / f".{name}.tmp")
            (Path(dst) / f".{name}.tmp").replace(Path(dst) / name)


def grid_replay(depth_path, depth_model, quick=False):
    """Issue 5's grid-city samples for the mix stage: (train, val) as make_samples' arrays plus flags (zeros:
    nothing changed), train from GRID_REPLAY_SEEDS, val from VAL_SEEDS. Cached in .build/street2gis_mix/
    under the depth model's digest (the street channels are made with its depth)."""
    import hashlib
    from .street2gis_data import cache_dir
    digest = hashlib.sha1(Path(depth_path).read_bytes()).hexdigest()[:10]
    seeds, per = (GRID_REPLAY_SEEDS[:1], 4) if quick else (GRID_REPLAY_SEEDS, GRID_REPLAY_PER_SEASON)
    seasons = ("summer",) if quick else ("summer", "winter")
    out = []
    for name, ss, n in (("train", seeds, per), ("val", VAL_SEEDS, 4 if quick else 12)):
        path = cache_dir() / f"grid-replay-{name}-s{ss[0]}-{ss[-1]}-n{n}-{'+'.join(seasons)}-{digest}.npz"
        if path.is_file():
            z = np.load(path)
            arrays = tuple(z[k] for k in ("sat", "street", "labels", "dsm"))
        else:
            t = time.time()
            arrays = make_samples(ss, n, depth_model, np.random.default_rng([ss[0], n, 13]), seasons)
            np.savez(path, **dict(zip(("sat", "street", "labels", "dsm"), arrays)))
            print(f"grid replay {path.name}: {len(arrays[0])} tiles in {time.time() - t:.0f} s", flush=True)
        out.append(arrays + (np.zeros(arrays[2].shape, np.uint8),))
    return out[0], out[1]


def load_models(cross_view_path, features_path):
    """(CrossView, FeatureNet) torch modules with the weights of the two ONNX models."""
    import torch
    from .onnx_weights import load_onnx_weights
    from .street2gis_nets import CrossView, FeatureNet
    x64 = torch.zeros(1, 3, 64, 64)
    model = load_onnx_weights(CrossView(), cross_view_path, [x64, torch.zeros(1, len(STREET_CHANNELS), 64, 64)])
    feats = load_onnx_weights(FeatureNet(), features_path, [x64, torch.zeros(1, len(CLASSES), 64, 64),
                                                            torch.zeros(1, 1, 64, 64)])
    return model, feats


def export_models(model, feats, output_dir, info):
    """Export both modules into ``output_dir`` with their contracts; returns the cross-view path."""
    import torch
    x64 = torch.zeros(1, 3, 64, 64)
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    out = export_onnx(model, example_inputs=[x64, torch.zeros(1, len(STREET_CHANNELS), 64, 64)],
                      path=Path(output_dir) / "cross_view.onnx", contract=cross_view_contract(info), dynamic_hw=True)
    export_onnx(feats, example_inputs=[x64, torch.zeros(1, len(CLASSES), 64, 64), torch.zeros(1, 1, 64, 64)],
                path=Path(output_dir) / "gis_features.onnx", contract=features_contract(info), dynamic_hw=True)
    return out


def blend_models(new_dir, anchor_dir, alpha, output_dir, info):
    """Weight-space blend of two model sets of the same lineage (WiSE-FT: Wortsman et al. 2022):
    alpha * new + (1 - alpha) * anchor for every weight of the cross-view and feature models (both
    read back from ONNX, BatchNorm folded), exported into ``output_dir``."""
    import torch
    new = load_models(Path(new_dir) / "cross_view.onnx", Path(new_dir) / "gis_features.onnx")
    anchor = load_models(Path(anchor_dir) / "cross_view.onnx", Path(anchor_dir) / "gis_features.onnx")
    with torch.no_grad():
        for a, b in zip(new, anchor):
            sb = b.state_dict()
            a.load_state_dict({k: (alpha * v + (1 - alpha) * sb[k]) if v.is_floating_point() else v
                               for k, v in a.state_dict().items()})
    return export_models(*new, output_dir, info)


def base_models(output_dir):
    """(cross_view, gis_features) ONNX this training continues from: ``output_dir``'s or the shipped
    ones (the grid-city models of issue 5), or None."""
    for d in (Path(output_dir), Path(__file__).resolve().parent):
        if (d / "cross_view.onnx").is_file() and (d / "gis_features.onnx").is_file():
            return d / "cross_view.onnx", d / "gis_features.onnx"
    return None


def grid_stage(rng, depth_model, quick):
    """Issue 5's recipe from scratch on the grid city (seeds 1100-1111): the starting point of the mix."""
    from .street2gis_nets import CrossView, FeatureNet
    seeds = TRAIN_SEEDS[:1] if quick else TRAIN_SEEDS
    train = make_samples(seeds, 4 if quick else 60, depth_model, rng, ("summer",) if quick else ("summer", "winter"))
    vsat, vstreet, vlab, _ = make_samples(VAL_SEEDS, 4 if quick else 40, depth_model, rng,
                                          ("winter",) if quick else ("summer", "winter"))
    model, feats = CrossView(), FeatureNet()
    train_cross_view(model, feats, train, validation_set(vsat, vstreet, vlab), rng=rng,
                     budget_s=10 if quick else BUDGET_S, max_steps=20 if quick else 5000,
                     log_every=10 if quick else 200, curve=Curve("cross_view_grid"), batch=8)
    return model, feats


def main(output_dir: Path, quick: bool = False) -> Path:
    """Two stages: the grid-city models (the shipped ones, or issue 5's recipe when there are none), then
    the mix of issue 13 (street2gis_data.mix_training_worlds) from them: orthophotos of the old epoch
    against the ride's truth, traffic, camera effects, the special cells weighted, with issue 5's grid tiles
    replayed (grid_replay); the result is blended with the shipped grid-city models (choose_blend)."""
    torch = torch_single_thread(1)
    from ..algorithms.onnx_runner import OnnxModel
    from .street2gis_data import MIX_VAL, mix_dataset, mix_training_worlds, mix_world_names
    from .train_street_depth import QUICK_MIX
    rng = np.random.default_rng(1)
    depth_path = Path(output_dir) / "street_depth.onnx"
    if not depth_path.is_file():
        depth_path = Path(__file__).resolve().parent / "street_depth.onnx"
    depth_model = OnnxModel(depth_path, task="street_depth", threads=1)
    t0 = time.time()
    base = base_models(output_dir)
    if base is not None:
        model, feats = load_models(*base)
    else:
        model, feats = grid_stage(rng, depth_model, quick)
    specs = QUICK_MIX if quick else mix_training_worlds()
    kw = {"per_season": 4, "seasons": ("summer",)} if quick else {}
    mix = mix_dataset(specs, **kw)
    vmix = mix_dataset(QUICK_MIX if quick else MIX_VAL, per_season=4 if quick else 12,
                       **({"seasons": ("summer",)} if quick else {}))
    street, vstreet = mix_street(mix, depth_model), mix_street(vmix, depth_model)
    grid, vgrid = grid_replay(depth_path, depth_model, quick)
    n_mix, n_grid = len(street), len(grid[0])
    train = tuple(np.concatenate([a, b]) for a, b in zip((mix["sat"], street, mix["labels"], mix["dsm"],
                                                          mix["flags"]), grid))
    p = np.concatenate([np.full(n_mix, (1 - GRID_REPLAY_SHARE) / n_mix), np.full(n_grid, GRID_REPLAY_SHARE / n_grid)])
    val = stack_validation(vmix, vstreet, vgrid)
    print(f"data: {n_mix} mix + {n_grid} grid-replay train, {len(val[0])} val tiles in {time.time() - t0:.0f} s",
          flush=True)
    batch = 8
    curve = Curve("cross_view")
    budget = 10 if quick else float(os.environ.get("STREET2GIS_CV_BUDGET_S", MIX_BUDGET_S))
    step = train_cross_view(model, feats, train, val,
                            rng=rng, budget_s=budget, max_steps=20 if quick else 50000,
                            log_every=10 if quick else 200, curve=curve, batch=batch, max_lr=MIX_LR,
                            # weights read back from ONNX carry their BatchNorm folded into the convolutions
                            freeze_norm=base is not None, sample_p=p)
    curve.save(quick)
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    names = mix_world_names(specs)
    info = (f"simulated world seeds 1100-1111 (grid city, issue 5: "
            f"{'continued from ' + base[0].name if base is not None else 'trained first'}), then the mix of "
            f"{len(specs)} worlds seeds >= 1000 ({', '.join(names)}): orthophoto of the old epoch "
            f"(ORTHOPHOTO_CHANGES 0-30 %) against the ride's truth, traffic, camera effects, summer+winter, "
            f"{n_mix} tiles, with {n_grid} grid-city tiles of seeds {GRID_REPLAY_SEEDS[0]}-{GRID_REPLAY_SEEDS[-1]} "
            f"replayed ({GRID_REPLAY_SHARE:.0%} of each batch); tiles of {CROP}x{CROP} cells at {CELL} m, street frames 90deg with street_depth.onnx "
            f"depth; {step} steps Adam batch {batch}, street dropout {STREET_DROPOUT}, orthophoto occlusion "
            f"{OCCLUSION}, hidden where the street view reaches {HIDE_SEEN} (x{HIDDEN_WEIGHT:g}), street-only "
            f"{STREET_ONLY}; seen cells weighted: changed x{CHANGED_WEIGHT:g} (the unseen rest of a change seen in part "
            f"x{CHANGED_PART_WEIGHT:g}), sidewalk under canopy "
            f"x{CANOPY_WEIGHT:g}, under parked cars x{UNDER_CAR_WEIGHT:g}; val macro F1 "
            f"{curve.rows[-1]['val_macro_f1']:.3f}")
    anchor = Path(__file__).resolve().parent
    if not (anchor / "cross_view.onnx").is_file():
        return export_models(model, feats, output_dir, info)
    import tempfile
    with tempfile.TemporaryDirectory(prefix="s2g-trained-") as tmp:
        export_models(model, feats, tmp, info)
        alpha, fig, ref = choose_blend(tmp, anchor, val, output_dir, info)
    print(f"blend with the grid-city models: alpha {alpha:g}, {fig} (anchor {ref})", flush=True)
    return Path(output_dir) / "cross_view.onnx"
