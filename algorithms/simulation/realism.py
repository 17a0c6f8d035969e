"""The realism knobs of a simulated ride, in one place: traffic and people,
street furniture, an outdated orthophoto and camera effects.

``build_scene`` makes, from the ride's World (which stays as it is: the
class raster and the reference layers are written from it), the world the
sensors see (furniture and parked cars drawn in), the orthophoto's world
(the old epoch, its own parked and moving cars), the traffic that moves
during the ride and the ``changes`` records. ``Scene.shoot`` renders one
camera frame with the movers of that instant and the camera's effects.
Every knob at its default (no traffic, no furniture, no changes, no camera
effects) gives the plain world and the plain renderer: bytes as before.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from rasterio import features as rfeatures
from rasterio.transform import Affine
from shapely.geometry import LineString

from .camera_effects import CameraLook, LensDistortion, jpeg_quality
from .changes import describe, orthophoto_epoch
from .furniture import place_furniture
from .render import CameraIntrinsics, render_camera, render_lidar
from .solids import stamp_solids
from .street_space import street_space
from .traffic import TRAFFIC_LEVELS, Traffic, plan_traffic
from .world_model import World

ROUTE_CLEARANCE_M = 1.3      # furniture keeps this far from the route's line
PLAIN_JPEG_QUALITY = 92


@dataclass
class Scene:
    ride: World                       # what the sensors see during the ride (static solids drawn in)
    orthophoto_world: World           # the orthophoto's epoch
    traffic: Traffic = field(default_factory=Traffic)
    changes: list = field(default_factory=list)       # [changes.Change]
    camera_effects: bool = False
    seed: int = 0
    traj: object = None               # trajectory.Trajectory, for motion blur
    looks: dict = field(default_factory=dict)
    lens: LensDistortion | None = None

    # --- cameras
    def wide_intrinsics(self, k: CameraIntrinsics, hfov_deg: float) -> CameraIntrinsics:
        """The wide camera's intrinsics: k itself, or those of its distorting lens."""
        if not self.camera_effects:
            return k
        self.lens = LensDistortion.wide(k.width, k.height, hfov_deg, np.random.default_rng([self.seed, 41]))
        return self.lens.intrinsics

    def lens_metadata(self):
        return None if self.lens is None else self.lens.metadata()

    def shoot(self, stream: str, albedo, position, heading_deg: float, k: CameraIntrinsics, t: float,
              frame_index: int):
        """One frame of ``stream`` (stereo_left, stereo_right, camera) at time t:
        the rendered CameraFrame with its rgb as the sensor gives it."""
        movers = self.traffic.at(t, (position[0], position[1])) if self.traffic.movers else None
        lens = self.lens if stream == "camera" else None
        render_k = lens.source_intrinsics() if lens is not None else k
        frame = render_camera(self.ride, albedo, *position, heading_deg, render_k, solids=movers)
        if lens is not None:
            frame = lens.distort(frame)
        if self.camera_effects:
            look_key = "camera" if stream == "camera" else "stereo"
            if look_key not in self.looks:
                salt = 43 if look_key == "stereo" else 44
                self.looks[look_key] = CameraLook(np.random.default_rng([self.seed, salt]), fps=1.0)
            look = self.looks[look_key]
            speed, yaw_rate = self._motion(t)
            noise = np.random.default_rng([self.seed, 47, ("stereo_left", "stereo_right", "camera").index(stream),
                                           frame_index])
            if stream == "stereo_right":      # one exposure for the synchronised pair
                look = _FrozenLook(look)
            frame.rgb = look.apply(frame.rgb, speed=speed, yaw_rate_deg=yaw_rate, fx=k.fx, noise_rng=noise)
        return frame

    def jpeg_quality(self, frame_index: int) -> int:
        if not self.camera_effects:
            return PLAIN_JPEG_QUALITY
        return jpeg_quality(np.random.default_rng([self.seed, 53, frame_index]))

    def _motion(self, t):
        if self.traj is None:
            return 0.0, 0.0
        dt = 0.1
        s = self.traj.at(np.array([t - dt, t + dt]))
        dh = (float(s["heading_deg"][1]) - float(s["heading_deg"][0]) + 180.0) % 360.0 - 180.0
        return float(np.mean(s["speed"])), dh / (2 * dt)

    # --- LiDAR
    def scan(self, position, heading_deg, altitudes, columns, t):
        movers = self.traffic.at(t, (position[0], position[1])) if self.traffic.movers else None
        return render_lidar(self.ride, *position, heading_deg, altitudes, columns=columns, solids=movers)

    def truth(self):
        """What the truth file records about the realism knobs."""
        out = {"traffic": {"level": self.traffic.level, "parked": len(self.traffic.parked),
                           "moving": {k: sum(m.solid.kind == k for m in self.traffic.movers)
                                      for k in ("car", "van", "cyclist", "pedestrian")}},
               "furniture": len([s for s in self.ride.solids if s.kind not in ("car", "van")]),
               "orthophoto_changes": describe(self.changes)}
        if self.lens is not None:
            out["camera_distortion"] = self.lens.metadata()
        return out


