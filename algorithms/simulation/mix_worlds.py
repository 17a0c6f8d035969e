"""The worlds of the Street2GIS training and evaluation mix (issue 13): areas of the Helsinki
extract, the irregular and the grid procedural city, each with its scene (realism.build_scene:
traffic, the orthophoto's old epoch and its ``changes``), and poses along their walkable lines.

The Helsinki extract (data/layouts/helsinki-centre.osm.pbf, EPSG:32635, about 1,064 x 1,697 m) is cut
into 8 areas of 500 x 400 m (2 columns x 4 rows, 20 / 15 m apart). Areas HELSINKI_EVAL_AREAS and
procedural seeds < 1000 are never trained on (models/street2gis_data.py trains on seeds >= 1000 and
HELSINKI_TRAIN_AREAS; street2gis_evaluation.EVAL_WORLDS evaluates)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .world import generate_world, layout_world, read_layout

HELSINKI = Path(__file__).resolve().parents[2] / "data" / "layouts" / "helsinki-centre.osm.pbf"
HELSINKI_CRS = "EPSG:32635"
HELSINKI_X0, HELSINKI_Y0 = 385430.0, 6671480.0
HELSINKI_AREA_W, HELSINKI_AREA_H = 500.0, 400.0
HELSINKI_EVAL_AREAS = (1, 3, 5)
HELSINKI_TRAIN_AREAS = (0, 2, 4, 6, 7)


def helsinki_area(index):
    """(xmin, ymin, xmax, ymax, crs) of Helsinki area ``index`` (0-7: column index % 2, row index // 2,
    from the south-west)."""
    col, row = index % 2, index // 2
    x0 = HELSINKI_X0 + col * (HELSINKI_AREA_W + 20.0)
    y0 = HELSINKI_Y0 + row * (HELSINKI_AREA_H + 15.0)
    return (x0, y0, x0 + HELSINKI_AREA_W, y0 + HELSINKI_AREA_H, HELSINKI_CRS)


def world_name(city, seed, area=None):
    return f"helsinki-a{area}-s{seed}" if city == "helsinki" else f"{city}-s{seed}"


def build_mix_world(city, seed, area=None, *, traffic="none", changes=0.0, camera_effects=False):
    """(world, scene, walkways) of one world of the mix: ``city`` grid | irregular | helsinki (with
    ``area``); the scene holds the ride's world with its parked cars, the orthophoto's old epoch
    and the ``changes``."""
    from .realism import build_scene
    walkways = []
    if city == "helsinki":
        layout = read_layout(str(HELSINKI), extent=helsinki_area(area), seed=seed)
        world = layout_world(layout, seed=seed)
        walkways = list(layout.walkways)
    else:
        world = generate_world(seed, irregular=(city == "irregular"))
    scene = build_scene(world, seed=seed, traffic=traffic, orthophoto_changes=changes,
                        camera_effects=camera_effects)
    return world, scene, walkways


def walk_lines(world, walkways):
    """Polylines a camera walks: the procedural sidewalk loops (closed) or a layout's walkable lines."""
    lines = [np.vstack([lp, lp[:1]]) for lp in world.loops]
    x0, y0, x1, y1 = world.bounds
    for w in walkways:
        geoms = getattr(w, "geoms", [w])
        for g in geoms:
            a = np.asarray(g.coords)[:, :2]
            inside = (a[:, 0] > x0 + 6) & (a[:, 0] < x1 - 6) & (a[:, 1] > y0 + 6) & (a[:, 1] < y1 - 6)
            if len(a) >= 2 and inside.all():
                lines.append(a)
    return lines


def sample_line_poses(lines, rng, count, jitter_m=0.6, jitter_deg=12.0):
    """``count`` (x, y, heading_deg) on ``lines`` (chosen by length), either direction."""
    lengths = [float(np.hypot(*np.diff(a, axis=0).T).sum()) for a in lines]
    p_line = np.array(lengths) / sum(lengths)
    poses = []
    for _ in range(count):
        a = lines[rng.choice(len(lines), p=p_line)]
        seg = np.diff(a, axis=0)
        ls = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.cumsum(ls)
        s = rng.uniform(0, cum[-1])
        i = min(int(np.searchsorted(cum, s)), len(seg) - 1)
        t = (s - (cum[i] - ls[i])) / max(ls[i], 1e-6)
        p = a[i] + t * seg[i]
        d = seg[i] / max(ls[i], 1e-6)
        if rng.random() < 0.5:
            d = -d
        p = p + np.array([-d[1], d[0]]) * rng.uniform(-jitter_m, jitter_m)
        heading = (np.degrees(np.arctan2(d[0], d[1])) + rng.uniform(-jitter_deg, jitter_deg)) % 360
        poses.append((float(p[0]), float(p[1]), float(heading)))
    return poses
