"""State vector layout (eq. 1) and bad-input handling of the body model API."""

import numpy as np
import pytest

from bodyfit_ros.errors import InputError, ModelError
from bodyfit_ros.model import (
    BodyModel,
    Part,
    Skeleton,
    State,
    pack_state,
    pose_slice,
    shape_slice,
    state_size,
    unpack_state,
)


def test_pack_unpack_round_trip(body):
    rng = np.random.default_rng(0)
    shape = rng.uniform(0.8, 1.2, body.n_shape)
    poses = rng.normal(size=(4, body.n_dof))
    v = pack_state(body, shape, poses)
    assert v.shape == (state_size(body, 4),) == (body.n_shape + 4 * body.n_dof,)
    np.testing.assert_array_equal(v[shape_slice(body)], shape)
    np.testing.assert_array_equal(v[pose_slice(body, 2)], poses[2])
    st = unpack_state(body, v, n_frames=4)
    np.testing.assert_array_equal(st.shape, shape)
    np.testing.assert_array_equal(st.poses, poses)
    assert st.n_frames == 4
    np.testing.assert_array_equal(State(shape, poses).vector(), v)
    one = pack_state(body, shape, poses[0])              # a single frame
    assert unpack_state(body, one).n_frames == 1
    np.testing.assert_array_equal(unpack_state(body, one).poses[0], poses[0])


def test_unpack_rejects_bad_vectors(body):
    good = pack_state(body, body.default_shape(), body.rest_pose())
    with pytest.raises(InputError, match='length'):
        unpack_state(body, good[:-1])
    with pytest.raises(InputError, match='expected 3'):
        unpack_state(body, good, n_frames=3)
    with pytest.raises(InputError, match='1-D'):
        unpack_state(body, good[None])
    bad = good.copy()
    bad[0] = 0.0
    with pytest.raises(InputError, match=r'width\.pelvis'):
        unpack_state(body, bad)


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


def test_state_bounds(body):
    from bodyfit_ros.model import state_bounds
    lo, hi = state_bounds(body, 3)
    assert lo.shape == hi.shape == (state_size(body, 3),)
    np.testing.assert_array_equal(lo[pose_slice(body, 2)], body.lower)
    np.testing.assert_array_equal(hi[shape_slice(body)], 2.0)
    v = pack_state(body, body.default_shape(), np.zeros((3, body.n_dof)))
    assert np.all((lo <= v) & (v <= hi))
    with pytest.raises(InputError, match='shape bounds'):
        state_bounds(body, 1, 1.5, 2.0)
