import numpy as np

from street2gis.algorithms.simulation.trajectory import MotionProfile, route_polyline, simulate_motion

SQUARE = np.array([[0, 0], [100, 0], [100, 60], [0, 60]], float)  # counter-clockwise


def _signed_area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def test_route_directions_and_length():
    ccw = route_polyline(SQUARE, 320, "counterclockwise")
    cw = route_polyline(SQUARE, 320, "clockwise")
    both = route_polyline(SQUARE, 320, "both")
    for poly, length in ((ccw, 320), (cw, 320), (both, 640)):
        assert np.isclose(np.hypot(*np.diff(poly, axis=0).T).sum(), length)
    assert _signed_area(ccw[:-1]) > 0 > _signed_area(cw[:-1])
    np.testing.assert_allclose(both[0], both[-1])  # rides back to where it started


def test_motion_is_smooth_and_at_scooter_speed():
    profile = MotionProfile()
    traj = simulate_motion(route_polyline(SQUARE, 320, "clockwise"), profile)
    assert np.isclose(traj.distance[-1], traj.distance.max())
    assert 300 < traj.distance[-1] <= 320
    assert traj.speed.max() <= profile.cruise_speed + 0.05
    assert traj.speed[0] == 0 and abs(traj.speed[-1]) < 1e-6
    assert np.abs(traj.accel_forward).max() < profile.longitudinal_accel * 1.5
    lateral = np.abs(np.radians(traj.yaw_rate_dps) * traj.speed)
    assert lateral.max() < profile.lateral_accel * 1.3
    # Clockwise once around the square: three right turns of 90°.
    unwrapped = np.degrees(np.unwrap(np.radians(traj.heading_deg)))
    assert 250 < unwrapped[-1] - unwrapped[0] < 290


def test_interpolation_matches_samples():
    traj = simulate_motion(route_polyline(SQUARE, 100, "counterclockwise"))
    state = traj.at(traj.t[10:20])
    np.testing.assert_allclose(state["x"], traj.x[10:20])
    np.testing.assert_allclose(state["heading_deg"], traj.heading_deg[10:20], atol=1e-9)
