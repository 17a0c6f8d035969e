"""Evaluation of localized positions against a reference, as the thesis
reports it (Tables 11-12): Haversine error mean / median / std in metres,
MAE / RMSE of latitude and longitude in degrees, plus percentiles and the
share under 5 / 10 / 25 m; written as JSON and as HTML with an error CDF."""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from ..progress import UserError

EARTH_RADIUS_M = 6371008.8


def haversine_m(lat1, lon1, lat2, lon2):
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0, 1)))


def reference_positions(result, truth=None):
    """(lat, lon, source) of the true position of every query: a truth.json of a
    simulated recording (frames_stereo by frame number), a GeoPackage with a
    ``trajectory`` layer (interpolated at the query times), else the query's own GNSS."""
    n = len(result["frame"])
    if not truth:
        return np.asarray(result["gnss_lat"], float), np.asarray(result["gnss_lon"], float), "session GNSS"
    truth = Path(truth)
    if not truth.is_file():
        raise UserError(f"TRUTH {truth} does not exist.")
    if truth.suffix.lower() == ".json":
        from pyproj import Transformer
        try:
            data = json.loads(truth.read_text())
            frames = {int(f["frame"]): (f["x"], f["y"]) for f in data["frames_stereo"]}
            epsg = int(data["crs_epsg"])
        except (ValueError, KeyError) as err:
            raise UserError(f"TRUTH {truth} is not a simulated world's truth.json ({err}).") from err
        xy = np.array([frames.get(int(f), (np.nan, np.nan)) for f in result["frame"]], float).reshape(n, 2)
        lon, lat = Transformer.from_crs(epsg, 4326, always_xy=True).transform(xy[:, 0], xy[:, 1])
        return np.asarray(lat, float), np.asarray(lon, float), f"truth.json ({truth.name})"
    from osgeo import ogr
    ogr.UseExceptions()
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
    qt = np.asarray(result["time_ns"], float)
    inside = (qt >= t[0]) & (qt <= t[-1])
    lat = np.where(inside, np.interp(qt, t, la), np.nan)
    lon = np.where(inside, np.interp(qt, t, lo), np.nan)
    return lat, lon, f"trajectory layer of {truth.name}"


def evaluate(result, ref_lat, ref_lon):
    err = haversine_m(result["lat"], result["lon"], ref_lat, ref_lon)
    valid = np.isfinite(err)
    e = err[valid]
    out = {"queries": int(len(err)), "evaluated": int(valid.sum()),
           "not_localized": int((~np.isfinite(np.asarray(result["lat"], float))).sum()),
           "flags": {}}
    for f in result["flag"]:
        if f:
            out["flags"][f] = out["flags"].get(f, 0) + 1
    if len(e):
        dlat = np.abs(np.asarray(result["lat"], float) - ref_lat)[valid]
        dlon = np.abs(np.asarray(result["lon"], float) - ref_lon)[valid]
        out.update({"mean_m": float(e.mean()), "median_m": float(np.median(e)), "std_m": float(e.std()),
                    "p95_m": float(np.percentile(e, 95)), "max_m": float(e.max()),
                    "mae_lat_deg": float(dlat.mean()), "mae_lon_deg": float(dlon.mean()),
                    "rmse_lat_deg": float(np.sqrt((dlat ** 2).mean())),
                    "rmse_lon_deg": float(np.sqrt((dlon ** 2).mean())),
                    "share_under_5m": float((e < 5).mean()), "share_under_10m": float((e < 10).mean()),
                    "share_under_25m": float((e < 25).mean())})
    return err, out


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


def write_report(path, summary, errors, title="street2sat localization"):
    """``path``: the .json report; the .html goes beside it. Returns (json, html)."""
    path = Path(path)
    if path.suffix.lower() == ".html":
        path = path.with_suffix(".json")
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = dict(summary, thesis=THESIS, errors_m=[None if not np.isfinite(v) else round(float(v), 3)
                                                     for v in errors])
    path.write_text(json.dumps(summary, indent=1))
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.6g}</td><td>{THESIS.get(k, '')}</td></tr>"
                   for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool))
    flags = "".join(f"<li>{html.escape(k)}: {v}</li>" for k, v in summary.get("flags", {}).items())
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>"
            f"<h1>{html.escape(title)}</h1><p>Method <b>{html.escape(str(summary.get('method')))}</b>, "
            f"reference: {html.escape(str(summary.get('reference')))}.</p>"
            f"<h2>Error CDF</h2>{_cdf_svg(errors)}"
            f"<h2>Figures</h2><table border='1' cellpadding='3'><tr><th>figure</th><th>value</th><th>thesis</th></tr>"
            f"{rows}</table><h2>Flags</h2><ul>{flags or '<li>none</li>'}</ul></body></html>")
    html_path = path.with_suffix(".html")
    html_path.write_text(page)
    return str(path), str(html_path)
