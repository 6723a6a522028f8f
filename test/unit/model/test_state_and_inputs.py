"""State vector layout (eq. 1) and bad-input handling of the body model API."""

import numpy as np
import pytest

from bodyfit_ros.errors import InputError, ModelError
from bodyfit_ros.fit.problem import FitProblem
from bodyfit_ros.model import (
    SHAPE_LOWER,
    SHAPE_UPPER,
    BodyModel,
    Part,
    Skeleton,
    StateLayout,
)


def test_batch_layout_poses_first_then_the_shared_shape(body):
    rng = np.random.default_rng(0)
    shape = rng.uniform(0.8, 1.2, body.n_shape)
    poses = rng.normal(size=(4, body.n_dof))
    layout = StateLayout.of(body, 4, free_shape=True)
    x = layout.pack(poses, shape)
    assert x.shape == (layout.size,) == (4 * body.n_dof + body.n_shape,)
    np.testing.assert_array_equal(x[layout.pose_slice(2)], poses[2])
    np.testing.assert_array_equal(layout.pose(x, 3), poses[3])
    np.testing.assert_array_equal(layout.poses(x), poses)
    np.testing.assert_array_equal(layout.shape(x, None), shape)
    np.testing.assert_array_equal(x[layout.shape_slice], shape)
    np.testing.assert_array_equal(layout.lower[layout.pose_slice(1)], body.lower)
    np.testing.assert_array_equal(layout.upper[layout.shape_slice], SHAPE_UPPER)
    assert np.all(layout.lower[layout.shape_slice] == SHAPE_LOWER)
    assert np.all((layout.lower <= x) | (layout.upper >= x))
    assert not layout.lower.flags.writeable


def test_held_shape_layout_is_the_poses_alone(body):
    layout = StateLayout.of(body, 2)
    poses = np.zeros((2, body.n_dof))
    x = layout.pack(poses, body.default_shape())
    assert x.shape == (2 * body.n_dof,) and layout.shape_slice is None
    held = body.default_shape()
    assert layout.shape(x, held) is held
    np.testing.assert_array_equal(layout.lower, np.tile(body.lower, 2))


def test_the_fitter_uses_the_state_layout(body):
    for free in (False, True):
        problem = FitProblem(body, (), body.default_shape(), free_shape=free)
        layout = StateLayout.of(body, 1, free)
        assert problem.n == layout.size
        np.testing.assert_array_equal(problem.lower, layout.lower)
        np.testing.assert_array_equal(problem.upper, layout.upper)
        pose = np.linspace(-0.1, 0.1, body.n_dof)
        shape = np.full(body.n_shape, 1.1)
        x = problem.pack(pose, shape)
        np.testing.assert_array_equal(x, layout.pack(pose, shape))
        got_pose, got_shape = problem.split(x)
        np.testing.assert_array_equal(got_pose, pose)
        np.testing.assert_array_equal(got_shape, shape if free else body.default_shape())


def test_state_layout_rejects_bad_sizes(body):
    layout = StateLayout.of(body, 3, free_shape=True)
    with pytest.raises(InputError, match='poses must hold 3'):
        layout.pack(np.zeros((2, body.n_dof)), body.default_shape())
    with pytest.raises(InputError, match='shape must have shape'):
        layout.pack(np.zeros((3, body.n_dof)), np.ones(3))
    with pytest.raises(InputError, match='state vector must have shape'):
        layout.check(np.zeros(layout.size - 1))
    with pytest.raises(InputError, match='frame 3'):
        layout.pose_slice(3)
    with pytest.raises(InputError, match='n_frames'):
        StateLayout.of(body, 0)


@pytest.mark.parametrize('points, message', [
    (np.zeros((5, 2)), r'points must have shape \(N, 3\)'),
    (np.zeros(3), 'points must have shape'),
    (np.array([[0.0, np.nan, 0.0]]), 'points contains NaN'),
    (np.array([[0.0, np.inf, 0.0]]), 'points contains NaN or inf'),
    ([['a', 'b', 'c']], 'points must be numeric'),
])
def test_bad_points(body, points, message):
    with pytest.raises(InputError, match=message):
        body.evaluate(points, body.rest_pose(), body.default_shape())


