"""Configuration of a synthetic stereo sequence (frozen dataclasses, units in the names).

The defaults give a 320x240, 15 fps stereo pair with a 12 cm baseline and mild barrel
distortion, looking level at a 1.75 m person standing 2.7 m away in front of a textured
wall, on a tiled floor.
"""

from dataclasses import dataclass, field

from bodyfit_ros.errors import InputError

#: Wall patterns of :class:`SceneConfig`: ``'posters'`` (a plain wall with three posters) or
#: ``'clutter'`` (shelves, boxes and prints of many colours and contrasts).
WALL_STYLES = ('posters', 'clutter')
#: Clothing of :class:`SceneConfig`: ``'default'`` (red striped shirt, blue trousers) or
#: ``'like_wall'`` (shirt and trousers printed with the clutter wall's colours).
CLOTHING_STYLES = ('default', 'like_wall')

#: Motion kinds understood by :class:`MotionSegment`.
MOTION_KINDS = ('stand', 'arms', 'walk_turn', 'bend_squat', 'walk_wave')


@dataclass(frozen=True)
class BodyShape:
    """Proportions of the rendered person (its own skeleton, not the metaball model).

    Segment lengths are ``ratio * height_m``; the radii of the body parts scale with
    ``height_m / 1.75`` and the two width factors.

    Attributes
    ----------
    height_m : float
        Nominal stature in metres (standing, top of the head above the floor).
    spine_ratio : float
        Pelvis (midpoint of the hip centres) to the base of the neck.
    neck_head_ratio : float
        Base of the neck to the centre of the head.
    upper_arm_ratio, forearm_ratio : float
        Shoulder to elbow centre, elbow to wrist centre.
    thigh_ratio, shin_ratio : float
        Hip to knee centre, knee to ankle centre.
    shoulder_width_ratio, hip_width_ratio : float
        Distance between the two shoulder centres, between the two hip centres.
    ankle_height_ratio : float
        Height of the ankle centre above the sole.
    torso_width_scale, limb_width_scale : float
        Girth multipliers of the torso/pelvis/neck and of the arms/legs.
    """

    height_m: float = 1.75
    spine_ratio: float = 0.32
    neck_head_ratio: float = 0.083
    upper_arm_ratio: float = 0.17
    forearm_ratio: float = 0.145
    thigh_ratio: float = 0.246
    shin_ratio: float = 0.246
    shoulder_width_ratio: float = 0.2
    hip_width_ratio: float = 0.1
    ankle_height_ratio: float = 0.04
    torso_width_scale: float = 1.0
    limb_width_scale: float = 1.0

    def __post_init__(self):
        for name, value in vars(self).items():
            if not (float(value) > 0.0 and float(value) < 1e3):
                raise InputError(f'BodyShape.{name} must be positive and finite, got {value}')
        if not 1.0 <= self.height_m <= 2.3:
            raise InputError(f'BodyShape.height_m must lie in [1.0, 2.3], got {self.height_m}')


@dataclass(frozen=True)
class MotionSegment:
    """One piece of the performed motion; segments are played one after the other.

    Every segment starts and ends in the rest pose, so any sequence of them is smooth.

    Attributes
    ----------
    kind : str
        ``'stand'`` (idle sway), ``'arms'`` (both arms raised sideways over the head, then a
        right-hand wave), ``'walk_turn'`` (walking in place while turning away and back) or
        ``'bend_squat'`` (bending forward, then a squat with the right arm across the
        chest) or ``'walk_wave'`` (walking in place with a half turn while the right arm
        waves, all at once and at a gentler pace: the bundled demo's first part).
    duration_s : float
        Length of the segment in seconds.
    amplitude : float
        Multiplier of the segment's joint-angle amplitudes (1 = the nominal motion).
    turn_rad : float
        For ``'walk_turn'``: the largest yaw reached (positive = turning to the person's
        left); ``'walk_wave'`` turns half as far.
    """

    kind: str
    duration_s: float
    amplitude: float = 1.0
    turn_rad: float = 1.2

    def __post_init__(self):
        if self.kind not in MOTION_KINDS:
            raise InputError(f'unknown motion kind {self.kind!r}; expected one of '
                             f'{", ".join(MOTION_KINDS)}')
        if not self.duration_s > 0.0:
            raise InputError(f'MotionSegment.duration_s must be positive, got '
                             f'{self.duration_s}')
        if not 0.0 <= self.amplitude <= 1.5:
            raise InputError(f'MotionSegment.amplitude must lie in [0, 1.5], got '
                             f'{self.amplitude}')


