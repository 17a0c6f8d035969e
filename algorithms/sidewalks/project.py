"""Sidewalk masks into the map, and their fusion.

A camera mask is projected with a z-depth image (algorithms/camera/
projection.py camera_points): ``ground`` (the flat ground under the level
camera: z = h·fy / (v - cy) below the horizon; walkable surfaces are ground),
``mono``, ``stereo`` or ``lidar`` (algorithms/camera/depth.py), keeping the
points on the ground (below GROUND_MAX_Z) within GROUND_RANGE_M. A LiDAR mask
uses the scan's own points (sensor frame to map by the frame's position and
heading, through the LiDAR-camera calibration when the session has one).

``Fusion`` counts, per map cell, the frames that saw it (``seen``) and sums
their walkable probability (the mean over the frame's points in the cell),
each frame weighted by how near it saw the cell (``range_weights``: the
nearest views are the most exact, a far view counts where nothing nearer saw
the cell); a cell is walkable where the weighted mean over the frames that
saw it is at least one half."""
from __future__ import annotations

import numpy as np

from ..camera.projection import GROUND_MAX_Z, camera_points

GROUND_RANGE_M = 20.0       # m: farther ground points are too few and too uncertain per cell
CELL_M = 0.25
KERB_HEIGHT_M = 0.15        # m: a sidewalk's top above the road (a common kerb; the simulated cities' too)
LIDAR_GROUND_TOLERANCE_M = 0.35
RANGE_WEIGHT_M = 4.0        # m: a frame's vote in a cell weighs 1 / (1 + (range / RANGE_WEIGHT_M) ** RANGE_WEIGHT_POWER)
RANGE_WEIGHT_POWER = 4      # (chosen on tuning rides 16-18, 21, 24, 33: docs/sidewalks.md; 0: every view alike)


def ground_depth(shape, intrinsics, height_m, max_range=None):
    """z-depth (h, w) of the flat ground seen by a level pinhole camera ``height_m`` above it (0 above the
    horizon and beyond ``max_range``, default GROUND_RANGE_M)."""
    max_range = GROUND_RANGE_M if max_range is None else max_range
    h, w = shape
    fx, fy, cx, cy = intrinsics
    dv = np.arange(h, dtype=np.float32)[:, None] - np.float32(cy)
    z = np.where(dv > 0.5, height_m * fy / np.maximum(dv, 0.5), 0.0).astype(np.float32)
    z[z > max_range] = 0.0
    return np.broadcast_to(z, (h, w)).copy()


def walkable_ground_depth(prob, intrinsics, height_m, max_range=None, kerb_m=KERB_HEIGHT_M):
    """z-depth (h, w) of the flat ground under a level camera ``height_m`` above the road, the walkable
    pixels (probability at least one half: sidewalks, raised a kerb's height) on the plane ``kerb_m``
    higher, the others on the road's."""
    road = ground_depth(prob.shape, intrinsics, height_m, max_range)
    if not kerb_m:
        return road
    kerb = ground_depth(prob.shape, intrinsics, height_m - kerb_m, max_range)
    return np.where(prob >= 0.5, kerb, road)


def camera_ground(prob, depth, intrinsics, x, y, height_m, heading_deg, max_range=None):
    """Map points (E, N) of the ground pixels of one camera frame (within ``max_range``, default
    GROUND_RANGE_M) and their walkable probability."""
    max_range = GROUND_RANGE_M if max_range is None else max_range
    pts, keep = camera_points(depth, *intrinsics, x, y, height_m, heading_deg)
    rng = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
    ok = (pts[:, 2] < GROUND_MAX_Z) & (rng < max_range)
    return pts[ok, 0], pts[ok, 1], prob.ravel()[keep[ok]]


def lidar_ground(xyz, prob, x, y, heading_deg, lidar_to_camera=None):
    """Map points of the ground returns of one scan ((beams, columns, 3) sensor frame) and their
    walkable probability. ``lidar_to_camera`` (R, t): X_cam = R X_lidar + t, the camera heading
    ``heading_deg``; without it the LiDAR's x axis is taken to point along ``heading_deg``."""
    p = np.asarray(xyz, np.float64).reshape(-1, 3)
    pr = np.asarray(prob, np.float32).ravel()
    ok = np.isfinite(p).all(1) & (np.abs(p).sum(1) > 0)
    p, pr = p[ok], pr[ok]
    if lidar_to_camera is not None:
        R, t = lidar_to_camera
        c = p @ np.asarray(R, np.float64).T + np.asarray(t, np.float64).reshape(1, 3)
        fwd_x, left, up = c[:, 2], -c[:, 0], -c[:, 1]
    else:
        fwd_x, left, up = p[:, 0], p[:, 1], p[:, 2]
    horizontal = np.hypot(fwd_x, left)
    near = (horizontal > 1.5) & (horizontal < 10.0)
    if not near.any():
        return np.zeros(0), np.zeros(0), np.zeros(0, np.float32)
    ground_z = float(np.percentile(up[near], 10))
    keep = (up < ground_z + LIDAR_GROUND_TOLERANCE_M) & (horizontal < GROUND_RANGE_M)
    hd = np.radians(heading_deg)
    east = x + fwd_x[keep] * np.sin(hd) - left[keep] * np.cos(hd)
    north = y + fwd_x[keep] * np.cos(hd) + left[keep] * np.sin(hd)
    return east, north, pr[keep]


