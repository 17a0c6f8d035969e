"""Landmark kinds as a table: kind -> its random shape parameters and the
solid parts it is built from.

A landmark is a few parts, each a polygon with a top (a height or a height
field f(x, y)) in the ground column, or with a bottom and a top in the
overhang (a deck, a roof, a ball). ``landmark_shape(site, rng)`` draws the
kind's parameters, in table order, and builds its parts around the site.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from shapely import affinity
from shapely.geometry import Polygon

from .shapes import circle, rect

GROUND, OVERHANG = "ground", "overhang"

# Distinct landmark colours (name, rgb); the painter gives each landmark one,
# so names "<colour>_<kind>" are unique.
LANDMARK_COLOURS = (
    ("red", (200, 30, 35)), ("blue", (30, 70, 200)), ("yellow", (240, 210, 30)),
    ("orange", (240, 130, 20)), ("purple", (120, 40, 150)), ("cyan", (40, 200, 210)),
    ("magenta", (210, 40, 160)), ("white", (245, 245, 240)), ("black", (25, 25, 28)),
    ("pink", (250, 160, 190)), ("brown", (120, 70, 35)), ("teal", (0, 120, 120)),
    ("navy", (20, 30, 100)), ("maroon", (110, 20, 40)), ("olive", (120, 120, 30)),
    ("lime", (150, 230, 40)), ("gold", (215, 175, 55)), ("silver", (190, 195, 200)),
    ("turquoise", (60, 220, 180)), ("violet", (170, 110, 230)), ("coral", (250, 120, 90)),
    ("crimson", (160, 10, 60)), ("indigo", (70, 30, 130)), ("ochre", (200, 130, 40)),
    ("mint", (160, 240, 190)), ("lavender", (200, 180, 240)), ("copper", (180, 95, 50)),
    ("emerald", (20, 160, 80)), ("sky", (120, 190, 245)), ("rust", (150, 60, 20)),
)


@dataclass
class Part:
    layer: str                 # GROUND or OVERHANG
    geometry: Polygon
    top: object                # metres, or f(xs, ys) -> float32 heights
    bottom: object = None      # overhangs: metres, or f(xs, ys)


@dataclass
class LandmarkShape:
    parts: list                # [Part]
    top: float                 # highest point above ground, metres


@dataclass(frozen=True)
class LandmarkKind:
    build: Callable            # (frame, params) -> LandmarkShape
    ranges: dict = field(default_factory=dict)   # parameter -> (low, high), drawn in this order


class _Frame:
    """The site's position and orientation: 'n' towards the street, 't' along it."""

    def __init__(self, site):
        self.x, self.y = float(site.x), float(site.y)
        self.nx, self.ny = site.facing
        self.tx, self.ty = -self.ny, self.nx
        self.span = site.span

    def square(self, cx, cy, s, angle=0.0):
        r = rect(cx - s / 2, cy - s / 2, cx + s / 2, cy + s / 2)
        return affinity.rotate(r, angle, origin=(cx, cy)) if angle else r

    def oriented(self, cx, cy, along, across):
        """Rectangle centred at (cx, cy), 'along' the street and 'across' it."""
        ax, ay = self.tx * along / 2, self.ty * along / 2
        bx, by = self.nx * across / 2, self.ny * across / 2
        return Polygon([(cx - ax - bx, cy - ay - by), (cx + ax - bx, cy + ay - by),
                        (cx + ax + bx, cy + ay + by), (cx - ax + bx, cy - ay + by)])


# Height fields of sloped tops.
def _cone(cx, cy, radius, base, peak):
    return lambda xs, ys: (base + (peak - base) * np.clip(1 - np.hypot(xs - cx, ys - cy) / radius, 0, 1)).astype(np.float32)


def _pyramid(cx, cy, half, base, peak):
    return lambda xs, ys: (base + (peak - base) * np.clip(1 - np.maximum(np.abs(xs - cx), np.abs(ys - cy)) / half, 0, 1)).astype(np.float32)


def _dome(cx, cy, radius, base, peak):
    return lambda xs, ys: (base + (peak - base) * np.sqrt(np.clip(1 - (np.hypot(xs - cx, ys - cy) / radius) ** 2, 0, 1))).astype(np.float32)


def _g(geom, top):
    return Part(layer=GROUND, geometry=geom, top=top)


def _o(geom, bottom, top):
    return Part(layer=OVERHANG, geometry=geom, top=top, bottom=bottom)


# ----------------------------------------------------------------- the kinds
def _statue(f, p):
    x, y, ped = f.x, f.y, p["pedestal"]
    return LandmarkShape([_g(f.square(x, y, 2.2), ped), _g(circle(x, y, 0.5), ped + 2.2),
                          _g(circle(x + 0.1 * f.nx, y + 0.1 * f.ny, 0.28), ped + 2.6)], ped + 2.6)


