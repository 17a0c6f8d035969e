"""Training pairs for the street2sat models, made in memory from simulated
worlds (training seeds >= 1000 only; seeds 1-99 are held out):
street image (STREET_PX square, from a 256 x 256 90-degree render, or the render itself:
``px=RENDER_PX``) ->
heading-aligned satellite view (the orthophoto square ahead of the camera,
algorithms/street2sat/views.py) and the per-pixel landmark class.

Landmark classes: a world's landmarks differ from seed to seed, but each one
has its own colour (``<colour>_<kind>``, unique in a world), so the class is
the colour: class k = LANDMARK_COLOURS[k-1], 0 = no landmark. Within one
world a class is exactly one landmark."""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from ..algorithms.atomic import atomic_path
from ..algorithms.simulation.orthophoto import orthophoto, surface_albedo
from ..algorithms.simulation.render import CameraIntrinsics, render_camera
from ..algorithms.simulation.landmarks import LANDMARK_COLOURS
from ..algorithms.simulation.world import generate_world
from ..algorithms.street2sat.views import STREET_PX, satellite_view, street_input

LANDMARK_CLASSES = {0: "none", **{i + 1: name for i, (name, _) in enumerate(LANDMARK_COLOURS)}}
_COLOUR_CLASS = {name: i + 1 for i, (name, _) in enumerate(LANDMARK_COLOURS)}
TRAIN_SEED0 = 1000


def landmark_class_lut(world):
    """uint8 lookup: world landmark id -> colour class."""
    lut = np.zeros(256, np.uint8)
    for lm in world.landmarks:
        lut[lm.id] = _COLOUR_CLASS[lm.name.split("_")[0]]
    return lut


def sample_poses(world, count, rng):
    """Poses on the world's sidewalk loops, both directions, with jitter."""
    loops = world.loops
    lengths = np.array([np.hypot(*np.diff(np.vstack([l, l[:1]]), axis=0).T).sum() for l in loops])
    poses = []
    for _ in range(count):
        loop = loops[rng.choice(len(loops), p=lengths / lengths.sum())]
        closed = np.vstack([loop, loop[:1]])
        seg = np.hypot(*np.diff(closed, axis=0).T)
        s = np.concatenate([[0], np.cumsum(seg)])
        at = rng.uniform(0, s[-1])
        i = min(np.searchsorted(s, at, side="right") - 1, len(seg) - 1)
        t = (at - s[i]) / max(seg[i], 1e-9)
        p = closed[i] + t * (closed[i + 1] - closed[i])
        d = closed[i + 1] - closed[i]
        heading = np.degrees(np.arctan2(d[0], d[1]))
        if rng.random() < 0.5:
            heading += 180.0
        normal = np.array([d[1], -d[0]]) / max(np.hypot(*d), 1e-9)
        p = p + normal * rng.uniform(-0.5, 0.5)
        poses.append((p[0], p[1], (heading + rng.uniform(-5, 5)) % 360.0))
    return poses


RENDER_PX = 256   # the street camera's render; ``px=RENDER_PX`` keeps it (a landmark model's own input size)


def make_pairs(seeds, frames_per_world, seasons=("summer", "winter"), progress=print, evaluation=False,
               distractors=False, px=STREET_PX):
    """Arrays street (N,px,px,3) u8, sat (N,64,64,3) u8, landmarks (N,px,px) u8 (class); px is
    STREET_PX (the generator's input) or RENDER_PX (the render as it is, masks exact).
    ``distractors``: the street images see what a ride sees (algorithms/simulation/realism.py):
    street furniture, parked and moving traffic (light or busy, drawn per world) and the
    camera's effects (exposure and white-balance drift, noise, JPEG); the landmark masks
    stay exact (a car in front of a landmark hides it in the mask too)."""
    from ..algorithms.simulation.realism import build_scene
    k = CameraIntrinsics.from_fov(RENDER_PX, RENDER_PX, 90)
    street, sat, marks = [], [], []
    start = time.time()
    for n, seed in enumerate(seeds):
        if seed < TRAIN_SEED0 and not evaluation:
            raise ValueError(f"seed {seed} is held out for evaluation; train on seeds >= {TRAIN_SEED0}")
        world = generate_world(seed)
        lut = landmark_class_lut(world)
        scene = None
        if distractors:
            traffic = ("light", "busy")[int(np.random.default_rng([seed, 7]).integers(2))]
            scene = build_scene(world, seed=seed, traffic=traffic, furniture=True, camera_effects=True)
        for season in seasons:
            ortho = orthophoto(world, season)
            albedo = surface_albedo(world, season)
            rng = np.random.default_rng([seed, 0 if season == "summer" else 1])
            for i, (x, y, h) in enumerate(sample_poses(world, frames_per_world, rng)):
                if scene is None:
                    frame = render_camera(world, albedo, x, y, 1.2, h, k)
                    rgb = frame.rgb
                else:
                    t = float(rng.uniform(0.0, 600.0))     # an instant of the movers' round trips
                    frame = scene.shoot("stereo_left", albedo, (x, y, 1.2), h, k, t, i)
                    ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(frame.rgb[:, :, ::-1]),
                                           [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality(i)])
                    rgb = cv2.imdecode(jpg, cv2.IMREAD_COLOR)[:, :, ::-1]
                street.append(street_input(rgb) if px == STREET_PX else rgb)
                sat.append(satellite_view(ortho, world.origin_x, world.origin_y, world.cell, x, y, h))
                marks.append(cv2.resize(lut[frame.landmarks], (px, px), interpolation=cv2.INTER_NEAREST))
        progress(f"  world {seed}: {len(street)} pairs, {time.time() - start:.0f} s")
    return np.stack(street), np.stack(sat), np.stack(marks)


def masks_at(marks, px):
    """(N, H, W) class masks at px (nearest: for 256 -> 128 the same pixels as a render's
    masks made at 128)."""
    if marks.shape[-1] == px:
        return marks
    return np.stack([cv2.resize(m, (px, px), interpolation=cv2.INTER_NEAREST) for m in marks])


def cached_pairs(cache: Path, seeds, frames_per_world, progress=print, distractors=False, evaluation=False,
                 px=STREET_PX):
    """make_pairs, cached in an .npz keyed by its arguments (both trainers share it)."""
    cache = Path(cache)
    key = (f"s{seeds[0]}-{seeds[-1]}_n{len(seeds)}_f{frames_per_world}" + ("_distractors" if distractors else "")
           + (f"_px{px}" if px != STREET_PX else ""))
    path = cache / f"street2sat_pairs_{key}.npz"
    if path.is_file():
        d = np.load(path)
        return d["street"], d["sat"], d["landmarks"]
    street, sat, marks = make_pairs(seeds, frames_per_world, progress=progress, distractors=distractors,
                                    evaluation=evaluation, px=px)
    with atomic_path(path) as tmp:
        np.savez(tmp, street=street, sat=sat, landmarks=marks)
    return street, sat, marks
