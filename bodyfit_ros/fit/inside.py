"""Keep the model's projection inside the silhouettes (DESIGN.md §6, paper Figure 1).

Tangency of the outline rays alone cannot stop the failure of the paper's Figure 1 — a
model that drifts off the data and inflates — because a ray only constrains the skin where
the model already comes near it. This term adds the converse: points of the model (every
metaball's centre and four points across it) that project *outside* a silhouette are
wrong. The residual of a model point X in camera c is the distance, in pixels, from its
projection to the silhouette::

    r = DT_c(π_c(X))                     0 inside the mask
    ∂r/∂θ = ∇DT_c · ∂π_c/∂X · ∂X/∂θ

with DT the Euclidean distance transform of the mask's complement (bilinear), π the
rectified pinhole projection ``P`` and ``∂X/∂θ_j = a_j × (X − o_j)`` down the kinematic
chain (eq. 13; for a point that moves with the model, no sign change). The shape moves
the points too (scaled joint offsets above them and their part's own scale, eq. 14):
``∂r/∂shape = ∇DT_c · ∂π_c/∂X · ∂X/∂shape`` (:func:`attached_shape_jacobian`).
"""

import weakref
from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.compiled import kernel
from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.kernel_types import (
    I8,
    IN_B1,
    IN_B2,
    IN_F2,
    IN_F32_2,
    IN_I1,
    OUT_B1,
    OUT_F1,
    OUT_F2,
    VOID,
)
from bodyfit_ros.fit.observations import TermDefaults, TermResiduals
from bodyfit_ros.vision.camera import Rays

#: Fraction of a metaball's radius where its four "across" points sit.
ACROSS_FRACTION = 0.6
#: Smallest depth in front of a camera a projected point may have, metres.
MIN_DEPTH_M = 1e-3
#: How far inside the image's last pixel centre the distance is read, pixels.
BORDER_MARGIN_PX = 1.001


@dataclass(frozen=True)
class SilhouetteView:
    """One camera's rectified silhouette, ready for projection.

    Attributes
    ----------
    P : ndarray, shape (3, 4)
        Rectified projection of the camera, in the fit's world frame (the left rectified
        optical frame; the right camera's ``P`` carries the baseline).
    outside_distance : ndarray, shape (H, W), float32
        Pixels to the nearest silhouette pixel (0 on the silhouette).
    mask : ndarray, shape (H, W), bool
        The rectified silhouette.
    doubtful : ndarray, shape (H, W), bool, or None
        Silhouette pixels whose label is doubtful (no coverage ray goes through them).
    """

    P: np.ndarray
    outside_distance: np.ndarray
    mask: np.ndarray
    doubtful: np.ndarray | None = None

    @classmethod
    def from_mask(cls, P, mask_rectified, doubtful=None) -> 'SilhouetteView':
        """Build from a rectified boolean/mono8 mask (nonzero = person)."""
        mask = np.asarray(mask_rectified)
        if mask.ndim != 2:
            raise InputError(f'silhouette mask must have shape (H, W), got {mask.shape}')
        P = np.asarray(P, dtype=float)
        if P.shape != (3, 4):
            raise InputError(f'P must have shape (3, 4), got {P.shape}')
        outside = (mask == 0).astype(np.uint8)
        if not outside.all():
            distance = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        else:
            distance = np.full(mask.shape, float(max(mask.shape)), np.float32)
        if doubtful is not None and np.shape(doubtful) != mask.shape:
            raise InputError(f'doubtful pixels have shape {np.shape(doubtful)}, the mask '
                             f'{mask.shape}')
        return cls(P, distance, mask != 0,
                   None if doubtful is None else np.asarray(doubtful, bool))

    def rays(self, uv) -> Rays:
        """Rays of rectified pixels ``uv`` (N, 2) of this camera, in the world frame."""
        M = self.P[:, :3]
        M_inv = np.linalg.inv(M)
        centre = -M_inv @ self.P[:, 3]
        homogeneous = np.column_stack([np.asarray(uv, float), np.ones(len(uv))])
        directions = homogeneous @ M_inv.T
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return Rays(np.broadcast_to(centre, directions.shape).copy(), directions)


#: Unit directions sampling an ellipsoid's surface for :func:`model_silhouette`.
_SPHERE_DIRECTIONS = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1)
                               for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)], float)
