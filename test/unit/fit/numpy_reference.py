"""The numpy implementations the compiled kernels replaced, kept as test oracles.

These are the product's numerics before issue 12 (``bodyfit_ros.fit.rays``,
``bodyfit_ros.fit.inside``, ``bodyfit_ros.fit.interpenetration`` before their loops were
compiled), unchanged but for taking and returning the same types as the kernels:
the tests check that every kernel agrees with them.
"""

import numpy as np

from bodyfit_ros.fit.rays import RayQuadratics
from bodyfit_ros.vision.camera import Rays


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
    first = np.searchsorted(ray, np.arange(len(features) + 1)).astype(np.int64)
    return RayQuadratics(t_min, d_min, ray.astype(np.int64), flat[at], flat[at + count],
                         pair_bb, body.cutoff_d, first)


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
    return body.per_state('reference_ray_coefficients', pose, shape,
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
    curvature_term -= 4.0 * q.bb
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