def track_headings(track_ns, east, north, query_ns, chord_m=4.0):
    """Compass heading of travel at ``query_ns`` from the track's positions: the bearing of the
    shortest chord centred on the time that spans ``chord_m`` (so standing still at the start or
    the end takes the heading of leaving or arriving, and GNSS jitter does not turn the frame).
    NaN where the whole track never moves that far."""
    t = np.asarray(track_ns, np.float64)
    ok = np.isfinite(east) & np.isfinite(north)
    t, e, n = t[ok], np.asarray(east, float)[ok], np.asarray(north, float)[ok]
    q = np.asarray(query_ns, np.float64)
    out = np.full(q.shape, np.nan)
    todo = np.ones(q.shape, bool)
    for half_s in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0):
        a, b = q - half_s * 1e9, q + half_s * 1e9
        de = np.interp(b, t, e) - np.interp(a, t, e)
        dn = np.interp(b, t, n) - np.interp(a, t, n)
        hit = todo & (np.hypot(de, dn) >= chord_m)
        out[hit] = np.degrees(np.arctan2(de[hit], dn[hit])) % 360.0
        todo &= ~hit
    return out


def imu_headings(imu_ns, yaw_deg, track_ns, east, north, query_ns, half_s=30.0, step_s=0.5, min_speed=1.0):
    """Compass heading at ``query_ns`` from the IMU's yaw angle (counter-clockwise positive, so the
    heading is its negative: algorithms/sensors/witmotion.py) plus the offset between the two over the
    ``half_s`` around each time: the circular mean of (track course - IMU heading) every ``step_s``
    where the track moves at ``min_speed`` or more (the course is the track_headings chord). The yaw
    is steady from frame to frame where the course, from positions a metre off, is not; the offset
    takes the declination and a slow drift of the yaw out. NaN where no moving stretch is that near."""
    t_imu = np.asarray(imu_ns, np.float64)
    yaw = np.asarray(yaw_deg, np.float64)
    ok = np.isfinite(t_imu) & np.isfinite(yaw)
    t_imu, yaw = t_imu[ok], yaw[ok]
    q = np.atleast_1d(np.asarray(query_ns, np.float64))
    if len(t_imu) < 2:
        return np.full(q.shape, np.nan)
    unwrapped = np.degrees(np.unwrap(np.radians(-yaw)))

    def heading_at(ns):
        return np.interp(ns, t_imu, unwrapped)
    t = np.asarray(track_ns, np.float64)
    samples = np.arange(t[0], t[-1], step_s * 1e9)
    e, n = np.asarray(east, np.float64), np.asarray(north, np.float64)
    speed = np.hypot(np.interp(samples + 0.5e9, t, e) - np.interp(samples - 0.5e9, t, e),
                     np.interp(samples + 0.5e9, t, n) - np.interp(samples - 0.5e9, t, n))
    samples = samples[speed >= min_speed]
    course = track_headings(t, e, n, samples)
    keep = np.isfinite(course)
    samples, course = samples[keep], course[keep]
    diff = np.radians(course - heading_at(samples))
    out = np.full(q.shape, np.nan)
    for k, tq in enumerate(q):
        near = np.abs(samples - tq) <= half_s * 1e9
        if near.any():
            offset = np.degrees(np.arctan2(np.sin(diff[near]).mean(), np.cos(diff[near]).mean()))
            out[k] = (heading_at(tq) + offset) % 360.0
    return out


