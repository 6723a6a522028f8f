"""The articulated metaball body: skeleton + body parts of ellipsoidal metaballs.

Field of metaball i of part b at a world point x (paper eq. 2-6)::

    u    = R_b^T (x - t_b)                       x in the part's frame
    d_i  = sum_a ((u_a - s_a c_ia) / (s_a l_ia))^2                     (5)
    f_i  = exp(-2 d_i) - exp(-2 cutoff_d)   if d_i < cutoff_d, else 0  (6')
    F(x) = sum_i f_i(x)                                                (2)
    skin = {x : F(x) = T}                                              (3)

Eq. 6 is shifted down by its value at the cut-off (``exp(-16)`` = 1.1e-7 for the default
``cutoff_d = 8``, i.e. 1e-6 T) so that skipping far metaballs keeps F continuous; the
skipping itself is exact.
``s = (s_x, s_y, s_z)`` is the part's scale: its width coefficient on the two axes across
the segment and its length coefficient on ``segment_axis`` (paper §1.1). The same scale
multiplies the offsets of the joints attached to the part, so lengths change the skeleton.

The shape vector is ``[width_0 .. width_{B-1}, length_0 .. length_{B-1}]`` (eq. 1's
``theta_w, theta_l``), parts in :attr:`BodyModel.part_names` order, 1.0 = default. The pose
vector holds one value per DoF in :attr:`BodyModel.dof_names` order (root first).

Jacobians (paper eq. 12-14): for a *fixed* data point x and a revolute joint j with world
axis w_j through o_j, moving the model by dq is moving the point by -dq about the same
axis, so ``dF/dq_j = -sum_{i below j} grad_x f_i . (w_j x (x - o_j))``; for a prismatic
joint ``-sum grad_x f_i . w_j``. Shape derivatives add the metaballs' own scaling (eq. 14)
and the translation of every part below a scaled joint offset.

:meth:`BodyModel.evaluate` computes a state's kinematics and :class:`FieldPlan` once (the
latest few states are cached) and hands the points to the compiled kernel
:func:`bodyfit_ros.model.field_kernel.evaluate_points`; the body's structure is its
:class:`~bodyfit_ros.model.layout.BodyLayout` (:attr:`BodyModel.layout`).
"""

from dataclasses import dataclass, field

import numpy as np

from bodyfit_ros.errors import InputError, ModelError
from bodyfit_ros.keypoints import KEYPOINT_NAMES, SEGMENTS
from bodyfit_ros.model import field_kernel
from bodyfit_ros.model.layout import BodyLayout, build_layout
from bodyfit_ros.model.skeleton import Skeleton

AXIS_NAMES = ('x', 'y', 'z')
#: States whose forward kinematics (:meth:`BodyModel._fk`), field plan and metaball
#: ellipsoids :class:`BodyModel` keeps (a count of states).
FK_CACHE_SIZE = 4
#: Default skin level ``T`` of eq. 3 (dimensionless field value): a lone metaball's skin
#: is then (almost exactly) its ellipsoid, where ``d = 1``.
DEFAULT_THRESHOLD = float(np.exp(-2.0))
#: Default cut-off of the algebraic distance ``d`` of eq. 5 (dimensionless, in squared
#: radii): beyond it a metaball contributes exactly 0 (eq. 6').
DEFAULT_CUTOFF_D = 8.0


class _StateCache:
    """Per-state quantities of one body: ``name -> ((key, value), ...)``, newest first.

    Each entry is a tuple replaced as a whole, so that concurrent readers never see one
    half updated; at most :data:`FK_CACHE_SIZE` states are kept per name.
    """

    __slots__ = ('_entries',)

    def __init__(self):
        self._entries = {}

    def find(self, name: str, key: bytes):
        """The value stored for ``key`` under ``name``, or None."""
        for entry_key, value in self._entries.get(name, ()):
            if entry_key == key:
                return value
        return None

    def store(self, name: str, key: bytes, value) -> None:
        """Keep ``value`` for ``key`` under ``name``, dropping the oldest beyond the size."""
        self._entries[name] = ((key, value),) + self._entries.get(name, ())[:FK_CACHE_SIZE - 1]


