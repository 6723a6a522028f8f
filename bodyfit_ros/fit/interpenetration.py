"""Body parts must not pass through each other (a prior beyond the paper).

Stereo points and silhouettes say where skin is, not which part it belongs to: a forearm
folded back into its upper arm, or an arm sunk into the torso, explains the same data
as the right pose. This prior penalises the centre ``c_i`` of a metaball lying inside
the skin ellipsoid of a metaball ``j`` of another part::

    a = A_j (c_i − c_j),   A_j = diag(1 / (s l)_j) R_jᵀ   (eq. 5's normalised offset)
    r = ρ_j · max(0, κ − |a|)                              ρ_j = the smallest radius of j

with the reach ``κ`` > 1, so that two limbs lying side by side through each other's skin
(centres apart, skins overlapping) count, not only a centre sunk inside an ellipsoid.

Pairs that already overlap in the rest pose (neighbours at a joint) are left out. With
``J_i``, ``J_j`` the Jacobians of the two centres and ``w_k`` the world axis of a revolute
joint ``k`` that moves ``j`` (its frame turns with it)::

    ∂a/∂θ_k = A_j (J_i,k − J_j,k − [k moves j] w_k × (c_i − c_j))
    ∂r/∂θ_k = −ρ_j (a / |a|) · ∂a/∂θ_k

The shape moves both centres and scales j's radii, hence ``A_j`` and ``ρ_j``
(:func:`_shape_jacobian`).
"""

from dataclasses import dataclass

import numpy as np

from bodyfit_ros.compiled import kernel
from bodyfit_ros.fit.inside import part_joints
from bodyfit_ros.fit.kernel_types import (
    I8,
    IN_B1,
    IN_B2,
    IN_F2,
    IN_F3,
    IN_I1,
    IN_I2,
    OUT_F1,
    OUT_F2,
    OUT_I1,
)
from bodyfit_ros.fit.observations import TermDefaults, TermResiduals

#: Reach κ of the penalty, in units of the ellipsoid's radii.
REACH = 1.5
#: Pairs closer than this (in units of the ellipsoid) in the rest pose are neighbours.
REST_CLEARANCE = 1.8
#: Relative margin of the distance cull of :func:`_penetration_kernel`, far above the
#: rounding of the distances (~1e-15), dimensionless.
CULL_MARGIN = 1.01
#: Smallest |a| the direction ``a / |a|`` of the Jacobian divides by (units of the radii).
MIN_LENGTH = 1e-9


@dataclass(frozen=True)
class Interpenetration(TermDefaults):
    """The no-interpenetration prior over metaball pairs of different parts.

    Attributes
    ----------
    pairs : ndarray of int, shape (P, 2)
        ``(i, j)``: metaball i's centre must stay out of metaball j's ellipsoid.
    sigma : float
        A priori standard deviation of the penetration depth, metres.
    """

    pairs: np.ndarray
    sigma: float = 0.01
    loss: str = 'linear'
    loss_scale: float = 1.0
    name: str = 'interpenetration'

    @classmethod
    def for_body(cls, body, sigma: float = 0.01) -> 'Interpenetration':
        """All pairs of metaballs of different parts that are apart in the rest pose."""
        ell = body.metaball_ellipsoids(body.rest_pose(), body.default_shape())
        norm = _normalised_offsets(ell)                            # (M, M, 3)
        distance = np.linalg.norm(norm, axis=2)
        other = ell.part[:, None] != ell.part[None, :]
        i, j = np.nonzero(other & (distance > REST_CLEARANCE))
        return cls(np.column_stack([i, j]), sigma)

    def evaluate(self, body, pose, shape, want_shape: bool) -> TermResiduals:
        """Penetration depths (metres) of the pairs, with pose Jacobians."""
        ell = body.metaball_ellipsoids(pose, shape)
        count = len(self.pairs)
        frames = body.joint_frames(pose, shape)
        skeleton = body.skeleton
        axes_world = np.ascontiguousarray(np.einsum('jab,jb->ja', frames.R, skeleton.axes))
        residuals = np.empty(count)
        jac_pose = np.zeros((count, body.n_dof))
        rows = np.empty(count, dtype=np.int64)
        inside = _penetration_kernel(
            np.ascontiguousarray(self.pairs, dtype=np.int64),
            np.ascontiguousarray(ell.centres, dtype=np.float64),
            np.ascontiguousarray(ell.rotations, dtype=np.float64),
            np.ascontiguousarray(ell.radii, dtype=np.float64),
            np.ascontiguousarray(part_joints(body)[ell.part], dtype=np.int64),
            axes_world, np.ascontiguousarray(frames.t, dtype=np.float64),
            np.ascontiguousarray(body.chain_mask(), dtype=np.bool_),
            np.ascontiguousarray(skeleton.revolute, dtype=np.bool_),
            residuals, jac_pose, rows)
        jac_shape = None
        if want_shape:
            jac_shape = np.zeros((count, body.n_shape))
            active = rows[:inside]
            jac_shape[active] = _shape_jacobian(body, pose, shape, ell, self.pairs[active])
        return TermResiduals(residuals, jac_pose, jac_shape, np.ones(count, bool),
                             active=rows[:inside])


