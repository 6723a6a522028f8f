"""Kernel of :meth:`BodyModel.evaluate`: the field and its derivatives on (point, part) pairs.

:meth:`BodyModel.evaluate` validates its inputs and looks up the state's forward kinematics
and field plan; this module does the per-point work in three steps:

1. :func:`cull`: the (point, part) pairs whose point lies in the part's box (outside it
   every metaball of the part is beyond the cut-off and contributes exactly 0). A point
   usually lies in 2-3 of the 15 boxes, so the pairs are a few times N, not 15 N.
2. :func:`part_sums`: for every pair, the part's field ``F_b = sum_i f_i`` (eq. 2, 6'),
   its gradient ``g_b = sum_i grad_x f_i`` and the torque ``x × g_b`` (eq. 13), and the
   part's own shape derivatives (eq. 14). One matrix product per part for ``z_i`` (eq. 5)
   and one for ``g_b``; everything elementwise runs once over the pairs of all parts.
3. :func:`subtree_sums`: ``Phi_h = sum_{b below h} [x × g_b; g_b]`` for every part h and
   the pose Jacobian ``dF/dq_j = Psi_j · Phi_head(j)`` (eq. 12-13).

Exactness. The results are bit for bit those of the former dense implementation (per part
arrays of all N points, subtree sums over them): every number goes through the same
floating-point operations. That matters because the pose Jacobian is a difference of
terms of ~|x| |∇F| (3 m × 50/m), so one ulp in any term moves entries near zero by ~1e-14.
Hence: the same BLAS calls with the same operand layouts for ``z_i``, ``g_b`` and
``Psi_j · Phi_h`` (OpenBLAS rounds differently for other layouts, and a one-row or
one-column product goes through gemv, whose rounding depends on the column's position);
subtree sums added in the same order; and zeros where the dense arrays held zeros (adding
an exact 0 changes nothing, so those additions are skipped).
"""

from dataclasses import dataclass