@dataclass(frozen=True)
class Part:
    """A body part: a group of metaballs attached to one joint frame.

    Attributes
    ----------
    name : str
    joint : str
        The joint whose frame the part (and its metaballs) moves with.
    segment_axis : int
        Axis of the part frame (0=x, 1=y, 2=z) scaled by the length coefficient; the two
        others are scaled by the width coefficient.
    centres : ndarray, shape (m, 3)
        Metaball centres ``c`` in the part frame at unit shape, metres.
    radii : ndarray, shape (m, 3)
        Metaball radii ``l`` along the part frame's axes at unit shape, metres (> 0).
    """

    name: str
    joint: str
    segment_axis: int
    centres: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        c = np.array(self.centres, dtype=float)
        r = np.array(self.radii, dtype=float)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0:
            raise ModelError(f'part {self.name!r}: centres must have shape (m>0, 3), '
                             f'got {c.shape}')
        if r.shape != c.shape:
            raise ModelError(f'part {self.name!r}: radii must have shape {c.shape}, '
                             f'got {r.shape}')
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r))):
            raise ModelError(f'part {self.name!r}: metaballs contain NaN or inf')
        if np.any(r <= 0):
            raise ModelError(f'part {self.name!r}: metaball radii must be > 0')
        if self.segment_axis not in (0, 1, 2):
            raise ModelError(f'part {self.name!r}: segment_axis must be 0, 1 or 2, '
                             f'got {self.segment_axis!r}')
        c.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, 'centres', c)
        object.__setattr__(self, 'radii', r)


@dataclass(frozen=True)
class KeypointDef:
    """A named keypoint: the mean of points fixed in joint frames.

    Attributes
    ----------
    name : str
    sources : tuple of (str, tuple of 3 float)
        ``(joint, point)`` pairs; ``point`` is in that joint's frame at unit shape and is
        scaled like the metaballs when the joint carries a part.
    """

    name: str
    sources: tuple


@dataclass(frozen=True)
class FieldResult:
    """Field value and derivatives at N points (:meth:`BodyModel.evaluate`).

    Attributes
    ----------
    F : ndarray, shape (N,)
        Field value (eq. 2); the skin is ``F = T``, inside is ``F > T``.
    dF_dx : ndarray, shape (N, 3) or None
        Gradient with respect to the world point, 1/m.
    dF_dpose : ndarray, shape (N, n_dof) or None
        Derivative with respect to every pose DoF (1/rad or 1/m).
    dF_dshape : ndarray, shape (N, n_shape) or None
        Derivative with respect to every shape coefficient.
    d2F_dx2 : ndarray, shape (N, 3, 3) or None
        Hessian in the world point, 1/m² (:meth:`BodyModel.evaluate_second`).
    dgrad_dshape : ndarray, shape (N, n_shape, 3) or None
        Derivative of ``dF_dx`` with respect to every shape coefficient, 1/m.
    """

    F: np.ndarray
    dF_dx: np.ndarray | None = None  # noqa: N815
    dF_dpose: np.ndarray | None = None  # noqa: N815
    dF_dshape: np.ndarray | None = None  # noqa: N815
    d2F_dx2: np.ndarray | None = None  # noqa: N815
    dgrad_dshape: np.ndarray | None = None


@dataclass(frozen=True)
class KeypointResult:
    """Keypoints and optional Jacobians (:meth:`BodyModel.keypoints`).

    Attributes
    ----------
    positions : ndarray, shape (K, 3)
        World positions in :data:`bodyfit_ros.keypoints.KEYPOINT_NAMES` order, metres.
    d_dpose : ndarray, shape (K, 3, n_dof) or None
    d_dshape : ndarray, shape (K, 3, n_shape) or None
    """

    positions: np.ndarray
    d_dpose: np.ndarray | None = None
    d_dshape: np.ndarray | None = None


@dataclass(frozen=True)
class Frames:
    """World transforms of every joint frame for one pose (:meth:`BodyModel.joint_frames`).

    Attributes
    ----------
    names : tuple of str
        Joint names (``dof_names``).
    R : ndarray, shape (n_dof, 3, 3)
        World rotation of each joint frame (``R_world_joint``).
    t : ndarray, shape (n_dof, 3)
        World origin of each joint frame, metres.
    part_R : ndarray, shape (B, 3, 3)
        World rotation of each part frame.
    part_t : ndarray, shape (B, 3)
        World origin of each part frame.
    """

    names: tuple
    R: np.ndarray
    t: np.ndarray
    part_R: np.ndarray  # noqa: N815
    part_t: np.ndarray


