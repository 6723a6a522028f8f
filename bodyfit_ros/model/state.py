"""The state vector of eq. 1: shape (widths, lengths) and the motion of N frames.

Layout of the flat vector (this order is a contract of the fitter)::

    [ theta_w (B) | theta_l (B) | pose of frame 0 (n_dof) | ... | pose of frame N-1 ]

Each frame's pose holds the six global DoF ``theta_g`` first (``root_tx .. root_roll``) and
then the joint angles ``theta_r``, in :attr:`BodyModel.dof_names` order.
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.errors import InputError


@dataclass(frozen=True)
class State:
    """Shape and per-frame poses of one sequence.

    Attributes
    ----------
    shape : ndarray, shape (n_shape,)
        Width then length coefficient of every part.
    poses : ndarray, shape (N, n_dof)
        Root then joint values of every frame.
    """

    shape: np.ndarray
    poses: np.ndarray

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return int(self.poses.shape[0])

    def vector(self) -> np.ndarray:
        """The flat state vector, shape (n_shape + N * n_dof,)."""
        return np.concatenate([self.shape, self.poses.reshape(-1)])


def state_size(body, n_frames: int = 1) -> int:
    """Length of the state vector for ``n_frames`` frames."""
    return body.n_shape + int(n_frames) * body.n_dof


def pose_slice(body, frame: int) -> slice:
    """Where frame ``frame``'s pose lies in the state vector."""
    start = body.n_shape + int(frame) * body.n_dof
    return slice(start, start + body.n_dof)


def shape_slice(body) -> slice:
    """Where the shape coefficients lie in the state vector."""
    return slice(0, body.n_shape)


def pack_state(body, shape, poses) -> np.ndarray:
    """Flat state vector from a shape and one pose (n_dof,) or N poses (N, n_dof).

    Returns
    -------
    ndarray, shape (n_shape + N * n_dof,)
    """
    shape = body.check_shape(shape)
    arr = np.asarray(poses, dtype=float)
    poses = body.check_pose(arr)[None] if arr.ndim == 1 else body.check_poses(arr)
    return State(shape, poses).vector()


def unpack_state(body, vector, n_frames: int | None = None) -> State:
    """Split a flat state vector (see the module layout) into a :class:`State`.

    Parameters
    ----------
    body : BodyModel
    vector : ndarray, shape (n_shape + N * n_dof,)
    n_frames : int, optional
        Expected N; inferred from the length when omitted.
    """
    v = np.asarray(vector, dtype=float)
    if v.ndim != 1:
        raise InputError(f'state vector must be 1-D, got shape {v.shape}')
    rest = v.size - body.n_shape
    if rest <= 0 or rest % body.n_dof:
        raise InputError(f'state vector length {v.size} is not n_shape ({body.n_shape}) + '
                         f'N * n_dof ({body.n_dof})')
    n = rest // body.n_dof
    if n_frames is not None and n != int(n_frames):
        raise InputError(f'state vector holds {n} frames, expected {n_frames}')
    shape = body.check_shape(v[:body.n_shape].copy(), 'state shape block')
    poses = body.check_poses(v[body.n_shape:].reshape(n, body.n_dof).copy(),
                             'state pose block')
    return State(shape, poses)


def state_bounds(body, n_frames: int = 1, shape_lower: float = 0.5,
                 shape_upper: float = 2.0):
    """Box bounds of the state vector: shape coefficients and every frame's DoF limits.

    Parameters
    ----------
    body : BodyModel
    n_frames : int
    shape_lower, shape_upper : float
        Bounds of every width and length coefficient (0 < lower < 1 < upper).

    Returns
    -------
    lower, upper : ndarray, shape (n_shape + n_frames * n_dof,)
    """
    if not 0.0 < shape_lower < 1.0 < shape_upper:
        raise InputError(f'shape bounds must satisfy 0 < lower < 1 < upper, got '
                         f'[{shape_lower}, {shape_upper}]')
    if int(n_frames) < 1:
        raise InputError(f'n_frames must be >= 1, got {n_frames}')
    n = int(n_frames)
    lower = np.concatenate([np.full(body.n_shape, float(shape_lower)),
                            np.tile(body.lower, n)])
    upper = np.concatenate([np.full(body.n_shape, float(shape_upper)),
                            np.tile(body.upper, n)])
    return lower, upper
