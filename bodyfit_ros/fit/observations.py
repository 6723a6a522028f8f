"""Observation types of the least-squares fit (paper §2.1–2.3) and their Jacobians.

Every observation type turns data into residuals ``r`` (shape (m,)) with Jacobians with
respect to the pose (m, n_dof) and, when the shape is free, the shape (m, n_shape). Each
type carries its a priori standard deviation σ (eq. 10: weights ``p = σ₀² / σ²``) and a
robust loss; :mod:`bodyfit_ros.fit.problem` whitens and combines them (eq. 11).

Two residuals of a 3-D point x against the skin ``{F = T}`` are offered (DESIGN.md §6):

``'algebraic'``, the paper's §2.2 choice::

    r = F(x) − T,                       ∂r/∂θ = ∂F/∂θ

``'metric'``, a signed distance to the skin in metres, from DESIGN.md §6's pseudo-distance
``D(x) = sqrt(G(x))`` with ``G = −½ ln F`` (for a single metaball G is exactly the
algebraic distance d of eq. 5, so D grows linearly away from its centre and ``D = D_T``
on its skin)::

    r = s · (D − D_T),        ∂r/∂θ = s · ∂D/∂θ = −s · (∂F/∂θ) / (4 F D)

The scale ``s = 1 / |∇D|`` turns D into metres; it is evaluated once per fit, at the
starting state (:meth:`PointObservations.prepare`), and held during the LM iterations so
that the residual the solver minimises is one fixed function with an exact Jacobian
(re-evaluating it at every step would make the Gauss–Newton model inconsistent with the
cost). The shape Jacobian is the exception: it is the derivative of the residual whose
scale is re-frozen at the state, ``s ∂D/∂θ + (D − D_T) ∂s/∂θ``
(:func:`_metric_shape_jacobian`), because a shape fit compares its states by their
re-frozen costs and a width's change moves ``|∇D|`` as much as ``D`` (with the scale held,
the shape gradient can point against the re-frozen cost's). Deep inside the body, where
``G`` approaches 0 (F → 1), D is clamped at ``sqrt(G_MIN)``. Points the model's field
does not reach at all (F = 0 beyond every metaball's cut-off) carry no information on the
pose; they get a zero residual and Jacobian and count as outliers.
"""

from dataclasses import dataclass, field, replace
from typing import NamedTuple, Protocol

import numpy as np

from bodyfit_ros.errors import FitError, InputError
from bodyfit_ros.fit.rays import (
    RayQuadratics,
    field_along_rays,
    newton_along_rays,
    ray_quadratics,
    search_along_rays,
)
from bodyfit_ros.fit.skin_distance import (
    G_MIN,
    MAX_SCALE_M,
    MIN_FIELD,
    metric_residual,
    metric_scale_of_field,
)
from bodyfit_ros.model.body import FieldResult
from bodyfit_ros.vision.camera import Rays

#: Point residual kinds of :class:`PointObservations`.
POINT_RESIDUALS = ('metric', 'algebraic')


class TermResiduals(NamedTuple):
    """Residuals of one observation type at one state.

    Attributes
    ----------
    residuals : ndarray, shape (m,)
        Raw residuals (metres for metric terms), before whitening by ``sigma``.
    jac_pose : ndarray, shape (m, n_dof)
    jac_shape : ndarray, shape (m, n_shape) or None
        None when the shape was not asked for.
    valid : ndarray of bool, shape (m,)
        Observations the model explains at all (the others have zero rows).
    field : FieldSample, optional
        The model's field at the points the residuals come from (types that have
        ``field_points``): with it, a term re-frozen at the same state needs no new
        evaluation of the model when it asks for the same points.
    active : ndarray of int, optional
        The rows whose Jacobian may be nonzero; the others are exactly zero (None: any
        row), so that the normal equations can skip them.
    """

    residuals: np.ndarray
    jac_pose: np.ndarray
    jac_shape: np.ndarray | None
    valid: np.ndarray
    field: 'FieldSample | None' = None
    active: np.ndarray | None = None


