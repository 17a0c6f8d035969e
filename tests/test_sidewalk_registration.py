"""segment_sidewalks' ORTHOPHOTO (algorithms/sidewalks/register.py) without QGIS and without
rendering a ride: the walkable cells a ride along a simulated city's sidewalk loop would see (seed
16, a tuning world: not a training world, 1000 and up, nor an evaluation world, 11-15), a tenth of
them wrong, placed with a known GNSS error (a slowly wandering offset of about a metre and white
noise), registered to the city's orthophoto. The registration must take most of the error out and
raise the IoU of the fused walkable cells with the truth; against an orthophoto of noise it must
move nothing."""
import numpy as np
import pytest

from street2gis.algorithms.progress import UserError
from street2gis.algorithms.sidewalks.masks import walkable
from street2gis.algorithms.sidewalks.project import Fusion
from street2gis.algorithms.sidewalks.register import MAX_DEPARTURE_M, FrameCells, register, shifted

SEED = 16
SPEED_M_S = 3.5
RANGE_M = 12.0


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    import rasterio
    from rasterio.transform import Affine

    from street2gis.algorithms.simulation.orthophoto import orthophoto
    from street2gis.algorithms.simulation.world import choose_loop, generate_world
    world = generate_world(SEED)
    folder = tmp_path_factory.mktemp("register")
    transform = Affine(world.cell, 0, world.origin_x, 0, -world.cell, world.origin_y)
    paths = {}
    for name, image in (("orthophoto", orthophoto(world, "summer")),
                        ("noise", np.random.default_rng(1).integers(0, 255, world.shape + (3,), dtype=np.uint8))):
        paths[name] = folder / f"{name}.tif"
        with rasterio.open(paths[name], "w", driver="GTiff", width=world.shape[1], height=world.shape[0], count=3,
                           dtype="uint8", crs=f"EPSG:{world.crs_epsg}", transform=transform) as ds:
            ds.write(np.moveaxis(image, -1, 0))
    loop = choose_loop(world, 150.0)
    return world, paths, loop


def ride(world, loop, error):
    """Frames once a second along the first 120 m of ``loop``: each frame's cells within RANGE_M of
    its true position, their truth (walkable or not, one in ten flipped), drawn where the frame is
    placed (true position + ``error(t)``), on a Fusion grid around the placed track."""
    seg = np.hypot(*np.diff(loop, axis=0).T)
    along = np.concatenate([[0], np.cumsum(seg)])
    times = np.arange(0.0, 120.0 / SPEED_M_S, 1.0)
    true = np.column_stack([np.interp(times * SPEED_M_S, along, loop[:, i]) for i in (0, 1)])
    placed = true + np.array([error(t) for t in times])
    grid = Fusion.around(placed[:, 0], placed[:, 1])
    truth = walkable(world.ground_class)
    rng = np.random.default_rng(2)
    frames = []
    r_cells = int(RANGE_M / world.cell)
    dr, dc = np.mgrid[-r_cells:r_cells + 1, -r_cells:r_cells + 1]
    disk = np.hypot(dr, dc) * world.cell <= RANGE_M
    dr, dc = dr[disk], dc[disk]
    for k, (t, (x, y), (px, py)) in enumerate(zip(times, true, placed)):
        wr, wc = int((world.origin_y - y) / world.cell), int((x - world.origin_x) / world.cell)
        label = truth[wr + dr, wc + dc].astype(np.float32)
        flip = rng.random(len(label)) < 0.1
        label[flip] = 1.0 - label[flip]
        gr, gc = int(np.floor((grid.y0 - py) / grid.cell)), int(np.floor((px - grid.x0) / grid.cell))
        frames.append(FrameCells("stereo", k, int(t * 1e9), (gr + dr).astype(np.int32), (gc + dc).astype(np.int32),
                                 label, x=px, y=py))
    return frames, grid, true, placed


def iou_with_truth(world, grid, fusion):
    """IoU of the fused walkable cells with the world's, over the cells the ride saw."""
    truth = walkable(world.ground_class)
    rows, cols = np.nonzero(fusion.seen > 0)
    wr = np.round((world.origin_y - (grid.y0 - (rows + 0.5) * grid.cell)) / world.cell - 0.5).astype(int)
    wc = np.round((grid.x0 + (cols + 0.5) * grid.cell - world.origin_x) / world.cell - 0.5).astype(int)
    mine = fusion.share()[rows, cols] >= 0.5
    ref = truth[wr, wc]
    return np.count_nonzero(mine & ref) / np.count_nonzero(mine | ref)


