"""Surface colours and a top-down orthophoto of the simulated world.

``surface_albedo`` gives the unlit colour of every ground column top and
overhang (what the street-view renderer shades); ``orthophoto`` lights that
from above: canopy over ground, roof slopes shaded from the height field,
ambient occlusion at wall feet, and cast shadows of buildings, trees and
landmarks for a season's sun. Summer: green grass and crowns, high sun.
Winter: snow on roofs and grass, leafless see-through crowns, low sun and
long shadows. Everything is seeded by the world's seed and the season, and
vectorised (no per-cell Python loops).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from rasterio import features as rfeatures
from rasterio.transform import Affine

from ..classes import CLASS_CODES
from .noise import value_noise
from .solids import palette
from .world_model import SEASONS, World

ROAD, SIDEWALK, BUILDING, VEGETATION, CROSSWALK, OTHER = (
    CLASS_CODES["road"], CLASS_CODES["sidewalk"], CLASS_CODES["building"],
    CLASS_CODES["vegetation"], CLASS_CODES["crosswalk"], CLASS_CODES["other"])

ROOF_COLOURS = {
    "red_tile": (168, 74, 52), "brown_tile": (122, 78, 58), "dark_metal": (64, 68, 74),
    "grey_tile": (118, 114, 112), "bitumen": (60, 60, 63), "grey_membrane": (138, 138, 141),
    "gravel": (152, 144, 130), "light_membrane": (192, 192, 190),
}
ASPHALT = (86, 87, 91)
PAVING = (170, 167, 160)
PLAZA = (178, 152, 132)
GRAVEL = (186, 172, 142)
PAVED_YARD = (142, 138, 131)
MARKING = (232, 232, 226)
GRASS = (88, 136, 56)
CANOPY = (52, 94, 40)
BRANCHES = (108, 98, 88)
TRUNK = (78, 62, 46)
SNOW = (236, 239, 244)
SNOW_PACKED = (206, 209, 214)
DRY_GRASS = (128, 114, 84)


def sun_angles(world: World, season: str):
    """(azimuth clockwise from north, elevation) of the sun in degrees:
    around noon in June or January at Tartu's latitude, varied a little by seed."""
    _check_season(season)
    u = np.random.default_rng([int(world.seed), 77]).random(2)
    if season == "summer":
        return 140.0 + 40.0 * u[0], 44.0 + 8.0 * u[1]
    return 165.0 + 30.0 * u[0], 9.0 + 4.0 * u[1]


def _check_season(season):
    if season not in SEASONS:
        raise ValueError(f"season must be one of {SEASONS}, not {season!r}")


def _rng(world, season, salt):
    return np.random.default_rng([int(world.seed), SEASONS.index(season), salt])


def _hash01(ix, iy, salt):
    """Deterministic per-tile random number in [0, 1) (integer hash; vectorised)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h = (h * 2654435761) & 0xFFFFFFFF
    return ((h >> 8) & 0xFFFF).astype(np.float32) / 65536.0


def _burn(world, feats, value_of):
    """Rasterise (geom, attrs) features to int32 values (0 outside)."""
    shapes = [(g, int(value_of(i, a))) for i, (g, a) in enumerate(feats)]
    if not shapes:
        return np.zeros(world.shape, np.int32)
    tr = Affine(world.cell, 0.0, world.origin_x, 0.0, -world.cell, world.origin_y)
    return rfeatures.rasterize(shapes, out_shape=world.shape, transform=tr, fill=0, dtype="int32")


def _crossing_frame(geometry):
    """(x0, y0, ux, uy, length) of a crosswalk polygon: a corner of its minimum
    rotated rectangle, the unit vector of the rectangle's long side (the
    direction a pedestrian crosses, along which the bars alternate) and that
    side's length; None for a degenerate polygon."""
    corners = np.asarray(geometry.minimum_rotated_rectangle.exterior.coords)[:4]
    if len(corners) < 4:
        return None
    sides = [corners[1] - corners[0], corners[2] - corners[1]]
    long_side = max(sides, key=lambda v: float(np.hypot(*v)))
    length = float(np.hypot(*long_side))
    if length < 1.0:
        return None
    start = corners[0] if long_side is sides[0] else corners[1]
    return (float(start[0]), float(start[1]), float(long_side[0] / length), float(long_side[1] / length), length)


