"""Compiled forward kinematics of :meth:`Skeleton.forward` (paper §3.1).

Frame of joint ``j`` with parent ``p`` (the world for ``p = -1``)::

    R_j = R_p Rrest_j Rot(axis_j, q_j)              (revolute; Rrest_j for prismatic)
    t_j = t_p + R_p (s_j ∘ offset_j)                 (+ R_p Rrest_j axis_j q_j, prismatic)

with ``Rot(a, q) = I + sin q [a]_× + (1 - cos q) [a]_×²`` (Rodrigues). Compiled with an
explicit signature at import (:func:`bodyfit_ros.compiled.kernel`).
"""

import numpy as np

from bodyfit_ros.compiled import kernel, numba

_types = numba.types

#: The one signature of :func:`forward_kinematics` (compiled at import).
FORWARD_KINEMATICS_SIGNATURE = _types.void(
    _types.Array(_types.float64, 2, 'C', readonly=True),      # q (F, n)
    _types.Array(_types.float64, 3, 'C', readonly=True),      # rest rotations (n, 3, 3)
    _types.Array(_types.float64, 2, 'C', readonly=True),      # axes (n, 3)
    _types.Array(_types.float64, 2, 'C', readonly=True),      # scaled offsets (n, 3)
    _types.Array(_types.boolean, 1, 'C', readonly=True),      # revolute (n,)
    _types.Array(_types.int64, 1, 'C', readonly=True),        # parents (n,)
    _types.Array(_types.float64, 4, 'C'),                     # out R (F, n, 3, 3)
    _types.Array(_types.float64, 3, 'C'))                     # out t (F, n, 3)


@kernel(FORWARD_KINEMATICS_SIGNATURE)
def forward_kinematics(q, rest_rotations, axes, offsets, revolute, parents, R,
                       t):  # pragma: no cover  (compiled; tested through Skeleton.forward)
    """World rotation and origin of every joint frame for F poses.

    Parameters
    ----------
    q : ndarray, shape (F, n)
        Joint values, rad (revolute) or m (prismatic).
    rest_rotations : ndarray, shape (n, 3, 3)
        Fixed rotation of every joint from its parent's frame.
    axes : ndarray, shape (n, 3)
        Unit joint axes in the joints' own frames.
    offsets : ndarray, shape (n, 3)
        Joint positions in the parents' frames, already scaled by the shape, metres.
    revolute : ndarray of bool, shape (n,)
    parents : ndarray of int, shape (n,)
        Parent joint (-1: the world); parents come before children.
    R : ndarray, shape (F, n, 3, 3)
        Out: world rotation of every joint frame (after its own motion).
    t : ndarray, shape (F, n, 3)
        Out: world origin of every joint frame, metres.
    """
    n_frames, n_joints = q.shape
    local = np.empty((3, 3))
    motion = np.empty((3, 3))
    step = np.empty(3)
    for f in range(n_frames):
        for j in range(n_joints):
            a0, a1, a2 = axes[j, 0], axes[j, 1], axes[j, 2]
            for r in range(3):
                step[r] = offsets[j, r]
            if revolute[j]:
                s = np.sin(q[f, j])
                c1 = 1.0 - np.cos(q[f, j])
                # I + s K + c1 K², K = [a]_×, K² = a aᵀ - |a|² I
                norm2 = a0 * a0 + a1 * a1 + a2 * a2
                motion[0, 0] = 1.0 + c1 * (a0 * a0 - norm2)
                motion[1, 1] = 1.0 + c1 * (a1 * a1 - norm2)
                motion[2, 2] = 1.0 + c1 * (a2 * a2 - norm2)
                motion[0, 1] = -s * a2 + c1 * a0 * a1
                motion[1, 0] = s * a2 + c1 * a0 * a1
                motion[0, 2] = s * a1 + c1 * a0 * a2
                motion[2, 0] = -s * a1 + c1 * a0 * a2
                motion[1, 2] = -s * a0 + c1 * a1 * a2
                motion[2, 1] = s * a0 + c1 * a1 * a2
                for r in range(3):
                    for c in range(3):
                        local[r, c] = (rest_rotations[j, r, 0] * motion[0, c]
                                       + rest_rotations[j, r, 1] * motion[1, c]
                                       + rest_rotations[j, r, 2] * motion[2, c])
            else:
                for r in range(3):
                    for c in range(3):
                        local[r, c] = rest_rotations[j, r, c]
                    step[r] += (rest_rotations[j, r, 0] * a0 + rest_rotations[j, r, 1] * a1
                                + rest_rotations[j, r, 2] * a2) * q[f, j]
            p = parents[j]
            if p < 0:
                for r in range(3):
                    t[f, j, r] = step[r]
                    for c in range(3):
                        R[f, j, r, c] = local[r, c]
                continue
            for r in range(3):
                t[f, j, r] = t[f, p, r] + (R[f, p, r, 0] * step[0] + R[f, p, r, 1] * step[1]
                                           + R[f, p, r, 2] * step[2])
                for c in range(3):
                    R[f, j, r, c] = (R[f, p, r, 0] * local[0, c] + R[f, p, r, 1] * local[1, c]
                                     + R[f, p, r, 2] * local[2, c])
