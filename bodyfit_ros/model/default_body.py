"""The default adult human (about 1.75 m): 36 DoF, 15 body parts, 55 metaballs.

Body frame (rest pose, all DoF 0): x forward (the facing direction), y the person's left,
z up, metres, origin at the midpoint of the hip centres (the ``pelvis`` keypoint). The
person stands upright with the arms down and abducted by :data:`ARM_ABDUCTION_RAD` (an
A-pose, so arm and torso skin stay apart); soles at z = -0.92 m, top of the head at
z = +0.835 m (1.755 m tall).

Root (the six global DoF, in this chain order)::

    T_world_pelvis = Trans(root_tx, root_ty, root_tz) @ R_UP
                     @ Rz(root_yaw) @ Ry(root_pitch) @ Rx(root_roll)

``R_UP`` (``rest_rpy`` of ``root_yaw``) turns the body frame upright in a camera optical
frame (x right, y down, z forward): at zero angles the body's z is the camera's -y (up),
its x the camera's +z (the person faces away from the camera); ``root_yaw = pi`` faces the
camera. Yaw is about the vertical, so the usual poses stay far from the gimbal lock at
``root_pitch = +-pi/2`` (a person lying down). A z-up world can use a model whose
``root_yaw`` has ``rest_rpy = 0`` (see :func:`default_body`).

Joints (each a 1-DoF revolute joint; a group shares one position, chain order as listed;
axes are in the frame of the joint, which at rest is parallel to the body frame except
the A-pose tilt of the arms; right-side axes mirror the left ones so that ranges are the
same on both sides)::

    waist (+y, forward bend), r_waist (+x, lean to the left), y_waist (+z, twist left)
    p_head (+y, nod forward), r_head (+x), y_head (+z, look left)
    l_p_shoulder (-y, raise arm forward), l_r_shoulder (+x, abduct), l_y_shoulder (+z)
    l_elbow (-y, flex), l_p_wrist (+y), l_r_wrist (+x)
    l_p_hip (-y, flex: thigh forward), l_r_hip (+x, abduct), l_y_hip (+z)
    l_knee (+y, flex: shin backward), l_p_ankle (+y, toes down), l_r_ankle (+x)
    r_*: axes mirrored (x -> -x, z -> -z), same ranges.

Segment lengths at unit shape: spine (pelvis-neck) 0.557 m, neck-head 0.171 m, upper arm
0.31 m, forearm 0.25 m, thigh 0.42 m, shin 0.42 m, shoulder width 0.37 m, hip width
0.176 m.

Skin level: ``T = exp(-2)``, so a lone metaball's skin is exactly its ellipsoid with
radii ``l`` (d = 1); the radii below are chosen with the blending of neighbours in mind.
"""

import numpy as np

from bodyfit_ros.model.body import BodyModel, KeypointDef, Part
from bodyfit_ros.model.skeleton import Skeleton

#: A-pose: the arms hang abducted by this angle at rest, radians (about 23 degrees).
ARM_ABDUCTION_RAD = 0.40
#: Rest rotation of the root that stands the body frame upright in a camera optical frame.
R_UP_RPY = (0.0, -np.pi / 2, np.pi / 2)

_ROOT_LIMIT_M = 50.0

# name, parent, revolute, axis (left side), offset (left side), rest_rpy, lower, upper
_SPINE_AND_HEAD = [
    ('waist', 'root_roll', (0, 1, 0), (-0.02, 0, 0.10), (0, 0, 0), -0.50, 1.50),
    ('r_waist', 'waist', (1, 0, 0), (0, 0, 0), (0, 0, 0), -0.60, 0.60),
    ('y_waist', 'r_waist', (0, 0, 1), (0, 0, 0), (0, 0, 0), -0.80, 0.80),
    ('p_head', 'y_waist', (0, 1, 0), (-0.03, 0, 0.455), (0, 0, 0), -0.80, 1.00),
    ('r_head', 'p_head', (1, 0, 0), (0, 0, 0), (0, 0, 0), -0.70, 0.70),
    ('y_head', 'r_head', (0, 0, 1), (0, 0, 0), (0, 0, 0), -1.30, 1.30),
]
_LEFT_LIMBS = [
    ('l_p_shoulder', 'y_waist', (0, -1, 0), (-0.02, 0.185, 0.405),
     (ARM_ABDUCTION_RAD, 0, 0), -1.00, 3.10),
    ('l_r_shoulder', 'l_p_shoulder', (1, 0, 0), (0, 0, 0), (0, 0, 0), -0.80, 2.70),
    ('l_y_shoulder', 'l_r_shoulder', (0, 0, 1), (0, 0, 0), (0, 0, 0), -1.60, 1.60),
    ('l_elbow', 'l_y_shoulder', (0, -1, 0), (0, 0, -0.31), (0, 0, 0), -0.10, 2.60),
    ('l_p_wrist', 'l_elbow', (0, 1, 0), (0, 0, -0.25), (0, 0, 0), -0.50, 0.50),
    ('l_r_wrist', 'l_p_wrist', (1, 0, 0), (0, 0, 0), (0, 0, 0), -1.20, 1.20),
    ('l_p_hip', 'root_roll', (0, -1, 0), (0, 0.088, 0), (0, 0, 0), -0.50, 2.10),
    ('l_r_hip', 'l_p_hip', (1, 0, 0), (0, 0, 0), (0, 0, 0), -0.50, 0.90),
    ('l_y_hip', 'l_r_hip', (0, 0, 1), (0, 0, 0), (0, 0, 0), -0.70, 0.70),
    ('l_knee', 'l_y_hip', (0, 1, 0), (0, 0, -0.42), (0, 0, 0), -0.10, 2.40),
    ('l_p_ankle', 'l_knee', (0, 1, 0), (0, 0, -0.42), (0, 0, 0), -0.60, 0.90),
    ('l_r_ankle', 'l_p_ankle', (1, 0, 0), (0, 0, 0), (0, 0, 0), -0.40, 0.40),
]

