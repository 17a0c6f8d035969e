"""The REPORT of detect_audio_events: JSON (the summary and every event) and
HTML with a timeline plot (inline SVG: the track's level and each event's
span, coloured by class) and the event table."""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_write_text
from .events import LOUDNESS_STEP_S, AudioEvents, summary

WIDTH, HEIGHT, MARGIN = 900, 260, 40


def _colour(code, count):
    hue = (code * 360.0 / max(count, 1) + 15.0) % 360.0
    return f"hsl({hue:.0f}, 70%, 45%)"


def timeline_svg(events: AudioEvents) -> str:
    duration = max(events.duration_s, 1e-6)
    level = events.loudness_db
    lo, hi = (float(np.min(level)), float(np.max(level))) if level.size else (-100.0, 0.0)
    px = lambda t: MARGIN + (WIDTH - 2 * MARGIN) * t / duration  # noqa: E731
    py = lambda v: HEIGHT - MARGIN - (HEIGHT - 2 * MARGIN) * (v - lo) / max(hi - lo, 1e-6)  # noqa: E731
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" font-size="11">',
             f'<rect x="0" y="0" width="{WIDTH}" height="{HEIGHT}" fill="white"/>']
    for start, end, code in zip(events.start_s, events.end_s, events.codes):
        x0, x1 = px(start), max(px(end), px(start) + 1.5)
        parts.append(f'<rect x="{x0:.1f}" y="{MARGIN}" width="{x1 - x0:.1f}" height="{HEIGHT - 2 * MARGIN}" '
                     f'fill="{_colour(int(code), len(events.classes))}" opacity="0.35"/>')
    if level.size:
        points = " ".join(f"{px(i * LOUDNESS_STEP_S):.1f},{py(v):.1f}" for i, v in enumerate(level))
        parts.append(f'<polyline points="{points}" fill="none" stroke="black" stroke-width="0.8"/>')
    parts.append(f'<text x="{MARGIN}" y="{HEIGHT - 10}">0 s</text>'
                 f'<text x="{WIDTH - MARGIN - 40}" y="{HEIGHT - 10}">{duration:.0f} s</text>'
                 f'<text x="{MARGIN}" y="{MARGIN - 10}">mean log-mel level (dB, black) and the events '
                 f'(spans coloured by class)</text></svg>')
    return "".join(parts)


def write_report(html_path, events: AudioEvents) -> dict:
    """Write ``html_path`` and the JSON beside it (same name, .json); returns both paths."""
    html_path = Path(html_path)
    json_path = html_path.with_suffix(".json")
    rows = [{"class": name, "confidence": float(p.max()), "start_s": float(s), "end_s": float(e),
             "host_time_ns": int(h), "lat": float(la), "lon": float(lo), "geotag": str(g),
             "top5": [[n, round(q, 4)] for n, q in top]}
            for name, p, s, e, h, la, lo, g, top in zip(events.names, events.probabilities, events.start_s,
                                                       events.end_s, events.host_time_ns, events.lat, events.lon,
                                                       events.geotag, events.top())]
    info = summary(events)
    atomic_write_text(json_path, json.dumps({"summary": info, "events": rows}, indent=1, allow_nan=True))
    counts = "".join(f"<tr><td>{html.escape(n)}</td><td>{c}</td></tr>" for n, c in info["per_class"].items())
    table = "".join(
        f"<tr><td>{r['start_s']:.2f}</td><td>{r['end_s']:.2f}</td><td>{html.escape(r['class'])}</td>"
        f"<td>{r['confidence']:.2f}</td><td>{r['lat']:.6f}, {r['lon']:.6f}</td><td>{html.escape(r['geotag'])}</td>"
        f"<td>{html.escape(', '.join(f'{n} {q:.2f}' for n, q in r['top5']))}</td></tr>" for r in rows)
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Audio events</title></head><body>"
            f"<h1>Audio events of {html.escape(events.source)}</h1>"
            f"<p>{info['events']} events in {events.duration_s:.1f} s ({info['events_per_minute']:.1f} per minute), "
            f"model {html.escape(events.model)}. The classifier shipped with the plugin is trained on "
            f"synthesised sounds (docs/audio.md).</p>{timeline_svg(events)}"
            f"<h2>Per class</h2><table border='1'><tr><th>class</th><th>events</th></tr>{counts}</table>"
            f"<h2>Events</h2><table border='1'><tr><th>start s</th><th>end s</th><th>class</th><th>confidence</th>"
            f"<th>position</th><th>geotag</th><th>top 5</th></tr>{table}</table></body></html>")
    atomic_write_text(html_path, page)
    return {"html": str(html_path), "json": str(json_path)}
