"""street2sat: held-out localization (map clockwise, query counter-clockwise,
seed 3, shipped models) and time per query on 1,600 tiles, growing to
100,000 tiles (the generated-view paths), and of the ground path (the
improved default: descriptor shortlist + windowed masked NCC) on the
held-out map, a 1,600-tile ground map and a shortlist index grown to
100,000 tiles; baseline: the thesis's brute-force NCC over the mosaic. And the
landmark model's mask mAP50 on held-out frames."""
import math
from pathlib import Path

import numpy as np

from .common import Figure, best_time

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".build" / "cache" / "street2sat_heldout"
SEED, LOOP_M = 3, 250.0
REPEAT = 15    # runs of the ground path's per-query timings, the best one reported


def _replicate(tm, n_tiles):
    """A synthetic map of ``n_tiles`` tiles: the held-out map's generated map and
    tiles copied side by side on a grid (real generated content, more ground)."""
    from street2gis.algorithms.street2sat.composite import Composite
    from street2gis.algorithms.street2sat.generated_view import descriptors
    from street2gis.algorithms.street2sat.tilemap import TileMap
    copies = math.ceil(n_tiles / tm.count)
    g = math.ceil(math.sqrt(copies))
    c = tm.composite
    h, w = c.coverage.shape
    rows, cols = np.divmod(np.arange(copies), g)
    fx = np.concatenate([tm.tiles["footprint_x"] + cc * w * c.res for cc in cols])[:n_tiles]
    fy = np.concatenate([tm.tiles["footprint_y"] - rr * h * c.res for rr in rows])[:n_tiles]
    gh = math.ceil(copies / g)
    comp = Composite(np.tile(c.rgb, (gh, g, 1)), np.tile(c.coverage, (gh, g)), c.x0, c.y1, c.res)
    desc = np.tile(descriptors(tm.views_north), (copies, 1))[:n_tiles]
    tiles = {"footprint_x": fx.astype(float), "footprint_y": fy.astype(float)}
    big = TileMap(tm.info, tiles, (tm.landmarks * copies)[:n_tiles], tm.mosaic, tm.views_north[:1], comp)
    return big, desc


