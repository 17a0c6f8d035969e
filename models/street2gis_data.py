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


def world_bundle(seed, season, world=None):
    """(world, its surface albedo in ``season``); ``world``: the seed's world when already generated."""
    world = world if world is not None else generate_world(seed)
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


# --- The issue-13 mix (the worlds: algorithms/simulation/mix_worlds.py) --------------------------------
from ..algorithms.simulation.mix_worlds import (HELSINKI_EVAL_AREAS, HELSINKI_TRAIN_AREAS,  # noqa: E402,F401
                                                build_mix_world, helsinki_area, sample_line_poses, walk_lines,
                                                world_name)


def render_scene_frames(scene, albedo, poses, rng, size=128, camera_effects=False):
    """As render_frames, through the scene: the ride's world (parked cars) with the movers of a random
    instant, and with ``camera_effects`` the camera's exposure / white balance drift, blur, noise and
    JPEG. Returns rgb uint8 (n, s, s, 3) at ``size`` and depth (n, s, s) (0 = sky)."""
    import cv2
    from ..algorithms.simulation.camera_effects import CameraLook, walking_camera_frame
    look = CameraLook(np.random.default_rng(int(rng.integers(1 << 30))), fps=1.0) if camera_effects else None
    rgbs, depths = [], []
    for x, y, h in poses:
        z = CAMERA_HEIGHT + rng.uniform(-0.05, 0.05)
        movers = scene.traffic.at(float(rng.uniform(0, 600)), (x, y)) if scene.traffic.movers else None
        f = render_camera(scene.ride, albedo, x, y, z, h, FRAME, solids=movers,
                          sun=(rng.uniform(120, 200), rng.uniform(15, 50)))
        rgb = f.rgb if look is None else walking_camera_frame(look, f.rgb, rng, FRAME.fx)
        rgbs.append(cv2.resize(np.ascontiguousarray(rgb), (size, size), interpolation=cv2.INTER_AREA))
        depths.append(f.depth[1::2, 1::2] if size == 128 else cv2.resize(f.depth, (size, size), interpolation=cv2.INTER_NEAREST))
    return np.stack(rgbs), np.stack(depths).astype(np.float32)


# Flags of the cells the street view must decide (the cross-view trainer weights them)
CHANGED, CANOPY_SIDEWALK, UNDER_CAR = 1, 2, 4


