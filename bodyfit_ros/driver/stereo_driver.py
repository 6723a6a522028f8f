"""The one-process driver: raw stereo pairs in, one frame result per pair out.

The live path splits a frame over three nodes — ``stereo_node`` (:class:`StereoStage`),
``silhouette_node`` (one :class:`CameraSilhouette` per camera) and ``tracker_node``
(:class:`TrackingDriver`) — and :class:`StereoFrameDriver` runs the same three objects in
that order, handing the cloud over as ``points2`` carries it (float32; where the tracker
lays it on the pixel grid, that grid directly, see :meth:`StereoFrameDriver._cloud`), so
offline tools (``track_bag``, the benchmarks, ``refine_shape``) get what the
nodes publish, to rounding. Frames wait as they do live: while the silhouettes' background
is learned (silhouette_node publishes nothing then) and before a clicked pair. One
thing only the one-process driver can do: a clicked pair that comes before all
background frames were learned ends the learning with the frames seen so far (the
clicked pair shows the person; silhouette_node does not know the clicks).

With ``stereo.region.enabled`` the body's projection into the left camera at each fit is
handed to the stereo stage for the following pairs, as tracker_node's ``left/model_mask``
reaches stereo_node live (:meth:`~bodyfit_ros.driver.stages.StereoStage.region_for`).

With the ``guided`` silhouettes the stereo stage runs first on every pair (the
silhouettes need its disparity) and the body's projection at each fit is handed to the
silhouette stage for the following pairs, as tracker_node's ``*/model_mask`` reach
silhouette_node live (:class:`~bodyfit_ros.driver.stages.GuidedSilhouetteStage` picks the
same model mask by stamp in both). The default ``auto`` silhouettes
(:class:`~bodyfit_ros.driver.stages.AutoSilhouetteStage`) take the same path: while the
background is learned they wait as ``background`` does, then give the colour background's
masks (the scene started empty) or the guided ones (the person was in view first).

A tool that knows the next pair hands it to :meth:`StereoFrameDriver.process` as
``next_pair``: its stereo is computed in a worker thread while this pair's silhouettes
and fit run (OpenCV's matcher releases the interpreter lock), as stereo_node computes
the next pair while tracker_node fits this one. Not with ``stereo.region.enabled``
(the region comes from this pair's fit); the results are the same either way.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from bodyfit_ros.driver.stages import (
    AutoSilhouetteStage,
    CameraSilhouette,
    GuidedSilhouetteStage,
    ModelMaskUse,
    StereoStage,
    cloud_as_published,
    model_masks,
    read_background_image,
)
from bodyfit_ros.driver.tracking import FrameResult, Problem, Severity, TrackingDriver
from bodyfit_ros.driver.tracking_config import DriverConfig
from bodyfit_ros.fit.initialize import Clicks
from bodyfit_ros.fit.tracker import TrackState
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.silhouette import to_mono8
from bodyfit_ros.vision.stereo import StereoResult

SIDES = ('left', 'right')


@dataclass(frozen=True)
class PairResult:
    """What one raw stereo pair gave.

    Attributes
    ----------
    frame : FrameResult
        The tracking stage's answer (status, estimate, observations, problems).
    stereo : StereoResult or None
        Disparity and points (None when the frame only waited).
    left_mask, right_mask : ndarray, shape (H, W), bool, or None
        Silhouettes of the raw images (None while the background is learned, or
        without silhouettes).
    model_mask : ModelMaskUse or None
        ``guided`` silhouettes: whether they used the model masks, and why (not).
    """

    frame: FrameResult
    stereo: StereoResult | None = None
    left_mask: np.ndarray | None = None
    right_mask: np.ndarray | None = None
    model_mask: ModelMaskUse | None = None

    @property
    def state(self) -> TrackState:
        """The frame's status."""
        return self.frame.state

    @property
    def estimate(self):
        """The tracker's :class:`~bodyfit_ros.fit.tracker.FrameEstimate` (or None)."""
        return self.frame.estimate

    @property
    def observations(self):
        """The frame's :class:`~bodyfit_ros.fit.frame.FrameObservations` (or None)."""
        return self.frame.observations