def _lerp(a, b, t):
    t = np.asarray(t, np.float32)
    if t.ndim == a.ndim - 1:
        t = t[..., None]
    return a + (np.asarray(b, np.float32) - a) * t


def _layers(world: World, season: str):
    """Float colour layers: ground column tops, overhangs."""
    _check_season(season)
    winter = season == "winter"
    rows, cols = world.shape
    cell = world.cell
    rng = _rng(world, season, 11)
    cls = world.ground_class
    gh = world.ground_height
    # Noise fields, in cells: fine grain, mid (~1 m) and low (~10 m) frequency.
    n_fine = rng.standard_normal((rows, cols)).astype(np.float32)
    n_mid = value_noise(rng=rng, shape=(rows, cols), scale_cells=1.0 / cell, octaves=2)
    n_low = value_noise(rng=rng, shape=(rows, cols), scale_cells=10.0 / cell, octaves=3)
    col = np.arange(cols)
    row = np.arange(rows)
    X = ((col + 0.5) * cell)[None, :]                  # metres east of the origin
    Y = (-(row + 0.5) * cell)[:, None]                 # metres north of the origin (<= 0)
    ix = np.floor(X / 1.0).astype(np.int64)
    iy = np.floor(-Y / 1.0).astype(np.int64)

    g = np.zeros((rows, cols, 3), np.float32)

    # Roads: asphalt with grain and repair patches; dashed centre lines.
    m = (cls == ROAD) | (cls == CROSSWALK)
    asphalt = np.float32(ASPHALT) * (1 + 0.05 * n_low + 0.035 * n_mid + 0.05 * n_fine)[..., None]
    asphalt *= np.where(n_low > 1.3, 0.86, 1.0)[..., None]         # patched stretches
    g[m] = asphalt[m]
    roads = world.features.get("road", [])
    segs = [(gm, a) for gm, a in roads if a.get("kind") == "segment"]
    seg_idx = _burn(world, segs, lambda i, a: i + 1)
    if segs:
        axis = np.array([0] + [1 if a["axis"] == "ns" else 2 for _, a in segs])[seg_idx]
        centre = np.array([0.0] + [a["centre"] - (world.origin_x if a["axis"] == "ns" else world.origin_y)
                                   for _, a in segs])[seg_idx]
        across = np.where(axis == 1, X - centre, -Y + centre)      # Y is negative northing
        along = np.where(axis == 1, -Y, X)
        dash = (axis > 0) & (np.abs(across) <= 0.13) & (np.mod(along, 6.0) < 3.0) & (cls == ROAD)
        g[dash] = _lerp(g[dash], MARKING, 0.85 - 0.15 * np.clip(n_mid[dash], 0, 1))
    # Zebra crossings: 0.5 m bars parallel to the traffic, 0.5 m gaps.
    wear = np.clip(0.92 - 0.12 * np.abs(n_mid) - (0.35 if winter else 0.0) * np.clip(n_low, 0, 1), 0, 1)
    cw = world.features.get("crosswalk", [])
    # The grid city's crossings carry their axis and edges; any other layout's
    # (OpenStreetMap, municipal layers) get theirs from the polygon's shape.
    gridded = [(gm, a) for gm, a in cw if "axis" in a]
    cw_idx = _burn(world, gridded, lambda i, a: i + 1)
    if gridded:
        axis = np.array([0] + [1 if a["axis"] == "ns" else 2 for _, a in gridded])[cw_idx]
        e0 = np.array([0.0] + [a["edge0"] - (world.origin_x if a["axis"] == "ns" else world.origin_y)
                               for _, a in gridded])[cw_idx]
        e1 = np.array([0.0] + [a["edge1"] - (world.origin_x if a["axis"] == "ns" else world.origin_y)
                               for _, a in gridded])[cw_idx]
        pos = np.where(axis == 1, X, Y)
        rel = pos - e0
        bar = (cw_idx > 0) & (np.floor((rel - 0.25) / 0.5).astype(np.int64) % 2 == 0) \
            & (rel > 0.25) & (pos < e1 - 0.25) & (cls == CROSSWALK)
        g[bar] = _lerp(g[bar], MARKING, wear[bar])
    shaped = [(gm, _crossing_frame(gm)) for gm, a in cw if "axis" not in a]
    shaped = [(gm, f) for gm, f in shaped if f is not None]
    shaped_idx = _burn(world, shaped, lambda i, a: i + 1)
    if shaped:
        frames = np.array([(0.0, 0.0, 1.0, 0.0, 0.0)] + [f for _, f in shaped])[shaped_idx]
        wx, wy = X + world.origin_x, Y + world.origin_y
        rel = (wx - frames[..., 0]) * frames[..., 2] + (wy - frames[..., 1]) * frames[..., 3]
        bar = (shaped_idx > 0) & (np.floor((rel - 0.25) / 0.5).astype(np.int64) % 2 == 0) \
            & (rel > 0.25) & (rel < frames[..., 4] - 0.25) & (cls == CROSSWALK)
        g[bar] = _lerp(g[bar], MARKING, wear[bar])

    # Sidewalks: concrete pavers with 1 m tiles; plazas red paving; park paths gravel.
    sw = world.features.get("sidewalk", [])
    kinds = {"sidewalk": 1, "plaza": 2, "path": 3}
    sw_kind = _burn(world, sw, lambda i, a: kinds.get(a.get("kind"), 1))
    tile = _hash01(ix, iy, 5)
    joint = ((np.mod(X, 1.0) < cell) | (np.mod(-Y, 1.0) < cell)).astype(np.float32)
    paving = np.float32(PAVING) * (0.94 + 0.1 * tile + 0.03 * n_fine - 0.08 * joint)[..., None]
    t2 = _hash01(np.floor(X / 0.5).astype(np.int64), np.floor(-Y / 0.5).astype(np.int64), 9)
    plaza = np.float32(PLAZA) * (0.9 + 0.18 * t2 + 0.03 * n_fine)[..., None]
    gravel = np.float32(GRAVEL) * (1 + 0.04 * n_low + 0.07 * n_fine)[..., None]
    m = cls == SIDEWALK
    g[m] = paving[m]
    mk = m & (sw_kind == 2)
    g[mk] = plaza[mk]
    mk = m & (sw_kind == 3)
    g[mk] = gravel[mk]

    # Paved yards and anything else of class "other".
    yard = np.float32(PAVED_YARD) * (1 + 0.05 * n_low + 0.05 * n_fine)[..., None]
    m = cls == OTHER
    g[m] = yard[m]

    # Grass (verges, parks, courtyards); tree trunks.
    grass = np.float32(GRASS) * (1 + 0.08 * n_mid + 0.05 * n_fine)[..., None]
    grass = _lerp(grass, (132, 150, 70), np.clip(0.35 * n_low, 0, 0.5))   # dry, yellower patches
    m = cls == VEGETATION
    g[m] = grass[m]

    # Roofs: material colour per building, tile courses on gables, plant rooms.
    roof_lut, axis_lut, height_lut, metal_lut = _building_luts(world)
    oid = world.object_id
    bm = (cls == BUILDING) & (oid > 0)
    b = oid[bm]
    rc = roof_lut[b]
    ax = axis_lut[b]
    xb, yb = np.broadcast_to(X, oid.shape)[bm], np.broadcast_to(-Y, oid.shape)[bm]
    course = np.where(ax == 1, yb, np.where(ax == 2, xb, 0.0))
    stripes = np.where(ax > 0, 0.07 * np.sin(2 * np.pi * course / 0.75), 0.0).astype(np.float32)
    rc = rc * (1 + stripes + 0.05 * n_mid[bm] + 0.035 * n_fine[bm])[:, None]
    plant = (ax == 0) & (gh[bm] > height_lut[b] + 0.3)
    rc[plant] = np.float32([172, 172, 170]) * (1 + 0.03 * n_fine[bm][plant])[:, None]
    g[bm] = rc

    # Landmark bodies in their own colour (lower parts a little darker).
    lm_lut = np.zeros((256, 3), np.float32)
    for lm in world.landmarks:
        lm_lut[lm.id] = lm.color
    lid = world.landmark_id
    lm_body = (lid > 0) & (cls == OTHER)
    shade = (0.78 + 0.22 * np.clip(gh / 3.0, 0, 1))[lm_body]
    g[lm_body] = lm_lut[lid[lm_body]] * (shade * (1 + 0.03 * n_fine[lm_body]))[:, None]

    # Overhang: tree crowns (own tint per tree), landmark decks and roofs.
    ov = np.zeros((rows, cols, 3), np.float32)
    has_o = world.overhang_top > 0
    crown = has_o & (world.overhang_class == VEGETATION)
    tint = _tree_tints(world, rng)
    if winter:
        branches = np.float32(BRANCHES) * (1 + 0.12 * n_mid + 0.1 * n_fine)[..., None]
        ov[crown] = branches[crown]
    else:
        leaf = np.float32(CANOPY) * (1 + 0.16 * n_mid + 0.1 * n_fine)[..., None]
        ov[crown] = leaf[crown] * tint[crown]
    lo = has_o & ~crown & (lid > 0)
    ov[lo] = lm_lut[lid[lo]] * (1 + 0.03 * n_fine[lo])[:, None]
    lo = has_o & ~crown & (lid == 0)
    ov[lo] = (150, 150, 150)

    if winter:
        _snow(world, g, n_fine, n_mid, n_low, metal_lut)

    trunk = (cls == VEGETATION) & (gh > 1.0)
    g[trunk] = TRUNK
    if world.solid_index is not None:
        _paint_solids(world, g, ov, n_fine)
    return g, ov


