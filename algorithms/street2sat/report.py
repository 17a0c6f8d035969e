"""Reporting of a localization: the reference positions, the evaluation
against them as the thesis reports it (Tables 11-12: Haversine error mean /
median / std in metres, MAE / RMSE of latitude and longitude in degrees, plus
percentiles and the share under 5 / 10 / 25 m), the confidence figures and
reliability diagram (``confidence.py``), the report as JSON and as HTML with
an error CDF, and the output point layer ``localized``."""
from __future__ import annotations

import html
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pyproj import Transformer

from ..atomic import atomic_path, atomic_write_text
from ..geopackage import atomic_gpkg, ogr_modules, write_columns
from ..progress import UserError
from .confidence import WITHIN_M, reliability

EARTH_RADIUS_M = 6371008.8


def haversine_m(lat1, lon1, lat2, lon2):
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0, 1)))


@dataclass
class Reference:
    lat: np.ndarray   # true position of every query, NaN where unknown
    lon: np.ndarray
    name: str         # where it comes from


def reference_positions(result, truth=None):
    """The true position of every query of ``result`` (``localize.Localization``): a
    truth.json of a simulated recording (frames_stereo by frame number), a GeoPackage
    with a ``trajectory`` layer (interpolated at the query times), else the query's own GNSS."""
    n = len(result.frame)
    if not truth:
        return Reference(lat=np.asarray(result.gnss_lat, float), lon=np.asarray(result.gnss_lon, float),
                         name="session GNSS")
    truth = Path(truth)
    if not truth.is_file():
        raise UserError(f"TRUTH {truth} does not exist.")
    if truth.suffix.lower() == ".json":
        try:
            data = json.loads(truth.read_text())
            frames = {int(f["frame"]): (f["x"], f["y"]) for f in data["frames_stereo"]}
            epsg = int(data["crs_epsg"])
        except (ValueError, KeyError) as err:
            raise UserError(f"TRUTH {truth} is not a simulated world's truth.json ({err}).") from err
        xy = np.array([frames.get(int(f), (np.nan, np.nan)) for f in result.frame], float).reshape(n, 2)
        lon, lat = Transformer.from_crs(epsg, 4326, always_xy=True).transform(xy[:, 0], xy[:, 1])
        return Reference(lat=np.asarray(lat, float), lon=np.asarray(lon, float), name=f"truth.json ({truth.name})")
    ogr, _ = ogr_modules()
    try:
        ds = ogr.Open(str(truth))
    except RuntimeError as err:
        raise UserError(f"TRUTH {truth} is neither a truth.json nor a readable GeoPackage: {err}") from err
    layer = ds.GetLayerByName("trajectory") if ds is not None else None
    if layer is None:
        raise UserError(f"TRUTH {truth} has no 'trajectory' layer.")
    rows = [(f.GetField("host_time_ns"), f.GetGeometryRef().GetY(), f.GetGeometryRef().GetX())
            for f in layer if f.GetGeometryRef() is not None]
    if not rows:
        raise UserError(f"TRUTH {truth}: the trajectory layer has no positions.")
    t, la, lo = (np.array(c, float) for c in zip(*sorted(rows)))
    qt = np.asarray(result.time_ns, float)
    inside = (qt >= t[0]) & (qt <= t[-1])
    lat = np.where(inside, np.interp(qt, t, la), np.nan)
    lon = np.where(inside, np.interp(qt, t, lo), np.nan)
    return Reference(lat=lat, lon=lon, name=f"trajectory layer of {truth.name}")


@dataclass
class Evaluation:
    """The figures of a localization against its reference; the error figures are
    None when no query has a reference."""
    queries: int
    evaluated: int           # queries with both an estimate and a reference
    not_localized: int
    flags: dict              # flag -> number of queries
    errors_m: np.ndarray     # Haversine error per query, NaN where not evaluated
    mean_m: float = None
    median_m: float = None
    std_m: float = None
    p95_m: float = None
    max_m: float = None
    mae_lat_deg: float = None
    mae_lon_deg: float = None
    rmse_lat_deg: float = None
    rmse_lon_deg: float = None
    share_under_5m: float = None
    share_under_10m: float = None
    share_under_25m: float = None

    def figures(self):
        """The figures as the report writes them (no per-query errors, none that are None)."""
        return {k: v for k, v in asdict(self).items() if k != "errors_m" and v is not None}


