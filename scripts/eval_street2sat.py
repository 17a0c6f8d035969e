"""Evaluation of street2sat on worlds nobody tuned on (not part of the tests).

Every world is a pair of rides of one whole loop: the map ridden clockwise,
the queries counter-clockwise (algorithms/simulation/street2sat_pairs.py).
TUNING worlds are where settings and the confidence calibration are chosen;
EVALUATION worlds (other seeds, other Helsinki windows) are only reported.
Prints each world and the worst; writes docs/street2sat_eval_worlds.json (docs/street2sat_eval.json
holds the earlier evaluation on grid seeds 3, 4, 7, 9).

Usage:
  eval_street2sat.py [--worlds NAME ...] [--set tuning|evaluation|all] [--simulate-only]
                     [--calibrate] [--variants NAME ...] [--cache DIR] [--out FILE] [--landmarks ONNX]
--calibrate fits models/street2sat_confidence.json on the tuning worlds (only them).
--landmarks: another landmark model (tile maps and results are cached under the model's name and hash; needs --out):
to compare a retrained model with the shipped one before shipping it.
Run under `nice -n 10`; pairs and tile maps are cached under --cache."""
import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / ".build" / "pkg"))

HELSINKI = str(ROOT / "data" / "layouts" / "helsinki-centre.osm.pbf")
UTM35 = "EPSG:32635"


def _worlds():
    from street2gis.algorithms.simulation.street2sat_pairs import PairWorld
    busy = dict(traffic="busy", camera_effects=True)
    light = dict(traffic="light", camera_effects=True)

    def helsinki(name, seed, length, x0, y0, size=500.0, **kw):
        return PairWorld(name=name, seed=seed, length_m=length, city="layout", layout=HELSINKI,
                         extent=(x0, y0, x0 + size, y0 + size, UTM35), **kw)
    tuning = [PairWorld(name="tune-grid-s11-300m", seed=11, length_m=300, **light),
              PairWorld(name="tune-irregular-s14-300m-winter", seed=14, length_m=300, city="irregular",
                        season="winter", **light),
              helsinki("tune-helsinki-sw-300m-busy", 41, 300, 385450.0, 6671450.0, **busy)]
    evaluation = [PairWorld(name="grid-s21-300m", seed=21, length_m=300, **light),
                  PairWorld(name="grid-s22-600m-winter", seed=22, length_m=600, season="winter", **light),
                  PairWorld(name="grid-s23-1200m-busy", seed=23, length_m=1200, **busy),
                  PairWorld(name="grid-s24-300m-winter-busy", seed=24, length_m=300, season="winter", **busy),
                  PairWorld(name="irregular-s31-400m", seed=31, length_m=400, city="irregular", **light),
                  PairWorld(name="irregular-s32-450m-winter", seed=32, length_m=450, city="irregular",
                            season="winter", **light),
                  PairWorld(name="irregular-s33-300m-busy", seed=33, length_m=300, city="irregular", **busy),
                  PairWorld(name="irregular-s34-800m-winter", seed=34, length_m=800, city="irregular",
                            season="winter", **light),
                  helsinki("helsinki-se-400m", 42, 400, 385950.0, 6671550.0, **light),
                  helsinki("helsinki-nw-500m-winter", 46, 500, 385450.0, 6672550.0, season="winter", **light),
                  helsinki("helsinki-ne-300m-busy", 44, 300, 385950.0, 6672550.0, **busy),
                  helsinki("helsinki-centre-600m-winter", 45, 600, 385650.0, 6672000.0, size=600.0,
                           season="winter", **light)]
    return tuning, evaluation


