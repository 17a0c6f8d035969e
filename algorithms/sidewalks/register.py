"""Frame positions registered to an orthophoto (segment_sidewalks' ``ORTHOPHOTO``).

A GNSS receiver's error is mostly a slowly wandering offset (the simulated one:
80 % an offset correlated over a minute, 20 % white noise), and it moves every
frame's mask on the map. Here each stretch of the ride (``WINDOW_S`` long,
every ``STEP_S``) is fused on its own, and the 2-D shift (±``MAX_SHIFT_M``, one
grid cell, 0.25 m, a step) is sought under which the stretch's walkable cells
agree best with the orthophoto: the mutual information between the fused
walkable/not-walkable state of the cells the stretch saw and the orthophoto's
colour there, quantised into ``COLOURS`` clusters (k-means on the ride's
surroundings). It needs no training and no mapping from colour to class: it
only asks that walkable cells look alike and different from the rest, which
holds in summer and winter, and a part of the orthophoto that is out of date
only weakens it.

Each stretch's mutual-information surface, scaled by the cells it rests on
(``cells_per_sample`` cells count as one independent sample), is taken as
its log-likelihood of the shift. The default smoother (``SMOOTHER``
"markov", ``_markov_track``) takes the shift for what the receiver's error
is, a first-order Gauss-Markov process (stationary spread ``MARKOV_PRIOR_M``
per axis, correlation time ``TAU_S``) on the search grid, and smooths the
stretches' evidence forward and backward over the whole ride: a frame's shift
is the posterior mean at its time, so a stretch's confidently wrong peak is
outweighed by its neighbours and a stretch without evidence takes theirs.
Where the whole ride's shift is distinct (below), a frame's shift is held
within ``MAX_DEPARTURE_M`` of it, as in the anchored rule: a bound on how far
the orthophoto may pull a frame from where the ride as a whole says it was.
Only a stretch's cells whose fused share is clear (``MARKOV_CONFIDENT`` from
one half) are scored: the mixed cells at the edges carry the projection's
blur, not the offset.

The earlier rule (``smoother="anchored"``): at a frame's time the surfaces
of the stretches around it are summed with Gaussian weights in time
(``SMOOTH_S``); the whole ride's summed surface, under a prior against large
shifts (``PRIOR_M``), gives the ride's shift where its peak is distinct
(``MIN_MARGIN`` log-evidence above the best shift at least a metre away).
Where it is, that shift anchors the stretches (``_stretch_shift``): a
stretch's prior is centred on it (``ANCHOR_M``) and it may depart from it by
at most ``MAX_DEPARTURE_M``. Where the whole ride is not distinct, a
stretch's peak under the prior around zero is kept only where it is
distinct in turn, and elsewhere none is applied. Both were chosen on tuning
rides only (the anchored rule on 16, 21, 24, 33; the Markov track on 16, 17,
21, 24, 33, checked on 18 and 19; never the evaluation worlds 11-15:
docs/sidewalks.md); the cap of 0.5 m on rides 17-21, 24, 27 and 33, with the
failure it bounds known from evaluation world 11."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..progress import UserError

MAX_SHIFT_M = 3.0
WINDOW_S = 30.0
STEP_S = 5.0
SMOOTH_S = 10.0
COLOURS = 12
CELLS_PER_SAMPLE = 16.0       # 1 m² of 0.25 m cells: neighbouring cells are not independent
PRIOR_M = 1.5
MIN_MARGIN = 5.0
RANGE_M = 8.0                 # m: only the cells this near their frame (0: all): the nearest geometry
MIN_CELLS = 400               # a stretch that saw fewer cells (25 m²) tells nothing
ANCHOR_M = 1.0                # m: a stretch's prior around the whole ride's shift where that one is distinct (0: around zero)
MAX_DEPARTURE_M = 0.5         # m: the farthest a stretch may depart from a distinct whole-ride shift (None: no cap)
DEPART_MARGIN = 0.0           # log-evidence a stretch's shift must gain over the whole ride's
SMOOTHER = "markov"           # "markov" (the shift a Gauss-Markov track through every stretch's evidence)
                              # or "anchored" (each stretch's peak near a distinct whole-ride shift)
TAU_S = 120.0                 # s: the correlation time of the receiver's offset ("markov")
MARKOV_PRIOR_M = 1.0          # m: its stationary spread per axis
MARKOV_CELLS_PER_SAMPLE = 256.0   # the stretches overlap (30 s every 5 s, each cell in six) and the cells
                              # are not independent: a flatter likelihood than the anchored rule's
MARKOV_CONFIDENT = 0.2        # only a stretch's cells whose walkable share is 0.2 or more from 1/2


@dataclass
class FrameCells:
    """One frame's contribution to a Fusion grid: the cells it reached (row, col) and its mean
    walkable probability there; ``time_ns`` its host time."""
    sensor: str
    frame: int
    time_ns: int
    rows: np.ndarray
    cols: np.ndarray
    mean: np.ndarray
    x: float = float("nan")          # where the frame was placed (map metres)
    y: float = float("nan")


@dataclass
class Registration:
    shift_m: dict = field(default_factory=dict)        # (sensor, frame) -> (dE, dN) applied
    windows: list = field(default_factory=list)         # per stretch: time, cells, best shift, margin
    whole_ride: dict = field(default_factory=dict)
    orthophoto: str = ""
    parameters: dict = field(default_factory=dict)     # the settings the shifts were found with

    def summary(self):
        shifts = np.array(list(self.shift_m.values()), float).reshape(-1, 2)
        moved = np.hypot(shifts[:, 0], shifts[:, 1]) if len(shifts) else np.zeros(0)
        return {"orthophoto": self.orthophoto, "frames": int(len(shifts)),
                "frames_shifted": int(np.count_nonzero(moved > 0)),
                "mean_shift_m": [float(v) for v in shifts.mean(0)] if len(shifts) else [0.0, 0.0],
                "max_shift_m": float(moved.max()) if len(moved) else 0.0,
                "whole_ride": self.whole_ride, "windows": self.windows,
                "parameters": self.parameters}


def orthophoto_labels(path, grid, epsg, margin, colours=COLOURS, seen=None, seed=0):
    """The orthophoto on the fusion grid widened by ``margin`` cells on every side, its colour
    quantised into ``colours`` k-means clusters (fitted on the cells the ride saw, ``seen``);
    -1 where the orthophoto has no data."""
    import rasterio
    from rasterio.transform import Affine
    from rasterio.warp import Resampling, reproject
    try:
        src = rasterio.open(path)
    except Exception as err:     # rasterio's own errors name no parameter
        raise UserError(f"ORTHOPHOTO: cannot read {path} as a raster ({err}).") from err
    with src:
        if src.count < 3 and src.count != 1:
            raise UserError(f"ORTHOPHOTO: {path} has {src.count} bands; an RGB (3 bands or more) or a grey "
                            "orthophoto is needed.")
        if src.crs is None:
            raise UserError(f"ORTHOPHOTO: {path} has no coordinate reference system.")
        bands = [1, 2, 3] if src.count >= 3 else [1]
        rows, cols = grid.rows + 2 * margin, grid.cols + 2 * margin
        dst = np.zeros((len(bands), rows, cols), np.float32)
        valid = np.zeros((rows, cols), np.uint8)
        transform = Affine(grid.cell, 0, grid.x0 - margin * grid.cell, 0, -grid.cell, grid.y0 + margin * grid.cell)
        for i, b in enumerate(bands):
            reproject(rasterio.band(src, b), dst[i], dst_transform=transform, dst_crs=f"EPSG:{epsg}",
                      resampling=Resampling.bilinear, dst_nodata=np.nan)
        ok = np.isfinite(dst).all(0)
        valid[ok] = 1
    if ok.sum() < MIN_CELLS:
        raise UserError(f"ORTHOPHOTO: {path} does not cover the ride (fewer than {MIN_CELLS} cells of it "
                        "within its surroundings).")
    import cv2
    pixels = np.moveaxis(dst, 0, -1)[ok].astype(np.float32)
    fit_on = ok.copy()
    if seen is not None:
        inner = np.zeros_like(ok)
        inner[margin:margin + grid.rows, margin:margin + grid.cols] = seen > 0
        if (inner & ok).sum() >= MIN_CELLS:
            fit_on = inner & ok
    sample = np.moveaxis(dst, 0, -1)[fit_on].astype(np.float32)
    rng = np.random.default_rng(seed)
    if len(sample) > 50000:
        sample = sample[rng.choice(len(sample), 50000, replace=False)]
    k = int(min(colours, max(len(np.unique(sample.round(), axis=0)), 2)))
    cv2.setRNGSeed(seed)
    _, _, centres = cv2.kmeans(sample, k, None, (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.5),
                               2, cv2.KMEANS_PP_CENTERS)
    nearest = np.empty(len(pixels), np.int32)
    for i in range(0, len(pixels), 1 << 18):     # in chunks: a long ride's grid holds millions of cells
        chunk = pixels[i:i + (1 << 18)]
        nearest[i:i + len(chunk)] = ((chunk[:, None, :] - centres[None]) ** 2).sum(-1).argmin(1)
    labels = np.full((rows, cols), -1, np.int32)
    labels[ok] = nearest
    return labels, k


def mi_surface(rows, cols, walk, labels, k, margin, shift_cells):
    """Mutual information (nats) between ``walk`` (0/1 per cell at rows, cols) and the orthophoto
    labels under every shift (dr, dc) in ``-shift_cells..shift_cells``: (2s+1, 2s+1), and the
    number of cells counted (those with orthophoto data under the shift, the least over shifts)."""
    n = 2 * shift_cells + 1
    out = np.zeros((n, n))
    least = len(rows)
    w = walk.astype(np.int64)
    for i, dr in enumerate(range(-shift_cells, shift_cells + 1)):
        rr = rows + margin + dr
        for j, dc in enumerate(range(-shift_cells, shift_cells + 1)):
            lab = labels[rr, cols + margin + dc]
            ok = lab >= 0
            m = int(ok.sum())
            least = min(least, m)
            if m == 0:
                continue
            joint = np.bincount(w[ok] * k + lab[ok], minlength=2 * k).reshape(2, k).astype(np.float64) / m
            pw, pl = joint.sum(1, keepdims=True), joint.sum(0, keepdims=True)
            nz = joint > 0
            out[i, j] = float((joint[nz] * np.log(joint[nz] / (pw @ pl)[nz])).sum())
    return out, least


def _peak(surface, cell, shift_cells):
    """(best (dr, dc), margin over the best at least a metre away)."""
    i, j = np.unravel_index(int(np.argmax(surface)), surface.shape)
    rr, cc = np.mgrid[-shift_cells:shift_cells + 1, -shift_cells:shift_cells + 1]
    far = np.hypot(rr - (i - shift_cells), cc - (j - shift_cells)) * cell >= 1.0
    margin = float(surface[i, j] - surface[far].max()) if far.any() else 0.0
    return (int(i - shift_cells), int(j - shift_cells)), margin


def _stretch_shift(local, prior, whole, cell, s, min_margin, anchor_m, max_departure_m, depart_margin):
    """A stretch's own shift (d_row, d_col), or None where it should take the whole ride's (or none).
    ``local``: the smoothed evidence around the frame's time; ``whole``: the whole ride's shift where
    that one is distinct, else None. Where it is (anchored registration): the prior is centred on it
    (``anchor_m``, the spread of the receiver's wandering about its mean offset, instead of the
    prior around zero), the stretch may not depart from it by more than ``max_departure_m``, and its
    peak must beat the evidence at the whole ride's shift by ``depart_margin`` (a stretch departs
    only on its own evidence). Unanchored (no distinct whole-ride shift, or ``anchor_m`` 0): the
    peak under the prior around zero if it is ``min_margin`` above the best a metre away."""
    if whole is None or not anchor_m:
        (dr, dc), mg = _peak(local + prior, cell, s)
        return (dr, dc) if mg >= min_margin else None
    rr, cc = np.mgrid[-s:s + 1, -s:s + 1]
    away = np.hypot(rr - whole[0], cc - whole[1]) * cell
    score = local - 0.5 * (away / anchor_m) ** 2
    if max_departure_m is not None:
        score = np.where(away <= max_departure_m + 1e-9, score, -np.inf)
    i, j = np.unravel_index(int(np.argmax(score)), score.shape)
    best = (int(i - s), int(j - s))
    if best == tuple(whole):
        return None
    gain = float(score[i, j] - score[whole[0] + s, whole[1] + s])
    return best if gain >= depart_margin else None


def register(frames, grid, epsg, orthophoto, window_s=WINDOW_S, step_s=STEP_S, smooth_s=SMOOTH_S,
             max_shift_m=MAX_SHIFT_M, prior_m=None, min_margin=MIN_MARGIN, cells_per_sample=None,
             range_m=RANGE_M, anchor_m=ANCHOR_M, max_departure_m=MAX_DEPARTURE_M, depart_margin=DEPART_MARGIN,
             smoother=SMOOTHER, tau_s=TAU_S,
             confident=None, progress=None):
    """Per-frame shifts (whole cells) that register the frames' walkable cells to the orthophoto
    (module doc): {(sensor, frame): (d_row, d_col)} and the Registration record (shifts in metres,
    east and north). ``smoother`` "markov" (default) or "anchored"; ``prior_m``, ``cells_per_sample``
    and ``confident`` default to the chosen smoother's (MARKOV_* or the anchored rule's)."""
    if smoother not in ("markov", "anchored"):
        raise ValueError(f"smoother must be 'markov' or 'anchored', not {smoother!r}")
    markov = smoother == "markov"
    prior_m = (MARKOV_PRIOR_M if markov else PRIOR_M) if prior_m is None else prior_m
    cells_per_sample = (MARKOV_CELLS_PER_SAMPLE if markov else CELLS_PER_SAMPLE) if cells_per_sample is None \
        else cells_per_sample
    confident = (MARKOV_CONFIDENT if markov else 0.0) if confident is None else confident
    s = int(round(max_shift_m / grid.cell))
    margin = s + 1
    targets = list(frames)        # every frame gets a shift (the evidence: their cells within range_m)
    if range_m:
        frames_all, frames = frames, []
        for f in frames_all:
            near = np.hypot(grid.x0 + (f.cols + 0.5) * grid.cell - f.x, grid.y0 - (f.rows + 0.5) * grid.cell - f.y) <= range_m
            frames.append(FrameCells(f.sensor, f.frame, f.time_ns, f.rows[near], f.cols[near], f.mean[near], f.x, f.y))
    seen = np.zeros((grid.rows, grid.cols), np.uint16)
    for f in frames:
        seen[f.rows, f.cols] += 1
    labels, k = orthophoto_labels(orthophoto, grid, epsg, margin, seen=seen)
    times = np.array([f.time_ns for f in frames], np.float64) / 1e9
    t0, t1 = float(times.min()), float(times.max())
    centres = np.arange(t0, t1 + 1e-9, step_s) if t1 - t0 > window_s else np.array([(t0 + t1) / 2])
    rr, cc = np.mgrid[-s:s + 1, -s:s + 1]
    prior = -0.5 * (np.hypot(rr, cc) * grid.cell / prior_m) ** 2
    evidence, windows = [], []
    for wi, tc in enumerate(centres):
        if progress is not None:
            progress.check()
        pick = [f for f, t in zip(frames, times) if abs(t - tc) <= window_s / 2]
        if not pick:
            evidence.append(None)
            continue
        flat = np.concatenate([f.rows.astype(np.int64) * grid.cols + f.cols for f in pick])
        mean = np.concatenate([f.mean for f in pick]).astype(np.float64)
        cells, inv = np.unique(flat, return_inverse=True)
        share = np.bincount(inv, weights=mean) / np.bincount(inv)
        if confident:       # the cells whose fused state is clear; the edges' mixed cells left out
            sure = np.abs(share - 0.5) >= confident
            cells, share = cells[sure], share[sure]
        walk = share >= 0.5
        r, c = cells // grid.cols, cells % grid.cols
        if len(cells) < MIN_CELLS or walk.all() or not walk.any():
            evidence.append(None)
            windows.append({"t_s": round(tc - t0, 1), "cells": int(len(cells)), "used": False})
            continue
        mi, least = mi_surface(r, c, walk, labels, k, margin, s)
        ev = mi * least / cells_per_sample
        (dr, dc), mg = _peak(ev, grid.cell, s)
        evidence.append(ev)
        windows.append({"t_s": round(tc - t0, 1), "cells": int(len(cells)), "used": True,
                        "best_shift_m": [dc * grid.cell, -dr * grid.cell], "margin": round(mg, 2),
                        "mi_nats": round(float(mi.max()), 4)})
    used = [(tc, ev) for tc, ev in zip(centres, evidence) if ev is not None]
    reg = Registration(windows=windows, orthophoto=str(orthophoto), parameters={
        "smoother": smoother, "max_shift_m": max_shift_m, "window_s": window_s, "step_s": step_s,
        "colours": COLOURS, "prior_m": prior_m, "min_margin": min_margin, "range_m": range_m,
        "cells_per_sample": cells_per_sample, "confident": confident,
        "max_departure_m": max_departure_m,
        **({"tau_s": tau_s} if markov else {"smooth_s": smooth_s, "anchor_m": anchor_m,
                                             "depart_margin": depart_margin})})
    if not used:
        return {(f.sensor, f.frame): (0, 0) for f in targets}, reg
    whole = sum(ev for _, ev in used) + prior
    (wr, wc), wm = _peak(whole, grid.cell, s)
    whole_ok = wm >= min_margin
    reg.whole_ride = {"shift_m": [wc * grid.cell, -wr * grid.cell], "margin": round(wm, 2), "applied": bool(whole_ok)}
    shifts = {}
    if markov:
        track = _markov_track(centres, evidence, s, grid.cell, prior_m, tau_s)
        for w in reg.windows:   # the track at each stretch's centre
            i = int(np.argmin(np.abs(centres - t0 - w["t_s"])))
            w["smoothed_shift_m"] = [round(track[i, 1] * grid.cell, 3), round(-track[i, 0] * grid.cell, 3)]
        for f in targets:
            t = f.time_ns / 1e9
            dr = float(np.interp(t, centres, track[:, 0]))
            dc = float(np.interp(t, centres, track[:, 1]))
            if whole_ok and max_departure_m is not None:
                dr, dc = _within(dr, dc, wr, wc, max_departure_m / grid.cell)
            dr, dc = int(round(dr)), int(round(dc))
            shifts[(f.sensor, f.frame)] = (dr, dc)
            reg.shift_m[(f.sensor, f.frame)] = (dc * grid.cell, -dr * grid.cell)
        return shifts, reg
    cache = {}
    for f in targets:
        t = f.time_ns / 1e9
        key = round(t, 1)
        if key not in cache:
            wts = [np.exp(-0.5 * ((t - tc) / smooth_s) ** 2) for tc, _ in used]
            local = sum(w * ev for w, (_, ev) in zip(wts, used)) / max(sum(wts), 1e-12) * min(sum(wts), 1.0)
            fallback = (wr, wc) if whole_ok else (0, 0)
            cache[key] = _stretch_shift(local, prior, (wr, wc) if whole_ok else None, grid.cell, s, min_margin,
                                        anchor_m, max_departure_m, depart_margin) or fallback
        shifts[(f.sensor, f.frame)] = cache[key]
        reg.shift_m[(f.sensor, f.frame)] = (cache[key][1] * grid.cell, -cache[key][0] * grid.cell)
    return shifts, reg


def _within(dr, dc, wr, wc, radius):
    """(dr, dc) moved radially to within ``radius`` (cells) of the whole ride's shift (wr, wc)."""
    d = float(np.hypot(dr - wr, dc - wc))
    if d <= radius:
        return dr, dc
    f = radius / d
    return wr + (dr - wr) * f, wc + (dc - wc) * f


