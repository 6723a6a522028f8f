"""The per-frame driver: one program for every frame, live and offline.

``tracker_node`` runs :class:`TrackingDriver` on the clouds and silhouettes it receives
(and publishes the body's projection, :func:`model_masks`, for the silhouettes);
``stereo_node`` and ``silhouette_node`` run the stages of :mod:`.stages`
(:class:`GuidedSilhouetteStage` by default: no empty scene needed);
``track_bag``, the benchmarks and the coming batch refinement run
:class:`StereoFrameDriver`, the same stages and driver in one process. Every frame ends
in a :class:`FrameResult` whose status (:class:`~bodyfit_ros.fit.tracker.TrackState`)
means the same in every mode.
"""

from bodyfit_ros.driver.config import (
    BackgroundConfig,
    DriverConfig,
    FloorConfig,
    InitConfig,
    MedianConfig,
    SilhouetteStageConfig,
    StereoStageConfig,
    TrackingConfig,
)
from bodyfit_ros.driver.stages import (
    CameraSilhouette,
    GuidedSilhouetteStage,
    ModelMaskUse,
    StereoStage,
    cloud_as_published,
    model_masks,
    organize_cloud,
)
from bodyfit_ros.driver.stereo_driver import PairResult, StereoFrameDriver
from bodyfit_ros.driver.tracking import FrameResult, Problem, Severity, TrackingDriver

__all__ = [
    'BackgroundConfig', 'CameraSilhouette', 'DriverConfig', 'FloorConfig', 'FrameResult',
    'GuidedSilhouetteStage', 'InitConfig', 'MedianConfig', 'ModelMaskUse', 'PairResult',
    'Problem', 'Severity', 'SilhouetteStageConfig', 'StereoFrameDriver', 'StereoStage',
    'StereoStageConfig', 'TrackingConfig', 'TrackingDriver', 'cloud_as_published',
    'model_masks', 'organize_cloud',
]
