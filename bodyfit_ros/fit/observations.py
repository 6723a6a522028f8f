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
cost). Deep inside the body, where ``G`` approaches 0 (F → 1), D is clamped at
``sqrt(G_MIN)``. Points the model's field does not reach at all (F = 0 beyond every
metaball's cut-off) carry no information on the pose; they get a zero residual and
Jacobian and count as outliers.
"""

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from bodyfit_ros.errors import InputError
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
        if want_shape and result.dF_dshape is None:
            return False
        return self.points is points or (self.points.shape == points.shape
                                          and np.array_equal(self.points, points))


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
    bounds = np.cumsum([0] + [len(points) for points in point_sets])
    samples = []
    for points, a, b in zip(point_sets, bounds[:-1], bounds[1:], strict=True):
        samples.append(FieldSample(points, FieldResult(
            result.F[a:b], result.dF_dx[a:b], result.dF_dpose[a:b],
            None if result.dF_dshape is None else result.dF_dshape[a:b])))
    return samples


#: Smallest G used for D = sqrt(G) (deep inside the body), dimensionless.
G_MIN = 0.01
#: Largest metric scale s = 1/|∇D|, metres (where the field is nearly flat).
MAX_SCALE_M = 1.0


def _field_distance(F: np.ndarray):
    """``(D, valid, clamped)`` of field values: D = sqrt(max(−½ ln F, G_MIN))."""
    valid = F > 1e-300
    G = -0.5 * np.log(np.where(valid, F, 1.0))
    clamped = G < G_MIN
    return np.sqrt(np.maximum(G, G_MIN)), valid, clamped


def metric_scale(body, points, pose, shape) -> np.ndarray:
    """``s = 1 / |∇D|`` at world points (metres per unit of D), shape (N,)."""
    return _scale_of_field(body.evaluate(points, pose, shape, want_grad_x=True,
                                         want_jac_pose=False, want_jac_shape=False))


def _scale_of_field(result) -> np.ndarray:
    """:func:`metric_scale` from a :class:`FieldResult` that holds ``F`` and ``dF_dx``."""
    D, valid, _ = _field_distance(result.F)
    grad_D = np.linalg.norm(result.dF_dx, axis=1) / np.maximum(4.0 * result.F * D, 1e-300)
    scale = np.where(valid & (grad_D > 0), 1.0 / np.maximum(grad_D, 1e-12), 0.0)
    return np.minimum(scale, MAX_SCALE_M)


def _residual_of_field(body, sample: FieldSample, kind: str,
                       scale: np.ndarray | None, jacobians: bool = True) -> TermResiduals:
    """The point-to-skin residual of ``kind`` from the field at the points (module doc).

    ``scale`` None (metric kind): the scale at these points, from ``dF_dx``. Without
    ``jacobians`` the Jacobians are None (for the cost alone).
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
    r, valid, D, clamped = _metric_residual(body, F, scale)
    if not jacobians:
        return TermResiduals(r, None, None, valid, sample)
    # dD/dθ = −(dF/dθ) / (4 F D); zero where D is clamped.
    factor = np.where(valid & ~clamped, -scale / np.maximum(4.0 * F * D, 1e-300), 0.0)
    jac_pose = result.dF_dpose * factor[:, None]
    jac_shape = None if result.dF_dshape is None else result.dF_dshape * factor[:, None]
    return TermResiduals(r, jac_pose, jac_shape, valid, sample)


def _metric_residual(body, F: np.ndarray, scale: np.ndarray):
    """``(r, valid, D, clamped)``: the metric residual ``s (D − D_T)`` of field values F."""
    D, valid, clamped = _field_distance(F)
    valid &= scale > 0
    D_T = np.sqrt(-0.5 * np.log(body.threshold))
    r = np.where(valid, scale * (D - D_T), 0.0)
    return r, valid, D, clamped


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


