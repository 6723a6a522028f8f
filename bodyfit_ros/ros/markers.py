"""Body estimates as ROS messages: JointState, metaball and keypoint MarkerArrays.

The numbers come from the core (:class:`bodyfit_ros.model.Ellipsoids`, keypoint arrays);
this module only fills messages, so the tracker node stays a thin adapter and the
builders are testable without a running node.

* :func:`joint_state_msg` — one ``sensor_msgs/JointState`` (names = ``body.dof_names``,
  which are also the URDF's joint names, DESIGN.md §4).
* :func:`ellipsoid_markers` — one ``SPHERE`` marker per metaball: position = the
  ellipsoid's centre, orientation = its axes (the part frame), ``scale`` = twice its
  semi-axes, so RViz draws the exact ellipsoid (``ns`` = the body part, ``id`` = the
  metaball's index).
* :func:`keypoint_markers` — one ``SPHERE`` per keypoint with ``ns`` = its name
  (DESIGN.md §4, §5).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from bodyfit_ros.errors import InputError
from bodyfit_ros.model.rotations import matrix_to_quaternion
from bodyfit_ros.ros.conversions import make_header

#: Colours (r, g, b) cycled over the body parts.
PART_COLORS = (
    (0.90, 0.60, 0.20), (0.20, 0.60, 0.90), (0.95, 0.85, 0.30), (0.30, 0.80, 0.40),
    (0.60, 0.40, 0.90), (0.90, 0.35, 0.45), (0.25, 0.75, 0.75), (0.70, 0.70, 0.70),
)
#: Keypoint marker colour (r, g, b).
KEYPOINT_COLOR = (1.0, 0.1, 0.1)


def joint_state_msg(names: Sequence[str], positions, stamp, frame_id: str = '') -> JointState:
    """A ``sensor_msgs/JointState`` with positions only.

    Parameters
    ----------
    names : sequence of str, length n
        Joint names (``body.dof_names``).
    positions : ndarray, shape (n,)
        Radians for revolute joints, metres for the prismatic root joints.
    stamp : builtin_interfaces.msg.Time or int (ns)
        The input frame's stamp.
    frame_id : str
    """
    positions = np.asarray(positions, dtype=float).reshape(-1)
    if len(names) != positions.size:
        raise InputError(f'joint_state_msg: {len(names)} names but {positions.size} '
                         f'positions')
    msg = JointState()
    msg.header = make_header(stamp, frame_id)
    msg.name = [str(n) for n in names]
    msg.position = positions.tolist()
    return msg


def _pose(centre, quaternion) -> Pose:
    x, y, z = (float(v) for v in centre)
    qx, qy, qz, qw = (float(v) for v in quaternion)
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def ellipsoid_markers(centres, rotations, radii, stamp, frame_id: str, part=None,
                      part_names: Sequence[str] | None = None, alpha: float = 0.6,
                      ns: str = 'metaballs') -> MarkerArray:
    """One ellipsoid (a non-uniformly scaled, oriented SPHERE) per metaball.

    Parameters
    ----------
    centres : ndarray, shape (M, 3)
        Centres in ``frame_id``, metres.
    rotations : ndarray, shape (M, 3, 3)
        Columns = the ellipsoid's axes in ``frame_id``.
    radii : ndarray, shape (M, 3)
        Semi-axes, metres; the marker's ``scale`` is twice these.
    stamp : Time or int (ns)
    frame_id : str
    part : ndarray of int, shape (M,), optional
        Body part of each metaball (colour, and ``ns`` when ``part_names`` is given).
    part_names : sequence of str, optional
    alpha : float
        Opacity in [0, 1].
    ns : str
        Namespace when ``part_names`` is not given.

    Returns
    -------
    visualization_msgs.msg.MarkerArray
        M markers, ``id`` = metaball index, action ADD.
    """
    centres = np.asarray(centres, dtype=float)
    rotations = np.asarray(rotations, dtype=float)
    radii = np.asarray(radii, dtype=float)
    m = len(centres)
    if centres.shape != (m, 3) or rotations.shape != (m, 3, 3) or radii.shape != (m, 3):
        raise InputError(f'ellipsoid_markers: need centres (M, 3), rotations (M, 3, 3), '
                         f'radii (M, 3); got {centres.shape}, {rotations.shape}, '
                         f'{radii.shape}')
    part = np.zeros(m, dtype=int) if part is None else np.asarray(part, dtype=int)
    quaternions = matrix_to_quaternion(rotations) if m else np.zeros((0, 4))
    header = make_header(stamp, frame_id)
    array = MarkerArray()
    for i in range(m):
        r, g, b = PART_COLORS[int(part[i]) % len(PART_COLORS)]
        marker = Marker(header=header, id=i, type=Marker.SPHERE, action=Marker.ADD,
                        pose=_pose(centres[i], quaternions[i]),
                        color=ColorRGBA(r=r, g=g, b=b, a=float(alpha)))
        marker.ns = part_names[int(part[i])] if part_names is not None else ns
        sx, sy, sz = (2.0 * float(v) for v in radii[i])
        marker.scale = Vector3(x=sx, y=sy, z=sz)
        array.markers.append(marker)
    return array


def keypoint_markers(positions, names: Sequence[str], stamp, frame_id: str,
                     diameter_m: float = 0.05, alpha: float = 1.0) -> MarkerArray:
    """One SPHERE per keypoint, ``ns`` = the keypoint's name (``id`` 0).

    Parameters
    ----------
    positions : ndarray, shape (K, 3)
        Keypoints in ``frame_id``, metres.
    names : sequence of str, length K
    stamp : Time or int (ns)
    frame_id : str
    diameter_m : float
        Sphere diameter, metres.
    alpha : float
    """
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (len(names), 3):
        raise InputError(f'keypoint_markers: need positions ({len(names)}, 3) for '
                         f'{len(names)} names, got {positions.shape}')
    header = make_header(stamp, frame_id)
    r, g, b = KEYPOINT_COLOR
    array = MarkerArray()
    for name, p in zip(names, positions, strict=True):
        marker = Marker(header=header, ns=str(name), id=0, type=Marker.SPHERE,
                        action=Marker.ADD, pose=_pose(p, (0.0, 0.0, 0.0, 1.0)),
                        color=ColorRGBA(r=r, g=g, b=b, a=float(alpha)))
        marker.scale = Vector3(x=float(diameter_m), y=float(diameter_m), z=float(diameter_m))
        array.markers.append(marker)
    return array