class FieldSample(NamedTuple):
    """The model's field at some points of one state.

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        World points, metres.
    result : FieldResult
        ``F``, ``dF_dx``, ``dF_dpose`` and (when the shape is free) ``dF_dshape`` there.
    """

    points: np.ndarray
    result: FieldResult

    def covers(self, points: np.ndarray, want_shape: bool) -> bool:
        """Whether this sample holds all a term needs at ``points``."""
        result = self.result
        if result.dF_dx is None or result.dF_dpose is None:
            return False
        if want_shape and (result.dF_dshape is None or result.dgrad_dshape is None):
            return False
        return self.points is points or (self.points.shape == points.shape
                                          and np.array_equal(self.points, points))


class ObservationTerm(Protocol):
    """What :class:`bodyfit_ros.fit.problem.FitProblem` asks of every observation type.

    A term turns data into residuals at a state (:meth:`evaluate`); its a priori σ and
    robust loss weight them (eq. 10–11). The other methods are capabilities that some
    types have; :class:`TermDefaults` gives every one of them its no-op, so a type
    implements only what it has. Terms are immutable: the methods that change a term
    return a copy, or the term itself when nothing changes.

    Attributes
    ----------
    name : str
        The type's name in the fit's statistics.
    sigma : float
        A priori standard deviation of a residual, in the residuals' unit (eq. 10).
    loss : str
        Robust loss (:data:`bodyfit_ros.fit.losses.LOSSES`).
    loss_scale : float
        Where the loss departs from quadratic, in units of ``sigma``.
    """

    name: str
    sigma: float
    loss: str
    loss_scale: float

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians at a state (shape Jacobian only with ``want_shape``)."""

    def prepare(self, body, pose, shape) -> 'ObservationTerm':
        """The copy with this state's per-fit constants frozen; itself when it has none."""

    def stage(self, body, pose, shape) -> 'ObservationTerm':
        """What :meth:`prepare` does before it needs the field at its points.

        :meth:`freeze` finishes it from the field at :meth:`field_points`; the term
        itself when there is nothing to do.
        """

    def field_points(self, body, pose, shape) -> np.ndarray | None:
        """World points (N, 3) whose field the residuals come from; None: not such a term.

        A problem evaluates the model once at all its terms' field points and hands each
        its share (:meth:`residuals_from_field`, :meth:`freeze`).
        """

    def freeze(self, body, sample: 'FieldSample') -> 'ObservationTerm':
        """The staged copy finished from the field at its :meth:`field_points`."""

    def residuals_from_field(self, body, sample: 'FieldSample',
                             jacobians: bool = True) -> TermResiduals:
        """:meth:`evaluate` from the field at :meth:`field_points`.

        Without ``jacobians`` the Jacobians are None (for the cost alone).
        """

    def cost_residuals(self, body, pose, shape) -> TermResiduals | None:
        """Residuals without Jacobians by a cheaper way than :meth:`evaluate`.

        None when the term has no such way.
        """

    def subsample(self, keep: int) -> 'ObservationTerm':
        """An even subsample of ``keep`` observations that stands for all of them.

        The term itself when its type is not subsampled.
        """


class TermDefaults:
    """The no-op of every optional capability of :class:`ObservationTerm`.

    A type derives from it and implements :meth:`ObservationTerm.evaluate` and the
    capabilities it has.
    """

    def prepare(self, body, pose, shape):
        """No per-fit constants: the term itself."""
        return self

    def stage(self, body, pose, shape):
        """All of :meth:`prepare` (which needs no field here)."""
        return self.prepare(body, pose, shape)

    def field_points(self, body, pose, shape) -> np.ndarray | None:
        """None: the residuals do not come from the field at points of the term."""
        return None

    def freeze(self, body, sample: 'FieldSample'):
        """Nothing to finish: the term itself."""
        return self

    def residuals_from_field(self, body, sample: 'FieldSample',
                             jacobians: bool = True) -> TermResiduals:
        """Never asked of a term without :meth:`field_points`."""
        raise FitError(f'{type(self).__name__} has no field points to take residuals from')

    def cost_residuals(self, body, pose, shape) -> TermResiduals | None:
        """None: the cost comes from :meth:`ObservationTerm.evaluate`."""
        return None

    def subsample(self, keep: int):
        """Not subsampled: the term itself."""
        return self


