"""Incremental tracking: one weighted LM fit per frame (paper §2, DESIGN.md §6).

Each frame starts from the previous pose, or a constant-velocity prediction, and solves
the pose with the shape held, under a temporal-smoothness prior centred on the
prediction. A fit can stay in the basin of the previous pose when a limb moved fast, so
elbows and knees that folded suddenly are re-fitted from their previous value, and when
the silhouettes disagree with the fit each arm is re-started from canonical
configurations (the lower cost wins). The track starts from clicked key points
(:meth:`Tracker.start_from_keypoints`) or automatically, fitting the shape on that frame,
unless a shape is held (:meth:`Tracker.hold_shape`: e.g. a batch refinement's, for a
second tracking pass), which every start and frame then keeps. After the fit, the track's health
is judged from the fraction of stereo points the model explains and from how far the
model projects outside the silhouettes; a frame that fails both is *lost*, and the
tracker re-initialises on it automatically (the heading hypotheses of
:mod:`bodyfit_ros.fit.initialize`), keeping whichever fits better.
Every frame returns a :class:`FrameEstimate` with a :class:`TrackState` and a message.
"""

import enum
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameObservations, merge_rays
from bodyfit_ros.fit.initialize import click_sigmas, guess_placement, heading_hypotheses
from bodyfit_ros.fit.inside import InsideSilhouette, model_silhouette
from bodyfit_ros.fit.interpenetration import Interpenetration
from bodyfit_ros.fit.keypoint_fit import KeypointTargets, fit_to_keypoints
from bodyfit_ros.fit.lm import LMOptions
from bodyfit_ros.fit.losses import LOSSES
from bodyfit_ros.fit.observations import (
    POINT_RESIDUALS,
    PointObservations,
    SilhouetteObservations,
    even_subsample,
)
from bodyfit_ros.fit.problem import FitResult, GaussianPrior, fit_pose_and_shape
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.camera import StereoCameraModel

#: Hinge joints whose sudden folding is double-checked (:meth:`Tracker._unfold_hinges`).
HINGE_JOINTS = ('l_elbow', 'r_elbow', 'l_knee', 'r_knee')

#: Arm joints re-started by :meth:`Tracker._retry_arms` (``{side}`` = l or r).
ARM_JOINTS = ('{side}_p_shoulder', '{side}_r_shoulder', '{side}_y_shoulder', '{side}_elbow')
#: Canonical arm configurations tried there, radians in :data:`ARM_JOINTS` order (flexion,
#: abduction beyond the rest A-pose, twist, elbow): hanging, sideways, overhead, the two
#: waving postures (abducted, twisted either way, forearm bent up), forward, and the two
#: ways of folding the arm across the chest.
ARM_HYPOTHESES = ((0.0, 0.0, 0.0, 0.2), (0.0, 1.2, 0.0, 0.2), (0.0, 2.3, 0.0, 0.2),
                  (0.0, 1.2, 1.2, 1.5), (0.0, 1.2, -1.2, 1.5), (1.4, 0.0, 0.0, 0.2),
                  (1.4, -0.4, 1.0, 1.7), (1.4, -0.4, -1.0, 1.7))


#: The first fit on a clicked frame: its prior around the keypoint fit's pose (root: metres
#: and radians alike; joints: radians), and its LM iterations.
CLICKED_ROOT_SIGMA = 0.2
CLICKED_JOINT_SIGMA_RAD = 0.5
CLICKED_FIT_ITERATIONS = 30
#: Pull toward the standing body's shape while an automatic start settles (relative).
AUTO_INIT_SHAPE_SIGMA = 0.15
#: Coverage rays start in the silhouette eroded by this (half-width, pixels), away from
#: the model's projection dilated by this.
COVERAGE_INNER_ERODE_PX = 1
COVERAGE_COVERED_DILATE_PX = 2


def _square(half_width_px: int) -> np.ndarray:
    """A square structuring element of side ``2 * half_width_px + 1``."""
    return np.ones((2 * half_width_px + 1,) * 2, np.uint8)


class TrackState(enum.Enum):
    """The status of a frame: the same meaning live and offline, with or without silhouettes.

    Frames before the track can start are ``waiting``; frames whose data could not be used
    are ``skipped`` (the track is kept); every other frame was fitted (or found empty).
    """

    WAITING = 'waiting'                #: before the clicked pair, or learning the background
    SKIPPED = 'skipped'                #: the frame's data was unusable; the track is kept
    NO_PERSON = 'no_person'            #: not initialised yet, and no person in view
    INITIALIZED = 'initialized'        #: this frame started the track
    TRACKING = 'tracking'              #: fitted from the previous frame
    REINITIALIZED = 'reinitialized'    #: the track was lost and restarted on this frame
    LOST = 'lost'                      #: the fit is poor and re-initialisation failed


