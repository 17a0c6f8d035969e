"""Detected events against a truth list (simulated recordings): detection
recall and precision within a time tolerance, top-1 and top-5 of the matched
events, and how far each event's position lies from where the rider was at
its true onset (Haversine metres)."""
from __future__ import annotations

import numpy as np

from ..io.base import haversine_m


def match_onsets(true_s, found_s, tolerance_s: float):
    """Pairs (truth index, detection index), each used once, nearest first."""
    true_s, found_s = np.asarray(true_s, float), np.asarray(found_s, float)
    if true_s.size == 0 or found_s.size == 0:
        return []
    gap = np.abs(true_s[:, None] - found_s[None])
    pairs, used_t, used_f = [], set(), set()
    for flat in np.argsort(gap, axis=None):
        i, j = np.unravel_index(flat, gap.shape)
        if gap[i, j] > tolerance_s:
            break
        if i not in used_t and j not in used_f:
            pairs.append((int(i), int(j)))
            used_t.add(i)
            used_f.add(j)
    return sorted(pairs)


def evaluate_events(*, true_onsets_s, true_classes, true_lat, true_lon, found_onsets_s, found_top5,
                    found_lat, found_lon, tolerance_s: float = 0.25) -> dict:
    """Scores of one recording. ``found_top5``: per detection, its five class
    names best first; ``true_lat``/``true_lon``: the rider at each true onset."""
    pairs = match_onsets(true_onsets_s, found_onsets_s, tolerance_s)
    n_true, n_found = len(true_onsets_s), len(found_onsets_s)
    top1 = [found_top5[j][0] == true_classes[i] for i, j in pairs]
    top5 = [true_classes[i] in found_top5[j][:5] for i, j in pairs]
    errors = [float(haversine_m(true_lat[i], true_lon[i], found_lat[j], found_lon[j])) for i, j in pairs]
    timing = [abs(float(found_onsets_s[j]) - float(true_onsets_s[i])) for i, j in pairs]
    per_class = {}
    for name in sorted(set(true_classes)):
        rows = [k for k, (i, _) in enumerate(pairs) if true_classes[i] == name]
        per_class[name] = {"true": int(sum(c == name for c in true_classes)), "detected": len(rows),
                           "top1": float(np.mean([top1[k] for k in rows])) if rows else None}
    mean = lambda v: float(np.mean(v)) if len(v) else None  # noqa: E731
    return {"true_events": n_true, "detections": n_found, "matched": len(pairs),
            "recall": len(pairs) / n_true if n_true else None,
            "precision": len(pairs) / n_found if n_found else None,
            "top1": mean(top1), "top5": mean(top5),
            "onset_error_s_mean": mean(timing), "onset_error_s_max": max(timing) if timing else None,
            "position_error_m_mean": mean(errors), "position_error_m_max": max(errors) if errors else None,
            "tolerance_s": tolerance_s, "per_class": per_class}