class _FrozenLook:
    """The stereo pair's second camera: the first one's exposure and white
    balance of this frame, its own noise and the same blur."""

    def __init__(self, look):
        self.look = look

    def apply(self, rgb, *, speed, yaw_rate_deg, fx, noise_rng):
        saved = (self.look.gain, self.look.white.copy(), self.look.rng.bit_generator.state)
        out = self.look.apply(rgb, speed=speed, yaw_rate_deg=yaw_rate_deg, fx=fx, noise_rng=noise_rng)
        self.look.gain, self.look.white, self.look.rng.bit_generator.state = saved
        return out


def route_corridor(world: World, route_xy, width_m: float) -> np.ndarray:
    """Cells within width_m of the route's line (boolean raster)."""
    if route_xy is None or len(route_xy) < 2:
        return np.zeros(world.shape, bool)
    line = LineString(np.asarray(route_xy, float)[:, :2]).buffer(width_m)
    tr = Affine(world.cell, 0.0, world.origin_x, 0.0, -world.cell, world.origin_y)
    return rfeatures.rasterize([(line, 1)], out_shape=world.shape, transform=tr, fill=0,
                               dtype="uint8").astype(bool)


def build_scene(world: World, *, seed: int, traffic: str = "none", furniture: bool = False,
                orthophoto_changes: float = 0.0, camera_effects: bool = False, route_xy=None) -> Scene:
    """The ride's and the orthophoto's worlds and the traffic (module doc)."""
    if traffic not in TRAFFIC_LEVELS:
        raise ValueError(f"traffic must be one of {TRAFFIC_LEVELS}, not {traffic!r}")
    if traffic == "none" and not furniture and not orthophoto_changes:
        return Scene(ride=world, orthophoto_world=world, camera_effects=camera_effects, seed=seed)
    space = street_space(world)
    street = []
    if furniture:
        clear = route_corridor(world, route_xy, ROUTE_CLEARANCE_M)
        for loop in world.loops if route_xy is None else []:
            clear |= route_corridor(world, np.vstack([loop, loop[:1]]), ROUTE_CLEARANCE_M)
        street = place_furniture(space, np.random.default_rng([seed, 31]), keep_clear=clear)
    ride_traffic = plan_traffic(world, traffic, np.random.default_rng([seed, 32]), space)
    old, changes = orthophoto_epoch(world, orthophoto_changes, np.random.default_rng([seed, 33]))
    # the aerial photograph's own cars and people, frozen at the moment it was taken
    old_space = space if old is world else street_space(old)
    old_traffic = plan_traffic(old, traffic, np.random.default_rng([seed, 34]), old_space)
    return Scene(ride=stamp_solids(world, street + ride_traffic.parked),
                 orthophoto_world=stamp_solids(old, street + old_traffic.frozen()),
                 traffic=ride_traffic, changes=changes, camera_effects=camera_effects, seed=seed)
