"""Train the street2sat generator (pix2pix: U-Net + PatchGAN, adversarial +
100 * L1) on simulated worlds and export it to ONNX with its contract.
``make train`` (scripts/train.py) calls ``main``; ``--quick`` is a smoke test."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ..algorithms.model_contract import ModelContract
from ..algorithms.street2sat.views import STREET_PX, VIEW_AHEAD_M, VIEW_PX, VIEW_SIDE_M
from .export import export_onnx
from .street2gis_train_common import print_flushed

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".build" / "cache"
NAME = "street2sat_generator.onnx"
SEEDS = list(range(1000, 1024))     # training worlds (>= 1000); the last two validate
FRAMES_PER_WORLD = 120              # per season
VAL_WORLDS = 2


def _batches(n, size, rng):
    order = rng.permutation(n)
    for i in range(0, n - size + 1, size):
        yield order[i:i + size]


def to_tensor(street, sat, idx, rng, torch, augment=True):
    s = street[idx].astype(np.float32) / 127.5 - 1.0
    t = sat[idx].astype(np.float32) / 127.5 - 1.0
    if augment:
        flip = rng.random(len(idx)) < 0.5   # mirror image and view together (same geometry)
        s[flip] = s[flip][:, :, ::-1]
        t[flip] = t[flip][:, :, ::-1]
        gain = rng.uniform(0.85, 1.15, (len(idx), 1, 1, 1)).astype(np.float32)
        s = np.clip((s + 1) * gain - 1, -1, 1)
    return (torch.from_numpy(np.ascontiguousarray(s.transpose(0, 3, 1, 2))),
            torch.from_numpy(np.ascontiguousarray(t.transpose(0, 3, 1, 2))))


def generator_contract(info):
    return ModelContract(
        task="street_to_satellite",
        inputs=[{"name": "street", "shape": [-1, 3, STREET_PX, STREET_PX], "channels": ["R", "G", "B"],
                 "normalisation": {"scale": 1 / 255, "mean": [0.5] * 3, "std": [0.5] * 3}}],
        outputs=[{"name": "satellite", "shape": [-1, 3, VIEW_PX, VIEW_PX],
                  "meaning": "heading-aligned satellite view (forward = up) of the ground square ahead "
                             "of the camera, RGB in [-1, 1] (tanh): rgb = (x + 1) * 127.5",
                  "view": {"side_m": VIEW_SIDE_M, "ahead_m": VIEW_AHEAD_M, "px": VIEW_PX,
                           "orientation": "heading"}}],
        training_data=info, version="1")


def training_setup(quick, seed, minutes_env, default_minutes, default_threads=1):
    """What both street2sat trainers share: threads, seeds, the wall-clock budget
    and the cached pairs split into training and validation worlds. Returns
    (torch, rng, seeds, budget_s, train, val); train/val are (street, satellite,
    landmarks) tuples of arrays."""
    import torch
    from .street2sat_data import cached_pairs
    torch.set_num_threads(int(os.environ.get("STREET2SAT_THREADS", str(default_threads))))
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    seeds, frames = (SEEDS[:2], 8) if quick else (SEEDS, FRAMES_PER_WORLD)
    budget = 12.0 if quick else 60.0 * float(os.environ.get(minutes_env, str(default_minutes)))
    arrays = cached_pairs(CACHE, seeds, frames)
    n_val = (len(arrays[0]) * (1 if quick else VAL_WORLDS)) // len(seeds)
    train = tuple(a[:-n_val] for a in arrays)
    val = tuple(a[-n_val:] for a in arrays)
    return torch, rng, seeds, budget, train, val


def train_generator(gen, disc, train, val, *, rng, torch, budget, started_at=None, batch=8, lam=100.0,
                    freeze_norm=False, device="cpu", progress=None, log=print_flushed):
    """The pix2pix loop of the generator, shared by ``make train`` (simulated pairs, from
    scratch) and fine-tuning (a user's mapped rides, from a model): ``train``/``val`` are
    (street u8 (n, 128, 128, 3), satellite u8 (n, 64, 64, 3)); ``budget`` in seconds from
    ``started_at`` (a time.time(); default now); each round's row goes to ``log``.
    Returns the curve rows (one per round)."""
    from .onnx_weights import freeze_norms
    tr_s, tr_t = train
    va_s, va_t = val
    opt_g = torch.optim.Adam(gen.parameters(), lr=2e-4, betas=(0.5, 0.999))
    opt_d = torch.optim.Adam(disc.parameters(), lr=2e-4, betas=(0.5, 0.999))
    bce = torch.nn.BCEWithLogitsLoss()
    curves = []
    start = time.time() if started_at is None else started_at
    epoch = 0
    done = False
    last_log, log_every = time.time(), (budget / 15.0)   # a curve point every 1/15 of the budget
    while not done:
        epoch += 1   # a round: one epoch or 1/15 of the time budget, whichever ends first
        gen.train(); disc.train()
        if freeze_norm:
            freeze_norms(gen)
        sums = np.zeros(3); count = 0
        for idx in _batches(len(tr_s), min(batch, len(tr_s)), rng):
            elapsed = time.time() - start
            if elapsed > budget:
                done = True
                break
            if progress is not None:
                progress(elapsed / budget, epoch)
            # thesis schedule, in time: constant for the first half, then linear decay to 0
            lr = 2e-4 * min(1.0, 2.0 * (1.0 - elapsed / budget))
            for o in (opt_g, opt_d):
                for g in o.param_groups:
                    g["lr"] = lr
            x, y = (t.to(device) for t in to_tensor(tr_s, tr_t, idx, rng, torch))
            fake = gen(x)
            d_real, d_fake = disc(x, y), disc(x, fake.detach())
            loss_d = 0.5 * (bce(d_real, torch.ones_like(d_real)) + bce(d_fake, torch.zeros_like(d_fake)))
            opt_d.zero_grad(); loss_d.backward(); opt_d.step()
            d_fake = disc(x, fake)
            adv = bce(d_fake, torch.ones_like(d_fake))
            l1 = (fake - y).abs().mean()
            loss_g = adv + lam * l1
            opt_g.zero_grad(); loss_g.backward(); opt_g.step()
            sums += [l1.item(), adv.item(), loss_d.item()]; count += 1
            if time.time() - last_log >= log_every:
                break
        last_log = time.time()
        row = {"round": epoch, "seconds": round(time.time() - start, 1), "pairs": count * batch,
               "train_l1": sums[0] / max(count, 1), "train_adv": sums[1] / max(count, 1),
               "train_d": sums[2] / max(count, 1), "val_l1": validation_l1(gen, va_s, va_t, rng, torch, device)}
        curves.append(row)
        log(f"   epoch {epoch}: {json.dumps(row)}")
    return curves


def validation_l1(gen, street, sat, rng, torch, device="cpu"):
    """Mean L1 (in [-1, 1] units) of the generator's views against the orthophoto's."""
    gen.eval()
    with torch.no_grad():
        vl = []
        for i in range(0, len(street), 64):
            x, y = to_tensor(street, sat, np.arange(i, min(i + 64, len(street))), rng, torch, augment=False)
            vl.append((gen(x.to(device)).cpu() - y).abs().mean().item() * len(x))
    return float(np.sum(vl) / len(street))


def main(output_dir: Path, quick: bool = False) -> Path:
    from .street2sat_nets import PatchDiscriminator, UNetGenerator
    torch, rng, seeds, budget, (tr_s, tr_t, _), (va_s, va_t, _) = training_setup(
        quick, 0, "STREET2SAT_GEN_MINUTES", 21)
    gen, disc = UNetGenerator(), PatchDiscriminator()
    batch = 8
    start = time.time()
    curves = train_generator(gen, disc, (tr_s, tr_t), (va_s, va_t), rng=rng, torch=torch, budget=budget,
                             started_at=start, batch=batch)
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    seen_pairs = sum(r["pairs"] for r in curves)
    info = (f"pix2pix on simulated worlds, seeds {seeds[0]}-{seeds[-1]} (both seasons, {len(tr_s)} train / "
            f"{len(va_s)} val pairs of 128 px street image -> 64 px heading-aligned orthophoto square), "
            f"{seen_pairs} pairs seen ({seen_pairs / len(tr_s):.1f} epochs), {time.time() - start:.0f} s on a shared CPU, val L1 {curves[-1]['val_l1']:.4f}")
    path = export_onnx(gen, example_inputs=[torch.zeros(1, 3, STREET_PX, STREET_PX)], path=output_dir / NAME,
                       contract=generator_contract(info))
    (output_dir / "street2sat_generator.curves.json").write_text(json.dumps(
        {"model": NAME, "training_data": info, "curves": curves}, indent=1))
    return path
