"""The per-frame driver: one program for every frame, live and offline.

``tracker_node`` runs :class:`TrackingDriver` on the clouds and silhouettes it receives
(and publishes the body's projection, :func:`model_masks`, for the silhouettes);
``stereo_node`` and ``silhouette_node`` run the stages of :mod:`.stages`;
``track_bag``, the benchmarks and the batch refinement run :class:`StereoFrameDriver`,
the same stages and driver in one process. Every frame ends in a :class:`FrameResult`
whose status (:class:`~bodyfit_ros.fit.tracker.TrackState`) means the same in every mode.

The names below are loaded on first use, so a node that needs only the camera stages
(:mod:`.config`, :mod:`.stages`) does not import the fitter.
"""

import importlib

#: Where each exported name lives.
_EXPORTS = {
    'BackgroundConfig': 'config', 'FloorConfig': 'config', 'InitConfig': 'config',
    'MedianConfig': 'config', 'SilhouetteStageConfig': 'config',
    'StereoStageConfig': 'config',
    'DriverConfig': 'tracking_config', 'TrackingConfig': 'tracking_config',
    'CameraSilhouette': 'stages', 'StereoStage': 'stages', 'cloud_as_published': 'stages',
    'organize_cloud': 'stages', 'read_background_image': 'stages',
    'GuidedSilhouetteStage': 'stages', 'ModelMaskUse': 'stages', 'model_masks': 'stages',
    'PairResult': 'stereo_driver', 'StereoFrameDriver': 'stereo_driver',
    'FrameResult': 'tracking', 'Problem': 'tracking', 'Severity': 'tracking',
    'TrackingDriver': 'tracking',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.{_EXPORTS[name]}'), name)
