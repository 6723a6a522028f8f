import cv2
import numpy as np
import pytest
from fit_helpers import facing_pose
from fit_reference import point_jacobian

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.inside import (
    InsideSilhouette,
    SilhouetteView,
    attached_points,
    attached_shape_jacobian,
)
from bodyfit_ros.fit.problem import GaussianPrior, fit_pose_and_shape

P_LEFT = np.array([[300.0, 0, 160, 0], [0, 300.0, 120, 0], [0, 0, 1, 0]])
P_RIGHT = P_LEFT + np.array([[0, 0, 0, -300.0 * 0.12], [0, 0, 0, 0], [0, 0, 0, 0]])


def central_difference(function, x, step=1e-6):
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = step
        cols.append((function(x + dx) - function(x - dx)) / (2 * step))
    return np.stack(cols, axis=-1)


def model_mask(body, pose, shape, P, size=(240, 320)):
    """A silhouette drawn from the model's own metaball ellipsoids (projected centres)."""
    mask = np.zeros(size, np.uint8)
    ell = body.metaball_ellipsoids(pose, shape)
    h = ell.centres @ P[:, :3].T + P[:, 3]
    uv = h[:, :2] / h[:, 2:]
    radius_px = P[0, 0] * ell.radii.max(axis=1) / h[:, 2]

    for (u, v), r in zip(uv, radius_px, strict=True):
        cv2.circle(mask, (int(round(u)), int(round(v))), int(round(r)), 255, -1)
    return mask


def test_attached_point_jacobian_matches_central_differences(body):
    rng = np.random.default_rng(1)
    pose, shape = facing_pose(body, rng=rng, spread=0.15), body.default_shape()
    points, joints = attached_points(body, pose, shape)
    jac = point_jacobian(body, pose, shape, points, joints)
    numeric = central_difference(lambda p: attached_points(body, p, shape)[0], pose)
    np.testing.assert_allclose(jac, numeric, atol=1e-6)


def test_inside_jacobian_matches_central_differences_on_a_smooth_distance(body):
    rng = np.random.default_rng(3)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    # A small disc far from the body: every point is outside, on a smooth distance field.
    mask = np.zeros((240, 320), np.uint8)
    mask[5:9, 5:9] = 255
    term = InsideSilhouette((SilhouetteView.from_mask(P_LEFT, mask),))
    res = term.evaluate(body, pose, shape, want_shape=True)
    assert np.all(res.residuals > 20)
    numeric = central_difference(lambda p: term.evaluate(body, p, shape, False).residuals,
                                 pose, step=1e-5)
    np.testing.assert_allclose(res.jac_pose, numeric, rtol=0.02, atol=0.5)


def test_attached_point_shape_jacobian_matches_central_differences(body):
    rng = np.random.default_rng(2)
    pose = facing_pose(body, rng=rng, spread=0.15)
    shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
    numeric = central_difference(lambda s: attached_points(body, pose, s)[0], shape)
    assert np.all(np.abs(numeric).max(axis=(0, 1)) > 0)     # every coefficient moves some
    np.testing.assert_allclose(attached_shape_jacobian(body, pose, shape), numeric,
                               atol=1e-8)


def test_inside_shape_jacobian_matches_central_differences(body):
    """Shape columns on a smooth distance (every point outside), and where part is inside."""
    rng = np.random.default_rng(3)
    pose = facing_pose(body, rng=rng, spread=0.1)
    shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
    far_disc = np.zeros((240, 320), np.uint8)
    far_disc[5:9, 5:9] = 255
    left, right = np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8)
    left[:, :160] = 255
    right[:, 150:] = 255
    for views, clear in (((SilhouetteView.from_mask(P_LEFT, far_disc),), 20.0),
                         ((SilhouetteView.from_mask(P_LEFT, left),
                           SilhouetteView.from_mask(P_RIGHT, right)), 3.0)):
        term = InsideSilhouette(views)
        res = term.evaluate(body, pose, shape, want_shape=True)
        numeric = central_difference(
            lambda s, t=term: t.evaluate(body, pose, s, False).residuals, shape, step=1e-5)
        far = res.residuals > clear          # clear of the border, where DT is smooth
        assert far.sum() > 10 and np.abs(numeric[far]).max() > 10.0
        np.testing.assert_allclose(res.jac_shape[far], numeric[far], rtol=0.02, atol=0.5)
        assert np.all(res.jac_shape[res.residuals == 0] == 0)