#: The default motion: a mix of all three required motions.
DEFAULT_MOTION: tuple[MotionSegment, ...] = (
    MotionSegment('arms', 2.0),
    MotionSegment('walk_turn', 2.4),
    MotionSegment('bend_squat', 2.4),
)


@dataclass(frozen=True)
class StereoRigConfig:
    """The stereo pair: raw (distorted) cameras and the rectified geometry.

    The left camera's optical frame is the reference: its rectification rotation is the
    identity, so the rectified left frame (the frame of a stereo point cloud) *is* the
    raw left optical frame that the truth keypoints are given in. The right camera sits
    ``baseline_m`` along the left camera's x axis and is slightly rotated
    (``right_rotation_rad``, a rotation vector), so rectifying it is exercised.

    Attributes
    ----------
    width_px, height_px : int
        Image size.
    focal_length_px : float or None
        Raw focal length of the left camera; ``None`` means ``0.78 * width_px`` (about
        65 degrees horizontal field of view).
    baseline_m : float
        Distance between the optical centres.
    left_distortion, right_distortion : tuple of 5 float
        plumb_bob coefficients ``(k1, k2, p1, p2, k3)`` of the raw images.
    right_focal_scale : float
        The right camera's raw focal length relative to the left one.
    right_principal_offset_px : tuple of 2 float
        Offset of the right camera's principal point from the image centre.
    right_rotation_rad : tuple of 3 float
        Rotation vector of the right camera relative to the left one.
    camera_height_m : float
        Height of the optical centres above the floor (the cameras look level).
    """

    width_px: int = 320
    height_px: int = 240
    focal_length_px: float | None = None
    baseline_m: float = 0.12
    left_distortion: tuple[float, float, float, float, float] = (-0.06, 0.015, 4e-4,
                                                                 -3e-4, 0.0)
    right_distortion: tuple[float, float, float, float, float] = (-0.05, 0.01, -3e-4,
                                                                  2e-4, 0.0)
    right_focal_scale: float = 1.01
    right_principal_offset_px: tuple[float, float] = (1.5, -1.0)
    right_rotation_rad: tuple[float, float, float] = (0.004, -0.006, 0.003)
    camera_height_m: float = 1.15

    def __post_init__(self):
        if int(self.width_px) < 32 or int(self.height_px) < 24:
            raise InputError(f'image size must be at least 32x24, got '
                             f'{self.width_px}x{self.height_px}')
        if self.focal_length_px is not None and not self.focal_length_px > 0:
            raise InputError(f'focal_length_px must be positive, got {self.focal_length_px}')
        if not 0.0 < self.baseline_m < 2.0:
            raise InputError(f'baseline_m must lie in (0, 2), got {self.baseline_m}')
        for name in ('left_distortion', 'right_distortion'):
            if len(getattr(self, name)) != 5:
                raise InputError(f'{name} needs 5 plumb_bob coefficients, got '
                                 f'{len(getattr(self, name))}')
        if not 0.0 < self.camera_height_m < 3.0:
            raise InputError(f'camera_height_m must lie in (0, 3), got '
                             f'{self.camera_height_m}')

    @property
    def focal_px(self) -> float:
        """The left camera's raw focal length in pixels."""
        return float(self.focal_length_px if self.focal_length_px is not None
                     else 0.78 * self.width_px)