_SPHERE_DIRECTIONS /= np.linalg.norm(_SPHERE_DIRECTIONS, axis=1, keepdims=True)


def model_silhouette(body, pose, shape, P, size: tuple[int, int]) -> np.ndarray:
    """The model's silhouette in a rectified camera, approximately (bool, (H, W)).

    Every metaball's skin ellipsoid is projected as the convex hull of 26 of its surface
    points; the blended skin is slightly larger, which this ignores.
    """
    height, width = size
    mask = np.zeros((height, width), np.uint8)
    ell = body.metaball_ellipsoids(pose, shape)
    local = _SPHERE_DIRECTIONS[None, :, :] * ell.radii[:, None, :]          # (M, 26, 3)
    surface = ell.centres[:, None, :] + np.einsum('mij,mkj->mki', ell.rotations, local)
    h = surface @ P[:, :3].T + P[:, 3]
    in_front = np.all(h[..., 2] > MIN_DEPTH_M, axis=1)
    uv = h[..., :2] / np.where(h[..., 2:] > MIN_DEPTH_M, h[..., 2:], 1.0)
    for polygon in uv[in_front]:
        hull = cv2.convexHull(np.round(polygon).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


#: The two axes other than each axis, in order.
_OTHER_AXES = np.array([[1, 2], [0, 2], [0, 1]])


def attached_points(body, pose, shape):
    """Model points rigid with their parts, and the kinematic chain of each.

    Returns
    -------
    points : ndarray, shape (K, 3)
        World positions: each metaball's centre, then the points at ``∓ACROSS_FRACTION``
        of its radius along the two axes across the part (its two largest radii, in axis
        order), ``K = 5 M``.
    joints : ndarray of int, shape (K,)
        Index of the joint (DoF) each point moves with.
    """
    ell = body.metaball_ellipsoids(pose, shape)
    count = len(ell.centres)
    # The two axes other than the smallest (np.argsort's pick among equal radii), in axis
    # order.
    across = _OTHER_AXES[np.argsort(ell.radii, axis=1)[:, 0]]                # (M, 2)
    balls = np.arange(count)[:, None]
    reach = ACROSS_FRACTION * ell.radii[balls, across]                      # (M, 2), m
    # Rotation columns of those axes, scaled: R e_a (0.6 r_a), exactly what R applied to
    # the offset (0.6 r_a) e_a gives (its other products are zeros).
    step = ell.rotations[balls, :, across] * reach[:, :, None]              # (M, 2, 3)
    world = np.empty((count, 5, 3))
    world[:, 0] = ell.centres
    world[:, 1::2] = ell.centres[:, None, :] - step
    world[:, 2::2] = ell.centres[:, None, :] + step
    joints = np.repeat(part_joints(body)[ell.part], 5)
    return world.reshape(-1, 3), joints


def attached_shape_jacobian(body, pose, shape) -> np.ndarray:
    """``∂X/∂shape`` of :func:`attached_points`, shape (5 M, 3, n_shape), metres.

    Each point is ``t_j + R_j (p ∘ s_b)`` with ``p`` its position at unit shape: the
    metaball's centre ``c``, or ``c ∓ ACROSS_FRACTION k l_a e_a`` across it (``k l`` the
    iso-T radius at unit shape, along the same two axes as :func:`attached_points`).
    """
    ell = body.metaball_ellipsoids(pose, shape)
    layout = body.layout
    count = len(ell.centres)
    across = _OTHER_AXES[np.argsort(ell.radii, axis=1)[:, 0]]                # (M, 2)
    balls = np.arange(count)[:, None]
    unit_radii = layout.ball_radii * np.sqrt(-0.5 * np.log(body.threshold))
    local = np.repeat(layout.ball_centres[:, None, :], 5, axis=1)            # (M, 5, 3)
    reach = ACROSS_FRACTION * unit_radii[balls, across]                     # (M, 2)
    for n, axis in enumerate((0, 1)):
        local[balls[:, 0], 1 + 2 * n, across[:, axis]] -= reach[:, axis]
        local[balls[:, 0], 2 + 2 * n, across[:, axis]] += reach[:, axis]
    joints = np.repeat(part_joints(body)[ell.part], 5)
    return body.attached_shape_jacobian(pose, shape, joints, np.repeat(ell.part, 5),
                                        local.reshape(-1, 3))


#: Joint index of every part, per body model (by identity; dropped with the body).
_PART_JOINTS: dict = {}


def part_joints(body) -> np.ndarray:
    """Index of the joint (DoF) every part moves with, shape (B,), read-only.

    Made once per body model instead of by name lookups at every evaluation.
    """
    entry = _PART_JOINTS.get(id(body))
    if entry is not None and entry[0]() is body:
        return entry[1]
    joints = np.array([body.skeleton.index(part.joint) for part in body.parts])
    joints.setflags(write=False)
    _PART_JOINTS[id(body)] = (weakref.ref(body), joints)
    weakref.finalize(body, _PART_JOINTS.pop, id(body), None)
    return joints


@kernel(VOID(IN_F2, IN_F2, IN_F32_2, OUT_F1, OUT_F2, OUT_B1))
def _view_distance_kernel(points, P, outside_distance, residual, slope, in_front):
    """Pixel distance of world points outside one silhouette, and its gradient.

    For every point X: ``h = P [X; 1]``, in front when ``h_z > MIN_DEPTH_M``; its pixel
    ``(u, v) = (h_x, h_y) / h_z`` reads the distance bilinearly (clamped
    ``BORDER_MARGIN_PX`` inside the image; beyond the border the distance keeps growing
    at one pixel per pixel). Where the distance has a slope, ``∂r/∂X = ∇DT · ∂(u, v)/∂X``
    with ``∂u/∂X = (P₀ − u P₂) / h_z`` (likewise v).

    Parameters
    ----------
    points : (K, 3) world points, metres.
    P : (3, 4) rectified projection.
    outside_distance : (H, W) float32, pixels.
    residual : out (K,), pixels: ``DT(π(X))``, 0 behind the camera.
    slope : out (K, 3), pixels per metre: zero where the distance is flat (inside the
        silhouette) or the point is behind the camera.
    in_front : out (K,).
    """
    height, width = outside_distance.shape
    u_max = width - BORDER_MARGIN_PX
    v_max = height - BORDER_MARGIN_PX
    for k in range(points.shape[0]):
        x, y, z = points[k, 0], points[k, 1], points[k, 2]
        hx = x * P[0, 0] + y * P[0, 1] + z * P[0, 2] + P[0, 3]
        hy = x * P[1, 0] + y * P[1, 1] + z * P[1, 2] + P[1, 3]
        hz = x * P[2, 0] + y * P[2, 1] + z * P[2, 2] + P[2, 3]
        front = hz > MIN_DEPTH_M
        in_front[k] = front
        slope[k, 0] = slope[k, 1] = slope[k, 2] = 0.0
        if not front:
            residual[k] = 0.0
            continue
        pu, pv = hx / hz, hy / hz
        u = min(max(pu, 0.0), u_max)
        v = min(max(pv, 0.0), v_max)
        u0, v0 = np.floor(u), np.floor(v)
        fu, fv = u - u0, v - v0
        iu, iv = int(u0), int(v0)
        a = outside_distance[iv, iu]
        b = outside_distance[iv, iu + 1]
        c = outside_distance[iv + 1, iu]
        d = outside_distance[iv + 1, iu + 1]
        gu, gv = 1.0 - fu, 1.0 - fv
        value = (a * gu + b * fu) * gv + (c * gu + d * fu) * fv
        du = (b - a) * gv + (d - c) * fv
        dv = (c - a) * gu + (d - b) * fu
        residual[k] = value + np.hypot(pu - u, pv - v)
        if du != 0.0 or dv != 0.0:
            for axis in range(3):
                du_dX = (P[0, axis] - pu * P[2, axis]) / hz
                dv_dX = (P[1, axis] - pv * P[2, axis]) / hz
                slope[k, axis] = du * du_dX + dv * dv_dX


@kernel(VOID(IN_F2, IN_I1, IN_I1, IN_F2, IN_F2, IN_F2, IN_B2, IN_B1, I8, OUT_F2))
def _slope_jacobian_kernel(points, joints, rows, slope, axes_world, origins, chain,
                           revolute, stride, jac_pose):
    """``∂r/∂pose = ∂r/∂X · ∂X/∂pose`` of ``rows`` (eq. 13), every view's block.

    ``slope`` stacks the views' (K, 3) slopes, (V K, 3); view v's row k of the Jacobian
    is ``v · stride + k``. ``∂X/∂pose_a`` is ``w_a × (X − o_a)`` for a revolute DoF on the
    chain of X's joint, ``w_a`` for a prismatic one, 0 off the chain.
    """
    views = slope.shape[0] // stride
    for i in range(rows.shape[0]):
        k = rows[i]
        moves = chain[joints[k]]
        x, y, z = points[k, 0], points[k, 1], points[k, 2]
        for dof in range(axes_world.shape[0]):
            if not moves[dof]:
                continue
            wx, wy, wz = axes_world[dof, 0], axes_world[dof, 1], axes_world[dof, 2]
            if revolute[dof]:
                lx, ly, lz = x - origins[dof, 0], y - origins[dof, 1], z - origins[dof, 2]
                cx = wy * lz - wz * ly
                cy = wz * lx - wx * lz
                cz = wx * ly - wy * lx
            else:
                cx, cy, cz = wx, wy, wz
            for view in range(views):
                row = view * stride + k
                jac_pose[row, dof] = (slope[row, 0] * cx + slope[row, 1] * cy
                                      + slope[row, 2] * cz)


@dataclass(frozen=True)
class InsideSilhouette(TermDefaults):
    """Model points must project inside every silhouette (see the module doc).

    Attributes
    ----------
    views : tuple of SilhouetteView
    sigma : float
        A priori standard deviation, pixels.
    loss, loss_scale : str, float
        Robust loss (a silhouette can miss a limb) and its threshold in σ.
    """

    views: tuple
    sigma: float = 3.0
    loss: str = 'huber'
    loss_scale: float = 2.0
    name: str = 'inside'

    def __post_init__(self):
        if not self.views:
            raise InputError('InsideSilhouette needs at least one view')
        if not self.sigma > 0:
            raise InputError(f'sigma must be > 0, got {self.sigma}')

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Pixel distances outside the silhouettes, with pose (and shape) Jacobians."""
        points, joints = attached_points(body, pose, shape)
        points = np.ascontiguousarray(points, dtype=np.float64)
        count, views = len(points), len(self.views)
        residuals = np.empty(count * views)
        slopes = np.empty((count * views, 3))
        valid = np.empty(count * views, dtype=np.bool_)
        for v, view in enumerate(self.views):
            block = slice(v * count, (v + 1) * count)
            _view_distance_kernel(points, np.ascontiguousarray(view.P, dtype=np.float64),
                                  np.ascontiguousarray(view.outside_distance,
                                                       dtype=np.float32),
                                  residuals[block], slopes[block], valid[block])
        # Only points on a slope of the distance (outside a silhouette, or at its border)
        # in some view have Jacobian rows; inside every silhouette the rows are zero.
        sloped = np.any(slopes.reshape(views, count, 3) != 0, axis=(0, 2))
        rows = np.flatnonzero(sloped)
        jac_pose = np.zeros((count * views, body.n_dof))
        frames = body.joint_frames(pose, shape)
        skeleton = body.skeleton
        axes_world = np.ascontiguousarray(np.einsum('jab,jb->ja', frames.R, skeleton.axes))
        _slope_jacobian_kernel(points, np.ascontiguousarray(joints, dtype=np.int64),
                               rows.astype(np.int64), slopes, axes_world,
                               np.ascontiguousarray(frames.t, dtype=np.float64),
                               np.ascontiguousarray(body.chain_mask(), dtype=np.bool_),
                               np.ascontiguousarray(skeleton.revolute, dtype=np.bool_),
                               count, jac_pose)
        jac_shape = None
        if want_shape:                      # ∂r/∂θ = ∂r/∂X · ∂X/∂θ on the sloped rows
            jac_shape = np.zeros((count * views, body.n_shape))
            if rows.size:
                moves = attached_shape_jacobian(body, pose, shape)[rows]   # (k, 3, n_shape)
                for v in range(views):
                    jac_shape[v * count + rows] = np.einsum(
                        'ka,kas->ks', slopes[v * count + rows], moves)
        active = np.concatenate([v * count + rows for v in range(views)])
        return TermResiduals(residuals, jac_pose, jac_shape, valid, active=active)
