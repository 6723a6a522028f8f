"""The whole per-frame chain on raw stereo pairs: stereo, silhouettes, tracking.

Nodes split this chain over three processes (stereo_node → silhouette_node →
tracker_node); offline tools run it in one, through the very same core functions:
:class:`bodyfit_ros.vision.stereo.StereoProcessor` for the points, a colour background
(:class:`bodyfit_ros.vision.silhouette.ColorBackground`, learned from the first frames
with nobody in view, or a temporal median) cleaned by
:func:`bodyfit_ros.vision.silhouette.clean_mask` for the silhouettes,
:func:`bodyfit_ros.fit.frame.build_frame_observations` and
:class:`bodyfit_ros.fit.tracker.Tracker` for the fit.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from bodyfit_ros.errors import FitError
from bodyfit_ros.fit.frame import FrameConfig, FrameObservations, build_frame_observations
from bodyfit_ros.fit.initialize import Clicks, click_targets
from bodyfit_ros.fit.tracker import FrameEstimate, Tracker, TrackerConfig, TrackState
from bodyfit_ros.vision.calibration import CameraCalibration
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.vision.floor import fit_floor
from bodyfit_ros.vision.silhouette import (
    CleanupConfig,
    ColorBackground,
    ColorBackgroundConfig,
    clean_mask,
)
from bodyfit_ros.vision.stereo import StereoConfig, StereoProcessor, StereoResult, to_gray
from bodyfit_ros.vision.subpixel import SubpixelConfig, refine_disparity


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of every stage.

    Attributes
    ----------
    stereo : StereoConfig
    subpixel : SubpixelConfig or None
        Sub-pixel refinement of the disparity (:mod:`bodyfit_ros.vision.subpixel`);
        None = the matcher's own.
    background_frames : int
        Leading frames learned as the empty background (nobody in view) when no
        background images are given.
    color : ColorBackgroundConfig
    cleanup : CleanupConfig
    use_silhouettes : bool
        Extract silhouettes at all (off: points only).
    remove_floor : bool
        Find the floor plane in the first background frame and drop its points (off by
        default: on the synthetic sequences it removed the soles and the track degraded).
    frame : FrameConfig
    tracker : TrackerConfig
    """

    stereo: StereoConfig = field(default_factory=StereoConfig)
    subpixel: SubpixelConfig | None = field(default_factory=SubpixelConfig)
    background_frames: int = 3
    color: ColorBackgroundConfig = field(default_factory=ColorBackgroundConfig)
    cleanup: CleanupConfig = field(default_factory=CleanupConfig)
    use_silhouettes: bool = True
    remove_floor: bool = False
    frame: FrameConfig = field(default_factory=FrameConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)


@dataclass(frozen=True)
class PipelineResult:
    """What one stereo pair gave.

    Attributes
    ----------
    estimate : FrameEstimate
    stereo : StereoResult
    left_mask, right_mask : ndarray, shape (H, W), bool, or None
        Silhouettes of the raw images (None while the background is being learned).
    observations : FrameObservations or None
    """

    estimate: FrameEstimate
    stereo: StereoResult
    left_mask: np.ndarray | None
    right_mask: np.ndarray | None
    observations: FrameObservations | None


