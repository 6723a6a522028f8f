"""The numpy implementations the compiled kernels replaced, kept as test oracles.

These are the product's numerics before issue 12 (``bodyfit_ros.fit.rays``,
``bodyfit_ros.fit.inside``, ``bodyfit_ros.fit.interpenetration`` before their loops were
compiled), unchanged but for taking and returning the same types as the kernels:
the tests check that every kernel agrees with them.
"""

import numpy as np

from bodyfit_ros.fit.inside import SilhouetteView, attached_points, part_joints
from bodyfit_ros.fit.observations import TermResiduals
from bodyfit_ros.fit.rays import RayQuadratics
from bodyfit_ros.vision.camera import Rays

#: ``bodyfit_ros.fit.interpenetration``'s reach κ and the margin of its distance cull.
REACH = 1.5
_CULL_MARGIN = 1.01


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


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis of two broadcastable arrays.

    The same products as ``np.cross``, about twice as fast on the small arrays of one
    state.
    """
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def point_jacobian(body, pose, shape, points, joints, frames=None) -> np.ndarray:
    """``∂X/∂pose`` of points rigid with joint frames, shape (K, 3, n_dof) (eq. 13).

    A revolute DoF ``a`` on the chain of a point's joint contributes ``w_a × (X − o_a)``,
    a prismatic one ``w_a`` (world axis ``w_a`` through the joint origin ``o_a``).
    ``frames``: :meth:`BodyModel.joint_frames` at this state, when the caller has them.
    """
    if frames is None:
        frames = body.joint_frames(pose, shape)
    skeleton = body.skeleton
    axes_world = np.einsum('jab,jb->ja', frames.R, skeleton.axes)            # (n, 3)
    moves = body.chain_mask()[np.asarray(joints)]                             # (K, n)
    lever = points[:, None, :] - frames.t[None, :, :]                         # (K, n, 3)
    columns = cross(axes_world, lever)                                        # (K, n, 3)
    prismatic = ~np.asarray(skeleton.revolute)
    columns[:, prismatic, :] = axes_world[prismatic]
    columns *= moves[..., None]
    return np.transpose(columns, (0, 2, 1))


def _bilinear(image: np.ndarray, uv: np.ndarray):
    """Bilinear value and gradient (d/du, d/dv) of an image at sub-pixel points.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        C-contiguous.
    uv : ndarray, shape (N, 2)
        Pixel coordinates; outside the image the value grows by the distance to it.

    Returns
    -------
    value, du, dv : ndarray, shape (N,)
        Value (image units) and its slopes per pixel.
    """
    h, w = image.shape
    u = np.minimum(np.maximum(uv[:, 0], 0.0), w - 1.001)          # np.clip, faster
    v = np.minimum(np.maximum(uv[:, 1], 0.0), h - 1.001)
    u0, v0 = np.floor(u), np.floor(v)
    fu, fv = u - u0, v - v0
    # The four neighbours by flat index (one gather each instead of 2-D fancy indexing).
    corner = v0.astype(np.intp) * w + u0.astype(np.intp)
    flat = image.reshape(-1)
    a, b = flat[corner], flat[corner + 1]
    c, d = flat[corner + w], flat[corner + (w + 1)]
    gu, gv = 1 - fu, 1 - fv
    value = (a * gu + b * fu) * gv + (c * gu + d * fu) * fv
    du = (b - a) * gv + (d - c) * fv
    dv = (c - a) * gu + (d - b) * fu
    # Beyond the border the distance keeps growing at one pixel per pixel.
    outside = np.hypot(uv[:, 0] - u, uv[:, 1] - v)
    return value + outside, du, dv


def _view_distance(view: SilhouetteView, points: np.ndarray):
    """Pixel distance of world points outside one silhouette, and its gradient.

    Returns
    -------
    residual : ndarray, shape (K,)
        ``DT(π(X))``, pixels; 0 for points behind the camera.
    slope : ndarray, shape (K, 3)
        ``∂r/∂X``, pixels per metre; zero where the distance is flat (inside the
        silhouette) or the point is behind the camera.
    in_front : ndarray of bool, shape (K,)
    """
    homogeneous = points @ view.P[:, :3].T + view.P[:, 3]
    z = homogeneous[:, 2]
    in_front = z > 1e-3
    z_safe = np.where(in_front, z, 1.0)
    uv = homogeneous[:, :2] / z_safe[:, None]
    value, du, dv = _bilinear(view.outside_distance, uv)
    slope = np.zeros((len(points), 3))
    # Most points project inside the silhouette, where du = dv = 0: the chain rule only
    # for the others.
    on_slope = np.flatnonzero(in_front & ((du != 0) | (dv != 0)))
    if on_slope.size:
        # ∂(u, v)/∂X for u = (P₀·X)/(P₂·X): (P₀ − u P₂)/z, likewise v.
        M = view.P[:, :3]
        duv_dX = ((M[None, :2, :] - uv[on_slope, :, None] * M[None, 2:3, :])
                  / z_safe[on_slope, None, None])
        slope[on_slope] = (du[on_slope, None] * duv_dX[:, 0, :]
                           + dv[on_slope, None] * duv_dX[:, 1, :])
    return np.where(in_front, value, 0.0), slope, in_front


def inside_evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
    """``InsideSilhouette.evaluate`` before its loops were compiled."""
    points, joints = attached_points(body, pose, shape)
    count = len(points)
    residuals, slopes, valid = [], [], []
    sloped = np.zeros(count, dtype=bool)
    for view in self.views:
        residual, slope, in_front = _view_distance(view, points)
        residuals.append(residual)
        slopes.append(slope)
        valid.append(in_front)
        sloped |= np.any(slope != 0, axis=1)
    # Only points on a slope of the distance (outside a silhouette, or at its border)
    # have Jacobian rows; inside every silhouette the rows are zero.
    rows = np.flatnonzero(sloped)
    jac_points = point_jacobian(body, pose, shape, points[rows], joints[rows])
    jac_pose = np.zeros((count * len(self.views), body.n_dof))
    for v, slope in enumerate(slopes):
        jac_pose[v * count + rows] = np.einsum('ka,kad->kd', slope[rows], jac_points)
    # The shape moves these points too, but the term is about the pose: its shape
    # columns are left at zero (the outline rays constrain the widths).
    jac_shape = np.zeros((count * len(self.views), body.n_shape)) if want_shape else None
    active = np.concatenate([v * count + rows for v in range(len(self.views))])
    return TermResiduals(np.concatenate(residuals), jac_pose, jac_shape,
                         np.concatenate(valid), active=active)


def interpenetration_evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
    """``Interpenetration.evaluate`` before its loops were compiled."""
    ell = body.metaball_ellipsoids(pose, shape)
    pairs = self.pairs
    count = len(pairs)
    inv_radii = 1.0 / ell.radii
    # A_j c for every metaball j and centre c, then a = A_j c_i − A_j c_j per pair.
    A = ell.rotations.transpose(0, 2, 1) * inv_radii[:, :, None]            # (M, 3, 3)
    mapped = np.matmul(ell.centres, A.transpose(0, 2, 1))                   # (M, M, 3)
    # Few pairs are near: |a| ≥ |c_i − c_j| / r_max,j, so a pair whose centres are
    # further apart than κ r_max,j is not inside and needs no a; the others get
    # exactly the arithmetic of every pair. |c_i − c_j|² from the Gram matrix (one
    # small product) is off by ~1e-15 |c|², far inside the cull's margin.
    centres = ell.centres
    norms = np.einsum('ij,ij->i', centres, centres)
    apart = norms[:, None] + norms[None, :] - 2.0 * (centres @ centres.T)   # (M, M), m²
    reach = np.square(_CULL_MARGIN * REACH * ell.radii.max(axis=1))         # (M,), m²
    near = np.flatnonzero((apart < reach).reshape(-1)[(pairs[:, 0] * len(centres) + pairs[:, 1])])
    i, j = pairs[:, 0], pairs[:, 1]
    i_near, j_near = i[near], j[near]
    a = mapped[j_near, i_near] - mapped[j_near, j_near]                     # (N, 3)
    length = np.sqrt(np.einsum('pi,pi->p', a, a))
    inside = length < REACH
    rho = ell.radii.min(axis=1)[j_near]
    residuals = np.zeros(count)
    residuals[near] = np.where(inside, rho * (REACH - length), 0.0)
    jac_pose = np.zeros((count, body.n_dof))
    rows = near[inside]
    if rows.size:
        ii, jj = i_near[inside], j_near[inside]
        delta = ell.centres[ii] - ell.centres[jj]                             # (R, 3)
        # Centre Jacobians of the metaballs involved only (few pairs are inside).
        balls, index = np.unique(np.concatenate([ii, jj]), return_inverse=True)
        joints = part_joints(body)[ell.part[balls]]
        frames = body.joint_frames(pose, shape)
        jac_c = point_jacobian(body, pose, shape, ell.centres[balls], joints,
                               frames=frames)                                  # (U, 3, n)
        skeleton = body.skeleton
        axes = np.einsum('jab,jb->ja', frames.R, skeleton.axes)               # (n, 3)
        moves = body.chain_mask()[joints]                                      # (U, n)
        revolute = np.asarray(skeleton.revolute)
        ui, uj = index[:rows.size], index[rows.size:]
        rel = jac_c[ui] - jac_c[uj]                                            # (R, 3, n)
        turn = cross(axes[None, :, :], delta[:, None, :])                      # (R, n, 3)
        turn *= (moves[uj] & revolute[None, :])[..., None]
        rel -= np.transpose(turn, (0, 2, 1))
        da = np.einsum('rji,rjn->rin', ell.rotations[jj], rel) * inv_radii[jj][..., None]
        a_in, length_in = a[inside], length[inside]
        unit = a_in / np.maximum(length_in, 1e-9)[:, None]
        jac_pose[rows] = -rho[inside][:, None] * np.einsum('ri,rin->rn', unit, da)
    jac_shape = np.zeros((count, body.n_shape)) if want_shape else None
    return TermResiduals(residuals, jac_pose, jac_shape, np.ones(count, bool),
                         active=rows)


# ----------------------------------------------------------------- skin distance
# bodyfit_ros.fit.observations' numpy expressions before bodyfit_ros.fit.skin_distance.
G_MIN, MAX_SCALE_M, MIN_FIELD, MIN_GRAD_D = 0.01, 1.0, 1e-300, 1e-12


def field_distance(F: np.ndarray):
    """``(D, valid, clamped)`` of field values: D = sqrt(max(−½ ln F, G_MIN))."""
    valid = F > MIN_FIELD
    G = -0.5 * np.log(np.where(valid, F, 1.0))
    clamped = G < G_MIN
    return np.sqrt(np.maximum(G, G_MIN)), valid, clamped


def metric_scale_of_field(F: np.ndarray, grad: np.ndarray) -> np.ndarray:
    D, valid, _ = field_distance(F)
    grad_D = np.linalg.norm(grad, axis=1) / np.maximum(4.0 * F * D, MIN_FIELD)
    scale = np.where(valid & (grad_D > 0), 1.0 / np.maximum(grad_D, MIN_GRAD_D), 0.0)
    return np.minimum(scale, MAX_SCALE_M)


def metric_residual(F: np.ndarray, scale: np.ndarray, threshold: float):
    """``(r, valid, factor)``: ``s (D − D_T)`` and ``∂r/∂F`` (0 where D is clamped)."""
    D, valid, clamped = field_distance(F)
    valid &= scale > 0
    D_T = np.sqrt(-0.5 * np.log(threshold))
    r = np.where(valid, scale * (D - D_T), 0.0)
    factor = np.where(valid & ~clamped, -scale / np.maximum(4.0 * F * D, MIN_FIELD), 0.0)
    return r, valid, factor


# ----------------------------------------------------------------- cloud grid
def organize_cloud(points: np.ndarray, P: np.ndarray, width: int, height: int,
                   min_depth: float = 1e-9) -> np.ndarray:
    """bodyfit_ros.driver.stages.organize_cloud's numpy version (unorganized clouds)."""
    grid = np.full((height, width, 3), np.nan, dtype=float)
    pts = points.astype(float).reshape(-1, 3)
    pts = pts[np.isfinite(pts.sum(axis=1))]
    if not len(pts):
        return grid
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    w = P[2, 0] * x + P[2, 1] * y + P[2, 2] * z + P[2, 3]
    front = w > min_depth
    pts, x, y, z, w = pts[front], x[front], y[front], z[front], w[front]
    u = np.rint((P[0, 0] * x + P[0, 1] * y + P[0, 2] * z + P[0, 3]) / w)
    v = np.rint((P[1, 0] * x + P[1, 1] * y + P[1, 2] * z + P[1, 3]) / w)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    grid[v[inside].astype(np.intp), u[inside].astype(np.intp)] = pts[inside]
    return grid
