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


# --- second stage: several classes per region, each scored (issue 14) ---------------------------
# The net's per-pixel class is often a near colour (turquoise for cyan, ochre for orange) on small
# landmarks, and its mean probability ranks stray blobs on traffic and furniture above real
# landmarks. The second stage takes the net's regions (each class's argmax regions and the
# argmax's foreground regions), gives each region its ``TOP`` most probable classes as separate
# hypotheses (as a detector keeps several class scores per box), and scores every hypothesis with
# small MLPs on class-agnostic features of the probabilities: the probability that it is that
# landmark's mask at IoU >= 0.5. Fitted on worlds the net never saw (on its own training worlds
# the net is overconfident), ``models/train_landmarks.fit_instance_scorer``.

INSTANCE_FEATURES = "hypotheses-v1"
INSTANCE_SUFFIX = ".instances.json"   # beside the ONNX: landmark_segmentation.onnx -> landmark_segmentation.instances.json
INSTANCE_FLIP = True  # instances are read from the mirror-image mean (LandmarkModel ``flip``): on the
                      # validation worlds the 256 px net's argmax regions went from mAP50 0.617 to 0.662
TOP, FLOOR = 5, 0.02   # hypotheses per region: the most probable classes, down to FLOOR x the first's probability
SAME_MASK_IOU = 0.9    # a class's hypotheses on near-identical masks (an argmax region that is a whole
                       # foreground region) are one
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


def hypotheses(prob, min_pixels=MIN_PIXELS, top=TOP, floor=FLOOR):
    """The candidate instances of a probability map (classes, H, W) and their features:
    [(class, mask, features)]. Features (class-agnostic, so that few fitted worlds suffice):
    the class's mean / log-mean / max probability over the region, its ratio to the region's
    first class, its rank, whether the region is one of the class's argmax regions and the share
    of the region's pixels the argmax gives the class, the foreground probability inside and in a
    2-px ring around it, the class's probability in the ring, size, fill, aspect, height in the
    image, the region's summed landmark probability; and how the hypothesis stands among its
    class's others in the image (their number, whether it is the best, its ratio to the best)."""
    cmap = prob.argmax(0)
    fg = 1.0 - prob[0]
    h_img = prob.shape[1]
    out = []
    for own, m in candidate_regions(prob, min_pixels):
        n = int(m.sum())
        pm = prob[1:, m].mean(1)
        order = np.argsort(-pm)[:top]
        ys, xs = np.nonzero(m)
        h, w = np.ptp(ys) + 1, np.ptp(xs) + 1
        ring = ndimage.binary_dilation(m, _S8, iterations=2) & ~m
        arg = cmap[m]
        for rank, j in enumerate(order):
            if pm[j] < floor * pm[order[0]]:
                break
            c = int(j + 1)
            f = [pm[j], np.log(pm[j] + 1e-4), prob[c][m].max(), pm[j] / pm[order[0]], rank, float(own == c),
                 (arg == c).mean(), fg[m].mean(), fg[ring].mean() if ring.any() else 0.0,
                 prob[c][ring].mean() if ring.any() else 0.0, np.log(n), n / (h * w), np.log(h / w),
                 ys.mean() / h_img, pm.sum()]
            out.append((c, m, f))
    out.sort(key=lambda q: -q[2][0])
    kept = []
    for c, m, f in out:
        if any(c == c2 and (m & m2).sum() / (m | m2).sum() > SAME_MASK_IOU for c2, m2, _ in kept):
            continue
        kept.append((c, m, f))
    best = {}
    for c, _, f in kept:
        best.setdefault(c, []).append(f[0])
    return [(c, m, np.array(f + [len(best[c]), float(f[0] >= max(best[c])), f[0] / max(best[c])], np.float32))
            for c, m, f in kept]


class InstanceScorer:
    """The second stage: small MLPs (ReLU), each on a hypothesis's features -> the logit that it
    is a landmark's mask at IoU >= 0.5; score = the members' mean probability (a few members fitted
    from different seeds: one alone varied by up to 0.05 in validation mAP50). ``one_per_class``:
    a class is one landmark in an image, so only its best-scored hypothesis is kept. Tied to the
    segmentation model it was fitted on (its ``model_sha256``)."""

    def __init__(self, params):
        if params.get("features") != INSTANCE_FEATURES:
            raise ValueError(f"a landmark second stage for features {params.get('features')!r}; this version "
                             f"reads {INSTANCE_FEATURES!r}: refit it (python -m street2gis.models.train_landmarks "
                             f"--second-stage)")
        self.params = params
        self.mean = np.asarray(params["mean"], np.float32)
        self.std = np.asarray(params["std"], np.float32)
        self.members = [[(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in layers]
                        for layers in params["members"]]
        self.one_per_class = bool(params.get("one_per_class", True))
        self.top, self.floor = int(params.get("top", TOP)), float(params.get("floor", FLOOR))

    def probabilities(self, feats):
        """(N, F) features -> (N,) the members' mean probability of a hit."""
        x0 = (np.asarray(feats, np.float32) - self.mean) / self.std
        out = []
        for layers in self.members:
            x = x0
            for i, (w, b) in enumerate(layers):
                x = x @ w.T + b
                if i < len(layers) - 1:
                    x = np.maximum(x, 0)
            out.append(1.0 / (1.0 + np.exp(-x[:, 0])))
        return np.mean(out, 0)

    def __call__(self, prob, min_pixels=MIN_PIXELS):
        """Instances [(class, mask, score)] of one probability map (classes, h, w)."""
        hyps = hypotheses(prob, min_pixels, self.top, self.floor)
        if not hyps:
            return []
        score = self.probabilities(np.stack([f for _, _, f in hyps]))
        out = [(c, m, float(s)) for (c, m, _), s in zip(hyps, score)]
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
        """The scorer stored beside a segmentation model (``<name>.instances.json``), or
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
