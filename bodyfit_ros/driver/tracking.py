"""The tracking stage of the per-frame driver: cloud + silhouettes in, a frame result out.

:class:`TrackingDriver` owns everything between a frame's data and its answer: the floor
plane, the observations (:func:`bodyfit_ros.fit.frame.build_frame_observations`), where
the track starts (a clicks file, points clicked in RViz, or automatically), tracking and
re-initialisation (:class:`bodyfit_ros.fit.tracker.Tracker`), and the frame's status.
``tracker_node`` calls it with the clouds and masks it receives; the one-process driver
(:mod:`bodyfit_ros.driver.stereo_driver`) with those its own stages made; the results
are the same. It never logs: what went wrong on a frame comes back as
:class:`Problem` records for the caller to report.
"""

import enum
import time
from dataclasses import dataclass

import numpy as np

from bodyfit_ros.driver.stages import organize_cloud
from bodyfit_ros.driver.tracking_config import TrackingConfig
from bodyfit_ros.errors import BodyfitError, InputError
from bodyfit_ros.fit.frame import BodyRegion, FrameObservations, build_frame_observations
from bodyfit_ros.fit.initialize import Clicks, click_targets
from bodyfit_ros.fit.keypoint_fit import fit_to_keypoints
from bodyfit_ros.fit.tracker import FrameEstimate, Tracker, TrackState
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.floor import Plane, fit_floor
from bodyfit_ros.vision.silhouette import to_mono8


class Severity(enum.Enum):
    """How bad a :class:`Problem` is (the node's diagnostics level)."""

    INFO = 'info'
    WARN = 'warn'
    ERROR = 'error'


@dataclass(frozen=True)
class Problem:
    """Something the caller should report about a frame.

    Attributes
    ----------
    key : str
        What it concerns (``'clicks'``, ``'cloud'``, ``'silhouette'``, ``'track'``, ...);
        repeated problems with one key are throttled together.
    message : str
        One line.
    severity : Severity
    """

    key: str
    message: str
    severity: Severity = Severity.ERROR


@dataclass(frozen=True)
class FrameResult:
    """The driver's answer for one frame.

    Attributes
    ----------
    stamp_ns : int
    state : TrackState
        The frame's status (the README lists them; the same in every mode).
    estimate : FrameEstimate or None
        The tracker's answer (None for waiting and skipped frames).
    observations : FrameObservations or None
    started_from : str or None
        What started the track on this frame: ``'clicks file'``, ``'/clicked_point'``
        or ``'automatic'``; None when it did not start here.
    problems : tuple of Problem
    fit_s : float
        Time of the initialisation and fit, seconds.
    message : str
    """

    stamp_ns: int
    state: TrackState
    estimate: FrameEstimate | None = None
    observations: FrameObservations | None = None
    started_from: str | None = None
    problems: tuple = ()
    fit_s: float = 0.0
    message: str = ''

    @property
    def keypoints(self) -> np.ndarray | None:
        """The frame's 15 keypoints, shape (15, 3), metres (None without a pose)."""
        return None if self.estimate is None else self.estimate.keypoints

    @property
    def has_pose(self) -> bool:
        """Whether the frame produced a body pose."""
        return self.estimate is not None and self.estimate.has_pose


