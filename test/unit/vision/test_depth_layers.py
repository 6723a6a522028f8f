"""Depth layers (issue 13): which disparity explains a pixel, when colours cannot tell."""

import numpy as np

from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.depth_layers import depth_layer_log_odds, layer_disparities

P_LEFT = np.array([[300.0, 0, 160, 0], [0, 300.0, 120, 0], [0, 0, 1, 0]])
P_RIGHT = P_LEFT + np.array([[0, 0, 0, -300.0 * 0.12], [0, 0, 0, 0], [0, 0, 0, 0]])
WALL_D, BOX_D = 9, 18
#: The box's columns in the left image (all rows 60-179).
BOX_U = (140, 180)


def _camouflage_pair():
    """A box wearing the wall's pattern (its blocks, rearranged) before the wall."""
    rng = np.random.default_rng(3)
    blocks = rng.integers(0, 256, (240 // 4 + 1, 400 // 4 + 1, 3)).astype(np.uint8)

    def pattern(cells):
        return np.repeat(np.repeat(cells, 4, axis=0), 4, axis=1)[:240, :400]

    wall = pattern(blocks)                               # W(u + 40, v), wall coordinates
    clothes = pattern(rng.permutation(blocks.reshape(-1, 3)).reshape(blocks.shape))
    rows, cols = slice(60, 180), slice(*BOX_U)
    left = wall[:, 40:360].copy()                        # L(u) = W(u) where the wall shows
    left[rows, cols] = clothes[rows, 40 + BOX_U[0]:40 + BOX_U[1]]
    ur = np.arange(320)
    on_box = (ur >= BOX_U[0] - BOX_D) & (ur < BOX_U[1] - BOX_D)
    right = wall[:, 40 + WALL_D:360 + WALL_D].copy()     # R(u_r) = W(u_r + d_wall)
    right[rows, on_box] = clothes[rows, 40 + ur[on_box] + BOX_D]
    disparity = np.full((240, 320), float(WALL_D), np.float32)
    disparity[rows, BOX_U[0]:BOX_U[1]] = BOX_D
    disparity[rows, BOX_U[0] - (BOX_D - WALL_D):BOX_U[0]] = np.nan   # seen by left only
    near = np.zeros((240, 320), bool)                     # SGBM's box: 3 px too wide
    near[57:183, BOX_U[0] - 3:BOX_U[1] + 3] = True
    stereo = StereoCameraModel(CameraCalibration(320, 240, P_LEFT[:, :3], [0] * 5, P=P_LEFT),
                               CameraCalibration(320, 240, P_LEFT[:, :3], [0] * 5, P=P_RIGHT))
    return stereo, left, right, disparity, near


def test_the_layers_disparities_are_the_near_regions_and_the_scenes():
    _, _, _, disparity, near = _camouflage_pair()
    d_near, d_far = layer_disparities(disparity, near, 6.0)
    assert d_near[120, BOX_U[1] + 1] == BOX_D and d_far[120, BOX_U[1] + 1] == WALL_D
    assert np.isnan(d_near[120, 20]) and np.isnan(d_far[120, 160])   # nothing in reach


def test_the_matching_disparity_places_the_edge_where_colours_cannot():
    stereo, left, right, disparity, near = _camouflage_pair()
    odds_left, odds_right = depth_layer_log_odds(stereo, left, right, disparity, near, 6.0,
                                                 sigma=4.0)
    rows = slice(70, 170)
    # left image, right side of the box: its last columns are the person, the 3 columns
    # SGBM added are the wall
    inside = odds_left[rows, BOX_U[1] - 4:BOX_U[1] - 1]
    outside = odds_left[rows, BOX_U[1] + 1:BOX_U[1] + 3]
    assert np.median(inside) > 1.0 and np.median(outside) < -1.0
    assert np.mean(inside > 0) > 0.85 and np.mean(outside < 0) > 0.85
    # right image, left side of the box (the side both cameras see the wall beside)
    start = BOX_U[0] - BOX_D
    inside = odds_right[rows, start + 1:start + 4]
    outside = odds_right[rows, start - 3:start - 1]
    assert np.median(inside) > 1.0 and np.median(outside) < -1.0
    # far from the near region nothing is said
    assert not odds_left[:, :100].any() and not odds_right[:, 250:].any()