def run():
    from street2gis.algorithms.camera.images import read_rgb
    from street2gis.algorithms.simulation.street2sat_pairs import make_pair
    from street2gis.algorithms.street2sat.build import build_tilemap
    from street2gis.algorithms.street2sat.frames import query_frames
    from street2gis.algorithms.street2sat.generated_view import GeneratedViewMatcher
    from street2gis.algorithms.street2sat.localize import Options, run_localization
    from street2gis.algorithms.street2sat.models import Generator
    from street2gis.algorithms.street2sat.thesis import thesis_match
    from street2gis.algorithms.street2sat.tilemap import load_tilemap, mosaic
    figures = []
    pair = make_pair(CACHE, SEED, LOOP_M)
    tm_path = CACHE / "bench_map.gpkg"
    build_tilemap(pair.map, tm_path)
    reports = {}
    for name, opt in (("thesis", Options(method="thesis")), ("improved", Options(method="improved", smooth=False)),
                      ("improved+smoothing", Options(method="improved", smooth=True))):
        reports[name] = run_localization(pair.query, tm_path, options=opt, truth=pair.query_truth).evaluation
    th = reports["thesis"]
    for name in ("improved", "improved+smoothing"):
        r = reports[name]
        figures.append(Figure(f"held-out seed {SEED} {name}: median error", r.median_m, "m", "thesis method",
                              th.median_m, "<= 3 m (thesis paper 73.9 m)"))
        figures.append(Figure(f"held-out seed {SEED} {name}: mean error", r.mean_m, "m", "thesis method",
                              th.mean_m, "<= 8 m (thesis paper 117.5 m)"))
        figures.append(Figure(f"held-out seed {SEED} {name}: p95 error", r.p95_m, "m", "thesis method",
                              th.p95_m, "<= 10 m with smoothing"))

    # time per query: one real query view against maps of 1,600 .. 100,000 tiles
    tm = load_tilemap(tm_path)
    gen = Generator()
    q = query_frames(pair.query)
    views = gen(np.stack([read_rgb(p, gen.input_px) for p in q.paths[10:16]]))
    heads = q.heading[10:16]
    opt = Options(method="improved")
    timings = {}
    for n in (1600, 10000, 100000):
        big, desc = _replicate(tm, n)
        m = GeneratedViewMatcher(big, top_k=opt.top_k, landmark_weight=opt.landmark_weight, desc=desc)
        m_exact = None
        if n == 1600:
            m_exact = m
        per = best_time(lambda: [m.candidates(v, [h]) for v, h in zip(views, heads)], repeat=3) / len(views)
        timings[n] = (per, "global FFT NCC" if m.index is None else
                      ("IVF" if m.index.ivf else "exact descriptors") + " + windowed NCC")
        if m_exact is not None:
            # thesis baseline: brute-force NCC over a 1,600-tile mosaic
            rs = math.ceil(math.sqrt(n))
            fake = type(tm)(dict(tm.info, row_steps=rs), {"tile": np.arange(1, n + 1)}, [set()] * n,
                            mosaic(_views_of(tm, n), rs), tm.views_north[:1])
            t_thesis = best_time(lambda: thesis_match(fake, views[0], []), repeat=2)
        if n == 1600:   # the same map through the two-stage path (IVF/exact descriptors + windowed NCC)
            keep = GeneratedViewMatcher.GLOBAL_MAX_PX
            GeneratedViewMatcher.GLOBAL_MAX_PX = 0
            m2 = GeneratedViewMatcher(big, top_k=opt.top_k, landmark_weight=opt.landmark_weight, desc=desc)
            GeneratedViewMatcher.GLOBAL_MAX_PX = keep
            two_stage = best_time(lambda: [m2.candidates(v, [h]) for v, h in zip(views, heads)],
                                  repeat=3) / len(views)
        del big, desc
    ground = _ground_figures(tm, opt, q.paths[10:16], heads, stitched=_frames_of(q, slice(10, 26)))
    figures += _load_figures(tm_path, tm)
    per1600, kind = timings[1600]
    figures.append(_landmark_map50())
    thesis = ("thesis brute-force NCC over a 1,600-tile mosaic", t_thesis * 1e3)
    figures += [Figure(name, ms, "ms", *(baseline or thesis), target) for name, ms, baseline, target in ground]
    figures.append(Figure("time per query, 1,600 tiles (improved, descriptors + windowed NCC)", two_stage * 1e3,
                          "ms", "thesis brute-force NCC over the mosaic", t_thesis * 1e3, "<= 5 ms (thesis 6.7 ms)"))
    figures.append(Figure(f"time per query, 1,600 tiles (improved, {kind})", per1600 * 1e3, "ms",
                          "thesis brute-force NCC over the mosaic", t_thesis * 1e3, "<= 5 ms (thesis 6.7 ms)"))
    for n in (10000, 100000):
        figures.append(Figure(f"time per query, {n:,} tiles (improved, {timings[n][1]})", timings[n][0] * 1e3,
                              "ms", "1,600 tiles x linear growth", per1600 * 1e3 * n / 1600,
                              "sub-linear growth"))
    return figures


def _landmark_map50():
    """Mask mAP50 of the shipped landmark model on frames of held-out worlds, as its trainer measures it."""
    from street2gis.algorithms.street2sat.models import LandmarkModel
    from street2gis.models.train_landmarks import EVAL_FRAMES, EVAL_SEEDS, evaluate_map50, landmark_pairs
    # rendered afresh at 256 px (the model takes them at its own input size), truth at MAP_PX
    street, truth = landmark_pairs(EVAL_SEEDS, EVAL_FRAMES, evaluation=True, cached=False)
    from street2gis.algorithms.street2sat.landmarks import INSTANCE_FLIP, InstanceScorer
    model = LandmarkModel(flip=INSTANCE_FLIP)
    # the net's regions through its second stage (the scorer shipped beside it), as the trainer scores it
    m50 = evaluate_map50(model.probabilities, street, truth, scorer=InstanceScorer.beside(model.model.path))[0]
    return Figure(f"landmark model mask mAP50, held-out seeds {EVAL_SEEDS[0]}-{EVAL_SEEDS[-1]} with traffic, "
                  f"furniture and camera effects ({len(street)} frames)", m50, "",
                  "thesis paper (YOLOv8-seg, real images)", 0.75, "thesis 0.75", lower_is_better=False)


