"""Observation types of the least-squares fit (paper §2.1–2.3) and their Jacobians.

Every observation type turns data into residuals ``r`` (shape (m,)) with Jacobians with
respect to the pose (m, n_dof) and, when the shape is free, the shape (m, n_shape). Each
type carries its a priori standard deviation σ (eq. 10: weights ``p = σ₀² / σ²``) and a
robust loss; :mod:`bodyfit_ros.fit.problem` whitens and combines them (eq. 11).

Two residuals of a 3-D point x against the skin ``{F = T}`` are offered (DESIGN.md §6):

``'algebraic'``, the paper's §2.2 choice::

    r = F(x) − T,                       ∂r/∂θ = ∂F/∂θ

``'metric'``, a first-order signed distance to the skin in metres. With the
pseudo-distance ``G(x) = −½ ln F(x)`` (exactly the algebraic distance d of eq. 5 for a
single metaball, so ``G = G_T = −½ ln T`` on its skin) and the Gauss–Newton choice of
holding the normaliser ``|∇G|`` fixed::

    r = (G − G_T) / |∇G| = 2 F (G − G_T) / |∇F|,      ∂r/∂θ = −(∂F/∂θ) / |∇F|

Unlike ``sqrt(G)`` (DESIGN.md's D), ``G`` is defined inside the body too, where F > 1 is
possible; unlike ``F − T``, its gradient does not vanish away from the surface. Points the
model's field does not reach at all (F = 0 beyond every metaball's cut-off) carry no
information on the pose; they get a zero residual and Jacobian and count as outliers.
"""

from dataclasses import dataclass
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


def _skin_residual(body, points, pose, shape, kind: str, want_shape: bool) -> TermResiduals:
    """The point-to-skin residual of ``kind`` at fixed world points (see module doc)."""
    result = body.evaluate(points, pose, shape, want_grad_x=(kind == 'metric'),
                           want_jac_pose=True, want_jac_shape=want_shape)
    F = result.F
    T = body.threshold
    if kind == 'algebraic':
        valid = F > 0.0
        return TermResiduals(F - T, result.dF_dpose, result.dF_dshape, valid)
    grad_norm = np.linalg.norm(result.dF_dx, axis=1)
    valid = (F > 0.0) & (grad_norm > 1e-12)
    safe_F = np.where(valid, F, 1.0)
    inv_norm = np.where(valid, 1.0 / np.where(valid, grad_norm, 1.0), 0.0)
    G = -0.5 * np.log(safe_F)
    G_T = -0.5 * np.log(T)
    r = np.where(valid, 2.0 * safe_F * (G - G_T) * inv_norm, 0.0)
    jac_pose = -result.dF_dpose * inv_norm[:, None]
    jac_shape = None if result.dF_dshape is None else -result.dF_dshape * inv_norm[:, None]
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
    """

    points: np.ndarray
    sigma: float = 0.015
    kind: str = 'metric'
    loss: str = 'cauchy'
    loss_scale: float = 2.0
    name: str = 'points'

    def __post_init__(self):
        object.__setattr__(self, 'points', _points_array(self.points, 'points'))
        if self.kind not in POINT_RESIDUALS:
            raise InputError(f'point residual kind must be one of {POINT_RESIDUALS}, '
                             f'got {self.kind!r}')
        if not self.sigma > 0:
            raise InputError(f'sigma must be > 0, got {self.sigma}')

    def __len__(self) -> int:
        return len(self.points)

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians at a state (see the module doc for the formulas)."""
        return _skin_residual(body, self.points, pose, shape, self.kind, want_shape)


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

    def closest_points(self, body, pose, shape) -> np.ndarray:
        """The point of every ray where the model's field is largest, shape (R, 3).

        Starts from the best of the few metaballs whose ellipsoidal distance (eq. 5) comes
        closest to the ray — each the minimum of a quadratic in t, found analytically —
        then refines t by
        Newton steps on ``∂F/∂t = ∇F · u`` with the second derivative from the field
        values.
        """
        origins, directions = self.rays.origins, self.rays.directions
        ell = body.metaball_ellipsoids(pose, shape)
        # Ellipsoid frame: A = diag(1 / (s l)) Rᵀ; ``ell.radii`` are s l sqrt(G_T).
        G_T = -0.5 * np.log(body.threshold)
        inv_radii = np.sqrt(G_T) / ell.radii                        # (M, 3)
        # a = A (o - c), b = A u for every (ray, metaball) pair.
        rel = origins[:, None, :] - ell.centres[None, :, :]           # (R, M, 3)
        a = np.einsum('mji,rmj->rmi', ell.rotations, rel) * inv_radii
        b = np.einsum('mji,rj->rmi', ell.rotations, directions) * inv_radii
        bb = np.einsum('rmi,rmi->rm', b, b)
        t_m = -np.einsum('rmi,rmi->rm', a, b) / bb
        d_min = np.einsum('rmi,rmi->rm', a, a) + t_m * np.einsum('rmi,rmi->rm', a, b)
        # Blending can put the field's maximum near another metaball than the closest:
        # try the closest few and keep the one with the largest field.
        k = min(self.candidates, d_min.shape[1])
        nearest = np.argpartition(d_min, k - 1, axis=1)[:, :k]
        t_candidates = np.maximum(np.take_along_axis(t_m, nearest, axis=1), 0.0)   # (R, k)
        samples = origins[:, None, :] + t_candidates[..., None] * directions[:, None, :]
        F = body.field(samples.reshape(-1, 3), pose, shape).reshape(-1, k)
        t = t_candidates[np.arange(len(t_candidates)), np.argmax(F, axis=1)]
        step = 0.01
        for _ in range(self.refine_steps):
            samples = (origins[:, None, :] + (t[:, None] + np.array([-step, 0.0, step]))[..., None]
                       * directions[:, None, :])
            F = body.field(samples.reshape(-1, 3), pose, shape).reshape(-1, 3)
            slope = (F[:, 2] - F[:, 0]) / (2 * step)
            curvature = (F[:, 2] - 2 * F[:, 1] + F[:, 0]) / step ** 2
            newton = np.where(curvature < 0, -slope / np.where(curvature < 0, curvature, -1.0),
                              np.sign(slope) * step)
            t = np.maximum(t + np.clip(newton, -3 * step, 3 * step), 0.0)
        return origins + t[:, None] * directions

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Residuals and Jacobians of the tangency constraint at ``x*`` (envelope theorem)."""
        points = self.closest_points(body, pose, shape)
        result = _skin_residual(body, points, pose, shape, self.kind, want_shape)
        if not self.must_hit:
            return result
        # A ray that meets the skin is inside it at x* (F > T): satisfied, no residual.
        miss = result.residuals > 0 if self.kind == 'metric' else result.residuals < 0
        return TermResiduals(np.where(miss, result.residuals, 0.0),
                             result.jac_pose * miss[:, None],
                             None if result.jac_shape is None
                             else result.jac_shape * miss[:, None],
                             result.valid)
