from dataclasses import replace

import numpy as np
import pytest
from fit_helpers import facing_pose, skin_samples

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.inside import InsideSilhouette, SilhouetteView
from bodyfit_ros.fit.interpenetration import Interpenetration
from bodyfit_ros.fit.lm import LMOptions, LMStatus
from bodyfit_ros.fit.observations import (
    PointObservations,
    SilhouetteObservations,
    TermDefaults,
)
from bodyfit_ros.fit.problem import FitProblem, GaussianPrior, fit_pose_and_shape
from bodyfit_ros.fit.rays import (
    field_along_rays,
    newton_along_rays,
    ray_quadratics,
    search_along_rays,
)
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
    # The shape Jacobian is that of the residual whose metric scale is re-frozen at every
    # state (term.scale None: evaluated anew), the scale's own change included.
    numeric_shape = central_difference(
        lambda s: term.evaluate(body, pose, s, False).residuals, shape)
    assert np.abs(numeric_shape).max() > 0.1
    np.testing.assert_allclose(res.jac_shape, numeric_shape, atol=1e-7, rtol=1e-5)
    if kind == 'metric':
        frozen = term.prepare(body, pose, shape).evaluate(body, pose, shape, want_shape=True)
        np.testing.assert_allclose(frozen.jac_shape, res.jac_shape, atol=1e-12)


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


def test_field_along_rays_is_the_body_field_with_its_derivatives(body):
    rng = np.random.default_rng(6)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape() * 1.05
    rays = silhouette_rays(body, pose, shape, rng, count=30)
    # Rays from a second origin too, and distances from the camera to beyond the body.
    rays = Rays(np.vstack([rays.origins, rays.origins + [0.12, 0.0, 0.0]]),
                np.vstack([rays.directions, rays.directions]))
    quadratics = ray_quadratics(body, rays, pose, shape)
    t = rng.uniform(2.0, 3.6, len(rays))
    F, dF, d2F = field_along_rays(quadratics, t)
    at = rays.origins + t[:, None] * rays.directions
    np.testing.assert_allclose(F, body.field(at, pose, shape), rtol=1e-9, atol=1e-12)
    assert F.max() > body.threshold            # some samples are inside the body
    h = 1e-5
    numeric = (field_along_rays(quadratics, t + h, False)
               - field_along_rays(quadratics, t - h, False)) / (2 * h)
    np.testing.assert_allclose(dF, numeric, rtol=1e-5, atol=1e-6 * np.abs(dF).max())
    numeric2 = (field_along_rays(quadratics, t + h)[1]
                - field_along_rays(quadratics, t - h)[1]) / (2 * h)
    np.testing.assert_allclose(d2F, numeric2, rtol=1e-4, atol=1e-5 * np.abs(d2F).max())


def test_ray_quadratics_follow_the_state_with_their_kept_coefficients(body):
    # The per-metaball coefficients are kept for the latest states: going back and forth
    # between states (and shapes) gives each state's own field along the rays.
    rng = np.random.default_rng(16)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    rays = silhouette_rays(body, pose, shape, rng, count=30)
    t = rng.uniform(2.0, 3.6, len(rays))
    at = rays.origins + t[:, None] * rays.directions
    moved = pose + rng.normal(0, 0.05, body.n_dof)
    for state, scaled in ((pose, shape), (moved, shape), (pose, shape * 1.1), (pose, shape),
                          (moved, shape * 1.1)):
        F = field_along_rays(ray_quadratics(body, rays, state, scaled), t, False)
        np.testing.assert_allclose(F, body.field(at, state, scaled), rtol=1e-9, atol=1e-12)


def test_newton_along_rays_reaches_the_fields_maximum_along_the_ray(body):
    # Rays through the highest metaball (the head) seen from the camera, and a little off
    # its centre: the steps converge to the maximum a dense scan finds.
    pose, shape = facing_pose(body), body.default_shape()
    ell = body.metaball_ellipsoids(pose, shape)
    target = ell.centres[np.argmax(ell.centres[:, 1] * -1)]          # highest metaball
    directions = target + np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.02, 0.0]])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rays = Rays(np.zeros_like(directions), directions)
    quadratics = ray_quadratics(body, rays, pose, shape)
    start = search_along_rays(quadratics, 4)
    refined = newton_along_rays(quadratics, start, 20)
    ts = np.linspace(start - 0.3, start + 0.3, 6001).T                  # (R, 6001)
    scan = np.column_stack([field_along_rays(quadratics, np.ascontiguousarray(column), False)
                            for column in ts.T])
    best = ts[np.arange(len(ts)), np.argmax(scan, axis=1)]
    np.testing.assert_allclose(refined, best, atol=2e-4)
    F, dF, _ = field_along_rays(quadratics, refined)
    assert np.all(np.abs(dF) < 1e-6 * np.abs(F).max() / 0.01)


