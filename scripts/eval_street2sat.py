"""Held-out evaluation of street2sat (not part of the tests): for each
held-out seed, map the clockwise recording, query the counter-clockwise one,
and report the thesis method and the improved method's variants.
Usage: eval_street2sat.py [--seeds 3 4 7 9] [--cache DIR] [--out docs/street2sat_eval.json]"""
import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / ".build" / "pkg"))

VARIANTS = {"thesis": dict(method="thesis"),
            "improved": dict(method="improved"),
            "improved, generated view": dict(method="improved", use_ground=False),
            "improved, generated view + smoothing": dict(method="improved", use_ground=False, smooth=True),
            "improved, whole-map ground match": dict(method="improved", exhaustive_ground=True),
            "improved + smoothing, whole-map ground match": dict(method="improved", smooth=True,
                                                                 exhaustive_ground=True),
            "improved, no landmark term": dict(method="improved", use_landmarks=False),
            "improved + smoothing": dict(method="improved", smooth=True),
            "improved + GNSS prior 15 m": dict(method="improved", prior_radius_m=15.0),
            "improved + smoothing + GNSS prior 15 m": dict(method="improved", smooth=True, prior_radius_m=15.0)}
KEYS = ("mean_m", "median_m", "std_m", "p95_m", "max_m", "mae_lat_deg", "mae_lon_deg", "rmse_lat_deg",
        "rmse_lon_deg", "share_under_5m", "share_under_10m", "share_under_25m", "seconds_per_query", "queries",
        "tiles", "flags")


def main():
    import numpy as np
    from street2gis.algorithms.simulation.street2sat_pairs import make_pair
    from street2gis.algorithms.street2sat.build import build_tilemap
    from street2gis.algorithms.street2sat.localize import Options, run_localization
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", nargs="*", type=int, default=[3, 4, 7, 9])
    ap.add_argument("--lengths", nargs="*", type=float, default=None)
    ap.add_argument("--cache", default=str(ROOT / ".build" / "cache" / "street2sat_heldout"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "street2sat_eval.json"))
    args = ap.parse_args()
    lengths = args.lengths or [250.0 if s in (3, 4) else 200.0 for s in args.seeds]
    out = {"seeds": {}, "pooled": {}}
    pooled = {k: [] for k in VARIANTS}
    for seed, length in zip(args.seeds, lengths):
        if seed >= 1000:
            raise SystemExit("held-out seeds are < 1000")
        pair = make_pair(Path(args.cache), seed, length)
        tm = Path(args.cache) / f"seed{seed}_map.gpkg"
        t0 = time.time()
        build_tilemap(pair.map, tm)
        out["seeds"][seed] = {"build_s": round(time.time() - t0, 1)}
        for name, kw in VARIANTS.items():
            rep = Path(args.cache) / f"seed{seed}_{name.replace(' ', '_').replace(',', '')}.json"
            run = run_localization(pair.query, tm, options=Options(**kw), report=rep, truth=pair.query_truth)
            pooled[name].append(np.asarray(run.evaluation.errors_m, float))
            out["seeds"][seed][name] = {k: run.report.get(k) for k in KEYS}
            print(seed, name, {k: round(run.report[k], 2) for k in ("mean_m", "median_m", "p95_m")}, flush=True)
    for name, errs in pooled.items():
        e = np.concatenate(errs)
        e = e[np.isfinite(e)]
        out["pooled"][name] = {"queries": int(len(e)), "mean_m": float(e.mean()), "median_m": float(np.median(e)),
                               "std_m": float(e.std()), "p95_m": float(np.percentile(e, 95)),
                               "share_under_5m": float((e < 5).mean()), "share_under_10m": float((e < 10).mean()),
                               "share_under_25m": float((e < 25).mean())}
        print("pooled", name, {k: round(v, 2) for k, v in out["pooled"][name].items()}, flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
