"""The report of a fine-tuning: JSON (every figure), and HTML beside it with the
loss curves, the per-class scores on the validation area before and after, and
a picture of the predictions (PNGs next to the HTML). Written atomically; the
pictures need matplotlib and are left out, said so in the HTML, without it."""
from __future__ import annotations

import html
import json
import os

import numpy as np

from ..atomic import atomic_path, atomic_write_text
from ..classes import CLASS_COLORS, NODATA

SCORE_KEYS = ("iou", "f1", "precision", "recall", "support")


def summary(scores):
    """The JSON part of metrics.class_scores: macro means and per-class figures."""
    return {"macro_f1": scores["macro_f1"], "macro_iou": scores["macro_iou"],
            "pixel_accuracy": scores["pixel_accuracy"], "valid_pixels": scores["valid_pixels"],
            "classes": {name: {k: c[k] for k in SCORE_KEYS} for name, c in scores["classes"].items()}}


def _plot_curves(path, curves):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = sorted({k for rows in curves.values() for r in rows for k in r} - {"step", "seconds", "round", "pairs"})
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3), squeeze=False)
    for ax, key in zip(axes[0], keys):
        for name, rows in curves.items():
            pts = [(r["seconds"], r[key]) for r in rows if key in r and np.isfinite(r[key])]
            if pts:
                ax.plot(*zip(*pts), label=name)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("s")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def _plot_maps(path, maps, validation):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    lut = np.zeros((256, 3), np.uint8)
    for code, rgb in CLASS_COLORS.items():
        lut[code] = rgb
    lut[NODATA] = (255, 255, 255)
    fig, axes = plt.subplots(1, len(maps), figsize=(4 * len(maps), 4), squeeze=False)
    for ax, (title, classes) in zip(axes[0], maps.items()):
        rgb = lut[classes].astype(float) / 255
        rgb[~validation] = 0.35 + 0.3 * rgb[~validation]     # the training area greyed
        ax.imshow(rgb, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def class_table(before, after):
    """The per-class rows (IoU and F1 before and after, validation cells) of two summary()s."""
    header = ["class", "IoU before", "IoU after", "F1 before", "F1 after", "validation cells"]
    rows = [[name, f"{b['iou']:.3f}", f"{after['classes'][name]['iou']:.3f}", f"{b['f1']:.3f}",
             f"{after['classes'][name]['f1']:.3f}", str(b["support"])] for name, b in before["classes"].items()]
    return header, rows


def write_report(html_path, *, figures, curves, title, headline, table=None, maps=None, validation=None):
    """``figures``: the JSON dict; ``curves``: {name: rows}; ``headline``: the sentence that
    says before and after; ``table``: (header, rows) of text; ``maps``: {title: class raster}
    drawn with ``validation`` (bool mask of the held-out cells) bright.
    Writes <stem>.json, <stem>.html, <stem>_curves.png (and <stem>_predictions.png with maps);
    returns the paths."""
    stem = os.path.splitext(str(html_path))[0]
    paths = {"json": stem + ".json", "html": stem + ".html"}
    pictures = {"curves": stem + "_curves.png"}
    if maps:
        pictures["predictions"] = stem + "_predictions.png"
    made = []
    try:
        _plot_curves(pictures["curves"], curves)
        if maps:
            _plot_maps(pictures["predictions"], maps, validation)
        made = list(pictures)
    except ImportError:
        pass
    atomic_write_text(paths["json"], json.dumps({**figures, "curves": curves}, indent=1, default=float))
    rows = ""
    if table:
        header, body = table
        rows = ("<table border='1' cellpadding='3'><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header)
                + "</tr>" + "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                                    for r in body) + "</table>")
    pics = "".join(f'<p><img src="{os.path.basename(pictures[k])}" alt="{k}"></p>' for k in made) or \
        "<p>(no pictures: matplotlib is not installed)</p>"
    facts = "".join(f"<li>{html.escape(str(k))}: {html.escape(str(v))}</li>"
                    for k, v in figures.items() if not isinstance(v, (dict, list)))
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>"
            f"<h1>{html.escape(title)}</h1><p>{html.escape(headline)}</p>{rows}<ul>{facts}</ul>{pics}</body></html>")
    atomic_write_text(paths["html"], page)
    return {**paths, **{k: pictures[k] for k in made}}
