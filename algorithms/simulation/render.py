"""Exact, fast ray casting through the 2.5D simulated world: pinhole camera
frames (RGB, z-depth, class labels, landmark ids) and Ouster-like LiDAR scans.

Both sensors are level (zero pitch and roll), so every image column and every
LiDAR azimuth is one vertical plane through the sensor. For each column we
walk the grid exactly along the horizontal direction (all x- and y- cell
boundary crossings, one sorted row per column) and get each cell's entry and
exit horizontal distance. A ray of vertical slope m from height z0 hits the
ground column [0, H] of a cell iff m < T, where T is the largest slope that
still touches the column inside the cell ((H - z0)/s_in if H > z0, else
(H - z0)/s_out). The first hit of every ray of every column is then one
cumulative max of T along each column and one flat ``searchsorted`` (the
thresholds are squashed into (-1, 1) and offset per column, so all columns
share one sorted array). Overhangs (sparse: canopy, decks) hit a contiguous
slope interval per cell; they are enumerated as (cell, ray) pairs and combined
with the ground hits by minimum distance. Depth, labels and ranges are
therefore exact for the rasterised world: tops at the exact plane
intersection, walls at cell boundaries.

Conventions (see docs/simulation.md, "Rendering"):
- world: x east, y north, z up (metres); heading is a compass angle
  (0 = north, 90 = east, clockwise).
- camera: OpenCV frame, x right, y down, z forward; pixel (u, v) has its
  centre at integer coordinates; ``depth`` is z-depth along the optical axis.
- LiDAR: sensor frame x forward, y left, z up; row 0 is the top beam; column
  j has azimuth theta_j = -2*pi*j/columns (clockwise from straight ahead).
"""
from __future__ import annotations

import math
import weakref
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ..classes import CLASS_CODES, NODATA
from .solids import palette, solid_cells
from .world_model import World

SKY = NODATA  # label of pixels where nothing is hit

# Kinds of hit surface, per ray.
HIT_NONE, HIT_TOP, HIT_WALL, HIT_OV_TOP, HIT_OV_BOTTOM, HIT_OV_SIDE = range(6)

# Default OS1-64 beam altitudes: uniform, top beam first.
OS1_64_BEAM_ALTITUDES_DEG = np.linspace(22.5, -22.5, 64)

_EPS_S = 1e-6      # smallest horizontal distance used in slopes (avoids 1/0)
_PAD = 2           # empty cells around the world: a ray leaving it stops there
_BIG = 1e30        # "no more crossings" (finite, so the tag bit stays a number)
_COL_OFFSET = 4.0  # per-column key offset; squashed slopes lie in (-1, 1)