# Part name, joint of its frame, segment axis, metaballs (centre, radii) in the part frame.
_PARTS = [
    ('pelvis', 'root_roll', 2, [
        ((-0.01, 0.0, 0.03), (0.11, 0.15, 0.09)),
        ((-0.03, 0.075, -0.04), (0.10, 0.09, 0.09)),
        ((0.03, 0.0, 0.07), (0.08, 0.12, 0.07)),
    ]),
    ('torso', 'y_waist', 2, [
        ((0.0, 0.0, 0.05), (0.10, 0.14, 0.09)),
        ((0.03, 0.0, 0.12), (0.09, 0.13, 0.09)),
        ((0.0, 0.0, 0.22), (0.10, 0.15, 0.10)),
        ((0.03, 0.07, 0.30), (0.08, 0.08, 0.08)),
        ((-0.04, 0.0, 0.32), (0.07, 0.13, 0.09)),
        ((-0.01, 0.12, 0.38), (0.06, 0.07, 0.05)),
        ((-0.02, 0.0, 0.42), (0.06, 0.09, 0.04)),
    ]),
    ('head', 'y_head', 2, [
        ((0.0, 0.0, 0.05), (0.05, 0.05, 0.06)),
        ((0.02, 0.0, 0.17), (0.10, 0.08, 0.11)),
        ((0.06, 0.0, 0.12), (0.06, 0.06, 0.06)),
    ]),
    ('l_upper_arm', 'l_y_shoulder', 2, [
        ((0.0, 0.0, -0.03), (0.05, 0.05, 0.07)),
        ((0.0, 0.0, -0.13), (0.045, 0.045, 0.08)),
        ((0.0, 0.0, -0.22), (0.042, 0.042, 0.08)),
        ((0.0, 0.0, -0.30), (0.038, 0.038, 0.05)),
    ]),
    ('l_forearm', 'l_elbow', 2, [
        ((0.0, 0.0, -0.05), (0.042, 0.042, 0.07)),
        ((0.0, 0.0, -0.13), (0.037, 0.035, 0.07)),
        ((0.0, 0.0, -0.21), (0.03, 0.027, 0.06)),
    ]),
    ('l_hand', 'l_r_wrist', 2, [
        ((0.0, 0.0, -0.06), (0.045, 0.02, 0.05)),
        ((0.0, 0.0, -0.14), (0.04, 0.015, 0.05)),
    ]),
    ('l_thigh', 'l_y_hip', 2, [
        ((0.0, 0.0, -0.07), (0.085, 0.085, 0.10)),
        ((0.0, 0.0, -0.19), (0.07, 0.07, 0.10)),
        ((0.0, 0.0, -0.31), (0.058, 0.058, 0.08)),
        ((0.01, 0.0, -0.40), (0.05, 0.05, 0.05)),
    ]),
    ('l_shin', 'l_knee', 2, [
        ((-0.01, 0.0, -0.08), (0.054, 0.054, 0.10)),
        ((-0.005, 0.0, -0.20), (0.046, 0.046, 0.09)),
        ((0.0, 0.0, -0.33), (0.033, 0.033, 0.07)),
        ((0.0, 0.0, -0.41), (0.032, 0.034, 0.04)),
    ]),
    ('l_foot', 'l_r_ankle', 0, [
        ((-0.02, 0.0, -0.045), (0.045, 0.035, 0.035)),
        ((0.06, 0.0, -0.05), (0.06, 0.04, 0.03)),
        ((0.15, 0.0, -0.06), (0.05, 0.045, 0.02)),
    ]),
]


def _mirror(name: str) -> str:
    return 'r_' + name[2:] if name.startswith('l_') else name


def _mirror_axis(a):
    return (-a[0], a[1], -a[2])


def _mirror_point(p):
    return (p[0], -p[1], p[2])


def _mirror_rpy(r):
    return (-r[0], r[1], -r[2])


