"""Every derivative block of the body model against central differences (eq. 12-14)."""

import model_reference
import numpy as np
import pytest
from model_helpers import (
    central_difference,
    near_skin_points,
    random_pose,
    random_shape,
    reference_field,
)

CASES = [0, 1, 2, 3]


def _near_limits(body, rng):
    """Every joint DoF within 0.02 rad of one of its limits (root random)."""
    pose = random_pose(body, rng)
    side = rng.random(body.n_dof) < 0.5
    pose[6:] = np.where(side[6:], body.lower[6:] + 0.02, body.upper[6:] - 0.02)
    return pose


def _case(body, seed):
    rng = np.random.default_rng(seed)
    pose = _near_limits(body, rng) if seed == 3 else random_pose(body, rng)
    shape = random_shape(body, rng)
    points = near_skin_points(body, pose, shape, 120, rng)
    return pose, shape, points


def _close(analytic, numeric, rel=2e-6):
    scale = max(1.0, float(np.abs(numeric).max()))
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=rel * scale)


@pytest.mark.parametrize('seed', CASES)
def test_field_matches_brute_force_reference(body, seed):
    pose, shape, points = _case(body, seed)
    far = points + np.array([0.0, 0.0, 1.5])       # beyond the cut-off of many parts
    pts = np.vstack([points, far])
    np.testing.assert_allclose(body.field(pts, pose, shape),
                               reference_field(body, pts, pose, shape), rtol=1e-12,
                               atol=1e-14)


@pytest.mark.parametrize('seed', CASES)
def test_gradient_in_x(body, seed):
    pose, shape, points = _case(body, seed)
    res = body.evaluate(points, pose, shape)
    numeric = np.stack([central_difference(lambda v, i=i: body.field(v.reshape(1, 3), pose,
                                                                     shape)[0], p)
                        for i, p in enumerate(points)])
    _close(res.dF_dx, numeric)


@pytest.mark.parametrize('seed', CASES)
def test_pose_jacobian(body, seed):
    pose, shape, points = _case(body, seed)
    res = body.evaluate(points, pose, shape)
    numeric = central_difference(lambda q: body.field(points, q, shape), pose)
    assert np.abs(numeric).max() > 1.0               # the test looks at real gradients
    _close(res.dF_dpose, numeric)


@pytest.mark.parametrize('seed', CASES)
def test_shape_jacobian(body, seed):
    pose, shape, points = _case(body, seed)
    res = body.evaluate(points, pose, shape)
    numeric = central_difference(lambda s: body.field(points, pose, s), shape)
    assert np.all(np.abs(numeric).max(axis=0) > 0)   # every coefficient matters somewhere
    _close(res.dF_dshape, numeric)


def test_every_dof_is_exercised(body):
    """Across the cases every DoF moves some point (no column trivially zero)."""
    seen = np.zeros(body.n_dof, bool)
    for seed in CASES:
        pose, shape, points = _case(body, seed)
        seen |= np.abs(body.evaluate(points, pose, shape).dF_dpose).max(axis=0) > 1e-3
    assert seen.all(), [n for n, s in zip(body.dof_names, seen, strict=True) if not s]


def test_flags_do_not_change_results(body):
    pose, shape, points = _case(body, 1)
    full = body.evaluate(points, pose, shape)
    only_pose = body.evaluate(points, pose, shape, want_grad_x=False, want_jac_shape=False)
    only_x = body.evaluate(points, pose, shape, want_jac_pose=False, want_jac_shape=False)
    assert only_pose.dF_dx is None and only_pose.dF_dshape is None
    assert only_x.dF_dpose is None
    np.testing.assert_array_equal(full.F, only_pose.F)
    np.testing.assert_allclose(full.dF_dpose, only_pose.dF_dpose, rtol=0, atol=1e-12)
    np.testing.assert_allclose(full.dF_dx, only_x.dF_dx, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(full.F, body.field(points, pose, shape))


def test_field_of_points_far_away_is_zero(body):
    pose = body.rest_pose()
    res = body.evaluate(np.array([[10.0, 0, 0], [0, 20.0, 0]]), pose, body.default_shape())
    assert np.all(res.F == 0) and np.all(res.dF_dpose == 0) and np.all(res.dF_dx == 0)


def test_empty_point_set(body):
    res = body.evaluate(np.zeros((0, 3)), body.rest_pose(), body.default_shape())
    assert res.F.shape == (0,) and res.dF_dpose.shape == (0, body.n_dof)
    assert res.dF_dshape.shape == (0, body.n_shape)


@pytest.mark.parametrize('seed', CASES)
def test_keypoint_jacobians(body, seed):
    pose, shape, _ = _case(body, seed)
    res = body.keypoints(pose, shape, jac=True)
    num_pose = central_difference(lambda q: body.keypoints(q, shape).positions, pose)
    num_shape = central_difference(lambda s: body.keypoints(pose, s).positions, shape)
    np.testing.assert_allclose(res.d_dpose, num_pose, rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.d_dshape, num_shape, rtol=0, atol=1e-7)
    assert np.abs(num_shape).max() > 0.1


def test_jacobians_of_other_models():
    """The z-up variant with a longer cut-off: same exactness (nothing tuned to one model)."""
    import dataclasses

    from bodyfit_ros.model import default_body
    body = dataclasses.replace(default_body(upright_in_optical_frame=False), cutoff_d=12.5)
    rng = np.random.default_rng(7)
    pose = random_pose(body, rng)
    shape = random_shape(body, rng)
    points = near_skin_points(body, pose, shape, 80, rng, spread=(0.5, 2.0))
    res = body.evaluate(points, pose, shape)
    np.testing.assert_allclose(res.F, reference_field(body, points, pose, shape), rtol=1e-12,
                               atol=1e-14)
    _close(res.dF_dpose, central_difference(lambda q: body.field(points, q, shape), pose))
    _close(res.dF_dshape, central_difference(lambda s: body.field(points, pose, s), shape))


@pytest.mark.parametrize('seed', CASES)
def test_second_derivatives_agree_with_the_numpy_reference(body, seed):
    pose, shape, points = _case(body, seed)
    hessian, grad_shape = body.evaluate_second(points, pose, shape)
    ref_hessian, ref_grad_shape = model_reference.reference_second(body, points, pose, shape)
    np.testing.assert_allclose(hessian, ref_hessian, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(grad_shape, ref_grad_shape, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize('seed', CASES)
def test_hessian_in_x(body, seed):
    pose, shape, points = _case(body, seed)
    hessian, _ = body.evaluate_second(points, pose, shape)
    numeric = np.stack([central_difference(
        lambda v: body.evaluate(v.reshape(1, 3), pose, shape, True, False, False).dF_dx[0], p)
        for p in points])
    assert np.abs(numeric).max() > 10.0
    _close(hessian, numeric)


@pytest.mark.parametrize('seed', CASES)
def test_shape_jacobian_of_the_gradient(body, seed):
    """∂(∇F)/∂shape, what the metric scale's shape derivative needs, against ∇F's changes."""
    pose, shape, points = _case(body, seed)
    _, grad_shape = body.evaluate_second(points, pose, shape)
    numeric = central_difference(
        lambda s: body.evaluate(points, pose, s, True, False, False).dF_dx, shape)
    assert np.all(np.abs(numeric).max(axis=(0, 1)) > 0)   # every coefficient matters
    _close(grad_shape, numeric.transpose(0, 2, 1))
