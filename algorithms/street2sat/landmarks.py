"""Landmarks seen in a street image, from the landmark segmentation model's
class map, and the mask mAP50 used to evaluate that model."""
from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

MIN_PIXELS = 12     # a landmark instance smaller than this (at MAP_PX) is ignored
MAP_PX = 128        # class maps are judged at this size (MIN_PIXELS, the metric's truth), whatever the
                    # model's own input size: a model's maps are brought to it (``fit_maps``)


def fit_images(images, px):
    """(N, H, W, 3) uint8 street images -> (N, px, px, 3): a landmark model's input size
    (area when shrinking, bilinear when enlarging; unchanged when already px)."""
    images = np.asarray(images)
    if images.shape[1] == px and images.shape[2] == px:
        return images
    interp = cv2.INTER_AREA if images.shape[1] > px else cv2.INTER_LINEAR
    return np.stack([cv2.resize(np.ascontiguousarray(im), (px, px), interpolation=interp) for im in images])


def fit_maps(maps, px):
    """(N, C, H, W) float maps (probabilities) -> (N, C, px, px): a model's output brought to
    the size its consumers judge (MAP_PX); area when shrinking, bilinear when enlarging."""
    if maps.shape[-1] == px and maps.shape[-2] == px:
        return maps
    n, c, h, w = maps.shape
    if h % px == 0 and w % px == 0:       # the usual case (256 -> 128): an exact block mean
        return maps.reshape(n, c, px, h // px, px, w // px).mean((3, 5))
    interp = cv2.INTER_AREA if h > px else cv2.INTER_LINEAR
    out = np.empty((n, c, px, px), maps.dtype)
    for i in range(n):
        for j in range(0, c, 4):     # cv2's area resize takes at most 4 channels
            part = np.ascontiguousarray(np.moveaxis(maps[i, j:j + 4], 0, -1))
            out[i, j:j + 4] = np.moveaxis(cv2.resize(part, (px, px), interpolation=interp).reshape(px, px, -1), -1, 0)
    return out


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


# --- second stage: the instances' class and score from their colour (issue 14) ---------------
# The segmentation net's per-pixel class decides the colour badly on small landmarks (true
# masks given the net's class: mAP50 0.54 on the validation worlds; given a classifier of the
# region's colour statistics: 0.76). The second stage takes the net's regions, describes each
# by its pixels' colour (absolute, relative to the image and to its surroundings), shape and
# the net's mean probabilities, and a small MLP (trained on the training worlds' regions,
# ``models/train_landmarks.fit_instance_classifier``) gives its class and its score.

INSTANCE_FEATURES = "regions-v1"
INSTANCE_SUFFIX = ".instances.json"   # beside the ONNX: landmark_segmentation.onnx -> landmark_segmentation.instances.json
_S8 = np.ones((3, 3))


def candidate_regions(prob, min_pixels=MIN_PIXELS, foreground=True):
    """Regions of a probability map (classes, H, W): each class's connected regions of the
    argmax, then (``foreground``) the connected regions of the argmax's foreground that are
    not one of those (a landmark the net split between two colours). [(class or -1, mask)]."""
    cmap = prob.argmax(0)
    out, seen = [], set()
    for c in np.unique(cmap):
        if c == 0:
            continue
        lab, n = ndimage.label(cmap == c, structure=_S8)
        for i in range(1, n + 1):
            m = lab == i
            if m.sum() >= min_pixels:
                out.append((int(c), m))
                seen.add(m.tobytes())
    if foreground:
        lab, n = ndimage.label(cmap > 0, structure=_S8)
        for i in range(1, n + 1):
            m = lab == i
            if m.sum() >= min_pixels and m.tobytes() not in seen:
                out.append((-1, m))
    return out


def region_features(image, prob, mask):
    """The features of one region: the net's mean probabilities (and their logs), its pixels'
    colour (mean, median, 10th / 90th percentiles, spread; relative to the image's mean and
    to a 2-px ring around it; chromaticity) and its shape (size, box, fill, position). The
    image is brought to the mask's size (a model's input may be larger than its maps)."""
    if image.shape[:2] != mask.shape:
        image = fit_images(image[None], mask.shape[0])[0]
    px = image[mask].astype(np.float32) / 255
    g = image.reshape(-1, 3).astype(np.float32).mean(0) / 255 + 1e-2
    mu = px.mean(0)
    ring = ndimage.binary_dilation(mask, _S8, iterations=2) & ~mask
    rc = image[ring].astype(np.float32).mean(0) / 255 if ring.any() else g
    pm = prob[:, mask].mean(1)
    ys, xs = np.nonzero(mask)
    h, w = np.ptp(ys) + 1, np.ptp(xs) + 1
    n = mask.sum()
    size = image.shape[0]
    return np.concatenate([pm, np.log(pm + 1e-4), mu, np.median(px, 0), np.percentile(px, 10, 0),
                           np.percentile(px, 90, 0), mu / g, mu / (mu.sum() + 1e-3), mu - rc, px.std(0),
                           [np.log(n), np.log(h), np.log(w), n / (h * w), ys.mean() / size, xs.mean() / size,
                            prob[:, mask].max(0).mean()]]).astype(np.float32)


class InstanceClassifier:
    """The second stage: region features -> (class, score). An MLP (ReLU) whose last layer
    gives the class logits (0 = no landmark) and one logit that the region is a landmark's
    mask at IoU >= 0.5; score = that probability. ``one_per_class``: a class is one landmark
    in an image, so only its best-scored region is kept. Tied to the segmentation model it was
    fitted on (its ``model_sha256``)."""

    def __init__(self, params):
        if params.get("features") != INSTANCE_FEATURES:
            raise ValueError(f"instance classifier for features {params.get('features')!r}, "
                             f"expected {INSTANCE_FEATURES!r}")
        self.params = params
        self.mean = np.asarray(params["mean"], np.float32)
        self.std = np.asarray(params["std"], np.float32)
        self.layers = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in params["layers"]]
        self.classes = int(params["classes"])
        self.foreground = bool(params.get("foreground_regions", True))
        self.one_per_class = bool(params.get("one_per_class", False))

    def outputs(self, feats):
        x = (np.asarray(feats, np.float32) - self.mean) / self.std
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0)
        return x

    def __call__(self, image, prob, min_pixels=MIN_PIXELS):
        """Instances [(class, mask, score)] of one image (H, W, 3 uint8, any size) and its
        probabilities (classes, h, w; the image is brought to h, w)."""
        regions = candidate_regions(prob, min_pixels, self.foreground)
        if not regions:
            return []
        image = fit_images(image[None], prob.shape[-1])[0]
        o = self.outputs(np.stack([region_features(image, prob, m) for _, m in regions]))
        cls = o[:, 1:self.classes].argmax(1) + 1
        score = 1.0 / (1.0 + np.exp(-o[:, self.classes]))
        out = [(int(c), m, float(s)) for (_, m), c, s in zip(regions, cls, score)]
        if self.one_per_class:
            best = {}
            for c, m, s in out:
                if c not in best or s > best[c][2]:
                    best[c] = (c, m, s)
            out = list(best.values())
        return out

    def to_json(self, path):
        import json
        from pathlib import Path
        from ..atomic import atomic_path
        with atomic_path(Path(path)) as tmp:
            Path(tmp).write_text(json.dumps(self.params))

    @classmethod
    def beside(cls, model_path):
        """The classifier stored beside a segmentation model (``<name>.instances.json``), or
        None when there is none or it was fitted on another model."""
        import hashlib
        import json
        from pathlib import Path
        model_path = Path(model_path)
        path = model_path.with_name(model_path.stem + INSTANCE_SUFFIX)
        if not path.is_file():
            return None
        params = json.loads(path.read_text())
        if params.get("model_sha256") != hashlib.sha256(model_path.read_bytes()).hexdigest():
            return None
        return cls(params)
