"""Ray numerics of the silhouette terms: the field along camera rays (paper §2.3).

A camera ray ``o + t u`` (``|u| = 1``) meets every metaball's ellipsoidal distance (eq. 5)
as a quadratic in t, so the field along a ray (eq. 2, 6') and its derivatives follow from
three coefficients per (ray, metaball) pair without evaluating the body model point by
point. :class:`bodyfit_ros.fit.observations.SilhouetteObservations` uses them to find every
ray's closest approach to the model (the maximum of F along it) and the field there.

The loops are compiled kernels (:mod:`bodyfit_ros.compiled`, explicit signatures: they
take C-contiguous float64 / int64 arrays, which the Python functions here make).
"""

from typing import NamedTuple

import numpy as np

from bodyfit_ros.compiled import kernel
from bodyfit_ros.fit.kernel_types import (
    B1,
    F8,
    I8,
    IN_F1,
    IN_F2,
    IN_I1,
    IN_I2,
    OUT_B1,
    OUT_F1,
    OUT_F2,
    OUT_I1,
    OUT_I2,
    VOID,
)
from bodyfit_ros.vision.camera import Rays

#: Newton step along a ray where ``G = −½ ln F`` is not convex, metres.
NONCONVEX_STEP_M = 0.01
#: Largest Newton step along a ray, in units of the non-convex step.
MAX_STEP_FACTOR = 3.0


class RayQuadratics(NamedTuple):
    """Every metaball's algebraic distance along every ray, a quadratic in t.

    For the ray ``o + t u`` (``|u| = 1``) and metaball i with ``A_i = diag(1 / (s l)_i)
    R_iᵀ`` and world centre ``c_i`` (eq. 5), ``Q_i = A_iᵀ A_i`` and ``w = o − c_i``::

        d_i(t) = |A_i (w + t u)|² = aa + 2 ab t + bb t²,   smallest at t_i = −ab / bb
        aa = wᵀ Q_i w,   ab = wᵀ Q_i u,   bb = uᵀ Q_i u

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
    ray : ndarray of int64, shape (P,)
        Ray of every (ray, metaball) pair with ``d_min`` below the cut-off, ascending
        (pairs in ray-major order, metaballs ascending within a ray).
    aa, ab, bb : ndarray, shape (P,)
        The pairs' coefficients (``bb > 0``): dimensionless, per metre, per m².
    cutoff_d : float
        The body's cut-off of d (:attr:`BodyModel.cutoff_d`).
    first : ndarray of int64, shape (R + 1,)
        The pairs of ray r are ``first[r]:first[r + 1]``.
    """

    t_min: np.ndarray
    d_min: np.ndarray
    ray: np.ndarray
    aa: np.ndarray
    ab: np.ndarray
    bb: np.ndarray
    cutoff_d: float
    first: np.ndarray

    @property
    def count(self) -> int:
        """Number of rays R."""
        return self.t_min.shape[0]


def ray_quadratics(body, rays: Rays, pose, shape) -> RayQuadratics:
    """:class:`RayQuadratics` of ``rays`` against ``body`` at a state.

    The per-metaball ``Q_i`` and centres of a state are kept by the body
    (:meth:`~bodyfit_ros.model.body.BodyModel.per_state`): all ray terms of a state share
    them.
    """
    Q, centres = ray_coefficients(body, pose, shape)
    origins = np.ascontiguousarray(rays.origins, dtype=np.float64)
    directions = np.ascontiguousarray(rays.directions, dtype=np.float64)
    count, balls = len(directions), centres.shape[1]
    t_min = np.empty((count, balls))
    d_min = np.empty((count, balls))
    ray = np.empty(count * balls, dtype=np.int64)
    aa, ab, bb = (np.empty(count * balls) for _ in range(3))
    first = np.empty(count + 1, dtype=np.int64)
    pairs = _quadratics_kernel(origins, directions, Q, centres, float(body.cutoff_d),
                               t_min, d_min, ray, aa, ab, bb, first)
    return RayQuadratics(t_min, d_min, ray[:pairs], aa[:pairs], ab[:pairs], bb[:pairs],
                         float(body.cutoff_d), first)