# ---------------------------------------------------------------- dataclasses
@dataclass
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx],
                         [0.0, self.fy, self.cy],
                         [0.0, 0.0, 1.0]])

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float,
                 vfov_deg: float | None = None) -> "CameraIntrinsics":
        """Square pixels unless ``vfov_deg`` is given; principal point at the
        image centre ((w-1)/2, (h-1)/2, pixel centres at integers)."""
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        fy = fx if vfov_deg is None else (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        return cls(int(width), int(height), float(fx), float(fy),
                   (width - 1) / 2.0, (height - 1) / 2.0)

    from_hfov = from_fov   # alias


@dataclass
class CameraFrame:
    rgb: np.ndarray        # uint8 (h, w, 3)
    depth: np.ndarray      # float32 (h, w), z-depth in metres, 0 = nothing hit
    labels: np.ndarray     # uint8 (h, w), class code of the hit surface, 255 sky
    landmarks: np.ndarray  # uint8 (h, w), landmark id, 0 none
    intrinsics: CameraIntrinsics | None = None
    pose: tuple = ()       # (x, y, z, heading_deg) in the world


@dataclass
class LidarScan:
    range_m: np.ndarray        # float32 (beams, columns), 0 = no return
    reflectivity: np.ndarray   # uint8 (beams, columns)
    xyz: np.ndarray            # float32 (beams, columns, 3), sensor frame
    azimuth_rad: np.ndarray    # float64 (columns,), theta_j = -2*pi*j/columns
    beam_altitudes_deg: np.ndarray  # (beams,), row 0 = top beam
    labels: np.ndarray | None = None     # uint8 class of the return, 255 none
    landmarks: np.ndarray | None = None  # uint8 landmark id, 0 none
    pose: tuple = ()           # (x, y, z, heading_deg) in the world


@dataclass
class _Hits:
    """First hit of every ray, (columns, rays) arrays, rays ascending in slope."""
    s: np.ndarray      # float64 horizontal distance, inf = none
    kind: np.ndarray   # uint8 HIT_* code
    cell: np.ndarray   # int64 flat index into the padded per-cell arrays (where kind != HIT_NONE)
    axis: np.ndarray   # uint8 0: entered through an x-boundary (face normal +-x), 1: y
    slopes: np.ndarray
    dirs: np.ndarray   # (columns, 2) unit horizontal directions (east, north)


def _squash(m):
    """Monotone map R -> (-1, 1), cheaper than arctan."""
    return m / (1.0 + np.abs(m))


def _hash01(a):
    """Deterministic pseudo-random [0, 1) from non-negative integers."""
    a = (np.asarray(a, dtype=np.uint64) * np.uint64(2654435761)) & np.uint64(0xFFFFFFFF)
    a ^= a >> np.uint64(15)
    a = (a * np.uint64(2246822519)) & np.uint64(0xFFFFFFFF)
    a ^= a >> np.uint64(13)
    return (a & np.uint64(0xFFFF)).astype(np.float32) / 65536.0


# Façade base colours, one picked per building from its object id.
_FACADE_PALETTE = np.array([
    (214, 200, 172), (232, 228, 216), (200, 166, 122), (168, 92, 72),
    (156, 156, 152), (214, 192, 124), (182, 196, 202), (128, 116, 104),
    (222, 214, 196), (190, 120, 96)], dtype=np.float32)

# Fallback albedo per class when no orthophoto albedo is given.
_CLASS_RGB = np.full((256, 3), 128, dtype=np.uint8)
_CLASS_RGB[0] = (120, 118, 110)
_CLASS_RGB[1] = (78, 78, 82)
_CLASS_RGB[2] = (160, 156, 148)
_CLASS_RGB[3] = (120, 104, 98)
_CLASS_RGB[4] = (70, 110, 50)
_CLASS_RGB[5] = (210, 210, 205)

# LiDAR reflectivity (Ouster-like 0..255 scale, Lambertian targets) per class:
# asphalt dark, paint bright, foliage bright at 865 nm.
_CLASS_REFL = np.full(256, 50.0, dtype=np.float32)
_CLASS_REFL[[0, 1, 2, 3, 4, 5]] = [50.0, 16.0, 42.0, 70.0, 115.0, 190.0]
_LANDMARK_REFL = 95.0


class Renderer:
    """Per-world flattened arrays and tables, built once and reused."""

    def __init__(self, world: World):
        self._key = self._make_key(world)
        self.rows, self.cols = world.shape
        self.cell = float(world.cell)
        self.ox = float(world.origin_x)
        self.oy = float(world.origin_y)
        # Every per-cell array is padded by _PAD empty cells and flattened:
        # rays index them with one flat index (row * cols_p + col).
        self.cols_p = self.cols + 2 * _PAD

        def pad(a, value=0, dtype=None):
            a = np.asarray(a, dtype=dtype)
            return np.pad(a, _PAD, mode="constant", constant_values=value).ravel()

        self.height = pad(world.ground_height, -1e6, np.float32)   # pad: never hit
        self.gclass = pad(world.ground_class, 0, np.uint8)
        ov_top = pad(world.overhang_top, 0, np.float32)
        ov_bot = pad(world.overhang_bottom, 0, np.float32)
        self.has_ov = (ov_top > 0) & (ov_top > ov_bot)
        self.ov_top = ov_top
        self.ov_bot = ov_bot
        self.oclass = pad(world.overhang_class, 0, np.uint8)
        self.object_id = pad(world.object_id, 0)
        self.landmark_id = pad(world.landmark_id, 0, np.uint8)
        # Per-cell texture in [0.88, 1.12), seeded by the world: fixed in the
        # world so that it moves consistently between frames (stereo, LiDAR).
        rng = np.random.default_rng(int(world.seed) * 7919 + 17)
        self.texture = rng.uniform(0.88, 1.12, self.height.size).astype(np.float32)
        self.landmark_rgb = np.zeros((256, 3), dtype=np.float32)
        for lm in world.landmarks or []:
            if 0 < int(lm.id) < 256:
                self.landmark_rgb[int(lm.id)] = lm.color[:3]
        # Reflectivity of every cell's ground top and overhang, texture included.
        refl_g = _CLASS_REFL[self.gclass].copy()
        bld = self.object_id > 0
        refl_g[bld] *= 0.75 + 0.5 * _hash01(self.object_id[bld].astype(np.int64))
        refl_g[self.landmark_id > 0] = _LANDMARK_REFL
        self.refl_ground = refl_g * self.texture
        self.refl_over = _CLASS_REFL[self.oclass] * self.texture
        # Solids (furniture, vehicles, people): a palette index per cell
        # (None: the world has none and no frame has overlaid any yet).
        self.solids = list(world.solids)
        self.solid_pal = None
        self.solid_top = self.solid_side = self.solid_refl = None
        if world.solid_index is not None:
            self.solid_pal = pad(world.solid_index, 0, np.uint16)
            self.solid_top, self.solid_side, self.solid_refl = palette(self.solids)
            on = self.solid_pal > 0
            ground_part = on & ~self.has_ov
            self.refl_ground[ground_part] = self.solid_refl[self.solid_pal[ground_part]] * self.texture[ground_part]
            over_part = on & self.has_ov & (self.oclass == 0)
            self.refl_over[over_part] = self.solid_refl[self.solid_pal[over_part]] * self.texture[over_part]

    @staticmethod
    def _make_key(world):
        return (id(world.ground_height), id(world.overhang_top), id(world.ground_class),
                world.ground_height.shape, float(world.cell))

    # ------------------------------------------------------- moving solids
    @contextmanager
    def overlay(self, solids):
        """Draw ``solids`` (moving vehicles, cyclists, pedestrians at one
        instant) into the cached arrays for the frames rendered inside the
        ``with`` block; everything is restored on leaving it."""
        solids = list(solids or [])
        if not solids:
            yield
            return
        if self.solid_pal is None:
            self.solid_pal = np.zeros(self.height.size, np.uint16)
            self.solid_top, self.solid_side, self.solid_refl = palette([])
        saved = (self.solid_top, self.solid_side, self.solid_refl)
        first = len(self.solids)
        # the movers' palette entries follow the static solids' ones
        top_rgb, side_rgb, refl = (np.concatenate([old, new[1:]])
                                   for old, new in zip(saved, palette(solids)))
        self.solid_top, self.solid_side, self.solid_refl = top_rgb, side_rgb, refl
        undo = []
        try:
            for k, s in enumerate(solids):
                r, c, top, part = solid_cells(s, origin_x=self.ox, origin_y=self.oy, cell=self.cell,
                                              shape=(self.rows, self.cols))
                flat = (r + _PAD) * self.cols_p + (c + _PAD)
                free = (self.object_id[flat] == 0) & (self.landmark_id[flat] == 0)
                flat, top, part = flat[free], top[free], part[free]
                if not flat.size:
                    continue
                z = np.float32(np.median(self.height[flat])) + top
                up = z > self.height[flat]
                flat, z, part = flat[up], z[up], part[up]
                pal = (2 * (first + k) + part).astype(np.uint16)
                undo.append((flat, self.height[flat].copy(), self.gclass[flat].copy(),
                             self.solid_pal[flat].copy(), self.refl_ground[flat].copy()))
                self.height[flat] = z
                self.gclass[flat] = s.label
                self.solid_pal[flat] = pal
                self.refl_ground[flat] = refl[pal] * self.texture[flat]
            yield
        finally:
            for flat, h, g, p, rf in reversed(undo):
                self.height[flat], self.gclass[flat], self.solid_pal[flat], self.refl_ground[flat] = h, g, p, rf
            self.solid_top, self.solid_side, self.solid_refl = saved

    # ----------------------------------------------------------- core caster
    def cast(self, x0: float, y0: float, z0: float, dirs: np.ndarray,
             slopes: np.ndarray, s_max: float) -> _Hits:
        """First hit of each ray. ``dirs`` (C, 2) unit horizontal directions,
        ``slopes`` (C, R) rise per horizontal metre, ascending along axis 1,
        ``s_max`` the horizontal search limit in metres."""
        dirs = np.asarray(dirs, dtype=np.float64)
        slopes = np.asarray(slopes, dtype=np.float64)
        C, R = slopes.shape
        cell, P = self.cell, _PAD
        dx, dy = dirs[:, 0], dirs[:, 1]
        gx = (x0 - self.ox) / cell           # fractional column
        gy = (self.oy - y0) / cell           # fractional row (grows southwards)
        # Horizontal interval of each column inside the world (slab method),
        # and the segment range [k_lo, k_hi) it covers: segments are counted
        # from the start cell, one per boundary crossed.
        t_lo = np.zeros(C)
        t_hi = np.full(C, float(s_max))
        for g, d, n in ((gx, dx, self.cols), (gy, -dy, self.rows)):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (0.0 - g) * cell / d, (n - g) * cell / d
            par = np.abs(d) < 1e-12
            inside = 0.0 <= g < n
            ta = np.where(par, -np.inf if inside else np.inf, ta)
            tb = np.where(par, np.inf if inside else -np.inf, tb)
            t_lo = np.maximum(t_lo, np.minimum(ta, tb))
            t_hi = np.minimum(t_hi, np.maximum(ta, tb))
        col0, row0 = math.floor(gx), math.floor(gy)

        def k_at(t):                          # segment index of the point at distance t
            return (np.abs(np.floor(gx + t * dx / cell) - col0)
                    + np.abs(np.floor(gy - t * dy / cell) - row0)).astype(np.int64)

        empty = t_lo >= t_hi
        k_hi = np.where(empty, 0, k_at(np.maximum(t_hi - 1e-4, t_lo)) + 1)
        k_lo = np.where(empty | (t_lo <= 0), 0, k_at(t_lo + 1e-4))
        L = max(int(k_hi.max()), 1)           # segments kept per column
        # Boundary crossings, x and y, tagged in the lowest mantissa bit
        # (0: x-boundary, 1: y-boundary; 1 ulp is far below the metre scale)
        # and sorted per column as int32 (positive floats sort like ints).
        seqs = []
        for tag, g, d in ((0, gx, dx), (1, gy, -dy)):
            ad = np.abs(d)
            # The start cell is floor(g): going backwards its own lower
            # boundary comes first (at distance 0 when g is an integer).
            first = np.where(d > 0, math.floor(g) + 1 - g, g - math.floor(g))
            with np.errstate(divide="ignore", invalid="ignore"):
                s0 = np.where(ad > 1e-12, first * cell / ad, _BIG)
                ds = np.where(ad > 1e-12, cell / ad, 0.0)
            K = min(int(math.ceil(float(t_hi.max()) * float(ad.max()) / cell)) + 2, L + 1)
            sq = np.minimum(s0[:, None] + ds[:, None] * np.arange(K), _BIG).astype(np.float32)
            bits = sq.view(np.int32)
            bits &= ~1
            bits |= tag
            seqs.append(bits)
        cross = np.sort(np.concatenate(seqs, axis=1), axis=1)[:, :L]
        if cross.shape[1] < L:                # fewer crossings than segments: pad
            cross = np.concatenate([cross, np.full((C, L - cross.shape[1]),
                                                   np.float32(_BIG).view(np.int32))], axis=1)
        ytag = (cross & 1).astype(np.int32)
        # Flat (padded) cell index of every segment: one step per crossing.
        cp = self.cols_p
        sx = np.where(dx > 0, 1, -1).astype(np.int32)
        sy = np.where(dy > 0, -cp, cp).astype(np.int32)
        flat0 = (row0 + P) * cp + (col0 + P)
        flat = np.empty((C, L), dtype=np.int32)
        flat[:, 0] = flat0
        inc = sx[:, None] + ytag[:, :L - 1] * (sy - sx)[:, None]
        np.cumsum(inc, axis=1, out=flat[:, 1:])
        flat[:, 1:] += flat0
        # Segments past a column's exit (or before its entry) leave the grid:
        # keep their indices in bounds, they are masked as invalid below.
        np.clip(flat, 0, self.height.size - 1, out=flat)
        # S[:, k] = entry distance of segment k, S[:, k + 1] its exit.
        S = np.empty((C, L + 1), dtype=np.float32)
        S[:, 0] = 0.0
        S[:, 1:] = cross.view(np.float32)
        S_in, S_out = S[:, :L], S[:, 1:]
        kk = np.arange(L)
        valid = (kk >= k_lo[:, None]) & (kk < k_hi[:, None])

        H = np.take(self.height, flat)
        dz = H - np.float32(z0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            T = dz / np.where(dz > 0, np.maximum(S_in, np.float32(_EPS_S)), S_out)
        np.copyto(T, np.float32(-np.inf), where=~valid)   # never hit
        # Cumulative max along each column, row-wise on the transposed layout
        # (numpy's accumulate along the long axis is slow).
        cm = np.ascontiguousarray(T.T)
        for i in range(1, L):
            np.maximum(cm[i - 1], cm[i], out=cm[i])
        # Only the records (where the running max rises) can be first hits;
        # squash them and offset per column so one searchsorted serves all.
        rec = np.empty((L, C), dtype=bool)
        rec[0] = cm[0] > -np.inf
        np.greater(cm[1:], cm[:-1], out=rec[1:])
        rc, rk = np.nonzero(rec.T)
        rkey = np.append(_squash(cm[rk, rc].astype(np.float64)) + _COL_OFFSET * rc, np.inf)
        rc, rk = np.append(rc, -1), np.append(rk, 0)   # sentinel: "no hit"
        ray_key = _squash(slopes) + (_COL_OFFSET * np.arange(C))[:, None]
        ray_key_flat = ray_key.ravel()
        j = np.searchsorted(rkey, ray_key_flat, side="right").reshape(C, R)
        hit = rc[j] == np.arange(C)[:, None]
        hc = np.where(hit, rc[j], 0)
        hk = np.where(hit, rk[j], 0)

        si = S[hc, hk].astype(np.float64)
        Hh = H[hc, hk].astype(np.float64)
        z_in = z0 + slopes * si
        wall = z_in < Hh
        with np.errstate(divide="ignore", invalid="ignore"):
            s_top = (Hh - z0) / slopes
        s = np.where(hit, np.where(wall, si, s_top), np.inf)
        kind = np.where(hit, np.where(wall, HIT_WALL, HIT_TOP), HIT_NONE).astype(np.uint8)
        cellidx = flat[hc, hk].astype(np.int64)
        # Entered through a y-boundary iff the crossing before it was one.
        axis_r = np.where(hk > 0, ytag[hc, np.maximum(hk - 1, 0)], 1).astype(np.uint8)

        # ---- overhangs: sparse cells, each hits a contiguous slope interval.
        ovm = np.take(self.has_ov, flat) & valid
        oc, ok = np.nonzero(ovm)
        if oc.size:
            ocell = flat[oc, ok]
            B = self.ov_bot[ocell].astype(np.float64) - z0
            Tt = self.ov_top[ocell].astype(np.float64) - z0
            a_in = np.maximum(S[oc, ok].astype(np.float64), _EPS_S)
            a_out = np.maximum(S[oc, ok + 1].astype(np.float64), a_in)
            lo = np.minimum(B / a_in, B / a_out)
            hi = np.maximum(Tt / a_in, Tt / a_out)
            off = _COL_OFFSET * oc
            a = np.searchsorted(ray_key_flat, _squash(lo) + off, side="left")
            b = np.searchsorted(ray_key_flat, _squash(hi) + off, side="right")
            # Rays inside the previous overhang cell of the same column are hit
            # there (nearer): drop them, which keeps pairs near the visible area.
            same = np.zeros(oc.size, dtype=bool)
            same[1:] = oc[1:] == oc[:-1]
            ap = np.empty_like(a)
            bp = np.empty_like(b)
            ap[1:], bp[1:] = a[:-1], b[:-1]
            drop = ~same | (ap >= bp)
            ap = np.where(drop, b, ap)
            bp = np.where(drop, b, bp)
            e1 = np.minimum(b, ap)
            st2 = np.maximum(a, bp)
            starts = np.concatenate([a, st2])
            lens = np.maximum(np.concatenate([e1 - a, b - st2]), 0)
            owner = np.concatenate([np.arange(oc.size)] * 2)
            n_pairs = int(lens.sum())
            if n_pairs:
                pid = np.repeat(owner, lens)
                offs = np.cumsum(lens) - lens
                ray = np.arange(n_pairs) - np.repeat(offs - starts, lens)
                m = slopes.ravel()[ray]
                sin_p = a_in[pid]
                Bp, Tp = B[pid], Tt[pid]
                zr = m * sin_p                  # ray height above z0 at entry
                with np.errstate(divide="ignore", invalid="ignore"):
                    sp = np.where(zr < Bp, Bp / m, np.where(zr > Tp, Tp / m, sin_p))
                kp = np.where(zr < Bp, HIT_OV_BOTTOM,
                              np.where(zr > Tp, HIT_OV_TOP, HIT_OV_SIDE)).astype(np.uint8)
                s_flat = s.ravel()
                better = sp < s_flat[ray]
                ray, sp, kp, pid = ray[better], sp[better], kp[better], pid[better]
                # Min-scatter: repeated indices keep an arbitrary value, so
                # repeat on the losers until every ray holds its minimum.
                todo = np.ones(ray.size, dtype=bool)
                while todo.any():
                    s_flat[ray[todo]] = sp[todo]
                    todo = sp < s_flat[ray]
                won = sp == s_flat[ray]
                wr, wp = ray[won], pid[won]
                kind.ravel()[wr] = kp[won]
                cellidx.ravel()[wr] = ocell[wp]
                ax = np.where(ok[wp] > 0, ytag[oc[wp], np.maximum(ok[wp] - 1, 0)], 1)
                axis_r.ravel()[wr] = ax
                s = s_flat.reshape(C, R)
        return _Hits(s=s, kind=kind, cell=cellidx, axis=axis_r, slopes=slopes, dirs=dirs)

    # --------------------------------------------------------------- camera
    def render_camera(self, albedo, x, y, z, heading_deg, intrinsics: CameraIntrinsics,
                      max_range=150.0, sun=(150.0, 40.0), supersample=1) -> CameraFrame:
        ss = int(supersample)
        if ss > 1:
            # Render ss x ss sub-pixels and box-filter the colour (anti-aliased
            # edges, sub-pixel stereo); depth, labels and landmarks come from
            # the sub-pixel at the pixel centre (ss odd) so they stay exact.
            K = intrinsics
            big = CameraIntrinsics(K.width * ss, K.height * ss, K.fx * ss, K.fy * ss,
                                   (K.cx + 0.5) * ss - 0.5, (K.cy + 0.5) * ss - 0.5)
            f = self.render_camera(albedo, x, y, z, heading_deg, big, max_range, sun, 1)
            rgb = f.rgb.reshape(K.height, ss, K.width, ss, 3).mean(axis=(1, 3))
            c = ss // 2
            return CameraFrame(rgb=np.round(rgb).astype(np.uint8),
                               depth=np.ascontiguousarray(f.depth[c::ss, c::ss]),
                               labels=np.ascontiguousarray(f.labels[c::ss, c::ss]),
                               landmarks=np.ascontiguousarray(f.landmarks[c::ss, c::ss]),
                               intrinsics=K, pose=f.pose)
        K = intrinsics
        w, h = int(K.width), int(K.height)
        hd = math.radians(heading_deg)
        fwd = np.array([math.sin(hd), math.cos(hd)])
        right = np.array([math.cos(hd), -math.sin(hd)])
        a = (np.arange(w) - K.cx) / K.fx               # x/z of each column
        n = np.sqrt(1.0 + a * a)                        # horizontal length of (a, 1)
        dirs = (a[:, None] * right + fwd) / n[:, None]
        v = np.arange(h)[::-1]                          # ascending slope = rising v reversed
        slopes = (K.cy - v)[None, :] / (K.fy * n[:, None])
        hits = self.cast(x, y, z, dirs, slopes, float(max_range))
        s = hits.s
        dist = s * np.sqrt(1.0 + slopes * slopes)       # Euclidean range
        hit = (hits.kind != HIT_NONE) & (dist <= max_range)
        s = np.where(hit, s, 0.0)
        rgb = self._shade_camera(albedo, hits, hit, s, dist, x, y, z, max_range, sun)

        def img(arr):                                   # (w, h reversed) -> (h, w)
            return np.ascontiguousarray(arr[:, ::-1].T)

        depth = (s / n[:, None]).astype(np.float32)
        cls = self._classes(hits, hit)
        lmk = np.where(hit, np.take(self.landmark_id, hits.cell), 0).astype(np.uint8)
        return CameraFrame(rgb=np.ascontiguousarray(rgb[:, ::-1].transpose(1, 0, 2)),
                           depth=img(depth), labels=img(cls), landmarks=img(lmk),
                           intrinsics=K, pose=(x, y, z, heading_deg))

    def _classes(self, hits, hit):
        ov = hits.kind >= HIT_OV_TOP
        cls = np.where(ov, np.take(self.oclass, hits.cell), np.take(self.gclass, hits.cell))
        return np.where(hit, cls, SKY).astype(np.uint8)

    def _shade_camera(self, albedo, hits, hit, s, dist, x0, y0, z0, max_range, sun):
        C, R = s.shape
        kind, cellidx, slopes = hits.kind, hits.cell, hits.slopes
        dx = hits.dirs[:, 0:1]
        dy = hits.dirs[:, 1:2]
        px = x0 + dx * s
        py = y0 + dy * s
        pz = z0 + slopes * s
        ground_rgb, over_rgb = (None, None) if albedo is None else albedo
        top = kind == HIT_TOP
        ovk = kind >= HIT_OV_TOP
        col = np.empty((C, R, 3), dtype=np.float32)
        # Base colour: orthophoto albedo where the surface is seen from above
        # (sampled at the exact hit point), per-cell colour elsewhere.
        g_cell = self._sample(ground_rgb, cellidx, None, None, self.gclass)
        g_top = self._sample(ground_rgb, cellidx, px, py, self.gclass)
        col[:] = np.where(top[..., None], g_top, g_cell * 0.85)
        o_cell = self._sample(over_rgb, cellidx, None, None, self.oclass)
        tex = np.take(self.texture, cellidx)[..., None]
        col = np.where(ovk[..., None], o_cell * tex, col)
        # Façades: building walls get a base colour per building and windows.
        wall = kind == HIT_WALL
        oid = np.take(self.object_id, cellidx).astype(np.int64)
        lmk = np.take(self.landmark_id, cellidx)
        fac = wall & (oid > 0) & (lmk == 0)
        if fac.any():
            along = np.where(hits.axis == 0, py, px)[fac]
            zf = pz[fac]
            o = oid[fac]
            hsh = _hash01(o)
            base = _FACADE_PALETTE[(hsh * len(_FACADE_PALETTE)).astype(np.int64)]
            base = base * (0.9 + 0.2 * _hash01(o + 7))[:, None]
            Hc = np.take(self.height, cellidx[fac])
            period = 2.4 + 0.8 * _hash01(o + 3)
            u = np.mod(along + 10.0 * hsh, period) / period
            fz = np.mod(zf, 3.0)
            win = (u > 0.25) & (u < 0.75) & (fz > 0.9) & (fz < 2.3) & (zf > 0.8) & (zf < Hc - 0.7)
            wid = (np.floor((along + 10.0 * hsh) / period).astype(np.int64) * 131
                   + np.floor(zf / 3.0).astype(np.int64) * 7 + o) & 0x7FFFFFFF
            glass = np.array([62, 78, 98], dtype=np.float32) * (0.8 + 0.5 * _hash01(wid))[:, None]
            fc = np.where(win[:, None], glass, base)
            fc = np.where(((Hc - zf) < 0.35)[:, None], base * 0.7, fc)   # cornice
            col[fac] = fc
        # Tree trunks: tall, thin vegetation ground columns get bark.
        trunk = wall & (np.take(self.gclass, cellidx) == CLASS_CODES["vegetation"]) \
            & (np.take(self.height, cellidx) > 1.2)
        if trunk.any():
            col[trunk] = np.array([96, 76, 58], dtype=np.float32) * tex[trunk]
        # Landmark colour on its body; a road under a landmark deck keeps its own.
        lm = (lmk > 0) & (ovk | (np.take(self.height, cellidx) > 0.25)
                          | ~np.take(self.has_ov, cellidx))
        if lm.any():
            col[lm] = self.landmark_rgb[lmk[lm]] * tex[lm]
        # Solids in their own colours: tops and sides (a car's glazed cabin).
        if self.solid_pal is not None:
            pal = np.take(self.solid_pal, cellidx)
            own = hit & (pal > 0) & (~ovk | (np.take(self.oclass, cellidx) == 0))
            if own.any():
                p = pal[own]
                col[own] = np.where((top | (kind == HIT_OV_TOP))[own][:, None], self.solid_top[p],
                                    self.solid_side[p]) * tex[own]
        # Sun shading by face orientation (Lambert plus ambient sky light) of
        # the unlit albedo; no cast shadows (they need rays towards the sun).
        az, el = math.radians(sun[0]), math.radians(sun[1])
        sv = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
        amb, dif = 0.62, 0.5
        side = (kind == HIT_WALL) | (kind == HIT_OV_SIDE)
        nx = np.where(hits.axis == 0, -np.sign(dx), 0.0)
        ny = np.where(hits.axis == 1, -np.sign(dy), 0.0)
        lam = np.where(side, np.maximum(nx * sv[0] + ny * sv[1], 0.0), max(sv[2], 0.0))
        shade = amb + dif * lam
        shade = np.where(kind == HIT_OV_BOTTOM, 0.5, shade)        # under the canopy
        col *= shade[..., None].astype(np.float32)
        # Sky gradient by ray elevation; haze towards the horizon colour.
        horizon = np.array([206, 218, 230], dtype=np.float32)
        zenith = np.array([92, 142, 208], dtype=np.float32)
        t = np.clip(slopes / np.sqrt(1.0 + slopes * slopes), 0.0, 1.0) ** 0.6
        sky = horizon + (zenith - horizon) * t[..., None].astype(np.float32)
        f = (np.clip(dist / max_range, 0.0, 1.0) ** 2)[..., None].astype(np.float32)
        col = col * (1.0 - f) + horizon * f
        col = np.where(hit[..., None], col, sky)
        return np.clip(col, 0, 255).astype(np.uint8)

    def _sample(self, img, cellidx, px, py, classes):
        """Albedo of the hit: ``img`` at the world point (px, py) when given
        (any resolution covering the world), else at the cell."""
        if img is None:
            return _CLASS_RGB[np.take(classes, cellidx)].astype(np.float32)
        img = np.asarray(img)
        ar, ac = img.shape[:2]
        flat_img = img.reshape(-1, img.shape[2] if img.ndim == 3 else 1)[:, :3]
        if px is None:
            r = cellidx // self.cols_p
            c = np.clip(cellidx - r * self.cols_p - _PAD, 0, self.cols - 1)
            r = np.clip(r - _PAD, 0, self.rows - 1)
            r = (r * ar) // self.rows
            c = (c * ac) // self.cols
        else:
            c = np.clip(((px - self.ox) / self.cell * (ac / self.cols)).astype(np.int64), 0, ac - 1)
            r = np.clip(((self.oy - py) / self.cell * (ar / self.rows)).astype(np.int64), 0, ar - 1)
        out = np.take(flat_img, r * ac + c, axis=0).astype(np.float32)
        if out.shape[-1] == 1:
            out = np.repeat(out, 3, axis=-1)
        return out

    # ---------------------------------------------------------------- LiDAR
    def render_lidar(self, x, y, z, heading_deg, beam_altitudes_deg=None,
                     columns=1024, max_range=120.0) -> LidarScan:
        if beam_altitudes_deg is None:
            beam_altitudes_deg = OS1_64_BEAM_ALTITUDES_DEG
        alt = np.asarray(beam_altitudes_deg, dtype=np.float64)
        nb = alt.size
        order = np.argsort(alt, kind="stable")        # ascending slope
        e = np.radians(alt[order])
        theta = -2.0 * np.pi * np.arange(columns) / columns
        hd = math.radians(heading_deg)
        fwd = np.array([math.sin(hd), math.cos(hd)])
        left = np.array([-math.cos(hd), math.sin(hd)])
        dirs = np.cos(theta)[:, None] * fwd + np.sin(theta)[:, None] * left
        slopes = np.broadcast_to(np.tan(e), (columns, nb))
        hits = self.cast(x, y, z, dirs, slopes, float(max_range))
        ce = np.cos(e)[None, :]
        rng = hits.s / ce
        hit = (hits.kind != HIT_NONE) & (rng <= max_range) & (rng > 0)
        rng = np.where(hit, np.round(rng * 1000.0) / 1000.0, 0.0)   # Ouster: mm
        # Reflectivity: per-class/material table with the world's texture,
        # mildly darker at grazing incidence.
        ovk = hits.kind >= HIT_OV_TOP
        refl = np.where(ovk, np.take(self.refl_over, hits.cell), np.take(self.refl_ground, hits.cell))
        side = (hits.kind == HIT_WALL) | (hits.kind == HIT_OV_SIDE)
        d_n = np.where(hits.axis == 0, np.abs(dirs[:, 0:1]), np.abs(dirs[:, 1:2]))
        cos_inc = np.where(side, ce * d_n, np.abs(np.sin(e))[None, :])
        refl = refl * (0.6 + 0.4 * cos_inc)
        refl = np.where(hit, np.clip(np.round(refl), 1, 255), 0).astype(np.uint8)
        cls = self._classes(hits, hit)
        lmk = np.where(hit, np.take(self.landmark_id, hits.cell), 0).astype(np.uint8)
        # (columns, ascending beams) -> (beams as given, columns)
        inv = np.empty(nb, dtype=np.int64)
        inv[order] = np.arange(nb)

        def img(arr):
            return np.ascontiguousarray(arr[:, inv].T)

        rng_img = img(rng.astype(np.float32))
        e_img = np.radians(alt)[:, None]
        xyz = np.empty((nb, columns, 3), dtype=np.float32)
        xyz[..., 0] = rng_img * (np.cos(e_img) * np.cos(theta)[None, :])
        xyz[..., 1] = rng_img * (np.cos(e_img) * np.sin(theta)[None, :])
        xyz[..., 2] = rng_img * np.sin(e_img)
        return LidarScan(range_m=rng_img, reflectivity=img(refl), xyz=xyz,
                         azimuth_rad=theta, beam_altitudes_deg=alt.copy(),
                         labels=img(cls), landmarks=img(lmk), pose=(x, y, z, heading_deg))


# Renderers of live worlds, by id; an entry goes when its world is collected.
# Kept outside the World so that pickling or copying a world stays cheap.
_RENDERERS: dict = {}


def get_renderer(world: World) -> Renderer:
    """The world's cached Renderer (rebuilt if its rasters were replaced)."""
    key = id(world)
    entry = _RENDERERS.get(key)
    if entry is not None and entry[0]() is world and entry[1]._key == Renderer._make_key(world):
        return entry[1]
    r = Renderer(world)
    _RENDERERS[key] = (weakref.ref(world), r)
    weakref.finalize(world, _RENDERERS.pop, key, None)
    return r


def render_camera(world: World, albedo, x: float, y: float, z: float, heading_deg: float,
                  intrinsics: CameraIntrinsics, max_range: float = 150.0,
                  sun: tuple = (150.0, 40.0), supersample: int = 1, solids=None) -> CameraFrame:
    """Render a level pinhole camera at world (x, y, z) looking along compass
    ``heading_deg``. ``albedo`` is ``(ground_rgb, overhang_rgb)`` (uint8
    (rows, cols, 3) or any resolution covering the world) or None for class
    colours; ``sun`` is (azimuth_deg, elevation_deg). ``supersample`` > 1
    (odd) anti-aliases the colour; depth and labels stay point samples.
    ``solids`` (``world_model.Solid``: moving vehicles and people at this
    instant) are drawn for this frame only."""
    renderer = get_renderer(world)
    with renderer.overlay(solids):
        return renderer.render_camera(albedo, x, y, z, heading_deg, intrinsics,
                                      max_range=max_range, sun=sun, supersample=supersample)


def render_lidar(world: World, x: float, y: float, z: float, heading_deg: float,
                 beam_altitudes_deg=None, columns: int = 1024,
                 max_range: float = 120.0, solids=None) -> LidarScan:
    """Render a level spinning LiDAR (Ouster conventions, see module doc);
    ``solids`` as in ``render_camera``."""
    renderer = get_renderer(world)
    with renderer.overlay(solids):
        return renderer.render_lidar(x, y, z, heading_deg, beam_altitudes_deg,
                                     columns=columns, max_range=max_range)
