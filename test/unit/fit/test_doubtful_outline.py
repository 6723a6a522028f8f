"""Doubtful outline pixels (issue 13): a silhouette edge without a depth edge is left out."""

import numpy as np
import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameConfig, build_frame_observations, depth_edge_near
from bodyfit_ros.fit.inside import SilhouetteView
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.silhouette import PERSON_DOUBTFUL, outline_pixels, to_mono8

F_PX, BASELINE_M = 300.0, 0.12
P_LEFT = np.array([[F_PX, 0, 160, 0], [0, F_PX, 120, 0], [0, 0, 1, 0]])
P_RIGHT = P_LEFT + np.array([[0, 0, 0, -F_PX * BASELINE_M], [0, 0, 0, 0], [0, 0, 0, 0]])
#: The "person": a box at 2 m before a wall at 4 m, columns 140-179 of the left image.
BOX = (slice(60, 180), slice(140, 180))


def test_a_depth_edge_is_found_within_the_radius_only():
    depth = np.full((20, 40), 4.0)
    depth[:, :20] = 2.0
    uv = np.array([[19, 10], [22, 10], [23, 10], [30, 10], [5, 10]])
    # columns 17..22 see both depths within 3 px; 23 and beyond, or 5, do not
    np.testing.assert_array_equal(depth_edge_near(depth, uv, 3, 0.3),
                                  [True, True, False, False, False])
    assert not depth_edge_near(depth, uv[:1], 3, 2.5)[0]      # a 2 m step is not 2.5 m
    depth[:, 32:] = np.nan                                     # no disparity: no evidence
    np.testing.assert_array_equal(depth_edge_near(depth, np.array([[28, 10], [29, 10]]),
                                                  3, 0.3), [False, True])


def _scene():
    stereo = StereoCameraModel(CameraCalibration(320, 240, P_LEFT[:, :3], [0] * 5, P=P_LEFT),
                               CameraCalibration(320, 240, P_LEFT[:, :3], [0] * 5, P=P_RIGHT))
    z = np.full((240, 320), 4.0)
    z[BOX] = 2.0
    u, v = np.meshgrid(np.arange(320.0), np.arange(240.0))
    cloud = stereo.left.back_project(np.column_stack([u.ravel(), v.ravel()]), z.ravel(),
                                     rectified=True).reshape(240, 320, 3)
    left = np.zeros((240, 320), bool)
    left[BOX] = True
    shift = int(round(F_PX * BASELINE_M / 2.0))          # the box's disparity, 18 px
    right = np.roll(left, -shift, axis=1)
    return stereo, cloud, left, right, shift


def test_a_silhouette_too_wide_on_one_side_loses_that_sides_rays():
    stereo, cloud, left, right, shift = _scene()
    # the silhouettes reach 8 px too far onto the wall that both cameras see (beside the
    # box away from the band that only one camera sees: right of it in the left image,
    # left of it in the right image)
    wide_left, wide_right = left.copy(), right.copy()
    wide_left[BOX[0], 180:188] = True
    wide_right[BOX[0], 132 - shift:140 - shift] = True
    config = FrameConfig(max_rays_per_camera=100000, doubtful_outline_px=3)
    every = build_frame_observations(stereo, cloud, wide_left, wide_right,
                                     FrameConfig(max_rays_per_camera=100000),
                                     masks_rectified=True)
    kept = build_frame_observations(stereo, cloud, wide_left, wide_right, config,
                                    masks_rectified=True)
    for side, mask, camera, rays_all, rays_kept in (
            ('left', wide_left, stereo.left, every.rays[0], kept.rays[0]),
            ('right', wide_right, stereo.right, every.rays[1], kept.rays[1])):
        assert len(rays_all) == len(outline_pixels(mask)), side
        uv = camera.project(rays_kept.origins + 3.0 * rays_kept.directions, rectified=True)
        wrong_u, true_u = (187, 140) if side == 'left' else (132 - shift, 179 - shift)
        # the doubtful edge (on the wall) is gone, the true one on the other side is kept
        assert not np.any(np.abs(uv[:, 0] - wrong_u) < 0.5), side
        assert np.count_nonzero(np.abs(uv[:, 0] - true_u) < 0.5) >= 100, side
        assert len(rays_kept) < len(rays_all)
    # the true silhouettes keep every ray: each edge of the box is a depth edge, or lies
    # beside the band without depth (right of the box in the right image)
    exact = build_frame_observations(stereo, cloud, left, right, config,
                                     masks_rectified=True)
    assert len(exact.rays[0]) == len(outline_pixels(left))
    assert len(exact.rays[1]) == len(outline_pixels(right))


def test_outline_pixels_labelled_doubtful_are_left_out_unless_asked_for():
    stereo, cloud, left, right, _ = _scene()
    # the left half of the box's left silhouette is the person only by the model's prior
    doubtful = np.zeros_like(left)
    doubtful[BOX[0], 140:160] = True
    left_mono8 = to_mono8(left, doubtful)
    assert set(np.unique(left_mono8)) == {0, PERSON_DOUBTFUL, 255}
    config = FrameConfig(max_rays_per_camera=100000)
    kept = build_frame_observations(stereo, cloud, left_mono8, right, config,
                                    masks_rectified=True)
    every = build_frame_observations(stereo, cloud, left_mono8, right,
                                     FrameConfig(max_rays_per_camera=100000,
                                                 use_doubtful_labels=True),
                                     masks_rectified=True)
    outline = outline_pixels(left)
    assert len(every.rays[0]) == len(outline)
    expected = outline[~doubtful[outline[:, 1].astype(int), outline[:, 0].astype(int)]]
    assert 0 < len(kept.rays[0]) == len(expected) < len(outline)
    uv = stereo.left.project(kept.rays[0].origins + 3.0 * kept.rays[0].directions,
                             rectified=True)
    assert uv[:, 0].min() > 159.5                # none from the doubtful half
    # the silhouette itself is unchanged (the doubtful pixels are the person) and says
    # which pixels no coverage ray may use; the right camera's has none
    np.testing.assert_array_equal(kept.views[0].mask, left)
    np.testing.assert_array_equal(kept.views[0].doubtful, doubtful)
    assert kept.views[1].doubtful is None and every.views[0].doubtful is None
    assert len(kept.rays[1]) == len(every.rays[1])


def test_doubtful_pixels_of_another_size_are_a_clear_error():
    mask = np.zeros((240, 320), bool)
    mask[BOX] = True
    with pytest.raises(InputError, match='doubtful pixels have shape'):
        to_mono8(mask, np.zeros((10, 12), bool))
    with pytest.raises(InputError, match='doubtful pixels have shape'):
        SilhouetteView.from_mask(P_LEFT, mask, np.zeros((10, 12), bool))