def evaluate_fields(body, pose, shape, point_sets, want_shape: bool) -> list:
    """The field at several sets of points of one state, in one evaluation of the model.

    Parameters
    ----------
    body : BodyModel
    pose : ndarray, shape (n_dof,)
    shape : ndarray, shape (n_shape,)
    point_sets : sequence of ndarray, shape (N_k, 3)
    want_shape : bool
        Also the shape Jacobian.

    Returns
    -------
    list of FieldSample
        One per set, with ``dF_dx`` and the pose Jacobian (views into one result).
    """
    point_sets = list(point_sets)
    if not point_sets:
        return []
    stacked = np.concatenate(point_sets) if len(point_sets) > 1 else point_sets[0]
    result = body.evaluate(stacked, pose, shape, want_grad_x=True, want_jac_pose=True,
                           want_jac_shape=want_shape)
    hessian = dgrad_dshape = None
    if want_shape:          # the metric scale's change with the shape needs them
        hessian, dgrad_dshape = body.evaluate_second(stacked, pose, shape)
    bounds = np.cumsum([0] + [len(points) for points in point_sets])
    samples = []
    for points, a, b in zip(point_sets, bounds[:-1], bounds[1:], strict=True):
        samples.append(FieldSample(points, FieldResult(
            result.F[a:b], result.dF_dx[a:b], result.dF_dpose[a:b],
            None if result.dF_dshape is None else result.dF_dshape[a:b],
            None if hessian is None else hessian[a:b],
            None if dgrad_dshape is None else dgrad_dshape[a:b])))
    return samples


def _field_distance(F: np.ndarray):
    """``(D, valid, clamped)`` of field values: D = sqrt(max(−½ ln F, G_MIN))."""
    valid = F > MIN_FIELD
    G = -0.5 * np.log(np.where(valid, F, 1.0))
    clamped = G < G_MIN
    return np.sqrt(np.maximum(G, G_MIN)), valid, clamped


def metric_scale(body, points, pose, shape) -> np.ndarray:
    """``s = 1 / |∇D|`` at world points (metres per unit of D), shape (N,)."""
    return _scale_of_field(body.evaluate(points, pose, shape, want_grad_x=True,
                                         want_jac_pose=False, want_jac_shape=False))


def _scale_of_field(result) -> np.ndarray:
    """:func:`metric_scale` from a :class:`FieldResult` that holds ``F`` and ``dF_dx``."""
    return metric_scale_of_field(result.F, result.dF_dx)


def _residual_of_field(body, sample: FieldSample, kind: str,
                       scale: np.ndarray | None, jacobians: bool = True,
                       directions: np.ndarray | None = None) -> TermResiduals:
    """The point-to-skin residual of ``kind`` from the field at the points (module doc).

    ``scale`` None (metric kind): the scale at these points, from ``dF_dx``. Without
    ``jacobians`` the Jacobians are None (for the cost alone). ``directions`` (N, 3): the
    points are the closest points of rays of these unit directions, which move along
    their rays with the shape (:func:`_metric_shape_jacobian`).
    """
    result = sample.result
    F = result.F
    if kind == 'algebraic':
        valid = F > 0.0
        if not jacobians:
            return TermResiduals(F - body.threshold, None, None, valid, sample)
        return TermResiduals(F - body.threshold, result.dF_dpose, result.dF_dshape, valid,
                             sample)
    if scale is None:
        scale = _scale_of_field(result)
    # dr/dθ = s dD/dθ = −s (dF/dθ) / (4 F D); zero where D is clamped.
    r, valid, factor = metric_residual(F, scale, _skin_distance(body), jacobians)
    if not jacobians:
        return TermResiduals(r, None, None, valid, sample)
    jac_pose = result.dF_dpose * factor[:, None]
    jac_shape = None
    if result.dF_dshape is not None:
        jac_shape = _metric_shape_jacobian(body, result, scale, directions)
    return TermResiduals(r, jac_pose, jac_shape, valid, sample)


