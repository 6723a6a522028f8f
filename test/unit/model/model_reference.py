"""The former numpy implementation of :meth:`BodyModel.evaluate`: the tests' oracle.

The product evaluates the field with the compiled kernel
(:mod:`bodyfit_ros.model.field_kernel`); this is the numpy code it replaced, kept verbatim
in its arithmetic so the tests can check that the kernel gives the same numbers (to
rounding). It works on (point, part) pairs:

1. :func:`cull`: the (point, part) pairs whose point lies in the part's box.
2. :func:`part_sums`: per pair the part's field ``F_b``, gradient ``g_b``, torque
   ``x × g_b`` (eq. 13) and own shape derivatives (eq. 14), with BLAS products per part.
3. :func:`subtree_sums`: ``Phi_h = sum_{b below h} [x × g_b; g_b]`` and from it the pose
   Jacobian ``dF/dq_j = Psi_j · Phi_head(j)`` (eq. 12-13).

:func:`reference_evaluate` is the former :meth:`BodyModel.evaluate` on top of these, with
its own field plan (:func:`field_plan`); it shares only the forward kinematics and the
body's layout with the product.
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.model.body import FieldResult
from bodyfit_ros.model.rotations import skew


@dataclass(frozen=True)
class TreeLayout:
    """What the kernel needs of a body's structure (built once per :class:`BodyModel`).

    Attributes
    ----------
    ball_rows : tuple of slice
        Per part, its rows of the field plan's ``A_all`` (three per metaball).
    n_balls : tuple of int
        Per part, its number of metaballs m.
    ones : tuple of ndarray
        Per part, ``np.ones(m)``: the sum over its metaballs as the former code took it.
    c_over_l : tuple of ndarray
        Per part, ``c_i / l_i`` of its metaballs, shape (m, 3, 1).
    reverse_order : tuple of int
        Parts, children before parents: the order of the subtree sums.
    parent : tuple of int
        Per part, the part above it (-1 for the root part).
    group : tuple
        Per part, the DoF it heads, a slice (or an index array where not contiguous): the
        joints whose motion moves exactly this part and the parts below it.
    """

    ball_rows: tuple
    n_balls: tuple
    ones: tuple
    c_over_l: tuple
    reverse_order: tuple
    parent: tuple
    group: tuple

    @classmethod
    def of(cls, parts, order, parent_part, head_part) -> 'TreeLayout':
        """The layout of ``parts`` (:class:`Part`), whose tree :class:`BodyModel` found.

        Parameters
        ----------
        parts : sequence of Part
        order : ndarray of int
            Parts, parents before children.
        parent_part : ndarray of int
            Per part, the part above it (-1 for the root part).
        head_part : ndarray of int, shape (n_dof,)
            Per DoF, the part whose subtree it moves.
        """
        group_of = {}
        for h in np.unique(head_part):
            idx = np.flatnonzero(head_part == h)
            group_of[int(h)] = (slice(int(idx[0]), int(idx[-1]) + 1)
                                if np.all(np.diff(idx) == 1) else idx)
        n_balls = tuple(len(p.centres) for p in parts)
        first = np.cumsum((0,) + n_balls)
        ones = tuple(np.ones(m) for m in n_balls)
        c_over_l = tuple((p.centres / p.radii)[:, :, None] for p in parts)
        for arr in ones + c_over_l:
            arr.setflags(write=False)
        return cls(ball_rows=tuple(slice(3 * int(a), 3 * int(b))
                                   for a, b in zip(first[:-1], first[1:], strict=True)),
                   n_balls=n_balls, ones=ones, c_over_l=c_over_l,
                   reverse_order=tuple(int(b) for b in order[::-1]),
                   parent=tuple(int(p) for p in parent_part),
                   group=tuple(group_of[b] for b in range(len(parts))))


@dataclass(frozen=True)
class Pairs:
    """The (point, part) pairs of :func:`cull`.

    Attributes
    ----------
    point : ndarray of int, shape (K,)
        Point of every pair. The pairs of part b are ``bounds[b]:bounds[b + 1]``, their
        points ascending.
    bounds : list of int, length B + 1
    xh : ndarray, shape (4, K)
        Homogeneous world points of the pairs, metres: the transpose of a row-major
        (K, 4) array, the layout that the per-part products were always given.
    """

    point: np.ndarray
    bounds: list
    xh: np.ndarray


def cull(Ab: np.ndarray, x: np.ndarray) -> Pairs:
    """The (point, part) pairs whose point lies in the part's box.

    Parameters
    ----------
    Ab : ndarray, shape (3 B, 4)
        Every part's box coordinates of a homogeneous world point (field plan): the
        point is inside the box where all three are in [-1, 1].
    x : ndarray, shape (N, 3)
        World points, metres.

    Returns
    -------
    Pairs
    """
    N = x.shape[0]
    B = Ab.shape[0] // 3
    xh = np.empty((4, N))                    # component-major: the product runs along N
    xh[:3] = x.T
    xh[3] = 1.0
    U = Ab @ xh
    np.abs(U, out=U)
    inside = (U <= 1.0).reshape(B, 3, N)
    inside = inside[:, 0] & inside[:, 1] & inside[:, 2]
    flat = np.flatnonzero(inside)            # b N + n: by part, then point
    bounds = np.searchsorted(flat, N * np.arange(B + 1))
    point = flat - np.repeat(N * np.arange(B), np.diff(bounds))
    # Gathered from a row-major copy: a row of xh.T would span four cache lines.
    xr = np.empty((N, 4))
    xr[:, :3] = x
    xr[:, 3] = 1.0
    return Pairs(point, bounds.tolist(), np.take(xr, point, axis=0).T)


def part_sums(layout: TreeLayout, pairs: Pairs, A_all: np.ndarray, A_grad: np.ndarray,
              cutoff_d: float, want_grad: bool, want_torque: bool, shape=None):
    """Per pair: the part's field, its gradient and torque, and its own shape derivatives.

    Parameters
    ----------
    layout : TreeLayout
    pairs : Pairs
    A_all : ndarray, shape (3 M, 4)
        ``z_i`` of every metaball from a homogeneous world point (eq. 5, field plan).
    A_grad : ndarray, shape (3 M, 4)
        ``-4 A_all``: ``grad_x f_i = A_grad_i[:, :3]ᵀ (e_i z_i)`` with ``e_i = exp(-2 d_i)``
        (eq. 6). Scaling by -4 is exact in binary floating point, so the product rounds
        as ``A_i[:, :3]ᵀ (-4 e_i z_i)`` does.
    cutoff_d : float
        Metaballs with ``d_i >= cutoff_d`` contribute exactly 0 (eq. 6').
    want_grad : bool
        Also ``g_b`` (1/m).
    want_torque : bool
        Also the torque ``x × g_b`` (eq. 13; needs ``want_grad``).
    shape : tuple (scales (B, 3), across (B, 3), axis (B,)), optional
        Given: also the part's own shape derivatives (eq. 14), from the part scales, the
        masks of the width axes and the index of the length axis of every part.

    Returns
    -------
    F_pair : ndarray, shape (K,)
        ``F_b`` of every pair.
    G : ndarray, shape (6, K) with the torque, (3, K) without, or None
        ``[x × g_b; g_b]`` (or ``g_b``) of every pair, world axes.
    shape_own : ndarray, shape (2, K) or None
        ``dF_b/d width_b`` and ``dF_b/d length_b`` through the part's own metaballs (the
        scaled joint offsets are :meth:`BodyModel.evaluate`'s).
    """
    bounds, X = pairs.bounds, pairs.xh
    K = X.shape[1]
    m_of = layout.n_balls
    parts = [b for b in range(len(m_of)) if bounds[b + 1] > bounds[b]]
    # d_i of every (pair, metaball): part b's is an (m, n) block from off[b].
    off = {}
    n_pb = 0
    for b in parts:
        off[b] = (n_pb, n_pb + m_of[b] * (bounds[b + 1] - bounds[b]))
        n_pb = off[b][1]
    d = np.empty(n_pb)
    Z = {}
    for b in parts:
        m, (o0, o1) = m_of[b], off[b]
        Zb = (A_all[layout.ball_rows[b]] @ X[:, bounds[b]:bounds[b + 1]]).reshape(m, 3, -1)
        np.einsum('man,man->mn', Zb, Zb, out=d[o0:o1].reshape(m, -1))          # eq. 5
        Z[b] = Zb
    # eq. 6' on every pair-ball at once; e is then exp(-2 d_i), 0 beyond the cut-off.
    near = d < cutoff_d if want_grad else None
    np.minimum(d, cutoff_d, out=d)            # no slow underflow path in exp
    np.multiply(d, -2.0, out=d)
    e = np.exp(d, out=d)
    if want_grad:
        e *= near
    # Beyond the cut-off the clamped e is exp(-2 cut) exactly, so f is 0 with or without
    # the mask: the value alone skips it.
    f = np.subtract(e, np.exp(-2.0 * cutoff_d), out=None if want_grad else e)
    np.maximum(f, 0.0, out=f)
    F_pair = np.empty(K)
    G = np.empty((6 if want_torque else 3, K)) if want_grad else None
    shape_own = np.empty((2, K)) if shape is not None else None
    for b in parts:
        m, (o0, o1), s0, s1 = m_of[b], off[b], bounds[b], bounds[b + 1]
        np.matmul(layout.ones[b], f[o0:o1].reshape(m, -1), out=F_pair[s0:s1])
        if not want_grad:
            continue
        Zb = Z[b]
        eb = e[o0:o1].reshape(m, 1, -1)
        # e_i z_i, in place unless z_i is still needed for the shape derivatives
        ez = np.multiply(Zb, eb, out=None if shape is not None else Zb)
        np.matmul(A_grad[layout.ball_rows[b]][:, :3].T, ez.reshape(3 * m, -1),
                  out=G[-3:, s0:s1])
        if shape is not None:
            # eq. 14: dz_a/ds_a = -(z_a + c_a/l_a) / s_a for the part's own scale s
            scales, across, axis = shape
            Zb += layout.c_over_l[b]
            h = np.einsum('man,man->an', ez, Zb)
            h *= -4.0                        # exact: as if ez had been -4 e z
            h /= -scales[b][:, None]
            np.matmul(across[b], h, out=shape_own[0, s0:s1])
            shape_own[1, s0:s1] = h[axis[b]]
    if want_torque:                           # x × g_b, each row as x_i g_j - x_j g_i
        g = G[3:]
        tmp = np.empty(K)
        for r, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
            np.multiply(X[i], g[j], out=G[r])
            np.multiply(X[j], g[i], out=tmp)
            G[r] -= tmp
    return F_pair, G, shape_own


def _dense(own: np.ndarray, idx: np.ndarray, N: int) -> np.ndarray:
    """``own`` (r, n) in the columns ``idx`` of an (r, N) array of zeros."""
    out = np.zeros((own.shape[0], N))
    for row, values in zip(out, own, strict=True):
        row[idx] = values
    return out


def _add_at(dense: np.ndarray, idx: np.ndarray, own: np.ndarray):
    """``dense[:, idx] += own`` for unique ``idx``, row by row (faster than 2-D indexing)."""
    for row, values in zip(dense, own, strict=True):
        np.add.at(row, idx, values)


def subtree_sums(layout: TreeLayout, pairs: Pairs, G: np.ndarray, N: int,
                 Psi: np.ndarray | None = None, on_head=None):
    """Sums of ``G`` over every part's subtree, and the pose Jacobian from them (eq. 13).

    ``Phi_h = sum_{b below h} G_b``, where ``G_b`` is part b's ``G`` at its pairs and zero
    at the other points, is summed as the former dense arrays were:
    ``Phi_p = ((G_p + Phi_c1) + Phi_c2) + ...`` over the children in
    ``layout.reverse_order``. But a part's Phi becomes a dense (rows, N) array only once
    something is added to it: a leaf part's stays on its pairs, and the first dense child
    array takes its parent's ``G_p`` in place (``G_p + Phi_c1 == Phi_c1 + G_p``).

    Parameters
    ----------
    layout : TreeLayout
    pairs : Pairs
    G : ndarray, shape (rows, K)
        Per pair ``[x × g_b; g_b]`` or ``g_b``: the last three rows are ``g_b``.
    N : int
        Number of points.
    Psi : ndarray, shape (n_dof, 6), optional
        ``dF/dq_j = Psi_j · Phi_head(j)`` (field plan). Given, ``G`` has six rows and the
        pose Jacobian is returned.
    on_head : callable, optional
        Called as ``on_head(h, g_h)`` with every part h and its subtree sum of ``g_b``, a
        dense (3, N) array that is valid during the call only.

    Returns
    -------
    jac_T : ndarray, shape (n_dof, N) or None
        ``dF/dq``, transposed (None without ``Psi``).
    g_root : ndarray, shape (3, N)
        ``dF/dx``, transposed: the root part's subtree sum of ``g_b``.
    """
    point, bounds = pairs.point, pairs.bounds
    rows = G.shape[0]
    jac_T = np.empty((Psi.shape[0], N)) if Psi is not None else None
    acc = [None] * len(layout.parent)         # dense Phi of the parts added into
    g_root = None
    for b in layout.reverse_order:
        s0, s1 = bounds[b], bounds[b + 1]
        idx, own = point[s0:s1], G[:, s0:s1]
        phi = acc[b]                          # None: Phi_b is own, at its pairs
        acc[b] = None
        if jac_T is not None:
            sel = layout.group[b]
            P = Psi[sel]
            if phi is None and P.shape[0] >= 2 and s1 - s0 >= 2:
                # A (k >= 2, 6) @ (6, n >= 2) product rounds a column as the dense one.
                block = jac_T[sel] if isinstance(sel, slice) else np.empty((len(sel), N))
                block.fill(0.0)
                for row, values in zip(block, P @ own, strict=True):
                    row[idx] = values
                if not isinstance(sel, slice):
                    jac_T[sel] = block
            else:
                if phi is None:
                    phi = _dense(own, idx, N)
                if isinstance(sel, slice):
                    np.matmul(P, phi, out=jac_T[sel])
                else:
                    jac_T[sel] = P @ phi
        parent = layout.parent[b]
        if on_head is not None or parent < 0:
            if phi is None:
                phi = _dense(own, idx, N)
            if on_head is not None:
                on_head(b, phi[rows - 3:])
            if parent < 0:
                g_root = phi[rows - 3:]
                continue
        if phi is None and s0 == s1:
            continue                          # Phi_b is 0: adding it changes nothing
        p0, p1 = bounds[parent], bounds[parent + 1]
        if acc[parent] is None:
            if phi is None:
                phi = _dense(G[:, p0:p1], point[p0:p1], N)
                _add_at(phi, idx, own)
            else:
                _add_at(phi, point[p0:p1], G[:, p0:p1])
            acc[parent] = phi
        elif phi is None:
            _add_at(acc[parent], idx, own)
        else:
            acc[parent] += phi
    return jac_T, g_root


def tree_layout(body) -> TreeLayout:
    """The reference's :class:`TreeLayout` of ``body``."""
    layout = body.layout
    return TreeLayout.of(body.parts, layout.parts_top_down, layout.parent_part,
                         layout.head_part)


def field_plan(body, pose, shape):
    """``(R, t, scales, Ab, A_all, A_grad, Psi)``: what evaluate needs of a state.

    ``Ab`` (3 B, 4): every part's box coordinates of a homogeneous world point; ``A_all``
    (3 M, 4): ``z_i`` of every metaball (eq. 5); ``A_grad = -4 A_all``; ``Psi`` (n_dof, 6):
    ``dF/dq_j = Psi_j · [x × g; g]`` (eq. 13).
    """
    D = body.layout
    q = body.check_pose(pose)
    scales = body.part_scales(shape)
    R, t = body.forward_kinematics(q, shape)
    pf = D.part_joint
    Rp, tp = R[pf], t[pf]
    bp, start = D.ball_part, D.ball_start[:-1]
    cs = D.ball_centres * scales[bp]
    ls = D.ball_radii * scales[bp] * np.sqrt(body.cutoff_d)
    lo = np.minimum.reduceat(cs - ls, start)
    hi = np.maximum.reduceat(cs + ls, start)
    Ab = np.concatenate([Rp.transpose(0, 2, 1),
                         (-np.einsum('bka,bk->ba', Rp, tp) - 0.5 * (lo + hi))[:, :, None]],
                        axis=2).reshape(3 * D.n_parts, 4)
    Ab /= 0.5 * (hi - lo).reshape(-1, 1)
    inv = 1.0 / (D.ball_radii * scales[bp])                          # (M, 3)
    A_all = np.empty((3 * len(bp), 4))
    A3 = (inv[:, :, None] * Rp.transpose(0, 2, 1)[bp]).reshape(-1, 3)
    A_all[:, :3] = A3
    A_all[:, 3] = (-np.einsum('ra,ra->r', A3, np.repeat(tp[bp], 3, axis=0))
                   - D.ball_centre_over_radius.reshape(-1))
    w = np.einsum('jab,jb->ja', R, body.skeleton.axes)     # world axes
    rev = body.skeleton.revolute
    Psi = np.zeros((body.n_dof, 6))                        # dF/dq_j = Psi_j . Phi
    Psi[rev, :3] = -w[rev]
    Psi[rev, 3:] = np.cross(w[rev], t[rev])
    Psi[~rev, 3:] = -w[~rev]
    return R, t, scales, Ab, A_all, -4.0 * A_all, Psi


def _offset_terms(body, h: int, R: np.ndarray, g_h: np.ndarray) -> dict:
    """The skeleton's part of eq. 14 for the scaled offsets that move the parts below h.

    Returns ``k -> (dF/d width_P, dF/d length_P)`` through the offset of the k-th scaled
    offset, two arrays of shape (N,), to subtract.
    """
    D = body.layout
    out = {}
    for k in np.flatnonzero(D.scaled_offset_head == h).tolist():
        j, P = D.scaled_offset_joint[k], D.scaled_offset_part[k]
        Rpar, off = R[body.skeleton.parents[j]], body.skeleton.offsets[j]
        out[k] = ((Rpar @ (off * D.across[P])) @ g_h,
                  (Rpar @ (off * D.along[P])) @ g_h)
    return out


def _shape_jacobian(body, pairs, shape_own, offset_terms: dict, N: int) -> np.ndarray:
    """dF/dshape (eq. 14) from the parts' own terms and the scaled offsets' terms, (N, n_shape)."""
    D = body.layout
    B = D.n_parts
    dsh = np.zeros((2 * B, N))
    point, bounds = pairs.point, pairs.bounds
    for b in range(B):                         # a part's points are distinct
        idx = point[bounds[b]:bounds[b + 1]]
        dsh[b, idx] = shape_own[0, bounds[b]:bounds[b + 1]]
        dsh[B + b, idx] = shape_own[1, bounds[b]:bounds[b + 1]]
    for k, P in enumerate(D.scaled_offset_part.tolist()):
        t_width, t_length = offset_terms[k]
        dsh[P] -= t_width
        dsh[B + P] -= t_length
    return dsh.T


def reference_evaluate(body, points, pose, shape, want_grad_x: bool = True,
                       want_jac_pose: bool = True, want_jac_shape: bool = True) -> FieldResult:
    """The former :meth:`BodyModel.evaluate` (same arguments and result)."""
    x = np.asarray(points, dtype=float)
    N = x.shape[0]
    D = body.layout
    R, t, scales, Ab, A_all, A_grad, Psi = field_plan(body, pose, shape)
    want_grad = want_grad_x or want_jac_pose or want_jac_shape
    tree = tree_layout(body)
    pairs = cull(Ab, x)
    F_pair, G, shape_own = part_sums(
        tree, pairs, A_all, A_grad, body.cutoff_d, want_grad, want_jac_pose,
        (scales, D.across, D.segment_axis) if want_jac_shape else None)
    F = np.bincount(pairs.point, F_pair, minlength=N) if pairs.point.size else np.zeros(N)
    if not want_grad:
        return FieldResult(F)
    offset_terms = {}

    def on_head(h, g_h):
        offset_terms.update(_offset_terms(body, h, R, g_h))

    jac_T, g_root = subtree_sums(tree, pairs, G, N, Psi if want_jac_pose else None,
                                 on_head if want_jac_shape else None)
    return FieldResult(F, g_root.T.copy() if want_grad_x else None,
                       None if jac_T is None else jac_T.T,
                       _shape_jacobian(body, pairs, shape_own, offset_terms, N)
                       if want_jac_shape else None)


def reference_forward(skeleton, q, offset_scale=None):
    """The former numpy :meth:`Skeleton.forward`: ``R`` (F, n, 3, 3), ``t`` (F, n, 3)."""
    self = skeleton  # the former method's body, unchanged
    q = np.asarray(q, dtype=float)
    F = q.shape[0]
    offsets = self.offsets if offset_scale is None else self.offsets * offset_scale
    K = skew(self.axes)
    qr = np.where(self.revolute, q, 0.0)
    # Local motion of every joint at once: Rrest_j @ Rot(axis_j, q_j) and the offset.
    Rloc = self.rest_rotations @ (np.eye(3) + np.sin(qr)[..., None, None] * K
                                  + (1.0 - np.cos(qr))[..., None, None] * (K @ K))
    tloc = np.broadcast_to(offsets, (F, self.n, 3)).copy()
    pris = np.flatnonzero(~self.revolute)
    tloc[:, pris] += (np.einsum('jab,jb->ja', self.rest_rotations[pris], self.axes[pris])
                      * q[:, pris, None])
    R = np.empty((F, self.n, 3, 3))
    t = np.empty((F, self.n, 3))
    if F == 1:                                  # one pose: plain 3x3 products
        R1, t1, Rl, tl = R[0], t[0], Rloc[0], tloc[0]
        for j, p in enumerate(self.parents.tolist()):
            if p < 0:
                R1[j] = Rl[j]
                t1[j] = tl[j]
            else:
                np.matmul(R1[p], Rl[j], out=R1[j])
                np.add(t1[p], R1[p] @ tl[j], out=t1[j])
        return R, t
    for j, p in enumerate(self.parents.tolist()):
        if p < 0:
            R[:, j] = Rloc[:, j]
            t[:, j] = tloc[:, j]
        else:
            Rpj = R[:, p]
            R[:, j] = Rpj @ Rloc[:, j]
            t[:, j] = t[:, p] + (Rpj @ tloc[:, j, :, None])[..., 0]
    return R, t


def reference_second(body, points, pose, shape):
    """``(∂²F/∂x², ∂(∇F)/∂shape)`` in numpy, metaball by metaball without culling.

    The oracle of :meth:`BodyModel.evaluate_second`: every metaball's terms over all
    points at once (those beyond the cut-off masked to zero), the parts' subtrees from the
    part tree. Returns arrays of shapes (N, 3, 3) and (N, n_shape, 3).
    """
    x = np.asarray(points, dtype=float)
    N = len(x)
    D = body.layout
    B = D.n_parts
    R, _, scales, _, A_all, _, _ = field_plan(body, pose, shape)
    xh = np.hstack([x, np.ones((N, 1))])
    part_hess = np.zeros((B, N, 3, 3))
    own = np.zeros((B, N, 3, 3))                    # ∂g_b/∂s_a, world axes
    for i, b in enumerate(D.ball_part.tolist()):
        A = A_all[3 * i:3 * i + 3]
        z = xh @ A.T                                # (N, 3)
        d = np.sum(z * z, axis=1)
        e = np.where(d < body.cutoff_d, np.exp(-2.0 * d), 0.0)
        v = z @ A[:, :3]                            # Aᵀ z, (N, 3)
        part_hess[b] += (16.0 * e[:, None, None] * v[:, :, None] * v[:, None, :]
                         - 4.0 * e[:, None, None] * (A[:, :3].T @ A[:, :3])[None])
        w = z + D.ball_centre_over_radius[i]
        for a in range(3):
            own[b, :, a] += (-(16.0 * e * z[:, a] * w[:, a])[:, None] * v
                             + (4.0 * e * (z[:, a] + w[:, a]))[:, None] * A[a, :3]
                             ) / scales[b, a]
    below = [{b} for b in range(B)]                 # every part's subtree
    for b in D.parts_bottom_up.tolist():
        p = int(D.parent_part[b])
        if p >= 0:
            below[p] |= below[b]
    subtree = np.array([part_hess[sorted(s)].sum(axis=0) for s in below])
    grad_shape = np.zeros((N, 2 * B, 3))
    for b in range(B):
        grad_shape[:, b] = np.einsum('a,nac->nc', D.across[b], own[b])
        grad_shape[:, B + b] = own[b, :, D.segment_axis[b]]
    for k in range(D.scaled_offset_joint.size):
        j, P, h = D.scaled_offset_joint[k], D.scaled_offset_part[k], D.scaled_offset_head[k]
        Rpar, off = R[body.skeleton.parents[j]], body.skeleton.offsets[j]
        grad_shape[:, P] -= subtree[h] @ (Rpar @ (off * D.across[P]))
        grad_shape[:, B + P] -= subtree[h] @ (Rpar @ (off * D.along[P]))
    return subtree[D.parts_bottom_up[-1]], grad_shape
