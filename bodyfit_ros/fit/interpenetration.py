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

from bodyfit_ros.fit.inside import cross, part_joints, point_jacobian
from bodyfit_ros.fit.observations import TermDefaults, TermResiduals

#: Reach κ of the penalty, in units of the ellipsoid's radii.
REACH = 1.5
#: Pairs closer than this (in units of the ellipsoid) in the rest pose are neighbours.
REST_CLEARANCE = 1.8
#: Relative margin of the distance cull in :meth:`Interpenetration.evaluate`, far above
#: the rounding of the distances (~1e-15).
_CULL_MARGIN = 1.01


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
        near = np.flatnonzero((apart < reach).reshape(-1)[self._flat_pairs(len(centres))])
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

    def _flat_pairs(self, balls: int) -> np.ndarray:
        """``i · M + j`` of every pair (index into an (M, M) array), made once."""
        cached = self._cache.get('flat_pairs')
        # Keyed by the pairs array itself too: copies made by ``replace`` share the cache.
        if cached is None or cached[0] is not self.pairs or cached[1] != balls:
            cached = (self.pairs, balls, self.pairs[:, 0] * balls + self.pairs[:, 1])
            self._cache['flat_pairs'] = cached
        return cached[2]


def _normalised_offsets(ell) -> np.ndarray:
    """``A_j (c_i − c_j)`` for every pair, shape (M, M, 3)."""
    delta = ell.centres[:, None, :] - ell.centres[None, :, :]
    return np.einsum('jba,ijb->ija', ell.rotations, delta) / ell.radii[None, :, :]