@dataclass(frozen=True)
class SceneConfig:
    """Where the person stands, the room, the light and the sensor.

    Attributes
    ----------
    person_distance_m : float
        Depth of the spot the person stands on (left camera z).
    person_lateral_m : float
        Lateral offset of that spot (left camera x).
    wall_distance_m : float
        Depth of the textured back wall.
    light_direction : tuple of 3 float
        Direction *towards* the light in the left camera frame (normalised internally).
    ambient : float
        Ambient share of the Lambertian shading.
    noise_sigma : float
        Standard deviation of the additive sensor noise, in grey levels (0-255).
    blur_sigma_px : float
        Optical blur (Gaussian sigma) before the noise; 0 disables it.
    right_gain : float
        Brightness gain of the right camera relative to the left one.
    wall_style : str
        One of :data:`WALL_STYLES`.
    clothing : str
        One of :data:`CLOTHING_STYLES`.
    """

    person_distance_m: float = 2.7
    person_lateral_m: float = 0.0
    wall_distance_m: float = 4.6
    light_direction: tuple[float, float, float] = (-0.35, -0.75, -0.55)
    ambient: float = 0.35
    noise_sigma: float = 2.0
    blur_sigma_px: float = 0.5
    right_gain: float = 1.03
    wall_style: str = 'posters'
    clothing: str = 'default'

    def __post_init__(self):
        if self.wall_style not in WALL_STYLES:
            raise InputError(f'unknown wall_style {self.wall_style!r}; expected one of '
                             f'{", ".join(WALL_STYLES)}')
        if self.clothing not in CLOTHING_STYLES:
            raise InputError(f'unknown clothing {self.clothing!r}; expected one of '
                             f'{", ".join(CLOTHING_STYLES)}')
        if not 0.8 < self.person_distance_m < self.wall_distance_m - 0.5:
            raise InputError(f'person_distance_m must lie in (0.8, wall_distance_m - 0.5), '
                             f'got {self.person_distance_m}')
        if not self.noise_sigma >= 0 or not self.blur_sigma_px >= 0:
            raise InputError('noise_sigma and blur_sigma_px must be >= 0')


@dataclass(frozen=True)
class SequenceConfig:
    """Everything that defines a synthetic sequence; equal configs give equal bytes.

    Attributes
    ----------
    body : BodyShape
    motion : tuple of MotionSegment
        Played in order after the empty frames.
    rig : StereoRigConfig
    scene : SceneConfig
    fps : float
        Frame rate; frame ``i`` has stamp ``start_stamp_ns + round(i * 1e9 / fps)``.
    empty_frames : int
        Leading frames with nobody in view (for background learning).
    seed : int
        Seeds the textures, the sensor noise and the click noise.
    start_stamp_ns : int
        Header stamp of frame 0.
    max_frames : int or None
        Cut the sequence after this many frames (``None``: the whole motion).
    """

    body: BodyShape = field(default_factory=BodyShape)
    motion: tuple[MotionSegment, ...] = DEFAULT_MOTION
    rig: StereoRigConfig = field(default_factory=StereoRigConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    fps: float = 15.0
    empty_frames: int = 5
    seed: int = 0
    start_stamp_ns: int = 1_700_000_000_000_000_000
    max_frames: int | None = None

    def __post_init__(self):
        if not 1.0 <= self.fps <= 240.0:
            raise InputError(f'fps must lie in [1, 240], got {self.fps}')
        if int(self.empty_frames) < 0:
            raise InputError(f'empty_frames must be >= 0, got {self.empty_frames}')
        if not self.motion:
            raise InputError('motion needs at least one MotionSegment')
        if self.max_frames is not None and int(self.max_frames) < 1:
            raise InputError(f'max_frames must be >= 1, got {self.max_frames}')
        object.__setattr__(self, 'motion', tuple(self.motion))

    @property
    def motion_duration_s(self) -> float:
        """Total duration of the motion segments in seconds."""
        return float(sum(seg.duration_s for seg in self.motion))

    @property
    def frame_count(self) -> int:
        """Number of frames of the sequence (empty frames included)."""
        count = int(self.empty_frames) + int(round(self.motion_duration_s * self.fps))
        return count if self.max_frames is None else min(count, int(self.max_frames))
