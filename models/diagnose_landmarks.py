"""Break a landmark model's mask mAP50 misses and false positives down, by the
landmark's pixel size (at MAP_PX = 128 px, whatever the model's input size): ``python -m street2gis.models.diagnose_landmarks
[cache.npz] [model.onnx]``. Truth instance = one class in one frame (>= MIN_PIXELS px).

Misses: ``missed`` (< 20 % of its pixels predicted as any landmark), ``wrong_class``
(mostly predicted, but mostly as another class), ``split`` (its own class covers >= 50 % of
it, yet no single region reaches IoU 0.5), ``poor_iou`` (otherwise). False positives:
``stray`` (overlaps no landmark), ``wrong_class`` (overlaps a landmark of another class),
``extra_piece`` (a further region of a landmark already matched or of its class),
``poor_iou``. Also oracles: the predicted foreground's regions given the true class
(what a perfect colour classifier would give), and (``oracles``) the true masks' own regions
(what the metric and instance extraction allow), the true masks given the net's class and the
net's regions given the true class. With a second stage beside the model
(``InstanceScorer.beside``) its mAP50 and breakdown too (misses still judged on the
net's argmax)."""
from __future__ import annotations

import json
import sys

import numpy as np
from scipy import ndimage

SIZE_BINS = [(12, 50), (50, 200), (200, 800), (800, 10 ** 9)]


def _bin(n):
    for lo, hi in SIZE_BINS:
        if lo <= n < hi:
            return f"{lo}-{hi if hi < 10 ** 9 else 'inf'}"
    return "tiny"


def diagnose(prob, truth, min_pixels=12, preds=None):
    """``preds``: per frame the instances to judge (default: the argmax's regions)."""
    from ..algorithms.street2sat.landmarks import instances
    miss = {}
    fp = {}
    tp_by = {}
    for f, (p, t) in enumerate(zip(prob, truth)):
        cmap = p.argmax(0)
        frame_preds = sorted(instances(cmap, p) if preds is None else preds[f], key=lambda q: -q[2])
        gts = {int(c): t == c for c in np.unique(t) if c != 0}
        used = {}
        for c, m, s in frame_preds:
            g = gts.get(c)
            if g is not None and c not in used:
                iou = (m & g).sum() / max((m | g).sum(), 1)
                if iou >= 0.5:
                    used[c] = True
                    continue
            # false positive
            ov = t[m]
            ov = ov[ov > 0]
            if ov.size == 0:
                kind = "stray"
            elif c not in gts or (ov != c).sum() > (ov == c).sum():
                kind = "wrong_class"
            elif c in used:
                kind = "extra_piece"
            else:
                kind = "extra_piece" if (m & g).sum() / max(m.sum(), 1) > 0.8 and (m.sum() < 0.5 * g.sum()) else "poor_iou"
            b = _bin(int(m.sum()))
            fp.setdefault(kind, {}).setdefault(b, 0)
            fp[kind][b] += 1
        for c, g in gts.items():
            n = int(g.sum())
            if n < min_pixels:
                continue
            b = _bin(n)
            if c in used:
                tp_by[b] = tp_by.get(b, 0) + 1
                continue
            pc = cmap[g]
            fg = (pc > 0).mean()
            if fg < 0.2:
                kind = "missed"
            elif (pc == c).mean() < 0.5 * fg:
                kind = "wrong_class"
            elif (pc == c).mean() >= 0.5:
                kind = "split" if ndimage.label(g & (cmap == c), structure=np.ones((3, 3)))[1] > 1 else "poor_iou"
            else:
                kind = "poor_iou"
            miss.setdefault(kind, {}).setdefault(b, 0)
            miss[kind][b] += 1
    return {"true_positives_by_size": tp_by, "misses": miss, "false_positives": fp}


