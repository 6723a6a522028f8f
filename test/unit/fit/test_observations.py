import numpy as np
import pytest
from fit_helpers import facing_pose, skin_samples

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.observations import PointObservations, SilhouetteObservations
from bodyfit_ros.fit.problem import FitProblem, GaussianPrior, fit_pose_and_shape
from bodyfit_ros.vision.camera import Rays


def central_difference(function, x, step=1e-6):
    columns = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = step
        columns.append((function(x + dx) - function(x - dx)) / (2 * step))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize('kind', ['metric', 'algebraic'])
def test_point_jacobians_match_central_differences(body, kind):
    rng = np.random.default_rng(11)
    pose = facing_pose(body, rng=rng, spread=0.15)
    shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
    points = skin_samples(body, pose, shape, 60, rng) + rng.normal(0, 0.02, (60, 3))
    term = PointObservations(points, kind=kind)
    res = term.evaluate(body, pose, shape, want_shape=True)
    assert res.valid.all()

    if kind == 'algebraic':
        # The algebraic residual's Jacobian is exact.
        numeric_pose = central_difference(
            lambda p: term.evaluate(body, p, shape, False).residuals, pose)
        np.testing.assert_allclose(res.jac_pose, numeric_pose, atol=1e-6, rtol=1e-4)
    else:
        # Gauss–Newton holds |∇F| fixed: compare with the derivative of 2F(G − G_T)/|∇F|
        # at a frozen normaliser, i.e. of −(F-derived) terms, through the exact dF/dθ.
        dF = central_difference(lambda p: body.field(points, p, shape), pose)
        grad = body.evaluate(points, pose, shape, True, False, False).dF_dx
        np.testing.assert_allclose(res.jac_pose, -dF / np.linalg.norm(grad, axis=1)[:, None],
                                   atol=1e-6, rtol=1e-4)
    numeric_shape = central_difference(
        lambda s: body.evaluate(points, pose, s, False, False, False).F, shape)
    scale = 1.0 if kind == 'algebraic' else -1.0 / np.linalg.norm(
        body.evaluate(points, pose, shape, True, False, False).dF_dx, axis=1)[:, None]
    np.testing.assert_allclose(res.jac_shape, numeric_shape * scale, atol=1e-6, rtol=1e-4)


def test_metric_residual_is_the_distance_to_the_skin(body):
    rng = np.random.default_rng(5)
    pose = facing_pose(body)
    shape = body.default_shape()
    surface = skin_samples(body, pose, shape, 200, rng)
    normals = body.evaluate(surface, pose, shape, True, False, False).dF_dx
    outward = -normals / np.linalg.norm(normals, axis=1, keepdims=True)
    offset = 0.01  # metres outside
    res = PointObservations(surface + offset * outward).evaluate(body, pose, shape, False)
    np.testing.assert_allclose(np.median(res.residuals), offset, rtol=0.15)
    inside = PointObservations(surface - offset * outward).evaluate(body, pose, shape, False)
    assert np.median(inside.residuals) < 0


def silhouette_rays(body, pose, shape, rng, count=40, graze_offset_m=0.01):
    """Rays from a camera at the origin that pass near the skin (tangent-ish)."""
    surface = skin_samples(body, pose, shape, count * 4, rng, visible_from=np.zeros(3))
    normals = body.evaluate(surface, pose, shape, True, False, False).dF_dx
    outward = -normals / np.linalg.norm(normals, axis=1, keepdims=True)
    view = surface / np.linalg.norm(surface, axis=1, keepdims=True)
    # Keep points whose normal is nearly perpendicular to the view: outline points.
    rim = np.abs(np.einsum('ij,ij->i', outward, view)) < 0.3
    target = surface[rim] + graze_offset_m * outward[rim]
    directions = target / np.linalg.norm(target, axis=1, keepdims=True)
    # A true outline ray touches the body only there: drop rays that pass through it.
    probe = SilhouetteObservations(Rays(np.zeros_like(directions), directions))
    peak = body.field(probe.closest_points(body, pose, shape), pose, shape)
    outline = peak < body.threshold * 1.05
    return Rays(np.zeros_like(directions[outline][:count]), directions[outline][:count])


