"""The landmark model's second stage (algorithms/street2sat/landmarks.py): candidate regions,
the instance classifier's decisions, its file tied to the segmentation model it was fitted on."""
import hashlib
import json

import numpy as np
import pytest

from street2gis.algorithms.street2sat import landmarks as lm


def _prob(class_map, k=4):
    p = np.full((k,) + class_map.shape, 0.01, np.float32)
    for c in range(k):
        p[c][class_map == c] = 0.97
    return p / p.sum(0, keepdims=True)


def test_candidate_regions_add_a_landmark_split_between_two_colours():
    cmap = np.zeros((40, 40), np.int64)
    cmap[5:15, 5:10] = 1
    cmap[5:15, 10:15] = 2          # one blob, two classes: two class regions and their union
    cmap[25:35, 25:35] = 3
    cmap[0:2, 38:40] = 3           # 4 px: under MIN_PIXELS
    regions = lm.candidate_regions(_prob(cmap))
    sizes = sorted((c, int(m.sum())) for c, m in regions)
    assert sizes == [(-1, 100), (1, 50), (2, 50), (3, 100)]
    assert len(lm.candidate_regions(_prob(cmap), foreground=False)) == 3


def _params(k, weight_for_class, sha="x", one_per_class=True):
    """A one-layer 'MLP' reading the mean-probability features: class logits = 10 x mean
    probabilities (plus ``weight_for_class``), hit logit = 10 x (1 - mean background probability) - 5."""
    n = len(lm.region_features(np.zeros((8, 8, 3), np.uint8), _prob(np.ones((8, 8), np.int64), k),
                               np.ones((8, 8), bool)))
    w = np.zeros((k + 1, n), np.float32)
    w[:k, :k] = 10 * np.eye(k) + weight_for_class
    w[k, 0] = -10.0
    b = np.zeros(k + 1, np.float32)
    b[k] = 5.0
    return {"features": lm.INSTANCE_FEATURES, "classes": k, "foreground_regions": True,
            "one_per_class": one_per_class, "mean": [0.0] * n, "std": [1.0] * n,
            "layers": [[w.tolist(), b.tolist()]], "model_sha256": sha}


def test_classifier_class_score_and_one_region_per_class():
    k = 4
    cmap = np.zeros((40, 40), np.int64)
    cmap[5:15, 5:15] = 1
    cmap[25:35, 25:35] = 1         # the same class twice: one kept
    cmap[25:35, 2:8] = 3
    image = np.zeros((40, 40, 3), np.uint8)
    prob = _prob(cmap, k)
    out = lm.InstanceClassifier(_params(k, 0.0))(image, prob)
    assert sorted(c for c, _, _ in out) == [1, 3]
    assert all(0.5 < s < 1.0 for _, _, s in out)
    both = lm.InstanceClassifier(_params(k, 0.0, one_per_class=False))(image, prob)
    assert sorted(c for c, _, _ in both) == [1, 1, 3]
    # a classifier that prefers class 2 for everything relabels the regions, whatever the argmax said
    prefer2 = np.zeros((k, k), np.float32)
    prefer2[2, :] = 50.0
    relabelled = lm.InstanceClassifier(_params(k, prefer2, one_per_class=False))(image, prob)
    assert {c for c, _, _ in relabelled} == {2}
    assert lm.InstanceClassifier(_params(k, 0.0))(image, _prob(np.zeros((40, 40), np.int64), k)) == []


def test_classifier_file_is_tied_to_its_model(tmp_path):
    model = tmp_path / "lm.onnx"
    model.write_bytes(b"model one")
    assert lm.InstanceClassifier.beside(model) is None            # no file
    params = _params(4, 0.0, sha=hashlib.sha256(b"model one").hexdigest())
    lm.InstanceClassifier(params).to_json(tmp_path / ("lm" + lm.INSTANCE_SUFFIX))
    assert lm.InstanceClassifier.beside(model).params["model_sha256"] == params["model_sha256"]
    model.write_bytes(b"model two")                                  # retrained: the stage is stale
    assert lm.InstanceClassifier.beside(model) is None
    with pytest.raises(ValueError, match="features"):
        lm.InstanceClassifier({**params, "features": "other"})


def test_shipped_second_stage_matches_the_shipped_model():
    from street2gis.algorithms.onnx_runner import shipped_model
    path = shipped_model("landmark_segmentation.onnx")
    stored = path.with_name(path.stem + lm.INSTANCE_SUFFIX)
    if not stored.is_file():
        pytest.skip("no second stage shipped")
    clf = lm.InstanceClassifier.beside(path)
    assert clf is not None, f"{stored.name} was fitted on another model than {path.name}"
    info = json.loads(stored.read_text())
    assert info["validation"]["mask_map50"] > info["validation"]["argmax_regions_mask_map50"]


def test_fit_instance_classifier_learns_a_separable_table(tmp_path):
    """A tiny fit (the trainer's function, 300 steps): features whose first k columns name the
    class (one-hot) and the next one the IoU hit; the fitted stage reproduces both, and is tied
    to the given model."""
    from street2gis.models.train_landmarks import fit_instance_classifier
    rng = np.random.default_rng(0)
    n, k = 600, 4
    cls = rng.integers(0, k, n)
    hit = (rng.random(n) < 0.5).astype(np.float32)
    feats = rng.normal(0, 0.1, (n, k + 2)).astype(np.float32)
    feats[np.arange(n), cls] += 1.0
    feats[:, k] += hit
    model = tmp_path / "lm.onnx"
    model.write_bytes(b"weights")
    clf = fit_instance_classifier(feats, cls.astype(np.int64), hit, k, model, hidden=16, steps=300)
    o = clf.outputs(feats)
    assert (o[:, :k].argmax(1) == cls).mean() > 0.95
    assert ((o[:, k] > 0) == (hit > 0)).mean() > 0.95
    clf.to_json(tmp_path / ("lm" + lm.INSTANCE_SUFFIX))
    again = lm.InstanceClassifier.beside(model)
    assert np.allclose(again.outputs(feats), o, atol=1e-5)
