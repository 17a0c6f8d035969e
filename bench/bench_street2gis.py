"""Street2GIS figures (issue 5) on a held-out simulated district: per-class
IoU and macro F1 in summer and winter, the ablation with / without the street
view (thesis Table 16; sidewalks under tree canopy, and orthophotos with small
cloud / shadow blobs or large clouds that hide what the street view still sees), and the time per frame
with the thesis's Table 13 breakdown (depth, cross-view model, feature
models, other) on this CPU. The ablation's baseline is the same pipeline on
the satellite tile alone, in the same run. Results also go to
.build/bench_street2gis.json."""
import json
import os
import time
from pathlib import Path

from bench.common import Figure

SEED = int(os.environ.get("S2G_EVAL_SEED", "5"))      # held out: never trained on
SPACING = float(os.environ.get("S2G_EVAL_SPACING", "4.0"))


def evaluate(seed=SEED, spacing=SPACING):
    from street2gis.algorithms.simulation.street2gis_evaluation import evaluate_seed
    from street2gis.algorithms.street2gis.models import Models
    models = Models(threads=2)
    out = {"seed": seed, "spacing_m": spacing}
    t = time.time()
    out["summer"] = evaluate_seed(seed, "summer", (True, False), spacing, models)
    out["winter"] = evaluate_seed(seed, "winter", (True, False), spacing, models)
    out["occluded"] = evaluate_seed(seed, "summer", (True, False), spacing, models, occluded="blobs")
    out["clouds"] = evaluate_seed(seed, "summer", (True, False), spacing, models, occluded="clouds")
    out["seconds"] = time.time() - t
    path = Path(__file__).resolve().parents[1] / ".build" / "bench_street2gis.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    return out


def run():
    res = evaluate()
    figs = []
    s, w = res["summer"], res["winter"]
    for cls in ("road", "sidewalk", "building", "vegetation"):
        figs.append(Figure(f"IoU {cls} (seed {SEED}, summer)", s["with_street"]["iou"][cls], "",
                           "without street view", s["without_street"]["iou"][cls], ">= 0.80", False))
    figs.append(Figure(f"macro F1 (seed {SEED}, summer)", s["with_street"]["macro_f1"], "",
                       "without street view", s["without_street"]["macro_f1"], ">= 0.92", False))
    figs.append(Figure(f"macro F1 (seed {SEED}, winter)", w["with_street"]["macro_f1"], "",
                       "without street view", w["without_street"]["macro_f1"], ">= 0.88", False))
    for season, r in (("summer", s), ("winter", w)):
        figs.append(Figure(f"sidewalk-under-canopy recall ({season})", r["with_street"]["canopy_sidewalk_recall"],
                           "", "without street view", r["without_street"]["canopy_sidewalk_recall"],
                           "street view helps", False))
        figs.append(Figure(f"sidewalk-under-canopy recall where a street view saw ({season})",
                           r["with_street"]["canopy_seen_sidewalk_recall"], "", "without street view",
                           r["without_street"]["canopy_seen_sidewalk_recall"], "street view helps", False))
        figs.append(Figure(f"macro F1 within 25 m of the route ({season})", r["with_street"]["near_route_macro_f1"],
                           "", "without street view", r["without_street"]["near_route_macro_f1"], "", False))
    o = res["occluded"]
    figs.append(Figure("macro F1, orthophoto with cloud/shadow blobs (summer)", o["with_street"]["macro_f1"], "",
                       "without street view", o["without_street"]["macro_f1"], "street view helps", False))
    figs.append(Figure("macro F1 under the blobs within 25 m of the route", o["with_street"]["hidden_near_route_macro_f1"],
                       "", "without street view", o["without_street"]["hidden_near_route_macro_f1"],
                       "street view helps", False))
    figs.append(Figure("macro F1 under the blobs where a street view saw", o["with_street"]["hidden_seen_macro_f1"],
                       "", "without street view", o["without_street"]["hidden_seen_macro_f1"],
                       "street view helps", False))
    c = res["clouds"]
    figs.append(Figure("macro F1 under 25-45 m clouds where a street view saw", c["with_street"]["hidden_seen_macro_f1"],
                       "", "without street view", c["without_street"]["hidden_seen_macro_f1"],
                       "street view helps", False))
    for cls in ("road", "sidewalk", "building", "vegetation"):
        figs.append(Figure(f"IoU {cls} under 25-45 m clouds where a street view saw",
                           c["with_street"]["hidden_seen_iou"][cls], "", "without street view",
                           c["without_street"]["hidden_seen_iou"][cls], "", False))
    t = s["with_street"]["seconds_per_frame"]
    for k in ("depth", "cross_view", "features", "other"):
        figs.append(Figure(f"time per frame: {k}", t[k], "s"))
    figs.append(Figure("time per frame, total (mono depth, 70 m radius)", sum(t.values()), "s",
                       "thesis Table 13", 1.75, "<= 0.35 s"))
    return figs