@dataclass(frozen=True)
class TrackerConfig:
    """Weights (eq. 10), priors and thresholds of the tracker.

    Each field is a :func:`~bodyfit_ros.settings.setting`: its description, unit and
    range are declared with it (below) and become the ``tracker.<field>`` parameters of
    tracker_node and ``config/bodyfit.yaml``; every value is checked on construction
    (:class:`~bodyfit_ros.errors.InputError`).

    Notes
    -----
    Why some defaults are what they are (the measurements are in BENCHMARKS.md, "Why
    the tracker's defaults are what they are"):

    - ``point_disparity_sigma_px`` (adds ``z**2 / (f B)`` times it, metres at depth z;
      :meth:`Tracker.point_sigma`) is off: it helps the demo but runs more arm re-starts
      at 320×240 and, at 0.05–0.1 px, keeps them from finding a jumped arm.
    - ``constant_velocity`` is off: it overshoots where limbs turn around.
    - ``arm_retry_cost``: a fast arm can leave the basin of the previous pose; each arm
      is then re-started from the configurations of :data:`ARM_HYPOTHESES`.
    - ``shape_frames`` is 0: the initialisation fits the shape; later updates from one
      frame's data inflated poorly seen parts (hands, feet).
    - The click σ follows what a click is: good in the image, poor in depth.
    - ``init_width_sigma`` / ``init_length_sigma``: the clicks fix the skeleton and say
      nothing about the widths; the surface data alone would lengthen parts to make up
      for the metaball shapes' mismatch with the person's.
    """

    point_kind: str = setting(
        'metric', "Residual of stereo points: metric pseudo-distance (metres) or the "
        "paper's algebraic field distance (bodyfit_ros.fit.observations).",
        choices=POINT_RESIDUALS)
    point_sigma_m: float = setting(
        0.03, 'A priori standard deviation of a stereo point (eq. 10; field units for '
        'algebraic points; point_disparity_sigma_px adds the depth resolution in '
        'quadrature).', unit='metres', min=1e-5, max=10.0)
    point_disparity_sigma_px: float = setting(
        0.0, "Disparity standard deviation of the stereo points, added to metric points' "
        'sigma as their depth error at the median depth (0 = off).', unit='pixels',
        min=0.0, max=100.0)
    point_loss: str = setting('cauchy', 'Robust loss of the stereo points.',
                              choices=tuple(LOSSES))
    point_loss_scale: float = setting(2.0, 'Scale of the robust loss.',
                                      unit='standard deviations', min=1e-3, max=1000.0)
    use_silhouettes: bool = setting(True, 'Outline rays must graze the skin (paper §2.3).')
    silhouette_sigma_m: float = setting(
        0.015, 'A priori standard deviation of an outline ray.', unit='metres', min=1e-5,
        max=10.0)
    use_coverage: bool = setting(
        True, 'Rays through the inside of the silhouettes must meet the skin.')
    coverage_sigma_m: float = setting(
        0.02, 'A priori standard deviation of a coverage ray.', unit='metres', min=1e-5,
        max=10.0)
    max_coverage_rays: int = setting(
        200, 'Coverage rays per camera, picked among the silhouette pixels the model (at '
        "the frame's start) does not cover.", min=0, max=1000000)
    use_inside: bool = setting(True, 'Model points must project inside the silhouettes.')
    inside_sigma_px: float = setting(
        3.0, 'A priori standard deviation of the inside term.', unit='pixels', min=1e-3,
        max=1000.0)
    use_interpenetration: bool = setting(
        True, 'Metaball centres of one part must stay out of other parts '
        '(bodyfit_ros.fit.interpenetration).')
    interpenetration_sigma_m: float = setting(
        0.01, 'A priori standard deviation of the interpenetration prior.', unit='metres',
        min=1e-5, max=10.0)
    motion_sigma_m: float = setting(
        0.05, 'Temporal smoothness: root translation sigma per frame, around the '
        'prediction.', unit='metres', min=1e-5, max=100.0)
    motion_sigma_rad: float = setting(
        0.15, 'Temporal smoothness: root rotation sigma per frame.', unit='radians',
        min=1e-5, max=100.0)
    joint_sigma_rad: float = setting(
        0.25, 'Temporal smoothness: joint angle sigma per frame.', unit='radians',
        min=1e-5, max=100.0)
    constant_velocity: bool = setting(
        False, 'Predict each frame with the last frame-to-frame change.')
    max_iterations: int = setting(10, 'LM iterations per frame.', min=1, max=10000)
    cost_tol: float = setting(
        3e-3, 'A fit ends when its rounds lower the cost by less than this fraction '
        '(stall_rounds).', min=0.0, max=1.0)
    hinge_jump_rad: float = setting(
        0.35, 'An elbow or knee that changed by more than this in one frame is re-fitted '
        'from its previous value (the lower cost wins).', unit='radians', min=0.0,
        max=10.0)
    arm_retry_cost: float = setting(
        40.0, 'Silhouette disagreement (coverage + inside cost) above which each arm is '
        're-started from canonical configurations (the lower cost wins); 0 = never.',
        min=0.0, max=1e9)
    retry_probe_iterations: int = setting(
        3, 'LM steps from every start of a re-try (hinges, arms) before the best goes on.',
        min=1, max=10000)
    retry_screen_iterations: int = setting(
        0, 'LM steps from every start of a re-try before the clearly worse starts are '
        'dropped (retry_screen_keep go on to retry_probe_iterations); 0 = no screening '
        '(the default: one step kept a worse start on a 640x480 sequence, +1.7 mm).',
        min=0, max=10000)
    retry_screen_keep: int = setting(
        3, 'Starts of a re-try (the lowest cost after retry_screen_iterations) that go on '
        'probing.', min=1, max=1000)
    retry_until_explained: bool = setting(
        False, 'Arm re-tries stop once the fit explains the silhouettes (their cost at most '
        'arm_retry_cost); off = both arms are always re-tried (the default: on cost 4.9 mm '
        'on a 320x240 sequence).')
    retry_first_arm_again: str = setting(
        'unexplained', 'The first arm is re-tried once more after the second arm\'s re-try '
        'lowered the cost: always, or only while the fit still leaves the silhouettes '
        'unexplained (their cost above arm_retry_cost).',
        choices=('always', 'unexplained'))
    retry_continued: int = setting(
        1, 'Re-try probes (the lowest first) that go on for the rest of max_iterations.',
        min=1, max=1000)
    retry_prior_scale: float = setting(
        3.0, "Widening of the re-started arm joints' temporal sigma (joint_sigma_rad) "
        'while probing.', min=1.0, max=1000.0)
    retry_same_basin_rad: float = setting(
        0.175, "A re-try's probe whose re-started joints came back within this of the "
        "fit's own values (largest difference) found the same minimum and does not go "
        'on; 0 = every probe goes on.', unit='radians', min=0.0, max=10.0)
    retry_budget_s: float = setting(
        0.0, 'Re-tries (folded hinges, arms) start, and their probes go on, only while '
        'the frame has taken less than this; 0 = no limit (the default: a budget makes '
        "the result depend on the machine's speed).", unit='seconds', min=0.0, max=3600.0)
    coarse_points: int = setting(
        1000, 'Stereo points (an even subsample, weighted to stand for all) in the probes '
        'of the re-tries; the continued fits use all the data.', min=1, max=10000000)
    coarse_rays: int = setting(
        300, 'Rays per silhouette term (an even subsample) in the probes of the re-tries.',
        min=1, max=10000000)
    iterations_per_round: int = setting(
        1, 'LM steps between re-freezing the metric scales (1 = every step; more is '
        'faster and less robust).', min=1, max=10000)
    stall_rounds: int = setting(
        2, 'Rounds in a row without a lower re-frozen cost that end a fit.', min=1,
        max=1000)
    ray_refine_steps: int = setting(
        3, "Newton steps of the search for each silhouette ray's closest point.", min=0,
        max=1000)
    shape_frames: int = setting(
        0, 'Frames after (re-)initialisation in which the shape is fitted too (pulled '
        'toward the previous shape by shape_sigma).', min=0, max=100000)
    shape_sigma: float = setting(
        0.05, 'Pull toward the previous shape while it is fitted (relative sigma).',
        min=1e-5, max=100.0)
    lost_inlier_ratio: float = setting(
        0.3, 'Track lost below this fraction of explained stereo points ...', min=0.0,
        max=1.0)
    lost_outside_px: float = setting(
        6.0, '... and with the model this far outside the silhouettes on average (with no '
        'silhouettes, on the inlier ratio alone).', unit='pixels', min=0.0, max=100000.0)
    min_points: int = setting(
        150, 'Fewer stereo points than this: no person in the frame.', min=1,
        max=10000000)
    click_sigma_px: float = setting(
        2.0, 'Sigma of a clicked key point in the image.', unit='pixels', min=1e-3,
        max=1000.0)
    click_disparity_sigma_px: float = setting(
        0.25, "Sigma of the stereo disparity a click's depth comes from.", unit='pixels',
        min=1e-3, max=100.0)
    click_anatomy_sigma_m: float = setting(
        0.02, 'Sigma of how far a clicked joint lies behind the skin.', unit='metres',
        min=1e-5, max=10.0)
    init_width_sigma: float = setting(
        0.03, 'Pull of the width coefficients fitted on the clicked frame toward the '
        'keypoint fit (relative sigma).', min=1e-5, max=100.0)
    init_length_sigma: float = setting(
        0.01, 'Pull of the length coefficients fitted on the clicked frame toward the '
        'keypoint fit (relative sigma).', min=1e-5, max=100.0)
    keep_clicks: bool = setting(
        True, 'Keep the clicked key points as observations in the first fit to the image '
        'data (off: they only give the starting pose and shape).')

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class FrameEstimate:
    """The tracker's answer for one frame.

    Attributes
    ----------
    stamp_ns : int
    state : TrackState
    pose : ndarray, shape (n_dof,) or None
    shape : ndarray, shape (n_shape,) or None
    keypoints : ndarray, shape (15, 3) or None
        In the fit's world frame (the point cloud's), metres.
    iterations : int
        LM iterations spent on this frame (all attempts).
    cost : float
    inlier_ratio : float
        Fraction of stereo points within ``point_loss_scale`` σ of the skin.
    outside_px : float
        Mean distance of the model's points outside the silhouettes, pixels.
    message : str
    """

    stamp_ns: int
    state: TrackState
    pose: np.ndarray | None = None
    shape: np.ndarray | None = None
    keypoints: np.ndarray | None = None
    iterations: int = 0
    cost: float = float('nan')
    inlier_ratio: float = 0.0
    outside_px: float = 0.0
    message: str = ''

    @property
    def has_pose(self) -> bool:
        """Whether this frame produced a body pose."""
        return self.pose is not None