class _FieldScaled:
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
        return replace(self, scale=_scale_of_field(sample.result))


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
        return replace(self, scale=metric_scale(body, self.points, pose, shape))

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
        return replace(staged, scale=metric_scale(body, points, pose, shape))

    def stage(self, body, pose, shape) -> 'SilhouetteObservations':
        """What :meth:`prepare` does before it needs the field: the global search."""
        quadratics = self._quadratics(body, pose, shape)
        start = newton_along_rays(quadratics, search_along_rays(quadratics, self.candidates),
                                  self.refine_steps)
        # Where :meth:`field_points` puts x* at this state: one warm step further.
        t = newton_along_rays(quadratics, start, 1)
        return replace(self, start_t=start,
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
                                                  jacobians))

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
            r, valid, _, _ = _metric_residual(body, F, self.scale)
            result = TermResiduals(r, None, None, valid)
        return self._one_sided(result)

    def _quadratics(self, body, pose, shape) -> 'RayQuadratics':
        key = _state_key(body, pose, shape)
        cached = self._memo.get('quadratics')
        if cached is not None and cached[0] == key and cached[1] is self.rays:
            return cached[2]
        features = self._memo.get('features')
        if features is None or features[0] is not self.rays:
            features = (self.rays, ray_features(self.rays))
            self._memo['features'] = features
        quadratics = ray_quadratics(body, self.rays, pose, shape, features[1])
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

    def _search(self, quadratics: 'RayQuadratics', start_t: np.ndarray | None) -> np.ndarray:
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


class RayQuadratics(NamedTuple):
    """Every metaball's algebraic distance along every ray, a quadratic in t.

    For the ray ``o + t u`` (``|u| = 1``) and metaball i with ``A_i = diag(1 / (s l)_i)
    R_iᵀ`` and world centre ``c_i`` (eq. 5)::

        d_i(t) = |A_i (o − c_i + t u)|² = aa + 2 ab t + bb t²,   smallest at t_i = −ab / bb

    so the field ``F(t) = Σ_i f_i(d_i(t))`` (eq. 2, 6') and its derivatives along the ray
    follow without evaluating the body model point by point. A metaball whose smallest
    d_i along a ray is beyond the cut-off adds exactly 0 there at every t: only the pairs
    the field reaches are kept.

    Attributes
    ----------
    t_min : ndarray, shape (R, M)
        Where each metaball's d_i is smallest along each ray, metres.
    d_min : ndarray, shape (R, M)
        That smallest d_i, dimensionless.
    ray : ndarray of int, shape (P,)
        Ray of every (ray, metaball) pair with ``d_min`` below the cut-off, ascending
        (pairs in ray-major order, metaballs ascending within a ray).
    aa, ab, bb : ndarray, shape (P,)
        The pairs' coefficients (``bb > 0``): dimensionless, per metre, per m².
    cutoff_d : float
        The body's cut-off of d (:attr:`BodyModel.cutoff_d`).
    four_bb : ndarray, shape (P,)
        ``4 bb`` (1/m²), the constant part of ``∂²f_i/∂t²`` (:func:`field_along_rays`),
        computed once per state for the Newton steps that all use it.
    """

    t_min: np.ndarray
    d_min: np.ndarray
    ray: np.ndarray
    aa: np.ndarray
    ab: np.ndarray
    bb: np.ndarray
    cutoff_d: float
    four_bb: np.ndarray

    @property
    def count(self) -> int:
        """Number of rays R."""
        return self.t_min.shape[0]