def test_silhouette_closest_point_maximises_the_field_along_the_ray(body):
    rng = np.random.default_rng(2)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    term = SilhouetteObservations(silhouette_rays(body, pose, shape, rng))
    assert len(term) >= 15
    best = term.closest_points(body, pose, shape)
    t_best = np.linalg.norm(best, axis=1)
    at_best = body.field(best, pose, shape)
    # The global maximum over the body's depth along each ray, not just a local one.
    for dt in np.linspace(-0.4, 0.4, 81):
        shifted = term.rays.directions * (t_best + dt)[:, None]
        assert np.all(body.field(shifted, pose, shape) <= at_best * (1 + 1e-9))


def test_silhouette_jacobian_matches_finite_differences_of_the_moving_point(body):
    # The envelope theorem: the Jacobian at fixed x* equals the derivative of the residual
    # when x* is searched again at every perturbed state.
    rng = np.random.default_rng(4)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    term = SilhouetteObservations(silhouette_rays(body, pose, shape, rng), kind='algebraic',
                                  refine_steps=8)
    res = term.evaluate(body, pose, shape, want_shape=True)
    numeric = central_difference(lambda p: term.evaluate(body, p, shape, False).residuals,
                                 pose, step=1e-5)
    scale = np.abs(res.jac_pose).max()
    assert np.abs(res.jac_pose - numeric).max() < 0.05 * scale
    numeric_shape = central_difference(
        lambda s: term.evaluate(body, pose, s, False).residuals, shape, step=1e-5)
    assert np.abs(res.jac_shape - numeric_shape).max() < 0.05 * np.abs(res.jac_shape).max()


def test_pose_is_recovered_from_points_and_silhouettes(body):
    rng = np.random.default_rng(8)
    truth = facing_pose(body, rng=rng, spread=0.12)
    shape = body.default_shape()
    camera = np.zeros(3)
    points = skin_samples(body, truth, shape, 1500, rng, visible_from=camera)
    points += rng.normal(0, 0.005, points.shape)
    # 10 % background outliers.
    points = np.vstack([points, rng.uniform([-1, -1, 2], [1, 1, 4], (150, 3))])
    rays = silhouette_rays(body, truth, shape, rng, count=150, graze_offset_m=0.0)
    start = truth.copy()
    start[:3] += [0.05, -0.04, 0.06]
    start[6:] += rng.normal(0, 0.08, body.n_dof - 6)
    start = np.clip(start, body.lower, body.upper)
    result = fit_pose_and_shape(body, [PointObservations(points), SilhouetteObservations(rays)],
                                start, shape)
    assert result.success, result.lm.message
    error = np.linalg.norm(body.keypoints(result.pose, shape).positions
                           - body.keypoints(truth, shape).positions, axis=1)
    before = np.linalg.norm(body.keypoints(start, shape).positions
                            - body.keypoints(truth, shape).positions, axis=1)
    assert error.mean() < 0.01 < before.mean()
    assert result.stats['points'].inlier_ratio > 0.85


def test_problem_gradient_matches_the_cost(body):
    rng = np.random.default_rng(9)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    points = skin_samples(body, pose, shape, 80, rng) + rng.normal(0, 0.03, (80, 3))
    prior = GaussianPrior(pose + 0.05, 0.2, name='motion')
    problem = FitProblem(body, [PointObservations(points, kind='algebraic', sigma=0.05,
                                                  loss='linear')],
                         shape, free_shape=True, pose_prior=prior,
                         shape_prior=GaussianPrior(np.ones(body.n_shape), 0.1))
    x = problem.pack(pose, shape * 1.03)
    numeric = central_difference(lambda v: np.array(problem.linearize(v).cost), x)
    np.testing.assert_allclose(problem.linearize(x).gradient, numeric, rtol=1e-4, atol=1e-6)


def test_bad_observations_raise_the_project_error():
    with pytest.raises(InputError, match=r'shape \(N, 3\)'):
        PointObservations(np.zeros((4, 2)))
    with pytest.raises(InputError, match='NaN'):
        PointObservations(np.full((4, 3), np.nan))
    with pytest.raises(InputError, match='kind'):
        PointObservations(np.zeros((4, 3)), kind='euclid')
