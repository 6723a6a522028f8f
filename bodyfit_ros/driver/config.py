"""Settings of the per-frame driver's camera stages and of where the track starts.

Each stage's settings are the ones its node declares as parameters, so a
``--params-file`` means the same live and offline: :class:`StereoStageConfig` is
``stereo_node``'s, :class:`SilhouetteStageConfig` ``silhouette_node``'s;
:class:`FloorConfig` and :class:`InitConfig` are groups of ``tracker_node``'s, whose
whole stage is :class:`~bodyfit_ros.driver.tracking_config.TrackingConfig`. This module
imports only the vision core, so the stereo and silhouette nodes start without the fitter.
"""

from dataclasses import dataclass, field

from bodyfit_ros.keypoints import REQUIRED_CLICKS
from bodyfit_ros.settings import check_settings, setting
from bodyfit_ros.vision.guided_silhouette import GuidedSilhouetteConfig
from bodyfit_ros.vision.silhouette import CleanupConfig, ColorBackgroundConfig
from bodyfit_ros.vision.stereo import StereoConfig
from bodyfit_ros.vision.subpixel import SubpixelConfig

#: Silhouette methods shared by the node and the offline driver (silhouette_node also has
#: ``'disparity'``); ``'guided'`` and ``'auto'`` need the disparity and use the tracker's
#: model masks.
SILHOUETTE_METHODS = ('auto', 'guided', 'background', 'median')


@dataclass(frozen=True)
class StereoRegionConfig:
    """Stereo where the person is: match only around the body's latest projection."""

    enabled: bool = setting(
        False, 'Match only the bounding box (with margin_px) of the body\'s latest '
        'projection into the left camera (tracker_node\'s left/model_mask; offline the '
        'previous fit\'s); the whole frame while there is none, when it is older than '
        'max_age_s, and every full_frame_every pairs.', runtime=False)
    margin_px: int = setting(
        32, 'Margin around the projection\'s bounding box, left rectified pixels at '
        '640 px image width (scaled with the width).', unit='pixels', min=0, max=10000)
    full_frame_every: int = setting(
        15, 'Every n-th pair is matched whole even with a model mask (0 = never).',
        unit='pairs', min=0, max=100000)
    max_age_s: float = setting(
        0.5, 'A model mask older than this (than the images) is not used.',
        unit='seconds', min=0.0, max=60.0)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class StereoStageConfig:
    """The stereo stage: matcher, then sub-pixel refinement of its disparity."""

    matcher: StereoConfig = field(default_factory=StereoConfig)
    refine_subpixel: bool = setting(
        True, 'Refine the matcher\'s disparity to sub-pixel by one local registration step '
        '(removes SGBM\'s pixel locking, ~5 cm of depth at 320x240).')
    subpixel: SubpixelConfig = field(default_factory=SubpixelConfig)
    region: StereoRegionConfig = field(default_factory=StereoRegionConfig)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class BackgroundConfig:
    """The learned colour background."""

    learn_frames: int = setting(
        3, 'background: frames with nobody in view learned as the background at start-up '
        '(a given background image replaces them; guided needs none).', unit='frames',
        min=1, max=1000, runtime=False)
    left_image: str = setting(
        '', 'Background image file of the left camera (PNG/JPG of the raw image size); '
        'empty = learn from the first frames (guided: around the person).', runtime=False)
    right_image: str = setting('', 'Background image file of the right camera.',
                               runtime=False)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class MedianConfig:
    """The running temporal median background."""

    window: int = setting(25, 'Frames in the running median background.', unit='frames',
                          min=3, max=200, runtime=False)
    every_n: int = setting(5, 'Add every n-th frame to the median window.', unit='frames',
                           min=1, max=1000, runtime=False)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class SilhouetteStageConfig:
    """The silhouette stage of one camera."""

    method: str = setting(
        'auto', 'How the person is found: auto = background learned from the empty pairs '
        'seen before the person (nothing person-sized in front of the scene in their '
        'disparity, the clicked pair not among them; at most background.learn_frames), '
        'guided when the first pair shows the person; guided = '
        'from the disparity at start, then around the fitted model\'s projection against a '
        'background learned outside it (no empty scene needed); background = colour model '
        'of an empty scene seen first; median = running temporal median.',
        choices=SILHOUETTE_METHODS, runtime=False)
    model_mask_max_age_s: float = setting(
        0.5, 'guided: the latest model mask is used when it is at most this much older than '
        'the images (else the silhouettes come without the model, from the disparity).',
        unit='seconds', min=0.0, max=60.0)
    guided: GuidedSilhouetteConfig = field(default_factory=GuidedSilhouetteConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    median: MedianConfig = field(default_factory=MedianConfig)
    color: ColorBackgroundConfig = field(default_factory=ColorBackgroundConfig)
    cleanup: CleanupConfig = field(default_factory=CleanupConfig)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class FloorConfig:
    """The floor plane found in the first clouds."""

    remove: bool = setting(
        False, 'Find the floor plane (RANSAC, near-horizontal for an upright camera) in '
        'the first clouds and drop its points (frame.floor_margin_m); off by default: on '
        'the rendered sequences it removed the soles and the track degraded.',
        runtime=False)
    tries: int = setting(10, 'Clouds searched for the floor before giving up.',
                         unit='clouds', min=1, max=10000, runtime=False)

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class InitConfig:
    """Where the track starts, and when a track whose person left is given up."""

    clicks_file: str = setting(
        '', 'clicks.yaml (DESIGN.md §5): start the track at the clicked pair (first frame '
        'with stamp >= stamp_ns); empty = /clicked_point or automatic.', runtime=False)
    clicks_max_delay_s: float = setting(
        0.5, 'The clicks file is used on the first frame after its stamp_ns only if that '
        'frame is at most this much later (else automatic initialisation; 0 = any delay).',
        unit='seconds', min=0.0, max=3600.0, runtime=False)
    click_order: tuple = setting(
        REQUIRED_CLICKS, 'Keypoints to click with RViz Publish Point (/clicked_point), in '
        'this order.', runtime=False)
    forget_after_frames: int = setting(
        15, 'Frames in a row with too few person points (the person left the view) after '
        'which the track is forgotten: the next ones are no_person, and the person\'s '
        'return starts a new track automatically (0 = coast for ever, lost).',
        unit='frames', min=0, max=100000)

    def __post_init__(self):
        check_settings(self)
