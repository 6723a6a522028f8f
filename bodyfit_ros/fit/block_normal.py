"""The batch problem's normal matrix: per-frame pose blocks, neighbour coupling, shared shape.

The batch refinement (:mod:`bodyfit_ros.fit.refine`) has one pose block of ``n`` DoF per
frame and ``m`` shape coefficients shared by all frames (paper eq. 1). Its Gauss–Newton
normal matrix (eq. 11's normal equations) has the arrow shape::

        ┌ D₀  E₀ᵀ            B₀ ┐
        │ E₀  D₁  E₁ᵀ        B₁ │       D_f : (n, n)  frame f's pose block
    H = │     E₁  D₂  ⋱      B₂ │       E_f : (n, n)  coupling of frames f and f+1
        │         ⋱   ⋱      ⋮  │                     (the temporal-smoothness prior)
        └ B₀ᵀ B₁ᵀ B₂ᵀ  …     C  ┘       B_f : (n, m)  frame f's pose–shape block
                                        C   : (m, m)  the shape block

The observations of a frame touch only its own pose and the shape; the smoothness prior
couples neighbouring poses, so the pose part ``T`` (the D and E blocks) is block
tridiagonal. :meth:`ArrowNormalMatrix.solve` eliminates the poses by the Schur complement
and handles the coupling *inside* that elimination: ``T`` is factored by a block Cholesky
``T = L Lᵀ`` with L block lower-bidiagonal (``O(F n³)``), which gives ``T⁻¹ B`` and
``T⁻¹ r_pose`` in one forward and one backward sweep; the reduced ``(m, m)`` system
``S = C − Bᵀ T⁻¹ B`` is then solved densely and the poses back-substituted. Nothing of size
``(F n)²`` is formed. (The alternative, a block-diagonal Schur elimination with the coupling
moved into the reduced system, would make that system ``F n`` wide.)

The object meets :class:`bodyfit_ros.fit.lm.NormalMatrix`, so the bounded LM solver of
:mod:`bodyfit_ros.fit.lm` uses it unchanged.
"""

import numpy as np
import scipy.linalg

from bodyfit_ros.errors import InputError


