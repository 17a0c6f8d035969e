"""Training samples for the Street2GIS models, rendered in memory from the
simulated world (docs/simulation.md): poses along the sidewalk loops,
headings along the loop (either direction), both seasons.
Training seeds are >= 1000 only (1-99 are held out for evaluation)."""
import numpy as np

from ..algorithms.classes import CLASS_NAMES
from ..algorithms.simulation.orthophoto import orthophoto, surface_albedo
from ..algorithms.simulation.render import CameraIntrinsics, render_camera
from ..algorithms.simulation.world import generate_world

FRAME = CameraIntrinsics.from_fov(256, 256, 90.0)
CAMERA_HEIGHT = 1.2


def sample_poses(world, rng, count, jitter_m=0.6, jitter_deg=12.0):
    """``count`` (x, y, heading_deg) on the world's sidewalk loops."""
    poses = []
    loops = world.loops
    for _ in range(count):
        loop = loops[rng.integers(len(loops))]
        closed = np.vstack([loop, loop[:1]])
        seg = np.diff(closed, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        s = rng.uniform(0, lengths.sum())
        i = int(np.searchsorted(np.cumsum(lengths), s))
        i = min(i, len(seg) - 1)
        t = (s - (np.cumsum(lengths)[i] - lengths[i])) / max(lengths[i], 1e-6)
        p = closed[i] + t * seg[i]
        d = seg[i] / max(lengths[i], 1e-6)
        if rng.random() < 0.5:
            d = -d
        normal = np.array([-d[1], d[0]])
        p = p + normal * rng.uniform(-jitter_m, jitter_m)
        heading = (np.degrees(np.arctan2(d[0], d[1])) + rng.uniform(-jitter_deg, jitter_deg)) % 360
        poses.append((float(p[0]), float(p[1]), float(heading)))
    return poses


def world_bundle(seed, season):
    world = generate_world(seed)
    albedo = surface_albedo(world, season)
    return world, albedo


def render_frames(world, albedo, poses, rng, size=128):
    """Frames at 256x256 (90 deg), downsampled to ``size``: rgb uint8 (n, s, s, 3),
    depth float32 (n, s, s) (0 = sky)."""
    import cv2
    rgbs, depths = [], []
    for x, y, h in poses:
        z = CAMERA_HEIGHT + rng.uniform(-0.05, 0.05)
        f = render_camera(world, albedo, x, y, z, h, FRAME, sun=(rng.uniform(120, 200), rng.uniform(15, 50)))
        rgbs.append(cv2.resize(f.rgb, (size, size), interpolation=cv2.INTER_AREA))
        depths.append(f.depth[1::2, 1::2] if size == 128 else cv2.resize(f.depth, (size, size), interpolation=cv2.INTER_NEAREST))
    return np.stack(rgbs), np.stack(depths).astype(np.float32)


def downsample_mean(a, k=2):
    r, c = a.shape[0] // k * k, a.shape[1] // k * k
    a = a[:r, :c]
    return a.reshape(r // k, k, c // k, k, *a.shape[2:]).mean(axis=(1, 3))


def downsample_mode(classes, k=2, n=len(CLASS_NAMES)):
    r, c = classes.shape[0] // k * k, classes.shape[1] // k * k
    a = classes[:r, :c].reshape(r // k, k, c // k, k)
    counts = np.stack([(a == i).sum(axis=(1, 3)) for i in range(n)])
    return counts.argmax(0).astype(np.uint8)


def map_layers(world, season, k=2):
    """Orthophoto uint8 (R, C, 3), classes uint8, DSM float32 at cell*k."""
    ortho = downsample_mean(orthophoto(world, season).astype(np.float32), k).astype(np.uint8)
    classes = downsample_mode(world.ground_class, k)
    dsm = downsample_mean(world.surface_height(), k).astype(np.float32)
    return ortho, classes, dsm