def ray_quadratics(body, rays: Rays, pose, shape,
                   features: np.ndarray | None = None) -> RayQuadratics:
    """:class:`RayQuadratics` of ``rays`` against ``body`` at a state.

    With ``Q_i = A_iᵀ A_i`` (3 × 3, symmetric) the coefficients are quadratic forms in
    the ray's origin and direction::

        bb = uᵀ Q u,   ab = (o − c)ᵀ Q u,   aa = (o − c)ᵀ Q (o − c)

    computed for all pairs as one product of per-ray features
    ``[u⊗u, o⊗u, u, o⊗o, o, 1]`` (R, 34) (:func:`ray_features`; pass them as
    ``features`` when the same rays are used again) by per-metaball coefficients
    (34, 3 M), which the latest states keep (all ray terms of a state share them).
    """
    if features is None:
        features = ray_features(rays)
    coefficients = _ray_coefficients(body, pose, shape)
    count = coefficients.shape[1] // 3
    # The one product is kept as it is (not split per coefficient): BLAS's rounding of an
    # element depends on the shapes, and the pairs below depend on these exact values.
    values = features @ coefficients                                    # (R, 3 M)
    per_ball = values.reshape(-1, 3, count)
    aa, ab, bb = per_ball[:, 0], per_ball[:, 1], per_ball[:, 2]
    # t_min = −ab / bb and d_min = aa + t_min ab, in place: the same roundings with two
    # (R, M) arrays made instead of four.
    t_min = np.divide(ab, bb)
    np.negative(t_min, out=t_min)
    d_min = np.multiply(t_min, ab)
    d_min += aa
    pairs = np.flatnonzero(d_min < body.cutoff_d)           # ray * M + ball, ray-major
    ray = pairs // count
    # Where each pair's aa sits in the flat product (row ray, column ball; ab and bb
    # follow M and 2 M further): gathers along one axis instead of fancy (ray, ball).
    at = pairs + (2 * count) * ray
    flat = values.reshape(-1)
    pair_bb = flat[at + 2 * count]
    return RayQuadratics(t_min, d_min, ray, flat[at], flat[at + count], pair_bb,
                         body.cutoff_d, 4.0 * pair_bb)


def ray_features(rays: Rays) -> np.ndarray:
    """Per-ray features ``[u⊗u, o⊗u, u, o⊗o, o, 1]`` of :func:`ray_quadratics`, (R, 34)."""
    o, u = rays.origins, rays.directions
    features = np.empty((len(u), 34))
    features[:, 0:9] = (u[:, :, None] * u[:, None, :]).reshape(-1, 9)
    features[:, 9:18] = (o[:, :, None] * u[:, None, :]).reshape(-1, 9)
    features[:, 18:21] = u
    features[:, 21:30] = (o[:, :, None] * o[:, None, :]).reshape(-1, 9)
    features[:, 30:33] = o
    features[:, 33] = 1.0
    return features


def _ray_coefficients(body, pose, shape) -> np.ndarray:
    """Per-metaball coefficients of :func:`ray_quadratics`, (34, 3 M), read-only.

    Columns: aa, ab, bb, each a block of M metaballs. The latest states' are kept by the
    body (:meth:`~bodyfit_ros.model.body.BodyModel.per_state`): all ray terms of a state
    share them.
    """
    return body.per_state('ray_coefficients', pose, shape,
                          lambda: (_make_ray_coefficients(body, pose, shape),))[0]


def _make_ray_coefficients(body, pose, shape) -> np.ndarray:
    ell = body.metaball_ellipsoids(pose, shape)
    # ``ell.radii`` are s l sqrt(G_T): A = diag(1 / (s l)) Rᵀ.
    inv_radii = np.sqrt(-0.5 * np.log(body.threshold)) / ell.radii             # (M, 3)
    scaled = ell.rotations * inv_radii[:, None, :]                              # R diag(1/sl)
    Q = np.einsum('mij,mkj->mik', scaled, scaled)                               # (M, 3, 3)
    Qc = np.einsum('mij,mj->mi', Q, ell.centres)                                # (M, 3)
    count = len(Q)
    Q9 = Q.reshape(count, 9).T
    coefficients = np.zeros((34, 3, count))        # per metaball: columns aa, ab, bb
    coefficients[0:9, 2] = Q9                                   # u⊗u → bb
    coefficients[9:18, 1] = Q9                                  # o⊗u → ab
    coefficients[18:21, 1] = -Qc.T                              # u   → ab
    coefficients[21:30, 0] = Q9                                 # o⊗o → aa
    coefficients[30:33, 0] = -2.0 * Qc.T                        # o   → aa
    coefficients[33, 0] = np.einsum('mi,mi->m', ell.centres, Qc)    # 1 → aa
    return coefficients.reshape(34, -1)