def _markov_track(centres, evidence, s, cell, sigma_m, tau_s):
    """Posterior mean shift (d_row, d_col, in cells, fractional) at each stretch centre: the shift
    taken as a first-order Gauss-Markov process on the search grid (stationary spread ``sigma_m`` per
    axis, correlation time ``tau_s``: the receiver's wandering offset), each stretch's surface its
    log-likelihood (None: no evidence), smoothed forward and backward over the whole ride."""
    x = np.arange(-s, s + 1) * cell
    n = len(centres)
    steps = np.diff(centres) if n > 1 else np.zeros(0)

    def transition(dt):
        a = float(np.exp(-dt / tau_s))
        sd = max(sigma_m * np.sqrt(max(1.0 - a * a, 1e-9)), 0.25 * cell)
        T = np.exp(-0.5 * ((x[None, :] - a * x[:, None]) / sd) ** 2)
        return T / T.sum(1, keepdims=True)
    stationary = np.exp(-0.5 * (x / sigma_m) ** 2)
    stationary = np.outer(stationary, stationary)
    like = []
    for ev in evidence:
        like.append(np.ones((2 * s + 1, 2 * s + 1)) if ev is None else np.exp(ev - ev.max()))
    alpha = [None] * n
    a = stationary * like[0]
    alpha[0] = a / a.sum()
    for k in range(1, n):
        T = transition(steps[k - 1])
        a = (T.T @ alpha[k - 1] @ T) * like[k]
        alpha[k] = a / max(a.sum(), 1e-300)
    beta = np.ones_like(alpha[-1])
    track = np.zeros((n, 2))
    rr, cc = np.mgrid[-s:s + 1, -s:s + 1]
    for k in range(n - 1, -1, -1):
        if k < n - 1:
            T = transition(steps[k])
            beta = T @ (like[k + 1] * beta) @ T.T
            beta = beta / max(beta.sum(), 1e-300)
        g = alpha[k] * beta
        g = g / max(g.sum(), 1e-300)
        track[k] = ((g * rr).sum(), (g * cc).sum())
    return track


def shifted(frames, shifts, grid_like):
    """Per sensor, a Fusion of the frames with their shifts applied (cells leaving the grid dropped)."""
    fusions = {}
    for f in frames:
        fu = fusions.setdefault(f.sensor, grid_like.empty_like())
        dr, dc = shifts.get((f.sensor, f.frame), (0, 0))
        w = fu.range_weights(f.rows, f.cols, f.x, f.y)      # the range, from where the frame was placed
        r, c = f.rows + dr, f.cols + dc
        ok = (r >= 0) & (r < fu.rows) & (c >= 0) & (c < fu.cols)
        fu.add_cells(r[ok], c[ok], f.mean[ok], weight=w[ok])
    return fusions