class TrackingDriver:
    """Per-frame tracking of one person from clouds and silhouettes (not thread safe).

    Parameters
    ----------
    body : BodyModel
    config : TrackingConfig
    clicks : Clicks, optional
        Start the track at the first frame whose stamp is at least ``clicks.stamp_ns``
        (frames before it wait).
    held_shape : ndarray, shape (n_shape,), optional
        Track with this shape held from the first start on, instead of fitting it there
        (:meth:`~bodyfit_ros.fit.tracker.Tracker.hold_shape`; ``refine_shape``'s second
        pass holds its first batch fit's shape). The clicks still place the first pose.
    """

    def __init__(self, body, config: TrackingConfig = TrackingConfig(),
                 clicks: Clicks | None = None, held_shape: np.ndarray | None = None):
        self.body = body
        self.config = config
        self.tracker = Tracker(body, config.tracker)
        self.tracker.hold_shape(held_shape)
        self.clicks = clicks
        #: The floor plane once found (None: not found, or removal off).
        self.floor: Plane | None = None
        self._floor_tries = 0
        self._clicked: tuple[dict, str] | None = None
        #: Frames in a row the running track had too few person points (coasted).
        self.frames_without_person = 0

    # -- control -------------------------------------------------------------------------
    def reconfigure(self, config: TrackingConfig) -> None:
        """Use new settings from the next frame on (what depends on them is rebuilt)."""
        self.config = config
        self.tracker.reconfigure(config.tracker)

    def reset(self) -> None:
        """Forget the track; the next frame initialises again (the floor is kept).

        What a node calls when time jumps back (a bag looped): with the stamps, the
        constant-velocity prediction and the shape estimate of the old track are void.
        """
        self.tracker.reset()
        self.frames_without_person = 0

    def use_clicked_points(self, targets: dict, frame_id: str = '') -> None:
        """(Re-)start the track at the next frame from 3-D key points clicked in RViz.

        Parameters
        ----------
        targets : dict of str to ndarray, shape (3,)
            Keypoint positions, metres, in frame ``frame_id``.
        frame_id : str
            Their frame; a cloud in another frame rejects them.
        """
        self._clicked = (dict(targets), frame_id)

    def waiting_for_clicks(self, stamp_ns: int) -> bool:
        """Whether a frame with this stamp comes before the clicked pair (it only waits)."""
        return self.clicks is not None and int(stamp_ns) < self.clicks.stamp_ns

    def waiting_result(self, stamp_ns: int) -> FrameResult:
        """The answer for a frame before the clicked pair."""
        return FrameResult(int(stamp_ns), TrackState.WAITING, message=(
            f'waiting for the clicked pair at {self.clicks.stamp_ns / 1e9:.6f} s'))

    # -- the frame -----------------------------------------------------------------------
    def track(self, stereo: StereoCameraModel, cloud: np.ndarray, left_mask=None,
              right_mask=None, stamp_ns: int = 0, frame_id: str = '') -> FrameResult:
        """Track one frame.

        Parameters
        ----------
        stereo : StereoCameraModel
            The pair the cloud comes from.
        cloud : ndarray, shape (N, 3) or (H, W, 3), metres
            Stereo points in the left rectified optical frame, as ``points2`` carries
            them (float32; NaN = invalid).
        left_mask, right_mask : ndarray, shape (H, W), optional
            Silhouettes of the raw images (nonzero = person); None = not available.
        stamp_ns : int
        frame_id : str
            The cloud's frame (clicked points must be in it).

        Returns
        -------
        FrameResult
        """
        stamp_ns = int(stamp_ns)
        problems: list[Problem] = []
        points = np.asarray(cloud)
        if points.ndim not in (2, 3) or points.shape[-1] != 3:
            return _skipped(stamp_ns, Problem('cloud', f'cloud has shape {points.shape}, '
                                              'expected (N, 3) or (H, W, 3)'))
        n_total = points.size // 3
        n_valid = int(np.count_nonzero(np.isfinite(points.reshape(-1, 3).sum(axis=1))))
        if n_valid == 0:
            what = 'is empty' if n_total == 0 else f'has no valid point ({n_total} NaN)'
            return _skipped(stamp_ns, Problem('cloud', f'cloud {what}; frame skipped, track '
                                              'kept', Severity.WARN))
        if self.waiting_for_clicks(stamp_ns) and self._clicked is None:
            return self.waiting_result(stamp_ns)
        masks = [self._checked_mask(side, mask, camera, problems,
                                    self.config.frame.max_silhouette_fraction)
                 for side, mask, camera in (('left', left_mask, stereo.left),
                                            ('right', right_mask, stereo.right))]
        if (self.tracker.initialized and all(m is not None for m in masks)
                and not any(m.any() for m in masks)):
            problems.append(Problem('silhouette', 'both silhouettes are empty: nobody in view '
                                    '(or the silhouette stage lost the person)',
                                    Severity.INFO))
        self._learn_floor(points)
        fit_points = points
        if masks[0] is not None and self.config.frame.mask_points:
            fit_points = organize_cloud(points, stereo)
        region = self._predicted_region() if masks[0] is None else None
        try:
            observations = build_frame_observations(stereo, fit_points, masks[0], masks[1],
                                                    self.config.frame, floor=self.floor,
                                                    region=region)
        except InputError as err:
            return _skipped(stamp_ns, Problem('cloud', f'frame skipped: {err}'), problems)
        started = time.perf_counter()
        # A click's depth comes from the person's points: the silhouette-gated ones, or
        # without a silhouette the whole cloud (a subsample misses the click's pixels).
        click_points = observations.points if masks[0] is not None else fit_points
        source, targets = self._start_targets(stereo, click_points, stamp_ns, frame_id,
                                              problems)
        if targets is not None and masks[0] is None:
            # Without a silhouette the clicked key points say where the person is.
            observations = build_frame_observations(
                stereo, fit_points, None, None, self.config.frame, floor=self.floor,
                region=self._clicked_region(targets))
        forgotten = self._forget_when_gone(observations, targets)
        estimate = None
        if targets is not None:
            try:
                estimate = self.tracker.start_from_keypoints(observations, targets, stamp_ns,
                                                              stereo)
            except BodyfitError as err:
                problems.append(Problem('clicks', f'{source}: {err}; initialising '
                                        'automatically instead'))
                source = None
        if estimate is None:
            was_running = self.tracker.initialized
            estimate = self.tracker.step(observations, stamp_ns)
            if not was_running and estimate.state == TrackState.INITIALIZED:
                source = 'automatic'
        fit_s = time.perf_counter() - started
        if estimate.has_pose and not (np.all(np.isfinite(estimate.pose))
                                      and np.all(np.isfinite(estimate.shape))):
            self.tracker.reset()
            problems.append(Problem('track', 'the fit gave a non-finite pose or shape; '
                                    'not published, track reset'))
            return FrameResult(stamp_ns, TrackState.LOST, None, observations, None,
                               tuple(problems), fit_s, 'non-finite fit; track reset')
        message = estimate.message
        if forgotten:
            message = (f'no person for {self.frames_without_person} frames: track forgotten '
                       f'({message})')
        if source is not None and source != 'automatic':
            message = f'initialised from the {source}: {message}'
        return FrameResult(stamp_ns, estimate.state, estimate, observations, source,
                           tuple(problems), fit_s, message)

    # -- helpers -------------------------------------------------------------------------
    def _forget_when_gone(self, observations: FrameObservations, targets) -> bool:
        """Give the track up once the person has been out of view long enough.

        A running track coasts (state ``lost``, the pose predicted) through frames with
        too few person points; after ``init.forget_after_frames`` of them in a row it is
        reset, so the frames say ``no_person`` until the person is back and a new track
        starts. Returns True when this frame gave it up or it stays given up.
        """
        if targets is not None or len(observations.points) >= self.config.tracker.min_points:
            self.frames_without_person = 0
            return False
        if not self.tracker.initialized:
            if self.frames_without_person:
                self.frames_without_person += 1
            return self.frames_without_person > 0
        self.frames_without_person += 1
        limit = self.config.init.forget_after_frames
        if limit > 0 and self.frames_without_person > limit:
            self.tracker.reset()
            return True
        return False

    @staticmethod
    def _checked_mask(side: str, mask, camera, problems: list,
                      max_fraction: float = 1.0) -> np.ndarray | None:
        """A silhouette as a bool array of the camera's size, or None (reported).

        A mask of another size, or covering more than ``max_fraction`` of the image (its
        outline would be the image border), is not used.
        """
        if mask is None:
            return None
        mask = np.asarray(mask)
        if mask.shape != (camera.height, camera.width):
            problems.append(Problem('silhouette', f'{side} silhouette ignored: size '
                                    f'{mask.shape[1] if mask.ndim > 1 else "?"}x'
                                    f'{mask.shape[0] if mask.ndim else "?"} differs from '
                                    f'camera_info size {camera.width}x{camera.height}'))
            return None
        person = mask > 0
        if person.mean() > max_fraction:
            problems.append(Problem('silhouette', f'{side} silhouette ignored: it covers '
                                    f'{person.mean():.0%} of the image (more than '
                                    f'{max_fraction:.0%})', Severity.WARN))
            return None
        # mono8 keeps its doubtful labels (bodyfit_ros.vision.silhouette.to_mono8)
        return mask if mask.dtype == np.uint8 else to_mono8(person)

    def _predicted_region(self) -> BodyRegion | None:
        """The predicted body's metaballs, dilated by ``frame.body_gate_m`` (or None)."""
        predicted = self.tracker.prediction()
        return None if predicted is None else self._region_of(*predicted)

    def _clicked_region(self, targets: dict) -> BodyRegion:
        """The body fitted to the clicked key points, its metaballs dilated."""
        pose, shape, _ = fit_to_keypoints(self.body, targets)
        return self._region_of(pose, shape)

    def _region_of(self, pose: np.ndarray, shape: np.ndarray) -> BodyRegion:
        """The body's metaballs at a state, each a ball dilated by ``frame.body_gate_m``."""
        balls = self.body.metaball_ellipsoids(pose, shape)
        return BodyRegion(balls.centres, balls.radii.max(axis=1) + self.config.frame.body_gate_m)

    def _learn_floor(self, points: np.ndarray) -> None:
        """Fit the floor plane once (tries the first clouds until one shows it)."""
        floor = self.config.floor
        if not floor.remove or self.floor is not None or self._floor_tries >= floor.tries:
            return
        self._floor_tries += 1
        self.floor = fit_floor(points)

    def _start_targets(self, stereo, points: np.ndarray, stamp_ns: int,
                       frame_id: str, problems: list):
        """The clicked key points to start the track on this frame, when they apply.

        Returns ``(source, targets)``, ``(None, None)`` without usable clicks. Each click's
        depth is looked up among the person's points (gated by the silhouettes).
        """
        if self._clicked is not None:
            (targets, click_frame), self._clicked = self._clicked, None
            if click_frame and frame_id and click_frame != frame_id:
                problems.append(Problem(
                    'clicks', f'/clicked_point points are in frame {click_frame!r}, not the '
                    f'cloud frame {frame_id!r}; ignored (set RViz\'s fixed frame to '
                    f'{frame_id!r} and click again)'))
                return None, None
            return '/clicked_point', targets
        if self.clicks is None or self.tracker.initialized:
            return None, None
        clicks, self.clicks = self.clicks, None
        late_s = (stamp_ns - clicks.stamp_ns) / 1e9
        max_late_s = self.config.init.clicks_max_delay_s
        try:
            if max_late_s > 0 and late_s > max_late_s:
                raise InputError(
                    f'the clicked pair at {clicks.stamp_ns / 1e9:.6f} s was not received; '
                    f'the first frame after it is {late_s:.2f} s later '
                    f'(init.clicks_max_delay_s = {max_late_s:g} s), the person has moved')
            return 'clicks file', click_targets(clicks, stereo, points)
        except BodyfitError as err:
            problems.append(Problem('clicks', f'clicks file: {err}; initialising '
                                    'automatically instead'))
            return None, None


def _skipped(stamp_ns: int, problem: Problem, earlier=()) -> FrameResult:
    return FrameResult(stamp_ns, TrackState.SKIPPED, problems=tuple(earlier) + (problem,),
                       message=problem.message)