def _paint_solids(world, g, ov, n_fine):
    """Furniture, vehicles and people seen from above in their own colours."""
    top, _, _ = palette(world.solids)
    idx = world.solid_index
    on = idx > 0
    over = on & (world.overhang_top > 0) & (world.overhang_class == OTHER)
    ground = on & ~over
    g[ground] = top[idx[ground]] * (1 + 0.03 * n_fine[ground])[:, None]
    ov[over] = top[idx[over]]


def _snow(world, g, n_fine, n_mid, n_low, metal):
    """Winter ground: snow on grass and roofs, packed snow on sidewalks, slush
    along the curbs."""
    cls = world.ground_class
    oid = world.object_id
    snow = np.float32(SNOW) * (1 - 0.03 * np.abs(n_mid) - 0.015 * n_fine)[..., None]
    # Grass: snow, with dry grass showing through where it is thin.
    m = cls == VEGETATION
    thin = np.clip((n_low + 0.35 * n_mid - 1.1) * 1.2, 0, 1)
    g[m] = _lerp(snow, DRY_GRASS, thin * 0.55)[m]
    # Yards: trodden snow over the paving.
    m = (cls == OTHER) & (world.landmark_id == 0)
    g[m] = _lerp(g, SNOW_PACKED, np.clip(0.7 + 0.3 * n_low, 0, 0.95))[m]
    # Roofs: snow-covered, metal roofs shed part of it.
    bm = (cls == BUILDING) & (oid > 0)
    cover = np.clip(0.92 + 0.15 * n_low - 0.55 * metal[oid], 0, 1)
    g[bm] = _lerp(g, snow, cover)[bm]
    # Sidewalks: packed snow in patches; the paving shows where it is cleared.
    m = (cls == SIDEWALK)
    packed = np.float32(SNOW_PACKED) * (1 + 0.02 * n_fine)[..., None]
    g[m] = _lerp(g, packed, np.clip(0.55 + 0.5 * n_low, 0, 0.9))[m]
    # Roads: darker wet asphalt, snow banks along the curbs.
    m = (cls == ROAD) | (cls == CROSSWALK)
    g[m] *= 0.85
    cell = world.cell
    side = ((cls == SIDEWALK) | (cls == VEGETATION)).astype(np.uint8)
    k = max(int(round(0.8 / cell)), 1) * 2 + 1
    near = cv2.dilate(side, np.ones((k, k), np.uint8)).astype(bool) & m
    bank = np.clip(0.75 + 0.3 * n_mid, 0, 1)
    g[near] = _lerp(g, SNOW_PACKED, bank)[near]


