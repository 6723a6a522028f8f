"""Incremental tracking: one weighted LM fit per frame (paper §2, DESIGN.md §6).

Each frame starts from the previous pose, or a constant-velocity prediction, and solves
the pose with the shape held, under a temporal-smoothness prior centred on the
prediction. A fit can stay in the basin of the previous pose when a limb moved fast, so
elbows and knees that folded suddenly are re-fitted from their previous value, and when
the silhouettes disagree with the fit each arm is re-started from canonical
configurations (the lower cost wins). The track starts from clicked key points
(:meth:`Tracker.start_from_keypoints`) or automatically. After the fit, the track's health
is judged from the fraction of stereo points the model explains and from how far the
model projects outside the silhouettes; a frame that fails both is *lost*, and the
tracker re-initialises on it automatically (the heading hypotheses of
:mod:`bodyfit_ros.fit.initialize`), keeping whichever fits better.
Every frame returns a :class:`FrameEstimate` with a :class:`TrackState` and a message.
"""

import enum
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from bodyfit_ros.fit.frame import FrameObservations, merge_rays
from bodyfit_ros.fit.initialize import click_sigmas, guess_placement, heading_hypotheses
from bodyfit_ros.fit.inside import InsideSilhouette, model_silhouette
from bodyfit_ros.fit.interpenetration import Interpenetration
from bodyfit_ros.fit.keypoint_fit import KeypointTargets, fit_to_keypoints
from bodyfit_ros.fit.lm import LMOptions
from bodyfit_ros.fit.observations import (
    PointObservations,
    SilhouetteObservations,
    even_subsample,
)
from bodyfit_ros.fit.problem import FitResult, GaussianPrior, fit_pose_and_shape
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


class TrackState(enum.Enum):
    """Health of the track after a frame."""

    NO_PERSON = 'no_person'            #: not initialised yet, and no person in view
    INITIALIZED = 'initialized'        #: this frame started the track
    TRACKING = 'tracking'              #: fitted from the previous frame
    REINITIALIZED = 'reinitialized'    #: the track was lost and restarted on this frame
    LOST = 'lost'                      #: the fit is poor and re-initialisation failed