# single frame: smoothing off; smoothed: the default for a session; the others are ablations
VARIANTS = {"thesis": dict(method="thesis"),
            "improved": dict(method="improved", smooth=False),
            "improved + smoothing": dict(method="improved", smooth=True),
            # before/after of the multi-frame queries (stitch.py) on the same worlds
            "improved, single-frame queries": dict(method="improved", smooth=False, stitch_back_m=0, stitch_ahead_m=0),
            "improved + smoothing, single-frame queries": dict(method="improved", smooth=True, stitch_back_m=0,
                                                               stitch_ahead_m=0),
            "improved + smoothing, straight interpolation": dict(method="improved", smooth=True,
                                                                 dead_reckoning=False),
            "improved + smoothing, speed limit only": dict(method="improved", smooth=True, lateral_sigma_m=0.0),
            "improved + smoothing, lateral 2 m": dict(method="improved", smooth=True, lateral_sigma_m=2.0),
            "improved + smoothing, lateral 4 m": dict(method="improved", smooth=True, lateral_sigma_m=4.0),
            "improved + smoothing, jump -20": dict(method="improved", smooth=True, jump_log_prob=-20.0),
            "improved + smoothing, jump -80": dict(method="improved", smooth=True, jump_log_prob=-80.0),
            "improved + smoothing, emission scale 0.1": dict(method="improved", smooth=True, smooth_temperature=0.1)}
DEFAULT_VARIANTS = ("thesis", "improved", "improved + smoothing")   # the rest: ablations on the tuning worlds
KEYS = ("mean_m", "median_m", "p95_m", "max_m", "share_under_10m", "share_over_25m", "queries",
        "recall_any", "recall_top1", "recall_top3",
        "confident_share", "confident_within_10m", "ambiguous", "seconds_per_query")
TARGETS = {"improved": {"median_m": 3.0, "mean_m": 8.0}, "improved + smoothing": {"p95_m": 10.0}}


def figures(errors, confidence):
    import numpy as np
    e = np.asarray(errors, float)
    ok = np.isfinite(e)
    out = {"queries": int(len(e)), "localized": int(ok.sum())}
    if ok.any():
        v = e[ok]
        out.update(mean_m=float(v.mean()), median_m=float(np.median(v)), p95_m=float(np.percentile(v, 95)),
                   max_m=float(v.max()), share_under_10m=float((v < 10).mean()),
                   share_over_25m=float((v > 25).mean()))
    c = np.asarray(confidence, float)
    if np.isfinite(c).any():
        sure = ok & (c >= 0.9)
        out["confident_share"] = float(sure.sum() / max(len(e), 1))
        out["confident_within_10m"] = float((e[sure] < 10).mean()) if sure.any() else None
    return out