def bias(t):
    """A GNSS error like the simulated receiver's: a slowly wandering offset (about a metre) and white
    noise (0.15 m)."""
    noise = np.random.default_rng(int(t * 10)).normal(0, 0.15, 2)
    return np.array([1.1 + 0.4 * np.sin(t / 12.0), -0.8 + 0.3 * np.cos(t / 9.0)]) + noise


def test_registration_takes_out_most_of_a_known_offset(city):
    world, paths, loop = city
    frames, grid, true, placed = ride(world, loop, bias)
    before = np.sqrt(np.mean(np.sum((placed - true) ** 2, axis=1)))
    shifts, reg = register(frames, grid, world.crs_epsg, paths["orthophoto"])
    moved = np.array([[shifts[("stereo", f.frame)][1] * grid.cell, -shifts[("stereo", f.frame)][0] * grid.cell]
                      for f in frames])
    after = np.sqrt(np.mean(np.sum((placed + moved - true) ** 2, axis=1)))
    print(f"position error {before:.2f} -> {after:.2f} m RMS; whole ride {reg.whole_ride}")
    assert before > 1.0
    assert after < 0.4 * before
    plain = shifted(frames, {}, grid)["stereo"]
    fixed = shifted(frames, shifts, grid)["stereo"]
    iou0, iou1 = iou_with_truth(world, grid, plain), iou_with_truth(world, grid, fixed)
    print(f"IoU with the truth {iou0:.3f} -> {iou1:.3f}")
    assert iou1 > iou0 + 0.05
    summary = reg.summary()
    assert summary["frames"] == len(frames) and summary["frames_shifted"] > len(frames) // 2
    assert any(w.get("used") for w in summary["windows"])


def test_an_orthophoto_that_shows_nothing_moves_nothing(city):
    world, paths, loop = city
    frames, grid, _, _ = ride(world, loop, bias)
    shifts, reg = register(frames, grid, world.crs_epsg, paths["noise"])
    assert not reg.whole_ride["applied"]
    assert all(v == (0, 0) for v in shifts.values())


def test_refuses_an_orthophoto_off_the_ride(city, tmp_path):
    import rasterio
    from rasterio.transform import Affine
    world, _, loop = city
    frames, grid, _, _ = ride(world, loop, bias)
    far = tmp_path / "far.tif"
    with rasterio.open(far, "w", driver="GTiff", width=64, height=64, count=3, dtype="uint8",
                       crs=f"EPSG:{world.crs_epsg}", transform=Affine(0.25, 0, 0.0, 0, -0.25, 0.0)) as ds:
        ds.write(np.zeros((3, 64, 64), np.uint8))
    with pytest.raises(UserError, match="ORTHOPHOTO"):
        register(frames, grid, world.crs_epsg, far)


def test_a_stretch_stays_near_a_distinct_whole_ride_shift():
    """The anchored rule (``_stretch_shift``) on made-up evidence surfaces: where the whole ride's
    shift is distinct, a stretch whose own peak lies far from it (a confidently wrong peak, as on a
    grid city's parallel kerbs) may not follow that peak beyond ``max_departure_m``; a stretch whose
    peak barely beats the whole ride's shift keeps the whole ride's; strong nearby evidence still
    moves it; without a distinct whole-ride shift the old rule (margin over the best a metre away)
    decides."""
    from street2gis.algorithms.sidewalks.register import _peak, _stretch_shift
    cell, s = 0.25, 12
    rr, cc = np.mgrid[-s:s + 1, -s:s + 1]
    prior = -0.5 * (np.hypot(rr, cc) * cell / 1.5) ** 2

    def bump(r, c, height, width_m=0.4):
        return height * np.exp(-0.5 * (np.hypot(rr - r, cc - c) * cell / width_m) ** 2)
    whole = (2, -1)                                   # 0.5 m south, 0.25 m west
    wrong = bump(*whole, 20.0) + bump(-6, -1, 60.0)   # its strongest peak 2 m north of the whole ride's
    (pr, pc), margin = _peak(wrong + prior, cell, s)
    assert (pr, pc) == (-6, -1) and margin > 5.0      # the unanchored rule follows it
    got = _stretch_shift(wrong, prior, whole, cell, s, 5.0, anchor_m=0.75, max_departure_m=1.0, depart_margin=2.5)
    assert got is None or np.hypot(got[0] - whole[0], got[1] - whole[1]) * cell <= 1.0 + 1e-9
    weak = bump(*whole, 20.0, 0.3) + bump(whole[0] - 4, whole[1], 21.0, 0.3)   # 1 m away, barely higher
    assert _stretch_shift(weak, prior, whole, cell, s, 5.0, anchor_m=0.75, max_departure_m=1.0,
                          depart_margin=2.5) is None
    near = bump(*whole, 10.0) + bump(whole[0] - 2, whole[1] + 1, 60.0)
    assert _stretch_shift(near, prior, whole, cell, s, 5.0, anchor_m=0.75, max_departure_m=1.0,
                          depart_margin=2.5) == (whole[0] - 2, whole[1] + 1)
    assert _stretch_shift(wrong, prior, None, cell, s, 5.0, anchor_m=0.75, max_departure_m=1.0,
                          depart_margin=2.5) == (-6, -1)


