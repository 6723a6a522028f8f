import numpy as np
import pytest
from fit_helpers import facing_pose

from bodyfit_ros.errors import FitError
from bodyfit_ros.fit.keypoint_fit import KeypointTargets, fit_to_keypoints, initial_root
from bodyfit_ros.keypoints import KEYPOINT_NAMES


def test_pose_and_shape_are_recovered_from_exact_keypoints(body):
    rng = np.random.default_rng(4)
    pose = facing_pose(body, rng=rng, spread=0.1)
    shape = body.default_shape().copy()
    shape[body.n_parts:] *= rng.uniform(0.9, 1.1, body.n_parts)   # lengths
    truth = body.keypoints(pose, shape).positions
    targets = dict(zip(KEYPOINT_NAMES, truth, strict=True))
    fitted_pose, fitted_shape, lm = fit_to_keypoints(body, targets, sigma_m=0.005)
    error = np.linalg.norm(body.keypoints(fitted_pose, fitted_shape).positions - truth, axis=1)
    assert error.max() < 0.015, lm.message
    # Segment lengths come out of the keypoints, whatever the angle convention.
    for name, length in body.segment_lengths(shape).items():
        if name != 'spine':
            assert body.segment_lengths(fitted_shape)[name] == pytest.approx(length, abs=0.02)


def test_initial_root_finds_the_heading_of_the_targets(body):
    for yaw in (0.3, 2.0, -2.5):
        pose = facing_pose(body)
        pose[list(body.dof_names).index('root_yaw')] = yaw
        truth = body.keypoints(pose, body.default_shape()).positions
        start = initial_root(body, dict(zip(KEYPOINT_NAMES, truth, strict=True)))
        kp = body.keypoints(start, body.default_shape()).positions
        # Within half a grid step (7.5 degrees); a wrong heading is off by decimetres.
        assert np.linalg.norm(kp - truth, axis=1).mean() < 0.08


def test_view_aligned_uncertainty_trusts_the_image_more_than_depth(body):
    pose = facing_pose(body)
    truth = body.keypoints(pose, body.default_shape()).positions
    noisy = truth.copy()
    noisy[:, 2] += np.random.default_rng(1).normal(0, 0.08, len(noisy))   # depth noise
    targets = dict(zip(KEYPOINT_NAMES, noisy, strict=True))
    iso = fit_to_keypoints(body, targets, sigma_m=0.02)
    aligned = fit_to_keypoints(body, targets, sigma_m=0.02, depth_sigma_m=0.1)
    def error(fit):
        return np.linalg.norm(body.keypoints(fit[0], fit[1]).positions - truth, axis=1).mean()
    assert error(aligned) < error(iso)


def test_bad_targets_raise_fit_errors(body):
    with pytest.raises(FitError, match='unknown keypoint names: knee'):
        fit_to_keypoints(body, {'pelvis': np.zeros(3) + 2, 'knee': np.ones(3)})
    with pytest.raises(FitError, match='pelvis'):
        fit_to_keypoints(body, {'head': np.array([0.0, 0.0, 3.0])})


def test_keypoint_targets_jacobians_match_central_differences(body):
    rng = np.random.default_rng(7)
    pose = facing_pose(body, rng=rng, spread=0.1)
    shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
    names = ('pelvis', 'neck', 'l_wrist', 'r_ankle', 'head')
    targets = {n: body.keypoints(pose, shape).positions[KEYPOINT_NAMES.index(n)]
               + rng.normal(0, 0.05, 3) for n in names}
    term = KeypointTargets.from_targets(targets, sigma_m=0.02, depth_sigma_m=0.08)
    res = term.evaluate(body, pose, shape, True)
    assert res.residuals.shape == (15,) and res.valid.all()
    eps = 1e-6
    for k in range(body.n_dof):
        step = np.zeros(body.n_dof)
        step[k] = eps
        fd = (term.evaluate(body, pose + step, shape, False).residuals
              - term.evaluate(body, pose - step, shape, False).residuals) / (2 * eps)
        np.testing.assert_allclose(res.jac_pose[:, k], fd, atol=1e-5 * max(1, abs(fd).max()))
    for k in range(body.n_shape):
        step = np.zeros(body.n_shape)
        step[k] = eps
        fd = (term.evaluate(body, pose, shape + step, False).residuals
              - term.evaluate(body, pose, shape - step, False).residuals) / (2 * eps)
        np.testing.assert_allclose(res.jac_shape[:, k], fd, atol=1e-5 * max(1, abs(fd).max()))


def test_keypoint_targets_are_whitened_by_their_view_aligned_sigma(body):
    pose = facing_pose(body)
    truth = body.keypoints(pose, body.default_shape()).positions[KEYPOINT_NAMES.index('neck')]
    view = truth / np.linalg.norm(truth)
    across = np.cross(view, [1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    for offset, sigma in ((0.04 * view, 0.08), (0.04 * across, 0.02)):
        term = KeypointTargets.from_targets({'neck': truth + offset}, sigma_m=0.02,
                                            depth_sigma_m=0.08)
        r = term.evaluate(body, pose, body.default_shape(), False).residuals
        # (the ray is the target's own, a hair off the true keypoint's)
        assert np.linalg.norm(r) == pytest.approx(0.04 / sigma, rel=1e-3)
    # σ by name (click_sigmas); names without one take 3 cm
    term = KeypointTargets.from_targets({'neck': truth + 0.04 * view}, sigma_m={'neck': 0.01},
                                        depth_sigma_m={'neck': 0.05})
    r = term.evaluate(body, pose, body.default_shape(), False).residuals
    assert np.linalg.norm(r) == pytest.approx(0.04 / 0.05, rel=1e-3)
    term = KeypointTargets.from_targets({'neck': truth + 0.04 * across}, sigma_m={},
                                        depth_sigma_m={})
    r = term.evaluate(body, pose, body.default_shape(), False).residuals
    assert np.linalg.norm(r) == pytest.approx(0.04 / 0.03, rel=1e-3)