def oracle_class(prob, truth):
    """mAP50 of the predicted foreground's regions labelled with the truth's majority class."""
    from ..algorithms.street2sat.landmarks import mask_map50
    preds = []
    for p, t in zip(prob, truth):
        fgm = p.argmax(0) > 0
        lab, n = ndimage.label(fgm, structure=np.ones((3, 3)))
        out = []
        for i in range(1, n + 1):
            m = lab == i
            if m.sum() < 12:
                continue
            v = t[m]
            c = int(np.bincount(v).argmax()) if (v > 0).any() else int(p[:, m].mean(1)[1:].argmax() + 1)
            if (v > 0).any():
                c = int(np.bincount(v[v > 0]).argmax())
            out.append((c, m, float(1 - p[0][m].mean())))
        preds.append(out)
    return mask_map50(preds, list(truth))


def oracles(prob, truth):
    """Where the mAP50 is lost: the metric on the true masks (their connected regions per
    class: what the instance extraction allows), the true masks given the net's class (its
    majority over the mask) and the net's regions given the true class."""
    from ..algorithms.street2sat.landmarks import instances, mask_map50
    true_regions = [instances(t) for t in truth]
    true_masks_net_class, net_regions_true_class = [], []
    for p, t in zip(prob, truth):
        cmap = p.argmax(0)
        out = []
        for c in np.unique(t):
            m = t == c
            if c == 0 or m.sum() < 12:
                continue
            v = cmap[m]
            v = v[v > 0]
            if v.size:
                out.append((int(np.bincount(v).argmax()), m, float(1 - p[0][m].mean())))
        true_masks_net_class.append(out)
        out = []
        for c, m, s in instances(cmap, p):
            v = t[m]
            v = v[v > 0]
            out.append((int(np.bincount(v).argmax()) if v.size else c, m, s))
        net_regions_true_class.append(out)
    return {name: dict(zip(("mask_map50", "precision", "recall"), np.round(np.array(mask_map50(preds, list(truth)))[[0, 2, 3]].astype(float), 3).tolist()))
            for name, preds in (("true_masks", true_regions), ("true_masks_net_class", true_masks_net_class),
                                ("net_regions_true_class", net_regions_true_class))}


def main(argv):
    from ..algorithms.street2sat.models import LandmarkModel
    from ..algorithms.street2sat.landmarks import MAP_PX, instances, mask_map50
    from .street2sat_data import masks_at
    # the validation worlds' render at 256 px: the model takes it at its own input size, judged at MAP_PX
    cache = argv[0] if argv else ".build/cache/street2sat_pairs_s1024-1025_n2_f30_distractors_px256.npz"
    d = np.load(cache)
    street, truth = d["street"], masks_at(d["landmarks"], MAP_PX)
    from ..algorithms.street2sat.landmarks import INSTANCE_FLIP
    model = LandmarkModel(argv[1] if len(argv) > 1 else None, flip=INSTANCE_FLIP)
    prob = model.probabilities(street)
    preds = [instances(p.argmax(0), p) for p in prob]
    m50, _, prec, rec = mask_map50(preds, list(truth))
    sizes = [int((t == c).sum()) for t in truth for c in np.unique(t) if c != 0]
    report = {"cache": cache, "frames": len(street), "mask_map50": m50, "precision": prec, "recall": rec,
              "truth_by_size": {b: sum(_bin(n) == b for n in sizes) for b in {_bin(n) for n in sizes}},
              **diagnose(prob, truth), "oracle_true_class_on_predicted_regions": oracle_class(prob, truth)[0],
              "oracles": oracles(prob, truth)}
    from ..algorithms.street2sat.landmarks import InstanceScorer
    scorer = InstanceScorer.beside(model.model.path)
    if scorer is not None:
        staged = [scorer(p) for p in prob]
        m, _, sp, sr = mask_map50(staged, list(truth))
        report["second_stage"] = {"mask_map50": m, "precision": sp, "recall": sr, **diagnose(prob, truth, preds=staged)}
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