def markdown(results, summary, variants):
    """The figures as the tables of docs/street2sat.md."""
    lines = []
    for name in variants:
        lines += [f"\n**{name}**\n", "| world | queries | mean | median | p95 | > 25 m | conf >= 0.9 | of them < 10 m "
                  "| candidate within 5 m | best within 5 m |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        rows = [(w, results[w][name]) for w in results] + [("**pooled**", summary[name]["pooled"])]
        for w, r in rows:
            def m(k):
                return f"{r[k]:.1f} m" if isinstance(r.get(k), (int, float)) else "-"

            def pct(k):
                return f"{100 * r[k]:.0f} %" if isinstance(r.get(k), (int, float)) else "-"
            lines.append(f"| {w} | {r.get('queries')} | {m('mean_m')} | {m('median_m')} | {m('p95_m')} | "
                         f"{pct('share_over_25m')} | {pct('confident_share')} | {pct('confident_within_10m')} | "
                         f"{pct('recall_any')} | {pct('recall_top1')} |")
        lines.append(f"\nworst: {summary[name]['worst']}; worlds meeting the target: "
                     f"{summary[name]['worlds_meeting_target']}")
    return "\n".join(lines)


def run_world(world, cache, variants, *, confidence=True, landmarks=None):
    """Figures of each variant on one world, with per-query errors, confidence and features."""
    import numpy as np
    from street2gis.algorithms.simulation.street2sat_pairs import make_pair
    from street2gis.algorithms.street2sat.build import build_tilemap
    from street2gis.algorithms.street2sat.frames import generate_views
    from street2gis.algorithms.street2sat.localize import Options, run_localization
    pair = make_pair(cache, world.seed, world.length_m, world=world)
    views = {}

    def generate(paths, **kw):     # the models' views of the queries: the same for every variant
        key = tuple(map(str, paths))
        if key not in views:
            views[key] = generate_views(paths, **kw)
        return views[key]
    tm = cache / f"{world.name}_map{_model_tag(landmarks)}.gpkg"
    if not tm.is_file():
        build_tilemap(pair.map, tm, landmarks_path=landmarks)
    out = {}
    for name in variants:
        run = run_localization(pair.query, tm, options=Options(**VARIANTS[name], confidence=confidence),
                               truth=pair.query_truth, generate=generate, landmarks_path=landmarks)
        res = run.result
        out[name] = {**figures(run.evaluation.errors_m, res.confidence), **candidate_recall(res, pair.query_truth),
                     "ambiguous": int(np.sum(res.ambiguous)), "seconds_per_query": res.seconds_per_query,
                     "errors_m": [round(float(v), 2) for v in run.evaluation.errors_m],
                     "confidence": [None if not np.isfinite(v) else round(float(v), 4) for v in res.confidence],
                     "features": _features(res)}
    return out


def candidate_recall(res, truth, within_m=5.0):
    """Of the queries with candidates: the share with a candidate within ``within_m`` of the
    truth (the shortlist held the true place), and with one among the best 1 and 3."""
    import numpy as np
    if res.method == "thesis":
        return {}
    data = json.loads(Path(truth).read_text())
    if int(data["crs_epsg"]) != int(res.crs_epsg):
        return {}
    xy = {int(f["frame"]): (f["x"], f["y"]) for f in data["frames_stereo"]}
    rank = []
    for f, c in zip(res.frame, res.candidates):
        if c is None or not len(c) or int(f) not in xy:
            continue
        tx, ty = xy[int(f)]
        near = np.nonzero(np.hypot(c.x - tx, c.y - ty) <= within_m)[0]
        rank.append(int(near[0]) if len(near) else 10 ** 6)
    rank = np.asarray(rank)
    if not len(rank):
        return {}
    return {"recall_any": float((rank < 10 ** 6).mean()), "recall_top1": float((rank < 1).mean()),
            "recall_top3": float((rank < 3).mean()), "recall_queries": int(len(rank))}


def _model_tag(landmarks):
    """Cache names of the landmark model used (the shipped one without ``--landmarks``): its name and
    its bytes' hash, so that a model retrained under the same name (the shipped one included) gets
    tile maps and results of its own: nothing else tells a tile map's landmark model from another's
    (tilemap_info keeps its file name and contract, not its weights)."""
    import hashlib
    from street2gis.algorithms.onnx_runner import shipped_model
    from street2gis.algorithms.street2sat.models import LANDMARK_FILE
    path = Path(landmarks) if landmarks else shipped_model(LANDMARK_FILE)
    return f"_lm-{path.stem}-{hashlib.sha256(path.read_bytes()).hexdigest()[:8]}"


def _features(res):
    """The confidence features of every point (confidence.point_features), for --calibrate."""
    import numpy as np
    from street2gis.algorithms.street2sat.confidence import point_features
    if res.method == "thesis":
        return None
    feats = point_features(cands=res.candidates, chosen=res.chosen, x=res.x, y=res.y, time_ns=res.time_ns)
    return {k: [None if not np.isfinite(v) else round(float(v), 5) for v in getattr(feats, k)]
            for k in ("score", "margin", "support", "agreement", "interpolated")}


def calibrate(results, tuning_names):
    """Fit the confidence models on the tuning worlds' points and write them."""
    import numpy as np
    from street2gis.algorithms.atomic import atomic_write_text
    from street2gis.algorithms.street2sat.confidence import (CALIBRATION, MODES, WITHIN_M, Calibration,
                                                             fit_logistic)
    models = {}
    for mode, names in MODES.items():
        # as shipped: loose images are matched one by one (no multi-frame queries without a session's walk)
        variant = {"smoothed": "improved + smoothing", "loose": "improved, single-frame queries"}.get(mode, "improved")
        rows, right = [], []
        for w in tuning_names:
            r = results[w][variant]
            f = np.array([[np.nan if v is None else v for v in r["features"][k]] for k in names], float).T
            e = np.asarray(r["errors_m"], float)
            ok = np.isfinite(f).all(1) & np.isfinite(e)
            rows.append(f[ok])
            right.append(e[ok] < WITHIN_M)
        models[mode] = fit_logistic(np.vstack(rows), np.concatenate(right))
        print("calibration", mode, models[mode], flush=True)
    cal = Calibration(models=models, tuning_worlds=list(tuning_names),
                      about={"fitted_by": "scripts/eval_street2sat.py --calibrate", "within_m": WITHIN_M})
    atomic_write_text(CALIBRATION, cal.to_json())


def main():
    import numpy as np
    tuning, evaluation = _worlds()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", choices=("tuning", "evaluation", "all"), default="evaluation")
    ap.add_argument("--worlds", nargs="*", default=None)
    ap.add_argument("--variants", nargs="*", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--simulate-only", action="store_true")
    ap.add_argument("--reuse", action="store_true",
                    help="use a world's cached results (<cache>/<world>_results.json) when they hold the variants")
    ap.add_argument("--wait", action="store_true", help="wait for the pairs another process is simulating")
    ap.add_argument("--calibrate", action="store_true", help="fit the confidence calibration on the tuning worlds")
    ap.add_argument("--cache", default=str(ROOT / ".build" / "cache" / "s2s_eval"))
    ap.add_argument("--out", default=None)
    ap.add_argument("--shortlist", type=int, default=None,
                    help="tuning experiments: ground_search.SHORTLIST for this run (tuning worlds only)")
    ap.add_argument("--stitch", type=float, nargs=2, default=None, metavar=("BACK", "AHEAD"),
                    help="tuning experiments: walk (m) pooled before / after each query frame (tuning worlds only)")
    ap.add_argument("--landmarks", default=None, help="landmark model to use instead of the shipped one")
    args = ap.parse_args()
    if args.calibrate:     # the variants the three confidence modes are fitted on
        args.variants = ["improved", "improved + smoothing", "improved, single-frame queries"]
    if args.landmarks and not args.out:
        raise SystemExit("--landmarks needs --out (the shipped figures stay in docs/street2sat_eval_worlds.json)")
    if args.landmarks:
        args.landmarks = str(Path(args.landmarks).resolve())
    chosen = {"tuning": tuning, "evaluation": evaluation, "all": tuning + evaluation}[
        "tuning" if args.calibrate else args.set]
    if args.worlds:
        by_name = {w.name: w for w in tuning + evaluation}
        chosen = [by_name[name] for name in args.worlds]
    if args.shortlist:
        if any(w not in tuning for w in chosen):
            raise SystemExit("--shortlist is a tuning experiment: tuning worlds only")
        from street2gis.algorithms.street2sat import ground_search
        ground_search.SHORTLIST = args.shortlist
    if args.stitch:
        if any(w not in tuning for w in chosen):
            raise SystemExit("--stitch is a tuning experiment: tuning worlds only")
        for v in VARIANTS.values():
            if v["method"] == "improved" and "stitch_back_m" not in v:
                v.update(stitch_back_m=args.stitch[0], stitch_ahead_m=args.stitch[1])
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    if args.simulate_only:
        from street2gis.algorithms.simulation.street2sat_pairs import make_pair
        for w in chosen:
            t0 = time.time()
            make_pair(cache, w.seed, w.length_m, world=w)
            print(w.name, f"simulated in {time.time() - t0:.0f} s", flush=True)
        return
    results, worst = {}, {}
    for w in chosen:
        t0 = time.time()
        saved = cache / f"{w.name}_results{_model_tag(args.landmarks)}.json"
        if args.wait:
            while not all((cache / f"{w.name}_{d}" / "session.gpkg").is_file()
                          for d in ("clockwise", "counterclockwise")):
                time.sleep(30)
            time.sleep(5)
        if args.reuse and not (args.shortlist or args.stitch) and saved.is_file() and set(args.variants) <= set(json.loads(saved.read_text())):
            results[w.name] = {k: v for k, v in json.loads(saved.read_text()).items() if k in args.variants}
        else:
            results[w.name] = run_world(w, cache, args.variants, confidence=not args.calibrate,
                                        landmarks=args.landmarks)
            if not args.calibrate and not args.shortlist and not args.stitch:
                saved.write_text(json.dumps(results[w.name]))
        for name, r in results[w.name].items():
            print(f"{w.name:34s} {name:22s} " + " ".join(
                f"{k}={r[k]:.3g}" for k in KEYS if isinstance(r.get(k), (int, float))), flush=True)
        print(f"  ({time.time() - t0:.0f} s)", flush=True)
    if args.calibrate:
        calibrate(results, [w.name for w in chosen])
        return
    from street2gis.algorithms.street2sat.confidence import WITHIN_M, reliability
    from street2gis.algorithms.street2sat.report import plot_reliability
    summary = {}
    for name in args.variants:
        errs = np.concatenate([np.asarray(results[w][name]["errors_m"], float) for w in results])
        conf = np.concatenate([np.asarray([np.nan if v is None else v for v in results[w][name]["confidence"]],
                                          float) for w in results])
        pooled = figures(errs, conf)
        with_recall = [results[w][name] for w in results if "recall_queries" in results[w][name]]
        if with_recall:
            total = sum(r["recall_queries"] for r in with_recall)
            pooled.update({k: sum(r[k] * r["recall_queries"] for r in with_recall) / total
                           for k in ("recall_any", "recall_top1", "recall_top3")})
        if np.isfinite(conf).any():
            ok = np.isfinite(conf) & np.isfinite(errs)
            pooled["reliability"] = reliability(conf[ok], errs[ok] < WITHIN_M)
            if args.set == "evaluation" and not args.out:
                plot_reliability(ROOT / "docs" / f"street2sat_reliability_{name.replace(' + ', '_')}.png",
                                 pooled["reliability"])
        per = {w: results[w][name] for w in results}
        key = "p95_m" if "smoothing" in name else "mean_m"
        bad = max(per, key=lambda w: per[w].get(key, np.inf))
        worst[name] = {"world": bad, key: per[bad].get(key)}
        met = {k: sum(1 for w in per if per[w].get(k, np.inf) <= v) for k, v in TARGETS.get(name, {}).items()}
        summary[name] = {"pooled": pooled, "worst": worst[name], "worlds_meeting_target": met}
        print(f"pooled {name}: " + " ".join(f"{k}={v:.3g}" for k, v in pooled.items()
                                             if isinstance(v, (int, float))), flush=True)
        if "reliability" in pooled:
            r = pooled["reliability"]
            print("  reliability (bin: points, mean confidence, share within 10 m): " + "; ".join(
                f"{a:.1f}-{a + 0.1:.1f}: {n}, {p:.2f}, {q:.2f}" for a, n, p, q in
                zip(r["edges"], r["count"], r["mean_probability"], r["share_right"]) if n), flush=True)
        print(f"worst {name}: {bad} {key}={per[bad].get(key, float('nan')):.3g}; worlds meeting target {met}",
              flush=True)
    print(markdown(results, summary, args.variants))
    out = Path(args.out or ROOT / "docs" / "street2sat_eval_worlds.json")
    slim = {w: {v: {k: r[k] for k in r if k not in ("errors_m", "confidence", "features")}
                for v, r in res.items()} for w, res in results.items()}
    out.write_text(json.dumps({"worlds": slim, "summary": summary,
                               "tuning_worlds": [w.name for w in tuning],
                               "evaluation_worlds": [w.name for w in evaluation]}, indent=1))
    (cache / f"eval_points{_model_tag(args.landmarks)}.json").write_text(json.dumps(results))   # per point: errors, confidence, features


if __name__ == "__main__":
    main()
