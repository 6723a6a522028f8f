"""The batch refinement: known answer, finite-difference structure, Schur = dense solve."""

import numpy as np
import pytest
from fit_helpers import facing_pose, skin_samples

from bodyfit_ros.errors import FitError, InputError
from bodyfit_ros.fit.block_normal import ArrowNormalMatrix
from bodyfit_ros.fit.frame import FrameObservations
from bodyfit_ros.fit.inside import SilhouetteView, model_silhouette
from bodyfit_ros.fit.observations import PointObservations, SilhouetteObservations
from bodyfit_ros.fit.refine import (
    BatchLayout,
    BatchProblem,
    RefineConfig,
    TrackedFrame,
    refine_sequence,
    skeleton_coefficients,
)
from bodyfit_ros.fit.tracker import Tracker
from bodyfit_ros.vision.camera import Rays

#: Smoothness loose enough not to bias the known poses; a shape pull that barely pulls.
LOOSE = RefineConfig(smooth_sigma_m=1.0, smooth_sigma_root_rad=1.0, smooth_sigma_joint_rad=1.0,
                     width_sigma=10.0, length_sigma=10.0, max_iterations=25, cost_tol=1e-6)


def _true_shape(body, rng):
    return np.clip(1.0 + rng.normal(0.0, 0.06, body.n_shape), 0.85, 1.15)


def _poses(body, count, rng):
    base = facing_pose(body)
    poses = []
    for k in range(count):
        pose = base.copy()
        pose[6:] = np.clip(rng.normal(0.0, 0.15, body.n_dof - 6), body.lower[6:],
                           body.upper[6:])
        pose[0] += 0.05 * k
        poses.append(pose)
    return np.array(poses)


def _frames(body, poses, shape, rng, count):
    return [TrackedFrame(k, [PointObservations(skin_samples(body, pose, shape, count, rng),
                                               sigma=0.01)], pose)
            for k, pose in enumerate(poses)]


def test_recovers_a_known_shape_and_the_poses(body):
    rng = np.random.default_rng(3)
    truth = _true_shape(body, rng)
    poses = _poses(body, 3, rng)
    frames = _frames(body, poses, truth, rng, 1500)
    start = [TrackedFrame(f.index, f.terms, f.pose + np.r_[rng.normal(0, 0.01, 6),
                                                          rng.normal(0, 0.03, body.n_dof - 6)])
             for f in frames]
    result = refine_sequence(body, start, body.default_shape(), LOOSE)
    before = np.abs(result.initial_shape - truth)
    after = np.abs(result.shape - truth)
    assert result.cost < 0.05 * result.initial_cost, result.message
    assert np.median(after) < 0.2 * np.median(before), (np.median(before), np.median(after))
    assert np.max(after) < 0.05, dict(zip(body.shape_names, np.round(after, 3), strict=True))
    kp_true = body.keypoints_batch(poses, truth)
    kp = body.keypoints_batch(result.poses, result.shape)
    assert np.max(np.linalg.norm(kp - kp_true, axis=2)) < 0.01
    assert np.all(result.inlier_ratio_after > 0.99)
    assert list(result.indices) == [0, 1, 2]
    assert result.frame_costs_after.sum() < result.frame_costs_before.sum()


#: A rectified pair (f 500 px, 12 cm baseline, 640x480) in the left camera's frame.
_K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
_CAMERAS = ((np.hstack([_K, np.zeros((3, 1))]), np.zeros(3)),
            (np.hstack([_K, _K @ np.array([[-0.12], [0.0], [0.0]])]), np.array([0.12, 0, 0])))