def _metric_shape_jacobian(body, result, scale: np.ndarray,
                           directions: np.ndarray | None) -> np.ndarray:
    """``∂r/∂θ`` of the metric residual ``r = s (D − D_T)`` with ``s = 1/|∇D|`` re-frozen.

    The metric scale is frozen at the state the residual is taken at; a fit that
    re-freezes it at every state (:class:`bodyfit_ros.fit.refine.BatchProblem`) minimises
    ``s(θ) (D(θ) − D_T)``, whose shape derivative has the scale's change too::

        ∂r/∂θ = s ∂D/∂θ + (D − D_T) ∂s/∂θ
        ∂s/∂θ = −s β(∂∇F/∂θ, ∂F/∂θ),   β(g, f) = n·g / |∇F| − f (1/F − 1/(4 F D²))

    (``n = ∇F/|∇F|``; from ``|∇D| = |∇F| / (4 F D)``, ``∂D/∂F = −1/(4 F D)``; the
    ``1/(4 F D²)`` part is absent where D is clamped, and ``∂s/∂θ = 0`` where the scale
    is capped at :data:`MAX_SCALE_M`). For a ray's closest point ``x* = o + t* u``, which
    moves along its ray with the shape (``∂t*/∂θ = −(u·∂∇F/∂θ) / (uᵀ∇²F u)``, from
    ``u·∇F(x*) = 0``), the same terms of ``x`` are added: ``β(∇²F u, u·∇F) ∂t*/∂θ`` in the
    scale and ``(u·∇F) ∂t*/∂θ`` in F.

    Parameters
    ----------
    result : FieldResult
        With ``dF_dx``, ``dF_dshape`` and ``dgrad_dshape`` (and ``d2F_dx2`` for rays).
    scale : ndarray, shape (N,)
        The scale the residual holds.
    directions : ndarray, shape (N, 3) or None
        Unit ray directions when the points are rays' closest points.

    Returns
    -------
    ndarray, shape (N, n_shape)
    """
    F, grad, dF = result.F, result.dF_dx, result.dF_dshape
    dgrad = result.dgrad_dshape
    if dgrad is None:
        raise FitError('the metric shape Jacobian needs the field\'s second derivatives')
    D, valid, clamped = _field_distance(F)
    valid &= scale > 0
    D_T = _skin_distance(body)
    safe_F = np.where(valid, F, 1.0)
    norm = np.linalg.norm(grad, axis=1)
    safe_norm = np.where(norm > 0, norm, 1.0)
    normal = grad / safe_norm[:, None]
    value_weight = 1.0 / safe_F - np.where(clamped, 0.0, 1.0 / (4.0 * safe_F * D * D))
    total_dF = dF
    total_dgrad_n = np.einsum('ncx,nx->nc', dgrad, normal)
    if directions is not None and result.d2F_dx2 is not None:
        u = directions
        hessian_u = np.einsum('nxy,ny->nx', result.d2F_dx2, u)              # ∇²F u
        curvature = np.einsum('nx,nx->n', u, hessian_u)
        along = np.where(curvature < 0, -1.0 / np.where(curvature < 0, curvature, -1.0), 0.0)
        dt = np.einsum('ncx,nx->nc', dgrad, u) * along[:, None]          # ∂t*/∂θ
        slope = np.einsum('nx,nx->n', u, grad)                           # u·∇F
        hu_n = np.einsum('nx,nx->n', normal, hessian_u)
        total_dF = dF + slope[:, None] * dt
        total_dgrad_n = total_dgrad_n + hu_n[:, None] * dt
    dD = np.where(valid & ~clamped, -1.0 / np.maximum(4.0 * safe_F * D, MIN_FIELD), 0.0)
    dD = dD[:, None] * total_dF
    current = _scale_of_field(result)
    follows = valid & (current > 0) & (current < MAX_SCALE_M) & (norm > 0)
    beta = total_dgrad_n / safe_norm[:, None] - total_dF * value_weight[:, None]
    d_scale = np.where(follows[:, None], -current[:, None] * beta, 0.0)
    offset = np.where(valid, D - D_T, 0.0)
    return np.where(valid[:, None], scale[:, None] * dD + offset[:, None] * d_scale, 0.0)


