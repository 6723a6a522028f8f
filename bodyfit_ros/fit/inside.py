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
chain (eq. 13; for a point that moves with the model, no sign change).
"""

import weakref
from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.observations import TermDefaults, TermResiduals
from bodyfit_ros.vision.camera import Rays

#: Fraction of a metaball's radius where its four "across" points sit.
ACROSS_FRACTION = 0.6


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
    """

    P: np.ndarray
    outside_distance: np.ndarray
    mask: np.ndarray

    @classmethod
    def from_mask(cls, P, mask_rectified) -> 'SilhouetteView':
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
        return cls(P, distance, mask != 0)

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
    in_front = np.all(h[..., 2] > 1e-3, axis=1)
    uv = h[..., :2] / np.where(h[..., 2:] > 1e-3, h[..., 2:], 1.0)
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
