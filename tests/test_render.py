"""Ray casting through the 2.5D world (render.py) and the analytic
calibration scene, on small hand-made worlds with known answers."""
import math

import numpy as np
import pytest

from street2gis.algorithms.simulation.calibration_scene import (
    TARGET_SIDE, default_extrinsics, default_target_poses, render_calibration_scene)
from street2gis.algorithms.simulation.render import (
    OS1_64_BEAM_ALTITUDES_DEG, CameraIntrinsics, render_camera, render_lidar)
from street2gis.algorithms.classes import CLASS_CODES
from street2gis.algorithms.simulation.world_model import World

ROAD, SIDEWALK, BUILDING, VEG, CROSSWALK, OTHER = (CLASS_CODES[k] for k in (
    "road", "sidewalk", "building", "vegetation", "crosswalk", "other"))
OX, OY, CELL = 1000.0, 2000.0, 0.5


def flat_world(rows=240, cols=240, cell=CELL):
    """Flat road; the world spans x 1000..1120, y 1880..2000."""
    z = lambda dt=np.float32: np.zeros((rows, cols), dt)
    return World(seed=3, crs_epsg=32635, origin_x=OX, origin_y=OY, cell=cell,
                 ground_height=z(), ground_class=np.full((rows, cols), ROAD, np.uint8),
                 overhang_bottom=z(), overhang_top=z(), overhang_class=z(np.uint8),
                 object_id=z(np.uint16), landmark_id=z(np.uint8))


def cells(w, x0, x1, y0, y1):
    """Slice of the cells covering world x0..x1, y0..y1 (on cell boundaries)."""
    c0, c1 = round((x0 - OX) / w.cell), round((x1 - OX) / w.cell)
    r0, r1 = round((OY - y1) / w.cell), round((OY - y0) / w.cell)
    return slice(r0, r1), slice(c0, c1)


def add_box(w, x0, x1, y0, y1, h, oid=1000, cls=BUILDING):
    sl = cells(w, x0, x1, y0, y1)
    w.ground_height[sl], w.ground_class[sl], w.object_id[sl] = h, cls, oid


def add_overhang(w, mask, bottom, top, cls):
    w.overhang_bottom[mask], w.overhang_top[mask], w.overhang_class[mask] = bottom, top, cls


def disc_mask(w, x, y, r):
    xs, ys = w.to_world(*np.indices(w.shape))
    return (xs - x) ** 2 + (ys - y) ** 2 <= r * r


K = CameraIntrinsics.from_fov(256, 256, 90.0)
X0, Y0, Z0 = 1060.0, 1900.0, 1.6      # camera on the ground, 20 m north of the south edge


def test_intrinsics():
    k = CameraIntrinsics.from_fov(640, 480, 90.0)
    assert k.fx == pytest.approx(320.0) and k.fy == k.fx
    assert k.cx == 319.5 and k.cy == 239.5
    assert np.allclose(k.K, [[320, 0, 319.5], [0, 320, 239.5], [0, 0, 1]])


