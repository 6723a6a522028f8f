"""Compiled kernel of :meth:`BodyModel.evaluate`: the field and its derivatives at N points.

:meth:`BodyModel.evaluate` validates its inputs and looks up the state's forward kinematics
and field plan (:meth:`BodyModel._field_plan`: per-state matrices); :func:`evaluate_points`
does the per-point work in one pass over the points, and for each point over the parts:

1. the parts' box tests (without branches, so that they run in SIMD over the parts):
   outside the box around its metaballs every ``d_i`` of the part is beyond the cut-off,
   so the part contributes exactly 0 and is skipped (a point near the skin lies in 2-3 of
   the 15 boxes);
2. for every metaball of a part in reach: ``z_i`` (eq. 5, one 3×4 matrix per metaball
   acting on the homogeneous point), ``d_i = |z_i|²``, and where ``d_i < cutoff_d``
   ``e_i = exp(-2 d_i)``, the field ``f_i = e_i - exp(-2 cutoff_d)`` (eq. 6'), its world
   gradient ``grad_x f_i = -4 e_i A_iᵀ z_i`` and the part's own shape derivatives
   ``df_i/ds_a = -4 e_i z_a (z_a + c_a/l_a) / (-s_a)`` (eq. 14), summed per part;
3. the subtree sums ``G_h = sum_{b below h} g_b`` up the part tree (children before
   parents), from which ``dF/dx = G_root``, the pose Jacobian
   ``dF/dq_j = Psi_j · [x × G_h; G_h]`` with ``h`` the part heading DoF j (eq. 12-13),
   and the skeleton's share of the shape Jacobian, ``-(R_parent(j) (offset_j ∘ mask)) · G_h``
   for every scaled joint offset (eq. 14).

A part out of reach has ``g_b = 0``, so its sums and Jacobian terms are exact zeros; they
are summed all the same (no branch per DoF). :func:`field_plan` computes the per-state
matrices the kernel reads. Both are compiled with explicit signatures at import
(:func:`bodyfit_ros.compiled.kernel`): inputs are C-contiguous float64 / int64 arrays
(read-only accepted), outputs are written in place.
"""

import numpy as np

from bodyfit_ros.compiled import kernel, numba

_types = numba.types


def _array(dtype, ndim: int, readonly: bool):
    return _types.Array(dtype, ndim, 'C', readonly=readonly)


_IN_F8_2 = _array(_types.float64, 2, True)
_IN_I8_1 = _array(_types.int64, 1, True)
_OUT_F8_1 = _array(_types.float64, 1, False)
_OUT_F8_2 = _array(_types.float64, 2, False)


@numba.njit(_types.float64(_IN_F8_2, _types.int64, _types.float64, _types.float64,
                           _types.float64),
            inline='always', cache=True, error_model='numpy')
def _box_reach(part_boxes, b, x0, x1, x2):
    """Largest box coordinate ``max |u|`` of the point x in part b's box (> 1: outside).

    ``u = B_b x + c_b`` with part b's 3×4 box matrix in column b of ``part_boxes`` (rows
    0-11, row-major); inlined into the kernels (no call per part).
    """
    u0 = (part_boxes[0, b] * x0 + part_boxes[1, b] * x1 + part_boxes[2, b] * x2
          + part_boxes[3, b])
    u1 = (part_boxes[4, b] * x0 + part_boxes[5, b] * x1 + part_boxes[6, b] * x2
          + part_boxes[7, b])
    u2 = (part_boxes[8, b] * x0 + part_boxes[9, b] * x1 + part_boxes[10, b] * x2
          + part_boxes[11, b])
    return max(abs(u0), max(abs(u1), abs(u2)))


@numba.njit(_types.UniTuple(_types.float64, 3)(_IN_F8_2, _types.int64, _types.float64,
                                              _types.float64, _types.float64),
            inline='always', cache=True, error_model='numpy')