def test_prepare_linearize_equals_prepare_then_linearize(body):
    rng = np.random.default_rng(12)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    points = skin_samples(body, pose, shape, 300, rng) + rng.normal(0, 0.01, (300, 3))
    rays = silhouette_rays(body, pose, shape, rng, count=40)
    P = np.array([[500.0, 0, 320, 0], [0, 500.0, 240, 0], [0, 0, 1, 0]])
    mask = np.zeros((480, 640), bool)
    mask[100:400, 250:400] = True
    terms = [PointObservations(points), SilhouetteObservations(rays),
             SilhouetteObservations(rays, must_hit=True, name='coverage'),
             InsideSilhouette((SilhouetteView.from_mask(P, mask),)),
             Interpenetration.for_body(body)]
    prior = GaussianPrior(pose, 0.2, name='motion')
    moved = np.clip(pose + rng.normal(0, 0.03, body.n_dof), body.lower, body.upper)
    for free_shape in (False, True):
        x0 = np.concatenate([pose, shape]) if free_shape else pose
        x1 = np.concatenate([moved, shape * 1.02]) if free_shape else moved
        expected = FitProblem(body, terms, shape, free_shape, pose_prior=prior)
        expected.prepare(x0)
        expected.linearize(x1)
        expected.prepare(x1)
        want = expected.linearize(x1)
        # Cold (nothing evaluated at x1 yet) and warm (x1 evaluated with the old constants).
        for warm in (False, True):
            problem = FitProblem(body, terms, shape, free_shape, pose_prior=prior)
            problem.prepare(x0)
            if warm:
                problem.linearize(x1)
            got = problem.prepare_linearize(x1)
            np.testing.assert_allclose(got.cost, want.cost, rtol=1e-12)
            np.testing.assert_allclose(got.gradient, want.gradient, rtol=1e-9,
                                       atol=1e-9 * np.abs(want.gradient).max())
            np.testing.assert_allclose(got.normal, want.normal, rtol=1e-9,
                                       atol=1e-9 * np.abs(want.normal).max())
            for name, stats in expected.statistics(x1).items():
                got_stats = problem.statistics(x1)[name]
                assert (got_stats.count, got_stats.explained, got_stats.inliers) == (
                    stats.count, stats.explained, stats.inliers)
                np.testing.assert_allclose([got_stats.rms, got_stats.cost],
                                           [stats.rms, stats.cost], rtol=1e-9)
            # The re-frozen constants are those of ``prepare`` at x1.
            for k in (0, 1, 2):
                np.testing.assert_allclose(problem.terms[k].scale, expected.terms[k].scale,
                                           rtol=1e-12)
            for k in (1, 2):
                np.testing.assert_allclose(problem.terms[k].start_t, expected.terms[k].start_t,
                                           rtol=1e-12)
    assert want.cost != expected.linearize(x0).cost


class CountingTerm(TermDefaults):
    """A term without per-fit constants that counts its evaluations."""

    def __init__(self, term):
        self.term, self.calls = term, 0
        self.sigma, self.loss, self.loss_scale, self.name = (term.sigma, term.loss,
                                                             term.loss_scale, term.name)

    def evaluate(self, *args):
        self.calls += 1
        return self.term.evaluate(*args)


def test_prepare_linearize_reuses_the_evaluation_at_the_accepted_state(body):
    pose, shape = facing_pose(body), body.default_shape()
    counting = CountingTerm(Interpenetration.for_body(body))
    problem = FitProblem(body, [PointObservations(skin_samples(
        body, pose, shape, 50, np.random.default_rng(1))), counting], shape)
    problem.prepare_linearize(pose)
    moved = pose + 0.01
    problem.linearize(moved)
    assert counting.calls == 2
    problem.prepare_linearize(moved)             # the solver's accepted state
    assert counting.calls == 2
    problem.prepare_linearize(pose)              # not evaluated since the re-freeze
    assert counting.calls == 3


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


