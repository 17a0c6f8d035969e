"""What the improved method's matchers return and what the localization makes
of it: candidate camera positions of one query with their scores, the
landmark agreement term added to them, the multi-tile refinement that turns
them into a position, and the per-query estimates being filled in."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Candidates:
    """Candidate camera positions of one query (metric CRS of the tile map)."""
    tile: np.ndarray    # index (0-based) of the tile nearest to each candidate
    score: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def __len__(self):
        return len(self.score)

    def where(self, keep):
        return Candidates(tile=self.tile[keep], score=self.score[keep], x=self.x[keep], y=self.y[keep])

    def best_first(self):
        return self.where(np.argsort(-self.score))


def landmark_term(tilemap, nearest, seen, *, weight):
    """Bonus of each candidate: ``weight`` x the Jaccard agreement of the query's
    landmarks with those of its nearest tile; 0 when the query saw none or the weight is 0 (off)."""
    if not (weight and seen):
        return 0.0
    qs = set(seen)
    return weight * np.array([len(qs & tilemap.landmarks[j]) / len(qs | tilemap.landmarks[j]) for j in nearest])


@dataclass
class Estimate:
    x: float
    y: float
    tile: int      # 1-based tile number
    score: float


def refine(cands, j, *, radius_m, temperature):
    """Score-weighted mean of the candidate positions within ``radius_m`` of candidate j."""
    near = np.hypot(cands.x - cands.x[j], cands.y - cands.y[j]) <= radius_m
    w = np.exp((cands.score[near] - cands.score[j]) / temperature)
    return Estimate(x=float(np.sum(w * cands.x[near]) / w.sum()), y=float(np.sum(w * cands.y[near]) / w.sum()),
                    tile=int(cands.tile[j]) + 1, score=float(cands.score[j]))


@dataclass
class Estimates:
    """The position of every query in the tile map's metric CRS (NaN: not localized),
    its tile number, score and flag (why it may be unreliable; empty when none)."""
    x: np.ndarray
    y: np.ndarray
    tile: np.ndarray
    score: np.ndarray
    flags: list

    @classmethod
    def empty(cls, n):
        return cls(x=np.full(n, np.nan), y=np.full(n, np.nan), tile=np.zeros(n, int), score=np.full(n, np.nan),
                   flags=[""] * n)

    def set(self, i, est):
        self.x[i], self.y[i], self.tile[i], self.score[i] = est.x, est.y, est.tile, est.score

    def flag(self, i, text):
        """Add a flag to query i, after those it has."""
        self.flags[i] = "; ".join(f for f in (self.flags[i], text) if f)