def _ball_coordinates(ball_rows, k, x0, x1, x2):
    """``z_i = A_i x + b_i`` (eq. 5) of metaball i, whose 3×4 matrix is rows k..k+2."""
    z0 = (ball_rows[k, 0] * x0 + ball_rows[k, 1] * x1 + ball_rows[k, 2] * x2
          + ball_rows[k, 3])
    z1 = (ball_rows[k + 1, 0] * x0 + ball_rows[k + 1, 1] * x1
          + ball_rows[k + 1, 2] * x2 + ball_rows[k + 1, 3])
    z2 = (ball_rows[k + 2, 0] * x0 + ball_rows[k + 2, 1] * x1
          + ball_rows[k + 2, 2] * x2 + ball_rows[k + 2, 3])
    return z0, z1, z2

#: The one signature of :func:`evaluate_points` (compiled at import).
EVALUATE_POINTS_SIGNATURE = _types.void(
    _IN_F8_2,                                   # points (N, 3)
    _IN_F8_2, _IN_F8_2, _IN_F8_2,               # part_boxes, ball_rows, dof_screws
    _IN_I8_1, _IN_I8_1, _IN_I8_1, _IN_I8_1,     # ball_start, parent, bottom_up, head_part
    _IN_F8_2, _IN_F8_2, _IN_I8_1, _IN_F8_2,     # scales, across, segment_axis, c_over_l
    _IN_I8_1, _IN_I8_1, _IN_F8_2, _IN_F8_2,     # offset part, head, width / length dirs
    _types.float64,                             # cutoff_d
    _OUT_F8_1, _OUT_F8_2, _OUT_F8_2, _OUT_F8_2)  # value, grad_x, jac_pose, jac_shape