def test_metric_silhouette_shape_jacobian_follows_the_re_frozen_scale_and_point(body):
    """Shape columns of the metric ray residual: the scale 1/|∇D| at x* and x* itself move."""
    rng = np.random.default_rng(4)
    pose = facing_pose(body, rng=rng, spread=0.1)
    shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
    for graze in (0.0, 0.01, 0.03):                 # on the skin, and outside it
        term = SilhouetteObservations(silhouette_rays(body, pose, shape,
                                                      np.random.default_rng(4),
                                                      graze_offset_m=graze),
                                      refine_steps=8)
        assert len(term) >= 10
        res = term.prepare(body, pose, shape).evaluate(body, pose, shape, want_shape=True)
        numeric = central_difference(
            lambda s, t=term: t.prepare(body, pose, s).evaluate(body, pose, s, False)
            .residuals, shape)
        assert np.abs(numeric).max() > 0.05
        np.testing.assert_allclose(res.jac_shape, numeric, atol=1e-7, rtol=1e-5)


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


def test_solve_stops_when_a_round_converges(body):
    # Noisy points: the cost at the solution is not zero, so near it every step lowers the
    # cost by a vanishing fraction; the fit must stop there, not run all its rounds.
    rng = np.random.default_rng(21)
    pose, shape = facing_pose(body, rng=rng, spread=0.05), body.default_shape()
    points = skin_samples(body, pose, shape, 400, rng) + rng.normal(0, 0.005, (400, 3))
    problem = FitProblem(body, [PointObservations(points)], shape)
    start = np.clip(pose + rng.normal(0, 0.01, body.n_dof), body.lower, body.upper)
    result = problem.solve(start, LMOptions(max_iterations=40, cost_tol=1e-6))
    assert result.status is LMStatus.COST
    assert 2 <= result.iterations < 40
    assert result.cost < result.initial_cost


def test_solve_returns_the_best_state_with_its_own_re_frozen_cost(body):
    # Points and silhouette rays: both freeze constants (scales, closest points) per round.
    rng = np.random.default_rng(22)
    truth, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    points = skin_samples(body, truth, shape, 600, rng, visible_from=np.zeros(3))
    points += rng.normal(0, 0.01, points.shape)
    rays = silhouette_rays(body, truth, shape, rng, count=120, graze_offset_m=0.0)
    terms = [PointObservations(points), SilhouetteObservations(rays)]
    start = np.clip(truth + np.r_[0.08, -0.05, 0.1, rng.normal(0, 0.15, body.n_dof - 3)],
                    body.lower, body.upper)
    problem = FitProblem(body, terms, shape)
    starts = []
    original = problem.prepare_linearize

    def recording(x):
        linearization = original(x)
        starts.append(linearization.cost)
        return linearization

    problem.prepare_linearize = recording
    result = problem.solve(start, LMOptions(max_iterations=8, cost_tol=1e-3))
    # The cost is the one the state has with the constants frozen at itself: a new
    # problem frozen there gives it again, and it is the lowest of the rounds' starts.
    fresh = FitProblem(body, terms, shape).prepare_linearize(result.x).cost
    assert result.cost == pytest.approx(fresh, rel=1e-9)
    assert result.cost == pytest.approx(min(starts), rel=1e-12)
    assert result.initial_cost == pytest.approx(starts[0], rel=1e-12)
    assert result.cost < 0.5 * result.initial_cost
    # Its statistics are those of the returned state's own terms.
    other = FitProblem(body, terms, shape)
    other.prepare_linearize(result.x)
    assert problem.statistics(result.x)['points'].cost == pytest.approx(
        other.statistics(result.x)['points'].cost, rel=1e-9)


class CountingBody:
    """The body model, counting its field evaluations."""

    def __init__(self, body):
        self.body, self.calls = body, 0

    def evaluate(self, *args, **kwargs):
        self.calls += 1
        return self.body.evaluate(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.body, name)


def test_a_linearisation_evaluates_the_model_once_for_all_field_terms(body):
    rng = np.random.default_rng(14)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    points = skin_samples(body, pose, shape, 200, rng)
    rays = silhouette_rays(body, pose, shape, rng, count=30)
    terms = [PointObservations(points), SilhouetteObservations(rays),
             SilhouetteObservations(rays, must_hit=True, name='coverage')]
    counting = CountingBody(body)
    problem = FitProblem(counting, terms, shape)
    reference = FitProblem(body, terms, shape)
    start = problem.prepare_linearize(pose)
    assert counting.calls == 1
    reference.prepare(pose)
    np.testing.assert_allclose(start.cost, reference.linearize(pose).cost, rtol=1e-12)
    moved = np.clip(pose + rng.normal(0, 0.01, body.n_dof), body.lower, body.upper)
    trial = problem.linearize(moved)
    # A trial's cost: the stereo points' field (kept for a re-freeze there); the rays'
    # field comes from their quadratics.
    assert counting.calls == 2
    want = reference.linearize(moved)
    np.testing.assert_allclose(trial.cost, want.cost, rtol=1e-12)
    # Its gradient, when the solver asks: both ray terms' field in one evaluation.
    np.testing.assert_allclose(trial.gradient, want.gradient,
                               rtol=1e-9, atol=1e-9 * np.abs(trial.gradient).max())
    np.testing.assert_allclose(trial.normal, want.normal,
                               rtol=1e-9, atol=1e-9 * np.abs(want.normal).max())
    assert counting.calls == 3
    # Re-freezing at the accepted state: the stereo points' field is reused, the rays
    # are searched again and evaluated together.
    problem.prepare_linearize(moved)
    assert counting.calls == 4


