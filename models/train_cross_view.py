"""Train the cross-view segmentation model (CrossMLP1's role) and the feature
models (CrossMLP2/3's role) together, and export models/cross_view.onnx and
models/gis_features.onnx.

Samples: for a pose on a sidewalk loop of a simulated world (seeds >= 1000),
a 112 x 112 tile of 0.5 m cells around the camera: the orthophoto (satellite
RGB), the street frame projected into the tile with the *monocular depth
model's* depth (models/street_depth.onnx, so training sees the depth errors
inference will see), the class raster and the DSM as targets. One torch
thread."""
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
        for season in seasons:
            world, albedo = world_bundle(seed, season)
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


def validation_set(sat, street, labels, seed=7):
    """(satellite, street, classes, satellite hidden where the street view reaches, hidden cells):
    the hidden copy asks whether the street branch works."""
    vrng = np.random.default_rng(seed)
    hid = [hide_where_seen(v, st[5] > 0, vrng) for v, st in zip(sat, street)]
    return sat, street, labels, np.stack([h[0] for h in hid]), np.stack([h[1] for h in hid]) & (street[:, 5] > 0)


def train_cross_view(model, feats, train, val, *, rng, budget_s, max_steps, log_every, curve, max_lr=3e-3,
                     batch=8, freeze_norm=False, device="cpu", progress=None):
    """The training loop of the cross-view and feature models, shared by ``make train``
    (simulated worlds, from scratch) and fine-tuning (a user's tiles, from a model).
    ``train``: (satellite u8, street f16, classes u8 with NODATA = no label, elevation m);
    ``val``: validation_set(...). ``freeze_norm`` keeps BatchNorm statistics fixed.
    ``progress(fraction, step)`` is called each step (it may raise Cancelled).
    Returns the number of steps run."""
    import torch
    import torch.nn.functional as F
    from .onnx_weights import freeze_norms
    sat, street, lab, dsm = train
    vsat, vstreet, vlab, vsat_hidden, vhidden = val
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
        idx = rng.integers(0, len(sat), batch)
        sb = sat[idx].copy()
        drop_np = rng.random(batch) < STREET_DROPOUT
        pixel_w = np.ones((batch, CROP, CROP), np.float32)
        for j in range(batch):
            u = rng.random()
            if u < HIDE_SEEN and not drop_np[j]:
                # the street view alone must say what lies under this cloud
                sb[j], hidden = hide_where_seen(sb[j], street[idx[j], 5] > 0, rng)
                pixel_w[j][hidden & (street[idx[j], 5] > 0)] = HIDDEN_WEIGHT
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
            hidden_acc = float((predict(vsat_hidden)[seen] == vlab[seen]).mean()) if seen.any() else float("nan")
            run = np.mean(running, axis=0)
            curve.add(step, train_ce=run[0], train_elev_l1=run[1], train_features_ce=run[2],
                      val_macro_f1=np.mean([v[1] for v in sc.values()]),
                      val_iou_sidewalk=sc[2][0], val_hidden_accuracy=hidden_acc)
            running = []
    return step


def main(output_dir: Path, quick: bool = False) -> Path:
    torch = torch_single_thread(1)
    from ..algorithms.onnx_runner import OnnxModel
    from .street2gis_nets import CrossView, FeatureNet
    rng = np.random.default_rng(1)
    depth_path = Path(output_dir) / "street_depth.onnx"
    if not depth_path.is_file():
        depth_path = Path(__file__).resolve().parent / "street_depth.onnx"
    depth_model = OnnxModel(depth_path, task="street_depth", threads=1)
    t0 = time.time()
    seeds = TRAIN_SEEDS[:1] if quick else TRAIN_SEEDS
    sat, street, lab, dsm = make_samples(seeds, 4 if quick else 60, depth_model, rng, ("summer",) if quick else ("summer", "winter"))
    vsat, vstreet, vlab, vdsm = make_samples(VAL_SEEDS, 4 if quick else 40, depth_model, rng, ("winter",) if quick else ("summer", "winter"))
    print(f"data: {len(sat)} train, {len(vsat)} val tiles in {time.time() - t0:.0f} s", flush=True)
    model, feats = CrossView(), FeatureNet()
    batch = 8
    curve = Curve("cross_view")
    step = train_cross_view(model, feats, (sat, street, lab, dsm), validation_set(vsat, vstreet, vlab), rng=rng,
                            budget_s=10 if quick else BUDGET_S, max_steps=20 if quick else 5000,
                            log_every=10 if quick else 200, curve=curve, batch=batch)
    curve.save(quick)
    Path(output_dir).mkdir(parents=True, exist_ok=True)
    info = (f"simulated world seeds {seeds.start}-{seeds.stop - 1}, summer+winter, {len(sat)} tiles of "
            f"{CROP}x{CROP} cells at {CELL} m, street frames 90deg with street_depth.onnx depth; "
            f"{step} steps Adam batch {batch}, street dropout {STREET_DROPOUT}, orthophoto occlusion {OCCLUSION}, "
            f"orthophoto hidden where the street view reaches {HIDE_SEEN} (loss x{HIDDEN_WEIGHT:g}); "
            f"val macro F1 {curve.rows[-1]['val_macro_f1']:.3f} (seed {VAL_SEEDS[0]})")
    x = torch.zeros(1, 3, 64, 64)
    out = export_onnx(model, example_inputs=[x, torch.zeros(1, len(STREET_CHANNELS), 64, 64)],
                      path=Path(output_dir) / "cross_view.onnx", contract=cross_view_contract(info), dynamic_hw=True)
    export_onnx(feats, example_inputs=[x, torch.zeros(1, len(CLASSES), 64, 64), torch.zeros(1, 1, 64, 64)],
                path=Path(output_dir) / "gis_features.onnx", contract=features_contract(info), dynamic_hw=True)
    return out