@kernel(EVALUATE_POINTS_SIGNATURE)
def evaluate_points(points, part_boxes, ball_rows, dof_screws, ball_start, parent_part,
                    parts_bottom_up, head_part, part_scales, across, segment_axis,
                    centre_over_radius, offset_part, offset_head, offset_width_dir,
                    offset_length_dir, cutoff_d, value, grad_x, jac_pose,
                    jac_shape):  # pragma: no cover  (compiled; tested through evaluate)
    """Field (eq. 2, 5, 6'), gradient, pose (eq. 13) and shape (eq. 14) Jacobians.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Fixed world points, metres.
    part_boxes : ndarray, shape (12, B)
        Part b's box coordinates of a homogeneous world point ``[x; 1]`` are
        ``part_boxes[4 r:4 r + 4, b] · [x; 1]``, r = 0, 1, 2; inside the box all three
        are in [-1, 1] (field plan, one column per part so the test runs over the parts
        in SIMD).
    ball_rows : ndarray, shape (3 M, 4)
        ``z_i = ball_rows[3i:3i+3] @ [x; 1]`` (eq. 5, dimensionless; field plan).
    dof_screws : ndarray, shape (n_dof, 6)
        ``dF/dq_j = dof_screws[j] · [x × G; G]`` (eq. 13, world axes; field plan).
    ball_start : ndarray of int, shape (B + 1,)
        Part b's metaballs are ``ball_start[b]:ball_start[b + 1]``.
    parent_part, parts_bottom_up : ndarray of int, shape (B,)
        The part tree (-1 above the root) and its parts, children before parents.
    head_part : ndarray of int, shape (n_dof,)
        The part whose subtree each DoF moves.
    part_scales, across : ndarray, shape (B, 3)
        Per-axis scale of every part, and 1.0 on its width axes.
    segment_axis : ndarray of int, shape (B,)
        The length axis of every part.
    centre_over_radius : ndarray, shape (M, 3)
        ``c_i / l_i`` at unit shape.
    offset_part, offset_head : ndarray of int, shape (K,)
        For every scaled joint offset the part whose scale it takes and the part heading
        the subtree it moves.
    offset_width_dir, offset_length_dir : ndarray, shape (K, 3)
        ``R_parent(j) (offset_j ∘ across_P)`` and ``R_parent(j) (offset_j ∘ along_P)``,
        metres (field plan).
    cutoff_d : float
        Metaballs with ``d_i >= cutoff_d`` contribute exactly 0.
    value : ndarray, shape (N,)
        Out: F.
    grad_x : ndarray, shape (N, 3) or (0, 3)
        Out: ``dF/dx`` (1/m); not computed when it has no rows (likewise below).
    jac_pose : ndarray, shape (N, n_dof) or (0, n_dof)
        Out: ``dF/dq`` (1/rad or 1/m).
    jac_shape : ndarray, shape (N, 2 B) or (0, 2 B)
        Out: ``dF/dshape``, widths then lengths.
    """
    n_points = points.shape[0]
    n_parts = parent_part.shape[0]
    n_dof = head_part.shape[0]
    n_offsets = offset_part.shape[0]
    want_grad_x = grad_x.shape[0] > 0
    want_pose = jac_pose.shape[0] > 0
    want_shape = jac_shape.shape[0] > 0
    want_grad = want_grad_x or want_pose or want_shape
    field_floor = np.exp(-2.0 * cutoff_d)
    subtree_grad = np.zeros((n_parts, 3))              # g_b, then G_h after the sums
    reach = np.empty(n_parts)                          # box coordinate of largest size
    torque = np.zeros((n_parts, 3))                    # x × G_h
    own_shape = np.zeros((n_parts, 3))                 # dF_b / ds_b,a of the part's balls
    for n in range(n_points):
        x0, x1, x2 = points[n, 0], points[n, 1], points[n, 2]
        total = 0.0
        for b in range(n_parts):                      # no branch: SIMD over the parts
            reach[b] = _box_reach(part_boxes, b, x0, x1, x2)
        for b in range(n_parts):
            if reach[b] > 1.0:                        # out of reach: exactly 0
                if want_grad:
                    subtree_grad[b, 0] = subtree_grad[b, 1] = subtree_grad[b, 2] = 0.0
                if want_shape:
                    own_shape[b, 0] = own_shape[b, 1] = own_shape[b, 2] = 0.0
                continue
            part_value = 0.0
            g0 = g1 = g2 = 0.0
            h0 = h1 = h2 = 0.0
            for i in range(ball_start[b], ball_start[b + 1]):
                k = 3 * i
                z0, z1, z2 = _ball_coordinates(ball_rows, k, x0, x1, x2)
                d = z0 * z0 + z1 * z1 + z2 * z2                      # eq. 5
                if not d < cutoff_d:
                    continue
                e = np.exp(-2.0 * d)
                part_value += max(e - field_floor, 0.0)              # eq. 6'
                if not want_grad:
                    continue
                c0, c1, c2 = -4.0 * e * z0, -4.0 * e * z1, -4.0 * e * z2
                g0 += ball_rows[k, 0] * c0 + ball_rows[k + 1, 0] * c1 + ball_rows[k + 2, 0] * c2
                g1 += ball_rows[k, 1] * c0 + ball_rows[k + 1, 1] * c1 + ball_rows[k + 2, 1] * c2
                g2 += ball_rows[k, 2] * c0 + ball_rows[k + 1, 2] * c1 + ball_rows[k + 2, 2] * c2
                if want_shape:                                       # eq. 14, own scale
                    h0 += c0 * (z0 + centre_over_radius[i, 0])
                    h1 += c1 * (z1 + centre_over_radius[i, 1])
                    h2 += c2 * (z2 + centre_over_radius[i, 2])
            total += part_value
            if want_grad:
                subtree_grad[b, 0], subtree_grad[b, 1], subtree_grad[b, 2] = g0, g1, g2
            if want_shape:
                own_shape[b, 0] = h0 / -part_scales[b, 0]
                own_shape[b, 1] = h1 / -part_scales[b, 1]
                own_shape[b, 2] = h2 / -part_scales[b, 2]
        value[n] = total
        if not want_grad:
            continue
        # Subtree sums, children before parents (eq. 12); parts out of reach add zeros.
        for k in range(n_parts - 1):
            b = parts_bottom_up[k]
            p = parent_part[b]
            subtree_grad[p, 0] += subtree_grad[b, 0]
            subtree_grad[p, 1] += subtree_grad[b, 1]
            subtree_grad[p, 2] += subtree_grad[b, 2]
        if want_grad_x:
            root = parts_bottom_up[n_parts - 1]
            grad_x[n, 0] = subtree_grad[root, 0]
            grad_x[n, 1] = subtree_grad[root, 1]
            grad_x[n, 2] = subtree_grad[root, 2]
        if want_pose:                                                # eq. 13
            for b in range(n_parts):
                G0, G1, G2 = subtree_grad[b, 0], subtree_grad[b, 1], subtree_grad[b, 2]
                torque[b, 0] = x1 * G2 - x2 * G1
                torque[b, 1] = x2 * G0 - x0 * G2
                torque[b, 2] = x0 * G1 - x1 * G0
            for j in range(n_dof):
                h = head_part[j]
                jac_pose[n, j] = (dof_screws[j, 0] * torque[h, 0]
                                  + dof_screws[j, 1] * torque[h, 1]
                                  + dof_screws[j, 2] * torque[h, 2]
                                  + dof_screws[j, 3] * subtree_grad[h, 0]
                                  + dof_screws[j, 4] * subtree_grad[h, 1]
                                  + dof_screws[j, 5] * subtree_grad[h, 2])
        if want_shape:                                               # eq. 14
            for b in range(n_parts):
                jac_shape[n, b] = (across[b, 0] * own_shape[b, 0]
                                   + across[b, 1] * own_shape[b, 1]
                                   + across[b, 2] * own_shape[b, 2])
                jac_shape[n, n_parts + b] = own_shape[b, segment_axis[b]]
            for k in range(n_offsets):
                h = offset_head[k]
                P = offset_part[k]
                jac_shape[n, P] -= (offset_width_dir[k, 0] * subtree_grad[h, 0]
                                    + offset_width_dir[k, 1] * subtree_grad[h, 1]
                                    + offset_width_dir[k, 2] * subtree_grad[h, 2])
                jac_shape[n, n_parts + P] -= (offset_length_dir[k, 0] * subtree_grad[h, 0]
                                              + offset_length_dir[k, 1] * subtree_grad[h, 1]
                                              + offset_length_dir[k, 2] * subtree_grad[h, 2])


