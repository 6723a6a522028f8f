"""The fitter's vector of unknowns (eq. 1): the poses of F frames, then the shared shape.

Layout of the flat vector (the contract of :mod:`bodyfit_ros.fit.problem` and of a batch
refinement over F frames)::

    [ pose of frame 0 (n_dof) | ... | pose of frame F-1 (n_dof) | theta_w (B) | theta_l (B) ]

Each frame's pose holds the six global DoF ``theta_g`` first (``root_tx .. root_roll``) and
then the joint angles ``theta_r``, in :attr:`BodyModel.dof_names` order; the shape block
(widths, then lengths, in :attr:`BodyModel.part_names` order) is present only when the
shape is an unknown. One frame with the shape held is the tracker's per-frame fit; the
per-frame blocks first and one shared block last give the batch problem its arrow-shaped
normal matrix, whose pose blocks can be eliminated frame by frame.
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.errors import InputError

#: Lower bound of every width and length coefficient (dimensionless; 1.0 = the default
#: body's part).
SHAPE_LOWER = 0.6
#: Upper bound of every width and length coefficient (dimensionless).
SHAPE_UPPER = 1.6


@dataclass(frozen=True)
class StateLayout:
    """Where the poses and the shape lie in the vector of unknowns, and its box bounds.

    Attributes
    ----------
    n_dof : int
        Pose DoF per frame.
    n_shape : int
        Shape coefficients (``2 B``).
    n_frames : int
        Frames F (>= 1).
    free_shape : bool
        Whether the shape is an unknown (the last ``n_shape`` entries).
    lower, upper : ndarray, shape (size,)
        Box bounds: every frame's DoF limits (rad; m for ``root_t*``), then
        :data:`SHAPE_LOWER` / :data:`SHAPE_UPPER` for a free shape.
    """

    n_dof: int
    n_shape: int
    n_frames: int
    free_shape: bool
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of(cls, body, n_frames: int = 1, free_shape: bool = False) -> 'StateLayout':
        """The layout of ``n_frames`` poses of ``body`` (and its shape when ``free_shape``)."""
        if int(n_frames) < 1:
            raise InputError(f'n_frames must be >= 1, got {n_frames}')
        n = int(n_frames)
        lower = [np.tile(np.asarray(body.lower, float), n)]
        upper = [np.tile(np.asarray(body.upper, float), n)]
        if free_shape:
            lower.append(np.full(body.n_shape, SHAPE_LOWER))
            upper.append(np.full(body.n_shape, SHAPE_UPPER))
        lower, upper = np.concatenate(lower), np.concatenate(upper)
        lower.setflags(write=False)
        upper.setflags(write=False)
        return cls(body.n_dof, body.n_shape, n, bool(free_shape), lower, upper)

    @property
    def size(self) -> int:
        """Length of the vector of unknowns."""
        return self.n_frames * self.n_dof + (self.n_shape if self.free_shape else 0)

    def pose_slice(self, frame: int = 0) -> slice:
        """Where frame ``frame``'s pose lies in the vector."""
        if not 0 <= int(frame) < self.n_frames:
            raise InputError(f'frame {frame} is not in [0, {self.n_frames})')
        start = int(frame) * self.n_dof
        return slice(start, start + self.n_dof)

    @property
    def shape_slice(self) -> slice | None:
        """Where the shape lies in the vector (None when it is held)."""
        start = self.n_frames * self.n_dof
        return slice(start, start + self.n_shape) if self.free_shape else None

    def pose(self, x: np.ndarray, frame: int = 0) -> np.ndarray:
        """Frame ``frame``'s pose in ``x``, shape (n_dof,) (a view)."""
        return x[self.pose_slice(frame)]

    def poses(self, x: np.ndarray) -> np.ndarray:
        """Every frame's pose in ``x``, shape (F, n_dof) (a view)."""
        return x[:self.n_frames * self.n_dof].reshape(self.n_frames, self.n_dof)

    def shape(self, x: np.ndarray, held_shape: np.ndarray) -> np.ndarray:
        """The shape in ``x`` (a view), or ``held_shape`` when the shape is not free."""
        return x[self.shape_slice] if self.free_shape else held_shape

    def pack(self, poses, shape=None) -> np.ndarray:
        """The vector from one pose (n_dof,) or F poses (F, n_dof) and, if free, the shape.

        Returns
        -------
        ndarray, shape (size,)
            A new array.
        """
        poses = np.asarray(poses, dtype=float)
        if poses.size != self.n_frames * self.n_dof:
            raise InputError(f'poses must hold {self.n_frames} x {self.n_dof} values, '
                             f'got shape {poses.shape}')
        if not self.free_shape:
            return poses.reshape(-1).copy()
        shape = np.asarray(shape, dtype=float)
        if shape.shape != (self.n_shape,):
            raise InputError(f'shape must have shape ({self.n_shape},), got {shape.shape}')
        return np.concatenate([poses.reshape(-1), shape])

    def check(self, x) -> np.ndarray:
        """``x`` as a 1-D float array of this layout's size, or InputError."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.size,):
            raise InputError(f'state vector must have shape ({self.size},), got {x.shape}')
        return x