def track_positions(track_ns, east, north, query_ns, half_s=1.0):
    """Positions (E, N) at ``query_ns`` from the track's fixes: a straight line fitted by least squares
    to the fixes within ``half_s`` of the time (weights falling linearly to the window's ends), so
    each fix's own noise is averaged out; where fewer than three fixes are that near, the track
    interpolated. ``half_s`` 0: interpolated."""
    t = np.asarray(track_ns, np.float64)
    e, n = np.asarray(east, np.float64), np.asarray(north, np.float64)
    ok = np.isfinite(t) & np.isfinite(e) & np.isfinite(n)
    t, e, n = t[ok], e[ok], n[ok]
    q = np.atleast_1d(np.asarray(query_ns, np.float64))
    out_e, out_n = np.interp(q, t, e), np.interp(q, t, n)
    if half_s <= 0:
        return out_e, out_n
    lo = np.searchsorted(t, q - half_s * 1e9)
    hi = np.searchsorted(t, q + half_s * 1e9, side="right")
    for k in range(len(q)):
        if hi[k] - lo[k] < 3:
            continue
        dt = (t[lo[k]:hi[k]] - q[k]) / 1e9
        w = np.maximum(1.0 - np.abs(dt) / half_s, 0.0) + 1e-6
        A = np.column_stack([np.ones_like(dt), dt]) * np.sqrt(w)[:, None]
        for out, v in ((out_e, e), (out_n, n)):
            coef, *_ = np.linalg.lstsq(A, v[lo[k]:hi[k]] * np.sqrt(w), rcond=None)
            out[k] = coef[0]
    return out_e, out_n


def doppler_positions(track_ns, east, north, speed, heading, query_ns, anchor_half_s=60.0, smoothing_s=1.0,
                      max_gap_s=2.0):
    """Positions (E, N) at ``query_ns`` from the receiver's velocity (``speed`` m/s along the compass
    ``heading`` of motion) integrated along the track, anchored to the fixes by the mean of their
    offset from it within ``anchor_half_s`` (weights falling linearly to the window's ends).

    A standalone fix's error wanders over tens of seconds (multipath, atmosphere) while its Doppler
    velocity is good to a few cm/s, so the integrated velocity has the path's shape within a few
    centimetres over a minute and the fixes only have to say where it lies: every frame of that
    minute then carries the same offset, which one registration to the orthophoto can take out.
    Where the heading is unknown (slow: ``heading_of_motion`` drops it) the step is the fixes' own,
    fitted over ``smoothing_s`` (track_positions); the track is cut at gaps over ``max_gap_s`` and
    each piece anchored on its own fixes. Queries outside the track are interpolated as there."""
    t = np.asarray(track_ns, np.float64)
    e, n = np.asarray(east, np.float64), np.asarray(north, np.float64)
    sp, hd = np.asarray(speed, np.float64), np.asarray(heading, np.float64)
    ok = np.isfinite(t) & np.isfinite(e) & np.isfinite(n)
    t, e, n, sp, hd = t[ok], e[ok], n[ok], sp[ok], hd[ok]
    q = np.atleast_1d(np.asarray(query_ns, np.float64))
    if len(t) < 3:
        return track_positions(t, e, n, q, smoothing_s)
    s = (t - t[0]) / 1e9
    moving = np.isfinite(sp) & np.isfinite(hd)
    ve, vn = np.where(moving, sp * np.sin(np.radians(hd)), 0.0), np.where(moving, sp * np.cos(np.radians(hd)), 0.0)
    fe, fn = track_positions(t, e, n, t, smoothing_s)
    dt = np.diff(s)
    both = moving[1:] & moving[:-1]
    step_e = np.where(both, 0.5 * (ve[1:] + ve[:-1]) * dt, np.diff(fe))
    step_n = np.where(both, 0.5 * (vn[1:] + vn[:-1]) * dt, np.diff(fn))
    cut = dt > max_gap_s
    step_e[cut] = step_n[cut] = 0.0
    path_e = np.concatenate([[0.0], np.cumsum(step_e)])
    path_n = np.concatenate([[0.0], np.cumsum(step_n)])
    piece = np.concatenate([[0], np.cumsum(cut)])
    anchor_e, anchor_n = np.empty_like(s), np.empty_like(s)
    for p in np.unique(piece):
        m = piece == p
        anchor_e[m] = _triangle_mean(s[m], e[m] - path_e[m], anchor_half_s)
        anchor_n[m] = _triangle_mean(s[m], n[m] - path_n[m], anchor_half_s)
    return np.interp(q, t, path_e + anchor_e), np.interp(q, t, path_n + anchor_n)


def _triangle_mean(s, v, half):
    """At each time of ``s`` (sorted, s), the mean of ``v`` weighted by max(0, 1 - |ds| / half),
    from running sums (linear in the number of samples)."""
    c0 = np.concatenate([[0.0], np.cumsum(np.ones_like(v))])
    c1 = np.concatenate([[0.0], np.cumsum(s)])
    v0 = np.concatenate([[0.0], np.cumsum(v)])
    v1 = np.concatenate([[0.0], np.cumsum(s * v)])
    lo = np.searchsorted(s, s - half, side="right")
    mid = np.searchsorted(s, s, side="right")
    hi = np.searchsorted(s, s + half, side="left")
    # left (s_j <= s_i): 1 - (s_i - s_j) / half; right (s_j > s_i): 1 - (s_j - s_i) / half
    a = 1.0 - s / half
    b = 1.0 + s / half
    num = a * (v0[mid] - v0[lo]) + (v1[mid] - v1[lo]) / half + b * (v0[hi] - v0[mid]) - (v1[hi] - v1[mid]) / half
    den = a * (c0[mid] - c0[lo]) + (c1[mid] - c1[lo]) / half + b * (c0[hi] - c0[mid]) - (c1[hi] - c1[mid]) / half
    return num / den


