"""Landmarks seen in a street image, from the landmark segmentation model's
class map, and the mask mAP50 used to evaluate that model."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

MIN_PIXELS = 12     # a landmark instance smaller than this (at 128 px) is ignored


def instances(class_map, prob=None, min_pixels=MIN_PIXELS):
    """Predicted instances of a class map: per class, its connected regions
    (8-connected) of at least ``min_pixels``. Returns [(class, mask, score)];
    score = mean class probability over the mask (1.0 without ``prob``)."""
    out = []
    for c in np.unique(class_map):
        if c == 0:
            continue
        lab, n = ndimage.label(class_map == c, structure=np.ones((3, 3)))
        for i in range(1, n + 1):
            m = lab == i
            if m.sum() < min_pixels:
                continue
            score = float(prob[c][m].mean()) if prob is not None else 1.0
            out.append((int(c), m, score))
    return out


def landmarks_seen(class_map, min_pixels=MIN_PIXELS):
    """Sorted landmark classes with at least one instance in a class map."""
    counts = np.bincount(class_map.ravel(), minlength=256)
    return sorted(int(c) for c in np.nonzero(counts >= min_pixels)[0] if c != 0)


def _average_precision(scores, matched, n_gt):
    """All-point interpolated AP (VOC 2010+/COCO style, no 101-point sampling)."""
    if n_gt == 0:
        return float("nan")
    if not scores:
        return 0.0
    order = np.argsort(-np.asarray(scores))
    tp = np.asarray(matched, float)[order]
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1e-9)
    mrec = np.concatenate([[0], recall, [1]])
    mpre = np.concatenate([[0], precision, [0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def mask_map50(predictions, truths, iou_threshold=0.5, min_pixels=MIN_PIXELS):
    """Mask mAP at IoU >= 0.5, per landmark class then averaged over the
    classes that occur in the truth.

    predictions: per image a list [(class, mask, score)] (see ``instances``);
    truths: per image a class map (0 none); each class in an image is one
    landmark (one instance, however many pieces occlusion cuts it into);
    truth instances under ``min_pixels`` are ignored (neither counted nor
    penalised). A prediction matches the unmatched truth of its class with the
    highest IoU >= threshold, predictions taken in descending score order
    within an image. Returns (mAP, {class: AP}, precision, recall)."""
    per_class = {}
    for pred, truth in zip(predictions, truths):
        gts = {int(c): truth == c for c in np.unique(truth) if c != 0}
        ignore = {c for c, m in gts.items() if m.sum() < min_pixels}
        for c in gts:
            if c not in ignore:
                per_class.setdefault(c, {"scores": [], "tp": [], "n_gt": 0})["n_gt"] += 1
        used = set()
        for c, m, score in sorted(pred, key=lambda p: -p[2]):
            if c in ignore:
                continue
            entry = per_class.setdefault(c, {"scores": [], "tp": [], "n_gt": 0})
            hit = False
            if c in gts and c not in used:
                g = gts[c]
                iou = np.logical_and(m, g).sum() / max(np.logical_or(m, g).sum(), 1)
                if iou >= iou_threshold:
                    hit = True
                    used.add(c)
            entry["scores"].append(score)
            entry["tp"].append(hit)
    aps = {c: _average_precision(e["scores"], e["tp"], e["n_gt"]) for c, e in per_class.items()}
    valid = {c: a for c, a in aps.items() if not np.isnan(a)}
    n_gt = sum(e["n_gt"] for e in per_class.values())
    n_tp = sum(sum(e["tp"]) for e in per_class.values())
    n_pred = sum(len(e["tp"]) for e in per_class.values())
    m = float(np.mean(list(valid.values()))) if valid else float("nan")
    return m, valid, n_tp / max(n_pred, 1), n_tp / max(n_gt, 1)