import numpy as np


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
        Per part, ``np.ones(m)`` (sums over the part's metaballs).
    reverse_order : tuple of int
        Parts, children before parents (the order of the subtree sums).
    parent : tuple of int
        Per part, the part above it (-1 for the root part).
    group : tuple
        Per part, the DoF it heads (a slice, or an index array when not contiguous): the
        joints whose motion moves exactly the part and everything below it.
    c_over_l : tuple of ndarray
        Per part, ``c_i / l_i`` of its metaballs, shape (m, 3, 1).
    """

    ball_rows: tuple
    n_balls: tuple
    ones: tuple
    reverse_order: tuple
    parent: tuple
    group: tuple
    c_over_l: tuple


@dataclass(frozen=True)
class Pairs:
    """The (point, part) pairs of one :func:`cull`.

    Attributes
    ----------
    point : ndarray of int, shape (K,)
        Point index of every pair; the pairs of part b are ``bounds[b]:bounds[b + 1]``,
        their points ascending.
    bounds : list of int, length B + 1
    xh : ndarray, shape (4, K)
        Homogeneous world points of the pairs (a transposed view of a (K, 4) array: the
        layout the per-part products expect).
    """

    point: np.ndarray
    bounds: list
    xh: np.ndarray


def cull(Ab: np.ndarray, x: np.ndarray) -> Pairs:
    """The (point, part) pairs whose point lies in the part's box.

    Parameters
    ----------
    Ab : ndarray, shape (3 B, 4)
        Box coordinates of every part as a function of homogeneous world points (field
        plan, :meth:`BodyModel._field_plan`): inside the box all three are in [-1, 1].
    x : ndarray, shape (N, 3)
        World points, metres.

    Returns
    -------
    Pairs
    """
    N = x.shape[0]
    B = Ab.shape[0] // 3
    xh = np.empty((4, N))                   # component-major: every product runs along N
    xh[:3] = x.T
    xh[3] = 1.0
    U = Ab @ xh
    np.abs(U, out=U)
    inside = (U <= 1.0).reshape(B, 3, N)
    inside = inside[:, 0] & inside[:, 1] & inside[:, 2]
    flat = np.flatnonzero(inside)           # b N + n, by part, then point
    bounds = np.searchsorted(flat, N * np.arange(B + 1))
    point = flat - np.repeat(N * np.arange(B), np.diff(bounds))
    # Row-major (K, 4) like the former per-part gather xh[:, idx]: its transpose is what
    # the products take (same layout, hence same rounding). Gathered from a row-major
    # copy: a row of xh.T spans four cache lines.
    xr = np.empty((N, 4))
    xr[:, :3] = x
    xr[:, 3] = 1.0
    rows = np.take(xr, point, axis=0)
    return Pairs(point, bounds.tolist(), rows.T)


def part_sums(layout: TreeLayout, pairs: Pairs, A_all: np.ndarray, A_grad: np.ndarray,
              cutoff_d: float, want_grad: bool, want_torque: bool,
              scales: np.ndarray | None = None, shape_axes=None):
    """Per pair: the part's field, its gradient and torque, and its own shape derivatives.

    Parameters
    ----------
    layout : TreeLayout
    pairs : Pairs
    A_all : ndarray, shape (3 M, 4)
        ``z_i`` of every metaball from homogeneous world points (eq. 5, field plan).
    A_grad : ndarray, shape (3 M, 4)
        ``-4 A_all``: ``grad_x f_i = -4 e_i A_i[:, :3]ᵀ z_i`` for ``e_i = exp(-2 d_i)``
        (the factor -4 is exact in binary floating point, so folding it in changes no bit).
    cutoff_d : float
        ``d_i >= cutoff_d`` contributes exactly 0 (eq. 6').
    want_grad : bool
        Also the gradient ``g_b`` (1/m); otherwise only the field.
    want_torque : bool
        Also the torque ``x × g_b`` (eq. 13), for the pose Jacobian.
    scales : ndarray, shape (B, 3), optional
        Part scales; given, also the part's own shape derivatives (eq. 14).
    shape_axes : tuple (across (B, 3), axis (B,)), optional
        With ``scales``: the width mask and the length axis of every part.

    Returns
    -------
    F_pair : ndarray, shape (K,)
        ``F_b`` of every pair.
    G : ndarray, shape (6, K), (3, K) or None
        ``[x × g_b; g_b]`` with the torque, ``g_b`` without, None without the gradient.
    shape_own : ndarray, shape (2, K) or None
        ``dF_b/d width_b`` and ``dF_b/d length_b`` (through the metaballs only; the
        skeleton's part is added by :meth:`BodyModel.evaluate`).
    """
    bounds, X = pairs.bounds, pairs.xh
    K = X.shape[1]
    B = len(layout.n_balls)
    m_of = layout.n_balls
    # Pair-ball offsets: part b's (m, n) block of d starts at off[b].
    off = [0]
    for b in range(B):
        off.append(off[-1] + m_of[b] * (bounds[b + 1] - bounds[b]))
    parts = [b for b in range(B) if bounds[b + 1] > bounds[b]]
    d_all = np.empty(off[-1])
    Z = [None] * B
    for b in parts:
        m, s0, s1 = m_of[b], bounds[b], bounds[b + 1]
        Zb = (A_all[layout.ball_rows[b]] @ X[:, s0:s1]).reshape(m, 3, -1)     # eq. 5
        np.einsum('man,man->mn', Zb, Zb, out=d_all[off[b]:off[b + 1]].reshape(m, -1))
        Z[b] = Zb
    # f_i (eq. 6') of every pair-ball at once.
    cut = float(cutoff_d)
    near = d_all < cut
    np.minimum(d_all, cut, out=d_all)         # no slow underflow path in exp
    np.multiply(d_all, -2.0, out=d_all)
    e = np.exp(d_all, out=d_all)
    # f_i: exp(-2 d_i) - exp(-2 cut), 0 beyond the cut-off, where the clamped e equals
    # exp(-2 cut) (the same exp of the same number); the order of the former code.
    if want_grad:
        e *= near                             # exp(-2 d_i), 0 beyond the cut-off
    f = e - np.exp(-2.0 * cut)                # continuous at the cut-off
    np.maximum(f, 0.0, out=f)
    F_pair = np.empty(K)
    G = np.empty((6 if want_torque else 3, K)) if want_grad else None
    g_all = G[-3:] if want_grad else None
    shape_own = np.empty((2, K)) if scales is not None else None
    for b in parts:
        m, s0, s1 = m_of[b], bounds[b], bounds[b + 1]
        o0, o1 = off[b], off[b + 1]
        np.matmul(layout.ones[b], f[o0:o1].reshape(m, -1), out=F_pair[s0:s1])
        if not want_grad:
            continue
        Zb = Z[b]
        eb = e[o0:o1].reshape(m, 1, -1)
        # e_i z_i, in place unless z_i is still needed for the shape derivatives
        ez = Zb * eb if scales is not None else np.multiply(Zb, eb, out=Zb)
        np.matmul(A_grad[layout.ball_rows[b]][:, :3].T, ez.reshape(3 * m, -1),
                  out=g_all[:, s0:s1])
        if scales is not None:
            # eq. 14: dz_a/ds_a = -(z_a + c_a/l_a) / s_a for the part's own scale
            across, axis = shape_axes
            Zb += layout.c_over_l[b]
            h = np.einsum('man,man->an', ez, Zb)
            h *= -4.0
            h /= -scales[b][:, None]
            np.matmul(across[b], h, out=shape_own[0, s0:s1])
            shape_own[1, s0:s1] = h[axis[b]]
    if want_torque:                           # x × g_b, as x_i g_j - x_j g_i
        tmp = np.empty(K)
        for r, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
            np.multiply(X[i], g_all[j], out=G[r])
            np.multiply(X[j], g_all[i], out=tmp)
            G[r] -= tmp
    return F_pair, G, shape_own


def _dense(own: np.ndarray, idx: np.ndarray, N: int) -> np.ndarray:
    """``own`` (r, n) at the columns ``idx`` of an (r, N) array of zeros."""
    out = np.zeros((own.shape[0], N))
    for row, values in zip(out, own, strict=True):
        row[idx] = values
    return out


def _add_at(dense: np.ndarray, idx: np.ndarray, own: np.ndarray):
    """``dense[:, idx] += own`` (``idx`` unique), row by row: faster than 2-D indexing."""
    for row, values in zip(dense, own, strict=True):
        np.add.at(row, idx, values)


def subtree_sums(layout: TreeLayout, pairs: Pairs, G: np.ndarray, N: int,
                 Psi: np.ndarray | None = None, on_head=None):
    """Sums of ``G`` over every part's subtree, and the pose Jacobian from them (eq. 13).

    For a part h, ``Phi_h = sum_{b below h} G_b`` where ``G_b`` is the part's own
    per-point ``[x × g_b; g_b]`` (zero at the points outside its box). They are added as
    the dense implementation did, ``Phi_p = ((G_p + Phi_c1) + Phi_c2) + ...`` with the
    children in ``layout.reverse_order`` (``a + b == b + a`` exactly, so the first child's
    array can take ``G_p`` in place), but a part's ``Phi`` is a dense (rows, N) array
    only once something has been added below it: a leaf part's stays on its pairs.

    Parameters
    ----------
    layout : TreeLayout
    pairs : Pairs
    G : ndarray, shape (r, K)
        Per pair rows to sum (``[x × g_b; g_b]``, or ``g_b`` alone); the last three rows
        are ``g_b``.
    N : int
        Number of points.
    Psi : ndarray, shape (n_dof, 6), optional
        ``dF/dq_j = Psi_j · Phi_head(j)`` (field plan); given, ``G`` has 6 rows and the
        pose Jacobian is returned.
    on_head : callable, optional
        ``on_head(h, g_h)`` is called with every part's subtree sum of ``g_b``, a dense
        (3, N) array valid during the call only.

    Returns
    -------
    jac_T : ndarray, shape (n_dof, N) or None
        ``dF/dq`` (transposed), None without ``Psi``.
    g_root : ndarray, shape (3, N)
        ``dF/dx`` (transposed): the root part's subtree sum of ``g_b``.
    """
    point, bounds = pairs.point, pairs.bounds
    rows = G.shape[0]
    jac_T = np.empty((Psi.shape[0], N)) if Psi is not None else None
    acc = [None] * len(layout.parent)    # dense Phi of parts something was added into
    g_root = None
    for b in layout.reverse_order:
        s0, s1 = bounds[b], bounds[b + 1]
        idx, own = point[s0:s1], G[:, s0:s1]
        phi = acc[b]                     # None: Phi_b is own, on its pairs
        acc[b] = None
        if jac_T is not None:
            sel = layout.group[b]
            P = Psi[sel]
            if phi is None and P.shape[0] >= 2 and s1 - s0 >= 2:
                # A (k>=2, 6) @ (6, n>=2) product rounds every column as the dense one.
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
            continue                     # nothing below b: adds exact zeros
        p0, p1 = bounds[parent], bounds[parent + 1]
        if acc[parent] is None:
            if phi is not None:          # G_p + Phi_b == Phi_b + G_p
                _add_at(phi, point[p0:p1], G[:, p0:p1])
                acc[parent] = phi
            else:
                phi = _dense(G[:, p0:p1], point[p0:p1], N)
                _add_at(phi, idx, own)
                acc[parent] = phi
        elif phi is not None:
            acc[parent] += phi
        else:
            _add_at(acc[parent], idx, own)
    return jac_T, g_root
