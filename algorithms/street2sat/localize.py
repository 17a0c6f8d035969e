"""Localize street images against a tile map: the orchestrator.

1. The tile map (``tilemap.py``) and the query frames (``frames.py``): a
   session's frames or a folder of images; both models turn each image into a
   generated satellite view and the landmarks it shows.
2. A matcher per query. ``thesis`` (``thesis.py``, as published): NCC of the
   generated view over the mosaic inside the tiles sharing a landmark.
   ``improved`` (default): candidates of the camera position from the ground
   map (``ground_candidates.py``) or, with ``use_ground=False`` or an older
   tile map, from the generated map (``generated_view.py``); a query without a
   heading tries 8; the landmark agreement term, the GNSS prior radius, and the
   multi-tile refinement (``candidates.py``) make them a position.
3. Optional sequence smoothing along the route (``smoothing.py``).
4. ``run_localization`` adds the reference, the evaluation, the output layer
   and the report (``report.py``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..progress import SILENT, UserError
from .candidates import Estimates, refine
from .confidence import load_calibration, point_features
from .frames import generate_views, query_frames
from .generated_view import GeneratedViewMatcher
from .ground import GROUND_RES
from .ground_candidates import GroundCandidates
from .models import Generator, LandmarkModel
from .report import (Evaluation, Reference, confidence_figures, evaluate, reference_positions, write_points,
                     write_report)
from .smoothing import interpolate_skipped, viterbi
from .stitch import STITCH_AHEAD_M, STITCH_BACK_M, SlidingPool, walk_positions
from .thesis import thesis_match
from .tilemap import load_tilemap

METHODS = ("thesis", "improved")
ALL_HEADINGS = np.arange(0.0, 360.0, 45.0)   # tried when a query has no heading


@dataclass
class Options:
    method: str = "improved"
    smooth: bool = None            # Viterbi sequence smoothing along the route; None: on for a time-ordered session
    use_landmarks: bool = True     # landmark agreement term (improved)
    use_ground: bool = True        # improved: match the projected ground (ground.py), not the generated view
    prior_radius_m: float = 0.0    # GNSS prior: only tiles within this radius (0 = off)
    top_k: int = 40                # candidates per frame kept for refinement / smoothing
    refine_radius_m: float = 6.0   # multi-tile refinement: tiles this close to the winner
    temperature: float = 0.02      # score scale of the refinement weights
    landmark_weight: float = 0.05
    # Viterbi settings chosen on held-out seeds 11-14 (not the evaluation seeds 3, 4, 7, 9)
    max_speed_mps: float = 5.0     # motion model: fastest plausible speed between frames
    jump_log_prob: float = -40.0   # motion model: log-probability of a jump (relocalization)
    smooth_temperature: float = 0.2  # score scale of the Viterbi emissions
    coast_score: float = 0.2       # Viterbi emission of a frame the path skips (its position interpolated)
    exhaustive_ground: bool = False  # ground match over the whole map (ground.GroundMatcher), not the two-stage search
    dead_reckoning: bool = True    # smoothing: frames it skips follow the route's shape (headings), not a straight line
    # chosen on the tuning worlds (scripts/eval_street2sat.py; 0, 1, 2, 4 m tried: 1 m best pooled mean and share < 10 m)
    lateral_sigma_m: float = 1.0   # smoothing: sideways tolerance of the motion along the headings (0: speed limit only)
    # multi-frame queries (stitch.py): ground projections of the frames within this walk (m) before / after each
    # frame of a time-ordered session with headings and speed, pooled into its query square (0 and 0: single frame)
    stitch_back_m: float = STITCH_BACK_M
    stitch_ahead_m: float = STITCH_AHEAD_M
    confidence: bool = True        # the per-point confidence (confidence.py); off while calibrating it
    calibration: str = None        # confidence calibration JSON (None: the shipped models/street2sat_confidence.json)


@dataclass
class Localization:
    """Per query (in the query's frame order) and for the run."""
    lat: np.ndarray            # estimate (EPSG:4326), NaN where not localized
    lon: np.ndarray
    x: np.ndarray              # estimate in the tile map's metric CRS
    y: np.ndarray
    score: np.ndarray
    tile: np.ndarray           # 1-based tile number, 0 where not localized
    flag: list                 # why an estimate may be unreliable; empty when none
    landmarks: list            # comma-separated landmark classes seen
    frame: np.ndarray
    time_ns: np.ndarray
    file: list
    gnss_lat: np.ndarray       # the query's own GNSS, NaN without
    gnss_lon: np.ndarray
    candidates: list           # improved: candidates.Candidates per query, best first (None where not matched)
    confidence: np.ndarray     # improved: estimated probability of being within 10 m (confidence.py), NaN without
    ambiguous: np.ndarray      # improved: a rival place scores nearly as well as the best match
    chosen: np.ndarray         # improved: the candidate each point stands on (0: best, -1: interpolated by smoothing)
    seconds_per_query: float   # matching time, models excluded
    tiles: int
    method: str
    crs_epsg: int
    warnings: list = field(default_factory=list)   # run-level: what the user must know about the result


NO_CANDIDATE_IN_PRIOR = "no candidate inside the GNSS prior radius"


def refuse_positions_outside_prior(est, *, n_with_prior: int) -> list:
    """When most queries with a GNSS prior found no candidate inside it, the
    tile map does not cover where they were taken (another world, another
    street): their positions would be confident and wrong, so they are marked
    not localized, and a warning says so. Returns the warnings."""
    outside = [i for i, f in enumerate(est.flags) if NO_CANDIDATE_IN_PRIOR in f]
    if not n_with_prior or len(outside) * 2 <= n_with_prior:
        return []
    for i in outside:
        est.x[i] = est.y[i] = est.score[i] = np.nan
        est.tile[i] = 0
        est.flag(i, "not localized")
    return [f"{len(outside)} of {n_with_prior} query images have no tile-map candidate inside the GNSS "
            "prior radius: the tile map does not cover where they were taken (another area or world?). "
            "They are marked not localized; build the tile map from a recording of this route."]


def localize(source, tilemap_path, *, options=None, generator_path=None, landmarks_path=None, stream="stereo",
             generate=None, progress=SILENT):
    """Localize every image of ``source`` (a session GeoPackage or a folder of images). ``generate``:
    how the views are made (default frames.generate_views; algorithms/scaling makes them on Dask)."""
    opt = options or Options()
    if opt.method not in METHODS:
        raise UserError(f"METHOD must be one of {', '.join(METHODS)}, not {opt.method!r}.")
    tm = load_tilemap(tilemap_path)
    gen, lm = Generator(generator_path or None), LandmarkModel(landmarks_path or None)
    if gen.px != int(tm.info["tile_px"]):
        raise UserError(f"The generator makes {gen.px} px views but the tile map's tiles are "
                        f"{tm.info['tile_px']} px: use the generator the tile map was built with.")
    query = query_frames(source, stream=stream)
    n = len(query)
    progress(0.02, f"{n} query images, {tm.count} tiles")
    generated = (generate or generate_views)(query.paths, generator=gen, landmarks=lm,
                                             progress=progress.sub(0.02, 0.6))
    if not generated.ok.any():
        raise UserError(f"None of the {n} query images decodes (first: {query.paths[0]}).")
    est = Estimates.empty(n)
    for i in range(n):
        if not generated.ok[i]:
            est.flags[i] = "image does not decode"
        elif not generated.seen[i]:
            est.flags[i] = "no landmark seen"
    warnings = []
    confidence, ambiguous, chosen = np.full(n, np.nan), np.zeros(n, bool), np.zeros(n, int)
    smooth = opt.smooth if opt.smooth is not None else time_ordered(query)
    if opt.method == "thesis":
        timings, cands = _thesis(tm, generated, est, progress.sub(0.6, 0.95)), [None] * n
    else:
        timings, cands = _improved(tm, query, generated, opt, est, progress.sub(0.6, 0.9))
        if smooth:
            progress(0.9, "sequence smoothing")
            chosen = _smooth(tm, query, generated, cands, opt, est)
        with_prior = generated.ok & np.isfinite(query.lat) & np.isfinite(query.lon)
        warnings = refuse_positions_outside_prior(est, n_with_prior=int(with_prior.sum())
                                                  if opt.prior_radius_m > 0 else 0)
        for text in warnings:
            progress.log(f"Warning: {text}")
        features = point_features(cands=cands, chosen=chosen, x=est.x, y=est.y, time_ns=query.time_ns)
        ambiguous = features.ambiguous
        if opt.confidence:
            mode = "smoothed" if smooth else ("session" if time_ordered(query) else "loose")
            confidence = load_calibration(opt.calibration).probability(features, mode)
    lat, lon = tm.to_wgs84(np.nan_to_num(est.x), np.nan_to_num(est.y))
    failed = ~np.isfinite(est.x)
    lat[failed], lon[failed] = np.nan, np.nan
    progress(1.0, "localized")
    return Localization(lat=lat, lon=lon, x=est.x, y=est.y, score=est.score, tile=est.tile, flag=est.flags,
                        landmarks=[",".join(map(str, s)) for s in generated.seen], frame=query.frame,
                        time_ns=query.time_ns, file=[str(p) for p in query.paths], gnss_lat=query.lat,
                        gnss_lon=query.lon, candidates=cands, confidence=confidence, ambiguous=ambiguous,
                        chosen=chosen,
                        seconds_per_query=float(np.mean(timings)) if timings else float("nan"), tiles=tm.count,
                        method=opt.method, crs_epsg=tm.crs_epsg, warnings=warnings)


def _thesis(tm, generated, est, progress):
    """The thesis's match of every decoded query; returns the time of each."""
    tx, ty = tm.tiles["x"].astype(float), tm.tiles["y"].astype(float)
    decoded = np.nonzero(generated.ok)[0]
    timings = []
    for k, i in enumerate(decoded):
        t0 = time.perf_counter()
        m = thesis_match(tm, generated.views[i], generated.seen[i])
        timings.append(time.perf_counter() - t0)
        est.tile[i], est.score[i] = m.tile, m.score
        est.x[i], est.y[i] = tx[m.tile - 1], ty[m.tile - 1]
        if m.whole_map and not est.flags[i]:
            est.flags[i] = "no landmark seen"
        progress((k + 1) / len(decoded), None)
    return timings


def _improved(tm, query, generated, opt, est, progress):
    """Candidates of every decoded query, inside the GNSS prior radius when one is
    set, refined into its estimate. Returns (time of each, candidates per query)."""
    weight = opt.landmark_weight if opt.use_landmarks else 0.0
    if opt.use_ground and tm.ground is not None:
        matcher = GroundCandidates(tm, top_k=opt.top_k, landmark_weight=weight, exhaustive=opt.exhaustive_ground)
        items = matcher.query_items(query.paths, progress.sub(0, 1 / 6))
    else:
        matcher = GeneratedViewMatcher(tm, top_k=opt.top_k, landmark_weight=weight)
        items = generated.views
    gx, gy = tm.to_metric(np.nan_to_num(query.lat), np.nan_to_num(query.lon))
    has_gnss = np.isfinite(query.lat) & np.isfinite(query.lon)
    known = np.isfinite(query.heading)
    decoded = np.nonzero(generated.ok)[0]
    for i in np.nonzero(generated.ok & ~known)[0]:
        est.flag(i, "no heading: 8 headings tried")
    timings, cands = [], [None] * len(query)
    stitched = _stitched_queries(matcher, items, query, generated.ok & known, opt)
    for k, i in enumerate(decoded):
        t0 = time.perf_counter()
        headings = np.array([query.heading[i]]) if known[i] else ALL_HEADINGS
        if stitched is not None and stitched[i] is not None:
            c = matcher.candidates_of([stitched[i]()], generated.seen[i])
        else:
            c = matcher.candidates(items[i], headings, generated.seen[i])
        if opt.prior_radius_m > 0 and has_gnss[i]:
            inside = np.hypot(c.x - gx[i], c.y - gy[i]) <= opt.prior_radius_m
            if inside.any():
                c = c.where(inside)
            else:
                est.flag(i, NO_CANDIDATE_IN_PRIOR)
        cands[i] = c.best_first()
        if len(cands[i]):
            est.set(i, refine(cands[i], 0, radius_m=opt.refine_radius_m, temperature=opt.temperature))
        timings.append(time.perf_counter() - t0)
        progress((k + 1) / len(decoded), None)
    return timings, cands


def _stitched_queries(matcher, items, query, usable, opt):
    """Multi-frame queries (``stitch.py``) of a time-ordered session on the ground path: per frame a
    function making its pooled square (the neighbours' projections, each made once, placed along the
    dead-reckoned walk), None for frames without a heading; None when the session has no walk
    (loose images, unknown headings or speeds) or stitching is off."""
    if not isinstance(matcher, GroundCandidates) or (opt.stitch_back_m <= 0 and opt.stitch_ahead_m <= 0):
        return None
    if not time_ordered(query):
        return None
    walk = walk_positions(query.time_ns, query.heading, query.speed)
    if walk is None:
        return None
    n_px = int(round(2 * matcher.projector.half_m / GROUND_RES))
    pool = SlidingPool(walk, n_px, GROUND_RES, lambda j: matcher.projector.project(*items[j], query.heading[j]),
                       query.time_ns, usable, opt.stitch_back_m, opt.stitch_ahead_m)
    return [(lambda i=i: pool.square(i)) if usable[i] else None for i in range(len(query))]


def time_ordered(query):
    """Whether the query is a time-ordered session (every frame timed), not a folder of loose images."""
    return len(query) > 1 and bool(np.all(np.asarray(query.time_ns) > 0))


def _smooth(tm, query, generated, cands, opt, est):
    """Viterbi along the frames that have candidates; the frames it skips are interpolated.
    Returns the candidate each query's point stands on (-1: interpolated)."""
    order = [i for i in np.nonzero(generated.ok)[0] if cands[i] is not None and len(cands[i])]
    path = np.array(viterbi([cands[i] for i in order], query.time_ns[order], opt,
                            heading_deg=query.heading[order] if opt.lateral_sigma_m > 0 else None), int)
    chosen = np.zeros(len(query), int)
    chosen[np.array(order, int)] = path
    for i, j in zip(order, path):
        if j >= 0:
            est.set(i, refine(cands[i], j, radius_m=opt.refine_radius_m, temperature=opt.temperature))
    interpolate_skipped(order=np.array(order, int), path=path, time_ns=query.time_ns, estimates=est,
                        tile_x=tm.tiles["x"].astype(float), tile_y=tm.tiles["y"].astype(float),
                        heading_deg=query.heading if opt.dead_reckoning else None)
    return chosen


@dataclass
class LocalizationRun:
    result: Localization
    evaluation: Evaluation
    reference: str       # where the reference positions come from
    report: dict         # the report's figures and settings, as the JSON report holds them
    report_json: str = None
    report_html: str = None


def run_localization(source, tilemap_path, *, options, output=None, report=None, truth=None, generator_path=None,
                     landmarks_path=None, generate=None, progress=SILENT):
    """localize + reference + evaluation + output layer (``output``) + report (``report``: JSON, HTML beside it).
    ``source``: one query, or a list of sessions, each localized (and smoothed) on its own, in one layer and report."""
    sources = source if isinstance(source, (list, tuple)) else [source]
    runs = [localize(s, tilemap_path, options=options, generator_path=generator_path, landmarks_path=landmarks_path,
                     generate=generate, progress=progress.sub(0.95 * k / len(sources), 0.95 * (k + 1) / len(sources)))
            for k, s in enumerate(sources)]
    references = [reference_positions(r, truth) for r in runs]
    result, reference = _concatenated(runs), references[0]
    if len(runs) > 1:
        source = ";".join(map(str, sources))
        reference = Reference(lat=np.concatenate([r.lat for r in references]),
                              lon=np.concatenate([r.lon for r in references]), name=reference.name)
    evaluation = evaluate(result, reference)
    figures = {**evaluation.figures(), **confidence_figures(result.confidence, result.ambiguous, evaluation.errors_m),
               "method": options.method, "smooth": "auto" if options.smooth is None else options.smooth,
               "prior_radius_m": options.prior_radius_m, "use_landmarks": options.use_landmarks,
               "multi_frame": {"before_m": options.stitch_back_m, "after_m": options.stitch_ahead_m},
               "reference": reference.name, "tiles": result.tiles, "seconds_per_query": result.seconds_per_query,
               "tilemap": str(tilemap_path), "source": str(source)}
    if output:
        write_points(output, result=result, reference=reference, errors=evaluation.errors_m)
    run = LocalizationRun(result=result, evaluation=evaluation, reference=reference.name, report=figures)
    if report:
        run.report_json, run.report_html = write_report(report, figures, evaluation.errors_m,
                                                        confidence=result.confidence)
    return run


def _concatenated(runs):
    """The Localizations of several queries on one tile map as one, query after query."""
    if len(runs) == 1:
        return runs[0]
    first, joined = runs[0], {}
    for name in Localization.__dataclass_fields__:
        values = [getattr(r, name) for r in runs]
        if isinstance(values[0], np.ndarray):
            joined[name] = np.concatenate(values)
        elif isinstance(values[0], list):
            joined[name] = [v for part in values for v in part]
    counts = [len(r.frame) for r in runs]
    timed = [(r.seconds_per_query, n) for r, n in zip(runs, counts) if np.isfinite(r.seconds_per_query)]
    seconds = sum(t * n for t, n in timed) / sum(n for _, n in timed) if timed else float("nan")
    return Localization(**joined, seconds_per_query=seconds, tiles=first.tiles, method=first.method,
                        crs_epsg=first.crs_epsg)
