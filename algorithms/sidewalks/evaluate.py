"""Scoring sidewalk masks and polygons against a simulated world's truth.

Per frame (the thesis's three figures, METHOD.md §4), two classes
(walkable / not walkable):
- ``dice``: 2 TP / (2 TP + FP + FN) of the walkable class (1 when neither
  the truth nor the mask has a walkable pixel);
- ``fw_accuracy``: frequency-weighted accuracy, each class's IoU weighted by
  its share of the truth's pixels (Σ_c n_c / N · IoU_c, "frequency weighted IoU");
- ``mean_iou``: the mean of the two classes' IoU.
The pooled figures count every pixel of every frame of a sensor once.

A simulated session's truth (per-frame labels, the reference walkable
surfaces) comes from algorithms/simulation/sidewalk_truth.py, handed to the
pipeline by the caller (the real pipeline does not import the simulator)."""
from __future__ import annotations

import numpy as np



def confusion(pred, truth):
    """(tp, fp, fn, tn) of boolean masks."""
    p, t = np.asarray(pred, bool), np.asarray(truth, bool)
    tp = int(np.count_nonzero(p & t))
    fp = int(np.count_nonzero(p & ~t))
    fn = int(np.count_nonzero(~p & t))
    return tp, fp, fn, int(p.size - tp - fp - fn)


def scores(tp, fp, fn, tn):
    """Dice, frequency-weighted accuracy and mean IoU of a confusion count."""
    n = tp + fp + fn + tn
    iou_walk = tp / (tp + fp + fn) if tp + fp + fn else 1.0
    iou_other = tn / (tn + fp + fn) if tn + fp + fn else 1.0
    dice = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0
    share = (tp + fn) / n if n else 0.0
    return {"dice": float(dice), "fw_accuracy": float(share * iou_walk + (1 - share) * iou_other),
            "mean_iou": float((iou_walk + iou_other) / 2), "iou_walkable": float(iou_walk),
            "pixel_accuracy": float((tp + tn) / n) if n else 1.0}
