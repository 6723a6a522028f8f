"""The tracker on rendered sequences (a body that is not the metaball model)."""

from dataclasses import replace

import numpy as np
import pytest

from bodyfit_ros.driver import DriverConfig, cloud_as_published
from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameObservations
from bodyfit_ros.fit.interpenetration import Interpenetration
from bodyfit_ros.fit.tracker import Tracker, TrackerConfig, TrackState
from bodyfit_ros.synth import MotionSegment, SequenceConfig
from bodyfit_ros.tools.synthetic_eval import track_rendered

STAND = SequenceConfig(motion=(MotionSegment('stand', 0.5),), fps=15, empty_frames=2)


@pytest.fixture(scope='module')
def clicked_run():
    return track_rendered(STAND, DriverConfig(), init='clicks')


def test_tracking_from_clicks_follows_the_rendered_person(clicked_run):
    result = clicked_run.evaluation
    assert result.coverage_pct == 100.0
    assert result.mpjpe_mm < 90.0, result.summary()
    assert result.pa_mpjpe_mm < 60.0, result.summary()
    assert result.limb_length_error_pct < 12.0, result.summary()
    assert clicked_run.states[0] == 'initialized'
    assert set(clicked_run.states[1:]) == {'tracking'}


def test_automatic_initialisation_finds_the_person():
    run = track_rendered(STAND, DriverConfig(), init='auto')
    assert run.evaluation.coverage_pct == 100.0
    assert run.evaluation.mpjpe_mm < 200.0, run.evaluation.summary()
    assert run.states[0] == 'initialized'


def _other_shape(body, shape):
    """``shape`` with the lengths 4 % longer and the widths 3 % slimmer."""
    held = np.array(shape, dtype=float)
    held[body.n_parts:] *= 1.04
    held[:body.n_parts] *= 0.97
    return held


@pytest.mark.parametrize('init', ['clicks', 'auto'])
def test_a_held_shape_reaches_the_tracker_through_the_driver_and_is_kept(clicked_run, body,
                                                                         init):
    held = _other_shape(body, clicked_run.shape)
    run = track_rendered(STAND, DriverConfig(), init=init, held_shape=held)
    assert np.array_equal(run.shape, held)          # not fitted anywhere, from the start on
    assert run.states[0] == 'initialized' and 'lost' not in run.states
    if init == 'clicks':
        # The clicks still place the first pose: the track follows the person.
        assert run.evaluation.mpjpe_mm < 90.0, run.evaluation.summary()


def test_hold_shape_checks_the_shape_and_outlives_a_reset(body):
    tracker = Tracker(body)
    assert tracker.held_shape is None
    with pytest.raises(InputError, match='held shape'):
        tracker.hold_shape(np.ones(3))
    with pytest.raises(InputError, match='held shape'):
        tracker.hold_shape(np.full(body.n_shape, np.nan))
    shape = _other_shape(body, body.default_shape())
    tracker.hold_shape(shape)
    shape[0] = 5.0                                   # the tracker keeps its own copy
    tracker.reset()
    assert np.array_equal(tracker.held_shape, _other_shape(body, body.default_shape()))
    tracker.hold_shape(None)
    assert tracker.held_shape is None


def test_silhouettes_keep_the_model_closer_than_points_alone(clicked_run):
    points_only = _with_tracker(use_silhouettes=False, use_coverage=False, use_inside=False)
    run = track_rendered(STAND, points_only, init='clicks')
    assert run.evaluation.pa_mpjpe_mm > clicked_run.evaluation.pa_mpjpe_mm


def test_frames_without_points_are_reported_and_tracking_resumes(body):
    tracker = Tracker(body)
    empty = FrameObservations(np.zeros((0, 3)))
    estimate = tracker.step(empty, 1)
    assert estimate.state is TrackState.NO_PERSON and not estimate.has_pose
    assert 'no person' in estimate.message
    pose = np.zeros(body.n_dof)
    pose[list(body.dof_names).index('root_tz')] = 2.8
    tracker.initialize(pose, body.default_shape())
    lost = tracker.step(empty, 2)
    assert lost.state is TrackState.LOST and lost.has_pose
    assert 'predicted, not fitted' in lost.message
    assert tracker.initialized


