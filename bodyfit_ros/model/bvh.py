"""BVH motion export of the articulated body (``motion.bvh``, DESIGN.md §5).

One BVH joint per body part (``pelvis`` is the ROOT, then ``torso``, ``head``, the arms and
the legs); a part's joint sits at the origin of its frame (the centre of rotation of its
2-/3-DoF anatomical joint) and its channels hold the part's rotation relative to its
parent part, which folds the chain of 1-DoF joints (and the A-pose rest tilt of the arms)
into one rotation per part. Leaf parts end in an ``End Site`` at the far end of their
metaballs (top of the head, finger tips, toes).

Axes: BVH's usual Y-up convention, X = the person's left, Y = up, Z = forward, metres.
The BVH world is the body's upright world: ``p_bvh = M @ R_UP^T @ p_world`` with
``R_UP`` the rest rotation of ``root_yaw`` (camera optical frame -> z-up) and ``M`` the
axis permutation (x, y, z) -> (Z, X, Y). Rotation channels are
``Zrotation Yrotation Xrotation`` in degrees (``R = Rz @ Ry @ Rx``); the root also has
``Xposition Yposition Zposition``.
"""

import os
from pathlib import Path

import numpy as np

from bodyfit_ros.atomic import write_text_atomic
from bodyfit_ros.errors import InputError
from bodyfit_ros.model.rotations import matrix_to_rpy

#: Body axes (x forward, y left, z up) to BVH axes (X left, Y up, Z forward).
M_BODY_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _end_site(part, scale) -> np.ndarray:
    """Far end of a leaf part along its segment axis, in the part frame."""
    a = part.segment_axis
    c, r = part.centres[:, a] * scale[a], part.radii[:, a] * scale[a]
    far_pos, far_neg = np.max(c + r), np.min(c - r)
    end = np.zeros(3)
    end[a] = far_pos if abs(far_pos) >= abs(far_neg) else far_neg
    return end


def bvh_layout(body, shape):
    """Hierarchy of the BVH export.

    Returns
    -------
    parents : ndarray of int, shape (B,)
        Parent part of every part (-1 for the root part).
    offsets : ndarray, shape (B, 3)
        Each part's joint in its parent part's frame (body axes), metres; the root's is 0.
    ends : dict
        ``{part index: end-site point in the part frame}`` for the leaf parts.
    """
    shape = body.check_shape(shape)
    frames = body.joint_frames(body.rest_pose(), shape)
    parents = body.layout.parent_part.copy()
    offsets = np.zeros((body.n_parts, 3))
    for b in range(body.n_parts):
        p = parents[b]
        if p >= 0:
            offsets[b] = frames.part_R[p].T @ (frames.part_t[b] - frames.part_t[p])
    scales = body.part_scales(shape)
    leaves = set(range(body.n_parts)) - set(parents[parents >= 0].tolist())
    ends = {b: _end_site(body.parts[b], scales[b]) for b in sorted(leaves)}
    return parents, offsets, ends


def to_bvh(body, shape, poses, frame_time_s: float) -> str:
    """BVH text of the body at ``shape`` moving through ``poses``.

    Parameters
    ----------
    body : BodyModel
    shape : ndarray, shape (n_shape,)
    poses : ndarray, shape (F, n_dof)
        World poses (the fit's world, e.g. the left camera's optical frame).
    frame_time_s : float
        Seconds between frames (> 0).

    Returns
    -------
    str
    """
    shape = body.check_shape(shape)
    poses = body.check_poses(poses)
    if len(poses) == 0:
        raise InputError('poses must hold at least one frame')
    if not (np.isfinite(frame_time_s) and frame_time_s > 0):
        raise InputError(f'frame_time_s must be > 0, got {frame_time_s!r}')
    parents, offsets, ends = bvh_layout(body, shape)
    names = body.part_names
    root = body.root_part
    children = {b: [c for c in range(len(names)) if parents[c] == b] for b in range(len(names))}
    M = M_BODY_TO_BVH
    lines = ['HIERARCHY']
    order = []

    def fmt(v):
        return ' '.join(f'{x:.6f}' for x in v)

    def emit(b, depth):
        pad = '  ' * depth
        order.append(b)
        if b == root:
            lines.append(f'ROOT {names[b]}')
        else:
            lines.append(f'{pad}JOINT {names[b]}')
        lines.append(pad + '{')
        lines.append(f'{pad}  OFFSET {fmt(M @ offsets[b])}')
        if b == root:
            lines.append(f'{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation '
                         'Yrotation Xrotation')
        else:
            lines.append(f'{pad}  CHANNELS 3 Zrotation Yrotation Xrotation')
        for c in children[b]:
            emit(c, depth + 1)
        if b in ends:
            lines.append(f'{pad}  End Site')
            lines.append(f'{pad}  {{')
            lines.append(f'{pad}    OFFSET {fmt(M @ ends[b])}')
            lines.append(f'{pad}  }}')
        lines.append(pad + '}')

    emit(root, 0)
    # Motion: part rotations relative to their parent part, in BVH axes.
    R, t = body.forward_kinematics(poses, shape)
    pf = body.layout.part_joint
    Rp, tp = R[:, pf], t[:, pf]                                   # (F, B, 3, 3), (F, B, 3)
    R_up = body.skeleton.rest_rotations[body.skeleton.index('root_yaw')]
    to_bvh_world = M @ R_up.T
    rows = []
    for b in order:
        if b == root:
            rel = to_bvh_world @ Rp[:, b] @ M.T
            pos = tp[:, b] @ to_bvh_world.T
            rows.append(pos)
        else:
            rel = M @ np.swapaxes(Rp[:, parents[b]], 1, 2) @ Rp[:, b] @ M.T
        rpy = matrix_to_rpy(rel)                                   # (F, 3): x, y, z angles
        rows.append(np.degrees(rpy[:, ::-1]))                     # Z, Y, X channel order
    motion = np.concatenate(rows, axis=1)
    lines += ['MOTION', f'Frames: {len(poses)}', f'Frame Time: {frame_time_s:.6f}']
    lines += [' '.join(f'{v:.6f}' for v in row) for row in motion]
    return '\n'.join(lines) + '\n'


def write_bvh(path: str | os.PathLike, body, shape, poses, frame_time_s: float) -> Path:
    """Write :func:`to_bvh` to ``path`` atomically."""
    return write_text_atomic(path, to_bvh(body, shape, poses, frame_time_s))