def _joints(upright: bool):
    rows = [
        ('root_tx', None, False, (1, 0, 0), (0, 0, 0), (0, 0, 0), -_ROOT_LIMIT_M, _ROOT_LIMIT_M),
        ('root_ty', 'root_tx', False, (0, 1, 0), (0, 0, 0), (0, 0, 0),
         -_ROOT_LIMIT_M, _ROOT_LIMIT_M),
        ('root_tz', 'root_ty', False, (0, 0, 1), (0, 0, 0), (0, 0, 0),
         -_ROOT_LIMIT_M, _ROOT_LIMIT_M),
        ('root_yaw', 'root_tz', True, (0, 0, 1), (0, 0, 0),
         R_UP_RPY if upright else (0, 0, 0), -2 * np.pi, 2 * np.pi),
        ('root_pitch', 'root_yaw', True, (0, 1, 0), (0, 0, 0), (0, 0, 0),
         -np.pi / 2, np.pi / 2),
        ('root_roll', 'root_pitch', True, (1, 0, 0), (0, 0, 0), (0, 0, 0),
         -2 * np.pi, 2 * np.pi),
    ]
    rows += [(n, p, True, a, o, r, lo, hi) for n, p, a, o, r, lo, hi in _SPINE_AND_HEAD]
    arms = [r for r in _LEFT_LIMBS if 'shoulder' in r[0] or 'elbow' in r[0] or 'wrist' in r[0]]
    legs = [r for r in _LEFT_LIMBS if r not in arms]
    for block in (arms, legs):
        rows += [(n, p, True, a, o, r, lo, hi) for n, p, a, o, r, lo, hi in block]
        rows += [(_mirror(n), _mirror(p), True, _mirror_axis(a), _mirror_point(o),
                  _mirror_rpy(r), lo, hi) for n, p, a, o, r, lo, hi in block]
    return rows


def _parts():
    out = []
    left = [p for p in _PARTS if p[0].startswith('l_')]
    centre = [p for p in _PARTS if not p[0].startswith('l_')]
    arms = [p for p in left if p[0] in ('l_upper_arm', 'l_forearm', 'l_hand')]
    legs = [p for p in left if p not in arms]
    for name, joint, axis, balls in centre:
        if name == 'pelvis':      # the two buttocks, mirrored
            balls = balls + [(_mirror_point(balls[1][0]), balls[1][1])]
        if name == 'torso':       # chest and shoulder balls on both sides
            balls = balls + [(_mirror_point(balls[3][0]), balls[3][1]),
                             (_mirror_point(balls[5][0]), balls[5][1])]
        out.append((name, joint, axis, balls))
    for block in (arms, legs):
        out += block
        out += [(_mirror(n), _mirror(j), a, [(_mirror_point(c), r) for c, r in b])
                for n, j, a, b in block]
    return [Part(n, j, a, np.array([c for c, _ in b]), np.array([r for _, r in b]))
            for n, j, a, b in out]


#: Head centre in the head frame (at the neck base), metres.
HEAD_CENTRE = (0.02, 0.0, 0.17)


def default_keypoints() -> tuple:
    """Keypoint definitions of the default body (KEYPOINT_NAMES order)."""
    z = (0.0, 0.0, 0.0)
    src = {
        'pelvis': (('l_p_hip', z), ('r_p_hip', z)),
        'neck': (('p_head', z),),
        'head': (('y_head', HEAD_CENTRE),),
        'l_shoulder': (('l_p_shoulder', z),), 'l_elbow': (('l_elbow', z),),
        'l_wrist': (('l_p_wrist', z),),
        'r_shoulder': (('r_p_shoulder', z),), 'r_elbow': (('r_elbow', z),),
        'r_wrist': (('r_p_wrist', z),),
        'l_hip': (('l_p_hip', z),), 'l_knee': (('l_knee', z),), 'l_ankle': (('l_p_ankle', z),),
        'r_hip': (('r_p_hip', z),), 'r_knee': (('r_knee', z),), 'r_ankle': (('r_p_ankle', z),),
    }
    from bodyfit_ros.keypoints import KEYPOINT_NAMES
    return tuple(KeypointDef(name, src[name]) for name in KEYPOINT_NAMES)


def default_body(upright_in_optical_frame: bool = True) -> BodyModel:
    """The default adult body model (about 1.75 m tall).

    Parameters
    ----------
    upright_in_optical_frame : bool
        True (default): ``root_yaw`` carries the rest rotation ``R_UP`` so that zero root
        angles stand the person upright in a camera optical frame (see the module text).
        False: the body frame equals the world frame at zero root angles (z-up worlds).

    Returns
    -------
    BodyModel
    """
    rows = _joints(upright_in_optical_frame)
    names = [r[0] for r in rows]
    index = {n: i for i, n in enumerate(names)}
    skeleton = Skeleton(
        names=names,
        parents=[-1 if r[1] is None else index[r[1]] for r in rows],
        revolute=[r[2] for r in rows],
        axes=[r[3] for r in rows],
        offsets=[r[4] for r in rows],
        rest_rpy=[r[5] for r in rows],
        lower=[r[6] for r in rows],
        upper=[r[7] for r in rows],
    )
    return BodyModel(skeleton, tuple(_parts()), default_keypoints())
