"""Rotation helpers: axis-angle (Rodrigues), roll-pitch-yaw and quaternions.

Conventions (used everywhere in :mod:`bodyfit_ros.model`):

* ``rpy = (roll, pitch, yaw)`` means ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, i.e. rotations
  about the frame's own z, then the new y, then the newest x axis (intrinsic z-y-x), the
  URDF ``<origin rpy>`` convention.
* Quaternions are ``(x, y, z, w)``, the order of ``geometry_msgs/Quaternion``.
"""

import numpy as np

from bodyfit_ros.errors import InputError

#: Shortest rotation axis accepted before normalising (metres or any unit; the axis is a
#: direction).
MIN_AXIS_NORM = 1e-12
#: ``cos(pitch)`` below which the roll-pitch-yaw decomposition is at gimbal lock
#: (dimensionless); roll is then set to 0 and yaw takes the whole rotation about z.
GIMBAL_LOCK_COS_PITCH = 1e-9
#: Floor of a squared quaternion component before its square root (dimensionless; only
#: guards against ``sqrt(0)`` of an invalid matrix).
MIN_QUATERNION_SQUARE = 1e-300


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``skew(v) @ u == cross(v, u)``.

    Parameters
    ----------
    v : ndarray, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def axis_angle_matrix(axis: np.ndarray, angle) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the unit ``axis`` (Rodrigues' formula).

    ::

        R = I + sin(a) K + (1 - cos(a)) K^2,   K = [axis]x

    Parameters
    ----------
    axis : ndarray, shape (3,)
        Unit rotation axis.
    angle : float or ndarray, shape (F,)
        Angle(s) in radians.

    Returns
    -------
    ndarray, shape (3, 3) or (F, 3, 3)
    """
    axis = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(axis)
    if axis.shape != (3,) or not np.isfinite(norm) or norm < MIN_AXIS_NORM:
        raise InputError(f'rotation axis must be a finite non-zero 3-vector, got {axis!r}')
    K = skew(axis / norm)
    a = np.asarray(angle, dtype=float)
    s = np.sin(a)[..., None, None]
    c = np.cos(a)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def rpy_to_matrix(rpy) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` from ``rpy = (roll, pitch, yaw)`` in radians.

    Parameters
    ----------
    rpy : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    rpy = np.asarray(rpy, dtype=float)
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty(rpy.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`, with pitch in [-pi/2, pi/2].

    At gimbal lock (``|pitch| = pi/2``) roll is set to 0 and yaw absorbs the rest.

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
        ``(roll, pitch, yaw)`` in radians.
    """
    R = np.asarray(R, dtype=float)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    cp = np.hypot(R[..., 0, 0], R[..., 1, 0])
    locked = cp < GIMBAL_LOCK_COS_PITCH
    roll = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]),
                   np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix.

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    R = np.asarray(R, dtype=float)
    m = R.reshape(-1, 3, 3)
    # The largest of the four squared components gives a well-conditioned formula.
    t = np.stack([1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
                  1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
                  1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
                  1 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]], axis=1)
    k = np.argmax(t, axis=1)
    s = 0.5 / np.sqrt(np.maximum(t[np.arange(len(m)), k], MIN_QUATERNION_SQUARE))
    a01, a10 = m[:, 0, 1], m[:, 1, 0]
    a02, a20 = m[:, 0, 2], m[:, 2, 0]
    a12, a21 = m[:, 1, 2], m[:, 2, 1]
    big = 0.25 / s
    cand = np.stack([
        np.stack([big, (a01 + a10) * s, (a02 + a20) * s, (a21 - a12) * s], 1),
        np.stack([(a01 + a10) * s, big, (a12 + a21) * s, (a02 - a20) * s], 1),
        np.stack([(a02 + a20) * s, (a12 + a21) * s, big, (a10 - a01) * s], 1),
        np.stack([(a21 - a12) * s, (a02 - a20) * s, (a10 - a01) * s, big], 1)])
    q = cand[k, np.arange(len(m))]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first).

    Parameters
    ----------
    q : ndarray, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out