def field_along_rays(quadratics: RayQuadratics, t: np.ndarray, derivatives: bool = True):
    """The body's field at distances t along the rays, and its derivatives in t.

    Parameters
    ----------
    quadratics : RayQuadratics
    t : ndarray, shape (R,) or (R, k)
        Distances along the rays, metres (k per ray for the second form).
    derivatives : bool

    Returns
    -------
    F : ndarray, shape of ``t``
        Field value, the same as :meth:`BodyModel.field` at ``o + t u``.
    dF, d2F : ndarray, shape of ``t``
        ``∂F/∂t`` (1/m) and ``∂²F/∂t²`` (1/m²), only with ``derivatives``::

            f_i = exp(−2 d_i) − exp(−2 d_cut)    (0 beyond the cut-off)
            ∂f_i/∂t = −2 d_i′ exp(−2 d_i),       d_i′ = 2 (ab + bb t)
            ∂²f_i/∂t² = (4 d_i′² − 4 bb) exp(−2 d_i)

    Notes
    -----
    Every pair's terms are computed in one pass each, mostly in place (making fresh
    arrays of the pairs' size costs about as much as the arithmetic), then summed per ray
    by ``np.bincount`` in pair order. ``f_i`` needs no mask: beyond the cut-off
    ``min(d_i, d_cut) = d_cut`` makes it exactly 0; the derivatives do. The (R, k) form
    runs over (k, P) rows (long contiguous passes) and sums them in one ``np.bincount``.
    """
    q = quadratics
    ray, cut = q.ray, q.cutoff_d
    count = t.shape[0]
    if t.ndim == 2:
        k = t.shape[1]
        tp = np.take(np.ascontiguousarray(t.T), ray, axis=1)                # (k, P)
        index = (ray + count * np.arange(k)[:, None]).reshape(-1)          # row-major bins
    else:
        k, tp, index = 1, t[ray], ray                                       # (P,)

    def total(values):
        sums = np.bincount(index, values.reshape(-1), minlength=count * k)
        return sums.reshape(k, count).T if t.ndim == 2 else sums

    if derivatives:
        half_slope = q.bb * tp                                  # ½ ∂d_i/∂t = ab + bb t
        half_slope += q.ab
        d = q.ab + half_slope
    else:
        d = q.bb * tp
        d += q.ab
        d += q.ab
    d *= tp
    d += q.aa                                                   # d_i = aa + t (2 ab + bb t)
    if derivatives:
        near = d < cut
    np.minimum(d, cut, out=d)
    d *= -2.0
    e = np.exp(d, out=d)                                        # exp(−2 min(d_i, d_cut))
    if not derivatives:
        e -= np.exp(-2.0 * cut)                                 # f_i, in place
        return total(e)
    f = e - np.exp(-2.0 * cut)
    F = total(f)
    e *= near
    dF = -4.0 * total(np.multiply(half_slope, e, out=f))
    curvature_term = np.multiply(half_slope, 16.0, out=tp)
    curvature_term *= half_slope
    curvature_term -= q.four_bb
    curvature_term *= e
    return F, dF, total(curvature_term)