def _tower(f, p):
    x, y, h = f.x, f.y, p["height"]
    return LandmarkShape([_g(f.square(x, y, 4.5), h), _g(f.square(x, y, 3.4), h + 3.0),
                          _g(f.square(x, y, 2.6), _pyramid(x, y, 1.3, h + 3.0, h + 7.0))], h + 7.0)


def _clock_tower(f, p):
    x, y, h = f.x, f.y, p["height"]
    body = f.square(x, y, 3.6)
    return LandmarkShape([_g(body, h), _g(f.square(x, y, 3.4), _pyramid(x, y, 1.7, h, h + 3.0)),
                          _o(f.square(x, y, 4.4).difference(body), h - 2.6, h - 0.6)], h + 3.0)


def _kiosk(f, p):
    body = f.oriented(f.x, f.y, 3.0, 2.4)
    return LandmarkShape([_g(body, 2.9), _o(f.oriented(f.x, f.y, 3.8, 3.2).difference(body), 2.5, 2.9)], 2.9)


def _fountain(f, p):
    x, y, r = f.x, f.y, p["radius"]
    return LandmarkShape([_g(circle(x, y, r), 0.6), _g(circle(x, y, r - 0.4), 0.35),
                          _g(circle(x, y, 0.5), 1.6), _g(circle(x, y, 0.25), 2.8),
                          _o(circle(x, y, 1.3).difference(circle(x, y, 0.5)), 1.3, 1.6)], 2.8)


def _obelisk(f, p):
    x, y, h = f.x, f.y, p["height"]
    return LandmarkShape([_g(f.square(x, y, 2.6), 0.8), _g(f.square(x, y, 1.3), h),
                          _g(f.square(x, y, 1.0), _pyramid(x, y, 0.5, h, h + 1.2))], h + 1.2)


def _water_tower(f, p):
    x, y, h = f.x, f.y, p["height"]
    return LandmarkShape([_g(circle(x, y, 1.5), h),
                          _o(circle(x, y, 4.0), h, _dome(x, y, 4.0, h + 4.0, h + 5.5))], h + 5.5)


def _bus_shelter(f, p):
    cx, cy = f.x + f.nx * 0.6, f.y + f.ny * 0.6       # towards the street
    roof = f.oriented(cx, cy, 4.6, 1.9)
    back = f.oriented(cx - f.nx * 0.85, cy - f.ny * 0.85, 4.6, 0.25)
    side = f.oriented(cx + f.tx * 2.175, cy + f.ty * 2.175, 0.25, 1.9)
    return LandmarkShape([_g(back, 2.6), _g(side, 2.6), _o(roof, 2.35, 2.6)], 2.6)


def _sign_board(f, p):
    cx, cy = f.x + f.nx * 0.5, f.y + f.ny * 0.5
    p1 = f.oriented(cx - f.tx * 2.0, cy - f.ty * 2.0, 0.3, 0.3)
    p2 = f.oriented(cx + f.tx * 2.0, cy + f.ty * 2.0, 0.3, 0.3)
    board = f.oriented(cx, cy, 4.3, 0.5)
    return LandmarkShape([_g(p1, 4.4), _g(p2, 4.4), _o(board, 2.4, 4.3)], 4.4)


def _phone_booth(f, p):
    return LandmarkShape([_g(f.oriented(f.x, f.y, 1.1, 1.1), 2.5)], 2.5)


def _advertising_column(f, p):
    x, y = f.x, f.y
    return LandmarkShape([_g(circle(x, y, 0.65), _dome(x, y, 0.65, 3.0, 3.3)),
                          _o(circle(x, y, 0.85).difference(circle(x, y, 0.65)), 2.75, 3.0)], 3.3)


def _memorial_column(f, p):
    x, y = f.x, f.y
    return LandmarkShape([_g(f.square(x, y, 2.4), 1.0), _g(circle(x, y, 0.5), 8.8),
                          _o(f.square(x, y, 1.5).difference(circle(x, y, 0.5)), 8.4, 9.0),
                          _g(circle(x, y, 0.3), 10.5)], 10.5)


def _sphere_sculpture(f, p):
    x, y, r = f.x, f.y, p["radius"]
    c = 0.8 + r
    underside = lambda xs, ys: (c - np.sqrt(np.clip(r * r - (xs - x) ** 2 - (ys - y) ** 2, 0, None))).astype(np.float32)
    return LandmarkShape([_g(f.square(x, y, 0.9), 0.9),
                          _o(circle(x, y, r), underside, _dome(x, y, r, c, c + r))], c + r)


def _pyramid_sculpture(f, p):
    x, y, h = f.x, f.y, p["height"]
    return LandmarkShape([_g(f.square(x, y, 4.4), _pyramid(x, y, 2.2, 0.3, h))], h)