def test_the_markov_track_follows_a_wandering_shift_past_a_wrong_stretch():
    """The default smoother (``_markov_track``) on made-up evidence surfaces: the true shift wanders
    slowly (a metre over the ride); every stretch's surface peaks at it, but one stretch's peak,
    taller than the others, lies 2 m off (a confidently wrong stretch). The track follows the
    wandering shift within a cell and a half everywhere, and at the wrong stretch stays within a
    metre of the truth (its neighbours outweigh it); a stretch without evidence takes its
    neighbours' shift."""
    from street2gis.algorithms.sidewalks.register import _markov_track
    cell, s = 0.25, 12
    rr, cc = np.mgrid[-s:s + 1, -s:s + 1]
    centres = np.arange(0.0, 120.0, 5.0)
    true = np.column_stack([np.round(4 * np.sin(centres / 40.0)), np.round(-2 + 2 * centres / 120.0)])

    def bump(r, c, height, width_m=0.4):
        return height * np.exp(-0.5 * (np.hypot(rr - r, cc - c) * cell / width_m) ** 2)
    evidence = [bump(r, c, 3.0) for r, c in true]
    bad = 10
    evidence[bad] = bump(*true[bad], 3.0) + bump(true[bad][0] - 8, true[bad][1], 6.0)
    evidence[15] = None
    track = _markov_track(centres, evidence, s, cell, 1.0, 120.0)
    err = np.hypot(*(track - true).T) * cell
    print("track error (m)", np.round(err, 2))
    assert err.max() <= 1.5 * cell * np.sqrt(2)
    assert err[bad] <= 1.0
    assert err[15] <= 1.5 * cell * np.sqrt(2)
    # without evidence anywhere it stays at no shift
    assert np.abs(_markov_track(centres, [None] * len(centres), s, cell, 1.0, 120.0)).max() < 1e-6


def test_the_markov_track_is_held_near_a_distinct_whole_ride_shift(city):
    """``max_departure_m`` bounds how far the Markov track may take a frame from a distinct whole-ride
    shift: with 0 every frame gets the whole ride's shift; without a cap the wandering offset moves
    them apart; the default cap (MAX_DEPARTURE_M) keeps every frame within it."""
    world, paths, loop = city
    frames, grid, _, _ = ride(world, loop, bias)
    for cap in (0.0, None, MAX_DEPARTURE_M):
        shifts, reg = register(frames, grid, world.crs_epsg, paths["orthophoto"],
                               **({} if cap == MAX_DEPARTURE_M else {"max_departure_m": cap}))
        assert reg.whole_ride["applied"] and reg.summary()["parameters"]["max_departure_m"] == cap
        wx, wy = reg.whole_ride["shift_m"]
        away = np.array([np.hypot(dx - wx, dy - wy) for dx, dy in reg.shift_m.values()])
        if cap == 0.0:
            assert away.max() == 0.0
        elif cap is None:
            assert away.max() > 0.0
        else:
            assert away.max() <= cap + grid.cell * np.sqrt(2) / 2


def test_the_anchored_rule_is_still_there(city):
    """``smoother="anchored"`` (the earlier rule) still registers, and its settings are in the summary."""
    world, paths, loop = city
    frames, grid, true, placed = ride(world, loop, bias)
    shifts, reg = register(frames, grid, world.crs_epsg, paths["orthophoto"], smoother="anchored")
    moved = np.array([[shifts[("stereo", f.frame)][1] * grid.cell, -shifts[("stereo", f.frame)][0] * grid.cell]
                      for f in frames])
    before = np.sqrt(np.mean(np.sum((placed - true) ** 2, axis=1)))
    after = np.sqrt(np.mean(np.sum((placed + moved - true) ** 2, axis=1)))
    assert after < 0.5 * before
    assert reg.summary()["parameters"]["smoother"] == "anchored"
    with pytest.raises(ValueError, match="smoother"):
        register(frames, grid, world.crs_epsg, paths["orthophoto"], smoother="kalman")
