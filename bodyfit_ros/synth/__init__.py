"""Synthetic stereo sequences of a textured person with exact ground truth.

The rendered body is *not* the metaball model of :mod:`bodyfit_ros.model`: it is made of
tapered capsules (round cones) and ellipsoids on its own skeleton
(:mod:`bodyfit_ros.synth.skeleton`), ray cast exactly with numpy/OpenCV (no OpenGL). The
clothing is textured in body-part coordinates (so the pattern moves with the body), the
skin weakly; the room has a textured wall and a tiled floor; shading is Lambertian; the
sensor adds blur and noise; the raw images carry plumb_bob lens distortion.

Stable API
----------
``render_sequence(config=None) -> SyntheticSequence``
    Render every frame of a :class:`SequenceConfig` (in memory).
``StereoRenderer(config)``
    ``.render_frame(index)``, ``.skeleton(index)``, ``.calibration``, ``.stamp_ns(index)``,
    ``.background(side)``, ``.left_camera`` / ``.right_camera`` (``RawCamera`` with
    ``project(points) -> (N, 2)`` raw pixels).
``segment_lengths(shape) -> dict``
    True segment lengths (metres) for ``bodyfit_ros.keypoints.SEGMENTS``.

Per frame (:class:`SyntheticFrame`): ``index``, ``stamp_ns``, ``left_raw`` / ``right_raw``
(H, W, 3) uint8 RGB raw (distorted) images, ``left_mask`` / ``right_mask`` (H, W) bool true
person pixels of the raw images, ``left_depth`` / ``right_depth`` (H, W) float32 depth z in
metres of the person in each raw camera (``inf`` off the person), ``left_scene_depth`` /
``right_scene_depth`` the depth of the nearest surface (finite everywhere), ``keypoints``
(15, 3) metres in the left optical frame in ``KEYPOINT_NAMES`` order, or ``None`` in the
leading empty frames.

Per sequence (:class:`SyntheticSequence`): ``config``, ``calibration = (left, right)``
(:class:`bodyfit_ros.vision.calibration.CameraCalibration`: raw K and D, rectified R and
P, frame ids ``stereo_left_optical_frame`` / ``stereo_right_optical_frame``), ``frames``,
``segment_lengths``, ``left_background`` / ``right_background`` (the empty room, noise
free), ``first_person_frame``.

Frames: the left raw optical frame is the reference. The rectification keeps it
(``R_left = I``), so the rectified left frame — the frame of a stereo point cloud — equals
the frame of the truth keypoints. The right camera sits ``baseline_m`` along the left
camera's x axis with a small rotation and its own intrinsics and distortion.

Example
-------
>>> from bodyfit_ros.synth import MotionSegment, SequenceConfig, render_sequence
>>> seq = render_sequence(SequenceConfig(motion=(MotionSegment('arms', 1.0),),
...                                      empty_frames=2))
>>> seq.frames[5].left_raw.shape
(240, 320, 3)
"""

from bodyfit_ros.synth.config import (
    DEFAULT_MOTION,
    MOTION_KINDS,
    BodyShape,
    MotionSegment,
    SceneConfig,
    SequenceConfig,
    StereoRigConfig,
)
from bodyfit_ros.synth.render import (
    StereoRenderer,
    SyntheticFrame,
    SyntheticSequence,
    render_sequence,
    segment_lengths,
)
from bodyfit_ros.synth.rig import LEFT_FRAME, RIGHT_FRAME, RawCamera, build_rig

__all__ = [
    'BodyShape', 'DEFAULT_MOTION', 'LEFT_FRAME', 'MOTION_KINDS', 'MotionSegment',
    'RIGHT_FRAME', 'RawCamera', 'SceneConfig', 'SequenceConfig', 'StereoRenderer',
    'StereoRigConfig', 'SyntheticFrame', 'SyntheticSequence', 'build_rig',
    'render_sequence', 'segment_lengths',
]