def _shape_jacobian(body, pose, shape, ell, pairs: np.ndarray) -> np.ndarray:
    """``∂r/∂shape`` of pairs inside (``|a| < κ``), shape (P, n_shape) (module doc).

    The shape moves both centres (:meth:`BodyModel.attached_shape_jacobian`) and scales
    j's radii ``r_j = k l_j ∘ s_b`` (``k l`` the iso-T radius at unit shape), hence ``A_j``
    and ``ρ_j``::

        ∂a/∂θ = A_j (∂c_i/∂θ − ∂c_j/∂θ) − a ∘ (∂r_j/∂θ) / r_j
        ∂r/∂θ = (κ − |a|) ∂ρ_j/∂θ − ρ_j (a / |a|) · ∂a/∂θ
    """
    layout = body.layout
    if not len(pairs):
        return np.zeros((0, body.n_shape))
    B = layout.n_parts
    balls = np.unique(pairs)
    moves = np.zeros((len(ell.centres), 3, body.n_shape))
    moves[balls] = body.attached_shape_jacobian(pose, shape, part_joints(body)[ell.part[balls]],
                                                ell.part[balls], layout.ball_centres[balls])
    i, j = pairs[:, 0], pairs[:, 1]
    R, radii = ell.rotations[j], ell.radii[j]                               # (P, 3, 3), (P, 3)
    a = np.einsum('pba,pb->pa', R, ell.centres[i] - ell.centres[j]) / radii
    length = np.linalg.norm(a, axis=1)
    unit_radii = layout.ball_radii[j] * np.sqrt(-0.5 * np.log(body.threshold))
    part = ell.part[j]
    d_radii = np.zeros((len(pairs), 3, body.n_shape))                       # ∂r_j/∂θ
    rows = np.arange(len(pairs))
    d_radii[rows, :, part] = unit_radii * layout.across[part]
    d_radii[rows, :, B + part] = unit_radii * layout.along[part]
    d_a = (np.einsum('pba,pbs->pas', R, moves[i] - moves[j])
           - a[:, :, None] * d_radii) / radii[:, :, None]
    smallest = np.argmin(radii, axis=1)
    rho = radii[rows, smallest]
    d_rho = d_radii[rows, smallest]                                         # (P, n_shape)
    direction = a / np.maximum(length, MIN_LENGTH)[:, None]
    return ((REACH - length)[:, None] * d_rho
            - rho[:, None] * np.einsum('pa,pas->ps', direction, d_a))


@kernel(I8(IN_I2, IN_F2, IN_F3, IN_F2, IN_I1, IN_F2, IN_F2, IN_B2, IN_B1, OUT_F1, OUT_F2,
           OUT_I1))