def _skin_distance(body) -> float:
    """``D_T = sqrt(−½ ln T)``: the pseudo-distance D on the skin."""
    return float(np.sqrt(-0.5 * np.log(body.threshold)))


def _sample(body, points, pose, shape, want_shape: bool) -> FieldSample:
    return evaluate_fields(body, pose, shape, [points], want_shape)[0]


def _state_key(body, pose, shape) -> tuple:
    """What identifies a state: the body model itself (by identity), pose and shape."""
    return (_Same(body), np.asarray(pose, dtype=float).tobytes(),
            np.asarray(shape, dtype=float).tobytes())


class _Same:
    """Wraps an object so that keys compare it by identity (and keep it alive)."""

    __slots__ = ('obj',)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other):
        return isinstance(other, _Same) and other.obj is self.obj

    def __hash__(self):
        return id(self.obj)


def _with_constants(term, **constants):
    """A copy of a frozen term with new per-fit constants (its data unchanged).

    What ``dataclasses.replace`` does, without running the term's validation of its
    data again (the re-freezes of a fit make thousands of such copies a second).
    """
    copy = object.__new__(type(term))
    copy.__dict__.update(term.__dict__)
    copy.__dict__.update(constants)
    return copy


def _points_array(points, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f'{name} must have shape (N, 3), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise InputError(f'{name} contains NaN or inf (drop invalid stereo points first)')
    return arr


def even_subsample(count: int, keep: int) -> np.ndarray:
    """Indices of an even (deterministic) subsample of ``keep`` out of ``count``."""
    if count <= keep:
        return np.arange(count)
    return np.round(np.linspace(0, count - 1, keep)).astype(int)


class _FieldScaled(TermDefaults):
    """The metric scale of a term whose residuals come from the field at its points."""

    def subsample(self, keep: int):
        """An even subsample of ``keep`` observations that stands for all of them.

        Each kept observation carries the weight ``w = len(self) / keep`` of those it
        stands for: σ is divided and the loss scale multiplied by ``√w``, which makes
        every robust loss ``ρ(s) = c² ρ₁(s / c²)`` exactly ``w ρ``, so the cost estimates
        the full set's and keeps its balance with the other terms and the priors (coarse
        fits, :class:`bodyfit_ros.fit.tracker.Tracker`). Returns ``self`` when ``keep``
        covers all.
        """
        pick = even_subsample(len(self), keep)
        if len(pick) == len(self):
            return self
        root = np.sqrt(len(self) / len(pick))
        return replace(self, sigma=self.sigma / root, loss_scale=self.loss_scale * root,
                       **self._subset(pick))

    def freeze(self, body, sample: FieldSample):
        """The copy whose metric scale comes from the field at :meth:`field_points`."""
        if self.kind != 'metric':
            return self
        return _with_constants(self, scale=_scale_of_field(sample.result))


@dataclass(frozen=True)
class PointObservations(_FieldScaled):
    """Stereo 3-D points that must lie on the skin (paper §2.2).

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        Points in the fit's world frame (the point cloud's), metres.
    sigma : float
        A priori standard deviation: metres for ``'metric'``, field units for
        ``'algebraic'``.
    kind : str
        ``'metric'`` or ``'algebraic'`` (see the module doc).
    loss : str
        Robust loss against stereo outliers and background points.
    loss_scale : float
        Where the loss departs from quadratic, in units of ``sigma``.
    scale : ndarray, shape (N,), optional
        The metric scale held during a fit (:meth:`prepare`); None = evaluate it anew at
        every state (its change is then not in the Jacobian).
    """

    points: np.ndarray
    sigma: float = 0.015
    kind: str = 'metric'
    loss: str = 'cauchy'
    loss_scale: float = 2.0
    name: str = 'points'
    scale: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, 'points', _points_array(self.points, 'points'))
        if self.kind not in POINT_RESIDUALS:
            raise InputError(f'point residual kind must be one of {POINT_RESIDUALS}, '
                             f'got {self.kind!r}')
        if not self.sigma > 0:
            raise InputError(f'sigma must be > 0, got {self.sigma}')

    def __len__(self) -> int:
        return len(self.points)

    def _subset(self, pick: np.ndarray) -> dict:
        return dict(points=self.points[pick],
                    scale=None if self.scale is None else self.scale[pick])

    def prepare(self, body, pose, shape) -> 'PointObservations':
        """A copy whose metric scale is frozen at this state (for one fit)."""
        if self.kind != 'metric':
            return self
        return _with_constants(self, scale=metric_scale(body, self.points, pose, shape))

    # The staged form of prepare/evaluate, which lets a problem evaluate the model once
    # for all its terms (:class:`bodyfit_ros.fit.problem.FitProblem`):
    #   evaluate = residuals_from_field(field at field_points)
    #   prepare  = stage, then freeze(field at the staged term's field_points)
    def stage(self, body, pose, shape) -> 'PointObservations':
        """What :meth:`prepare` does before it needs the field: nothing for points."""
        return self

    def field_points(self, body, pose, shape) -> np.ndarray:
        """Where the residuals need the model's field at a state: the points, (N, 3)."""
        return self.points

    def residuals_from_field(self, body, sample: FieldSample,
                             jacobians: bool = True) -> TermResiduals:
        """:meth:`evaluate` from the field at :meth:`field_points`.

        Without ``jacobians`` the Jacobians are None (for the cost alone).
        """
        return _residual_of_field(body, sample, self.kind, self.scale, jacobians)

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians at a state (see the module doc for the formulas)."""
        return self.residuals_from_field(body, _sample(body, self.points, pose, shape,
                                                       want_shape))


@dataclass(frozen=True)
class SilhouetteObservations(_FieldScaled):
    """Silhouette rays that must graze the skin (paper §2.3).

    Each outline pixel defines a camera ray ``o + t u``. The constraint applies at the
    point ``x*`` of the ray where the field is largest (the model's closest approach):
    there the ray must be tangent to the skin, ``F(x*) = T``. ``x*`` moves with the model,
    but since ``∂F/∂t = 0`` at ``x*`` (an extremum along the ray) the total derivative of
    ``F(x*(θ), θ)`` equals the partial one at fixed ``x*`` (the envelope theorem), so the
    Jacobian is that of a fixed point — the simplification DESIGN.md §6 asks to verify
    against finite differences (see the tests). The residual is the same metric or
    algebraic distance as for points, evaluated at ``x*``.

    Attributes
    ----------
    rays : Rays
        Unit-direction rays in the fit's world frame.
    sigma : float
        A priori standard deviation of the ray-to-skin distance (metres for ``'metric'``).
    kind, loss, loss_scale : see :class:`PointObservations`.
    refine_steps : int
        Newton steps of the 1-D search for ``x*`` after the analytic initial guess.
    candidates : int
        Metaballs nearest to the ray whose closest approach starts the search.
    must_hit : bool
        One-sided *coverage* rays through the inside of a silhouette: they must meet the
        skin (``F(x*) >= T``), so only a ray that misses the model has a residual. These
        pull a model part toward silhouette pixels it does not explain.
    scale : ndarray, shape (R,), optional
        Metric scale per ray held during a fit (see :class:`PointObservations`).
    start_t : ndarray, shape (R,), optional
        Where the search for each ray's closest point starts (set by :meth:`prepare`);
        None = a global search at every evaluation.
    """

    rays: Rays
    sigma: float = 0.01
    kind: str = 'metric'
    loss: str = 'huber'
    loss_scale: float = 2.0
    refine_steps: int = 3
    candidates: int = 4
    must_hit: bool = False
    name: str = 'silhouette'
    scale: np.ndarray | None = None
    start_t: np.ndarray | None = None
    # (state, rays, closest points, their t) found by :meth:`stage`, so that
    # :meth:`field_points` at the same state does not search again.
    _staged: tuple | None = field(default=None, compare=False, repr=False)
    # The latest state's RayQuadratics, shared by the copies of this term (the solver's
    # trial state is the next re-freeze's state).
    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        _points_array(self.rays.origins, 'ray origins')
        _points_array(self.rays.directions, 'ray directions')
        if self.kind not in POINT_RESIDUALS:
            raise InputError(f'silhouette residual kind must be one of {POINT_RESIDUALS}, '
                             f'got {self.kind!r}')
        if not self.sigma > 0:
            raise InputError(f'sigma must be > 0, got {self.sigma}')

    def __len__(self) -> int:
        return len(self.rays)

    def _subset(self, pick: np.ndarray) -> dict:
        return dict(rays=Rays(self.rays.origins[pick], self.rays.directions[pick]),
                    scale=None if self.scale is None else self.scale[pick],
                    start_t=None if self.start_t is None else self.start_t[pick],
                    _staged=None, _memo={})

    def prepare(self, body, pose, shape) -> 'SilhouetteObservations':
        """A copy holding this state's closest-point search and metric scale.

        Later searches during the fit start from this one's result; the metric kind also
        freezes its scale at the closest points that :meth:`evaluate` finds at this state.
        """
        staged = self.stage(body, pose, shape)
        if self.kind != 'metric':
            return staged
        points = staged.field_points(body, pose, shape)
        return _with_constants(staged, scale=metric_scale(body, points, pose, shape))

    def stage(self, body, pose, shape) -> 'SilhouetteObservations':
        """What :meth:`prepare` does before it needs the field: the global search."""
        quadratics = self._quadratics(body, pose, shape)
        start = newton_along_rays(quadratics, search_along_rays(quadratics, self.candidates),
                                  self.refine_steps)
        # Where :meth:`field_points` puts x* at this state: one warm step further.
        t = newton_along_rays(quadratics, start, 1)
        return _with_constants(self, start_t=start,
                       _staged=(_state_key(body, pose, shape), self.rays, self._points(t), t))

    def field_points(self, body, pose, shape) -> np.ndarray:
        """Where the residuals need the model's field: the closest points, (R, 3)."""
        staged = self._staged_at(body, pose, shape)
        if staged is not None:
            return staged[2]
        return self.closest_points(body, pose, shape, self.start_t)

    def _closest_t(self, body, pose, shape) -> np.ndarray:
        """Distances along the rays of :meth:`field_points`, shape (R,), metres."""
        staged = self._staged_at(body, pose, shape)
        if staged is not None:
            return staged[3]
        return self._search(self._quadratics(body, pose, shape), self.start_t)

    def _staged_at(self, body, pose, shape) -> tuple | None:
        """What :meth:`stage` found, when it was at this state and for these rays."""
        staged = self._staged
        if (staged is not None and staged[1] is self.rays
                and staged[0] == _state_key(body, pose, shape)):
            return staged
        return None

    def residuals_from_field(self, body, sample: FieldSample,
                             jacobians: bool = True) -> TermResiduals:
        """:meth:`evaluate` from the field at :meth:`field_points`.

        Without ``jacobians`` the Jacobians are None (for the cost alone).
        """
        return self._one_sided(_residual_of_field(body, sample, self.kind, self.scale,
                                                  jacobians, self.rays.directions))

    def cost_residuals(self, body, pose, shape) -> TermResiduals | None:
        """The residuals of :meth:`evaluate` without Jacobians, and without evaluating the body.

        The field at the closest points (the same points as :meth:`field_points`) comes from
        the rays' quadratics (:func:`field_along_rays`), which the search needs anyway, so a
        trial state's cost costs no evaluation of the model. None when the residual needs
        the field's gradient (a metric term whose scale is not frozen).

        Returns
        -------
        TermResiduals or None
            ``jac_pose`` and ``jac_shape`` None, ``field`` None.
        """
        if self.kind == 'metric' and self.scale is None:
            return None
        quadratics = self._quadratics(body, pose, shape)
        F = field_along_rays(quadratics, self._closest_t(body, pose, shape), derivatives=False)
        if self.kind == 'algebraic':
            result = TermResiduals(F - body.threshold, None, None, F > 0.0)
        else:
            r, valid, _ = metric_residual(F, self.scale, _skin_distance(body),
                                          with_factor=False)
            result = TermResiduals(r, None, None, valid)
        return self._one_sided(result)

    def _quadratics(self, body, pose, shape) -> RayQuadratics:
        key = _state_key(body, pose, shape)
        cached = self._memo.get('quadratics')
        if cached is not None and cached[0] == key and cached[1] is self.rays:
            return cached[2]
        quadratics = ray_quadratics(body, self.rays, pose, shape)
        self._memo['quadratics'] = (key, self.rays, quadratics)
        return quadratics

    def _points(self, t: np.ndarray) -> np.ndarray:
        return self.rays.origins + t[:, None] * self.rays.directions

    def closest_points(self, body, pose, shape, start_t: np.ndarray | None = None
                       ) -> np.ndarray:
        """The point of every ray where the model's field is largest, shape (R, 3).

        Without ``start_t``: starts from the best of the few metaballs whose ellipsoidal
        distance (eq. 5) comes closest to the ray (:func:`search_along_rays`), then
        ``refine_steps`` Newton steps (:func:`newton_along_rays`). ``start_t`` (R,), e.g.
        the search's result at the start of the fit, skips the global search: the model
        moved little since, one Newton step follows it.
        """
        return self._points(self._search(self._quadratics(body, pose, shape), start_t))

    def _search(self, quadratics: RayQuadratics, start_t: np.ndarray | None) -> np.ndarray:
        """Distances along the rays of :meth:`closest_points`, shape (R,), metres."""
        if start_t is None:
            return newton_along_rays(quadratics, search_along_rays(quadratics, self.candidates),
                                     self.refine_steps)
        return newton_along_rays(quadratics, np.asarray(start_t, dtype=float), 1)

    def closest_distances(self, body, pose, shape) -> np.ndarray:
        """Distances t along the rays of the global search's start, shape (R,)."""
        return search_along_rays(self._quadratics(body, pose, shape), self.candidates)

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians of the tangency constraint at ``x*`` (envelope theorem)."""
        points = self.field_points(body, pose, shape)
        return self.residuals_from_field(body, _sample(body, points, pose, shape, want_shape))

    def _one_sided(self, result: TermResiduals) -> TermResiduals:
        if not self.must_hit:
            return result
        # A ray that meets the skin is inside it at x* (F > T): satisfied, no residual.
        miss = result.residuals > 0 if self.kind == 'metric' else result.residuals < 0
        return TermResiduals(np.where(miss, result.residuals, 0.0),
                             None if result.jac_pose is None else result.jac_pose * miss[:, None],
                             None if result.jac_shape is None
                             else result.jac_shape * miss[:, None],
                             result.valid, result.field)
