"""The compiled metric distance and cloud grid give the numpy expressions' numbers."""

import fit_reference as reference
import numpy as np
import pytest
from fit_helpers import facing_pose

from bodyfit_ros.fit.skin_distance import metric_residual, metric_scale_of_field


def field_cases(body):
    """Field values and gradients at points around a posed body: far, near, deep, F = 0."""
    rng = np.random.default_rng(5)
    pose = facing_pose(body, rng=rng, spread=0.2)
    shape = body.default_shape()
    keypoints = body.keypoints(pose, shape).positions
    points = keypoints[rng.integers(0, len(keypoints), 3000)]
    points = points + rng.normal(0.0, 0.12, points.shape)
    points = np.vstack([points, keypoints, points[:50] + 5.0])      # deep, and F = 0
    result = body.evaluate(points, pose, shape, want_jac_pose=False, want_jac_shape=False)
    return result.F, result.dF_dx


def test_cases_cover_every_branch(body):
    F, _ = field_cases(body)
    D, valid, clamped = reference.field_distance(F)
    assert (~valid).sum() >= 50 and clamped[valid].any() and (~clamped[valid]).any()


def test_metric_scale_is_the_numpy_one(body):
    F, grad = field_cases(body)
    np.testing.assert_array_equal(metric_scale_of_field(F, grad),
                                  reference.metric_scale_of_field(F, grad))


@pytest.mark.parametrize('with_factor', [True, False])
def test_metric_residual_is_the_numpy_one(body, with_factor):
    F, grad = field_cases(body)
    scale = reference.metric_scale_of_field(F, grad)
    scale[::7] = 0.0                                    # a scale that says "not reached"
    r, valid, factor = metric_residual(F, scale, np.sqrt(-0.5 * np.log(body.threshold)),
                                       with_factor)
    want_r, want_valid, want_factor = reference.metric_residual(F, scale, body.threshold)
    np.testing.assert_array_equal(r, want_r)
    np.testing.assert_array_equal(valid, want_valid)
    if with_factor:
        np.testing.assert_array_equal(factor, want_factor)
    else:
        assert factor is None


def test_organize_cloud_is_the_numpy_grid():
    from bodyfit_ros.driver import organize_cloud
    from bodyfit_ros.vision.camera import StereoCameraModel
    from bodyfit_ros.vision.scenes import make_rig

    stereo = StereoCameraModel(*make_rig(64, 48))
    rng = np.random.default_rng(2)
    points = np.column_stack([rng.uniform(-2, 2, 6000), rng.uniform(-1.5, 1.5, 6000),
                              rng.uniform(-0.5, 6.0, 6000)]).astype(np.float32)
    points[::11, 1] = np.nan                            # invalid points
    points[::13, 2] = 0.0                               # on the camera plane
    points[1::17] = points[::17][:len(points[1::17])]   # two points on one pixel
    grid = organize_cloud(points, stereo)
    want = reference.organize_cloud(points, stereo.left.calibration.P, 64, 48)
    np.testing.assert_array_equal(grid, want)
    assert np.isfinite(grid[..., 0]).sum() > 100 and np.isnan(grid[..., 0]).sum() > 100
