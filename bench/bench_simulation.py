"""Simulator speed: a 600 m recording end to end, and the street-view render
rate against a naive fixed-step ray march of the same world in the same run."""
import tempfile
import time
from pathlib import Path

import numpy as np

from street2gis.algorithms.simulation.orthophoto import surface_albedo
from street2gis.algorithms.simulation.recording import SimulationOptions, simulate_recording
from street2gis.algorithms.simulation.render import CameraIntrinsics, render_camera
from street2gis.algorithms.simulation.route import plan_route
from street2gis.algorithms.simulation.world import choose_loop, generate_world, layout_world, read_layout

from .common import Figure, best_time

HELSINKI = Path(__file__).resolve().parents[1] / "data" / "layouts" / "helsinki-centre.osm.pbf"


def naive_depth(world, x, y, z, heading_deg, k, step=0.1, max_range=150.0):
    """Baseline: march every ray in fixed steps and stop below the surface."""
    h = np.radians(heading_deg)
    fwd, right = np.array([np.sin(h), np.cos(h), 0]), np.array([np.cos(h), -np.sin(h), 0])
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    d = (fwd[None, None] + ((u - k.cx) / k.fx)[..., None] * right
         - ((v - k.cy) / k.fy)[..., None] * np.array([0, 0, 1.0])).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    depth = np.zeros(len(d))
    alive = np.ones(len(d), bool)
    rows, cols = world.shape
    for s in np.arange(step, max_range, step):
        idx = np.nonzero(alive)[0]
        if not len(idx):
            break
        p = np.array([x, y, z]) + s * d[idx]
        r, c = world.to_cell(p[:, 0], p[:, 1])
        r = np.clip(r.astype(int), 0, rows - 1)
        c = np.clip(c.astype(int), 0, cols - 1)
        hit = p[:, 2] < world.ground_height[r, c]
        depth[idx[hit]] = s
        alive[idx[hit]] = False
    return depth.reshape(k.height, k.width)


def render_rate(world, loop, k):
    """Street views per second at 40 poses along a loop (caches built first)."""
    albedo = surface_albedo(world, "summer")
    poses = []
    for i in range(0, len(loop), max(1, len(loop) // 40)):
        a, b = loop[i], loop[(i + 1) % len(loop)]
        poses.append((a[0], a[1], np.degrees(np.arctan2(b[0] - a[0], b[1] - a[1]))))
    render_camera(world, albedo, poses[0][0], poses[0][1], 1.2, poses[0][2], k)
    return len(poses) / best_time(lambda: [render_camera(world, albedo, x, y, 1.2, heading, k)
                                           for x, y, heading in poses])


def helsinki(k):
    """The Helsinki OpenStreetMap extract (default extent): world build time and render rate."""
    start = time.perf_counter()
    layout = read_layout(HELSINKI, seed=1)
    world = layout_world(layout, seed=1)
    build = time.perf_counter() - start
    loop = plan_route(world=world, walkways=layout.walkways, route_path="", length_m=600.0,
                      direction="clockwise")
    return build, render_rate(world, loop, k)


def run():
    start = time.perf_counter()
    world = generate_world(1)
    procedural_build = time.perf_counter() - start
    k = CameraIntrinsics.from_fov(256, 256, 90.0)
    loop = choose_loop(world, 600)
    poses = []
    for i in range(0, len(loop), max(1, len(loop) // 40)):
        a, b = loop[i], loop[(i + 1) % len(loop)]
        poses.append((a[0], a[1], np.degrees(np.arctan2(b[0] - a[0], b[1] - a[1]))))
    fps = render_rate(world, loop, k)   # best of three passes: the least disturbed by other load
    start = time.perf_counter()
    for x, y, heading in poses[:3]:
        naive_depth(world, x, y, 1.2, heading, k)
    naive_fps = 3 / (time.perf_counter() - start)

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        simulate_recording(tmp, SimulationOptions(seed=1, route_length_m=600, direction="clockwise"))
        seconds = time.perf_counter() - start
    helsinki_build, helsinki_fps = helsinki(k)
    return [
        Figure("street-view render rate, 256x256", fps, "frames/s", "naive 0.1 m ray march (depth only)",
               naive_fps, "> 20 frames/s on two cores", lower_is_better=False),
        Figure("world build, Helsinki OSM extract (601 x 601 m)", helsinki_build, "s",
               "procedural city (360 x 300 m)", procedural_build, "< 60 s"),
        Figure("street-view render rate, 256x256, Helsinki", helsinki_fps, "frames/s",
               "procedural city", fps, "> 20 frames/s on two cores", lower_is_better=False),
        Figure("simulate a 600 m recording (clockwise)", seconds, "s", target="< 60 s on two cores"),
    ]