class Fusion:
    """Per-cell frame counts and walkable votes over a north-up grid (upper-left corner x0, y0)."""

    def __init__(self, x0, y0, rows, cols, cell=CELL_M):
        self.x0, self.y0, self.rows, self.cols, self.cell = x0, y0, rows, cols, cell
        self.seen = np.zeros((rows, cols), np.uint16)
        self.votes = np.zeros((rows, cols), np.float32)       # sum of weight x probability
        self.weights = np.zeros((rows, cols), np.float32)     # sum of the frames' weights

    @classmethod
    def around(cls, east, north, margin_m=GROUND_RANGE_M + 5.0, cell=CELL_M):
        x0 = np.floor((np.min(east) - margin_m) / cell) * cell
        y1 = np.ceil((np.max(north) + margin_m) / cell) * cell
        cols = int(np.ceil((np.max(east) + margin_m - x0) / cell))
        rows = int(np.ceil((y1 - (np.min(north) - margin_m)) / cell))
        return cls(float(x0), float(y1), rows, cols, cell)

    def frame_cells(self, east, north, prob):
        """One frame's points as the cells they reach (rows, cols) and the frame's mean probability
        in each."""
        c = np.floor((np.asarray(east) - self.x0) / self.cell).astype(np.int64)
        r = np.floor((self.y0 - np.asarray(north)) / self.cell).astype(np.int64)
        ok = (r >= 0) & (r < self.rows) & (c >= 0) & (c < self.cols)
        if not ok.any():
            return np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32)
        flat = r[ok] * self.cols + c[ok]
        cells, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
        mean = np.bincount(inverse, weights=np.asarray(prob, np.float64)[ok]) / counts
        return (cells // self.cols).astype(np.int32), (cells % self.cols).astype(np.int32), mean.astype(np.float32)

    def range_weights(self, rows, cols, x, y, scale_m=None, power=None):
        """Weights of a frame's cells (rows, cols) by their distance from the frame's position (x, y):
        1 / (1 + (range / scale_m) ** power) (defaults RANGE_WEIGHT_M, RANGE_WEIGHT_POWER; power 0 or
        no position: 1)."""
        scale_m = RANGE_WEIGHT_M if scale_m is None else scale_m
        power = RANGE_WEIGHT_POWER if power is None else power
        if not power or not scale_m or not (np.isfinite(x) and np.isfinite(y)):
            return np.ones(len(rows), np.float32)
        rng = np.hypot(self.x0 + (np.asarray(cols) + 0.5) * self.cell - x, self.y0 - (np.asarray(rows) + 0.5) * self.cell - y)
        return (1.0 / (1.0 + (rng / scale_m) ** power)).astype(np.float32)

    def add_cells(self, rows, cols, mean, weight=None):
        """A frame's cells (frame_cells; each once) counted, with its mean probability there and the
        frame's ``weight`` in each (range_weights; default 1)."""
        w = np.ones(len(rows), np.float32) if weight is None else np.asarray(weight, np.float32)
        self.seen[rows, cols] += 1
        self.votes[rows, cols] += w * mean
        self.weights[rows, cols] += w
        return len(rows)

    def add(self, east, north, prob):
        """One frame's points: each cell it reached counts once, with the frame's mean probability there."""
        return self.add_cells(*self.frame_cells(east, north, prob))

    def share(self):
        """Weighted mean walkable probability over the frames that saw each cell (NaN where none did)."""
        return np.where((self.seen > 0) & (self.weights > 0), self.votes / np.maximum(self.weights, 1e-30), np.nan)

    def walkable(self):
        s = self.share()
        return np.nan_to_num(s, nan=0.0) >= 0.5

    def empty_like(self):
        return Fusion(self.x0, self.y0, self.rows, self.cols, self.cell)

    @staticmethod
    def combined(fusions):
        """One fusion of several sensors' (same grid, most exact geometry first): a cell takes the
        share of the first sensor that saw it; ``seen`` counts every sensor's frames."""
        out = fusions[0].empty_like()
        share = np.full((out.rows, out.cols), np.nan, np.float32)
        for f in fusions:
            s = f.share()
            fill = np.isnan(share) & ~np.isnan(s)
            share[fill] = s[fill]
            out.seen += f.seen
        out.weights = out.seen.astype(np.float32)
        out.votes = np.nan_to_num(share, nan=0.0) * out.weights
        return out

    def transform(self):
        """GDAL geotransform of the grid."""
        return (self.x0, self.cell, 0.0, self.y0, 0.0, -self.cell)
