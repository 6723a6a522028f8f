"""The rendered person's own skeleton, its poses and the scripted motions.

This skeleton is deliberately independent of :mod:`bodyfit_ros.model`: the synthetic truth
must not come from the model the tracker fits.

Body frame (per joint, at rest): ``X`` = the person's left, ``Y`` = up, ``Z`` = forward
(right-handed). At rest the arms hang down (``-Y``) slightly abducted, the legs point down
and the feet forward. Joint rotations are products of elementary rotations; the right side
mirrors the left (rotations about ``Y`` and ``Z`` change sign).
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.synth.config import BodyShape, MotionSegment

#: Joints of the synthetic skeleton, parents before children.
JOINTS: tuple[str, ...] = (
    'pelvis', 'lumbar', 'chest', 'neck', 'head',
    'l_shoulder', 'l_elbow', 'l_wrist', 'r_shoulder', 'r_elbow', 'r_wrist',
    'l_hip', 'l_knee', 'l_ankle', 'r_hip', 'r_knee', 'r_ankle',
)
PARENTS: dict[str, str | None] = {
    'pelvis': None, 'lumbar': 'pelvis', 'chest': 'lumbar', 'neck': 'chest', 'head': 'neck',
    'l_shoulder': 'chest', 'l_elbow': 'l_shoulder', 'l_wrist': 'l_elbow',
    'r_shoulder': 'chest', 'r_elbow': 'r_shoulder', 'r_wrist': 'r_elbow',
    'l_hip': 'pelvis', 'l_knee': 'l_hip', 'l_ankle': 'l_knee',
    'r_hip': 'pelvis', 'r_knee': 'r_hip', 'r_ankle': 'r_knee',
}

#: Rotation from the body frame at yaw 0 (X left, Y up, Z forward, facing the camera) to
#: the camera optical frame (x right, y down, z forward): the person's left is image right.
R_CAMERA_BODY = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def rot_x(angle: float) -> np.ndarray:
    """Rotation about ``X`` by ``angle`` radians, shape (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation about ``Y`` by ``angle`` radians, shape (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about ``Z`` by ``angle`` radians, shape (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def joint_offsets(shape: BodyShape) -> dict[str, np.ndarray]:
    """Rest offsets of every joint from its parent, body frame, metres.

    Parameters
    ----------
    shape : BodyShape

    Returns
    -------
    dict of str to ndarray, shape (3,)
    """
    h = shape.height_m
    spine = shape.spine_ratio * h
    shoulder_drop = 0.034 * h
    offsets = {
        'pelvis': np.zeros(3),
        'lumbar': np.array([0.0, 0.12 * spine, -0.01]),
        'chest': np.array([0.0, 0.40 * spine, 0.0]),
        'neck': np.array([0.0, 0.48 * spine, 0.0]),
        'head': np.array([0.0, shape.neck_head_ratio * h, 0.012 * h / 1.75]),
    }
    for side, sign in (('l', 1.0), ('r', -1.0)):
        offsets[f'{side}_shoulder'] = np.array(
            [sign * shape.shoulder_width_ratio * h / 2, 0.48 * spine - shoulder_drop, -0.005])
        offsets[f'{side}_elbow'] = np.array([0.0, -shape.upper_arm_ratio * h, 0.0])
        offsets[f'{side}_wrist'] = np.array([0.0, -shape.forearm_ratio * h, 0.0])
        offsets[f'{side}_hip'] = np.array([sign * shape.hip_width_ratio * h / 2, 0.0, 0.0])
        offsets[f'{side}_knee'] = np.array([0.0, -shape.thigh_ratio * h, 0.0])
        offsets[f'{side}_ankle'] = np.array([0.0, -shape.shin_ratio * h, 0.0])
    return offsets


def _shoulder(flex, abd, twist, hadd, sign):
    # Horizontal adduction about the vertical, abduction in the frontal plane, flexion
    # forward, twist about the upper arm; mirrored for the right side.
    return rot_y(-sign * hadd) @ rot_z(sign * abd) @ rot_x(-flex) @ rot_y(sign * twist)


def local_rotations(angles: dict[str, float]) -> dict[str, np.ndarray]:
    """Local joint rotations from named angles (missing names are 0).

    Names: ``lumbar_flex``, ``lumbar_side``, ``lumbar_twist``, ``chest_flex``,
    ``chest_twist``, ``neck_flex``, ``head_flex``, ``head_yaw``; per side ``s`` in
    ``l``/``r``: ``s_sh_flex`` (arm forward), ``s_sh_abd`` (arm sideways, on top of the
    rest abduction), ``s_sh_twist``, ``s_sh_hadd`` (arm across the body), ``s_elbow``
    (flexion), ``s_hip_flex`` (thigh forward), ``s_hip_abd``, ``s_knee`` (flexion),
    ``s_ankle`` (toes up; the scripted motions set it to keep the soles level). The
    pelvis' forward tilt ``root_pitch`` is read by :func:`forward_kinematics`.

    Returns
    -------
    dict of str to ndarray, shape (3, 3)
        Rotation of each joint's frame relative to its parent's.
    """
    a = {k: float(v) for k, v in angles.items()}
    g = a.get
    rots = {
        'pelvis': np.eye(3),
        'lumbar': rot_x(g('lumbar_flex', 0.0)) @ rot_z(g('lumbar_side', 0.0))
        @ rot_y(g('lumbar_twist', 0.0)),
        'chest': rot_x(g('chest_flex', 0.0)) @ rot_y(g('chest_twist', 0.0)),
        'neck': rot_x(g('neck_flex', 0.0)),
        'head': rot_x(g('head_flex', 0.0)) @ rot_y(g('head_yaw', 0.0)),
    }
    for side, sign in (('l', 1.0), ('r', -1.0)):
        rots[f'{side}_shoulder'] = _shoulder(
            g(f'{side}_sh_flex', 0.0), np.radians(7.0) + g(f'{side}_sh_abd', 0.0),
            g(f'{side}_sh_twist', 0.0), g(f'{side}_sh_hadd', 0.0), sign)
        rots[f'{side}_elbow'] = rot_x(-(np.radians(8.0) + g(f'{side}_elbow', 0.0)))
        rots[f'{side}_wrist'] = np.eye(3)
        rots[f'{side}_hip'] = (rot_z(sign * (np.radians(2.0) + g(f'{side}_hip_abd', 0.0)))
                               @ rot_x(-g(f'{side}_hip_flex', 0.0)))
        rots[f'{side}_knee'] = rot_x(g(f'{side}_knee', 0.0))
        rots[f'{side}_ankle'] = rot_x(-g(f'{side}_ankle', 0.0))
    return rots


@dataclass(frozen=True)
class PosedSkeleton:
    """Global joint frames of one posed body in the left camera frame.

    Attributes
    ----------
    positions : dict of str to ndarray, shape (3,)
        Joint centres, metres, left camera optical frame.
    rotations : dict of str to ndarray, shape (3, 3)
        Joint frames (body axes X left, Y up, Z forward) in the camera frame.
    shape : BodyShape
    """

    positions: dict
    rotations: dict
    shape: BodyShape

    def keypoints(self) -> np.ndarray:
        """The 15 keypoints of :data:`bodyfit_ros.keypoints.KEYPOINT_NAMES`.

        Returns
        -------
        ndarray, shape (15, 3)
            Metres, left camera optical frame; ``pelvis`` is the midpoint of the hip
            centres, ``neck`` the base of the neck, ``head`` the head's centre.
        """
        p = self.positions
        out = []
        for name in KEYPOINT_NAMES:
            if name == 'pelvis':
                out.append(0.5 * (p['l_hip'] + p['r_hip']))
            else:
                out.append(p[name])
        return np.array(out)


def forward_kinematics(shape: BodyShape, angles: dict[str, float], yaw: float,
                       spot: np.ndarray, floor_y: float) -> PosedSkeleton:
    """Pose the skeleton and stand it on the floor at ``spot``.

    The lower ankle is put at ankle height above the floor (``y = floor_y`` in the camera
    frame, y down); horizontally the ankles are anchored so that the supporting foot stays
    where it stands at rest (a weighted anchor favouring the lower foot).

    Parameters
    ----------
    shape : BodyShape
    angles : dict of str to float
        See :func:`local_rotations`.
    yaw : float
        Turn about the vertical, radians; 0 faces the camera, positive turns to the
        person's left.
    spot : ndarray, shape (3,)
        Floor point (camera frame) under the midpoint of the feet at rest.
    floor_y : float
        The floor's y coordinate in the camera frame.
    """
    offsets = joint_offsets(shape)
    local = local_rotations(angles)
    R_yaw = R_CAMERA_BODY @ rot_y(yaw)
    R_root = R_yaw @ rot_x(float(angles.get('root_pitch', 0.0)))
    pos: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    for name in JOINTS:
        parent = PARENTS[name]
        if parent is None:
            rot[name] = R_root @ local[name]
            pos[name] = np.zeros(3)
        else:
            pos[name] = pos[parent] + rot[parent] @ offsets[name]
            rot[name] = rot[parent] @ local[name]
    # Stand on the floor: the lower ankle at ankle height (camera y points down) and the
    # feet anchored horizontally, the lower foot weighing most.
    ankle_h = shape.ankle_height_ratio * shape.height_m
    ankles = np.array([pos['l_ankle'], pos['r_ankle']])
    heights = -ankles[:, 1]
    weights = np.exp(-(heights - heights.min()) / 0.015)
    weights /= weights.sum()
    rest = np.array([R_yaw @ np.array([offsets['l_hip'][0], 0.0, 0.0]),
                     R_yaw @ np.array([offsets['r_hip'][0], 0.0, 0.0])])
    anchor = weights @ (ankles - rest)
    shift = np.asarray(spot, dtype=float) - anchor
    shift[1] = (floor_y - ankle_h) - ankles[:, 1].max()
    for name in pos:
        pos[name] = pos[name] + shift
    return PosedSkeleton(positions=pos, rotations=rot, shape=shape)


def _bump(u: float, ramp: float = 0.2) -> float:
    """Smooth 0 → 1 → 0 envelope over ``u`` in [0, 1], flat in the middle."""
    x = min(max(min(u, 1.0 - u) / ramp, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _window(u: float, start: float, stop: float) -> float:
    """Local parameter in [0, 1] of ``u`` inside ``[start, stop]`` (clipped)."""
    return min(max((u - start) / (stop - start), 0.0), 1.0)


def segment_pose(segment: MotionSegment, t_s: float) -> tuple[dict[str, float], float]:
    """Joint angles and yaw of one motion segment at ``t_s`` seconds into it.

    Returns
    -------
    angles : dict of str to float
    yaw : float
    """
    u = min(max(t_s / segment.duration_s, 0.0), 1.0)
    amp = segment.amplitude
    d = np.radians
    ang: dict[str, float] = {}
    yaw = 0.0
    if segment.kind == 'stand':
        ang['lumbar_side'] = d(3.0) * np.sin(2 * np.pi * u) * amp
        ang['head_yaw'] = d(10.0) * np.sin(2 * np.pi * u) * amp
    elif segment.kind == 'arms':
        # Both arms raised sideways over the head and lowered, then a right-hand wave.
        u1 = _window(u, 0.0, 0.45)
        raise_ = np.sin(np.pi * u1) ** 2 * amp
        ang['l_sh_abd'] = ang['r_sh_abd'] = d(150.0) * raise_
        ang['l_elbow'] = ang['r_elbow'] = d(10.0) * raise_
        u2 = _window(u, 0.45, 1.0)
        env = _bump(u2, 0.25) * amp
        wave_t = (u2 * segment.duration_s * 0.55)
        ang['r_sh_abd'] += d(85.0) * env
        ang['r_sh_twist'] = d(90.0) * env
        ang['r_elbow'] = ang.get('r_elbow', 0.0) + env * (d(80.0) + d(28.0) * np.sin(
            2 * np.pi * 2.2 * wave_t))
        ang['l_sh_flex'] = d(15.0) * env
        ang['head_yaw'] = -d(8.0) * env
    elif segment.kind == 'walk_turn':
        env = _bump(u, 0.15) * amp
        phase = 2 * np.pi * 0.9 * t_s
        left = max(0.0, np.sin(phase))
        right = max(0.0, -np.sin(phase))
        for side, step in (('l', left), ('r', right)):
            ang[f'{side}_hip_flex'] = d(40.0) * step * env
            ang[f'{side}_knee'] = d(70.0) * step * env
        ang['l_sh_flex'] = -d(22.0) * np.sin(phase) * env
        ang['r_sh_flex'] = d(22.0) * np.sin(phase) * env
        ang['l_elbow'] = ang['r_elbow'] = d(20.0) * env
        ang['lumbar_twist'] = d(5.0) * np.sin(phase) * env
        yaw = segment.turn_rad * np.sin(np.pi * u) ** 2 * (1.0 if amp > 0 else 0.0)
    elif segment.kind == 'walk_wave':
        # Several motions at once, each at a gentle pace: walking in place with a half
        # turn away and back, the right arm raised sideways into a slow wave, the left arm
        # swinging.
        env = _bump(u, 0.15) * amp
        phase = 2 * np.pi * 0.6 * t_s
        for side, step in (('l', max(0.0, np.sin(phase))), ('r', max(0.0, -np.sin(phase)))):
            ang[f'{side}_hip_flex'] = d(30.0) * step * env
            ang[f'{side}_knee'] = d(55.0) * step * env
        arm = _bump(u, 0.45) * amp
        ang['r_sh_abd'] = d(95.0) * arm
        ang['r_sh_twist'] = d(90.0) * arm
        ang['r_elbow'] = arm * (d(70.0) + d(20.0) * np.sin(2 * np.pi * 0.8 * t_s))
        ang['l_sh_flex'] = -d(18.0) * np.sin(phase) * env
        ang['l_elbow'] = d(15.0) * env
        yaw = segment.turn_rad * 0.5 * np.sin(np.pi * u) ** 2 * (1.0 if amp > 0 else 0.0)
    elif segment.kind == 'bend_squat':
        # Bending forward (a hip hinge plus a rounded back, arms hanging), then a squat
        # with the left arm forward for balance and the right arm across the chest.
        u1 = _window(u, 0.0, 0.42)
        bend = np.sin(np.pi * u1) ** 2 * amp
        ang['root_pitch'] = d(40.0) * bend
        ang['l_hip_flex'] = ang['r_hip_flex'] = d(40.0) * bend
        ang['lumbar_flex'] = d(20.0) * bend
        ang['chest_flex'] = d(15.0) * bend
        ang['neck_flex'] = -d(20.0) * bend
        ang['l_sh_flex'] = ang['r_sh_flex'] = d(70.0) * bend
        u2 = _window(u, 0.42, 1.0)
        squat = np.sin(np.pi * u2) ** 2 * amp
        cross = _bump(u2, 0.45) * amp
        ang['root_pitch'] += d(25.0) * squat
        ang['l_hip_flex'] += d(110.0) * squat
        ang['r_hip_flex'] += d(110.0) * squat
        ang['l_knee'] = ang['r_knee'] = d(110.0) * squat
        ang['l_hip_abd'] = ang['r_hip_abd'] = d(12.0) * squat
        ang['lumbar_flex'] += d(5.0) * squat
        ang['neck_flex'] -= d(20.0) * squat
        ang['l_sh_flex'] += d(75.0) * squat
        ang['r_sh_flex'] += d(80.0) * cross
        ang['r_sh_hadd'] = d(35.0) * cross
        ang['r_sh_twist'] = -d(80.0) * cross
        ang['r_elbow'] = d(100.0) * cross
    _keep_feet_flat(ang)
    return ang, yaw


def _keep_feet_flat(ang: dict[str, float]) -> None:
    # The sole's pitch is root_pitch - hip_flex + knee - ankle: keep it level.
    for side in ('l', 'r'):
        ang[f'{side}_ankle'] = (ang.get('root_pitch', 0.0) - ang.get(f'{side}_hip_flex', 0.0)
                                + ang.get(f'{side}_knee', 0.0))


def motion_pose(motion: tuple[MotionSegment, ...], t_s: float) -> tuple[dict[str, float],
                                                                     float]:
    """Joint angles and yaw of the whole motion at ``t_s`` seconds from its start."""
    start = 0.0
    for segment in motion:
        if t_s < start + segment.duration_s or segment is motion[-1]:
            return segment_pose(segment, t_s - start)
        start += segment.duration_s
    raise AssertionError('unreachable')