def test_bad_pose_and_shape(body):
    pts = np.zeros((3, 3))
    with pytest.raises(InputError, match=rf'pose must have shape \({body.n_dof},\)'):
        body.evaluate(pts, np.zeros(5), body.default_shape())
    pose = body.rest_pose()
    pose[7] = np.nan
    with pytest.raises(InputError, match='pose contains NaN'):
        body.keypoints(pose, body.default_shape())
    with pytest.raises(InputError, match='shape must have shape'):
        body.evaluate(pts, body.rest_pose(), np.ones(3))
    shape = body.default_shape()
    shape[body.n_parts + 4] = -0.5
    with pytest.raises(InputError, match=r'length\.l_forearm.*> 0'):
        body.evaluate(pts, body.rest_pose(), shape)
    shape[body.n_parts + 4] = 0.0
    with pytest.raises(InputError, match='> 0'):
        body.segment_lengths(shape)
    with pytest.raises(InputError, match='poses must have shape'):
        body.keypoints_batch(np.zeros((2, 3)), body.default_shape())


def test_pose_outside_limits_is_evaluated(body):
    pose = body.upper + 0.5                 # bounds are the optimiser's business
    pose[:3] = [0, 0, 3]
    res = body.evaluate(np.zeros((2, 3)), pose, body.default_shape())
    assert np.all(np.isfinite(res.dF_dpose))


def _tiny_skeleton(**change):
    args = dict(names=['tx', 'ty', 'tz', 'yaw', 'pitch', 'roll', 'knee'],
                parents=[-1, 0, 1, 2, 3, 4, 5], revolute=[0, 0, 0, 1, 1, 1, 1],
                axes=[[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0],
                      [0, 1, 0]],
                offsets=np.zeros((7, 3)), rest_rpy=np.zeros((7, 3)),
                lower=[-1] * 7, upper=[1] * 7)
    args.update(change)
    return Skeleton(**args)


@pytest.mark.parametrize('change, message', [
    (dict(names=['tx'] * 7), 'unique'),
    (dict(parents=[-1, 0, 1, 2, 3, 4, 6]), 'before it'),
    (dict(axes=np.ones((7, 3))), 'unit vector'),
    (dict(lower=[0.5] * 7), 'rest value 0'),
    (dict(offsets=np.zeros((6, 3))), r'offsets must have shape \(7, 3\)'),
    (dict(rest_rpy=np.full((7, 3), np.nan)), 'rest_rpy contains NaN'),
])
def test_invalid_skeletons(change, message):
    with pytest.raises(ModelError, match=message):
        _tiny_skeleton(**change)


def test_invalid_bodies(body):
    sk = _tiny_skeleton()
    part = Part('thing', 'knee', 2, np.zeros((1, 3)), np.full((1, 3), 0.1))
    with pytest.raises(ModelError, match='every DoF must move'):
        BodyModel(_tiny_skeleton(names=['tx', 'ty', 'tz', 'yaw', 'pitch', 'roll', 'knee']),
                  (Part('thing', 'roll', 2, np.zeros((1, 3)), np.ones((1, 3))),), ())
    with pytest.raises(ModelError, match='keypoints must be'):
        BodyModel(sk, (part,), ())
    with pytest.raises(ModelError, match='radii must be > 0'):
        Part('p', 'roll', 2, np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ModelError, match='segment_axis'):
        Part('p', 'roll', 5, np.zeros((1, 3)), np.ones((1, 3)))
    with pytest.raises(ModelError, match='unknown joint'):
        BodyModel(sk, (Part('p', 'nope', 2, np.zeros((1, 3)), np.ones((1, 3))),),
                  body.keypoint_defs)
    with pytest.raises(ModelError, match='threshold'):
        BodyModel(body.skeleton, body.parts, body.keypoint_defs, threshold=0.0)