def search_along_rays(quadratics: RayQuadratics, candidates: int) -> np.ndarray:
    """Start of the search for the field's maximum along every ray, t (R,), metres.

    Each metaball's d_i is smallest at ``t_i``; blending can put the field's maximum near
    another metaball than the closest, so the ``candidates`` metaballs with the smallest
    minimum are tried and the one where the field is largest wins. A tie (typically a ray
    the field reaches at none of its candidates, F = 0 at all) goes to the first of the
    candidates in the order ``np.argpartition`` lists them, as it always did.
    """
    d_min = quadratics.d_min
    rays, balls = d_min.shape
    k = max(1, min(int(candidates), balls))
    # The k smallest of a row are those at or below its k-th smallest value whenever
    # exactly k are (no tie at that value): sorting the short rows is about 3 times
    # faster than np.argpartition, which only the rows with such ties need.
    kth = np.sort(d_min, axis=1)[:, k - 1]
    chosen = d_min <= kth[:, None]
    # Every row has at least k chosen (its k smallest) unless its k-th value is NaN.
    if np.count_nonzero(chosen) == rays * k and not np.isnan(kth).any():
        exact = np.ones(rays, dtype=bool)
        nearest = np.flatnonzero(chosen).reshape(rays, k)       # flat (ray, ball) index
    else:
        exact = np.count_nonzero(chosen, axis=1) == k
        chosen &= exact[:, None]
        nearest = np.empty((rays, k), dtype=np.intp)
        nearest[exact] = np.flatnonzero(chosen).reshape(-1, k)
        nearest[~exact] = _partition_nearest(d_min, np.flatnonzero(~exact), k)
    t_min = quadratics.t_min.reshape(-1)
    # The field at each rank of candidate in turn (faster than the (R, k) form for few).
    F = np.column_stack([field_along_rays(quadratics, np.maximum(t_min[column], 0.0),
                                          derivatives=False) for column in nearest.T])
    best = np.argmax(F, axis=1)
    every = np.arange(rays)
    # Rows from the sort list their candidates by metaball, not in np.argpartition's
    # order: where the largest F is not unique, take the first of the tied candidates in
    # that order.
    tied = np.flatnonzero(exact & (np.count_nonzero(F == F[every, best][:, None], axis=1)
                                   > 1))
    winner = nearest[every, best]
    if tied.size:
        listed = _partition_nearest(d_min, tied, k)                                # (T, k)
        is_max = F[tied] == F[tied, best[tied]][:, None]                           # (T, k)
        # Of the listed candidates, those among the maxima (by flat index).
        listed_max = np.any((listed[:, :, None] == nearest[tied][:, None, :])
                            & is_max[:, None, :], axis=2)
        winner[tied] = listed[np.arange(tied.size), np.argmax(listed_max, axis=1)]
    return np.maximum(t_min[winner], 0.0)


def _partition_nearest(d_min: np.ndarray, rows: np.ndarray, k: int) -> np.ndarray:
    """Flat indices (ray · M + ball) of ``rows``' k smallest ``d_min``, (len(rows), k).

    In the order ``np.argpartition`` lists them (row by row, independent of the others).
    """
    nearest = np.argpartition(d_min[rows], k - 1, axis=1)[:, :k]
    return nearest + (rows * d_min.shape[1])[:, None]


def newton_along_rays(quadratics: RayQuadratics, t: np.ndarray, steps: int,
                      step_m: float = 0.01) -> np.ndarray:
    """Newton steps toward the field's maximum along every ray, t (R,), metres.

    Minimises ``G = −½ ln F`` along the ray, which for one metaball is the quadratic d_i
    itself (one step lands on its minimum)::

        δ = −G′ / G″ = F F′ / (F′² − F F″)

    Where ``G`` is not convex (between two parts) the step is ``step_m`` uphill in F;
    every step is clipped to ``3 step_m`` and t kept ≥ 0. Rays the field does not reach
    (F = 0) keep their t.
    """
    t = np.asarray(t, dtype=float)
    limit = 3.0 * step_m
    for _ in range(int(steps)):
        F, dF, d2F = field_along_rays(quadratics, t)
        curvature = dF * dF
        curvature -= F * d2F
        convex = F > 0
        convex &= curvature > 0
        step = np.sign(dF)
        step *= step_m
        np.divide(F * dF, curvature, out=step, where=convex)
        np.maximum(step, -limit, out=step)
        np.minimum(step, limit, out=step)
        t = t + step
        np.maximum(t, 0.0, out=t)
    return t
