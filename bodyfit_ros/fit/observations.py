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

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from bodyfit_ros.errors import InputError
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
    """

    residuals: np.ndarray
    jac_pose: np.ndarray
    jac_shape: np.ndarray | None
    valid: np.ndarray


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
    result = body.evaluate(points, pose, shape, want_grad_x=True, want_jac_pose=False,
                           want_jac_shape=False)
    D, valid, _ = _field_distance(result.F)
    grad_D = np.linalg.norm(result.dF_dx, axis=1) / np.maximum(4.0 * result.F * D, 1e-300)
    scale = np.where(valid & (grad_D > 0), 1.0 / np.maximum(grad_D, 1e-12), 0.0)
    return np.minimum(scale, MAX_SCALE_M)


def _skin_residual(body, points, pose, shape, kind: str, want_shape: bool,
                   scale: np.ndarray | None = None) -> TermResiduals:
    """The point-to-skin residual of ``kind`` at fixed world points (see module doc)."""
    result = body.evaluate(points, pose, shape, want_grad_x=False,
                           want_jac_pose=True, want_jac_shape=want_shape)
    F = result.F
    if kind == 'algebraic':
        valid = F > 0.0
        return TermResiduals(F - body.threshold, result.dF_dpose, result.dF_dshape, valid)
    if scale is None:
        scale = metric_scale(body, points, pose, shape)
    D, valid, clamped = _field_distance(F)
    valid &= scale > 0
    D_T = np.sqrt(-0.5 * np.log(body.threshold))
    r = np.where(valid, scale * (D - D_T), 0.0)
    # dD/dθ = −(dF/dθ) / (4 F D); zero where D is clamped.
    factor = np.where(valid & ~clamped, -scale / np.maximum(4.0 * F * D, 1e-300), 0.0)
    jac_pose = result.dF_dpose * factor[:, None]
    jac_shape = None if result.dF_dshape is None else result.dF_dshape * factor[:, None]
    return TermResiduals(r, jac_pose, jac_shape, valid)


def _points_array(points, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f'{name} must have shape (N, 3), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise InputError(f'{name} contains NaN or inf (drop invalid stereo points first)')
    return arr


@dataclass(frozen=True)
class PointObservations:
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

    def prepare(self, body, pose, shape) -> 'PointObservations':
        """A copy whose metric scale is frozen at this state (for one fit)."""
        if self.kind != 'metric':
            return self
        return replace(self, scale=metric_scale(body, self.points, pose, shape))

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians at a state (see the module doc for the formulas)."""
        return _skin_residual(body, self.points, pose, shape, self.kind, want_shape,
                              self.scale)


@dataclass(frozen=True)
class SilhouetteObservations:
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

    def prepare(self, body, pose, shape) -> 'SilhouetteObservations':
        """A copy holding this state's closest-point search and metric scale.

        Later searches during the fit start from this one's result; the metric kind also
        freezes its scale at these closest points.
        """
        t = self._refine(body, pose, shape, self.closest_distances(body, pose, shape))
        prepared = replace(self, start_t=t)
        if self.kind != 'metric':
            return prepared
        points = self.rays.origins + t[:, None] * self.rays.directions
        return replace(prepared, scale=metric_scale(body, points, pose, shape))

    def closest_points(self, body, pose, shape, start_t: np.ndarray | None = None
                       ) -> np.ndarray:
        """The point of every ray where the model's field is largest, shape (R, 3).

        Without ``start_t``: starts from the best of the few metaballs whose ellipsoidal
        distance (eq. 5) comes closest to the ray — each the minimum of a quadratic in t,
        found analytically. Then t is refined by Newton steps on ``∂F/∂t = ∇F · u`` with
        the second derivative from field values 1 cm apart. ``start_t`` (R,), e.g. the
        search's result at the start of the fit, skips the global search.
        """
        if start_t is None:
            t = self._refine(body, pose, shape, self.closest_distances(body, pose, shape))
        else:
            # Warm start: the model moved little since the search, one step follows it.
            t = self._refine(body, pose, shape, np.asarray(start_t, dtype=float), steps=1)
        return self.rays.origins + t[:, None] * self.rays.directions

    def closest_distances(self, body, pose, shape) -> np.ndarray:
        """Distances t along the rays of the global search's start, shape (R,)."""
        origins, directions = self.rays.origins, self.rays.directions
        ell = body.metaball_ellipsoids(pose, shape)
        # Ellipsoid frame: A = diag(1 / (s l)) Rᵀ; ``ell.radii`` are s l sqrt(G_T).
        G_T = -0.5 * np.log(body.threshold)
        inv_radii = np.sqrt(G_T) / ell.radii                        # (M, 3)
        # a = A (o − c), b = A u for every (ray, metaball) pair, as batched products
        # (row vectors: v Rᵢ gives Rᵢᵀ v).
        a = np.matmul((origins[None, :, :] - ell.centres[:, None, :]), ell.rotations)
        a *= inv_radii[:, None, :]                                    # (M, R, 3)
        b = np.matmul(directions[None, :, :], ell.rotations) * inv_radii[:, None, :]
        ab = np.einsum('mri,mri->rm', a, b)
        bb = np.einsum('mri,mri->rm', b, b)
        t_m = -ab / bb
        d_min = np.einsum('mri,mri->rm', a, a) + t_m * ab
        # Blending can put the field's maximum near another metaball than the closest:
        # try the closest few and keep the one with the largest field.
        k = min(self.candidates, d_min.shape[1])
        nearest = np.argpartition(d_min, k - 1, axis=1)[:, :k]
        t_candidates = np.maximum(np.take_along_axis(t_m, nearest, axis=1), 0.0)   # (R, k)
        samples = origins[:, None, :] + t_candidates[..., None] * directions[:, None, :]
        F = body.field(samples.reshape(-1, 3), pose, shape).reshape(-1, k)
        return t_candidates[np.arange(len(t_candidates)), np.argmax(F, axis=1)]

    def _refine(self, body, pose, shape, t: np.ndarray, steps: int | None = None
                ) -> np.ndarray:
        origins, directions = self.rays.origins, self.rays.directions
        step = 0.01
        for _ in range(self.refine_steps if steps is None else steps):
            samples = (origins[:, None, :] + (t[:, None] + np.array([-step, 0.0, step]))[..., None]
                       * directions[:, None, :])
            F = body.field(samples.reshape(-1, 3), pose, shape).reshape(-1, 3)
            slope = (F[:, 2] - F[:, 0]) / (2 * step)
            curvature = (F[:, 2] - 2 * F[:, 1] + F[:, 0]) / step ** 2
            newton = np.where(curvature < 0, -slope / np.where(curvature < 0, curvature, -1.0),
                              np.sign(slope) * step)
            t = np.maximum(t + np.clip(newton, -3 * step, 3 * step), 0.0)
        return t

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians of the tangency constraint at ``x*`` (envelope theorem)."""
        points = self.closest_points(body, pose, shape, self.start_t)
        result = _skin_residual(body, points, pose, shape, self.kind, want_shape, self.scale)
        if not self.must_hit:
            return result
        # A ray that meets the skin is inside it at x* (F > T): satisfied, no residual.
        miss = result.residuals > 0 if self.kind == 'metric' else result.residuals < 0
        return TermResiduals(np.where(miss, result.residuals, 0.0),
                             result.jac_pose * miss[:, None],
                             None if result.jac_shape is None
                             else result.jac_shape * miss[:, None],
                             result.valid)