_IN_F8_3 = _array(_types.float64, 3, True)

#: The one signature of :func:`field_plan` (compiled at import).
FIELD_PLAN_SIGNATURE = _types.void(
    _IN_F8_3, _IN_F8_2,                         # joint frames R (n, 3, 3), t (n, 3)
    _IN_F8_2, _types.float64,                   # part scales (B, 3), cutoff_d
    _IN_I8_1, _IN_I8_1,                         # part_joint (B,), ball_start (B + 1,)
    _IN_F8_2, _IN_F8_2, _IN_F8_2,               # ball centres, radii, c / l (M, 3)
    _IN_F8_2, _array(_types.boolean, 1, True),  # joint axes (n, 3), revolute (n,)
    _IN_I8_1, _IN_F8_2,                         # parents (n,), offsets (n, 3)
    _IN_I8_1, _IN_I8_1, _IN_F8_2, _IN_F8_2,     # scaled offset joint, part; across, along
    _OUT_F8_2, _OUT_F8_2, _OUT_F8_2,            # out part_boxes, ball_rows, dof_screws
    _OUT_F8_2, _OUT_F8_2)                       # out offset width / length directions


@kernel(FIELD_PLAN_SIGNATURE)
def field_plan(R, t, part_scales, cutoff_d, part_joint, ball_start, ball_centres, ball_radii,
               centre_over_radius, axes, revolute, parents, offsets, scaled_offset_joint,
               scaled_offset_part, across, along, part_boxes, ball_rows, dof_screws,
               offset_width_dir, offset_length_dir):  # pragma: no cover  (compiled)
    """What :func:`evaluate_points` needs of one state (:class:`BodyModel`'s field plan).

    Parameters
    ----------
    R, t : ndarray, shape (n, 3, 3) and (n, 3)
        World rotation and origin of every joint frame.
    part_scales : ndarray, shape (B, 3)
    cutoff_d : float
    part_joint, ball_start : ndarray of int
        The joint of every part; part b's metaballs are ``ball_start[b]:ball_start[b+1]``.
    ball_centres, ball_radii, centre_over_radius : ndarray, shape (M, 3)
        ``c_i``, ``l_i`` (metres, unit shape) and ``c_i / l_i``.
    axes, revolute, parents, offsets : skeleton arrays, shapes (n, 3), (n,), (n,), (n, 3)
        Offsets at unit shape, metres.
    scaled_offset_joint, scaled_offset_part : ndarray of int, shape (K,)
    across, along : ndarray, shape (B, 3)
    part_boxes : ndarray, shape (12, B)
        Out: rows ``4 r .. 4 r + 3`` of column b map ``[x; 1]`` to part b's box coordinate
        r: ``(R_bᵀ (x - t_b) - box centre) / box half size``; the box holds every point
        of the part where some ``d_i < cutoff_d`` (``±sqrt(cutoff_d) s l_i`` about
        ``s c_i``).
    ball_rows : ndarray, shape (3 M, 4)
        Out: ``z_i = diag(1/(s l_i)) R_bᵀ (x - t_b) - c_i / l_i`` (eq. 5).
    dof_screws : ndarray, shape (n, 6)
        Out: ``[-w_j; w_j × o_j]`` (revolute) or ``[0; -w_j]`` (prismatic), ``w_j`` the
        world axis (eq. 13).
    offset_width_dir, offset_length_dir : ndarray, shape (K, 3)
        Out: ``R_parent(j) (offset_j ∘ across_P)`` and ``... ∘ along_P``, metres (eq. 14).
    """
    n_parts = part_joint.shape[0]
    reach = np.sqrt(cutoff_d)
    for b in range(n_parts):
        jb = part_joint[b]
        for a in range(3):
            s = part_scales[b, a]
            lo = np.inf
            hi = -np.inf
            for i in range(ball_start[b], ball_start[b + 1]):
                centre = ball_centres[i, a] * s
                extent = ball_radii[i, a] * s * reach
                lo = min(lo, centre - extent)
                hi = max(hi, centre + extent)
            half = 0.5 * (hi - lo)
            origin = -(R[jb, 0, a] * t[jb, 0] + R[jb, 1, a] * t[jb, 1] + R[jb, 2, a] * t[jb, 2])
            part_boxes[4 * a, b] = R[jb, 0, a] / half
            part_boxes[4 * a + 1, b] = R[jb, 1, a] / half
            part_boxes[4 * a + 2, b] = R[jb, 2, a] / half
            part_boxes[4 * a + 3, b] = (origin - 0.5 * (lo + hi)) / half
            for i in range(ball_start[b], ball_start[b + 1]):
                inv = 1.0 / (ball_radii[i, a] * s)
                k = 3 * i + a
                ball_rows[k, 0] = inv * R[jb, 0, a]
                ball_rows[k, 1] = inv * R[jb, 1, a]
                ball_rows[k, 2] = inv * R[jb, 2, a]
                ball_rows[k, 3] = -(ball_rows[k, 0] * t[jb, 0] + ball_rows[k, 1] * t[jb, 1]
                                    + ball_rows[k, 2] * t[jb, 2]) - centre_over_radius[i, a]
    for j in range(axes.shape[0]):
        w0 = R[j, 0, 0] * axes[j, 0] + R[j, 0, 1] * axes[j, 1] + R[j, 0, 2] * axes[j, 2]
        w1 = R[j, 1, 0] * axes[j, 0] + R[j, 1, 1] * axes[j, 1] + R[j, 1, 2] * axes[j, 2]
        w2 = R[j, 2, 0] * axes[j, 0] + R[j, 2, 1] * axes[j, 1] + R[j, 2, 2] * axes[j, 2]
        if revolute[j]:
            dof_screws[j, 0], dof_screws[j, 1], dof_screws[j, 2] = -w0, -w1, -w2
            dof_screws[j, 3] = w1 * t[j, 2] - w2 * t[j, 1]
            dof_screws[j, 4] = w2 * t[j, 0] - w0 * t[j, 2]
            dof_screws[j, 5] = w0 * t[j, 1] - w1 * t[j, 0]
        else:
            dof_screws[j, 0] = dof_screws[j, 1] = dof_screws[j, 2] = 0.0
            dof_screws[j, 3], dof_screws[j, 4], dof_screws[j, 5] = -w0, -w1, -w2
    for k in range(scaled_offset_joint.shape[0]):
        j = scaled_offset_joint[k]
        P = scaled_offset_part[k]
        p = parents[j]
        for r in range(3):
            offset_width_dir[k, r] = (R[p, r, 0] * offsets[j, 0] * across[P, 0]
                                      + R[p, r, 1] * offsets[j, 1] * across[P, 1]
                                      + R[p, r, 2] * offsets[j, 2] * across[P, 2])
            offset_length_dir[k, r] = (R[p, r, 0] * offsets[j, 0] * along[P, 0]
                                       + R[p, r, 1] * offsets[j, 1] * along[P, 1]
                                       + R[p, r, 2] * offsets[j, 2] * along[P, 2])


