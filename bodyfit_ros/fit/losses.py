"""Robust losses for the weighted least-squares problem (paper eq. 8–11).

Each loss maps the squared, whitened residual ``s = (r / σ)²`` to ``ρ(s)`` and gives the
derivatives ``ρ′(s)`` and ``ρ″(s)``, the way ``scipy.optimize.least_squares`` defines them.
With ``ρ(s) = s`` (the ``'linear'`` loss) the cost is the paper's ``vᵀ P v`` of eq. 8.
The LM solver uses ``ρ′`` as an iteratively re-weighted least-squares weight, which gives
the exact gradient ``Σ ρ′(s) r ∂r/∂θ``.

Every loss has a soft threshold ``c`` (in units of σ) where it departs from quadratic:
``ρ(s) = c² ρ₁(s / c²)``.
"""

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from bodyfit_ros.errors import InputError

#: Smallest ``s`` (and ``√s · s``) the Huber loss divides by, dimensionless.
HUBER_FLOOR = 1e-300


class LossValue(NamedTuple):
    """ρ and its first two derivatives with respect to ``s``, each shape (m,)."""

    rho: np.ndarray
    drho: np.ndarray
    d2rho: np.ndarray


def _linear(z: np.ndarray) -> LossValue:
    one = np.ones_like(z)
    return LossValue(z.copy(), one, np.zeros_like(z))


def _huber(z: np.ndarray) -> LossValue:
    inside = z <= 1.0
    root = np.sqrt(np.maximum(z, HUBER_FLOOR))
    rho = np.where(inside, z, 2.0 * root - 1.0)
    drho = np.where(inside, 1.0, 1.0 / root)
    d2rho = np.where(inside, 0.0, -0.5 / np.maximum(root * z, HUBER_FLOOR))
    return LossValue(rho, drho, d2rho)


def _soft_l1(z: np.ndarray) -> LossValue:
    t = 1.0 + z
    root = np.sqrt(t)
    return LossValue(2.0 * (root - 1.0), 1.0 / root, -0.5 / (t * root))


def _cauchy(z: np.ndarray) -> LossValue:
    t = 1.0 + z
    return LossValue(np.log1p(z), 1.0 / t, -1.0 / (t * t))


def _geman_mcclure(z: np.ndarray) -> LossValue:
    # ρ(z) = 2 z / (z + 2), which rejects far outliers completely (redescending).
    t = z + 2.0
    return LossValue(2.0 * z / t, 4.0 / (t * t), -8.0 / (t * t * t))


LOSSES: dict[str, Callable[[np.ndarray], LossValue]] = {
    'linear': _linear,
    'huber': _huber,
    'soft_l1': _soft_l1,
    'cauchy': _cauchy,
    'geman_mcclure': _geman_mcclure,
}


def evaluate_loss(name: str, s: np.ndarray, scale: float = 1.0) -> LossValue:
    """Evaluate a robust loss on squared whitened residuals.

    Parameters
    ----------
    name : str
        One of :data:`LOSSES`.
    s : ndarray, shape (m,)
        Squared residuals divided by their a priori variance, ``(r / σ)²``.
    scale : float
        Soft threshold ``c`` in units of σ (``> 0``).

    Returns
    -------
    LossValue
        ``ρ(s) = c² ρ₁(s / c²)`` and its derivatives with respect to ``s``.
    """
    try:
        loss = LOSSES[name]
    except KeyError:
        raise InputError(f'unknown loss {name!r}; known: {", ".join(LOSSES)}') from None
    if not scale > 0:
        raise InputError(f'loss scale must be > 0, got {scale}')
    c2 = float(scale) ** 2
    value = loss(np.asarray(s, dtype=float) / c2)
    return LossValue(value.rho * c2, value.drho, value.d2rho / c2)