def _penetration_kernel(pairs, centres, rotations, radii, joints, axes_world, origins, chain,
                        revolute, residuals, jac_pose, rows):
    """Penetration depth of every pair and the pose Jacobian of those inside (module doc).

    Parameters
    ----------
    pairs : (P, 2) metaball indices ``(i, j)``.
    centres, rotations, radii : (M, 3), (M, 3, 3), (M, 3): the metaball ellipsoids (world
        centres and axes, metres; radii where one metaball reaches T, metres).
    joints : (M,) the joint (DoF) every metaball moves with.
    axes_world, origins : (n, 3) world axis and origin of every joint (DoF).
    chain : (n, n) ``chain[j, a]``: DoF a moves joint j's frame. revolute : (n,).
    residuals : out (P,), metres; 0 for the pairs not inside.
    jac_pose : out (P, n), zeros on entry; filled on the rows of pairs inside.
    rows : out (P,), the pairs inside in ascending order, up to the returned count.
    """
    inside = 0
    for p in range(pairs.shape[0]):
        i, j = pairs[p, 0], pairs[p, 1]
        residuals[p] = 0.0
        dx = centres[i, 0] - centres[j, 0]
        dy = centres[i, 1] - centres[j, 1]
        dz = centres[i, 2] - centres[j, 2]
        # |a| ≥ |c_i − c_j| / r_max,j: a pair further apart than κ r_max,j is not inside.
        r_max = max(radii[j, 0], max(radii[j, 1], radii[j, 2]))
        if dx * dx + dy * dy + dz * dz >= (CULL_MARGIN * REACH * r_max) ** 2:
            continue
        R = rotations[j]
        a0 = (R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz) * (1.0 / radii[j, 0])
        a1 = (R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz) * (1.0 / radii[j, 1])
        a2 = (R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz) * (1.0 / radii[j, 2])
        length = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if not length < REACH:
            continue
        rho = min(radii[j, 0], min(radii[j, 1], radii[j, 2]))
        residuals[p] = rho * (REACH - length)
        rows[inside] = p
        inside += 1
        norm = max(length, MIN_LENGTH)
        n0, n1, n2 = a0 / norm, a1 / norm, a2 / norm
        moves_i, moves_j = chain[joints[i]], chain[joints[j]]
        for dof in range(axes_world.shape[0]):
            if not (moves_i[dof] or moves_j[dof]):
                continue
            wx, wy, wz = axes_world[dof, 0], axes_world[dof, 1], axes_world[dof, 2]
            # ∂c_i/∂θ − ∂c_j/∂θ − [dof moves j] w × (c_i − c_j)   (module doc)
            rx = ry = rz = 0.0
            if revolute[dof]:
                if moves_i[dof]:
                    lx = centres[i, 0] - origins[dof, 0]
                    ly = centres[i, 1] - origins[dof, 1]
                    lz = centres[i, 2] - origins[dof, 2]
                    rx += wy * lz - wz * ly
                    ry += wz * lx - wx * lz
                    rz += wx * ly - wy * lx
                if moves_j[dof]:
                    lx = centres[j, 0] - origins[dof, 0]
                    ly = centres[j, 1] - origins[dof, 1]
                    lz = centres[j, 2] - origins[dof, 2]
                    rx -= wy * lz - wz * ly
                    ry -= wz * lx - wx * lz
                    rz -= wx * ly - wy * lx
                    rx -= wy * dz - wz * dy
                    ry -= wz * dx - wx * dz
                    rz -= wx * dy - wy * dx
            else:
                if moves_i[dof]:
                    rx, ry, rz = rx + wx, ry + wy, rz + wz
                if moves_j[dof]:
                    rx, ry, rz = rx - wx, ry - wy, rz - wz
            da0 = (R[0, 0] * rx + R[1, 0] * ry + R[2, 0] * rz) * (1.0 / radii[j, 0])
            da1 = (R[0, 1] * rx + R[1, 1] * ry + R[2, 1] * rz) * (1.0 / radii[j, 1])
            da2 = (R[0, 2] * rx + R[1, 2] * ry + R[2, 2] * rz) * (1.0 / radii[j, 2])
            jac_pose[p, dof] = -rho * (n0 * da0 + n1 * da1 + n2 * da2)
    return inside


def _normalised_offsets(ell) -> np.ndarray:
    """``A_j (c_i − c_j)`` for every pair, shape (M, M, 3)."""
    delta = ell.centres[:, None, :] - ell.centres[None, :, :]
    return np.einsum('jba,ijb->ija', ell.rotations, delta) / ell.radii[None, :, :]