_OUT_F8_3 = _array(_types.float64, 3, False)

#: The one signature of :func:`gradient_shape_points` (compiled at import).
GRADIENT_SHAPE_SIGNATURE = _types.void(
    _IN_F8_2,                                   # points (N, 3)
    _IN_F8_2, _IN_F8_2,                         # part_boxes, ball_rows
    _IN_I8_1, _IN_I8_1, _IN_I8_1,               # ball_start, parent, bottom_up
    _IN_F8_2, _IN_F8_2, _IN_I8_1, _IN_F8_2,     # scales, across, segment_axis, c_over_l
    _IN_I8_1, _IN_I8_1, _IN_F8_2, _IN_F8_2,     # offset part, head, width / length dirs
    _types.float64,                             # cutoff_d
    _OUT_F8_3, _OUT_F8_3)                       # hessian (N, 3, 3), grad_shape (N, 2B, 3)


@kernel(GRADIENT_SHAPE_SIGNATURE)
def gradient_shape_points(points, part_boxes, ball_rows, ball_start, parent_part,
                          parts_bottom_up, part_scales, across, segment_axis,
                          centre_over_radius, offset_part, offset_head, offset_width_dir,
                          offset_length_dir, cutoff_d, hessian,
                          grad_shape):  # pragma: no cover  (compiled; tested through body)
    """Second derivatives of the field: ``∂²F/∂x²`` and ``∂(∇ₓF)/∂shape`` (eq. 5, 6', 14).

    What the metric scale ``1/|∇D|`` of :mod:`bodyfit_ros.fit.observations` needs to
    follow the shape. Per metaball, with ``z = A [x; 1]`` (eq. 5, rows ``A_a``),
    ``v = Aᵀ z``, ``e = exp(-2|z|²)`` and ``w_a = z_a + c_a/l_a``::

        ∇f        = -4 e v
        ∇²f       = 16 e v vᵀ - 4 e AᵀA
        ∂∇f/∂s_a  = (16 e z_a w_a v - 4 e A_aᵀ (z_a + w_a)) / (-s_a)

    summed per part (own scale ``s`` of the part, mapped to its width and length
    coefficients as in :func:`evaluate_points`); a scaled joint offset translates the
    subtree below it, so it adds ``-H_h · dir`` with ``H_h`` the subtree's Hessian.

    Parameters
    ----------
    points ... cutoff_d
        As :func:`evaluate_points` (the same field plan).
    hessian : ndarray, shape (N, 3, 3)
        Out: ``∂²F/∂x²``, 1/m².
    grad_shape : ndarray, shape (N, 2 B, 3)
        Out: ``∂(∂F/∂x)/∂shape_c`` for every coefficient c (widths, then lengths), 1/m.
    """
    n_points = points.shape[0]
    n_parts = parent_part.shape[0]
    n_offsets = offset_part.shape[0]
    subtree_hess = np.zeros((n_parts, 3, 3))
    own = np.zeros((n_parts, 3, 3))                    # own[b, a] = ∂g_b/∂s_a (world)
    inside = np.zeros(n_parts, dtype=np.bool_)
    v = np.empty(3)
    for n in range(n_points):
        x0, x1, x2 = points[n, 0], points[n, 1], points[n, 2]
        for b in range(n_parts):
            subtree_hess[b, :, :] = 0.0
            own[b, :, :] = 0.0
            inside[b] = _box_reach(part_boxes, b, x0, x1, x2) <= 1.0
            if not inside[b]:
                continue
            for i in range(ball_start[b], ball_start[b + 1]):
                k = 3 * i
                z0, z1, z2 = _ball_coordinates(ball_rows, k, x0, x1, x2)
                d = z0 * z0 + z1 * z1 + z2 * z2
                if not d < cutoff_d:
                    continue
                e = np.exp(-2.0 * d)
                for c in range(3):
                    v[c] = (ball_rows[k, c] * z0 + ball_rows[k + 1, c] * z1
                            + ball_rows[k + 2, c] * z2)
                for r in range(3):
                    for c in range(3):
                        ata = (ball_rows[k, r] * ball_rows[k, c]
                               + ball_rows[k + 1, r] * ball_rows[k + 1, c]
                               + ball_rows[k + 2, r] * ball_rows[k + 2, c])
                        subtree_hess[b, r, c] += 16.0 * e * v[r] * v[c] - 4.0 * e * ata
                for a in range(3):
                    za = z0 if a == 0 else (z1 if a == 1 else z2)
                    wa = za + centre_over_radius[i, a]
                    for c in range(3):
                        own[b, a, c] += ((16.0 * e * za * wa * v[c]
                                          - 4.0 * e * ball_rows[k + a, c] * (za + wa))
                                         / -part_scales[b, a])
        grad_shape[n, :, :] = 0.0
        for b in range(n_parts):
            if not inside[b]:
                continue
            for c in range(3):
                grad_shape[n, b, c] = (across[b, 0] * own[b, 0, c] + across[b, 1] * own[b, 1, c]
                                       + across[b, 2] * own[b, 2, c])
                grad_shape[n, n_parts + b, c] = own[b, segment_axis[b], c]
        # Subtree sums of the Hessians, children before parents.
        for k in range(n_parts - 1):
            b = parts_bottom_up[k]
            p = parent_part[b]
            for r in range(3):
                for c in range(3):
                    subtree_hess[p, r, c] += subtree_hess[b, r, c]
        root = parts_bottom_up[n_parts - 1]
        hessian[n, :, :] = subtree_hess[root]
        for k in range(n_offsets):
            h = offset_head[k]
            P = offset_part[k]
            for r in range(3):
                grad_shape[n, P, r] -= (subtree_hess[h, r, 0] * offset_width_dir[k, 0]
                                        + subtree_hess[h, r, 1] * offset_width_dir[k, 1]
                                        + subtree_hess[h, r, 2] * offset_width_dir[k, 2])
                grad_shape[n, n_parts + P, r] -= (
                    subtree_hess[h, r, 0] * offset_length_dir[k, 0]
                    + subtree_hess[h, r, 1] * offset_length_dir[k, 1]
                    + subtree_hess[h, r, 2] * offset_length_dir[k, 2])
