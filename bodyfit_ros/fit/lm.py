"""A bounded, damped Gauss–Newton (Levenberg–Marquardt) solver (paper §2.1).

The problem supplies a *linearisation* at a state θ: the cost ``½ Σ ρ`` (eq. 11 with a
robust ρ), its gradient ``g = Jᵀ P r`` and the Gauss–Newton normal matrix ``H = Jᵀ P J``.
Each iteration solves the damped normal equations (Marquardt's scaling)::

    (H + λ diag(H)) δ = −g

projects ``θ + δ`` onto the box of joint limits and shape bounds, and accepts the step when
the cost drops (gain ratio ρ > 0), adapting λ as Nielsen (1999) proposes.

The normal matrix may be a dense array or any :class:`NormalMatrix` (``diagonal()``,
``solve(added_diagonal, rhs)``, ``quadratic(step)``) — which lets the batch refinement
eliminate its per-frame blocks without this solver knowing the structure.
"""

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
import scipy.linalg

from bodyfit_ros.errors import InputError

#: Factor λ first grows by after a rejected step (doubling itself at every further
#: rejection, Nielsen 1999), dimensionless.
DAMPING_GROWTH = 2.0
#: Smallest factor λ shrinks by after an accepted step (Nielsen 1999), dimensionless.
MIN_DAMPING_SHRINK = 1.0 / 3.0
#: Floor of Marquardt's scaling ``diag(H)``, relative to its largest entry.
RELATIVE_SCALE_FLOOR = 1e-9
#: Floor of that largest entry (an all-zero ``H``), in the units of ``H``.
ABSOLUTE_SCALE_FLOOR = 1e-12
#: Damping of the unknowns pinned at a bound, relative to their scaling (no step).
PINNED_DAMPING = 1e12
#: Smallest cost a relative decrease is taken of (a zero cost), dimensionless.
COST_FLOOR = 1e-300


def damping_shrink(gain: float) -> float:
    """Nielsen's damping factor after an accepted step, ``max(1/3, 1 - (2 gain - 1)^3)``.

    Parameters
    ----------
    gain : float
        Actual over predicted cost reduction of the step.

    Returns
    -------
    float
        The factor (at least :data:`MIN_DAMPING_SHRINK`). A gain of 1 or more always gives
        the minimum, so the gain is capped at 1 first: a huge gain (a tiny predicted
        reduction against a large actual one, e.g. with points at 1e30 m) would overflow
        the Python float cube (``OverflowError``) instead.
    """
    return max(MIN_DAMPING_SHRINK, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3)