def _building_luts(world):
    n = int(world.object_id.max()) + 1
    roof = np.zeros((n, 3), np.float32)
    axis = np.zeros(n, np.int8)
    height = np.zeros(n, np.float32)
    metal = np.zeros(n, np.float32)
    rng = np.random.default_rng([int(world.seed), 303])
    for _, a in world.features.get("building", []):
        i = int(a["id"])
        if i >= n:
            continue
        roof[i] = np.float32(ROOF_COLOURS.get(a.get("material"), (120, 120, 120))) * rng.uniform(0.9, 1.1)
        axis[i] = {"x": 1, "y": 2}.get(a.get("ridge", ""), 0)
        height[i] = float(a["height"]) - 0.35 if axis[i] == 0 else float(a["height"])
        metal[i] = 1.0 if a.get("material") == "dark_metal" else 0.0
    return np.clip(roof, 0, 255), axis, height, metal


def _tree_tints(world, rng):
    """A colour factor per tree crown (some yellower, some darker)."""
    rows, cols = world.shape
    tint = np.ones((rows, cols, 3), np.float32)
    if not world.trees:
        return tint
    f = rng.uniform(0.8, 1.2, (len(world.trees), 1)) * rng.uniform(0.9, 1.1, (len(world.trees), 3))
    # Draw the larger crowns first so small ones on top keep their own tint.
    for k in np.argsort([-t.crown_radius for t in world.trees], kind="stable"):
        t = world.trees[k]
        r0, c0 = world.to_cell(t.x + np.array([-t.crown_radius, t.crown_radius]),
                               t.y + np.array([t.crown_radius, -t.crown_radius]))
        ra, rb = max(int(r0[0]), 0), min(int(math.ceil(r0[1])) + 1, rows)
        ca, cb = max(int(c0[0]), 0), min(int(math.ceil(c0[1])) + 1, cols)
        if rb <= ra or cb <= ca:
            continue
        xs, ys = world.to_world(np.arange(ra, rb)[:, None], np.arange(ca, cb)[None, :])
        m = np.hypot(xs - t.x, ys - t.y) < t.crown_radius
        tint[ra:rb, ca:cb][m] = f[k]
    return tint