def _tangent_rays(body, pose, shape, centre, rng, count):
    """Rays from ``centre`` tangent to the skin: rim points pushed out until the ray grazes."""
    surface = skin_samples(body, pose, shape, count * 6, rng, visible_from=centre)
    normal = body.evaluate(surface, pose, shape, True, False, False).dF_dx
    outward = -normal / np.linalg.norm(normal, axis=1, keepdims=True)
    view = (surface - centre) / np.linalg.norm(surface - centre, axis=1, keepdims=True)
    rim = np.abs(np.einsum('ij,ij->i', outward, view)) < 0.3
    surface, outward = surface[rim], outward[rim]
    origins = np.broadcast_to(centre, surface.shape).copy()

    def rays(offset):
        direction = surface + offset[:, None] * outward - centre
        return Rays(origins, direction / np.linalg.norm(direction, axis=1, keepdims=True))

    def peak(offset):               # the field's largest value along each ray
        term = SilhouetteObservations(rays(offset))
        return body.field(term.closest_points(body, pose, shape), pose, shape)

    low, high = np.zeros(len(surface)), np.full(len(surface), 0.02)
    for _ in range(30):             # bisection for the grazing offset, peak F = T
        middle = 0.5 * (low + high)
        inside = peak(middle) > body.threshold
        low, high = np.where(inside, middle, low), np.where(inside, high, middle)
    offset = 0.5 * (low + high)
    graze = np.abs(peak(offset) - body.threshold) < 1e-6 * body.threshold
    chosen = rays(offset)
    return Rays(chosen.origins[graze][:count], chosen.directions[graze][:count])


def _model_observations(body, pose, shape, rng):
    """A stereo frame rendered from the model itself: skin points, grazing rays, masks."""
    points = skin_samples(body, pose, shape, 600, rng, visible_from=np.zeros(3))
    rays = tuple(_tangent_rays(body, pose, shape, centre, rng, 60) for _, centre in _CAMERAS)
    views = tuple(SilhouetteView.from_mask(P, model_silhouette(body, pose, shape, P, (480, 640)))
                  for P, _ in _CAMERAS)
    return FrameObservations(points, rays, views)


def test_recovers_the_truth_from_the_trackers_terms_on_the_models_own_data(body):
    # Every term the tracker builds (points, outline rays, coverage, inside,
    # interpenetration) on noise-free data from the model itself: from perturbed poses and
    # shape the batch must find the truth, and cost no less there than the truth does.
    rng = np.random.default_rng(0)
    truth_shape = _true_shape(body, rng)
    poses = _poses(body, 4, rng)
    start_shape = np.clip(truth_shape + rng.normal(0.0, 0.05, body.n_shape), 0.8, 1.2)
    tracker = Tracker(body)
    frames = []
    for k, pose in enumerate(poses):
        observations = _model_observations(body, pose, truth_shape, rng)
        start = np.clip(pose + np.r_[rng.normal(0, 0.02, 6), rng.normal(0, 0.05, body.n_dof - 6)],
                        body.lower, body.upper)
        frames.append(TrackedFrame(k, tracker.terms(observations, start, start_shape), start))
    names = {term.name for term in frames[0].terms}
    assert names == {'points', 'silhouette', 'coverage', 'inside', 'interpenetration'}
    config = RefineConfig(smooth_sigma_m=100.0, smooth_sigma_root_rad=100.0,
                          smooth_sigma_joint_rad=100.0, anchor_sigma_m=100.0,
                          anchor_sigma_rad=100.0, width_sigma=10.0, length_sigma=10.0,
                          max_iterations=60, cost_tol=1e-9)
    result = refine_sequence(body, frames, start_shape, config)
    truth_kp = body.keypoints_batch(poses, truth_shape)
    start_kp = body.keypoints_batch(np.array([f.pose for f in frames]), start_shape)
    error_mm = 1e3 * np.linalg.norm(body.keypoints_batch(result.poses, result.shape)
                                    - truth_kp, axis=2).mean()
    assert 1e3 * np.linalg.norm(start_kp - truth_kp, axis=2).mean() > 30.0
    assert error_mm < 2.0, result.message
    before = np.median(np.abs(start_shape - truth_shape))
    assert np.median(np.abs(result.shape - truth_shape)) < 0.1 * before
    problem = BatchProblem(body, frames, start_shape, config)
    at_truth = problem.prepare_linearize(problem.layout.pack(poses, truth_shape)).cost
    at_result = problem.prepare_linearize(problem.layout.pack(result.poses, result.shape)).cost
    assert at_truth <= 1.01 * at_result          # equal to the rays' grazing precision
    assert result.frame_costs_after.sum() < 1e-3 * result.frame_costs_before.sum()