def test_model_inside_its_own_silhouette_has_no_residual_and_a_shift_is_pulled_back(body):
    pose, shape = facing_pose(body), body.default_shape()
    views = tuple(SilhouetteView.from_mask(P, model_mask(body, pose, shape, P))
                  for P in (P_LEFT, P_RIGHT))
    term = InsideSilhouette(views)
    assert np.abs(term.evaluate(body, pose, shape, False).residuals).max() < 1.0
    shifted = pose.copy()
    shifted[0] += 0.15  # 15 cm to the side: much of the model falls outside
    assert term.evaluate(body, shifted, shape, False).residuals.max() > 10
    # Hold the joints (a stiff prior) so that only the root can explain the shift.
    sigma = np.full(body.n_dof, 0.01)
    sigma[:6] = 10.0
    result = fit_pose_and_shape(body, [term], shifted, shape,
                                pose_prior=GaussianPrior(shifted, sigma))
    # One-sided: any pose whose points all project inside is a solution (the drawn mask
    # has slack around the metaballs), so check that the points were brought back inside.
    before = term.evaluate(body, shifted, shape, False).residuals
    after = term.evaluate(body, result.pose, shape, False).residuals
    assert after.sum() < 0.15 * before.sum()
    assert after.max() < 3.0, result.lm.message


def test_bad_views_are_rejected():
    with pytest.raises(InputError, match='shape'):
        SilhouetteView.from_mask(P_LEFT, np.zeros((3, 4, 5)))
    with pytest.raises(InputError, match='at least one view'):
        InsideSilhouette(())


def test_unorganized_clouds_are_gated_by_the_silhouette_like_organized_ones():
    from bodyfit_ros.fit.frame import build_frame_observations
    from bodyfit_ros.vision.calibration import CameraCalibration
    from bodyfit_ros.vision.camera import StereoCameraModel

    K = P_LEFT[:, :3]
    stereo = StereoCameraModel(CameraCalibration(320, 240, K, [0] * 5, P=P_LEFT),
                               CameraCalibration(320, 240, K, [0] * 5, P=P_RIGHT))
    u, v = np.meshgrid(np.arange(320.0), np.arange(240.0))
    organized = stereo.left.back_project(np.column_stack([u.ravel(), v.ravel()]), 3.0,
                                         rectified=True).reshape(240, 320, 3)
    mask = np.zeros((240, 320), bool)
    mask[100:140, 150:170] = True
    a = build_frame_observations(stereo, organized, mask, mask, masks_rectified=True)
    b = build_frame_observations(stereo, organized.reshape(-1, 3), mask, mask,
                                 masks_rectified=True)
    assert len(a.points) == len(b.points) == (40 + 6) * (20 + 6)
    np.testing.assert_allclose(np.sort(a.points, axis=0), np.sort(b.points, axis=0))


def test_inside_jacobian_where_only_part_of_the_model_is_outside(body):
    # One mask covers the left half of the image, the other the right half: in each view
    # some points are outside (rows from the chain rule), the others inside (zero rows,
    # which are skipped), and not the same points in both views.
    rng = np.random.default_rng(7)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    left, right = np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8)
    left[:, :160] = 255
    right[:, 150:] = 255
    term = InsideSilhouette((SilhouetteView.from_mask(P_LEFT, left),
                             SilhouetteView.from_mask(P_RIGHT, right)))
    res = term.evaluate(body, pose, shape, want_shape=False)
    moving = np.any(res.jac_pose != 0, axis=1)
    assert 10 < moving.sum() < len(moving) - 10
    assert set(np.flatnonzero(moving)) <= set(res.active)
    numeric = central_difference(lambda p: term.evaluate(body, p, shape, False).residuals,
                                 pose, step=1e-5)
    far = res.residuals > 3.0            # clear of the border, where DT is smooth
    np.testing.assert_allclose(res.jac_pose[far], numeric[far], rtol=0.02, atol=0.5)
    assert np.all(res.jac_pose[res.residuals == 0] == 0)
    assert np.all(numeric[res.residuals == 0] == 0)


def test_skipped_rows_do_not_change_the_linearisation(body):
    from bodyfit_ros.fit.observations import TermDefaults
    from bodyfit_ros.fit.problem import FitProblem

    class AllRows(TermDefaults):
        """The same term, reporting every row as active."""

        def __init__(self, term):
            self.term = term
            self.sigma, self.loss, self.loss_scale, self.name = (
                term.sigma, term.loss, term.loss_scale, term.name)

        def evaluate(self, *args):
            return self.term.evaluate(*args)._replace(active=None)

    rng = np.random.default_rng(8)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    mask = np.zeros((240, 320), np.uint8)
    mask[:, :170] = 255
    term = InsideSilhouette((SilhouetteView.from_mask(P_LEFT, mask),))
    assert len(term.evaluate(body, pose, shape, False).active) < 0.8 * len(
        term.evaluate(body, pose, shape, False).residuals)
    for free_shape in (False, True):
        x = np.concatenate([pose, shape]) if free_shape else pose
        want = FitProblem(body, [AllRows(term)], shape, free_shape).linearize(x)
        got = FitProblem(body, [term], shape, free_shape).linearize(x)
        assert got.cost == want.cost
        np.testing.assert_allclose(got.gradient, want.gradient, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.normal, want.normal, rtol=1e-12, atol=1e-9)
