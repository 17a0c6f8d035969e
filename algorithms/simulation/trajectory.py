"""The true motion of the simulated scooter along a sidewalk route.

A route is a polyline in the world CRS; the scooter follows it with rounded
corners, at e-scooter speed, slowing down where the path bends (lateral
acceleration limit) and accelerating/braking within a longitudinal limit.
The result is sampled on a uniform time grid and interpolated for any
sensor's sample times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

DIRECTIONS = ("both", "clockwise", "counterclockwise")


@dataclass
class MotionProfile:
    cruise_speed: float = 4.5       # m/s, about 16 km/h
    lateral_accel: float = 1.2      # m/s², comfortable cornering
    longitudinal_accel: float = 0.8  # m/s²
    corner_smoothing: float = 1.5   # m, Gaussian sigma along the path
    standstill: float = 2.0         # s at rest at the start and the end
    rate_hz: float = 200.0          # sampling of the true trajectory


@dataclass
class Trajectory:
    """True state on a uniform time grid; ``t`` is seconds from the start."""
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading_deg: np.ndarray   # compass heading of travel, 0 = north, clockwise
    speed: np.ndarray         # m/s
    yaw_rate_dps: np.ndarray  # d(heading)/dt, deg/s (clockwise positive)
    accel_forward: np.ndarray  # m/s²
    distance: np.ndarray      # m travelled

    @property
    def duration(self):
        return float(self.t[-1])

    def at(self, times):
        """Interpolated state at ``times`` (s): dict of arrays."""
        times = np.asarray(times, dtype=float)
        heading = np.degrees(np.unwrap(np.radians(self.heading_deg)))
        out = {name: np.interp(times, self.t, getattr(self, name))
               for name in ("x", "y", "speed", "yaw_rate_dps", "accel_forward", "distance")}
        out["heading_deg"] = np.mod(np.interp(times, self.t, heading), 360.0)
        return out


def route_polyline(loop_ccw, length_m, direction):
    """The route's vertices for a sweep of ``length_m`` metres along a closed
    loop (given counter-clockwise), in the requested direction. ``both`` rides
    the length clockwise, turns around and rides it back counter-clockwise."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, not {direction!r}")
    loop = np.asarray(loop_ccw, dtype=float)
    if direction == "counterclockwise":
        return _walk(loop, length_m)
    cw = _walk(loop[::-1], length_m)
    if direction == "clockwise":
        return cw
    return np.vstack([cw, cw[::-1][1:]])


def _walk(loop, length_m):
    """Follow a closed loop from its first vertex for length_m (wrapping)."""
    closed = np.vstack([loop, loop[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    perimeter = seg.sum()
    laps = int(np.ceil(length_m / perimeter))
    path = np.vstack([loop] * laps + [loop[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    keep = s < length_m
    end = np.array([np.interp(length_m, s, path[:, 0]), np.interp(length_m, s, path[:, 1])])
    return np.vstack([path[keep], end])


def simulate_motion(polyline, profile=MotionProfile()):
    """Time-parametrise a polyline with a speed profile; returns a Trajectory."""
    poly = np.asarray(polyline, dtype=float)
    step = 0.05
    s_vertices = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
    s = np.arange(0.0, s_vertices[-1], step)
    x = np.interp(s, s_vertices, poly[:, 0])
    y = np.interp(s, s_vertices, poly[:, 1])
    # Round the corners: smoothing along the path (ends held in place).
    sigma = profile.corner_smoothing / step
    x = gaussian_filter1d(x, sigma, mode="nearest")
    y = gaussian_filter1d(y, sigma, mode="nearest")
    ds = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(ds)])
    heading = np.arctan2(np.gradient(x), np.gradient(y))           # compass, rad
    curvature = np.abs(np.gradient(np.unwrap(heading))) / np.maximum(np.gradient(s), 1e-6)

    # Speed limit from curvature, then forward (accelerate) and backward (brake) passes.
    v = np.minimum(profile.cruise_speed, np.sqrt(profile.lateral_accel / np.maximum(curvature, 1e-9)))
    v[0] = v[-1] = 0.0
    a = profile.longitudinal_accel
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * a * (s[i] - s[i - 1])))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * a * (s[i + 1] - s[i])))
    # Time along the path (trapezoidal in 1/v; v>0 except at the ends).
    v_mid = np.maximum(0.5 * (v[1:] + v[:-1]), 1e-3)
    t_path = np.concatenate([[0.0], np.cumsum(np.diff(s) / v_mid)]) + profile.standstill

    dt = 1.0 / profile.rate_hz
    t = np.arange(0.0, t_path[-1] + profile.standstill + dt / 2, dt)
    # Piecewise-linear s(t) has speed steps at the knots; a 0.1 s smoothing
    # keeps the acceleration (what the IMU measures) physical.
    s_t = gaussian_filter1d(np.interp(t, t_path, s), 0.1 * profile.rate_hz, mode="nearest")
    hd = np.unwrap(heading)
    traj_heading = np.interp(s_t, s, hd)
    speed = np.gradient(s_t, dt)
    yaw_rate = np.degrees(np.gradient(traj_heading, dt))
    accel = np.gradient(speed, dt)
    return Trajectory(
        t=t, x=np.interp(s_t, s, x), y=np.interp(s_t, s, y),
        heading_deg=np.mod(np.degrees(traj_heading), 360.0), speed=speed,
        yaw_rate_dps=yaw_rate, accel_forward=accel, distance=s_t)
