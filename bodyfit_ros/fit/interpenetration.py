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
"""

from dataclasses import dataclass, field

import numpy as np

from bodyfit_ros.fit.inside import cross, point_jacobian
from bodyfit_ros.fit.observations import TermResiduals

#: Reach κ of the penalty, in units of the ellipsoid's radii.
REACH = 1.5
#: Pairs closer than this (in units of the ellipsoid) in the rest pose are neighbours.
REST_CLEARANCE = 1.8


def _part_joints(body) -> np.ndarray:
    return np.array([body.skeleton.index(part.joint) for part in body.parts])


@dataclass(frozen=True)
class Interpenetration:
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
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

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
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        inv_radii = 1.0 / ell.radii
        delta = ell.centres[i] - ell.centres[j]                                  # (P, 3)
        # A_j c for every metaball j and centre c, then a = A_j c_i − A_j c_j per pair.
        A = ell.rotations.transpose(0, 2, 1) * inv_radii[:, :, None]            # (M, 3, 3)
        mapped = np.matmul(ell.centres, A.transpose(0, 2, 1))                   # (M, M, 3)
        a = mapped[j, i] - mapped[j, j]                                          # (P, 3)
        length = np.sqrt(np.einsum('pi,pi->p', a, a))
        inside = length < REACH
        rho = ell.radii.min(axis=1)[j]
        residuals = np.where(inside, rho * (REACH - length), 0.0)
        n_dof = body.n_dof
        jac_pose = np.zeros((len(self.pairs), n_dof))
        rows = np.flatnonzero(inside)
        if rows.size:
            ii, jj = i[rows], j[rows]
            # Centre Jacobians of the metaballs involved only (few pairs are inside).
            balls, index = np.unique(np.concatenate([ii, jj]), return_inverse=True)
            joints = _part_joints(body)[ell.part[balls]]
            jac_c = point_jacobian(body, pose, shape, ell.centres[balls], joints)  # (U, 3, n)
            frames = body.joint_frames(pose, shape)
            skeleton = body.skeleton
            axes = np.einsum('jab,jb->ja', frames.R, skeleton.axes)               # (n, 3)
            moves = body.chain_mask()[joints]                                      # (U, n)
            revolute = np.asarray(skeleton.revolute)
            ui, uj = index[:rows.size], index[rows.size:]
            rel = jac_c[ui] - jac_c[uj]                                            # (R, 3, n)
            turn = cross(axes[None, :, :], delta[rows][:, None, :])                # (R, n, 3)
            turn *= (moves[uj] & revolute[None, :])[..., None]
            rel -= np.transpose(turn, (0, 2, 1))
            da = np.einsum('rji,rjn->rin', ell.rotations[jj], rel) * inv_radii[jj][..., None]
            unit = a[rows] / np.maximum(length[rows], 1e-9)[:, None]
            jac_pose[rows] = -rho[rows][:, None] * np.einsum('ri,rin->rn', unit, da)
        jac_shape = np.zeros((len(self.pairs), body.n_shape)) if want_shape else None
        return TermResiduals(residuals, jac_pose, jac_shape, np.ones(len(residuals), bool),
                             active=rows)


def _normalised_offsets(ell) -> np.ndarray:
    """``A_j (c_i − c_j)`` for every pair, shape (M, M, 3)."""
    delta = ell.centres[:, None, :] - ell.centres[None, :, :]
    return np.einsum('jba,ijb->ija', ell.rotations, delta) / ell.radii[None, :, :]