class ArrowNormalMatrix:
    """A symmetric normal matrix with block-tridiagonal pose part and dense shape border.

    Parameters
    ----------
    pose_blocks : ndarray, shape (F, n, n)
        ``D_f``, symmetric positive semi-definite.
    coupling : ndarray, shape (F - 1, n, n)
        ``E_f``, the block in rows of frame f+1 and columns of frame f.
    border : ndarray, shape (F, n, m)
        ``B_f``, rows of frame f's pose, columns of the shape.
    corner : ndarray, shape (m, m)
        ``C``.

    Notes
    -----
    The unknowns are ordered ``[pose_0, …, pose_{F-1}, shape]``
    (:class:`bodyfit_ros.fit.refine.BatchLayout`).
    """

    def __init__(self, pose_blocks, coupling, border, corner):
        self.pose_blocks = np.asarray(pose_blocks, dtype=float)
        self.coupling = np.asarray(coupling, dtype=float)
        self.border = np.asarray(border, dtype=float)
        self.corner = np.asarray(corner, dtype=float)
        F, n, n2 = self.pose_blocks.shape
        m = self.corner.shape[0]
        if n != n2 or self.coupling.shape != (max(F - 1, 0), n, n) \
                or self.border.shape != (F, n, m) or self.corner.shape != (m, m):
            raise InputError(f'inconsistent block shapes: pose {self.pose_blocks.shape}, '
                             f'coupling {self.coupling.shape}, border {self.border.shape}, '
                             f'corner {self.corner.shape}')
        self.n_frames, self.n_pose, self.n_shape = F, n, m

    @property
    def size(self) -> int:
        """Number of unknowns ``F n + m``."""
        return self.n_frames * self.n_pose + self.n_shape

    # -- what the LM solver asks for -------------------------------------------------------
    def diagonal(self) -> np.ndarray:
        """The diagonal of ``H``, shape (F n + m,)."""
        return np.concatenate([np.einsum('fii->fi', self.pose_blocks).reshape(-1),
                               np.diagonal(self.corner)])

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``H x`` for ``x`` of shape (F n + m,)."""
        F, n = self.n_frames, self.n_pose
        poses, shape = np.asarray(x[:F * n]).reshape(F, n), np.asarray(x[F * n:])
        out_pose = np.einsum('fij,fj->fi', self.pose_blocks, poses) + self.border @ shape
        if F > 1:
            out_pose[1:] += np.einsum('fij,fj->fi', self.coupling, poses[:-1])
            out_pose[:-1] += np.einsum('fji,fj->fi', self.coupling, poses[1:])
        out_shape = np.einsum('fim,fi->m', self.border, poses) + self.corner @ shape
        return np.concatenate([out_pose.reshape(-1), out_shape])

    def quadratic(self, x: np.ndarray) -> float:
        """``xᵀ H x`` (the LM gain ratio's predicted decrease)."""
        return float(np.asarray(x) @ self.matvec(x))

    def solve(self, added_diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Solve ``(H + diag(added_diagonal)) x = rhs`` by the Schur complement.

        Parameters
        ----------
        added_diagonal : ndarray, shape (F n + m,)
            LM damping (and the solver's pinning of variables at their bounds), ≥ 0.
        rhs : ndarray, shape (F n + m,)

        Returns
        -------
        ndarray, shape (F n + m,)
            Falls back to a dense least-squares solve if a block is not positive
            definite (a damping of zero on an unobserved DoF).
        """
        F, n, m = self.n_frames, self.n_pose, self.n_shape
        added = np.asarray(added_diagonal, dtype=float)
        rhs = np.asarray(rhs, dtype=float)
        blocks = self.pose_blocks.copy()
        blocks[:, np.arange(n), np.arange(n)] += added[:F * n].reshape(F, n)
        corner = self.corner + np.diag(added[F * n:])
        try:
            factor = _block_tridiagonal_cholesky(blocks, self.coupling)
            # T⁻¹ [B | r_pose] in one pair of sweeps.
            columns = np.concatenate([self.border, rhs[:F * n].reshape(F, n, 1)], axis=2)
            solved = _block_tridiagonal_solve(factor, columns)
            t_inv_border, t_inv_rhs = solved[:, :, :m], solved[:, :, m]
            reduced = corner - np.einsum('fim,fik->mk', self.border, t_inv_border)
            reduced_rhs = rhs[F * n:] - np.einsum('fim,fi->m', self.border, t_inv_rhs)
            shape_step = scipy.linalg.solve(reduced, reduced_rhs, assume_a='pos',
                                            check_finite=False) if m else np.zeros(0)
        except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
            dense = self.to_dense() + np.diag(added)
            return np.linalg.lstsq(dense, rhs, rcond=None)[0]
        pose_step = t_inv_rhs - t_inv_border @ shape_step
        return np.concatenate([pose_step.reshape(-1), shape_step])

    def to_dense(self) -> np.ndarray:
        """``H`` as a dense array, shape (F n + m, F n + m) (for tests and small cases)."""
        F, n = self.n_frames, self.n_pose
        out = np.zeros((self.size, self.size))
        for f in range(F):
            rows = slice(f * n, (f + 1) * n)
            out[rows, rows] = self.pose_blocks[f]
            out[rows, F * n:] = self.border[f]
            out[F * n:, rows] = self.border[f].T
            if f + 1 < F:
                below = slice((f + 1) * n, (f + 2) * n)
                out[below, rows] = self.coupling[f]
                out[rows, below] = self.coupling[f].T
        out[F * n:, F * n:] = self.corner
        return out


def _block_tridiagonal_cholesky(blocks: np.ndarray, coupling: np.ndarray):
    """``T = L Lᵀ`` with ``L`` block lower-bidiagonal: diagonal ``G_f``, below ``M_f``.

    ``G_0 G_0ᵀ = D_0``; ``M_f = E_{f-1} G_{f-1}⁻ᵀ``, ``G_f G_fᵀ = D_f − M_f M_fᵀ``.

    Returns
    -------
    (G, M) : ndarray, shapes (F, n, n) and (F - 1, n, n)
        Raises ``LinAlgError`` when a block is not positive definite.
    """
    F = len(blocks)
    G = np.empty_like(blocks)
    M = np.empty_like(coupling)
    G[0] = np.linalg.cholesky(blocks[0])
    for f in range(1, F):
        # M G_{f-1}ᵀ = E  ⇔  G_{f-1} Mᵀ = Eᵀ
        M[f - 1] = scipy.linalg.solve_triangular(G[f - 1], coupling[f - 1].T, lower=True,
                                                 check_finite=False).T
        G[f] = np.linalg.cholesky(blocks[f] - M[f - 1] @ M[f - 1].T)
    return G, M


def _block_tridiagonal_solve(factor, rhs: np.ndarray) -> np.ndarray:
    """Solve ``L Lᵀ X = R`` for ``R`` of shape (F, n, k) (forward, then backward sweep)."""
    G, M = factor
    F = len(G)
    y = np.empty_like(rhs)
    y[0] = scipy.linalg.solve_triangular(G[0], rhs[0], lower=True, check_finite=False)
    for f in range(1, F):
        y[f] = scipy.linalg.solve_triangular(G[f], rhs[f] - M[f - 1] @ y[f - 1], lower=True,
                                             check_finite=False)
    x = np.empty_like(rhs)
    x[-1] = scipy.linalg.solve_triangular(G[-1], y[-1], lower=True, trans='T',
                                          check_finite=False)
    for f in range(F - 2, -1, -1):
        x[f] = scipy.linalg.solve_triangular(G[f], y[f] - M[f].T @ x[f + 1], lower=True,
                                             trans='T', check_finite=False)
    return x