def test_stereo_points_weigh_less_where_the_pair_resolves_depth_worse(body):
    from dataclasses import replace

    from bodyfit_ros.fit.tracker import TrackerConfig
    from bodyfit_ros.vision.camera import StereoCameraModel
    from bodyfit_ros.vision.scenes import make_rig

    points = np.array([[0.0, 0.0, 2.0], [0.1, 0.2, 3.0], [0.0, 0.5, 4.0]])   # median 3 m
    tracker = Tracker(body, TrackerConfig(point_disparity_sigma_px=0.25))
    c = tracker.config
    sigmas = []
    for width in (320, 640):
        stereo = StereoCameraModel(*make_rig(width, width * 3 // 4, f_px=0.8 * width,
                                             baseline_m=0.12))
        frame = FrameObservations(points, stereo=stereo)
        depth_sigma = 3.0 ** 2 / (0.8 * width * 0.12) * c.point_disparity_sigma_px
        assert tracker.point_sigma(frame) == pytest.approx(np.hypot(c.point_sigma_m,
                                                                    depth_sigma))
        assert tracker.terms(frame)[0].sigma == tracker.point_sigma(frame)
        sigmas.append(tracker.point_sigma(frame))
    assert sigmas[0] > sigmas[1] > c.point_sigma_m
    assert tracker.point_sigma(FrameObservations(points)) == c.point_sigma_m
    assert Tracker(body).point_sigma(frame) == TrackerConfig().point_sigma_m  # off by default
    algebraic = Tracker(body, replace(TrackerConfig(), point_kind='algebraic'))
    assert algebraic.point_sigma(frame) == algebraic.config.point_sigma_m


RAISED = 2 + 3           # the frame of ARMS_JUMP where both arms are up by about 95 degrees
ARMS_JUMP = SequenceConfig(motion=(MotionSegment('arms', 1.5),), fps=15, empty_frames=2)


def _with_tracker(**changes) -> DriverConfig:
    """The driver with the colour silhouettes of an empty scene (2 frames), tracker changes.

    These tests are about the tracker, on the masks they were measured with (the default
    ``guided`` silhouettes follow the previous fit, which a one-frame arm jump outruns).
    """
    from dataclasses import replace

    base = DriverConfig()
    silhouettes = replace(base.silhouettes, method='background',
                          background=replace(base.silhouettes.background, learn_frames=2))
    tracking = replace(base.tracking, tracker=replace(base.tracking.tracker, **changes))
    return replace(base, silhouettes=silhouettes, tracking=tracking)


def _clicked_before_the_arms_jump(config: DriverConfig):
    """A driver started from clicks on ARMS_JUMP's first person frame, and the renderer."""
    from bodyfit_ros.driver import StereoFrameDriver
    from bodyfit_ros.model.default_body import default_body
    from bodyfit_ros.synth import StereoRenderer
    from bodyfit_ros.tools.synthetic_eval import simulated_clicks

    renderer = StereoRenderer(ARMS_JUMP)
    driver = StereoFrameDriver(default_body(), *renderer.calibration, config,
                               clicks=simulated_clicks(renderer, 2, 2.0, 0))
    for index in (0, 1, 2):
        frame = renderer.render_frame(index)
        state = driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns).state
    assert state == TrackState.INITIALIZED
    return driver, renderer


def test_an_arm_that_left_the_previous_basin_is_found_again():
    """Both arms jump from hanging to half raised in one frame: the re-starts help."""
    from bodyfit_ros.keypoints import KEYPOINT_INDEX

    wrists = [KEYPOINT_INDEX['l_wrist'], KEYPOINT_INDEX['r_wrist']]
    errors, costs = {}, {}
    for retry_cost in (0.0, 40.0):
        driver, renderer = _clicked_before_the_arms_jump(_with_tracker(
            arm_retry_cost=retry_cost))
        frame = renderer.render_frame(RAISED)
        estimate = driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns).estimate
        errors[retry_cost] = np.linalg.norm(estimate.keypoints[wrists]
                                            - frame.keypoints[wrists], axis=1)
        costs[retry_cost] = estimate.cost
    # Measured (320x240 stereo): stuck 0.81 / 0.82 m off (cost 2308); re-started 0.47 /
    # 0.21 m (cost 1797). One arm is found; the other comes back only part of the way
    # within this single frame (a 95 degree jump is 6.6 temporal sigmas).
    assert errors[0.0].min() > 0.5, errors          # stuck: both wrists far off
    assert costs[40.0] < 0.8 * costs[0.0], costs
    assert errors[40.0].min() < 0.3, errors         # one arm found again
    assert errors[40.0].mean() < 0.6 * errors[0.0].mean(), errors