def evaluate(result, reference):
    lat, lon = np.asarray(result.lat, float), np.asarray(result.lon, float)
    err = haversine_m(result.lat, result.lon, reference.lat, reference.lon)
    valid = np.isfinite(err)
    e = err[valid]
    flags = {}
    for f in result.flag:
        if f:
            flags[f] = flags.get(f, 0) + 1
    out = Evaluation(queries=int(len(err)), evaluated=int(valid.sum()), not_localized=int((~np.isfinite(lat)).sum()),
                     flags=flags, errors_m=err)
    if len(e):
        dlat = np.abs(lat - reference.lat)[valid]
        dlon = np.abs(lon - reference.lon)[valid]
        out.mean_m, out.median_m, out.std_m = float(e.mean()), float(np.median(e)), float(e.std())
        out.p95_m, out.max_m = float(np.percentile(e, 95)), float(e.max())
        out.mae_lat_deg, out.mae_lon_deg = float(dlat.mean()), float(dlon.mean())
        out.rmse_lat_deg, out.rmse_lon_deg = float(np.sqrt((dlat ** 2).mean())), float(np.sqrt((dlon ** 2).mean()))
        out.share_under_5m, out.share_under_10m = float((e < 5).mean()), float((e < 10).mean())
        out.share_under_25m = float((e < 25).mean())
    return out


CONFIDENT = 0.9    # "confident" points: confidence at least this


def confidence_figures(confidence, ambiguous, errors):
    """The report's confidence figures: the share of points with confidence >= CONFIDENT, the
    share of those within WITHIN_M (when a reference is known), the ambiguous count and the
    reliability table; empty when no point has a confidence (the thesis method)."""
    c, e = np.asarray(confidence, float), np.asarray(errors, float)
    if not np.isfinite(c).any():
        return {}
    sure = np.isfinite(c) & (c >= CONFIDENT)
    out = {"confident_share": float(sure.mean()), "ambiguous": int(np.sum(ambiguous))}
    known = np.isfinite(c) & np.isfinite(e)
    if known.any():
        out["reliability"] = reliability(c[known], e[known] < WITHIN_M)
        if (sure & known).any():
            out["confident_within_10m"] = float((e[sure & known] < WITHIN_M).mean())
    return out