@pytest.mark.parametrize("heading", [0.0, 37.0, 90.0, 211.0])
def test_ground_depth_is_exact(heading):
    w = flat_world()
    f = render_camera(w, None, X0, Y0 + 40, Z0, heading, K, max_range=150.0)
    v = np.arange(K.height, dtype=float)[:, None]
    expected = Z0 * K.fy / (v - K.cy) * np.ones((1, K.width))
    seen = f.depth > 0
    below = (v > K.cy + 10) * np.ones((1, K.width), bool)
    # Rows well below the horizon hit the ground inside the world.
    assert seen[below].all()
    rel = np.abs(f.depth[below] - expected[below]) / expected[below]
    assert rel.max() < 1e-3
    assert (f.labels[below] == ROAD).all()
    # Above the horizon: sky, depth 0, label 255.
    above = (v < K.cy) * np.ones((1, K.width), bool)
    assert (f.depth[above] == 0).all() and (f.labels[above] == 255).all()
    assert f.rgb.shape == (256, 256, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and f.landmarks.max() == 0


def test_wall_depth_and_labels():
    w = flat_world()
    # Building whose south face is the cell boundary y = 1912 (12 m ahead).
    add_box(w, 1050.0, 1070.0, 1912.0, 1930.0, 9.0, oid=1007)
    f = render_camera(w, None, X0, Y0, Z0, 0.0, K)
    u = np.arange(K.width)
    v = np.arange(K.height)
    D = 12.0
    xw = X0 + (u - K.cx) / K.fx * D          # where each column meets the wall plane
    zw = Z0 + (K.cy - v) / K.fy * D          # height of each row there
    on_wall = ((xw > 1050.02) & (xw < 1069.98))[None, :] & ((zw > 0.02) & (zw < 8.98))[:, None]
    assert on_wall.sum() > 5000
    assert np.allclose(f.depth[on_wall], D, rtol=1e-5)
    assert (f.labels[on_wall] == BUILDING).all()
    # Above the wall top: sky; beside it: sky above the horizon.
    assert (f.labels[(zw > 9.05)[:, None] & ((xw > 1050.1) & (xw < 1069.9))[None, :]] == 255).all()
    # Below the wall foot: the road, with the plane depth.
    rows = v > K.cy + Z0 * K.fy / D + 1
    assert (f.labels[rows][:, 100:156] == ROAD).all()
    # Oblique view of the same face: z-depth from the plane equation.
    h = math.radians(30.0)
    g = render_camera(w, None, X0 + 4.0, Y0, Z0, 30.0, K)
    a = (u - K.cx) / K.fx
    Zexp = (1912.0 - Y0) / (-a * math.sin(h) + math.cos(h))
    xhit = X0 + 4.0 + Zexp * (a * math.cos(h) + math.sin(h))
    cols = (xhit > 1050.1) & (xhit < 1069.9) & (Zexp > 0)
    r = int(K.cy)                             # the horizon row hits the wall at camera height
    assert cols.sum() > 50
    assert np.allclose(g.depth[r, cols], Zexp[cols], rtol=1e-4)
    # A west face (x-boundary) seen looking east.
    e = render_camera(w, None, 1040.0, 1920.0, Z0, 90.0, K)
    assert e.depth[int(K.cy), int(K.cx)] == pytest.approx(10.0, rel=1e-5)
    assert e.labels[int(K.cy), int(K.cx)] == BUILDING


def _march(w, x, y, z, d, s_max=80.0, step=0.002):
    """Reference: first solid point along unit ray d by brute-force marching."""
    s = np.arange(step, s_max, step)
    p = np.array([x, y, z]) + s[:, None] * d
    r, c = w.to_cell(p[:, 0], p[:, 1])
    r, c = np.floor(r).astype(int), np.floor(c).astype(int)
    ok = (r >= 0) & (r < w.shape[0]) & (c >= 0) & (c < w.shape[1])
    r, c = np.clip(r, 0, w.shape[0] - 1), np.clip(c, 0, w.shape[1] - 1)
    solid = ok & ((p[:, 2] <= w.ground_height[r, c])
                  | ((w.overhang_top[r, c] > 0) & (p[:, 2] >= w.overhang_bottom[r, c])
                     & (p[:, 2] <= w.overhang_top[r, c])))
    i = np.argmax(solid)
    return (s[i], i) if solid[i] else (None, None)


def random_city():
    w = flat_world()
    rng = np.random.default_rng(0)
    for i in range(14):
        x0, y0 = rng.uniform(1035, 1085), rng.uniform(1897, 1945)
        add_box(w, x0, x0 + rng.integers(2, 8), y0, y0 + rng.integers(2, 8),
                rng.uniform(0.2, 12), oid=1000 + i)
    for x, y in zip(rng.uniform(1040, 1080, 6), rng.uniform(1895, 1935, 6)):
        add_overhang(w, disc_mask(w, x, y, rng.uniform(2, 4)), rng.uniform(2, 4), rng.uniform(5, 8), VEG)
    return w


def test_camera_matches_brute_force_marching():
    w = random_city()
    small = CameraIntrinsics.from_fov(64, 48, 100.0)
    checked = 0
    for x, y, z, hd in ((1061.3, 1890.7, 1.55, 8.0), (1052.1, 1915.2, 1.7, 133.0)):
        f = render_camera(w, None, x, y, z, hd, small, max_range=80.0)
        assert {BUILDING, VEG, ROAD} <= set(np.unique(f.labels))
        h = math.radians(hd)
        fwd, right = np.array([math.sin(h), math.cos(h), 0]), np.array([math.cos(h), -math.sin(h), 0])
        for v in range(0, small.height, 3):
            for u in range(0, small.width, 3):
                d = ((u - small.cx) / small.fx * right + fwd
                     - (v - small.cy) / small.fy * np.array([0, 0, 1.0]))
                n = np.linalg.norm(d)
                s, _ = _march(w, x, y, z, d / n)
                if s is None or s > 79:
                    assert f.depth[v, u] == 0 or f.depth[v, u] * n > 79
                    continue
                checked += 1
                assert abs(f.depth[v, u] - s / n) < 0.005, (u, v, f.depth[v, u], s / n)
    assert checked > 300


def test_lidar_matches_brute_force_marching():
    w = random_city()
    x, y, z = 1061.3, 1890.7, 1.8
    scan = render_lidar(w, x, y, z, 8.0, columns=128, max_range=80.0)
    h = math.radians(8.0)
    fwd, left = np.array([math.sin(h), math.cos(h)]), np.array([-math.cos(h), math.sin(h)])
    e = np.radians(scan.beam_altitudes_deg)
    checked = 0
    for b in range(0, 64, 4):
        for j in range(0, 128, 4):
            th = scan.azimuth_rad[j]
            dh = math.cos(th) * fwd + math.sin(th) * left
            d = np.array([dh[0] * math.cos(e[b]), dh[1] * math.cos(e[b]), math.sin(e[b])])
            s, _ = _march(w, x, y, z, d)
            if s is None or s > 79:
                continue
            checked += 1
            assert abs(scan.range_m[b, j] - s) < 0.005, (b, j, scan.range_m[b, j], s)
            p = scan.xyz[b, j]
            assert np.allclose(p, s * np.array([math.cos(e[b]) * math.cos(th),
                                                math.cos(e[b]) * math.sin(th), math.sin(e[b])]), atol=0.01)
    assert checked > 150


def test_canopy_seen_from_below_and_hides_behind():
    w = flat_world()
    add_box(w, 1040.0, 1080.0, 1930.0, 1935.0, 20.0, oid=1001)       # wall 30 m north
    canopy = disc_mask(w, 1060.0, 1910.0, 3.0)
    add_overhang(w, canopy, 3.0, 7.0, VEG)
    # Under the canopy, looking north: upward rows see its underside.
    f = render_camera(w, None, 1060.0, 1910.0, Z0, 0.0, K)
    v = np.arange(K.height)
    m = (K.cy - v) / K.fy
    with np.errstate(divide="ignore"):
        s_under = (3.0 - Z0) / m
    rows = (m > 0) & (s_under < 2.4)
    assert rows.sum() > 20
    assert (f.labels[rows, int(K.cx)] == VEG).all()
    assert np.allclose(f.depth[rows, int(K.cx)], s_under[rows], rtol=1e-5)
    # From 10 m south: rows through the canopy see vegetation, not the wall.
    g = render_camera(w, None, 1060.0, 1900.0, Z0, 0.0, K)
    col = g.labels[:, int(K.cx)]
    through = (Z0 + m * 7.5 > 3.3) & (Z0 + m * 7.5 < 6.7)     # inside the canopy 0.5 m in
    assert (col[through] == VEG).all()
    # Rows passing under it (below 3 m all the way to the wall) see the wall.
    under = (Z0 + m * 30.0 < 2.9) & (m >= 0)
    assert (col[under] == BUILDING).all()
    assert np.allclose(g.depth[under, int(K.cx)], 30.0, rtol=1e-5)
    # Rows going down that meet the road under the canopy (7..13 m): the
    # ground there stays visible, at its exact depth.
    with np.errstate(divide="ignore"):
        s_ground = Z0 / -m
    ground = (m < 0) & (s_ground > 7.5) & (s_ground < 12.5)
    assert ground.sum() >= 3
    assert (col[ground] == ROAD).all()
    assert np.allclose(g.depth[ground, int(K.cx)], s_ground[ground], rtol=1e-5)


def test_floating_deck():
    w = flat_world()
    sl = cells(w, 1040.0, 1080.0, 1910.0, 1914.0)
    mask = np.zeros(w.shape, bool)
    mask[sl] = True
    add_overhang(w, mask, 4.0, 4.5, OTHER)
    add_box(w, 1040.0, 1080.0, 1930.0, 1935.0, 20.0, oid=1001)
    f = render_camera(w, None, X0, Y0, Z0, 0.0, K)
    v = np.arange(K.height)
    m = (K.cy - v) / K.fy
    col_l, col_d = f.labels[:, int(K.cx)], f.depth[:, int(K.cx)]
    face = (Z0 + m * 10 > 4.02) & (Z0 + m * 10 < 4.48)          # south face at y = 1910
    assert face.any() and np.allclose(col_d[face], 10.0, rtol=1e-5) and (col_l[face] == OTHER).all()
    with np.errstate(divide="ignore"):
        s_b = (4.0 - Z0) / m
    bottom = (m > 0) & (s_b > 10.05) & (s_b < 13.95)
    assert bottom.any() and np.allclose(col_d[bottom], s_b[bottom], rtol=1e-5)
    assert (col_l[bottom] == OTHER).all()
    below = (m >= 0) & (Z0 + m * 30 < 3.9)
    assert (col_l[below] == BUILDING).all()


def test_albedo_is_sampled_on_tops():
    w = flat_world()
    ground_rgb = np.full(w.shape + (3,), 90, np.uint8)
    sl = cells(w, 1055.0, 1065.0, 1904.0, 1910.0)
    ground_rgb[sl] = (230, 30, 30)
    over_rgb = np.zeros_like(ground_rgb)
    f = render_camera(w, (ground_rgb, over_rgb), X0, Y0, Z0, 0.0, K)
    v = np.arange(K.height)
    s = Z0 * K.fy / np.maximum(v - K.cy, 1e-9)
    rows = (v > K.cy) & (s > 4.3) & (s < 9.7)
    px = f.rgb[rows, 120:136].reshape(-1, 3).astype(int)
    assert (px[:, 0] > px[:, 1] + 100).all()        # red patch on the road
    other = f.rgb[(v > K.cy) & (s < 3.5), 120:136].reshape(-1, 3).astype(int)
    assert (np.abs(other[:, 0] - other[:, 1]) < 10).all()


def test_landmarks_image():
    from street2gis.algorithms.simulation.world_model import Landmark
    w = flat_world()
    add_box(w, 1058.0, 1062.0, 1915.0, 1917.0, 6.0, oid=0, cls=OTHER)
    w.landmark_id[cells(w, 1058.0, 1062.0, 1915.0, 1917.0)] = 7
    w.landmarks = [Landmark(7, "red_clock_tower", "tower", 1060.0, 1916.0, 6.0, (200, 30, 30))]
    f = render_camera(w, None, X0, Y0, Z0, 0.0, K)
    c = int(K.cx)
    assert f.landmarks[int(K.cy), c] == 7 and f.labels[int(K.cy), c] == OTHER
    assert f.rgb[int(K.cy), c, 0] > 2 * f.rgb[int(K.cy), c, 1]
    assert (f.landmarks[f.labels == 255] == 0).all()


def test_lidar_ground_and_walls():
    w = flat_world()
    add_box(w, 1070.0, 1080.0, 1880.0, 2000.0, 15.0, oid=1002)     # wall x = 1070, 10 m east
    z = 1.8
    scan = render_lidar(w, X0, 1940.0, z, 0.0, OS1_64_BEAM_ALTITUDES_DEG, columns=1024, max_range=120.0)
    assert scan.range_m.shape == (64, 1024) and scan.xyz.shape == (64, 1024, 3)
    assert scan.range_m.dtype == np.float32
    e = np.radians(OS1_64_BEAM_ALTITUDES_DEG)
    assert np.allclose(scan.azimuth_rad, -2 * np.pi * np.arange(1024) / 1024)
    # Column 512 looks south (heading 0 + 180 deg): ground only.
    down = e < -0.05
    exp = z / np.sin(-e[down])
    assert np.abs(scan.range_m[down, 512] - exp).max() <= 0.0005 + 1e-6   # mm quantised
    assert (scan.range_m[e > 0.01, 512] == 0).all()                      # no return in the sky
    assert np.allclose(scan.xyz[down, 512, 2], -z, atol=1e-3)
    assert (scan.labels[down, 512] == ROAD).all()
    # Column 256: azimuth -90 deg = the sensor's right = east: the wall at 10 m.
    wall_rows = (z + 10 * np.tan(e) > 0.05) & (z + 10 * np.tan(e) < 14.95)
    assert np.abs(scan.range_m[wall_rows, 256] - 10 / np.cos(e[wall_rows])).max() <= 0.0005 + 1e-6
    assert (scan.labels[wall_rows, 256] == BUILDING).all()
    assert np.allclose(scan.xyz[wall_rows, 256, 1], -10.0, atol=2e-3)   # y left is negative
    # An oblique column: the wall plane x = 1070 at distance 10 / cos(az).
    j = 200
    th = scan.azimuth_rad[j]
    s_h = 10.0 / math.cos(th + math.pi / 2)
    ok = wall_rows & (z + s_h * np.tan(e) > 0.05) & (z + s_h * np.tan(e) < 14.95)
    assert np.abs(scan.range_m[ok, j] - s_h / np.cos(e[ok])).max() <= 0.0005 + 1e-6
    # Ranges are whole millimetres.
    r = scan.range_m[scan.range_m > 0].astype(np.float64)
    assert np.allclose(r * 1000, np.round(r * 1000), atol=0.02)


def test_lidar_heading_rotates_scan():
    w = flat_world()
    add_box(w, 1058.0, 1062.0, 1950.0, 1952.0, 10.0)
    a = render_lidar(w, X0, 1940.0, 1.8, 0.0, columns=512)
    b = render_lidar(w, X0, 1940.0, 1.8, 90.0, columns=512)
    # Heading 90: the box (north) appears at azimuth +90 deg = column 3/4.
    assert np.array_equal(a.labels[:, 0], b.labels[:, 384])
    assert np.allclose(a.range_m[:, 0], b.range_m[:, 384], atol=1.5e-3)


def test_reflectivity_differs_by_class():
    w = flat_world()
    w.ground_class[cells(w, 1000.0, 1120.0, 1920.0, 1923.0)] = CROSSWALK
    w.ground_class[cells(w, 1000.0, 1120.0, 1930.0, 1936.0)] = SIDEWALK
    add_box(w, 1040.0, 1080.0, 1950.0, 1960.0, 15.0)
    add_overhang(w, disc_mask(w, 1040.0, 1930.0, 3.5), 2.5, 7.0, VEG)
    scan = render_lidar(w, X0, 1930.0, 1.8, 0.0, columns=1024)
    means = {}
    for c in (ROAD, SIDEWALK, BUILDING, VEG, CROSSWALK):
        sel = (scan.labels == c) & (scan.range_m > 0)
        assert sel.sum() > 20, c
        means[c] = scan.reflectivity[sel].astype(float).mean()
    assert means[ROAD] < means[SIDEWALK] < means[BUILDING] < means[VEG] < means[CROSSWALK]
    assert (scan.reflectivity[scan.range_m == 0] == 0).all()
    # Texture is mild and fixed in the world (same scan twice is identical).
    again = render_lidar(w, X0, 1930.0, 1.8, 0.0, columns=1024)
    assert np.array_equal(scan.reflectivity, again.reflectivity)
    road = scan.reflectivity[(scan.labels == ROAD) & (scan.range_m > 0)].astype(float)
    assert road.std() > 0.5


def test_stereo_disparity_on_wall():
    import cv2
    w = flat_world()
    add_box(w, 1058.0, 1080.0, 1908.0, 1915.0, 15.0, oid=1003)    # wall 8 m ahead
    k = CameraIntrinsics.from_fov(320, 240, 70.0)
    B, Z = 0.12, 8.0
    expected = k.fx * B / Z
    left = render_camera(w, None, X0 - B / 2, Y0, Z0, 0.0, k, supersample=3)
    right = render_camera(w, None, X0 + B / 2, Y0, Z0, 0.0, k, supersample=3)
    assert np.allclose(left.depth[40:110, 115:300], Z) and np.allclose(right.depth[40:110, 115:300], Z)
    # Sub-pixel disparity of the (anti-aliased) façade texture: the shift d
    # that best maps the right image onto the left one (left(u) = right(u - d)).
    gl = cv2.cvtColor(left.rgb, cv2.COLOR_RGB2GRAY)[10:110].astype(np.float64)
    gr = cv2.cvtColor(right.rgb, cv2.COLOR_RGB2GRAY)[10:110].astype(np.float64)
    u = np.arange(120, 300)
    shifts = np.arange(2.0, 5.0, 0.01)
    cost = [np.mean((gl[:, u] - np.array([np.interp(u - d, np.arange(k.width), r) for r in gr])) ** 2)
            for d in shifts]
    assert abs(shifts[int(np.argmin(cost))] - expected) < 0.15
    # The wall's west edge x = 1058: first wall column in each image.
    row = 60
    ul = np.argmax(left.labels[row] == BUILDING)
    ur = np.argmax(right.labels[row] == BUILDING)
    edge = lambda xc: k.cx + k.fx * (1058.0 - xc) / Z
    assert ul == math.ceil(edge(X0 - B / 2)) and ur == math.ceil(edge(X0 + B / 2))
    assert abs((ul - ur) - expected) < 1.0


@pytest.fixture(scope="module")
def calib():
    k = CameraIntrinsics.from_fov(640, 400, 80.0)
    R, t = default_extrinsics()
    return k, R, t, [render_calibration_scene(p, k, (R, t), 1.0, columns=1024, supersample=3)
                     for p in default_target_poses()]


def test_calibration_corners_project_onto_dark_square(calib):
    import cv2
    k, R, t, scenes = calib
    rvec = cv2.Rodrigues(R)[0]
    for sc in scenes:
        proj, _ = cv2.projectPoints(sc.corners_lidar, rvec, t, k.K, None)
        proj = proj.reshape(-1, 2)
        assert np.allclose(proj, sc.corners_px, atol=1e-6)
        gray = cv2.cvtColor(sc.rgb, cv2.COLOR_RGB2GRAY)
        dark = (gray < 70).astype(np.uint8)
        cs, _ = cv2.findContours(dark, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        quad = cv2.approxPolyDP(max(cs, key=cv2.contourArea), 2.0, True).reshape(-1, 2)
        assert len(quad) == 4
        # Rough corners from the dark region's outline (approxPolyDP vertices,
        # pixel centres: within ~2 px on the steeply tilted poses)...
        dist = np.linalg.norm(quad[:, None, :] - proj[None], axis=2).min(axis=0)
        assert dist.max() < 3.0, dist
        # ... refined on the anti-aliased image, independently of the projection.
        ref = cv2.cornerSubPix(gray, quad.astype(np.float32).reshape(-1, 1, 2).copy(), (5, 5),
                               (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01))
        ref = ref.reshape(-1, 2)
        err = np.linalg.norm(ref[:, None, :] - proj[None], axis=2).min(axis=0)
        assert err.max() < 1.0, err
        assert np.allclose(sc.corners_camera, sc.corners_lidar @ R.T + t)
        side = np.linalg.norm(np.diff(np.vstack([sc.corners_lidar, sc.corners_lidar[:1]]), axis=0), axis=1)
        assert np.allclose(side, TARGET_SIDE)


def test_calibration_lidar_points_on_target_plane(calib):
    k, R, t, scenes = calib
    for sc in scenes:
        n, d = sc.plane_lidar
        s = sc.scan
        on = (s.range_m > 0) & (s.reflectivity < 10)            # the black square
        assert on.sum() > 100
        assert np.abs(s.xyz[on].astype(np.float64) @ n - d).max() < 2e-3
        # ... and inside the square.
        c = np.asarray(sc.target_pose.centre)
        Rb = sc.target_pose.rotation()
        loc = (s.xyz[on] - c) @ Rb[:, 1:]
        assert np.abs(loc).max() <= TARGET_SIDE / 2 + 2e-3
        # The board around it is bright, the ground darker.
        assert s.reflectivity[(s.range_m > 0) & (s.reflectivity > 150)].size > 50
        sq = sc.rgb[sc.camera_labels == 1][:, 0]
        assert np.median(sq) < 30 and (sq < 60).mean() > 0.9


def test_sensor_outside_world_and_on_cell_corner():
    w = flat_world()
    add_box(w, 1050.0, 1070.0, 1890.0, 1900.0, 6.0)
    # 30 m south of the world's edge (y = 1880), looking north: the road
    # starts at the edge, the box's south face is at 40 m.
    f = render_camera(w, None, 1060.0, 1850.0, Z0, 0.0, K)
    c = int(K.cx)
    assert f.depth[int(K.cy), c] == pytest.approx(40.0, rel=1e-5)
    v = np.arange(K.height)
    with np.errstate(divide="ignore"):
        s = Z0 * K.fy / (v - K.cy)
    # Nothing outside the world: rays that would meet the ground there pass
    # below it and meet the world's edge face (the earth below z = 0 is solid).
    near = (v > K.cy) & (s < 29.5)
    assert np.allclose(f.depth[near, c], 30.0, rtol=1e-5)
    far = (v > K.cy) & (s > 30.5) & (s < 39.5)
    assert (f.labels[far, c] == ROAD).all() and np.allclose(f.depth[far, c], s[far], rtol=1e-5)
    # Exactly on a cell corner, looking diagonally at the box corner.
    odd = CameraIntrinsics.from_fov(255, 255, 90.0)     # a pixel on the optical axis
    g = render_camera(w, None, 1045.0, 1885.0, Z0, 45.0, odd)
    assert g.depth[127, 127] == pytest.approx(5.0 * math.sqrt(2), rel=1e-5)
    assert g.labels[127, 127] == BUILDING
    scan = render_lidar(w, 1045.0, 1885.0, 1.8, 45.0, columns=256)
    e = np.radians(scan.beam_altitudes_deg)
    down = e < np.radians(-15.0)                          # ground before the box corner
    assert np.abs(scan.range_m[down, 0] - 1.8 / np.sin(-e[down])).max() < 6e-4
    level = np.abs(e) < np.radians(10.0)                  # the box corner, 5 * sqrt(2) m
    assert np.abs(scan.range_m[level, 0] - 5 * math.sqrt(2) / np.cos(e[level])).max() < 6e-4
