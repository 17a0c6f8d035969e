"""Per-point confidence of the improved method: the estimated probability that
a localized point is within WITHIN_M of the truth, and the ``ambiguous`` flag
of a point whose best match has a rival place that scores nearly as well.

Features of a point (``point_features``), from its candidates and the run:
- ``score``: the masked NCC (plus landmark term) of the candidate it stands on;
- ``margin``: that score less the best score of a candidate more than
  RIVAL_M away (another place that looks the same; 0.3 when there is none);
- ``support``: the share of the SUPPORT_FRAMES frames before and after it (in
  time) whose points lie within reach (MAX_SPEED_MPS x the time apart +
  WITHIN_M) of it: a point on the route's shape with its neighbours;
- ``agreement``: 1 when the single-frame best candidate is within WITHIN_M of
  the point (smoothing kept what the frame alone says), else 0;
- ``interpolated``: 1 when smoothing coasted through the frame.

A logistic model per mode maps them to the probability: ``session`` (a
time-ordered query, single-frame), ``smoothed`` (the same after Viterbi
smoothing) and ``loose`` (a folder of images: no time order, so score and
margin only). The coefficients are fitted on the TUNING worlds only
(scripts/eval_street2sat.py --calibrate) and shipped as
models/street2sat_confidence.json; the evaluation worlds never touch them.
Logistic regression by Newton's method is written here because scikit-learn
is not a dependency.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..progress import UserError

WITHIN_M = 10.0          # what "right" means: within 10 m of the truth
RIVAL_M = 10.0           # a candidate this far from the point is another place
NO_RIVAL_MARGIN = 0.3    # margin of a point whose candidates are all one place
SUPPORT_FRAMES = 3       # neighbours on each side
MAX_SPEED_MPS = 5.0      # reach between neighbouring frames (a pedestrian rig, as smoothing's motion model)
AMBIGUOUS_MARGIN = 0.02  # a rival place within this score of the best: ambiguous
MODES = {"session": ("score", "margin", "support"),
         "smoothed": ("score", "margin", "support", "agreement", "interpolated"),
         "loose": ("score", "margin")}
CALIBRATION = Path(__file__).resolve().parents[2] / "models" / "street2sat_confidence.json"
FORMAT = "street2gis-street2sat-confidence"


@dataclass
class PointFeatures:
    """One row per query; NaN where the query is not localized."""
    score: np.ndarray
    margin: np.ndarray
    support: np.ndarray
    agreement: np.ndarray
    interpolated: np.ndarray
    ambiguous: np.ndarray    # bool

    def matrix(self, mode):
        return np.column_stack([getattr(self, name) for name in MODES[mode]])


def point_features(*, cands, chosen, x, y, time_ns):
    """``cands``: ``candidates.Candidates`` per query, best first (None where not matched);
    ``chosen``: the candidate each point stands on (0: single-frame best, -1: interpolated);
    ``x``, ``y``: the points (metric, NaN where not localized); ``time_ns``: query times (-1 unknown)."""
    n = len(x)
    f = {k: np.full(n, np.nan) for k in ("score", "margin", "support", "agreement", "interpolated")}
    ambiguous = np.zeros(n, bool)
    for i in range(n):
        c = cands[i]
        if c is None or not len(c) or not np.isfinite(x[i]):
            continue
        j = int(chosen[i])
        f["interpolated"][i] = float(j < 0)
        if j < 0:     # coasted: no candidate of its own; the nearest one stands in
            j = int(np.argmin(np.hypot(c.x - x[i], c.y - y[i])))
        rival = np.hypot(c.x - x[i], c.y - y[i]) > RIVAL_M
        f["score"][i] = c.score[j]
        f["margin"][i] = c.score[j] - c.score[rival].max() if rival.any() else NO_RIVAL_MARGIN
        ambiguous[i] = f["margin"][i] < AMBIGUOUS_MARGIN
        f["agreement"][i] = float(np.hypot(c.x[0] - x[i], c.y[0] - y[i]) <= WITHIN_M)
    f["support"] = _support(x, y, time_ns)
    f["support"][~np.isfinite(f["score"])] = np.nan
    return PointFeatures(**f, ambiguous=ambiguous)


def _support(x, y, time_ns):
    """Share of the SUPPORT_FRAMES neighbours on each side (time order) within reach."""
    n = len(x)
    t = np.asarray(time_ns, float) / 1e9
    out = np.full(n, np.nan)
    if n < 2 or not np.all(t > 0):
        return out
    order = np.argsort(t, kind="stable")
    xs, ys, ts = np.asarray(x)[order], np.asarray(y)[order], t[order]
    for k in range(n):
        if not np.isfinite(xs[k]):
            continue
        nb = [m for m in range(max(0, k - SUPPORT_FRAMES), min(n, k + SUPPORT_FRAMES + 1))
              if m != k and np.isfinite(xs[m])]
        if not nb:
            out[order[k]] = 0.0
            continue
        nb = np.array(nb)
        reach = MAX_SPEED_MPS * np.abs(ts[nb] - ts[k]) + WITHIN_M
        out[order[k]] = float(np.mean(np.hypot(xs[nb] - xs[k], ys[nb] - ys[k]) <= reach))
    return out


@dataclass
class Calibration:
    """Logistic model per mode: P(within WITHIN_M) = sigmoid(intercept + coef . features)."""
    models: dict          # mode -> {"coef": [...], "intercept": float, ...}
    tuning_worlds: list
    about: dict

    def probability(self, features, mode):
        m = self.models[mode]
        z = features.matrix(mode) @ np.asarray(m["coef"], float) + float(m["intercept"])
        p = 1.0 / (1.0 + np.exp(-z))
        p[~np.isfinite(z)] = np.nan
        return p

    def to_json(self):
        return json.dumps({"format": FORMAT, "format_version": 1, "within_m": WITHIN_M,
                           "features": {k: list(v) for k, v in MODES.items()}, "models": self.models,
                           "tuning_worlds": self.tuning_worlds, "about": self.about}, indent=1)


def load_calibration(path=None):
    path = Path(path or CALIBRATION)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UserError(f"The street2sat confidence calibration {path} is missing or unreadable ({err}); "
                        "reinstall the plugin or run scripts/eval_street2sat.py --calibrate.") from err
    if data.get("format") != FORMAT or set(data.get("models", {})) != set(MODES):
        raise UserError(f"{path} is not a street2sat confidence calibration of this version.")
    for mode, names in MODES.items():
        if list(data["features"][mode]) != list(names):
            raise UserError(f"{path}: the {mode} features are {data['features'][mode]}, this version "
                            f"computes {list(names)}; calibrate again.")
    return Calibration(models=data["models"], tuning_worlds=data["tuning_worlds"], about=data.get("about", {}))


def fit_logistic(features, right, *, l2=1e-2, iterations=50):
    """(N, F) features and (N,) bool -> {"coef", "intercept", "mean", ...}: L2-regularised
    logistic regression (Newton / IRLS) on standardised features, returned in the raw units."""
    X = np.asarray(features, float)
    y = np.asarray(right, float)
    mu, sd = X.mean(0), np.maximum(X.std(0), 1e-6)
    Z = np.column_stack([np.ones(len(X)), (X - mu) / sd])
    w = np.zeros(Z.shape[1])
    ridge = np.diag([0.0] + [l2 * len(X)] * X.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-Z @ w))
        grad = Z.T @ (p - y) + ridge @ w
        hess = (Z * (p * (1 - p))[:, None]).T @ Z + ridge
        step = np.linalg.solve(hess + 1e-9 * np.eye(len(w)), grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    coef = w[1:] / sd
    return {"coef": [float(v) for v in coef], "intercept": float(w[0] - np.sum(coef * mu)), "points": int(len(X)),
            "share_right": float(y.mean())}


def reliability(probability, right, bins=10):
    """Reliability table: per probability bin (edges 0..1), the points, the mean predicted
    probability and the observed share right (NaN in empty bins)."""
    p, r = np.asarray(probability, float), np.asarray(right, bool)
    ok = np.isfinite(p)
    p, r = p[ok], r[ok]
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    count = np.bincount(which, minlength=bins)
    mean_p = np.bincount(which, weights=p, minlength=bins) / np.maximum(count, 1)
    share = np.bincount(which, weights=r.astype(float), minlength=bins) / np.maximum(count, 1)
    mean_p[count == 0] = share[count == 0] = np.nan
    return {"edges": edges.tolist(), "count": count.tolist(), "mean_probability": mean_p.tolist(),
            "share_right": share.tolist()}