def test_coarse_probes_rank_the_arm_starts_like_the_full_data():
    """The re-tries' probes fit a weighted subsample: it must pick a start as good as the best.

    After three steps several starts end within a fraction of a percent of each other on
    all the data (the arm is found from more than one), so the coarse pick must cost no
    more than 1 % above the best start's, not be the same start.
    """
    from bodyfit_ros.driver import organize_cloud
    from bodyfit_ros.fit.frame import build_frame_observations
    from bodyfit_ros.fit.tracker import ARM_HYPOTHESES, ARM_JOINTS

    driver, renderer = _clicked_before_the_arms_jump(_with_tracker())
    frame = renderer.render_frame(RAISED)
    left = driver.silhouettes['left'].mask(frame.left_raw)
    right = driver.silhouettes['right'].mask(frame.right_raw)
    cloud = organize_cloud(cloud_as_published(driver.stereo.process(
        driver.stereo_model, frame.left_raw, frame.right_raw)), driver.stereo_model)
    obs = build_frame_observations(driver.stereo_model, cloud, left, right,
                                   driver.config.tracking.frame)
    tracker = driver.tracker
    prediction = tracker._predict()
    terms = tracker.terms(obs, prediction, tracker.shape)
    coarse = tracker._coarse(terms)
    assert len(coarse[0]) == tracker.config.coarse_points < len(terms[0])
    index = [tracker._dof_index[name.format(side='l')] for name in ARM_JOINTS]
    costs = {}
    for name, data in (('full', terms), ('coarse', coarse)):
        costs[name] = []
        for angles in ARM_HYPOTHESES:
            start = prediction.copy()
            start[index] = angles
            probe = tracker._fit(data, np.clip(start, tracker.body.lower,
                                               tracker.body.upper),
                                 tracker.shape, prediction, False, max_iterations=3,
                                 loose=index)
            costs[name].append(probe.lm.cost)
    full, cheap = np.array(costs['full']), np.array(costs['coarse'])
    assert full[np.argmin(cheap)] <= 1.01 * full.min(), (full, cheap)
    assert full.max() > 1.05 * full.min(), full              # the starts do differ
    np.testing.assert_allclose(cheap, full, rtol=0.15)      # it estimates the full cost
    # Screening (one step from every start, the lowest retry_screen_keep go on) picks a
    # start as good, for fewer steps than probing every start whole.
    tracker.config = replace(tracker.config, retry_screen_iterations=1)
    c = tracker.config
    assert 0 < c.retry_screen_iterations < c.retry_probe_iterations
    assert c.retry_screen_keep < len(ARM_HYPOTHESES)
    starts = []
    for angles in ARM_HYPOTHESES:
        start = prediction.copy()
        start[index] = angles
        starts.append(np.clip(start, tracker.body.lower, tracker.body.upper))
    probes, steps = tracker._probe(coarse, starts, tracker.shape, prediction, False, index)
    assert len(probes) == len(starts)
    assert steps < len(starts) * c.retry_probe_iterations
    picked = min(probes, key=lambda r: r.lm.cost)
    again = tracker._fit(terms, picked.pose, tracker.shape, prediction, False,
                         max_iterations=1, loose=index)
    assert again.lm.cost <= 1.01 * full.min(), (again.lm.cost, full)


def test_a_re_try_whose_probe_returns_to_the_fits_basin_stops_there(body):
    from dataclasses import replace

    from fit_helpers import facing_pose, skin_samples

    from bodyfit_ros.fit.tracker import TrackerConfig

    rng = np.random.default_rng(3)
    truth, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    points = skin_samples(body, truth, shape, 1500, rng, visible_from=np.zeros(3))
    frame = FrameObservations(points + rng.normal(0, 0.005, points.shape))
    config = TrackerConfig(use_silhouettes=False, use_coverage=False, use_inside=False)
    tracker = Tracker(body, config)
    terms = tracker.terms(frame)
    fit = tracker._fit(terms, truth, shape, truth, False)
    elbow = list(body.dof_names).index('l_elbow')
    start = fit.pose.copy()
    start[elbow] += 0.3                    # the probe walks back to the fit's elbow
    kept, iterations = tracker._best_restart(terms, fit, [start], truth, False,
                                             checked=[elbow])
    assert kept is fit
    assert 0 < iterations <= config.retry_probe_iterations
    # A start already that close to the fit's own value is not probed at all.
    near = fit.pose.copy()
    near[elbow] += 0.5 * config.retry_same_basin_rad
    kept, none = tracker._best_restart(terms, fit, [near], truth, False, checked=[elbow])
    assert kept is fit and none == 0
    # Without the check the same probe goes on with all the data, for nothing new.
    always = Tracker(body, replace(config, retry_same_basin_rad=0.0))
    _, more = always._best_restart(terms, fit, [start], truth, False, checked=[elbow])
    assert more > iterations


def test_a_runtime_change_of_the_settings_changes_the_terms_the_tracker_uses(body):
    tracker = Tracker(body)
    pose = np.zeros(body.n_dof)
    pose[list(body.dof_names).index('root_tz')] = 2.8
    tracker.initialize(pose, body.default_shape())
    frame = FrameObservations(np.random.default_rng(0).normal([0, 0, 2.8], 0.2, (50, 3)))

    def interpenetration():
        found = [t for t in tracker.terms(frame) if isinstance(t, Interpenetration)]
        assert len(found) <= 1
        return found[0] if found else None

    assert interpenetration() is not None
    tracker.config = replace(tracker.config, use_interpenetration=False)   # as tracker_node
    assert interpenetration() is None
    tracker.reconfigure(TrackerConfig(interpenetration_sigma_m=0.05))
    assert interpenetration().sigma == 0.05
    assert tracker.config == TrackerConfig(interpenetration_sigma_m=0.05)
    assert tracker.initialized                       # the track goes on
    with pytest.raises(InputError, match='TrackerConfig'):
        tracker.reconfigure({'use_interpenetration': False})