def _cube_sculpture(f, p):
    x, y = f.x, f.y
    return LandmarkShape([_g(f.square(x, y, 1.6), 0.6), _g(f.square(x, y, 2.0, angle=p["angle"]), 2.6)], 2.6)


def _gazebo(f, p):
    x, y, r = f.x, f.y, 3.0
    parts = [_g(circle(x, y, r), 0.35)]
    for a in np.arange(8) * (math.pi / 4):
        parts.append(_g(circle(x + (r - 0.35) * math.cos(a), y + (r - 0.35) * math.sin(a), 0.18), 2.7))
    parts.append(_o(circle(x, y, r + 0.4), 2.7, _cone(x, y, r + 0.4, 3.0, 4.6)))
    return LandmarkShape(parts, 4.6)


def _round_tower(f, p):
    x, y, h = f.x, f.y, p["height"]
    return LandmarkShape([_g(circle(x, y, 2.6), h), _g(circle(x, y, 2.2), _cone(x, y, 2.2, h, h + 3.5))], h + 3.5)


def _arch(f, p):
    x, y = f.x, f.y
    p1 = f.oriented(x - f.tx * 2.6, y - f.ty * 2.6, 1.2, 1.2)
    p2 = f.oriented(x + f.tx * 2.6, y + f.ty * 2.6, 1.2, 1.2)
    return LandmarkShape([_g(p1, 5.6), _g(p2, 5.6), _o(f.oriented(x, y, 4.0, 1.2), 4.4, 5.6)], 5.6)


def _footbridge(f, p):
    """Stair towers at both ends of the span, a deck with railings between them."""
    (xa, ya), (xb, yb) = f.span
    half = 1.5
    if ya == yb:     # deck runs along x (across a north-south road)
        a0, a1, c = xa, xb, ya
        t1 = rect(a0 - 3.5, c - 2.0, a0, c + 2.0)
        t2 = rect(a1, c - 2.0, a1 + 3.5, c + 2.0)
        deck = rect(a0, c - half, a1, c + half)
        rail = lambda xs, ys: np.where(np.abs(ys - c) > half - 0.3, 7.0, 6.0).astype(np.float32)
    else:
        a0, a1, c = ya, yb, xa
        t1 = rect(c - 2.0, a0 - 3.5, c + 2.0, a0)
        t2 = rect(c - 2.0, a1, c + 2.0, a1 + 3.5)
        deck = rect(c - half, a0, c + half, a1)
        rail = lambda xs, ys: np.where(np.abs(xs - c) > half - 0.3, 7.0, 6.0).astype(np.float32)
    return LandmarkShape([_g(t1, 7.0), _g(t2, 7.0), _o(deck, 5.0, rail)], 7.0)


LANDMARK_KINDS = {
    "statue": LandmarkKind(_statue, {"pedestal": (1.1, 1.6)}),
    "tower": LandmarkKind(_tower, {"height": (17.0, 21.0)}),
    "clock_tower": LandmarkKind(_clock_tower, {"height": (12.0, 15.0)}),
    "kiosk": LandmarkKind(_kiosk),
    "fountain": LandmarkKind(_fountain, {"radius": (2.6, 3.4)}),
    "obelisk": LandmarkKind(_obelisk, {"height": (10.0, 13.0)}),
    "water_tower": LandmarkKind(_water_tower, {"height": (11.0, 13.0)}),
    "bus_shelter": LandmarkKind(_bus_shelter),
    "sign_board": LandmarkKind(_sign_board),
    "phone_booth": LandmarkKind(_phone_booth),
    "advertising_column": LandmarkKind(_advertising_column),
    "memorial_column": LandmarkKind(_memorial_column),
    "sphere_sculpture": LandmarkKind(_sphere_sculpture, {"radius": (1.4, 1.8)}),
    "pyramid_sculpture": LandmarkKind(_pyramid_sculpture, {"height": (3.5, 5.0)}),
    "cube_sculpture": LandmarkKind(_cube_sculpture, {"angle": (15.0, 40.0)}),
    "gazebo": LandmarkKind(_gazebo),
    "round_tower": LandmarkKind(_round_tower, {"height": (13.0, 17.0)}),
    "arch": LandmarkKind(_arch),
    "footbridge": LandmarkKind(_footbridge),
}


def landmark_shape(site, rng) -> LandmarkShape:
    """Parts of the landmark at ``site`` (a layout.LandmarkSite), its kind's
    parameters drawn from ``rng``."""
    kind = LANDMARK_KINDS.get(site.kind)
    if kind is None:
        raise ValueError(f"unknown landmark kind {site.kind!r}")
    params = {name: float(rng.uniform(low, high)) for name, (low, high) in kind.ranges.items()}
    return kind.build(_Frame(site), params)