@dataclass
class _Track:
    poses: list = field(default_factory=list)   # last two poses, newest last
    shape: np.ndarray | None = None
    frames_since_init: int = 0


class Tracker:
    """Frame-by-frame tracker of one person (not thread safe; one caller at a time).

    Parameters
    ----------
    body : BodyModel
    config : TrackerConfig
    """

    def __init__(self, body, config: TrackerConfig = TrackerConfig()):
        self.body = body
        self._track = _Track()
        self._dof_index = {name: k for k, name in enumerate(body.dof_names)}
        self._config: TrackerConfig | None = None
        self._frame_started = time.perf_counter()
        self._interpenetration = None
        self._held_shape: np.ndarray | None = None
        self.reconfigure(config)

    @property
    def config(self) -> TrackerConfig:
        """The settings in use; assigning one is :meth:`reconfigure`."""
        return self._config

    @config.setter
    def config(self, config: TrackerConfig) -> None:
        self.reconfigure(config)

    def reconfigure(self, config: TrackerConfig) -> None:
        """Use other settings from the next frame on; the track (pose, shape) goes on.

        Everything built from the settings is rebuilt: today the interpenetration term
        (``use_interpenetration``, ``interpenetration_sigma_m``); every other setting is
        read from :attr:`config` where it is used.

        Raises
        ------
        InputError
            ``config`` is not a TrackerConfig.
        """
        if not isinstance(config, TrackerConfig):
            raise InputError(f'config must be a TrackerConfig, got {type(config).__name__}')
        old, self._config = self._config, config
        if not config.use_interpenetration:
            self._interpenetration = None
        elif (self._interpenetration is None or old is None
              or old.interpenetration_sigma_m != config.interpenetration_sigma_m):
            self._interpenetration = Interpenetration.for_body(
                self.body, config.interpenetration_sigma_m)

    @property
    def initialized(self) -> bool:
        """Whether a track is running."""
        return bool(self._track.poses)

    @property
    def shape(self) -> np.ndarray | None:
        """The current shape estimate."""
        return self._track.shape

    def prediction(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The pose the next frame starts from and the current shape (None: no track)."""
        if not self.initialized:
            return None
        return self._predict(), self._track.shape.copy()

    @property
    def held_shape(self) -> np.ndarray | None:
        """The shape every start and frame keeps (None: fitted on the first frame)."""
        return None if self._held_shape is None else self._held_shape.copy()

    def hold_shape(self, shape: np.ndarray | None) -> None:
        """Hold the shape at ``shape`` from the next start on (None: fit it again).

        A held shape is not fitted anywhere: the start from clicked key points
        (:meth:`start_from_keypoints`) fits the pose alone, as does an automatic start
        or re-initialisation, and ``shape_frames`` is ignored. It outlives
        :meth:`reset` (it is the person's, not the track's). A running track keeps its
        shape until it starts again.

        Parameters
        ----------
        shape : ndarray, shape (n_shape,) or None
            Widths, then lengths (1.0 = default body), e.g. a batch refinement's
            (:attr:`bodyfit_ros.fit.refine.RefineResult.shape`).

        Raises
        ------
        InputError
            ``shape`` has the wrong size, or a coefficient that is not finite and > 0.
        """
        if shape is None:
            self._held_shape = None
            return
        self._held_shape = self.body.check_shape(shape, 'held shape').copy()

    def reset(self) -> None:
        """Forget the track (the next frame initialises automatically; a held shape stays)."""
        self._track = _Track()

    def initialize(self, pose: np.ndarray, shape: np.ndarray) -> None:
        """Start the track from a known pose and shape (e.g. from clicks)."""
        self._track = _Track([self.body.check_pose(pose).copy()],
                             self.body.check_shape(shape).copy())

    def start_from_keypoints(self, frame: FrameObservations, targets: dict, stamp_ns: int,
                             stereo: StereoCameraModel) -> FrameEstimate:
        """Start the track on a frame from clicked 3-D key points (DESIGN.md §5).

        The targets give a pose and a first shape (:func:`fit_to_keypoints`); then pose and
        shape are fitted to the frame's data, with the targets kept as observations
        (``keep_clicks``) under a weak pull toward the keypoint fit. With a held shape
        (:meth:`hold_shape`) both fits are of the pose alone, at that shape.

        Parameters
        ----------
        frame : FrameObservations
        targets : dict of str to ndarray, shape (3,)
            Keypoint positions in the fit's world frame, metres (e.g.
            :func:`bodyfit_ros.fit.initialize.click_targets`).
        stamp_ns : int
        stereo : StereoCameraModel
            The pair the key points were clicked in (their σ, :func:`click_sigmas`).

        Returns
        -------
        FrameEstimate
            State ``INITIALIZED``.
        """
        c = self.config
        across, along = click_sigmas(targets, stereo.f_px, stereo.baseline_m,
                                     c.click_sigma_px, c.click_disparity_sigma_px,
                                     c.click_anatomy_sigma_m)
        held = self._held_shape
        pose, shape, _ = fit_to_keypoints(self.body, targets, sigma_m=across,
                                          depth_sigma_m=along, shape0=held,
                                          free_shape=held is None)
        terms = self.terms(frame, pose, shape)
        if c.keep_clicks:
            terms.append(KeypointTargets.from_targets(targets, across, along))
        shape_prior = None
        if held is None:
            shape_prior = GaussianPrior(
                shape, np.r_[np.full(self.body.n_parts, c.init_width_sigma),
                             np.full(self.body.n_parts, c.init_length_sigma)], name='shape')
        result = fit_pose_and_shape(
            self.body, terms, pose, shape, free_shape=held is None,
            pose_prior=GaussianPrior(pose, np.r_[np.full(6, CLICKED_ROOT_SIGMA),
                                                 np.full(pose.size - 6, CLICKED_JOINT_SIGMA_RAD)]),
            shape_prior=shape_prior,
            options=LMOptions(max_iterations=CLICKED_FIT_ITERATIONS))
        return self._accept(stamp_ns, result, result.lm.iterations, TrackState.INITIALIZED,
                            f'initialised from {len(targets)} key points')

    # ---------------------------------------------------------------- observations
    def terms(self, frame: FrameObservations, pose=None, shape=None) -> list:
        """The observation types of a frame under this configuration.

        ``pose`` and ``shape`` (the frame's starting state) select the coverage rays
        among the silhouette pixels the model does not cover; without them they are
        spread evenly over the silhouettes.
        """
        c = self.config
        terms = [PointObservations(frame.points, sigma=self.point_sigma(frame), kind=c.point_kind,
                                   loss=c.point_loss, loss_scale=c.point_loss_scale)]
        if c.use_silhouettes and frame.rays:
            rays = merge_rays(frame.rays)
            if len(rays):
                terms.append(SilhouetteObservations(rays, sigma=c.silhouette_sigma_m,
                                                    kind=c.point_kind,
                                                    refine_steps=c.ray_refine_steps))
        if c.use_coverage and frame.views:
            rays = merge_rays(tuple(self._coverage_rays(view, pose, shape)
                                    for view in frame.views))
            if len(rays):
                terms.append(SilhouetteObservations(rays, sigma=c.coverage_sigma_m,
                                                    kind=c.point_kind, loss='huber',
                                                    refine_steps=c.ray_refine_steps,
                                                    must_hit=True, name='coverage'))
        if c.use_inside and frame.views:
            terms.append(InsideSilhouette(frame.views, sigma=c.inside_sigma_px))
        if self._interpenetration is not None:
            terms.append(self._interpenetration)
        return terms

    def point_sigma(self, frame: FrameObservations) -> float:
        """A priori σ of the frame's stereo points (eq. 10), metres for ``'metric'``.

        ``point_sigma_m`` and, with the frame's stereo pair known, the depth error of a
        ``point_disparity_sigma_px`` disparity error at the points' median depth z,
        ``z**2 / (f B) * point_disparity_sigma_px``, added in quadrature.
        """
        c = self.config
        if c.point_kind != 'metric' or frame.stereo is None or not len(frame.points):
            return c.point_sigma_m
        depth = float(np.median(frame.points[:, 2]))
        resolution = depth ** 2 / (frame.stereo.f_px * frame.stereo.baseline_m)
        return float(np.hypot(c.point_sigma_m, resolution * c.point_disparity_sigma_px))

    def _coverage_rays(self, view, pose, shape):
        """Rays through silhouette pixels the model at ``pose`` leaves uncovered."""
        inner = cv2.erode(view.mask.astype(np.uint8), _square(COVERAGE_INNER_ERODE_PX)) > 0
        if view.doubtful is not None:
            inner &= ~view.doubtful
        if pose is not None:
            covered = model_silhouette(self.body, pose, shape, view.P, view.mask.shape)
            covered = cv2.dilate(covered.astype(np.uint8),
                                 _square(COVERAGE_COVERED_DILATE_PX)) > 0
            inner &= ~covered
        rows, cols = np.nonzero(inner)
        pick = even_subsample(len(rows), self.config.max_coverage_rays)
        return view.rays(np.column_stack([cols[pick], rows[pick]]).astype(float))

    def _motion_prior(self, mean: np.ndarray, loose=()) -> GaussianPrior:
        c = self.config
        sigma = np.full(self.body.n_dof, c.joint_sigma_rad)
        sigma[:3] = c.motion_sigma_m
        sigma[3:6] = c.motion_sigma_rad
        sigma[list(loose)] *= c.retry_prior_scale
        return GaussianPrior(mean, sigma, name='motion')

    def _fit(self, terms, pose0, shape, prior_mean, free_shape,
             max_iterations: int | None = None, loose=()) -> FitResult:
        c = self.config
        shape_prior = (GaussianPrior(shape, c.shape_sigma, name='shape')
                       if free_shape else None)
        iterations = c.max_iterations if max_iterations is None else max_iterations
        return fit_pose_and_shape(self.body, terms, pose0, shape, free_shape=free_shape,
                                  pose_prior=self._motion_prior(prior_mean, loose),
                                  shape_prior=shape_prior,
                                  options=LMOptions(max_iterations=iterations,
                                                    cost_tol=c.cost_tol),
                                  iterations_per_round=c.iterations_per_round,
                                  stall_rounds=c.stall_rounds)

    def _best_restart(self, terms, result: FitResult, starts, prediction, free_shape,
                      checked, loose=()):
        """The better of ``result`` and a fit from the most promising of ``starts``.

        Every start is probed on the coarse subsample of the data (:meth:`_coarse`: a
        probe only ranks), the temporal prior of the re-started DoF ``loose`` widened by
        ``retry_prior_scale`` (their previous values are what is in doubt): first
        ``retry_screen_iterations`` LM steps from every start, then only the lowest
        ``retry_screen_keep`` go on to ``retry_probe_iterations`` (:meth:`_probe`). Only
        the lowest ``retry_continued`` probes go on for the rest of ``max_iterations``,
        so a re-try costs a few steps per start, and not those whose re-started DoF
        ``checked`` came back within ``retry_same_basin_rad`` of ``result``'s (the same
        minimum). A start whose ``checked`` DoF already lie that close to ``result``'s
        is not probed at all (the frame's fit started there). The winner is chosen by
        the frame's own cost (the widened prior's share put back).
        """
        c = self.config
        checked = list(checked)
        starts = [np.clip(start, self.body.lower, self.body.upper) for start in starts]
        starts = [start for start in starts
                  if np.max(np.abs(start[checked] - result.pose[checked]))
                  >= c.retry_same_basin_rad]
        probes, iterations = self._probe(self._coarse(terms), starts, result.shape,
                                         prediction, free_shape, loose)
        for probe in sorted(probes, key=lambda r: r.lm.cost)[:c.retry_continued]:
            if np.max(np.abs(probe.pose[checked] - result.pose[checked])) \
                    < c.retry_same_basin_rad:
                continue                   # back in the fit's own basin: nothing new
            if self._over_budget():
                break
            final = self._fit(terms, probe.pose, result.shape, prediction, free_shape,
                              max_iterations=max(c.max_iterations - c.retry_probe_iterations,
                                                 1), loose=loose)
            iterations += final.lm.iterations
            final = self._with_frame_cost(final, prediction, loose)
            if final.lm.cost < result.lm.cost:
                result = final
        return result, iterations

    def _probe(self, coarse, starts, shape, prediction, free_shape, loose):
        """Probe fits of ``starts`` on the ``coarse`` terms; returns them and their steps.

        With ``retry_screen_iterations`` below ``retry_probe_iterations`` and more starts
        than ``retry_screen_keep``, every start first takes the screening steps and only
        the lowest ``retry_screen_keep`` go on from where they got to; the others are
        returned as screened (their higher cost ranks them last).
        """
        c = self.config
        iterations = 0
        screen = c.retry_screen_iterations
        screening = 0 < screen < c.retry_probe_iterations and len(starts) > c.retry_screen_keep
        probes = []
        for start in starts:
            if self._over_budget():
                break
            probe = self._fit(coarse, start, shape, prediction, free_shape,
                              max_iterations=screen if screening else c.retry_probe_iterations,
                              loose=loose)
            iterations += probe.lm.iterations
            probes.append(probe)
        if not screening:
            return probes, iterations
        probes.sort(key=lambda r: r.lm.cost)
        for k, probe in enumerate(probes[:c.retry_screen_keep]):
            if self._over_budget():
                break
            probes[k] = self._fit(coarse, probe.pose, shape, prediction, free_shape,
                                  max_iterations=c.retry_probe_iterations - screen,
                                  loose=loose)
            iterations += probes[k].lm.iterations
        return probes, iterations

    def _over_budget(self) -> bool:
        """Whether this frame has used up ``retry_budget_s`` (re-tries then stop)."""
        budget = self.config.retry_budget_s
        return budget > 0 and time.perf_counter() - self._frame_started > budget

    def _coarse(self, terms) -> list:
        """``terms`` with the stereo points and rays evenly subsampled (``coarse_*``)."""
        c = self.config
        return [term.subsample(c.coarse_points if isinstance(term, PointObservations)
                               else c.coarse_rays) for term in terms]

    def _with_frame_cost(self, fit: FitResult, prediction, loose) -> FitResult:
        """``fit`` with its cost under the frame's own temporal prior.

        Exact: the data terms are the same, only the Gaussian prior of the ``loose`` DoF
        changes.
        """
        if not len(loose):
            return fit
        loose = list(loose)
        wide = self._motion_prior(prediction, loose).sigma[loose]
        narrow = self._motion_prior(prediction).sigma[loose]
        d2 = (fit.pose[loose] - prediction[loose]) ** 2
        extra = 0.5 * float(np.sum(d2 * (1.0 / narrow ** 2 - 1.0 / wide ** 2)))
        return replace(fit, lm=replace(fit.lm, cost=fit.lm.cost + extra))

    def _quality(self, result: FitResult) -> tuple[float, float]:
        points = result.stats.get('points')
        inlier = points.inlier_ratio if points else 0.0
        inside = result.stats.get('inside')
        outside = float('nan')
        if inside is not None:
            # An rms distance outside the silhouettes, pixels, from the term's robust cost.
            outside = float(np.sqrt(2.0 * inside.cost / max(inside.count, 1))
                            * self.config.inside_sigma_px)
        return inlier, outside

    def _is_lost(self, inlier: float, outside: float) -> bool:
        c = self.config
        bad_points = inlier < c.lost_inlier_ratio
        if np.isnan(outside):
            return bad_points
        return bad_points or outside > c.lost_outside_px

    def _initialize_on(self, frame, terms):
        """Best of the heading hypotheses, fitted with the shape free (unless held)."""
        guess = guess_placement(frame.points, self.config.min_points)
        if guess is None:
            return None, 0
        held = self._held_shape
        best, iterations = None, 0
        for pose0, shape0 in heading_hypotheses(self.body, guess, shape=held):
            result = self._fit(terms, pose0, shape0, pose0, free_shape=False)
            iterations += result.lm.iterations
            if best is None or result.lm.cost < best.lm.cost:
                best = result
        # Settle the shape (or, held, the pose) on the winner.
        refined = fit_pose_and_shape(
            self.body, terms, best.pose, best.shape, free_shape=held is None,
            pose_prior=self._motion_prior(best.pose),
            shape_prior=(GaussianPrior(best.shape, AUTO_INIT_SHAPE_SIGMA, name='shape')
                         if held is None else None),
            options=LMOptions(max_iterations=2 * self.config.max_iterations))
        return refined, iterations + refined.lm.iterations

    # ---------------------------------------------------------------- the frame loop
    def step(self, frame: FrameObservations, stamp_ns: int) -> FrameEstimate:
        """Track one frame.

        Parameters
        ----------
        frame : FrameObservations
        stamp_ns : int
            The frame's stamp (returned in the estimate).

        Returns
        -------
        FrameEstimate
        """
        c = self.config
        track = self._track
        self._frame_started = time.perf_counter()
        if len(frame.points) < c.min_points:
            if not self.initialized:
                return FrameEstimate(stamp_ns, TrackState.NO_PERSON,
                                     message=f'{len(frame.points)} stereo points (need '
                                     f'{c.min_points}): no person')
            return self._coast(stamp_ns, f'only {len(frame.points)} stereo points: '
                               'pose predicted, not fitted')
        if not self.initialized:
            terms = self.terms(frame)
            result, iterations = self._initialize_on(frame, terms)
            if result is None:
                return FrameEstimate(stamp_ns, TrackState.NO_PERSON, message='no person')
            return self._accept(stamp_ns, result, iterations, TrackState.INITIALIZED,
                                'initialised automatically')

        prediction = self._predict()
        terms = self.terms(frame, prediction, track.shape)
        free_shape = self._held_shape is None and track.frames_since_init < c.shape_frames
        result = self._fit(terms, prediction, track.shape, prediction, free_shape)
        iterations = result.lm.iterations
        result, more = self._unfold_hinges(terms, result, track.poses[-1], prediction,
                                           free_shape)
        iterations += more
        result, more = self._retry_arms(terms, result, prediction, free_shape)
        iterations += more
        inlier, outside = self._quality(result)
        if not self._is_lost(inlier, outside):
            return self._accept(stamp_ns, result, iterations, TrackState.TRACKING,
                                result.lm.message)
        retry, more = self._initialize_on(frame, terms)
        iterations += more
        if retry is not None and retry.lm.cost < result.lm.cost \
                and not self._is_lost(*self._quality(retry)):
            return self._accept(stamp_ns, retry, iterations, TrackState.REINITIALIZED,
                                f'track lost (inliers {inlier:.0%}, outside '
                                f'{outside:.1f} px); re-initialised')
        estimate = self._accept(stamp_ns, result, iterations, TrackState.LOST,
                                f'track lost: inliers {inlier:.0%}, outside {outside:.1f} px')
        return estimate

    def _unfold_hinges(self, terms, result: FitResult, previous, prediction,
                       free_shape):
        """Second opinions on elbows and knees that bent a lot in one frame.

        A limb moving fast can be "explained" by folding its hinge (the forearm laid back
        along the upper arm still touches the arm's points): a local minimum. When a hinge
        changed by more than ``hinge_jump_rad``, the fit is restarted with that hinge at
        its previous value, and the lower cost wins.
        """
        c = self.config
        iterations = 0
        for name in HINGE_JOINTS:
            if name not in self._dof_index:
                continue
            k = self._dof_index[name]
            if abs(result.pose[k] - previous[k]) <= c.hinge_jump_rad:
                continue
            start = result.pose.copy()
            start[k] = previous[k]
            result, more = self._best_restart(terms, result, [start], prediction,
                                              free_shape, checked=[k])
            iterations += more
        return result, iterations

    def _silhouette_disagreement(self, result: FitResult) -> float:
        """Cost of the coverage and inside terms: silhouette the fit leaves unexplained."""
        return float(sum(result.stats[name].cost for name in ('coverage', 'inside')
                         if name in result.stats))

    def _retry_arms(self, terms, result: FitResult, prediction, free_shape):
        """Re-start each arm from canonical configurations when the silhouettes disagree.

        The left arm, then the right, then the left once more if the cost went down (with
        ``retry_first_arm_again`` ``'unexplained'``: and the fit still fails the check that
        started the re-tries, its disagreement above ``arm_retry_cost``); with
        ``retry_until_explained`` no further arm is re-tried once the fit passes that
        check.

        Returns the best fit (lowest cost) and the LM iterations spent.
        """
        c = self.config
        iterations = 0
        if c.arm_retry_cost <= 0 or self._silhouette_disagreement(result) <= c.arm_retry_cost:
            return result, iterations
        # The first arm is re-tried once more after the second: while one arm is wrong, the
        # other's best start may be one that explains the wrong arm's data.
        first_cost = result.lm.cost
        for attempt, side in enumerate(('l', 'r', 'l')):
            if attempt == 2 and result.lm.cost >= first_cost:
                break                      # the second pass only when something changed
            if attempt == 2 and c.retry_first_arm_again == 'unexplained' \
                    and self._silhouette_disagreement(result) <= c.arm_retry_cost:
                break                      # both arms explain the silhouettes now
            if attempt and c.retry_until_explained \
                    and self._silhouette_disagreement(result) <= c.arm_retry_cost:
                break                      # the re-tried arm explains the silhouettes now
            names = [n.format(side=side) for n in ARM_JOINTS]
            if not all(n in self._dof_index for n in names):
                continue
            index = [self._dof_index[n] for n in names]
            starts = []
            for angles in ARM_HYPOTHESES:
                start = result.pose.copy()
                start[index] = angles
                starts.append(start)
            result, more = self._best_restart(terms, result, starts, prediction,
                                              free_shape, checked=index, loose=index)
            iterations += more
        return result, iterations

    def _predict(self) -> np.ndarray:
        poses = self._track.poses
        if self.config.constant_velocity and len(poses) == 2:
            prediction = 2 * poses[1] - poses[0]
        else:
            prediction = poses[-1].copy()
        return np.clip(prediction, self.body.lower, self.body.upper)

    def _accept(self, stamp_ns, result: FitResult, iterations: int, state: TrackState,
                message: str) -> FrameEstimate:
        track = self._track
        if state in (TrackState.INITIALIZED, TrackState.REINITIALIZED):
            track.poses = [result.pose.copy()]
            track.frames_since_init = 0
        else:
            track.poses = (track.poses + [result.pose.copy()])[-2:]
            track.frames_since_init += 1
        track.shape = result.shape.copy()
        inlier, outside = self._quality(result)
        keypoints = self.body.keypoints(result.pose, result.shape).positions
        return FrameEstimate(stamp_ns, state, result.pose.copy(), result.shape.copy(),
                             keypoints, iterations, float(result.lm.cost), inlier,
                             0.0 if np.isnan(outside) else outside, message)

    def _coast(self, stamp_ns: int, message: str) -> FrameEstimate:
        prediction = self._predict()
        self._track.poses = (self._track.poses + [prediction])[-2:]
        keypoints = self.body.keypoints(prediction, self._track.shape).positions
        return FrameEstimate(stamp_ns, TrackState.LOST, prediction, self._track.shape.copy(),
                             keypoints, 0, message=message)