class StereoTrackingPipeline:
    """Raw stereo pairs in, tracked body out (one frame at a time).

    Parameters
    ----------
    body : BodyModel
    left, right : CameraCalibration
    config : PipelineConfig
    backgrounds : (ndarray, ndarray), optional
        Empty-scene images of the left and right camera (raw, RGB); otherwise the first
        ``config.background_frames`` frames are learned as background.
    """

    def __init__(self, body, left: CameraCalibration, right: CameraCalibration,
                 config: PipelineConfig = PipelineConfig(), backgrounds=None):
        self.body = body
        self.config = config
        self.stereo_model = StereoCameraModel(left, right)
        self.stereo = StereoProcessor(config.stereo)
        self.tracker = Tracker(body, config.tracker)
        self.backgrounds = {side: ColorBackground(config.color) for side in ('left', 'right')}
        #: The floor plane, found in the first background frame (None: not found).
        self.floor = None
        #: Background frames still to learn before silhouettes are extracted.
        self.background_frames = config.background_frames
        if backgrounds is not None:
            for side, image in zip(('left', 'right'), backgrounds, strict=True):
                self.backgrounds[side].learn(np.asarray(image))

    def learn_floor(self, stereo: StereoResult) -> None:
        """Find the floor in an empty frame's points (once)."""
        if self.floor is None and self.config.remove_floor:
            self.floor = fit_floor(stereo.points)

    def learn_background(self, left_raw, right_raw) -> None:
        """Use a pair known to show nobody: learn the background and the floor."""
        if self.config.remove_floor and self.floor is None:
            self.learn_floor(self.stereo_points(left_raw, right_raw))
        if self.backgrounds['left'].frames_learned < self.background_frames:
            self.silhouettes(left_raw, right_raw)

    def silhouettes(self, left_raw, right_raw):
        """Masks of both raw images, or ``(None, None)`` while learning the background."""
        if not self.config.use_silhouettes:
            return None, None
        learning = self.backgrounds['left'].frames_learned < self.background_frames
        if learning:
            self.backgrounds['left'].learn(left_raw)
            self.backgrounds['right'].learn(right_raw)
            return None, None
        return tuple(clean_mask(self.backgrounds[side].foreground(image), self.config.cleanup)
                     for side, image in (('left', left_raw), ('right', right_raw)))

    def stereo_points(self, left_raw, right_raw) -> StereoResult:
        """Disparity and points of a raw pair, refined to sub-pixel when configured."""
        result = self.stereo.process(self.stereo_model, left_raw, right_raw)
        if self.config.subpixel is None:
            return result
        offset = np.float32(self.stereo_model.delta_cx)
        matcher_disparity = result.disparity + offset
        refined = refine_disparity(to_gray(result.left_rect), to_gray(result.right_rect),
                                   matcher_disparity, self.config.subpixel) - offset
        points = self.stereo_model.points_from_disparity(refined)
        return replace(result, disparity=refined, points=points,
                       valid=np.isfinite(points[..., 2]))

    def observe(self, left_raw, right_raw):
        """Stereo, silhouettes and observations of one raw pair."""
        stereo = self.stereo_points(left_raw, right_raw)
        left_mask, right_mask = self.silhouettes(left_raw, right_raw)
        learning = self.config.use_silhouettes and left_mask is None
        observations = None
        if learning:
            self.learn_floor(stereo)
        else:
            observations = build_frame_observations(self.stereo_model, stereo.points,
                                                    left_mask, right_mask, self.config.frame,
                                                    floor=self.floor)
        return stereo, left_mask, right_mask, observations

    def process(self, left_raw, right_raw, stamp_ns: int) -> PipelineResult:
        """Track one raw stereo pair."""
        stereo, left_mask, right_mask, observations = self.observe(left_raw, right_raw)
        if observations is None:
            estimate = FrameEstimate(int(stamp_ns), TrackState.NO_PERSON,
                                     message='learning the background')
        else:
            estimate = self.tracker.step(observations, int(stamp_ns))
        return PipelineResult(estimate, stereo, left_mask, right_mask, observations)

    def initialize_from_clicks(self, clicks: Clicks, left_raw, right_raw,
                               stamp_ns: int) -> PipelineResult:
        """Start the track on the clicked pair (DESIGN.md §5) and return its estimate.

        The clicks give 3-D key points (depth from the stereo points around each click),
        those a pose and a first shape; then pose and shape are fitted to the pair's data.
        A click that comes before all background frames were learned ends the learning
        with the frames seen so far (at least one is needed).
        """
        learned = self.backgrounds['left'].frames_learned
        if self.config.use_silhouettes and 0 < learned < self.background_frames:
            self.background_frames = learned
        stereo, left_mask, right_mask, observations = self.observe(left_raw, right_raw)
        if observations is None:
            raise FitError('clicked pair arrived while the background is still being '
                           'learned; give background images or fewer background frames')
        # Depths from the person's points only (gated by the silhouette): around a foot
        # or a hand the raw cloud also holds the floor and the wall.
        targets = click_targets(clicks, self.stereo_model, observations.points)
        estimate = self.tracker.start_from_keypoints(observations, targets, int(stamp_ns),
                                                     self.stereo_model)
        return PipelineResult(estimate, stereo, left_mask, right_mask, observations)