def _replicate_ground(tm, n_tiles):
    """A ground map of about ``n_tiles`` mapped frames: the held-out map's ground map
    copied side by side on a grid, with the frame positions copied along."""
    gm = tm.ground
    copies = math.ceil(n_tiles / tm.count)
    g = math.ceil(math.sqrt(copies))
    rows, cols = np.divmod(np.arange(copies), g)
    h, w = gm.count.shape
    x = np.concatenate([tm.tiles["x"].astype(float) + c * w * gm.res for c in cols])[:n_tiles]
    y = np.concatenate([tm.tiles["y"].astype(float) - r * h * gm.res for r in rows])[:n_tiles]
    gh = math.ceil(copies / g)
    big = type(gm)(np.tile(gm.rgb, (1, gh, g)), np.tile(gm.count, (gh, g)), gm.x0, gm.y1, gm.res)
    return big, (x, y)


def _with_distractors(search, n_anchors, seed=0):
    """``search`` whose shortlist index holds ``n_anchors`` descriptors: its own and,
    as the other places of a bigger city, its own again under a random rotation per
    copy (same norms and neighbourhoods, unrelated to the query). A distractor that
    makes the shortlist is verified at the window of the anchor it was copied from, so
    the verification costs what it would on a real map."""
    import copy

    from street2gis.algorithms.street2sat.index import DescriptorIndex
    rng = np.random.default_rng(seed)
    desc = search.index.desc
    parts, total = [desc], len(desc)
    while total < n_anchors:
        q, _ = np.linalg.qr(rng.standard_normal((desc.shape[1], desc.shape[1])))
        parts.append((desc @ q).astype(np.float32))
        total += len(desc)
    big = copy.copy(search)
    big.index = DescriptorIndex(np.concatenate(parts)[:n_anchors], ivf=True)
    big.anchor_rc = np.tile(search.anchor_rc, (len(parts), 1))[:n_anchors]
    return big


def _frames_of(q, part):
    """The frames ``part`` of the query frames ``q`` (frames.StreetFrames) as a query of their own."""
    from street2gis.algorithms.street2sat.frames import StreetFrames
    return StreetFrames(paths=q.paths[part], frame=q.frame[part], time_ns=q.time_ns[part], heading=q.heading[part],
                        lat=q.lat[part], lon=q.lon[part], speed=None if q.speed is None else q.speed[part])