def test_re_tries_stop_when_the_frames_time_budget_is_spent(body):
    from fit_helpers import facing_pose, skin_samples

    rng = np.random.default_rng(5)
    truth, shape = facing_pose(body, rng=rng, spread=0.1), body.default_shape()
    points = skin_samples(body, truth, shape, 800, rng, visible_from=np.zeros(3))
    frame = FrameObservations(points + rng.normal(0, 0.005, points.shape))
    config = TrackerConfig(use_silhouettes=False, use_coverage=False, use_inside=False,
                           retry_same_basin_rad=0.0)
    elbow = list(body.dof_names).index('l_elbow')
    results = {}
    for budget in (0.0, 1e-9):
        tracker = Tracker(body, replace(config, retry_budget_s=budget))
        terms = tracker.terms(frame)
        fit = tracker._fit(terms, truth, shape, truth, False)
        start = fit.pose.copy()
        start[elbow] += 0.5
        results[budget] = tracker._best_restart(terms, fit, [start], truth, False,
                                                checked=[elbow])[1]
    assert results[0.0] > 0           # without a budget the start is probed and continued
    assert results[1e-9] == 0         # the budget is spent: no re-try
    # Spent after the probe: the probe is not continued.
    tracker = Tracker(body, replace(config, retry_budget_s=1.0))
    calls = iter([False])
    tracker._over_budget = lambda: next(calls, True)
    terms = tracker.terms(frame)
    fit = tracker._fit(terms, truth, shape, truth, False)
    start = fit.pose.copy()
    start[elbow] += 0.5
    probed = tracker._best_restart(terms, fit, [start], truth, False, checked=[elbow])[1]
    assert 0 < probed <= config.retry_probe_iterations < results[0.0]


@pytest.mark.parametrize('until_explained, arms', [(True, 1), (False, 2)])
def test_arm_re_tries_stop_once_the_fit_explains_the_silhouettes(body, until_explained, arms):
    """After the left arm's re-try the fit passes the check: the right arm is not re-tried."""
    from types import SimpleNamespace

    config = TrackerConfig(arm_retry_cost=40.0, retry_until_explained=until_explained)
    tracker = Tracker(body, config)
    disagreement = iter([100.0, 10.0, 10.0])    # fails the check, then passes it
    tracker._silhouette_disagreement = lambda result: next(disagreement)
    tried = []

    def best_restart(terms, result, starts, prediction, free_shape, checked, loose):
        tried.append(tuple(checked))
        return result, 1                        # the same cost: no second left pass

    tracker._best_restart = best_restart
    fit = SimpleNamespace(pose=np.zeros(body.n_dof), lm=SimpleNamespace(cost=1.0))
    result, iterations = tracker._retry_arms([], fit, np.zeros(body.n_dof), False)
    assert result is fit and iterations == arms == len(tried)
    assert len(set(tried)) == arms              # distinct arms


@pytest.mark.parametrize('again, explained, passes', [
    ('unexplained', True, 2), ('unexplained', False, 3), ('always', True, 3)])
def test_the_first_arm_is_re_tried_again_only_while_unexplained(body, again, explained,
                                                                passes):
    """The right arm's re-try lowered the cost; the left goes again unless it explains all."""
    from types import SimpleNamespace

    config = TrackerConfig(arm_retry_cost=40.0, retry_first_arm_again=again)
    tracker = Tracker(body, config)
    after = 10.0 if explained else 100.0
    tracker._silhouette_disagreement = (
        lambda result: 100.0 if result.lm.cost >= 1.0 else after)
    tried = []

    def best_restart(terms, result, starts, prediction, free_shape, checked, loose):
        tried.append(tuple(checked))
        if len(tried) == 2:                     # the right arm's re-try wins
            result = SimpleNamespace(pose=result.pose, lm=SimpleNamespace(cost=0.5))
        return result, 1

    tracker._best_restart = best_restart
    fit = SimpleNamespace(pose=np.zeros(body.n_dof), lm=SimpleNamespace(cost=1.0))
    result, iterations = tracker._retry_arms([], fit, np.zeros(body.n_dof), False)
    assert result.lm.cost == 0.5 and iterations == passes == len(tried)
    assert tried[0] != tried[1] and (passes == 2 or tried[2] == tried[0])
