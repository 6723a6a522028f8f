"""The articulated skeleton as data: a tree of 1-DoF joints and its forward kinematics.

Every degree of freedom is one joint (paper §3.1): a revolute joint rotates about a fixed
axis of its own frame, a prismatic joint translates along one. A 2- or 3-DoF anatomical
joint is several 1-DoF joints at one position (zero offsets between them). The root's six
global DoF are a chain of three prismatic and three revolute joints.

Frame of joint ``j`` (``p = parents[j]``, world for ``p = -1``)::

    T_j = T_p  @  [ Rrest_j | s_j * offset_j ]  @  M_j(q_j)
    M_j = [ Rot(axis_j, q_j) | 0 ]               (revolute)
    M_j = [ I | axis_j * q_j ]                   (prismatic)

``Rrest_j = rpy_to_matrix(rest_rpy_j)`` is a fixed rotation (the URDF ``<origin rpy>``),
``s_j`` (3,) a per-axis scale of the offset set by the body shape (see
:class:`bodyfit_ros.model.body.BodyModel`). Parents come before children
(``parents[0] = -1``).
"""

from dataclasses import dataclass, field

import numpy as np

from bodyfit_ros.errors import ModelError
from bodyfit_ros.model.kinematics_kernel import forward_kinematics
from bodyfit_ros.model.rotations import rpy_to_matrix

#: Largest accepted deviation of a joint axis's length from 1 (dimensionless).
AXIS_UNIT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree of 1-DoF joints.

    Attributes
    ----------
    names : tuple of str, length n
        Joint (= DoF = JointState) names.
    parents : ndarray of int, shape (n,)
        Parent joint index, ``-1`` for the world; ``parents[j] < j``.
    revolute : ndarray of bool, shape (n,)
        True for revolute (radians), False for prismatic (metres).
    axes : ndarray, shape (n, 3)
        Unit joint axis in the joint's own frame.
    offsets : ndarray, shape (n, 3)
        Joint position in the parent's frame at unit shape, metres.
    rest_rpy : ndarray, shape (n, 3)
        Fixed rotation from the parent frame (roll, pitch, yaw), radians.
    lower, upper : ndarray, shape (n,)
        Anatomical interval of each DoF (``lower <= 0 <= upper``).
    rest_rotations : ndarray, shape (n, 3, 3)
        ``rpy_to_matrix(rest_rpy)`` (derived).
    chains : tuple of tuple of int
        ``chains[j]``: the joints from the root down to ``j`` inclusive, i.e. every DoF
        that moves joint ``j``'s frame (derived).
    """

    names: tuple
    parents: np.ndarray
    revolute: np.ndarray
    axes: np.ndarray
    offsets: np.ndarray
    rest_rpy: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    rest_rotations: np.ndarray = field(init=False, repr=False)
    chains: tuple = field(init=False, repr=False)

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        n = len(names)
        if n == 0:
            raise ModelError('skeleton has no joints')
        if len(set(names)) != n:
            dup = sorted({x for x in names if names.count(x) > 1})
            raise ModelError(f'joint names must be unique, repeated: {dup}')
        parents = np.asarray(self.parents, dtype=int).reshape(-1)
        arrays = {}
        for key, shape in (('axes', (n, 3)), ('offsets', (n, 3)), ('rest_rpy', (n, 3)),
                           ('lower', (n,)), ('upper', (n,))):
            arr = np.array(getattr(self, key), dtype=float)
            if arr.shape != shape:
                raise ModelError(f'skeleton {key} must have shape {shape}, got {arr.shape}')
            if not np.all(np.isfinite(arr)):
                raise ModelError(f'skeleton {key} contains NaN or inf')
            arr.setflags(write=False)
            arrays[key] = arr
        revolute = np.array(self.revolute, dtype=bool).reshape(-1)
        if parents.shape != (n,) or revolute.shape != (n,):
            raise ModelError(f'skeleton parents/revolute must have {n} entries')
        if parents[0] != -1:
            raise ModelError(f'joint {names[0]!r} (the first) must be the root, parent -1')
        for j in range(1, n):
            if not -1 <= parents[j] < j:
                raise ModelError(f'joint {names[j]!r}: parent index {parents[j]} must come '
                                 f'before it (parents before children)')
        norms = np.linalg.norm(arrays['axes'], axis=1)
        if np.any(np.abs(norms - 1.0) > AXIS_UNIT_TOLERANCE):
            bad = names[int(np.argmax(np.abs(norms - 1.0)))]
            raise ModelError(f'joint {bad!r}: axis must be a unit vector')
        bad = np.flatnonzero(~(arrays['lower'] <= arrays['upper']))
        if bad.size:
            raise ModelError(f'joint {names[bad[0]]!r}: lower limit > upper limit')
        bad = np.flatnonzero((arrays['lower'] > 0) | (arrays['upper'] < 0))
        if bad.size:
            raise ModelError(f'joint {names[bad[0]]!r}: the rest value 0 must lie in '
                             f'[lower, upper]')
        parents.setflags(write=False)
        revolute.setflags(write=False)
        set_ = object.__setattr__
        set_(self, 'names', names)
        set_(self, 'parents', parents)
        set_(self, 'revolute', revolute)
        for key, arr in arrays.items():
            set_(self, key, np.ascontiguousarray(arr))
        rest = np.ascontiguousarray(rpy_to_matrix(arrays['rest_rpy']))   # kernel input
        rest.setflags(write=False)
        set_(self, 'rest_rotations', rest)
        chains = []
        for j in range(n):
            chain = [j]
            while parents[chain[-1]] >= 0:
                chain.append(int(parents[chain[-1]]))
            chains.append(tuple(reversed(chain)))
        set_(self, 'chains', tuple(chains))

    @property
    def n(self) -> int:
        """Number of joints (DoF)."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the joint ``name`` (ModelError if unknown)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ModelError(f'unknown joint {name!r}') from None

    def forward(self, q: np.ndarray, offset_scale: np.ndarray | None = None):
        """Forward kinematics for F frames.

        Parameters
        ----------
        q : ndarray, shape (F, n)
            Joint values (rad or m), already validated.
        offset_scale : ndarray, shape (n, 3), optional
            Per-axis scale ``s_j`` of every offset (default 1).

        Returns
        -------
        R : ndarray, shape (F, n, 3, 3)
            World rotation of every joint frame (after its own motion).
        t : ndarray, shape (F, n, 3)
            World origin of every joint frame, metres.
        """
        q = np.ascontiguousarray(q, dtype=float)
        offsets = self.offsets if offset_scale is None else self.offsets * offset_scale
        R = np.empty((q.shape[0], self.n, 3, 3))
        t = np.empty((q.shape[0], self.n, 3))
        forward_kinematics(q, self.rest_rotations, self.axes, np.ascontiguousarray(offsets),
                           self.revolute, self.parents, R, t)
        return R, t
