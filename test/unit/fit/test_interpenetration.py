import numpy as np
from fit_helpers import facing_pose

from bodyfit_ros.fit.interpenetration import Interpenetration


def folded_pose(body):
    pose = facing_pose(body)
    names = list(body.dof_names)
    for name in ('l_elbow', 'r_elbow'):
        pose[names.index(name)] = body.upper[names.index(name)]
    pose[names.index('l_r_shoulder')] = body.lower[names.index('l_r_shoulder')]
    return pose


def test_rest_pose_has_no_penetration_and_a_folded_arm_has(body):
    term = Interpenetration.for_body(body)
    shape = body.default_shape()
    assert np.all(term.evaluate(body, facing_pose(body), shape, False).residuals == 0)
    assert term.evaluate(body, folded_pose(body), shape, False).residuals.max() > 0.02


def test_jacobian_matches_central_differences(body):
    term = Interpenetration.for_body(body)
    pose, shape = folded_pose(body), body.default_shape()
    res = term.evaluate(body, pose, shape, False)
    eye = np.eye(body.n_dof) * 1e-6
    numeric = np.stack([(term.evaluate(body, pose + e, shape, False).residuals
                         - term.evaluate(body, pose - e, shape, False).residuals) / 2e-6
                        for e in eye], axis=1)
    assert np.count_nonzero(res.residuals) > 5
    np.testing.assert_allclose(res.jac_pose, numeric, atol=1e-6)


def test_shape_jacobian_matches_central_differences(body):
    term = Interpenetration.for_body(body)
    rng = np.random.default_rng(5)
    pose = folded_pose(body)
    shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
    res = term.evaluate(body, pose, shape, True)
    eye = np.eye(body.n_shape) * 1e-6
    numeric = np.stack([(term.evaluate(body, pose, shape + e, False).residuals
                         - term.evaluate(body, pose, shape - e, False).residuals) / 2e-6
                        for e in eye], axis=1)
    assert np.count_nonzero(res.residuals) > 5 and np.abs(numeric).max() > 0.01
    np.testing.assert_allclose(res.jac_shape, numeric, atol=1e-6)