def surface_albedo(world: World, season: str):
    """Unlit surface colour: (ground_rgb, overhang_rgb), uint8 (rows, cols, 3)."""
    g, ov = _layers(world, season)
    return (np.clip(g, 0, 255).astype(np.uint8), np.clip(ov, 0, 255).astype(np.uint8))


# ---------------------------------------------------------------- lighting
def cast_shadow(height: np.ndarray, cell: float, azimuth: float, elevation: float) -> np.ndarray:
    """Fraction in shadow (0..1) of each cell of a height field for a sun at
    (azimuth clockwise from north, elevation), degrees.

    The grid is rotated so the shadows run along +columns; then a cell is lit
    unless some cell towards the sun rises above the sun ray through it, i.e.
    a running maximum of h + distance * tan(elevation) (one pass, vectorised)."""
    rows, cols = height.shape
    az = math.radians(azimuth)
    dc, dr = -math.sin(az), math.cos(az)          # shadow direction in (col, row)
    L = int(math.ceil(math.hypot(rows, cols))) + 4
    cc, rc = (cols - 1) / 2.0, (rows - 1) / 2.0
    M = np.array([[dc, dr, L / 2 - (cc * dc + rc * dr)],
                  [-dr, dc, L / 2 - (-cc * dr + rc * dc)]], np.float64)
    h = cv2.warpAffine(height.astype(np.float32), M, (L, L), flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=float(height.min()))
    k = cell * math.tan(math.radians(elevation))
    gval = h + (np.arange(L, dtype=np.float32) * np.float32(k))[None, :]
    run = np.maximum.accumulate(gval, axis=1)
    shade = np.zeros_like(h)
    shade[:, 1:] = (run[:, :-1] > gval[:, 1:] + 0.05).astype(np.float32)
    back = cv2.warpAffine(shade, M, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return np.clip(back, 0.0, 1.0)


def _illumination(world, dsm, season):
    az, el = sun_angles(world, season)
    cell = world.cell
    gy, gx = np.gradient(dsm.astype(np.float32), cell)
    # Wall steps are not slopes: cap them so only roofs and crowns shade.
    cap = 1.2
    mag = np.hypot(gx, gy)
    scale = np.where(mag > cap, cap / np.maximum(mag, 1e-6), 1.0)
    gx, gy = gx * scale, gy * scale
    # Normal (east, north, up); rows run south so d/dnorth = -d/drow.
    nx, ny, nz = -gx, gy, np.ones_like(gx)
    norm = np.sqrt(nx * nx + ny * ny + 1.0)
    sa, ca = math.sin(math.radians(az)), math.cos(math.radians(az))
    se, ce = math.sin(math.radians(el)), math.cos(math.radians(el))
    direct = (nx * sa * ce + ny * ca * ce + nz * se) / norm / se
    return np.clip(direct, 0.0, 1.6), az, el


def orthophoto(world: World, season: str) -> np.ndarray:
    """A top-down RGB orthophoto (uint8, rows x cols x 3) for 'summer' or 'winter'."""
    _check_season(season)
    winter = season == "winter"
    top_g, ov = _layers(world, season)
    rng = _rng(world, season, 23)
    has_o = world.overhang_top > 0
    crown = has_o & (world.overhang_class == VEGETATION)
    rgb = np.where(has_o[..., None], ov, top_g)
    if winter:
        # Leafless crowns: the ground shows through the branches.
        see = np.clip(0.45 + 0.25 * value_noise(rng=rng, shape=world.shape, scale_cells=0.5 / world.cell, octaves=1), 0.2, 0.7)
        rgb[crown] = _lerp(ov, top_g, see)[crown]

    dsm = world.surface_height()
    direct, az, el = _illumination(world, dsm, season)
    solid = np.where(has_o & ~crown, world.overhang_top, world.ground_height).astype(np.float32)
    solid = np.maximum(solid, world.ground_height)
    s_solid = cast_shadow(solid, world.cell, az, el)
    s_all = cast_shadow(dsm, world.cell, az, el)
    shadow = np.maximum(s_solid, (0.4 if winter else 0.85) * s_all)
    shadow = cv2.GaussianBlur(shadow, (0, 0), 0.8)
    if winter:
        direct = np.where(crown, 0.6 * direct + 0.4, direct)   # branches barely shade themselves
    # Ambient occlusion: darker at the foot of walls and inside crowns' edges.
    k = int(round(3.0 / world.cell)) | 1
    ao = np.clip((cv2.blur(dsm, (k, k)) - dsm) / 6.0, 0.0, 1.0)
    amb = 0.5 if winter else 0.4
    light = (amb + (1 - amb) * direct * (1 - shadow)) * (1 - 0.35 * ao)
    sky = np.float32([0.93, 0.97, 1.07]) if not winter else np.float32([0.9, 0.96, 1.1])
    tint = 1 + (sky - 1) * shadow[..., None]
    img = rgb * light[..., None] * tint
    # Camera look: slight blur, grading and sensor noise.
    img = cv2.GaussianBlur(img, (0, 0), 0.55)
    if winter:
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * 0.8 + np.float32([-2, 0, 4])
    else:
        img = img * np.float32([1.02, 1.0, 0.96]) + 4
    img += rng.normal(0.0, 2.2, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)
