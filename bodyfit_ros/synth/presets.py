"""Named test sequences for the silhouette stage (issue 13): people in view from frame 0.

Each preset is a :class:`SequenceConfig`; :func:`silhouette_presets` gives all of them at
one image size, with or without an empty lead-in, so a benchmark compares the two on the
same motion. The sequences are rendered on demand (no data files).

- ``plain``: the default room (wall with posters, tiled floor), arms raised and waved;
- ``clutter``: a cluttered wall of many colours (the clothes' colours among them);
- ``camouflage``: the cluttered wall, and clothes printed with the same pattern;
- ``still``: the cluttered wall; the person stands still for 2 s, then raises the arms
  (what lies behind a still person is never seen).
"""

from dataclasses import replace

from bodyfit_ros.errors import InputError
from bodyfit_ros.synth.config import MotionSegment, SceneConfig, SequenceConfig, StereoRigConfig

#: Preset names, in the order :func:`silhouette_presets` yields them.
PRESET_NAMES = ('plain', 'clutter', 'camouflage', 'still')


def silhouette_preset(name: str, width_px: int = 320, height_px: int = 240,
                      empty_frames: int = 0, duration_s: float = 2.0,
                      seed: int = 0) -> SequenceConfig:
    """One preset sequence.

    Parameters
    ----------
    name : str
        One of :data:`PRESET_NAMES`.
    width_px, height_px : int
        Image size (the focal length scales with the width).
    empty_frames : int
        Leading frames with nobody in view (0 = the person is there from the first frame).
    duration_s : float
        Length of the motion after the lead-in, seconds (``still`` adds its 2 s stand).
    seed : int

    Returns
    -------
    SequenceConfig
    """
    rig = StereoRigConfig(width_px=width_px, height_px=height_px)
    clutter = SceneConfig(wall_style='clutter')
    motion = (MotionSegment('arms', duration_s),)
    if name == 'plain':
        scene = SceneConfig()
    elif name == 'clutter':
        scene = clutter
    elif name == 'camouflage':
        scene = replace(clutter, clothing='like_wall')
    elif name == 'still':
        scene = clutter
        motion = (MotionSegment('stand', 2.0, amplitude=0.0),) + motion
    else:
        raise InputError(f'unknown preset {name!r}; expected one of {", ".join(PRESET_NAMES)}')
    return SequenceConfig(motion=motion, rig=rig, scene=scene, fps=15.0,
                          empty_frames=empty_frames, seed=seed)


def silhouette_presets(width_px: int = 320, height_px: int = 240, empty_frames: int = 0,
                       duration_s: float = 2.0):
    """All presets at one size: yields ``(name, SequenceConfig)``."""
    for name in PRESET_NAMES:
        yield name, silhouette_preset(name, width_px, height_px, empty_frames, duration_s)
