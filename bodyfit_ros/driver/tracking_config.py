"""Settings of the tracking stage and of the whole one-process driver.

:class:`TrackingConfig` is ``tracker_node``'s stage; :class:`DriverConfig` holds the
three stages for the one-process path (``track_bag``, the benchmarks, ``refine_shape``).
"""

from dataclasses import dataclass, field

from bodyfit_ros.driver.config import (
    FloorConfig,
    InitConfig,
    SilhouetteStageConfig,
    StereoStageConfig,
)
from bodyfit_ros.fit.frame import FrameConfig
from bodyfit_ros.fit.tracker import TrackerConfig
from bodyfit_ros.settings import setting


@dataclass(frozen=True)
class TrackingConfig:
    """The tracking stage: observations, floor, initialisation, the tracker."""

    frame: FrameConfig = field(default_factory=FrameConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    floor: FloorConfig = field(default_factory=FloorConfig)
    init: InitConfig = field(default_factory=InitConfig)


@dataclass(frozen=True)
class DriverConfig:
    """All stages, for the one-process path (raw stereo pairs in)."""

    stereo: StereoStageConfig = field(default_factory=StereoStageConfig)
    silhouettes: SilhouetteStageConfig = field(default_factory=SilhouetteStageConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    use_silhouettes: bool = setting(
        True, 'Extract silhouettes and use them (false: stereo points only).',
        runtime=False)