def special_cells(world, scene, k=2):
    """uint8 flags at cell*k: CHANGED (a ``changes`` polygon: the orthophoto shows the old epoch),
    CANOPY_SIDEWALK (sidewalk under a tree crown), UNDER_CAR (a parked car over the ground, in the ride
    or in the orthophoto)."""
    from rasterio import features as rfeatures
    from rasterio.transform import Affine
    flags = np.zeros(world.shape, np.uint8)
    if scene.changes:
        tr = Affine(world.cell, 0.0, world.origin_x, 0.0, -world.cell, world.origin_y)
        m = rfeatures.rasterize([(c.geometry, 1) for c in scene.changes], out_shape=world.shape, transform=tr,
                                fill=0, dtype="uint8").astype(bool)
        flags[m] |= CHANGED
    flags[(world.ground_class == 2) & (world.overhang_class == 4) & (world.overhang_top > 0)] |= CANOPY_SIDEWALK
    base = world.surface_height()
    for w in (scene.ride, scene.orthophoto_world):
        if w is not world and w.shape == world.shape:
            flags[np.abs(w.surface_height() - base) > 0.3] |= UNDER_CAR
    r, c = flags.shape[0] // k * k, flags.shape[1] // k * k
    f = flags[:r, :c].reshape(r // k, k, c // k, k)
    out = np.zeros((r // k, c // k), np.uint8)
    for bit in (CHANGED, CANOPY_SIDEWALK, UNDER_CAR):
        out[((f & bit) > 0).mean(axis=(1, 3)) >= 0.5] |= bit
    return out


def mix_training_worlds():
    """The training mix (all seeds >= 1000): (city, seed, area, traffic, changes %, camera effects):
    5 Helsinki areas, 3 irregular and 2 grid seeds, then the Helsinki areas again with other seeds
    (other changes, parked cars and trees: the real layouts are what the orthophoto alone does not
    explain); traffic, orthophoto changes (0-30 %) and camera effects in fixed cycles over the worlds."""
    specs = [("helsinki", 1000 + i, a) for i, a in enumerate(HELSINKI_TRAIN_AREAS)]
    specs += [("irregular", s, None) for s in range(1000, 1003)]
    specs += [("grid", s, None) for s in range(1000, 1002)]
    specs += [("helsinki", 1005 + i, a) for i, a in enumerate(HELSINKI_TRAIN_AREAS)]
    out = []
    for i, (city, seed, area) in enumerate(specs):
        j = i % 5
        out.append((city, seed, area, ("light", "busy", "light", "none", "light")[j],
                    (20.0, 10.0, 30.0, 0.0, 25.0)[(j + i // 5) % 5], bool((i + i // 5) % 2 == 0)))
    return out


MIX_CROP = 112          # cross-view tiles: 112 x 112 cells of 0.5 m around a pose
MIX_FRAMES = 64         # frames (and tiles) per world and season
MIX_VAL = [("irregular", 1950, None, "light", 20.0, True), ("helsinki", 1951, 0, "light", 20.0, False)]


def cache_dir():
    from pathlib import Path
    d = Path(__file__).resolve().parents[1] / ".build" / "street2gis_mix"
    d.mkdir(parents=True, exist_ok=True)
    return d


def mix_samples(spec, per_season=MIX_FRAMES, seasons=("summer", "winter"), log=print):
    """The cached samples of one world of the mix (rendered once into .build/street2gis_mix/):
    {frames rgb (n, 128, 128, 3) u8, depth (n, 128, 128) (exact, 0 = sky), poses (n, 3),
    sat (n, 3, C, C) u8 (the orthophoto of the OLD epoch), labels (n, C, C) (the ride's truth),
    dsm (n, C, C) m above the ground under the camera, flags (n, C, C) (special_cells), season (n,)}."""
    import time
    city, seed, area, traffic, changes, effects = spec
    name = f"{world_name(city, seed, area)}-{traffic}-c{changes:g}-e{int(effects)}-n{per_season}-{'+'.join(seasons)}"
    path = cache_dir() / f"{name}.npz"
    if path.is_file():
        return dict(np.load(path))
    from ..algorithms.simulation.orthophoto import orthophoto as make_ortho
    t0 = time.time()
    world, scene, walkways = build_mix_world(city, seed, area, traffic=traffic, changes=changes,
                                             camera_effects=effects)
    rng = np.random.default_rng([seed, 0 if area is None else area, 5])
    lines = walk_lines(world, walkways)
    classes = downsample_mode(world.ground_class, 2)
    dsm = downsample_mean(world.surface_height(), 2).astype(np.float32)
    flags = special_cells(world, scene, 2)
    out = {k: [] for k in ("rgb", "depth", "poses", "sat", "labels", "dsm", "flags", "season")}
    cell, C = 2 * world.cell, MIX_CROP
    for season in seasons:
        albedo = surface_albedo(scene.ride, season)
        ortho = downsample_mean(make_ortho(scene.orthophoto_world, season).astype(np.float32), 2).astype(np.uint8)
        poses = sample_line_poses(lines, rng, per_season)
        rgb, depth = render_scene_frames(scene, albedo, poses, rng, 128, camera_effects=effects)
        for i, (x, y, h) in enumerate(poses):
            r0 = int(np.floor((world.origin_y - y) / cell)) - int(rng.integers(20, C - 20))
            c0 = int(np.floor((x - world.origin_x) / cell)) - int(rng.integers(20, C - 20))
            r0 = int(np.clip(r0, 0, ortho.shape[0] - C))
            c0 = int(np.clip(c0, 0, ortho.shape[1] - C))
            rr, cc = world.to_cell(x, y)
            ground = float(world.ground_height[int(np.clip(rr, 0, world.shape[0] - 1)),
                                               int(np.clip(cc, 0, world.shape[1] - 1))])
            out["sat"].append(np.moveaxis(ortho[r0:r0 + C, c0:c0 + C], -1, 0))
            out["labels"].append(classes[r0:r0 + C, c0:c0 + C])
            out["dsm"].append(dsm[r0:r0 + C, c0:c0 + C] - ground)
            out["flags"].append(flags[r0:r0 + C, c0:c0 + C])
            # the tile's corner in world coordinates with the pose: the splat needs both
            out["poses"].append((x, y, h, world.origin_x + c0 * cell, world.origin_y - r0 * cell))
            out["season"].append(season == "winter")
        out["rgb"].append(rgb)
        out["depth"].append(depth)
    arrays = {k: (np.concatenate(v) if k in ("rgb", "depth") else np.asarray(v)) for k, v in out.items()}
    arrays["poses"] = arrays["poses"].astype(np.float64)
    arrays["dsm"] = arrays["dsm"].astype(np.float32)
    np.savez(path, **arrays)
    log(f"mix {name}: {len(arrays['rgb'])} samples, {len(scene.changes)} changes, {time.time() - t0:.0f} s")
    return arrays


def mix_dataset(specs, **kw):
    """Every world's samples of ``specs`` concatenated (key -> array)."""
    parts = [mix_samples(s, **kw) for s in specs]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


if __name__ == "__main__":      # render the cache: python -m street2gis.models.street2gis_data
    mix_dataset(MIX_VAL, per_season=12)
    mix_dataset(mix_training_worlds())


def mix_world_names(specs):
    """Sorted short names (city-sSEED[-aAREA]) of the mix's world specs, for a model's training_data."""
    return sorted({f"{c}-s{s}" + (f"-a{a}" if a is not None else "") for c, s, a, *_ in specs})