@dataclass(frozen=True)
class Ellipsoids:
    """World pose and size of every metaball (for RViz markers).

    Attributes
    ----------
    part : ndarray of int, shape (M,)
        Part index of each metaball.
    centres : ndarray, shape (M, 3)
        World centres, metres.
    rotations : ndarray, shape (M, 3, 3)
        World orientation of the ellipsoid axes (the part frame).
    radii : ndarray, shape (M, 3)
        Semi-axes of the ellipsoid where this metaball alone reaches T,
        ``s * l * sqrt(-ln(T) / 2)``, metres (a Marker's scale is twice this).
    """

    part: np.ndarray
    centres: np.ndarray
    rotations: np.ndarray
    radii: np.ndarray


@dataclass(frozen=True)
class FieldPlan:
    """What :meth:`BodyModel.evaluate` needs of one state before the points (read-only).

    Attributes
    ----------
    part_boxes : ndarray, shape (12, B)
        Column b, as three rows of 4 acting on a homogeneous world point: part b's frame
        coordinates ``u_b = R_bᵀ (x − t_b)``, shifted to the centre of a box around the
        part's metaballs and divided by the box's half size (metres to units of the box).
        Outside the box every d_i of the part exceeds the cut-off, so the part is skipped
        exactly.
    ball_rows : ndarray, shape (3 M, 4)
        ``z_i = diag(1/(s l_i)) R_bᵀ (x − t_b) − c_i/l_i`` (eq. 5), three rows per
        metaball, acting on homogeneous points (dimensionless).
    dof_screws : ndarray, shape (n_dof, 6)
        ``dF/dq_j = dof_screws_j · [x × G; G]`` (eq. 13): ``[-w_j; w_j × o_j]`` for a
        revolute joint with world axis ``w_j`` through ``o_j``, ``[0; -w_j]`` for a
        prismatic one.
    offset_width_dir, offset_length_dir : ndarray, shape (K, 3)
        For every scaled joint offset (:attr:`BodyLayout.scaled_offset_joint`),
        ``R_parent(j) (offset_j ∘ across_P)`` and ``R_parent(j) (offset_j ∘ along_P)``:
        how the parts below move per unit width and length of part P (eq. 14), metres.
    """

    part_boxes: np.ndarray
    ball_rows: np.ndarray
    dof_screws: np.ndarray
    offset_width_dir: np.ndarray
    offset_length_dir: np.ndarray