def _tiny_problem(body, at_truth: bool):
    rng = np.random.default_rng(5)
    truth = _true_shape(body, rng)
    poses = _poses(body, 3, rng)
    frames = _frames(body, poses, truth, rng, 150)
    if not at_truth:
        frames = [TrackedFrame(f.index, f.terms, f.pose + rng.normal(0, 0.02, body.n_dof))
                  for f in frames]
    # Frame 2 follows a left-out frame: its smoothness σ grows by √2.
    frames[2] = TrackedFrame(3, frames[2].terms, frames[2].pose)
    config = RefineConfig(smooth_sigma_m=0.1, smooth_sigma_root_rad=0.3,
                          smooth_sigma_joint_rad=0.5)
    shape0 = truth if at_truth else truth * (1 + rng.normal(0, 0.02, body.n_shape))
    problem = BatchProblem(body, frames, shape0, config)
    problem.prepare_linearize(problem.x0)          # freeze the metric scales at the start
    return problem


def test_batch_gradient_matches_finite_differences(body):
    problem = _tiny_problem(body, at_truth=False)
    x = problem.x0
    lin = problem.linearize(x)
    rng = np.random.default_rng(0)
    layout = problem.layout
    # Pose entries of every frame, and shape entries.
    picks = list(rng.choice(layout.n_frames * layout.n_dof, 12, replace=False))
    picks += list(layout.n_frames * layout.n_dof + rng.choice(layout.n_shape, 6,
                                                              replace=False))
    h = 1e-6
    split = layout.n_frames * layout.n_dof
    for k in picks:
        step = np.zeros_like(x)
        step[k] = h
        if k < split:        # the pose part: of the cost with the metric scales held
            numeric = (problem.linearize(x + step).cost
                       - problem.linearize(x - step).cost) / (2 * h)
        else:                # the shape part: of the cost re-frozen at every state
            numeric = (problem.prepare_linearize(x + step).cost
                       - problem.prepare_linearize(x - step).cost) / (2 * h)
            problem.prepare_linearize(x)
        assert numeric == pytest.approx(lin.gradient[k], rel=2e-3, abs=2e-3), k
    assert problem.smooth_sigma[1, 0] == pytest.approx(np.sqrt(2.0) * problem.smooth_sigma[0, 0])


def test_batch_normal_matrix_is_the_hessian_at_a_zero_residual_solution(body):
    problem = _tiny_problem(body, at_truth=True)
    x = problem.x0
    normal = problem.linearize(x).normal
    dense = normal.to_dense()
    layout = problem.layout
    n, F = layout.n_dof, layout.n_frames
    # Columns of the Hessian by central differences of the batch gradient.
    rng = np.random.default_rng(1)
    columns = [0, 4, 15, n + 3, n + 27, 2 * n + 8, F * n + 2, F * n + 20]
    columns += list(rng.choice(layout.size, 4, replace=False))
    h = 1e-6
    scale = np.max(np.abs(dense))
    for k in columns:
        step = np.zeros_like(x)
        step[k] = h
        numeric = (problem.linearize(x + step).gradient
                   - problem.linearize(x - step).gradient) / (2 * h)
        np.testing.assert_allclose(numeric, dense[:, k], atol=2e-4 * scale, rtol=1e-3)
    # The structure: frames 0 and 2 are not neighbours, so their block is exactly zero.
    assert not np.any(dense[0:n, 2 * n:3 * n])
    assert np.any(dense[0:n, n:2 * n]) and np.any(dense[0:n, F * n:])


def test_shape_gradient_is_the_refrozen_costs_away_from_the_solution(body):
    # Every shape coefficient, off the known shape: residuals far from zero, where a shape
    # gradient that held the metric scales pointed the wrong way.
    problem = _tiny_problem(body, at_truth=True)
    x = problem.x0.copy()
    split = problem.layout.n_frames * problem.layout.n_dof
    x[split:] += np.random.default_rng(2).normal(0.0, 0.04, body.n_shape)
    analytic = problem.prepare_linearize(x).gradient[split:]
    h = 1e-6
    numeric = np.empty(body.n_shape)
    for c in range(body.n_shape):
        step = np.zeros_like(x)
        step[split + c] = h
        numeric[c] = (problem.prepare_linearize(x + step).cost
                      - problem.prepare_linearize(x - step).cost) / (2 * h)
    cosine = analytic @ numeric / np.linalg.norm(analytic) / np.linalg.norm(numeric)
    assert cosine > 0.999
    np.testing.assert_allclose(analytic, numeric, rtol=2e-3,
                               atol=2e-3 * np.max(np.abs(numeric)))