class NormalMatrix(Protocol):
    """What the solver needs of ``H``: its diagonal and a damped solve."""

    def diagonal(self) -> np.ndarray:  # pragma: no cover - protocol
        """Return the diagonal of ``H``, shape (n,)."""

    def solve(self, added_diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Solve ``(H + diag(added_diagonal)) x = rhs``."""  # pragma: no cover

    def quadratic(self, step: np.ndarray) -> float:
        """Return ``δᵀ H δ`` (the model's predicted decrease needs it)."""  # pragma: no cover


class DenseNormalMatrix:
    """A dense, symmetric positive semi-definite ``H`` solved by Cholesky.

    Parameters
    ----------
    matrix : ndarray, shape (n, n)
    """

    def __init__(self, matrix: np.ndarray):
        self.matrix = np.asarray(matrix, dtype=float)

    def diagonal(self) -> np.ndarray:
        """Return the diagonal, shape (n,)."""
        return np.diagonal(self.matrix).copy()

    def solve(self, added_diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Solve ``(H + diag(added_diagonal)) x = rhs`` (least squares if singular)."""
        a = self.matrix.copy()
        a[np.diag_indices_from(a)] += added_diagonal
        try:
            return scipy.linalg.cho_solve(scipy.linalg.cho_factor(a, check_finite=False),
                                          rhs, check_finite=False)
        except np.linalg.LinAlgError:
            return np.linalg.lstsq(a, rhs, rcond=None)[0]

    def quadratic(self, step: np.ndarray) -> float:
        """Return ``δᵀ H δ``."""
        return float(step @ self.matrix @ step)


class Linearization(NamedTuple):
    """The problem at one state.

    Attributes
    ----------
    cost : float
        ``½ Σ ρ(s)``, dimensionless (residuals are whitened by their σ, eq. 10).
    gradient : ndarray, shape (n,)
        ``∂cost/∂θ``.
    normal : ndarray, shape (n, n), or NormalMatrix
        Gauss–Newton approximation of ``∂²cost/∂θ²``.
    """

    cost: float
    gradient: np.ndarray
    normal: object


class LMStatus(enum.Enum):
    """Why the solver stopped."""

    GRADIENT = 'gradient below tolerance'
    STEP = 'step below tolerance'
    COST = 'relative cost decrease below tolerance'
    MAX_ITERATIONS = 'maximum number of iterations reached'
    STALLED = 'no step lowers the cost (damping at its maximum)'
    NOT_FINITE = 'cost or gradient is not finite at the starting point'

    @property
    def converged(self) -> bool:
        """True for the statuses that mean a local minimum was reached."""
        return self in (LMStatus.GRADIENT, LMStatus.STEP, LMStatus.COST)


@dataclass(frozen=True)
class LMOptions:
    """Solver settings.

    Attributes
    ----------
    max_iterations : int
        Accepted steps at most.
    initial_damping : float
        λ at the start, relative to ``diag(H)``.
    max_damping : float
        Give up (``STALLED``) when λ grows past this.
    gradient_tol : float
        Stop when the projected gradient's max-norm is below this.
    step_tol : float
        Stop when ``‖δ‖ ≤ step_tol (‖θ‖ + step_tol)``.
    cost_tol : float
        Stop when an accepted step lowers the cost by less than this fraction.
    """

    max_iterations: int = 30
    initial_damping: float = 1e-3
    max_damping: float = 1e10
    gradient_tol: float = 1e-8
    step_tol: float = 1e-8
    cost_tol: float = 1e-6


@dataclass(frozen=True)
class LMResult:
    """The outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Best state found (inside the bounds).
    cost : float
        Its cost.
    initial_cost : float
        The cost at the start.
    iterations : int
        Accepted steps.
    evaluations : int
        Linearisations computed.
    status : LMStatus
        Why it stopped; ``status.value`` is a message.
    """

    x: np.ndarray
    cost: float
    initial_cost: float
    iterations: int
    evaluations: int
    status: LMStatus

    @property
    def success(self) -> bool:
        """True when the solver converged (not when it ran out of iterations)."""
        return self.status.converged

    @property
    def message(self) -> str:
        """A human-readable reason for stopping."""
        return self.status.value


def levenberg_marquardt(linearize: Callable[[np.ndarray], Linearization], x0: np.ndarray,
                        lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                        options: LMOptions = LMOptions(),
                        initial: Linearization | None = None) -> LMResult:
    """Minimise a cost by bounded Levenberg–Marquardt (paper eq. 8–11).

    Parameters
    ----------
    linearize : callable
        ``linearize(x) -> Linearization`` at a state ``x`` of shape (n,).
    x0 : ndarray, shape (n,)
        Start; it is clipped into the bounds.
    lower, upper : ndarray, shape (n,), optional
        Box bounds (joint limits, shape ranges); ``±inf`` for none.
    options : LMOptions
    initial : Linearization, optional
        ``linearize`` at the clipped start, when the caller has it already (it is then not
        computed again; ``evaluations`` counts it all the same).

    Returns
    -------
    LMResult
    """
    x = np.asarray(x0, dtype=float).copy()
    if x.ndim != 1:
        raise InputError(f'x0 must have shape (n,), got {x.shape}')
    n = x.size
    lower = np.full(n, -np.inf) if lower is None else np.asarray(lower, dtype=float)
    upper = np.full(n, np.inf) if upper is None else np.asarray(upper, dtype=float)
    if lower.shape != (n,) or upper.shape != (n,):
        raise InputError(f'bounds must have shape ({n},), got {lower.shape}, {upper.shape}')
    if np.any(lower > upper):
        raise InputError('lower bound above upper bound')
    x = np.clip(x, lower, upper)

    current = linearize(x) if initial is None else initial
    evaluations = 1
    initial_cost = float(current.cost)
    if not (np.isfinite(current.cost) and np.all(np.isfinite(current.gradient))):
        return LMResult(x, float(current.cost), initial_cost, 0, evaluations,
                        LMStatus.NOT_FINITE)

    damping = options.initial_damping
    growth = DAMPING_GROWTH
    iterations = 0
    status = LMStatus.MAX_ITERATIONS
    while iterations < options.max_iterations:
        gradient = current.gradient
        if np.max(np.abs(_projected_gradient(x, gradient, lower, upper)), initial=0.0) \
                < options.gradient_tol:
            status = LMStatus.GRADIENT
            break
        normal = _as_normal_matrix(current.normal)
        diag = normal.diagonal()
        scale = np.maximum(diag, RELATIVE_SCALE_FLOOR
                           * max(float(np.max(diag, initial=0.0)), ABSOLUTE_SCALE_FLOOR))
        # Variables pinned at a bound by the gradient get no step (an active set expressed
        # as a very stiff damping, so structured normal matrices need no special case).
        pinned = ((x <= lower) & (gradient > 0)) | ((x >= upper) & (gradient < 0))
        accepted = False
        while damping <= options.max_damping:
            added = damping * scale
            added[pinned] = PINNED_DAMPING * scale[pinned]
            step = normal.solve(added, -gradient)
            candidate = np.clip(x + step, lower, upper)
            step = candidate - x
            if np.linalg.norm(step) <= options.step_tol * (np.linalg.norm(x) + options.step_tol):
                status = LMStatus.STEP
                break
            trial = linearize(candidate)
            evaluations += 1
            predicted = -(gradient @ step) - 0.5 * normal.quadratic(step)
            actual = current.cost - trial.cost
            if np.isfinite(trial.cost) and actual > 0:
                gain = actual / predicted if predicted > 0 else 1.0
                damping *= damping_shrink(gain)
                growth = DAMPING_GROWTH
                relative = actual / max(current.cost, COST_FLOOR)
                x, current = candidate, trial
                iterations += 1
                accepted = True
                if relative < options.cost_tol:
                    status = LMStatus.COST
                break
            damping *= growth
            growth *= 2.0                   # the growth itself doubles (Nielsen)
        if status in (LMStatus.STEP, LMStatus.COST):
            break
        if not accepted:
            status = LMStatus.STALLED
            break
    return LMResult(x, float(current.cost), initial_cost, iterations, evaluations, status)


def _as_normal_matrix(normal) -> NormalMatrix:
    return DenseNormalMatrix(normal) if isinstance(normal, np.ndarray) else normal


def _projected_gradient(x, gradient, lower, upper) -> np.ndarray:
    """Gradient with the components that push against an active bound removed."""
    g = gradient.copy()
    g[(x <= lower) & (g > 0)] = 0.0
    g[(x >= upper) & (g < 0)] = 0.0
    return g