@dataclass(frozen=True)
class TrackerConfig:
    """Weights (eq. 10), priors and thresholds of the tracker.

    Attributes
    ----------
    point_kind : str
        Residual of stereo points: ``'metric'`` or ``'algebraic'``
        (:mod:`bodyfit_ros.fit.observations`).
    point_sigma_m, point_loss, point_loss_scale
        A priori σ of stereo points (metres; field units for ``'algebraic'``) and their
        robust loss. For ``'metric'`` points of a known stereo pair, the pair's depth
        resolution at the person can be added in quadrature (``point_disparity_sigma_px``).
    point_disparity_sigma_px : float
        Disparity σ of the stereo points, pixels (0 = off, the default): at depth z it
        adds ``z**2 / (f B)`` times this in metres (:meth:`Tracker.point_sigma`), so that
        the points weigh less where stereo sees less (at 2.7 m and 0.25 px, 3.0 cm at
        640×480 and 6.1 cm at 320×240). Measured with two click-noise draws (commit
        ``143d629``): off, 640×480 28.5 / 27.8 mm, 320×240 53.7 / 55.1 mm, the demo bag
        46.7 mm; 0.1 px 27.9 / 27.9, 55.6 / 52.1 and 42.9 mm; 0.25 px 28.4 / 27.9,
        61.4 / 53.2 and 41.1 mm. It helps the demo, but at 320×240 it runs more arm
        re-starts (replayed frames: mean fit 381 ms off, 458 ms at 0.25 px) and at 0.05–0.1
        px the arm re-starts of the tests stop finding a jumped arm, so it is left off.
    use_silhouettes : bool
        Outline rays must graze the skin (paper §2.3).
    silhouette_sigma_m : float
    use_coverage : bool
        Rays through the inside of the silhouettes must meet the skin.
    coverage_sigma_m : float
    max_coverage_rays : int
        Per camera, picked among the silhouette pixels the model (at the frame's start)
        does not cover, so that they pull parts toward what is unexplained.
    use_inside : bool
        Model points must project inside the silhouettes.
    inside_sigma_px : float
    use_interpenetration : bool
        Metaball centres of one part must stay out of other parts
        (:mod:`bodyfit_ros.fit.interpenetration`).
    interpenetration_sigma_m : float
    motion_sigma_m, motion_sigma_rad, joint_sigma_rad : float
        Temporal smoothness: σ of the root translation (m), root rotation (rad) and the
        joints (rad) around the prediction, per frame.
    constant_velocity : bool
        Predict with the last frame-to-frame change (off by default: on the synthetic
        sequences it overshoots where limbs turn around, and the fit then loses them).
    max_iterations : int
        LM iterations per frame.
    cost_tol : float
        A fit ends when its rounds lower the cost by less than this fraction
        (``stall_rounds``, :meth:`FitProblem.solve`).
    hinge_jump_rad : float
        An elbow or knee that changed by more than this in one frame is re-fitted from
        its previous value (the lower cost wins).
    arm_retry_cost : float
        When the silhouette terms that see a missed limb (coverage rays and the inside
        term) cost more than this after a frame's fit, each arm is re-started from the
        canonical configurations of :data:`ARM_HYPOTHESES` (the lower cost wins): a fast
        arm can leave the basin of the previous pose. 0 = never.
    retry_probe_iterations, retry_continued : int
        Re-tries (hinges, arms) first run this many LM steps from every start; the best
        ``retry_continued`` go on for the rest of ``max_iterations``, and the lower cost
        wins.
    retry_prior_scale : float
        While probing re-started arms, their joints' temporal σ is this many times
        ``joint_sigma_rad``.
    retry_same_basin_rad : float
        A probe whose re-started joints came back within this of the fit's own values
        (radians, largest difference) found the fit's minimum again and does not go on
        (0 = every probe goes on).
    coarse_points, coarse_rays : int
        The probes of the re-tries, which only rank the starts, fit an even subsample of
        this many stereo points and rays per silhouette term, weighted to stand for all
        (:meth:`PointObservations.subsample`); the continued fits use all the data.
    iterations_per_round : int
        LM steps between re-freezing the metric scales (1 = every step; more is faster
        and less robust).
    stall_rounds : int
        A fit ends when this many rounds in a row do not lower the cost the state has
        with the scales re-frozen at itself (:meth:`FitProblem.solve`).
    ray_refine_steps : int
        Newton steps of the search for each silhouette ray's closest point.
    shape_frames : int
        For the first frames after (re-)initialisation the shape is fitted too, with a
        weak pull toward the previous shape (σ ``shape_sigma``); 0 by default, as the
        initialisation fits the shape and later updates from one frame's data inflated
        poorly seen parts (hands, feet).
    shape_sigma : float
    lost_inlier_ratio : float
        Below this fraction of explained stereo points ...
    lost_outside_px : float
        ... and with the model's points this far outside the silhouettes on average
        (pixels) — or with no silhouettes, on the inlier ratio alone — the frame is lost.
    min_points : int
        Fewer stereo points than this: the frame has no person.
    click_sigma_px, click_disparity_sigma_px, click_anatomy_sigma_m : float
        A priori uncertainty of clicked key points (:meth:`Tracker.start_from_keypoints`,
        :func:`bodyfit_ros.fit.initialize.click_sigmas`): the click in the image (pixels),
        the disparity its depth comes from (pixels), and how far the joint lies behind
        the skin (metres). On the rendered sequences at 640×480 these σ (1.1 cm across
        the ray, 3.6 cm along it) gave 28.7 mm MPJPE against 30.4 mm with the earlier
        fixed 2 cm and 8 cm, mostly on the short, broad body (44.5 → 31.0 mm).
    init_width_sigma, init_length_sigma : float
        Pull of the shape fitted on the clicked frame toward the keypoint fit's (relative
        σ of the width and of the length coefficients). The clicks fix the skeleton and
        say nothing about the widths; the surface data would also lengthen parts to make
        up for the metaball shapes' mismatch with the person's (on the rendered sequences
        a tight length pull gave 30.0 mm MPJPE against 31.3 mm with σ 0.05).
    keep_clicks : bool
        Keep the clicked key points as observations in the first fit to the image data
        (off: they only give the starting pose and shape, and the surface data alone
        settle the skeleton, which then follows the metaball model's mismatch with the
        person's surface).
    """

    point_kind: str = 'metric'
    point_sigma_m: float = 0.03
    point_disparity_sigma_px: float = 0.0
    point_loss: str = 'cauchy'
    point_loss_scale: float = 2.0
    use_silhouettes: bool = True
    silhouette_sigma_m: float = 0.015
    use_coverage: bool = True
    coverage_sigma_m: float = 0.02
    max_coverage_rays: int = 200
    use_inside: bool = True
    inside_sigma_px: float = 3.0
    use_interpenetration: bool = True
    interpenetration_sigma_m: float = 0.01
    motion_sigma_m: float = 0.05
    motion_sigma_rad: float = 0.15
    joint_sigma_rad: float = 0.25
    constant_velocity: bool = False
    max_iterations: int = 10
    cost_tol: float = 3e-3
    hinge_jump_rad: float = 0.35
    arm_retry_cost: float = 40.0
    retry_probe_iterations: int = 3
    retry_continued: int = 1
    retry_prior_scale: float = 3.0
    retry_same_basin_rad: float = 0.175
    coarse_points: int = 1000
    coarse_rays: int = 300
    iterations_per_round: int = 1
    stall_rounds: int = 2
    ray_refine_steps: int = 3
    shape_frames: int = 0
    shape_sigma: float = 0.05
    lost_inlier_ratio: float = 0.3
    lost_outside_px: float = 6.0
    min_points: int = 150
    click_sigma_px: float = 2.0
    click_disparity_sigma_px: float = 0.25
    click_anatomy_sigma_m: float = 0.02
    init_width_sigma: float = 0.03
    init_length_sigma: float = 0.01
    keep_clicks: bool = True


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
        self.config = config
        self._track = _Track()
        self._dof_index = {name: k for k, name in enumerate(body.dof_names)}
        self._interpenetration = Interpenetration.for_body(
            body, config.interpenetration_sigma_m) if config.use_interpenetration else None

    @property
    def initialized(self) -> bool:
        """Whether a track is running."""
        return bool(self._track.poses)

    @property
    def shape(self) -> np.ndarray | None:
        """The current shape estimate."""
        return self._track.shape

    def reset(self) -> None:
        """Forget the track (the next frame initialises automatically)."""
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
        (``keep_clicks``) under a weak pull toward the keypoint fit.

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
        pose, shape, _ = fit_to_keypoints(self.body, targets, sigma_m=across,
                                          depth_sigma_m=along)
        terms = self.terms(frame, pose, shape)
        if c.keep_clicks:
            terms.append(KeypointTargets.from_targets(targets, across, along))
        result = fit_pose_and_shape(
            self.body, terms, pose, shape, free_shape=True,
            pose_prior=GaussianPrior(pose, np.r_[np.full(6, 0.2), np.full(pose.size - 6, 0.5)]),
            shape_prior=GaussianPrior(shape, np.r_[np.full(self.body.n_parts, c.init_width_sigma),
                                                   np.full(self.body.n_parts,
                                                           c.init_length_sigma)],
                                      name='shape'),
            options=LMOptions(max_iterations=30))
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
        inner = cv2.erode(view.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        if pose is not None:
            covered = model_silhouette(self.body, pose, shape, view.P, view.mask.shape)
            covered = cv2.dilate(covered.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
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

        Every start is probed with ``retry_probe_iterations`` LM steps on the coarse
        subsample of the data (:meth:`_coarse`: a probe only ranks), the temporal prior
        of the re-started DoF ``loose`` widened by ``retry_prior_scale`` (their previous
        values are what is in doubt); only the lowest ``retry_continued`` probes go on for
        the rest of ``max_iterations``, so a re-try costs a few steps per start, and not
        those whose re-started DoF ``checked`` came back within ``retry_same_basin_rad``
        of ``result``'s (the same minimum). The winner is chosen by the frame's own cost
        (the widened prior's share put back).
        """
        c = self.config
        iterations = 0
        probes = []
        coarse = self._coarse(terms)
        for start in starts:
            start = np.clip(start, self.body.lower, self.body.upper)
            probe = self._fit(coarse, start, result.shape, prediction, free_shape,
                              max_iterations=c.retry_probe_iterations, loose=loose)
            iterations += probe.lm.iterations
            probes.append(probe)
        for probe in sorted(probes, key=lambda r: r.lm.cost)[:c.retry_continued]:
            if np.max(np.abs(probe.pose[checked] - result.pose[checked])) \
                    < c.retry_same_basin_rad:
                continue                   # back in the fit's own basin: nothing new
            final = self._fit(terms, probe.pose, result.shape, prediction, free_shape,
                              max_iterations=max(c.max_iterations - c.retry_probe_iterations,
                                                 1), loose=loose)
            iterations += final.lm.iterations
            final = self._with_frame_cost(final, prediction, loose)
            if final.lm.cost < result.lm.cost:
                result = final
        return result, iterations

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
        """Best of the heading hypotheses, fitted with the shape free."""
        guess = guess_placement(frame.points, self.config.min_points)
        if guess is None:
            return None, 0
        best, iterations = None, 0
        for pose0, shape0 in heading_hypotheses(self.body, guess):
            result = self._fit(terms, pose0, shape0, pose0, free_shape=False)
            iterations += result.lm.iterations
            if best is None or result.lm.cost < best.lm.cost:
                best = result
        # Settle the shape on the winner.
        refined = fit_pose_and_shape(
            self.body, terms, best.pose, best.shape, free_shape=True,
            pose_prior=self._motion_prior(best.pose),
            shape_prior=GaussianPrior(best.shape, 0.15, name='shape'),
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
        free_shape = track.frames_since_init < c.shape_frames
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