def plot_reliability(path, table):
    """The reliability diagram of a ``confidence.reliability`` table as a PNG (needs matplotlib;
    returns False without it)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    edges = np.asarray(table["edges"])
    mid = (edges[:-1] + edges[1:]) / 2
    p, share = np.asarray(table["mean_probability"], float), np.asarray(table["share_right"], float)
    count = np.asarray(table["count"])
    fig, (ax, hist) = plt.subplots(2, 1, figsize=(4.2, 5.2), gridspec_kw={"height_ratios": [3, 1]}, sharex=True)
    ax.plot([0, 1], [0, 1], color="#999", lw=1, ls="--", label="perfectly calibrated")
    ok = count > 0
    ax.plot(p[ok], share[ok], "o-", color="#c0392b", label="observed")
    ax.set_ylabel(f"share within {WITHIN_M:g} m")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="upper left")
    hist.bar(mid, count, width=edges[1] - edges[0], color="#7f8c8d")
    hist.set_xlabel("confidence")
    hist.set_ylabel("points")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return True


THESIS = {"mean_m": 117.5, "median_m": 73.9, "std_m": 121.9, "mae_lat_deg": 0.00093, "mae_lon_deg": 0.00070,
          "rmse_lat_deg": 0.00141, "rmse_lon_deg": 0.00107, "seconds_per_query": 0.0067}


def _cdf_svg(errors, width=520, height=300):
    e = np.sort(np.asarray(errors, float)[np.isfinite(errors)])
    if not len(e):
        return "<p>No error to plot.</p>"
    xmax = max(30.0, float(np.percentile(e, 98)) * 1.1)
    left, bottom, w, h = 50, 30, width - 70, height - 60

    def px(v):
        return left + w * min(v, xmax) / xmax

    def py(p):
        return height - bottom - h * p
    pts = " ".join(f"{px(v):.1f},{py((i + 1) / len(e)):.1f}" for i, v in enumerate(e))
    ticks = "".join(f'<line x1="{px(t):.1f}" y1="{py(0)}" x2="{px(t):.1f}" y2="{py(1)}" stroke="#ddd"/>'
                    f'<text x="{px(t):.1f}" y="{py(0) + 15}" font-size="11" text-anchor="middle">{t:g}</text>'
                    for t in np.linspace(0, xmax, 6).round(0))
    yt = "".join(f'<text x="{left - 6}" y="{py(p) + 4:.1f}" font-size="11" text-anchor="end">{p:.0%}</text>'
                 for p in (0, 0.25, 0.5, 0.75, 1.0))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}">{ticks}{yt}'
            f'<polyline fill="none" stroke="#c0392b" stroke-width="2" points="{px(0):.1f},{py(0):.1f} {pts}"/>'
            f'<text x="{left + w / 2}" y="{height - 4}" font-size="12" text-anchor="middle">error (m, Haversine)</text>'
            f'</svg>')


def write_report(path, summary, errors, title="street2sat localization", confidence=None):
    """``summary``: the report's figures (a dict, as JSON writes it), ``errors``: per
    query. ``path``: the .json report; the .html goes beside it, with the reliability
    diagram (``<report>_reliability.png``) when ``summary`` holds a reliability table.
    ``confidence``: per query, written into the JSON. Returns (json, html)."""
    path = Path(path)
    if path.suffix.lower() == ".html":
        path = path.with_suffix(".json")
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = dict(summary, thesis=THESIS, errors_m=[None if not np.isfinite(v) else round(float(v), 3)
                                                     for v in errors])
    if confidence is not None:
        summary["confidence"] = [None if not np.isfinite(v) else round(float(v), 4) for v in confidence]
    diagram = "<p>No confidence against a reference (thesis method, or no reference).</p>"
    if "reliability" in summary:
        png = path.with_name(path.stem + "_reliability.png")
        if plot_reliability(png, summary["reliability"]):
            diagram = f"<img src='{html.escape(png.name)}' alt='reliability diagram'>"
        else:
            diagram = "<p>The reliability diagram needs matplotlib (not installed).</p>"
        diagram += (f"<p>Points with confidence &ge; {CONFIDENT:g}: {summary['confident_share']:.0%} of all"
                    + (f", {summary['confident_within_10m']:.0%} of them within {WITHIN_M:g} m"
                       if "confident_within_10m" in summary else "")
                    + f"; ambiguous best match: {summary['ambiguous']}.</p>")
    atomic_write_text(path, json.dumps(summary, indent=1))
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.6g}</td><td>{THESIS.get(k, '')}</td></tr>"
                   for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool))
    flags = "".join(f"<li>{html.escape(k)}: {v}</li>" for k, v in summary.get("flags", {}).items())
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>"
            f"<h1>{html.escape(title)}</h1><p>Method <b>{html.escape(str(summary.get('method')))}</b>, "
            f"reference: {html.escape(str(summary.get('reference')))}.</p>"
            f"<h2>Error CDF</h2>{_cdf_svg(errors)}<h2>Reliability of the confidence</h2>{diagram}"
            f"<h2>Figures</h2><table border='1' cellpadding='3'><tr><th>figure</th><th>value</th><th>thesis</th></tr>"
            f"{rows}</table><h2>Flags</h2><ul>{flags or '<li>none</li>'}</ul></body></html>")
    html_path = path.with_suffix(".html")
    atomic_write_text(html_path, page)
    return str(path), str(html_path)


def write_points(path, *, result, reference, errors):
    """The estimated positions of ``result`` (``localize.Localization``) as a GeoPackage
    point layer ``localized`` (EPSG:4326)."""
    path = Path(path)
    if path.suffix.lower() != ".gpkg":
        raise UserError(f"OUTPUT must be a GeoPackage (.gpkg), not {path.name}.")
    n = len(result.frame)
    cols = {"frame": np.asarray(result.frame, np.int64), "host_time_ns": np.asarray(result.time_ns, np.int64),
            "method": np.array([result.method] * n, dtype=object),
            "tile": np.asarray(result.tile, np.int64), "score": np.asarray(result.score, float),
            "error_m": np.asarray(errors, float), "flag": np.array(result.flag, dtype=object),
            "confidence": np.asarray(result.confidence, float), "ambiguous": np.asarray(result.ambiguous, bool),
            "landmarks": np.array(result.landmarks, dtype=object),
            "lat": np.asarray(result.lat, float), "lon": np.asarray(result.lon, float),
            "ref_lat": np.asarray(reference.lat, float), "ref_lon": np.asarray(reference.lon, float),
            "file": np.array(result.file, dtype=object)}
    ogr, _ = ogr_modules()
    with atomic_gpkg(path) as tmp:
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(tmp))
        try:
            write_columns(ds, "localized", cols, (cols["lon"], cols["lat"]))
        finally:
            ds = None
    return str(path)