def _random_arrow(rng, frames=5, n=4, m=3):
    layout = BatchLayout(frames, n, m)
    rows = []
    for f in range(frames):                        # observations: own pose + shape
        jac = np.zeros((8, layout.size))
        jac[:, f * n:(f + 1) * n] = rng.normal(size=(8, n))
        jac[:, frames * n:] = rng.normal(size=(8, m))
        rows.append(jac)
    for f in range(frames - 1):                    # smoothness: neighbours
        jac = np.zeros((n, layout.size))
        jac[:, f * n:(f + 1) * n] = -np.eye(n) * rng.uniform(0.5, 2.0)
        jac[:, (f + 1) * n:(f + 2) * n] = np.eye(n) * rng.uniform(0.5, 2.0)
        rows.append(jac)
    jac = np.vstack(rows)
    dense = jac.T @ jac
    blocks = np.array([dense[f * n:(f + 1) * n, f * n:(f + 1) * n] for f in range(frames)])
    coupling = np.array([dense[(f + 1) * n:(f + 2) * n, f * n:(f + 1) * n]
                         for f in range(frames - 1)])
    border = np.array([dense[f * n:(f + 1) * n, frames * n:] for f in range(frames)])
    return ArrowNormalMatrix(blocks, coupling, border, dense[frames * n:, frames * n:]), dense


def test_schur_solve_equals_the_dense_solve():
    rng = np.random.default_rng(7)
    arrow, dense = _random_arrow(rng)
    np.testing.assert_allclose(arrow.to_dense(), dense, atol=1e-12)
    np.testing.assert_allclose(arrow.diagonal(), np.diagonal(dense))
    x = rng.normal(size=dense.shape[0])
    np.testing.assert_allclose(arrow.matvec(x), dense @ x, atol=1e-10)
    assert arrow.quadratic(x) == pytest.approx(x @ dense @ x)
    for damping in (0.0, 1e-3, 1.0):
        added = damping * np.diagonal(dense) + 1e-9
        rhs = rng.normal(size=dense.shape[0])
        expected = np.linalg.solve(dense + np.diag(added), rhs)
        np.testing.assert_allclose(arrow.solve(added, rhs), expected, rtol=1e-7, atol=1e-9)


def test_singular_blocks_fall_back_to_least_squares():
    rng = np.random.default_rng(8)
    arrow, dense = _random_arrow(rng, frames=3, n=4, m=2)
    arrow.pose_blocks[1] = 0.0                     # an unobserved frame, no damping
    arrow.coupling[:] = 0.0
    rhs = rng.normal(size=dense.shape[0])
    step = arrow.solve(np.zeros(dense.shape[0]), rhs)
    assert np.all(np.isfinite(step))


def test_layout_and_bad_input(body):
    layout = BatchLayout(2, body.n_dof, body.n_shape)
    poses = np.arange(2 * body.n_dof, dtype=float).reshape(2, -1)
    x = layout.pack(poses, np.ones(body.n_shape))
    back, shape = layout.unpack(x)
    np.testing.assert_array_equal(back, poses)
    np.testing.assert_array_equal(layout.frame_vector(x, 1), np.r_[poses[1], shape])
    with pytest.raises(FitError):
        refine_sequence(body, [], body.default_shape())


def test_the_widths_that_place_joints_are_held_like_the_lengths(body):
    skeleton = skeleton_coefficients(body)
    names = np.array(body.shape_names)
    assert all(skeleton[body.n_parts:])
    assert set(names[:body.n_parts][skeleton[:body.n_parts]]) == {
        'width.pelvis', 'width.torso', 'width.head'}
    problem = BatchProblem(body, [TrackedFrame(0, [], facing_pose(body))],
                           body.default_shape(), RefineConfig(width_sigma=0.3,
                                                              length_sigma=0.01))
    np.testing.assert_array_equal(problem.shape_sigma, np.where(skeleton, 0.01, 0.3))


