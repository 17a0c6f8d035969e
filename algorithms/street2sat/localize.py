"""Localize street images against a tile map.

``thesis`` (METHOD.md §5, as published): the landmarks seen in the query give
the tile set V (tiles that saw any of them); the generated view S is matched
against the mosaic by normalised cross-correlation
R(x, y) = sum S*I / sqrt(sum S^2 * sum I^2) (OpenCV TM_CCORR_NORMED),
searched only at positions inside V's tiles (the whole mosaic when no landmark
is seen: flagged); the best (x, y) gives TileNumber = (y // step) * row_steps +
x // step + 1, and the lookup layer gives its position.

``improved`` (default, ``use_ground``): the query image is projected onto the
ground with the monocular depth model, north-up with its heading (8 headings
without one), and matched by masked NCC against the tile map's ground map
(``ground.py``): a descriptor shortlist of places near the mapped route, then
exact NCC around them (``ground_search.py``; ``exhaustive_ground``: over the
whole map); the peaks are camera positions. Then the same landmark term,
prior radius, refinement and smoothing as below.

``improved`` with ``use_ground=False`` (and tile maps without a ground map):
the generated view is turned north-up with the query's heading
(GNSS course / IMU; without one, 8 headings are tried) so a query running
the other way sees the same ground as the mapping frame; each tile is a
zero-mean, unit-norm descriptor of its north-up view (a 16 x 16 disc), so one
matrix product gives the Pearson NCC against every tile (an IVF index keeps
it sub-linear on big maps, see ``index.py``); optional landmark agreement
and GNSS prior radius; multi-tile refinement (score-weighted mean of the
best tiles near the winner); optional sequence smoothing: Viterbi over the
best candidates of each frame with a motion model (speed limit between
frames), where a frame whose candidates all miss can be skipped and its
position interpolated. The position of a tile is the centre of the ground square it shows,
so the camera is put back VIEW_AHEAD_M behind it along the query heading.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..progress import SILENT, UserError
from .views import camera_from_footprint, disc_mask, to_north_up

METHODS = ("thesis", "improved")
DESC_PX = 16


@dataclass
class Options:
    method: str = "improved"
    smooth: bool = False           # Viterbi sequence smoothing along the route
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


def descriptors(views_north, px=DESC_PX):
    """(N, s, s, 3) north-up views -> (N, D) zero-mean unit-norm descriptors of the inscribed disc."""
    small = np.stack([cv2.resize(v, (px, px), interpolation=cv2.INTER_AREA) for v in views_north])
    mask = disc_mask(px, margin=0.5)
    d = small[:, mask, :].reshape(len(small), -1).astype(np.float32)
    d -= d.mean(axis=1, keepdims=True)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
    return d


@dataclass
class Query:
    paths: list
    frame: np.ndarray
    time_ns: np.ndarray
    heading: np.ndarray             # NaN when unknown
    gnss_lat: np.ndarray            # NaN when unknown
    gnss_lon: np.ndarray
    flags: list = field(default_factory=list)


def read_query(source, stream="stereo"):
    """A session GeoPackage (its frames_<stream>) or a folder of images."""
    from pathlib import Path
    source = Path(source)
    if source.is_dir():
        exts = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"}
        paths = sorted(p for p in source.iterdir() if p.suffix.lower() in exts)
        if not paths:
            raise UserError(f"The folder {source} holds no images (.png, .jpg, .tif, .bmp).")
        n = len(paths)
        nan = np.full(n, np.nan)
        return Query(paths, np.arange(n), np.full(n, -1, np.int64), nan, nan.copy(), nan.copy(), [""] * n)
    from .tilemap import session_frames
    fr = session_frames(source, stream)
    n = len(fr["path"])
    if n == 0:
        raise UserError(f"{source} has no frames in frames_{stream}.")
    return Query(fr["path"], fr["frame"], fr["time_ns"], np.asarray(fr["heading"], float), fr["lat"], fr["lon"],
                 [""] * n)


def _to_metric(tm, lat, lon):
    from pyproj import Transformer
    x, y = Transformer.from_crs(4326, int(tm.info["crs_epsg"]), always_xy=True).transform(lon, lat)
    return np.asarray(x, float), np.asarray(y, float)


def _to_wgs84(tm, x, y):
    from pyproj import Transformer
    lon, lat = Transformer.from_crs(int(tm.info["crs_epsg"]), 4326, always_xy=True).transform(x, y)
    return np.asarray(lat, float), np.asarray(lon, float)


def thesis_match(tm, view, seen):
    """One query, METHOD.md §5. Returns (tile number, score, searched whole map?)."""
    step, rs = int(tm.info["step"]), int(tm.info["row_steps"])
    img = tm.mosaic.astype(np.float32)
    r = cv2.matchTemplate(img, view.astype(np.float32), cv2.TM_CCORR_NORMED)
    ys, xs = np.mgrid[0:r.shape[0], 0:r.shape[1]]
    number = (ys // step) * rs + xs // step + 1
    valid = number <= tm.count
    V = [i + 1 for i, lms in enumerate(tm.landmarks) if lms & set(seen)]
    whole = not V
    if V:
        valid &= np.isin(number, V)
    r = np.where(valid, r, -np.inf)
    y, x = np.unravel_index(int(np.argmax(r)), r.shape)
    return int((y // step) * rs + x // step + 1), float(r[y, x]), whole


def localize(source, tilemap_path, options=None, generator_path=None, landmarks_path=None,
             stream="stereo", progress=SILENT):
    """Localize every image of ``source``. Returns a dict of per-query arrays:
    lat, lon (estimate), score, tile, flag, candidates, seconds_per_query, plus ``gnss_lat``/``gnss_lon``,
    ``frame``, ``time_ns``, ``file``."""
    from .models import Generator, LandmarkModel
    from .tilemap import load_tilemap, run_models
    opt = options or Options()
    if opt.method not in METHODS:
        raise UserError(f"METHOD must be one of {', '.join(METHODS)}, not {opt.method!r}.")
    tm = load_tilemap(tilemap_path)
    gen = Generator(generator_path or None)
    lm = LandmarkModel(landmarks_path or None)
    if gen.px != int(tm.info["tile_px"]):
        raise UserError(f"The generator makes {gen.px} px views but the tile map's tiles are "
                        f"{tm.info['tile_px']} px: use the generator the tile map was built with.")
    q = read_query(source, stream)
    n = len(q.paths)
    progress(0.02, f"{n} query images, {tm.count} tiles")
    ok, views, seen = run_models(q.paths, gen, lm, progress.sub(0.02, 0.6))
    if not ok.any():
        raise UserError(f"None of the {n} query images decodes (first: {q.paths[0]}).")
    est_x, est_y = np.full(n, np.nan), np.full(n, np.nan)
    score, tile = np.full(n, np.nan), np.zeros(n, int)
    flags = list(q.flags)
    for i in np.nonzero(~ok)[0]:
        flags[i] = "image does not decode"
    for i in np.nonzero(ok)[0]:
        if not seen[i]:
            flags[i] = "no landmark seen"
    tx, ty = tm.tiles["x"].astype(float), tm.tiles["y"].astype(float)
    gx, gy = _to_metric(tm, np.nan_to_num(q.gnss_lat), np.nan_to_num(q.gnss_lon))
    has_gnss = np.isfinite(q.gnss_lat) & np.isfinite(q.gnss_lon)
    timings = []
    cand = [None] * n
    if opt.method == "thesis":
        for k, i in enumerate(np.nonzero(ok)[0]):
            t0 = time.perf_counter()
            number, s, whole = thesis_match(tm, views[i], seen[i])
            timings.append(time.perf_counter() - t0)
            tile[i], score[i] = number, s
            est_x[i], est_y[i] = tx[number - 1], ty[number - 1]
            if whole and not flags[i]:
                flags[i] = "no landmark seen"
            progress.sub(0.6, 0.95)((k + 1) / ok.sum(), None)
    else:
        ground = opt.use_ground and tm.ground is not None
        matcher = GroundCandidates(tm, opt) if ground else ImprovedMatcher(tm, opt)
        items = views
        if ground:
            items = matcher.query_items(q.paths, progress.sub(0.6, 0.65))
        known = np.isfinite(q.heading)
        for i in np.nonzero(ok & ~known)[0]:
            flags[i] = "; ".join(f for f in (flags[i], "no heading: 8 headings tried") if f)
        for k, i in enumerate(np.nonzero(ok)[0]):
            t0 = time.perf_counter()
            headings = np.array([q.heading[i]] if known[i] else np.arange(0.0, 360.0, 45.0))
            nearest, s, cx, cy = matcher.candidates(items[i], headings, seen[i])
            if opt.prior_radius_m > 0 and has_gnss[i]:
                inside = np.hypot(cx - gx[i], cy - gy[i]) <= opt.prior_radius_m
                if not inside.any():
                    flags[i] = "; ".join(f for f in (flags[i], "no candidate inside the GNSS prior radius") if f)
                else:
                    s, nearest, cx, cy = s[inside], nearest[inside], cx[inside], cy[inside]
            order = np.argsort(-s)
            cand[i] = (nearest[order], s[order], cx[order], cy[order])
            if len(order):
                est_x[i], est_y[i], tile[i], score[i] = _refine(cand[i], 0, opt)
            timings.append(time.perf_counter() - t0)
            progress.sub(0.6, 0.9)((k + 1) / ok.sum(), None)
        if opt.smooth:
            progress(0.9, "sequence smoothing")
            order = [i for i in np.nonzero(ok)[0] if cand[i] is not None and len(cand[i][0])]
            path = np.array(viterbi([cand[i] for i in order], q.time_ns[order], opt), int)
            for i, j in zip(order, path):
                if j >= 0:
                    est_x[i], est_y[i], tile[i], score[i] = _refine(cand[i], j, opt)
            _interpolate_skipped(np.array(order, int), path, q.time_ns, est_x, est_y, tile, score, flags, tx, ty)
    lat, lon = _to_wgs84(tm, np.nan_to_num(est_x), np.nan_to_num(est_y))
    failed = ~np.isfinite(est_x)
    lat[failed], lon[failed] = np.nan, np.nan
    progress(1.0, "localized")
    return {"lat": lat, "lon": lon, "x": est_x, "y": est_y, "score": score, "tile": tile, "flag": flags,
            "landmarks": [",".join(map(str, s)) for s in seen], "frame": q.frame, "time_ns": q.time_ns,
            "file": [str(p) for p in q.paths], "gnss_lat": q.gnss_lat, "gnss_lon": q.gnss_lon,
            "seconds_per_query": float(np.mean(timings)) if timings else float("nan"),
            "tiles": tm.count, "method": opt.method, "crs_epsg": int(tm.info["crs_epsg"]), "candidates": cand}


class ImprovedMatcher:
    """Candidates of one query view for the improved method. Small maps: NCC of
    the north-up view over the whole generated map (exact; FFT in OpenCV).
    Maps whose generated map exceeds GLOBAL_MAX_PX: the descriptor index
    (IVF above IVF_MIN_TILES tiles) picks the best ``coarse_k`` tiles, and the
    NCC runs in windows of the generated map around them only."""
    GLOBAL_MAX_PX = 2_000_000
    WINDOW_M = 24.0
    COARSE_K = 8

    def __init__(self, tm, opt, desc=None):
        from .composite import inner_px
        self.tm, self.opt = tm, opt
        self.ahead = float(tm.info["view"]["ahead_m"])
        view_res = float(tm.info["view"]["side_m"]) / int(tm.info["tile_px"])
        self.comp = tm.composite
        self.t_px = inner_px(int(tm.info["tile_px"]), view_res)
        self.comp.prepare(self.t_px)
        self.n_small = int(round(int(tm.info["tile_px"]) * view_res / self.comp.res))
        self.lo = (self.n_small - self.t_px) // 2
        self.fx = tm.tiles["footprint_x"].astype(float)
        self.fy = tm.tiles["footprint_y"].astype(float)
        from scipy.spatial import cKDTree
        self.tree = cKDTree(np.column_stack([self.fx, self.fy]))
        self.index = None
        self.coarse_k = self.COARSE_K
        if self.comp.rgb.shape[0] * self.comp.rgb.shape[1] > self.GLOBAL_MAX_PX:
            from .index import DescriptorIndex
            self.index = DescriptorIndex(descriptors(tm.views_north) if desc is None else desc)

    def candidates(self, view, headings, seen=()):
        from .composite import match, match_windows
        north = [to_north_up(view, h) for h in headings]
        templates = [cv2.resize(v, (self.n_small, self.n_small), interpolation=cv2.INTER_AREA)
                     [self.lo:self.lo + self.t_px, self.lo:self.lo + self.t_px] for v in north]
        if self.index is None:
            s, which, px_, py_ = match(self.comp, templates, top_k=self.opt.top_k)
        else:
            ids, sc = self.index.scores(descriptors(north))
            best = ids[np.argsort(-sc.max(axis=0))[:self.coarse_k]]
            s, which, px_, py_ = match_windows(self.comp, templates, self.fx[best], self.fy[best],
                                               self.WINDOW_M, top_k=self.opt.top_k)
        hq = np.asarray(headings, float)[which]
        cx, cy = camera_from_footprint(px_, py_, hq, self.ahead)   # camera put back behind the square
        nearest = self.tree.query(np.column_stack([px_, py_]))[1] if len(px_) else np.zeros(0, int)
        return np.asarray(nearest, int), s + _landmark_term(self.tm, self.opt, nearest, seen), cx, cy


def _landmark_term(tm, opt, nearest, seen):
    """Improved-method bonus: Jaccard agreement of the query's landmarks with the nearest tile's."""
    if not (opt.use_landmarks and seen):
        return 0.0
    qs = set(seen)
    return opt.landmark_weight * np.array([len(qs & tm.landmarks[j]) / len(qs | tm.landmarks[j]) for j in nearest])


class GroundCandidates:
    """Candidates of one query for the improved method from the ground map:
    the query's ground projection per heading tried, matched by masked NCC:
    two-stage search (``ground_search.GroundSearch``: a descriptor shortlist
    near the mapped route, exact NCC around it), or with ``exhaustive_ground``
    over the whole map (``ground.GroundMatcher``); the camera position comes out directly."""

    def __init__(self, tm, opt):
        from scipy.spatial import cKDTree

        from .ground import GroundMatcher, GroundProjector
        from .ground_search import GroundSearch
        self.tm, self.opt = tm, opt
        self.projector = GroundProjector.for_tilemap(tm.info)
        xy = (tm.tiles["x"].astype(float), tm.tiles["y"].astype(float))
        if opt.exhaustive_ground:
            self.matcher = GroundMatcher(tm.ground, self.projector.half_m)
        else:
            self.matcher = GroundSearch(tm.ground, xy, self.projector.half_m)
        self.tree = cKDTree(np.column_stack(xy))

    def query_items(self, paths, progress=SILENT):
        """Per query: (image, depth), None where the image does not decode."""
        imgs, depths, ok = self.projector.images(paths, progress)
        return [(im, d) if o else None for im, d, o in zip(imgs, depths, ok)]

    def candidates(self, item, headings, seen=()):
        img, depth = item
        proj = [self.projector.project(img, depth, h) for h in headings]
        s, _, cx, cy = self.matcher.candidates(proj, self.opt.top_k)
        nearest = self.tree.query(np.column_stack([cx, cy]))[1] if len(cx) else np.zeros(0, int)
        return np.asarray(nearest, int), s + _landmark_term(self.tm, self.opt, nearest, seen), cx, cy


def _refine(c, j, opt):
    """Score-weighted mean of the candidate positions within refine_radius of candidate j."""
    top, s, cx, cy = c
    near = np.hypot(cx - cx[j], cy - cy[j]) <= opt.refine_radius_m
    w = np.exp((s[near] - s[j]) / opt.temperature)
    return (float(np.sum(w * cx[near]) / w.sum()), float(np.sum(w * cy[near]) / w.sum()),
            int(top[j]) + 1, float(s[j]))


def viterbi(cands, time_ns, opt):
    """Best candidate index per frame, -1 where the path coasts. Emissions score /
    smooth_temperature; transitions free up to max_speed * dt, Gaussian beyond (sigma
    3 m), floored at jump_log_prob. A frame whose candidates all miss the true place
    (the shortlist of ``ground_search`` can miss it) would force a jump or a wrong
    track, so every frame also offers "coast" states: the previous frame's best
    states carried over with their position and time and the emission coast_score,
    so the path skips the frame and the speed limit counts from the carried time."""
    if not cands:
        return []
    t = np.asarray(time_ns, float) / 1e9
    if not np.all(t > 0):
        t = np.arange(len(cands), dtype=float)
    _, s, x, y = cands[0]
    # the states of the current frame: position, time of their frame, candidate (-1: coasting), score
    x, y, ts, ref, delta = x, y, np.full(len(s), t[0]), np.arange(len(s)), s / opt.smooth_temperature
    steps = [(ref, None)]
    for k in range(1, len(cands)):
        _, s, cx, cy = cands[k]
        d = np.hypot(cx[None, :] - x[:, None], cy[None, :] - y[:, None])
        excess = np.maximum(d - opt.max_speed_mps * np.maximum(t[k] - ts, 1e-3)[:, None], 0.0)
        total = delta[:, None] + np.maximum(-0.5 * (excess / 3.0) ** 2, opt.jump_log_prob)
        back = np.argmax(total, axis=0)
        carried = np.argsort(-delta)[:opt.top_k]
        x, y = np.concatenate([cx, x[carried]]), np.concatenate([cy, y[carried]])
        ts = np.concatenate([np.full(len(s), t[k]), ts[carried]])
        ref = np.concatenate([np.arange(len(s)), np.full(len(carried), -1)])
        delta = np.concatenate([total[back, np.arange(len(s))] + s / opt.smooth_temperature,
                                delta[carried] + opt.coast_score / opt.smooth_temperature])
        steps.append((ref, np.concatenate([back, carried])))
    j, path = int(np.argmax(delta)), []
    for ref, back in reversed(steps):
        path.append(int(ref[j]))
        if back is not None:
            j = int(back[j])
    return path[::-1]


def _interpolate_skipped(order, path, time_ns, est_x, est_y, tile, score, flags, tx, ty):
    """Frames the smoothed path coasted through: position interpolated in time between
    the frames it kept, the nearest tile, no score, flagged."""
    skipped, kept = order[path < 0], order[path >= 0]
    if not len(skipped) or not len(kept):
        return
    t = np.asarray(time_ns, float)
    t = t if np.all(t[order] > 0) else np.arange(len(t), dtype=float)
    for est in (est_x, est_y):
        est[skipped] = np.interp(t[skipped], t[kept], est[kept])
    tile[skipped] = np.argmin(np.hypot(tx[None] - est_x[skipped, None], ty[None] - est_y[skipped, None]), axis=1) + 1
    score[skipped] = np.nan
    for i in skipped:
        flags[i] = "; ".join(f for f in (flags[i], "smoothing: interpolated between neighbouring frames") if f)


def write_points(path, result, ref_lat, ref_lon, errors):
    """The estimated positions as a GeoPackage point layer ``localized`` (EPSG:4326)."""
    from pathlib import Path

    from ..geopackage import atomic_gpkg, ogr_modules, write_columns
    path = Path(path)
    if path.suffix.lower() != ".gpkg":
        raise UserError(f"OUTPUT must be a GeoPackage (.gpkg), not {path.name}.")
    n = len(result["frame"])
    cols = {"frame": np.asarray(result["frame"], np.int64), "host_time_ns": np.asarray(result["time_ns"], np.int64),
            "method": np.array([result["method"]] * n, dtype=object),
            "tile": np.asarray(result["tile"], np.int64), "score": np.asarray(result["score"], float),
            "error_m": np.asarray(errors, float), "flag": np.array(result["flag"], dtype=object),
            "landmarks": np.array(result["landmarks"], dtype=object),
            "lat": np.asarray(result["lat"], float), "lon": np.asarray(result["lon"], float),
            "ref_lat": np.asarray(ref_lat, float), "ref_lon": np.asarray(ref_lon, float),
            "file": np.array(result["file"], dtype=object)}
    ogr, _ = ogr_modules()
    with atomic_gpkg(path) as tmp:
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(tmp))
        try:
            write_columns(ds, "localized", cols, (cols["lon"], cols["lat"]))
        finally:
            ds = None
    return str(path)


def run_localization(source, tilemap_path, options, output=None, report=None, truth=None,
                     generator_path=None, landmarks_path=None, progress=SILENT):
    """localize + reference + evaluation + output layer + report. Returns (result, summary)."""
    from .report import evaluate, reference_positions, write_report
    result = localize(source, tilemap_path, options, generator_path, landmarks_path, progress=progress.sub(0, 0.95))
    ref_lat, ref_lon, ref_name = reference_positions(result, truth)
    errors, summary = evaluate(result, ref_lat, ref_lon)
    summary.update({"method": options.method, "smooth": options.smooth, "prior_radius_m": options.prior_radius_m,
                    "use_landmarks": options.use_landmarks, "reference": ref_name, "tiles": result["tiles"],
                    "seconds_per_query": result["seconds_per_query"], "tilemap": str(tilemap_path),
                    "source": str(source)})
    if output:
        write_points(output, result, ref_lat, ref_lon, errors)
    if report:
        summary["report_json"], summary["report_html"] = write_report(report, summary, errors)
    result["error_m"] = errors
    return result, summary
