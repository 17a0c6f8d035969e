"""The landmark model's second stage (algorithms/street2sat/landmarks.py): candidate regions,
their class hypotheses, the scorer's decisions, its file tied to the segmentation model it was
fitted on."""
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


def test_hypotheses_give_a_region_its_likely_classes():
    """A region the net is unsure of (class 1 at 0.5, class 2 at 0.4) is both, ranked; a class
    too improbable (under FLOOR x the first) is not; its argmax region and its identical
    foreground region are one hypothesis per class."""
    k = 5
    p = np.full((k, 40, 40), 0.0, np.float32)
    p[0] = 1.0
    p[:, 10:20, 10:20] = np.array([0.079, 0.5, 0.4, 0.02, 0.001])[:, None, None]
    hyps = lm.hypotheses(p)
    assert [c for c, _, _ in hyps] == [1, 2, 3]                  # 0.001 < 0.02 x 0.5: class 4 dropped
    assert all(int(m.sum()) == 100 for _, m, _ in hyps)
    f1, f2 = hyps[0][2], hyps[1][2]
    assert f1[0] == pytest.approx(0.5) and f2[0] == pytest.approx(0.4)
    assert f1[4] == 0 and f2[4] == 1                              # rank within the region
    assert f1[5] == 1.0 and f2[5] == 0.0                          # class 1 owns the argmax region
    assert lm.hypotheses(np.stack([np.ones((40, 40))] + [np.zeros((40, 40))] * (k - 1))) == []


def _params(n, weights, bias=0.0, sha="x", one_per_class=True):
    """One member, a one-layer 'MLP': logit = weights . features + bias."""
    return {"features": lm.INSTANCE_FEATURES, "top": lm.TOP, "floor": lm.FLOOR, "one_per_class": one_per_class,
            "mean": [0.0] * n, "std": [1.0] * n, "members": [[[[list(weights)], [bias]]]], "model_sha256": sha}


def _n_features():
    return len(lm.hypotheses(_prob(np.pad(np.ones((6, 6), np.int64), 2)))[0][2])


def test_scorer_scores_hypotheses_and_keeps_one_region_per_class():
    k = 4
    cmap = np.zeros((40, 40), np.int64)
    cmap[5:15, 5:15] = 1
    cmap[25:35, 25:35] = 1         # the same class twice: one kept
    cmap[25:35, 2:8] = 3
    prob = _prob(cmap, k)
    n = _n_features()
    w = np.zeros(n)
    w[0] = 10.0                    # the class's mean probability
    out = lm.InstanceScorer(_params(n, w, -5.0))(prob)
    assert sorted(c for c, _, _ in out if _ > 0.5) == [1, 3]
    assert all(0.0 < s < 1.0 for _, _, s in out)
    every = lm.InstanceScorer(_params(n, w, -5.0, one_per_class=False))(prob)
    assert sum(c == 1 and s > 0.5 for c, _, s in every) == 2
    # the score is the fitted logit's: the sign of the weight reverses the ranking
    flipped = lm.InstanceScorer(_params(n, -w, 5.0, one_per_class=False))(prob)
    assert max(flipped, key=lambda q: q[2])[2] < 0.5
    assert lm.InstanceScorer(_params(n, w))(_prob(np.zeros((40, 40), np.int64), k)) == []


def test_scorer_file_is_tied_to_its_model(tmp_path):
    model = tmp_path / "lm.onnx"
    model.write_bytes(b"model one")
    assert lm.InstanceScorer.beside(model) is None            # no file
    n = _n_features()
    params = _params(n, np.zeros(n), sha=hashlib.sha256(b"model one").hexdigest())
    lm.InstanceScorer(params).to_json(tmp_path / ("lm" + lm.INSTANCE_SUFFIX))
    assert lm.InstanceScorer.beside(model).params["model_sha256"] == params["model_sha256"]
    model.write_bytes(b"model two")                                  # retrained: the stage is stale
    assert lm.InstanceScorer.beside(model) is None
    with pytest.raises(ValueError, match="refit"):
        lm.InstanceScorer({**params, "features": "regions-v1"})   # the earlier colour classifier's file


def test_shipped_second_stage_matches_the_shipped_model():
    from street2gis.algorithms.onnx_runner import shipped_model
    path = shipped_model("landmark_segmentation.onnx")
    stored = path.with_name(path.stem + lm.INSTANCE_SUFFIX)
    if not stored.is_file():
        pytest.skip("no second stage shipped")
    scorer = lm.InstanceScorer.beside(path)
    assert scorer is not None, f"{stored.name} was fitted on another model than {path.name}"
    info = json.loads(stored.read_text())
    assert info["validation"]["mask_map50"] > info["validation"]["argmax_regions_mask_map50"]


def test_fit_instance_scorer_learns_a_separable_table(tmp_path):
    """A tiny fit (the trainer's function, two members of 300 steps): the hit is the sign of one
    feature; the fitted scorer tells hits from misses, and is tied to the given model."""
    from street2gis.models.train_landmarks import fit_instance_scorer
    rng = np.random.default_rng(0)
    n = _n_features()
    feats = rng.normal(0, 1, (800, n)).astype(np.float32)
    hit = (feats[:, 3] > 0.3).astype(np.float32)
    model = tmp_path / "lm.onnx"
    model.write_bytes(b"weights")
    scorer = fit_instance_scorer(feats, hit, model, hidden=8, steps=300, members=2)
    assert len(scorer.members) == 2
    p = scorer.probabilities(feats)
    assert ((p > 0.5) == (hit > 0)).mean() > 0.95
    scorer.to_json(tmp_path / ("lm" + lm.INSTANCE_SUFFIX))
    again = lm.InstanceScorer.beside(model)
    assert np.allclose(again.probabilities(feats), p, atol=1e-5)
