"""The sidewalk trainer's loss weights (models/train_sidewalks.py pixel_weights): a pixel
weighs by the ground distance it sees, so the far sidewalks, which decide the map's
cells almost alone, are not drowned by the near ground."""
import numpy as np

from street2gis.models.train_sidewalks import GROUND_WEIGHT_CLIP, GROUND_WEIGHT_M, dice, pixel_weights


def test_lidar_pixels_weigh_by_their_range_clipped():
    scan = np.zeros((1, 2, 4, 3), np.float32)
    scan[0, 1] = np.array([0.0, 5.0, GROUND_WEIGHT_M, 100.0])[:, None]       # range_m per beam row
    w = pixel_weights("lidar", scan)
    lo, hi = GROUND_WEIGHT_CLIP
    assert w.shape == (1, 4, 3)
    assert np.allclose(w[0, :, 0], [lo, 0.5, 1.0, hi])       # no return: the lower bound


def test_stereo_rows_weigh_by_the_ground_they_see():
    w = pixel_weights("stereo", np.zeros((2, 256, 256, 3), np.uint8))
    lo, hi = GROUND_WEIGHT_CLIP
    assert w.shape == (2, 256, 256) and (w[:, :, 0] == w[:, :, 17]).all()
    assert (w[0, :120, 0] == lo).all()                        # above the horizon
    below = w[0, 140:, 0]
    assert (np.diff(below) <= 0).all() and below[0] > below[-1]   # nearer rows, less weight
    assert w.max() == hi and w.min() == lo


def test_wide_camera_unweighted_and_weighted_dice():
    assert (pixel_weights("camera", np.zeros((1, 8, 6, 3), np.uint8)) == 1).all()
    prob = np.array([[0.9, 0.9, 0.1, 0.1]])
    truth = np.array([[1, 0, 1, 0]])
    assert dice(prob, truth) == 0.5
    # the miss weighs three times the false alarm: 2·1 / (1+1 + 1+3)
    assert dice(prob, truth, np.array([[1.0, 1.0, 3.0, 1.0]])) == 2 / 6