def ray_coefficients(body, pose, shape) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, centres)`` of every metaball at a state, read-only, kept per state.

    Returns
    -------
    Q : ndarray, shape (9, M)
        Column i is ``Q_i = A_iᵀ A_i`` row-major, 1/m² (:class:`RayQuadratics`).
    centres : ndarray, shape (3, M)
        Column i is metaball i's world centre, metres.
    """
    return body.per_state('ray_quadratic_forms', pose, shape,
                          lambda: _make_ray_coefficients(body, pose, shape))


def _make_ray_coefficients(body, pose, shape) -> tuple[np.ndarray, np.ndarray]:
    ell = body.metaball_ellipsoids(pose, shape)
    # ``ell.radii`` are s l sqrt(G_T): A = diag(1 / (s l)) Rᵀ.
    inv_radii = np.sqrt(-0.5 * np.log(body.threshold)) / ell.radii             # (M, 3)
    scaled = ell.rotations * inv_radii[:, None, :]                              # R diag(1/sl)
    Q = np.einsum('mij,mkj->mik', scaled, scaled)                               # (M, 3, 3)
    return (np.ascontiguousarray(Q.reshape(len(Q), 9).T),
            np.ascontiguousarray(np.asarray(ell.centres, dtype=np.float64).T))


@kernel(I8(IN_F2, IN_F2, IN_F2, IN_F2, F8, OUT_F2, OUT_F2, OUT_I1, OUT_F1, OUT_F1, OUT_F1,
           OUT_I1))
def _quadratics_kernel(origins, directions, Q, centres, cutoff_d, t_min, d_min,
                       ray, aa, ab, bb, first):
    """Fill :class:`RayQuadratics`' arrays (pairs up to the returned count).

    ``Q`` (9, M) and ``centres`` (3, M) hold one metaball per column, so that the loop
    over the metaballs reads them contiguously and runs in SIMD (it has no branch); a
    second loop keeps the pairs the field reaches.
    """
    count, balls = directions.shape[0], centres.shape[1]
    pairs = 0
    a_row = np.empty(balls)
    h_row = np.empty(balls)
    b_row = np.empty(balls)
    for r in range(count):
        first[r] = pairs
        ux, uy, uz = directions[r, 0], directions[r, 1], directions[r, 2]
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        for m in range(balls):
            wx = ox - centres[0, m]
            wy = oy - centres[1, m]
            wz = oz - centres[2, m]
            q0, q1, q2 = Q[0, m], Q[1, m], Q[2, m]
            q3, q4, q5 = Q[3, m], Q[4, m], Q[5, m]
            q6, q7, q8 = Q[6, m], Q[7, m], Q[8, m]
            qux = q0 * ux + q1 * uy + q2 * uz                         # Q u
            quy = q3 * ux + q4 * uy + q5 * uz
            quz = q6 * ux + q7 * uy + q8 * uz
            qwx = q0 * wx + q1 * wy + q2 * wz                         # Q w
            qwy = q3 * wx + q4 * wy + q5 * wz
            qwz = q6 * wx + q7 * wy + q8 * wz
            b = ux * qux + uy * quy + uz * quz
            h = wx * qux + wy * quy + wz * quz
            a = wx * qwx + wy * qwy + wz * qwz
            t = -h / b
            t_min[r, m] = t
            d_min[r, m] = a + t * h
            a_row[m] = a
            h_row[m] = h
            b_row[m] = b
        for m in range(balls):
            if d_min[r, m] < cutoff_d:
                ray[pairs] = r
                aa[pairs] = a_row[m]
                ab[pairs] = h_row[m]
                bb[pairs] = b_row[m]
                pairs += 1
    first[count] = pairs
    return pairs


@kernel(VOID(IN_F1, IN_I1, IN_F1, IN_F1, IN_F1, F8, OUT_F1, OUT_F1, OUT_F1, B1))
def _field_kernel(t, first, aa, ab, bb, cutoff_d, F, dF, d2F, derivatives):
    """The field (and its t-derivatives) of every ray at its t (:func:`field_along_rays`).

    Sums over a ray's pairs in pair order, so the sums round as ``np.bincount``'s did.
    """
    floor = np.exp(-2.0 * cutoff_d)
    for r in range(t.shape[0]):
        tr = t[r]
        total = 0.0
        slope = 0.0
        curvature = 0.0
        for p in range(first[r], first[r + 1]):
            half_slope = bb[p] * tr + ab[p]                     # ½ ∂d_i/∂t = ab + bb t
            d = (ab[p] + half_slope) * tr + aa[p]               # aa + t (2 ab + bb t)
            e = np.exp(-2.0 * min(d, cutoff_d))
            total += e - floor
            if derivatives and d < cutoff_d:
                slope += half_slope * e
                curvature += (half_slope * 16.0 * half_slope - 4.0 * bb[p]) * e
        F[r] = total
        if derivatives:
            dF[r] = -4.0 * slope
            d2F[r] = curvature


def field_along_rays(quadratics: RayQuadratics, t: np.ndarray, derivatives: bool = True):
    """The body's field at distances t along the rays, and its derivatives in t.

    Parameters
    ----------
    quadratics : RayQuadratics
    t : ndarray, shape (R,)
        Distances along the rays, metres.
    derivatives : bool

    Returns
    -------
    F : ndarray, shape (R,)
        Field value (eq. 2, 6'), the same as :meth:`BodyModel.field` at ``o + t u``.
    dF, d2F : ndarray, shape (R,)
        ``∂F/∂t`` (1/m) and ``∂²F/∂t²`` (1/m²), only with ``derivatives``::

            f_i = exp(−2 d_i) − exp(−2 d_cut)    (0 beyond the cut-off)
            ∂f_i/∂t = −2 d_i′ exp(−2 d_i),       d_i′ = 2 (ab + bb t)
            ∂²f_i/∂t² = (4 d_i′² − 4 bb) exp(−2 d_i)
    """
    q = quadratics
    t = np.ascontiguousarray(t, dtype=np.float64)
    F = np.empty(len(t))
    dF = np.empty(len(t) if derivatives else 0)
    d2F = np.empty(len(t) if derivatives else 0)
    _field_kernel(t, q.first, q.aa, q.ab, q.bb, q.cutoff_d, F, dF, d2F, derivatives)
    return (F, dF, d2F) if derivatives else F


@kernel(VOID(IN_F2, OUT_I2, OUT_B1))
def _nearest_kernel(d_min, nearest, ambiguous):
    """Each ray's k metaballs of smallest ``d_min``, ascending (ties to the lower index).

    One pass per ray keeps the k best so far in order (insertion). Flags the rays where
    "the k smallest" is not well defined: another metaball with the k-th value, or NaN.
    """
    balls, k = d_min.shape[1], nearest.shape[1]
    values = np.empty(k)
    for r in range(d_min.shape[0]):
        row = d_min[r]
        kept = 0
        for m in range(balls):
            v = row[m]
            if v != v:                                          # NaN
                ambiguous[r] = True
                continue
            if kept == k and not v < values[k - 1]:
                continue
            at = kept if kept < k else k - 1
            while at > 0 and v < values[at - 1]:                # equal values stay first
                values[at] = values[at - 1]
                nearest[r, at] = nearest[r, at - 1]
                at -= 1
            values[at] = v
            nearest[r, at] = m
            if kept < k:
                kept += 1
        if kept < k:                                            # fewer than k numbers
            ambiguous[r] = True
            for c in range(kept, k):
                nearest[r, c] = 0
            continue
        last, last_ball = values[k - 1], nearest[r, k - 1]
        for m in range(balls):
            if row[m] == last and m != last_ball:
                # Another metaball with the k-th value that was not kept (those kept
                # with it come before it in index order).
                listed = False
                for c in range(k):
                    if nearest[r, c] == m:
                        listed = True
                if not listed:
                    ambiguous[r] = True


@kernel(VOID(IN_F2, IN_I2, IN_I1, IN_F1, IN_F1, IN_F1, F8, OUT_F1, OUT_B1))
def _search_kernel(t_min, nearest, first, aa, ab, bb, cutoff_d, start, ambiguous):
    """The best of each ray's candidates (:func:`search_along_rays`); ties flagged."""
    floor = np.exp(-2.0 * cutoff_d)
    k = nearest.shape[1]
    for r in range(t_min.shape[0]):
        best_F = -np.inf
        best_t = 0.0
        tie = False
        for c in range(k):
            tc = max(t_min[r, nearest[r, c]], 0.0)
            total = 0.0
            for p in range(first[r], first[r + 1]):
                d = (ab[p] + (bb[p] * tc + ab[p])) * tc + aa[p]
                total += np.exp(-2.0 * min(d, cutoff_d)) - floor
            if total > best_F:
                best_F, best_t, tie = total, tc, False
            elif total == best_F:
                tie = True
        start[r] = best_t
        if tie:
            ambiguous[r] = True


def search_along_rays(quadratics: RayQuadratics, candidates: int) -> np.ndarray:
    """Start of the search for the field's maximum along every ray, t (R,), metres.

    Each metaball's d_i is smallest at ``t_i``; blending can put the field's maximum near
    another metaball than the closest, so the ``candidates`` metaballs with the smallest
    minimum are tried (at ``max(t_i, 0)``) and the one where the field is largest wins.

    Where that is not one metaball — a tie in the largest F (typically a ray the field
    reaches at none of its candidates, F = 0 at all) or in the k-th smallest ``d_min`` —
    the candidates are those ``np.argpartition`` puts first and the winner the first of
    the tied ones in its order, the rule this search has always had (so that tracked
    sequences do not change with its implementation).
    """
    q = quadratics
    rays, balls = q.d_min.shape
    k = max(1, min(int(candidates), balls))
    nearest = np.empty((rays, k), dtype=np.int64)
    start = np.empty(rays)
    ambiguous = np.zeros(rays, dtype=np.bool_)
    _nearest_kernel(q.d_min, nearest, ambiguous)
    _search_kernel(q.t_min, nearest, q.first, q.aa, q.ab, q.bb, q.cutoff_d, start,
                   ambiguous)
    rows = np.flatnonzero(ambiguous)
    if rows.size:
        listed = np.argpartition(q.d_min[rows], k - 1, axis=1)[:, :k]           # (T, k)
        t = np.maximum(np.take_along_axis(q.t_min[rows], listed, axis=1), 0.0)
        F = np.empty_like(t)
        _rows_field_kernel(rows.astype(np.int64), np.ascontiguousarray(t), q.first, q.aa,
                           q.ab, q.bb, q.cutoff_d, F)
        start[rows] = t[np.arange(rows.size), np.argmax(F, axis=1)]
    return start


@kernel(VOID(IN_I1, IN_F2, IN_I1, IN_F1, IN_F1, IN_F1, F8, OUT_F2))
def _rows_field_kernel(rows, t, first, aa, ab, bb, cutoff_d, F):
    """The field of rays ``rows`` at each of their distances ``t`` (T, k)."""
    floor = np.exp(-2.0 * cutoff_d)
    for i in range(rows.shape[0]):
        r = rows[i]
        for c in range(t.shape[1]):
            tc = t[i, c]
            total = 0.0
            for p in range(first[r], first[r + 1]):
                d = (ab[p] + (bb[p] * tc + ab[p])) * tc + aa[p]
                total += np.exp(-2.0 * min(d, cutoff_d)) - floor
            F[i, c] = total


@kernel(VOID(OUT_F1, I8, F8, IN_I1, IN_F1, IN_F1, IN_F1, F8))
def _newton_kernel(t, steps, step_m, first, aa, ab, bb, cutoff_d):
    """``steps`` Newton steps of every ray, in place (:func:`newton_along_rays`)."""
    floor = np.exp(-2.0 * cutoff_d)
    limit = MAX_STEP_FACTOR * step_m
    for r in range(t.shape[0]):
        tr = t[r]
        for _ in range(steps):
            F = 0.0
            slope = 0.0
            second = 0.0
            for p in range(first[r], first[r + 1]):
                half_slope = bb[p] * tr + ab[p]
                d = (ab[p] + half_slope) * tr + aa[p]
                e = np.exp(-2.0 * min(d, cutoff_d))
                F += e - floor
                if d < cutoff_d:
                    slope += half_slope * e
                    second += (half_slope * 16.0 * half_slope - 4.0 * bb[p]) * e
            dF = -4.0 * slope
            curvature = dF * dF - F * second
            if F > 0.0 and curvature > 0.0:
                step = F * dF / curvature
            else:
                step = np.sign(dF) * step_m
            step = min(max(step, -limit), limit)
            tr = max(tr + step, 0.0)
        t[r] = tr


def newton_along_rays(quadratics: RayQuadratics, t: np.ndarray, steps: int,
                      step_m: float = NONCONVEX_STEP_M) -> np.ndarray:
    """Newton steps toward the field's maximum along every ray, t (R,), metres.

    Minimises ``G = −½ ln F`` along the ray, which for one metaball is the quadratic d_i
    itself (one step lands on its minimum)::

        δ = −G′ / G″ = F F′ / (F′² − F F″)

    Where ``G`` is not convex (between two parts) the step is ``step_m`` uphill in F;
    every step is clipped to ``MAX_STEP_FACTOR · step_m`` and t kept ≥ 0. Rays the field
    does not reach (F = 0) keep their t. Returns a new array.
    """
    q = quadratics
    t = np.array(t, dtype=np.float64, order='C')                    # a copy, stepped in place
    _newton_kernel(t, int(steps), float(step_m), q.first, q.aa, q.ab, q.bb, q.cutoff_d)
    return t