def _ground_figures(tm, opt, paths, heads, stitched=None):
    """Time per query of the ground path (improved default), projection included:
    two-stage search on the held-out map, on a 1,600-tile map and with the shortlist
    index grown to 10,000 and 100,000 tiles; the whole-map FFT matcher for comparison.
    ``stitched``: consecutive query frames (frames.StreetFrames), timed as multi-frame queries
    too (stitch.py; every frame's projection made once, its square pooled and matched)."""
    from street2gis.algorithms.street2sat.ground_candidates import GroundCandidates
    from street2gis.algorithms.street2sat.ground_search import GroundSearch
    from street2gis.algorithms.street2sat.localize import _stitched_queries
    out = []
    search = GroundCandidates(tm, top_k=opt.top_k, landmark_weight=opt.landmark_weight)
    exhaustive = GroundCandidates(tm, top_k=opt.top_k, landmark_weight=opt.landmark_weight, exhaustive=True)
    items = search.query_items(paths)
    block = search.query_items(stitched.paths) if stitched is not None else None

    # best of REPEAT runs (each a few tens of ms): on the shared machine the best of 5 was the least
    # disturbed of too few, two runs minutes apart differed by up to 1.7x
    def per_query(gc, n=len(items), repeat=REPEAT):
        return best_time(lambda: [gc.candidates(it, [h]) for it, h in zip(items[:n], heads[:n])], repeat) / n * 1e3

    def per_stitched_query(gc, repeat=REPEAT):
        usable = np.isfinite(stitched.heading)

        def run():   # the projections are made afresh on every repeat, once per frame
            squares = _stitched_queries(gc, block, stitched, usable, opt)
            return [gc.candidates_of([sq()]) for sq in squares if sq is not None]
        if _stitched_queries(gc, block, stitched, usable, opt) is None:
            return None
        return best_time(run, repeat) / int(usable.sum()) * 1e3

    px = tm.ground.count.size / 1e6
    out.append((f"time per query, held-out map of {tm.count} tiles (improved, ground: shortlist + windowed "
                f"masked NCC, projection included)", per_query(search), None, "<= 5 ms"))
    out.append((f"time per query, held-out map of {tm.count} tiles (improved, ground: masked NCC over the whole "
                f"{px:.2f} M px map)", per_query(exhaustive), None, "for comparison"))
    big_map, xy = _replicate_ground(tm, 1600)
    search.matcher = GroundSearch(big_map, xy, search.projector.half_m)
    anchors_per_tile = len(search.matcher.anchor_rc) / 1600
    kind = "IVF" if search.matcher.index.ivf else "exact"
    ms_1600 = per_query(search)
    out.append((f"time per query, 1,600 tiles (improved, ground: {kind} shortlist of "
                f"{len(search.matcher.anchor_rc):,} anchors + windowed masked NCC, projection included)",
                ms_1600, None, "<= 5 ms (thesis 6.7 ms)"))
    if stitched is not None:
        ms = per_stitched_query(search)
        if ms is not None:
            out.append((f"time per query, 1,600 tiles (improved, ground, multi-frame queries of "
                        f"the frames of {opt.stitch_back_m:g} m + {opt.stitch_ahead_m:g} m of walk: the default for a session; projection "
                        f"and pooling included)", ms, ("single-frame query", ms_1600), "<= 5 ms"))
    exhaustive.matcher = type(exhaustive.matcher)(big_map, exhaustive.projector.half_m)
    out.append((f"time per query, 1,600 tiles (improved, ground: masked NCC over the whole "
                f"{big_map.count.size / 1e6:.1f} M px map)", per_query(exhaustive, n=2, repeat=1), None,
                "for comparison"))
    del exhaustive
    base = search.matcher
    for n in (10000, 100000):
        search.matcher = _with_distractors(base, int(round(anchors_per_tile * n)))
        out.append((f"time per query, {n:,} tiles (improved, ground: IVF shortlist of "
                    f"{len(search.matcher.anchor_rc):,} anchors + windowed masked NCC)", per_query(search),
                    ("1,600 tiles x linear growth", ms_1600 * n / 1600), "sub-linear growth"))
    return out


def _load_figures(tm_path, tm):
    """Tile map load with the shortlist index stored in it (tilemap.py) against the rebuild on
    every load it replaces: the held-out map as loaded by localize (load_tilemap + the ground
    search), and the shortlist index of a 1,600-tile ground map alone."""
    import io

    from street2gis.algorithms.street2sat.ground_candidates import GroundCandidates
    from street2gis.algorithms.street2sat.ground_search import GroundSearch
    from street2gis.algorithms.street2sat.tilemap import load_tilemap

    def open_map(stored):
        m = load_tilemap(tm_path)
        if not stored:
            m.ground_index = None
        return GroundCandidates(m, top_k=40, landmark_weight=0.05)
    stored_s, rebuilt_s = best_time(lambda: open_map(True), 2), best_time(lambda: open_map(False), 2)
    big, xy = _replicate_ground(tm, 1600)
    half = float(tm.info["ground"]["half_m"])
    fitted = GroundSearch(big, xy, half)
    buf = io.BytesIO()
    np.savez(buf, **fitted.arrays())

    def restore():
        buf.seek(0)
        with np.load(buf) as data:
            GroundSearch(big, None, half, stored={k: data[k] for k in data.files})
    return [Figure(f"tile map load, held-out map of {tm.count} tiles, shortlist index stored in the tile map",
                   stored_s, "s", "index rebuilt on load (before)", rebuilt_s, "faster than the rebuild"),
            Figure("ground search set-up, 1,600 tiles, shortlist index read from its stored arrays",
                   best_time(restore, 2), "s", "index rebuilt (before)",
                   best_time(lambda: GroundSearch(big, xy, half), 2), "faster than the rebuild")]


def _views_of(tm, n):
    """n heading-aligned tiles (the held-out map's, repeated)."""
    from street2gis.algorithms.street2sat.tilemap import unmosaic
    base = unmosaic(tm.mosaic, tm.count, int(tm.info["tile_px"]), int(tm.info["row_steps"]))
    return np.tile(base, (math.ceil(n / tm.count), 1, 1, 1))[:n]