@pytest.mark.parametrize('kind', ['metric', 'algebraic'])
@pytest.mark.parametrize('must_hit', [False, True])
def test_silhouette_cost_residuals_equal_the_evaluated_ones(body, kind, must_hit):
    rng = np.random.default_rng(15)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    rays = silhouette_rays(body, pose, shape, rng, count=60)
    term = SilhouetteObservations(rays, kind=kind, must_hit=must_hit).prepare(body, pose,
                                                                              shape)
    moved = np.clip(pose + rng.normal(0, 0.02, body.n_dof), body.lower, body.upper)
    for state in (pose, moved):             # the staged state, and a later one
        cheap = term.cost_residuals(body, state, shape)
        full = term.evaluate(body, state, shape, False)
        assert cheap.jac_pose is None and cheap.jac_shape is None
        np.testing.assert_array_equal(cheap.valid, full.valid)
        np.testing.assert_allclose(cheap.residuals, full.residuals, rtol=1e-10, atol=1e-12)
        assert np.any(full.residuals != 0)
    # Without a frozen metric scale the residual needs the field's gradient.
    if kind == 'metric':
        assert SilhouetteObservations(rays).cost_residuals(body, pose, shape) is None


def test_a_staged_silhouette_term_follows_its_rays_and_state(body):
    rng = np.random.default_rng(16)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    rays = silhouette_rays(body, pose, shape, rng, count=20)
    staged = SilhouetteObservations(rays).stage(body, pose, shape)
    at_stage = staged.field_points(body, pose, shape)
    np.testing.assert_allclose(at_stage, SilhouetteObservations(rays, start_t=staged.start_t)
                               .closest_points(body, pose, shape, staged.start_t))
    # Another state, or other rays on a copy: searched, not the staged points.
    moved = pose + 0.02
    np.testing.assert_allclose(staged.field_points(body, moved, shape),
                               staged.closest_points(body, moved, shape, staged.start_t))
    other = Rays(rays.origins, rays.directions[::-1].copy())
    swapped = replace(staged, rays=other)
    assert not np.allclose(swapped.field_points(body, pose, shape), at_stage)
    np.testing.assert_allclose(swapped.field_points(body, pose, shape),
                               swapped.closest_points(body, pose, shape, staged.start_t))


def test_a_subsample_stands_for_all_its_observations(body):
    """Even, deterministic, and its cost is exactly w times the kept observations' cost."""
    rng = np.random.default_rng(21)
    pose, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    moved = np.clip(pose + rng.normal(0, 0.05, body.n_dof), body.lower, body.upper)
    points = skin_samples(body, pose, shape, 400, rng) + rng.normal(0, 0.02, (400, 3))
    rays = silhouette_rays(body, pose, shape, rng, count=60)

    def cost(term):
        problem = FitProblem(body, [term], shape)
        problem.prepare(moved)
        return problem.linearize(moved).cost

    for full, keep, kept_of in (
            (PointObservations(points, loss='cauchy'), 100, lambda t: t.points),
            (SilhouetteObservations(rays, loss='huber'), 20, lambda t: t.rays.directions)):
        coarse = full.subsample(keep)
        assert len(coarse) == keep and full.subsample(len(full)) is full
        np.testing.assert_array_equal(kept_of(coarse), kept_of(full.subsample(keep)))
        np.testing.assert_array_equal(kept_of(coarse)[[0, -1]], kept_of(full)[[0, -1]])
        # The same observations unweighted: the coarse cost is len/keep times theirs.
        pick = [np.flatnonzero(np.all(kept_of(full) == row, axis=1))[0]
                for row in kept_of(coarse)]
        kept = (replace(full, points=points[pick]) if isinstance(full, PointObservations)
                else replace(full, rays=Rays(rays.origins[pick], rays.directions[pick])))
        assert cost(coarse) == pytest.approx(len(full) / keep * cost(kept), rel=1e-9)
        assert cost(coarse) == pytest.approx(cost(full), rel=0.5)