def _finite(name: str, value, shape: tuple) -> np.ndarray:
    """``value`` as a float array of ``shape`` (``-1`` = any), or InputError."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value                       # the fitter's own arrays: no conversion
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as err:
            raise InputError(f'{name} must be numeric: {err}') from None
    if arr.shape != shape and (arr.ndim != len(shape) or any(
            s not in (-1, a) for s, a in zip(shape, arr.shape, strict=False))):
        dims = ['N' if s == -1 else str(s) for s in shape]
        want = f'({dims[0]},)' if len(dims) == 1 else '(' + ', '.join(dims) + ')'
        raise InputError(f'{name} must have shape {want}, got {arr.shape}')
    if not np.isfinite(arr).all():
        raise InputError(f'{name} contains NaN or inf')
    return arr


@dataclass(frozen=True)
class BodyModel:
    """An articulated metaball body (immutable).

    Attributes
    ----------
    skeleton : Skeleton
        Joints; the first six are the root's global DoF.
    parts : tuple of Part
        Body parts; each part's coefficients scale its metaballs and the offsets of the
        joints whose parent is the part's joint.
    keypoint_defs : tuple of KeypointDef
        The 15 keypoints of :data:`bodyfit_ros.keypoints.KEYPOINT_NAMES`, in that order.
    threshold : float
        Skin level ``T`` of eq. 3, in (0, 1).
    cutoff_d : float
        Metaballs with ``d_i >= cutoff_d`` contribute exactly 0 and are skipped; eq. 6 is
        shifted by ``exp(-2 cutoff_d)`` so that F stays continuous there.
    layout : BodyLayout
        The body's structure as index arrays (derived, read-only).
    """

    skeleton: Skeleton
    parts: tuple
    keypoint_defs: tuple
    threshold: float = DEFAULT_THRESHOLD
    cutoff_d: float = DEFAULT_CUTOFF_D
    layout: BodyLayout = field(init=False, repr=False, compare=False)
    _states: '_StateCache' = field(init=False, repr=False, compare=False)

    # ------------------------------------------------------------------ set-up
    def __post_init__(self):
        sk = self.skeleton
        parts = tuple(self.parts)
        object.__setattr__(self, 'parts', parts)
        object.__setattr__(self, 'keypoint_defs', tuple(self.keypoint_defs))
        if not 0.0 < float(self.threshold) < 1.0:
            raise ModelError(f'threshold must be in (0, 1), got {self.threshold!r}')
        if not (np.isfinite(self.cutoff_d) and float(self.cutoff_d) > 0):
            raise ModelError(f'cutoff_d must be > 0, got {self.cutoff_d!r}')
        if float(self.cutoff_d) < -0.5 * np.log(float(self.threshold)):
            raise ModelError('cutoff_d must be beyond the skin: cutoff_d >= -ln(T)/2')
        object.__setattr__(self, 'threshold', float(self.threshold))
        object.__setattr__(self, 'cutoff_d', float(self.cutoff_d))
        if sk.n < 6 or any(sk.revolute[:3]) or not all(sk.revolute[3:6]):
            raise ModelError('the first six joints must be the root: 3 prismatic, '
                             '3 revolute')
        if not parts:
            raise ModelError('body has no parts')
        names = [p.name for p in parts]
        if len(set(names)) != len(names):
            raise ModelError(f'part names must be unique, got {names}')
        layout = build_layout(sk, parts, self.keypoint_defs)
        object.__setattr__(self, 'layout', layout)
        object.__setattr__(self, '_states', _StateCache())

    # ------------------------------------------------------------------ names and sizes
    @property
    def dof_names(self) -> tuple:
        """Names of all DoF (= JointState and URDF joint names), root first."""
        return self.skeleton.names

    @property
    def n_dof(self) -> int:
        """Number of pose DoF (root included)."""
        return self.skeleton.n

    @property
    def lower(self) -> np.ndarray:
        """Lower bound of every DoF, shape (n_dof,)."""
        return self.skeleton.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper bound of every DoF, shape (n_dof,)."""
        return self.skeleton.upper

    @property
    def part_names(self) -> tuple:
        """Body part names, the order of the shape vector's blocks."""
        return tuple(p.name for p in self.parts)

    @property
    def n_parts(self) -> int:
        """Number of body parts B."""
        return len(self.parts)

    @property
    def n_shape(self) -> int:
        """Length of the shape vector, ``2 * n_parts`` (widths, then lengths)."""
        return 2 * len(self.parts)

    @property
    def shape_names(self) -> tuple:
        """``width.<part>`` then ``length.<part>`` labels of the shape vector."""
        return (tuple(f'width.{p}' for p in self.part_names)
                + tuple(f'length.{p}' for p in self.part_names))

    @property
    def root_part(self) -> int:
        """Index of the root part (the pelvis: the part no other part is above)."""
        return self.layout.root_part

    @property
    def n_metaballs(self) -> int:
        """Total number of metaballs M."""
        return self.layout.n_metaballs

    def default_shape(self) -> np.ndarray:
        """All coefficients 1.0, shape (n_shape,)."""
        return np.ones(self.n_shape)

    def rest_pose(self) -> np.ndarray:
        """All DoF 0 (upright A-pose at the origin), shape (n_dof,)."""
        return np.zeros(self.n_dof)

    def chain_mask(self) -> np.ndarray:
        """``mask[j, a]``: DoF ``a`` is on the chain from the root to joint ``j``.

        Returns
        -------
        ndarray of bool, shape (n_dof, n_dof)
            Read-only; row j is the set of DoF that move joint j's frame.
        """
        return self.layout.chain_mask

    # ------------------------------------------------------------------ validation
    def check_pose(self, pose, name: str = 'pose') -> np.ndarray:
        """``pose`` as an array of shape (n_dof,), finite (bounds are not enforced)."""
        return _finite(name, pose, (self.n_dof,))

    def check_poses(self, poses, name: str = 'poses') -> np.ndarray:
        """``poses`` as an array of shape (F, n_dof), finite."""
        return _finite(name, poses, (-1, self.n_dof))

    def check_shape(self, shape, name: str = 'shape') -> np.ndarray:
        """``shape`` as an array of shape (n_shape,), finite and > 0."""
        arr = _finite(name, shape, (self.n_shape,))
        if np.any(arr <= 0):
            k = int(np.argmax(arr <= 0))
            raise InputError(f'{name}[{k}] ({self.shape_names[k]}) must be > 0, '
                             f'got {arr[k]!r}')
        return arr

    # ------------------------------------------------------------------ kinematics
    def part_scales(self, shape) -> np.ndarray:
        """Per-axis scale ``s_b`` of every part, shape (B, 3), read-only.

        The latest few shapes' are cached (a fit asks for the same shape's at every
        evaluation).
        """
        key = None
        if type(shape) is np.ndarray and shape.dtype == np.float64 \
                and shape.shape == (self.n_shape,):
            key = shape.tobytes()
            found = self._states.find('scale_cache', key)
            if found is not None:
                return found[0]
        shape = self.check_shape(shape)
        layout = self.layout
        B = layout.n_parts
        scales = shape[:B, None] * layout.across + shape[B:, None] * layout.along
        scales.setflags(write=False)
        if key is not None:
            self._states.store('scale_cache', key, (scales,))
        return scales

    def _offset_scale(self, scales: np.ndarray) -> np.ndarray:
        op = self.layout.offset_part
        out = np.ones((self.n_dof, 3))
        has = op >= 0
        out[has] = scales[op[has]]
        return out

    def _fk(self, pose: np.ndarray, scales: np.ndarray):
        """World frames ``(R, t)`` of one pose, read-only; the latest few are cached.

        A fit evaluates every observation type (and the search along every silhouette ray)
        at the same state, so the kinematics of a state is computed once.
        """
        def forward():
            R, t = self.skeleton.forward(pose[None], self._offset_scale(scales))
            return R[0], t[0]

        return self._per_state('fk_cache', pose, scales, forward)

    def per_state(self, cache_name: str, pose, shape, make):
        """``make()`` (a tuple of arrays) for this state, cached for the latest few states.

        For quantities that others derive from a state of this body and ask for again at
        the same state (the silhouette rays' quadratic coefficients,
        :mod:`bodyfit_ros.fit.observations`); ``cache_name`` names one such quantity.
        """
        return self._per_state(cache_name, self.check_pose(pose), self.part_scales(shape),
                               make)

    def _per_state(self, cache_name: str, pose: np.ndarray, scales: np.ndarray, make):
        """``make()`` for this state, from the cache ``cache_name`` of the latest states.

        The arrays made are set read-only. The cache is a tuple replaced as a whole, so
        concurrent readers never see it half updated.
        """
        key = pose.tobytes() + scales.tobytes()
        value = self._states.find(cache_name, key)
        if value is None:
            value = make()
            for arr in value:
                arr.setflags(write=False)
            self._states.store(cache_name, key, value)
        return value

    def _field_plan(self, pose: np.ndarray, scales: np.ndarray, R: np.ndarray,
                    t: np.ndarray) -> FieldPlan:
        """What :meth:`evaluate` needs of a state before the points; the latest few cached."""
        return FieldPlan(*self._per_state('plan_cache', pose, scales,
                                          lambda: self._make_field_plan(scales, R, t)))

    def _make_field_plan(self, scales: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple:
        """The arrays of :class:`FieldPlan` for the part scales and joint frames of a state."""
        D, sk = self.layout, self.skeleton
        K = D.scaled_offset_joint.size
        plan = (np.empty((12, D.n_parts)), np.empty((3 * D.n_metaballs, 4)),
                np.empty((self.n_dof, 6)), np.empty((K, 3)), np.empty((K, 3)))
        field_kernel.field_plan(R, t, scales, self.cutoff_d, D.part_joint, D.ball_start,
                                D.ball_centres, D.ball_radii, D.ball_centre_over_radius,
                                sk.axes, sk.revolute, sk.parents, sk.offsets,
                                D.scaled_offset_joint, D.scaled_offset_part, D.across,
                                D.along, *plan)
        return plan

    def forward_kinematics(self, poses, shape):
        """World frames of every joint for one pose or F poses.

        Parameters
        ----------
        poses : ndarray, shape (n_dof,) or (F, n_dof)
        shape : ndarray, shape (n_shape,)

        Returns
        -------
        R : ndarray, shape (n_dof, 3, 3) or (F, n_dof, 3, 3)
        t : ndarray, shape (n_dof, 3) or (F, n_dof, 3)
        """
        arr = np.asarray(poses, dtype=float)
        single = arr.ndim == 1
        q = self.check_pose(arr)[None] if single else self.check_poses(arr)
        R, t = self.skeleton.forward(q, self._offset_scale(self.part_scales(shape)))
        return (R[0], t[0]) if single else (R, t)

    def joint_frames(self, pose, shape) -> Frames:
        """World transforms of every joint and part frame for one pose."""
        R, t = self._fk(self.check_pose(pose), self.part_scales(shape))
        R, t = R.copy(), t.copy()
        pf = self.layout.part_joint
        return Frames(self.dof_names, R, t, R[pf].copy(), t[pf].copy())

    def metaball_ellipsoids(self, pose, shape) -> Ellipsoids:
        """World centre, orientation and iso-``T`` semi-axes of every metaball.

        The arrays are read-only: the latest few states' are kept (several observation
        types ask for the same state's).
        """
        q = self.check_pose(pose)
        scales = self.part_scales(shape)
        R, t = self._fk(q, scales)

        def make():
            D = self.layout
            bp = D.ball_part
            Rb, tb = R[D.part_joint[bp]], t[D.part_joint[bp]]
            centres = np.einsum('mab,mb->ma', Rb, D.ball_centres * scales[bp]) + tb
            radii = D.ball_radii * scales[bp] * np.sqrt(-0.5 * np.log(self.threshold))
            return bp.copy(), centres, Rb, radii

        return Ellipsoids(*self._per_state('ellipsoid_cache', q, scales, make))

    # ------------------------------------------------------------------ field
    def evaluate(self, points, pose, shape, want_grad_x: bool = True,
                 want_jac_pose: bool = True, want_jac_shape: bool = True) -> FieldResult:
        """Field F (eq. 2) at world points, with its derivatives (eq. 12-14).

        Parameters
        ----------
        points : ndarray, shape (N, 3)
            Fixed world points, metres.
        pose : ndarray, shape (n_dof,)
            Root and joint values (any finite value; bounds are not enforced here).
        shape : ndarray, shape (n_shape,)
            Width then length coefficients, all > 0.
        want_grad_x, want_jac_pose, want_jac_shape : bool
            Which derivatives to compute (the others are None).

        Returns
        -------
        FieldResult
            ``F`` (N,), ``dF_dx`` (N, 3), ``dF_dpose`` (N, n_dof), ``dF_dshape``
            (N, n_shape).
        """
        x = np.ascontiguousarray(_finite('points', points, (-1, 3)))
        q = self.check_pose(pose)
        scales = self.part_scales(shape)
        D = self.layout
        N = x.shape[0]
        R, t = self._fk(q, scales)
        plan = self._field_plan(q, scales, R, t)
        F = np.empty(N)
        grad = np.empty((N if want_grad_x else 0, 3))
        jac_pose = np.empty((N if want_jac_pose else 0, self.n_dof))
        jac_shape = np.empty((N if want_jac_shape else 0, self.n_shape))
        field_kernel.evaluate_points(
            x, plan.part_boxes, plan.ball_rows, plan.dof_screws, D.ball_start, D.parent_part,
            D.parts_bottom_up, D.head_part, scales, D.across, D.segment_axis,
            D.ball_centre_over_radius, D.scaled_offset_part, D.scaled_offset_head,
            plan.offset_width_dir, plan.offset_length_dir, self.cutoff_d,
            F, grad, jac_pose, jac_shape)
        return FieldResult(F, grad if want_grad_x else None,
                           jac_pose if want_jac_pose else None,
                           jac_shape if want_jac_shape else None)

    def evaluate_second(self, points, pose, shape) -> tuple[np.ndarray, np.ndarray]:
        """Second derivatives of the field F at world points: in x, and of ∇F in the shape.

        What the metric scale ``1/|∇D|`` of the fit's point and ray residuals needs to
        follow the shape (:mod:`bodyfit_ros.fit.observations`); see
        :func:`bodyfit_ros.model.field_kernel.gradient_shape_points`.

        Parameters
        ----------
        points : ndarray, shape (N, 3)
            Fixed world points, metres.
        pose : ndarray, shape (n_dof,)
        shape : ndarray, shape (n_shape,)

        Returns
        -------
        hessian : ndarray, shape (N, 3, 3)
            ``∂²F/∂x²``, 1/m².
        grad_shape : ndarray, shape (N, n_shape, 3)
            ``∂(∂F/∂x)/∂shape_c``, 1/m.
        """
        x = np.ascontiguousarray(_finite('points', points, (-1, 3)))
        q = self.check_pose(pose)
        scales = self.part_scales(shape)
        D = self.layout
        R, t = self._fk(q, scales)
        plan = self._field_plan(q, scales, R, t)
        hessian = np.empty((x.shape[0], 3, 3))
        grad_shape = np.empty((x.shape[0], self.n_shape, 3))
        field_kernel.gradient_shape_points(
            x, plan.part_boxes, plan.ball_rows, D.ball_start, D.parent_part,
            D.parts_bottom_up, scales, D.across, D.segment_axis, D.ball_centre_over_radius,
            D.scaled_offset_part, D.scaled_offset_head, plan.offset_width_dir,
            plan.offset_length_dir, self.cutoff_d, hessian, grad_shape)
        return hessian, grad_shape

    def field(self, points, pose, shape) -> np.ndarray:
        """Field value only, shape (N,) (see :meth:`evaluate`)."""
        return self.evaluate(points, pose, shape, False, False, False).F

    # ------------------------------------------------------------------ keypoints
    def keypoints(self, pose, shape, jac: bool = False) -> KeypointResult:
        """The 15 keypoints of DESIGN.md §5 in world coordinates, optionally with Jacobians.

        Parameters
        ----------
        pose : ndarray, shape (n_dof,)
        shape : ndarray, shape (n_shape,)
        jac : bool
            Also return ``d_dpose`` (15, 3, n_dof) and ``d_dshape`` (15, 3, n_shape).

        Returns
        -------
        KeypointResult
        """
        q = self.check_pose(pose)
        scales = self.part_scales(shape)
        R, t = self._fk(q, scales)
        D = self.layout
        B = D.n_parts
        S = D.keypoints                                     # the keypoints' source points
        has = S.part >= 0
        local = S.point.copy()
        local[has] *= scales[S.part[has]]
        p = t[S.joint] + np.einsum('sab,sb->sa', R[S.joint], local)   # (n_src, 3)
        pos = S.weights @ p                                              # (K, 3)
        if not jac:
            return KeypointResult(pos)
        sk = self.skeleton
        w = np.einsum('jab,jb->ja', R, sk.axes)                             # world axes
        # eq. 13 for every (source, DoF above it): w_a x (p - o_a), or w_a if prismatic
        mv = np.where(sk.revolute[None, :, None],
                      np.cross(w[None], p[:, None] - t[None]), w[None])     # (n_src, n, 3)
        mv *= S.chain[:, :, None]
        d_pose = np.einsum('ks,sna->kan', S.weights, mv)
        # Shape: every scaled offset above the source, and the source's own local point.
        op = D.offset_part
        par = np.maximum(sk.parents, 0)
        off_w = np.einsum('jab,jb->ja', R[par], sk.offsets * D.across[op])  # (n, 3)
        off_l = np.einsum('jab,jb->ja', R[par], sk.offsets * D.along[op])
        onehot = np.zeros((self.n_dof, B))
        onehot[op >= 0, op[op >= 0]] = 1.0
        chain = S.chain
        d_src = np.zeros((len(p), 3, 2 * B))
        d_src[:, :, :B] = np.einsum('sj,ja,jb->sab', chain, off_w, onehot)
        d_src[:, :, B:] = np.einsum('sj,ja,jb->sab', chain, off_l, onehot)
        Rs = R[S.joint[has]]
        pt = S.point[has]
        sp = S.part[has]
        rows = np.flatnonzero(has)
        d_src[rows, :, sp] += np.einsum('sab,sb->sa', Rs, pt * D.across[sp])
        d_src[rows, :, B + sp] += np.einsum('sab,sb->sa', Rs, pt * D.along[sp])
        d_shape = np.einsum('ks,sab->kab', S.weights, d_src)
        return KeypointResult(pos, d_pose, d_shape)

    def attached_shape_jacobian(self, pose, shape, joints, parts, unit_local) -> np.ndarray:
        """Shape Jacobian of points rigid with the parts whose scale they take (eq. 14).

        A point ``X = t_j + R_j (p ∘ s_b)`` of joint frame j, with ``p`` its position at
        unit shape in that frame and ``s_b`` the per-axis scale of part b, moves with the
        shape through every scaled joint offset above j (which translates the frame) and
        through its own part's scale.

        Parameters
        ----------
        pose : ndarray, shape (n_dof,)
        shape : ndarray, shape (n_shape,)
        joints : ndarray of int, shape (K,)
            Joint frame of every point.
        parts : ndarray of int, shape (K,)
            Part whose scale every point's local position takes.
        unit_local : ndarray, shape (K, 3)
            ``p``, metres at unit shape.

        Returns
        -------
        ndarray, shape (K, 3, n_shape)
            ``∂X/∂shape``, metres.
        """
        q = self.check_pose(pose)
        R, _ = self._fk(q, self.part_scales(shape))
        D, sk = self.layout, self.skeleton
        B = D.n_parts
        joints, parts = np.asarray(joints, dtype=int), np.asarray(parts, dtype=int)
        unit_local = np.asarray(unit_local, dtype=float)
        op = D.offset_part
        par = np.maximum(sk.parents, 0)
        onehot = np.zeros((self.n_dof, B))
        onehot[op >= 0, op[op >= 0]] = 1.0
        chain = self.chain_mask()[joints].astype(float)                       # (K, n)
        out = np.empty((len(joints), 3, 2 * B))
        for block, mask in ((0, D.across), (B, D.along)):
            offset_dir = np.einsum('jab,jb->ja', R[par], sk.offsets * mask[op])  # (n, 3)
            # Σ_j chain[k, j] offset_dir[j, a] onehot[j, b], as one matrix product.
            per_joint = (offset_dir[:, :, None] * onehot[:, None, :]).reshape(len(op), 3 * B)
            out[:, :, block:block + B] = (chain @ per_joint).reshape(-1, 3, B)
            own = np.einsum('kab,kb->ka', R[joints], unit_local * mask[parts])
            out[np.arange(len(joints)), :, block + parts] += own
        return out

    def keypoints_batch(self, poses, shape) -> np.ndarray:
        """Keypoints for F poses, shape (F, 15, 3) (no Jacobians)."""
        q = self.check_poses(poses)
        scales = self.part_scales(shape)
        R, t = self.skeleton.forward(q, self._offset_scale(scales))
        S = self.layout.keypoints
        has = S.part >= 0
        local = S.point.copy()
        local[has] *= scales[S.part[has]]
        p = t[:, S.joint] + np.einsum('fsab,sb->fsa', R[:, S.joint], local)
        return np.einsum('ks,fsa->fka', S.weights, p)

    def segment_lengths(self, shape) -> dict:
        """Lengths of :data:`bodyfit_ros.keypoints.SEGMENTS` in metres, at the rest pose.

        All are rigid (pose-invariant) except ``spine`` (pelvis to neck), which crosses the
        waist joint.
        """
        pos = self.keypoints(self.rest_pose(), shape).positions
        index = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
        return {name: float(np.linalg.norm(pos[index[a]] - pos[index[b]]))
                for name, (a, b) in SEGMENTS.items()}

    def joint_offsets(self, shape) -> np.ndarray:
        """Every joint's offset from its parent at this shape, shape (n_dof, 3), metres."""
        return self.skeleton.offsets * self._offset_scale(self.part_scales(shape))

    def bone_lengths(self, shape) -> np.ndarray:
        """Length of every scaled joint offset, shape (n_dof,), metres."""
        return np.linalg.norm(self.joint_offsets(shape), axis=1)