def test_the_defaults_smooth_noisy_frames_toward_the_truth_and_hold_the_skeleton(body):
    # A slow, smooth motion seen through few noisy stereo points a frame (2 cm): each
    # frame's data alone scatter the pose and, over many frames, would re-fit the shared
    # skeleton to the noise. The defaults (a smoother's σ, the skeleton held near the
    # tracked one) must bring the keypoints closer to the truth than the track and than the
    # former defaults (the tracker's step σ 0.25 rad, lengths free to σ 0.05).
    rng = np.random.default_rng(3)
    shape = body.default_shape()
    base = facing_pose(body)
    direction = rng.normal(0.0, 1.0, body.n_dof - 6)
    truth = np.array([np.r_[base[:6] + [0.01 * k, 0, 0, 0, 0, 0],
                            np.clip(base[6:] + 0.25 * np.sin(0.15 * k) * direction,
                                    body.lower[6:], body.upper[6:])] for k in range(10)])
    frames = []
    for k, pose in enumerate(truth):
        points = skin_samples(body, pose, shape, 60, rng) + rng.normal(0.0, 0.02, (60, 3))
        jitter = np.r_[rng.normal(0, 0.01, 6), rng.normal(0, 0.08, body.n_dof - 6)]
        tracked = np.clip(pose + jitter, body.lower, body.upper)
        frames.append(TrackedFrame(k, [PointObservations(points, sigma=0.02)], tracked))
    former = RefineConfig(smooth_sigma_m=0.05, smooth_sigma_root_rad=0.15,
                          smooth_sigma_joint_rad=0.25, width_sigma=0.10, length_sigma=0.05)
    truth_kp = body.keypoints_batch(truth, shape)

    def error_mm(poses, fitted_shape):
        return 1e3 * np.linalg.norm(body.keypoints_batch(poses, fitted_shape) - truth_kp,
                                    axis=2).mean()

    track = error_mm(np.array([f.pose for f in frames]), shape)
    now = refine_sequence(body, frames, shape, RefineConfig())
    before = refine_sequence(body, frames, shape, former)
    skeleton = skeleton_coefficients(body)
    assert error_mm(now.poses, now.shape) < 0.8 * track
    assert error_mm(now.poses, now.shape) < 0.9 * error_mm(before.poses, before.shape)
    assert np.max(np.abs(now.shape - shape)[skeleton]) < 0.01


def test_the_batch_weights_the_outline_rays_by_outline_sigma_scale(body):
    pose = facing_pose(body)
    rng = np.random.default_rng(4)
    rays = _tangent_rays(body, pose, body.default_shape(), np.zeros(3), rng, 40)
    outline = SilhouetteObservations(rays, sigma=0.015)
    coverage = SilhouetteObservations(rays, sigma=0.02, name='coverage')
    frames = [TrackedFrame(0, [outline, coverage], pose)]
    problem = BatchProblem(body, frames, body.default_shape(),
                           RefineConfig(outline_sigma_scale=0.5))
    kept = {term.name: term for term in problem.frames[0].terms}
    assert kept['silhouette'].sigma == pytest.approx(0.0075)
    assert kept['coverage'].sigma == pytest.approx(0.02)
    assert RefineConfig().outline_sigma_scale < 1.0


def test_a_shape_centre_apart_from_the_start_is_what_the_pull_holds(body):
    rng = np.random.default_rng(11)
    truth = _true_shape(body, rng)
    frames = _frames(body, _poses(body, 2, rng), truth, rng, 300)
    start = truth * (1 + rng.normal(0, 0.03, body.n_shape))
    tight = RefineConfig(width_sigma=1e-4, length_sigma=1e-4, max_iterations=8)
    held = refine_sequence(body, frames, start, tight)
    centred = refine_sequence(body, frames, start, tight, shape_centre=truth)
    assert np.array_equal(centred.initial_shape, start)          # it starts at shape0
    assert np.max(np.abs(held.shape - start)) < 0.005            # pulled to the start
    assert np.max(np.abs(centred.shape - truth)) < 0.005         # pulled to the centre
    with pytest.raises(InputError, match='shape_centre'):
        BatchProblem(body, frames, start, tight, shape_centre=np.ones(3))