class StereoFrameDriver:
    """Track a person in raw stereo pairs, one pair at a time (not thread safe).

    Parameters
    ----------
    body : BodyModel
    left, right : CameraCalibration
    config : DriverConfig
    clicks : Clicks, optional
        Start the track at the clicked pair (earlier pairs wait).
    backgrounds : (ndarray, ndarray), optional
        Empty-scene images of the left and right camera (raw, RGB); otherwise those of
        ``config.silhouettes.background``'s image files, or the background is learned
        from the first frames.
    held_shape : ndarray, shape (n_shape,), optional
        Track with this body shape held instead of fitting it on the first frame
        (:class:`~bodyfit_ros.driver.tracking.TrackingDriver`).
    """

    def __init__(self, body, left: CameraCalibration, right: CameraCalibration,
                 config: DriverConfig = DriverConfig(), clicks: Clicks | None = None,
                 backgrounds=None, held_shape: np.ndarray | None = None):
        self.config = config
        self.stereo_model = StereoCameraModel(left, right)
        self.stereo = StereoStage(config.stereo)
        if backgrounds is None:
            given = config.silhouettes.background
            backgrounds = [read_background_image(path) if path else None
                           for path in (given.left_image, given.right_image)]
        images = tuple(backgrounds)
        self.guided = None
        self.silhouettes = {}
        if config.silhouettes.method == 'guided':
            self.guided = GuidedSilhouetteStage(self.stereo_model, config.silhouettes, images)
        elif config.silhouettes.method == 'auto':
            self.guided = AutoSilhouetteStage(self.stereo_model, config.silhouettes, images)
        else:
            self.silhouettes = {side: CameraSilhouette(config.silhouettes, image)
                                for side, image in zip(SIDES, images, strict=True)}
        self.tracking = TrackingDriver(body, config.tracking, clicks, held_shape=held_shape)
        self._worker: ThreadPoolExecutor | None = None
        #: Pairs whose stereo the worker computes: (left, right, stamp, color order, future).
        self._ahead: list = []

    @property
    def tracker(self):
        """The :class:`~bodyfit_ros.fit.tracker.Tracker` (its track and shape)."""
        return self.tracking.tracker

    def process(self, left_raw: np.ndarray, right_raw: np.ndarray, stamp_ns: int,
                frame_id: str = '', color_order: str = 'rgb',
                next_pair: tuple | None = None) -> PairResult:
        """Track one raw stereo pair.

        Parameters
        ----------
        left_raw, right_raw : ndarray, shape (H, W) or (H, W, 3)
            Raw images.
        stamp_ns : int
            The pair's stamp.
        frame_id : str
            The left camera's frame (the cloud's).
        color_order : {'rgb', 'bgr'}
        next_pair : (ndarray, ndarray, int), optional
            The raw images and stamp of the pair that comes next (same color order):
            its stereo starts in a worker thread (see the module doc). The images must
            not change until that pair is processed.

        Returns
        -------
        PairResult
        """
        stamp_ns = int(stamp_ns)
        self._ahead = [entry for entry in self._ahead if entry[2] >= stamp_ns]
        if next_pair is not None and not self.config.stereo.region.enabled:
            if not any(entry[2] == stamp_ns for entry in self._ahead):
                self._start_ahead(left_raw, right_raw, stamp_ns, color_order)
            self._start_ahead(*next_pair, color_order)
        if self.guided is not None and self.config.use_silhouettes:
            return self._process_guided(left_raw, right_raw, int(stamp_ns), frame_id,
                                        color_order)
        left_mask = right_mask = None
        if self.config.use_silhouettes:
            clicks = self.tracking.clicks
            if clicks is not None and int(stamp_ns) >= clicks.stamp_ns:
                for extractor in self.silhouettes.values():
                    extractor.end_learning()
            left_mask = self.silhouettes['left'].mask(left_raw)
            right_mask = self.silhouettes['right'].mask(right_raw)
            if left_mask is None or right_mask is None:
                return PairResult(FrameResult(int(stamp_ns), TrackState.WAITING,
                                              message='learning the background'))
        if self.tracking.waiting_for_clicks(stamp_ns):
            return PairResult(self.tracking.waiting_result(stamp_ns), None, left_mask,
                              right_mask)
        stereo = self._stereo(left_raw, right_raw, int(stamp_ns), color_order)
        frame = self.tracking.track(self.stereo_model, self._cloud(stereo, left_mask),
                                    left_mask, right_mask, stamp_ns, frame_id)
        if frame.has_pose and self.config.stereo.region.enabled:
            self.stereo.set_model_mask(int(stamp_ns), model_masks(
                self.tracking.body, frame.estimate.pose, frame.estimate.shape,
                self.stereo_model)[0])
        return PairResult(frame, stereo, left_mask, right_mask)

    def _start_ahead(self, left_raw, right_raw, stamp_ns: int, color_order: str) -> None:
        """Queue the stereo of a later pair in the worker (after what it has queued)."""
        if self._worker is None:
            self._worker = ThreadPoolExecutor(max_workers=1,
                                              thread_name_prefix='bodyfit-stereo')
        future = self._worker.submit(self._stereo_now, left_raw, right_raw, int(stamp_ns),
                                     color_order)
        self._ahead.append((left_raw, right_raw, int(stamp_ns), color_order, future))

    def _stereo(self, left_raw, right_raw, stamp_ns: int, color_order: str) -> StereoResult:
        """The stereo of the pair given: from the worker when it was queued there, else here.

        The stereo stage is used by one thread at a time: what the worker has queued is
        finished before the stage runs here.
        """
        for k, entry in enumerate(self._ahead):
            if (entry[2] == stamp_ns and entry[0] is left_raw and entry[1] is right_raw
                    and entry[3] == color_order):
                del self._ahead[k]
                return entry[4].result()
        if self._worker is not None:
            self._worker.submit(lambda: None).result()      # the worker is idle now
        return self._stereo_now(left_raw, right_raw, stamp_ns, color_order)

    def _stereo_now(self, left_raw, right_raw, stamp_ns: int, color_order: str):
        return self.stereo.process(self.stereo_model, left_raw, right_raw,
                                   color_order=color_order, stamp_ns=stamp_ns)

    def close(self) -> None:
        """Stop the stereo worker thread (a driver that was given ``next_pair``)."""
        if self._worker is not None:
            self._worker.shutdown(wait=True)
            self._worker = None
            self._ahead = []

    def _cloud(self, stereo, left_mask) -> np.ndarray:
        """The cloud for the tracking stage, as stereo_node publishes it (float32).

        Where the tracker lays the cloud on the pixel grid (a left silhouette gates the
        points) it gets that grid directly: the same array
        (:func:`~bodyfit_ros.driver.stages.organize_cloud` of the valid points), without
        the cost of rebuilding it. Otherwise the valid points, in stereo_node's order.
        """
        gated = left_mask is not None and self.config.tracking.frame.mask_points
        return cloud_as_published(stereo, organized=gated)

    def _process_guided(self, left_raw, right_raw, stamp_ns: int, frame_id: str,
                        color_order: str) -> PairResult:
        """One pair with the ``guided`` or ``auto`` silhouettes: stereo, silhouettes, tracking."""
        stereo = self._stereo(left_raw, right_raw, stamp_ns, color_order)
        if isinstance(self.guided, AutoSilhouetteStage):
            clicks = self.tracking.clicks
            out = self.guided.masks(left_raw, right_raw, stereo.disparity, stamp_ns,
                                    person_in_view=clicks is not None
                                    and stamp_ns >= clicks.stamp_ns)
            if out is None:
                return PairResult(FrameResult(stamp_ns, TrackState.WAITING,
                                              message='learning the background'))
            masks, use = out
        else:
            masks, use = self.guided.masks(left_raw, right_raw, stereo.disparity, stamp_ns)
        notes = tuple(Problem('silhouette', note, Severity.WARN) for note in masks.notes)
        if self.tracking.waiting_for_clicks(stamp_ns):
            frame = self.tracking.waiting_result(stamp_ns)
            return PairResult(replace(frame, problems=frame.problems + notes), None,
                              masks.left, masks.right, use)
        frame = self.tracking.track(self.stereo_model, self._cloud(stereo, masks.left),
                                    to_mono8(masks.left, masks.left_doubtful),
                                    to_mono8(masks.right, masks.right_doubtful), stamp_ns,
                                    frame_id)
        if frame.has_pose:
            projections = model_masks(self.tracking.body, frame.estimate.pose,
                                      frame.estimate.shape, self.stereo_model)
            self.guided.set_model_masks(stamp_ns, *projections)
            if self.config.stereo.region.enabled:
                self.stereo.set_model_mask(stamp_ns, projections[0])
        return PairResult(replace(frame, problems=notes + frame.problems), stereo,
                          masks.left, masks.right, use)
