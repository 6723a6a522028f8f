"""Robust losses for the weighted least-squares problem (paper eq. 8–11).

Each loss maps the squared, whitened residual ``s = (r / σ)²`` to ``ρ(s)`` and gives the
derivatives ``ρ′(s)`` and ``ρ″(s)``, the way ``scipy.optimize.least_squares`` defines them.
With ``ρ(s) = s`` (the ``'linear'`` loss) the cost is the paper's ``vᵀ P v`` of eq. 8.
The LM solver uses ``ρ′`` as an iteratively re-weighted least-squares weight, which gives
the exact gradient ``Σ ρ′(s) r ∂r/∂θ``.

Every loss has a soft threshold ``c`` (in units of σ) where it departs from quadratic:
``ρ(s) = c² ρ₁(s / c²)``.
"""

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from bodyfit_ros.compiled import kernel
from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.kernel_types import F8, I8, IN_B1, IN_F1, OUT_F1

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


#: The compiled kernels' number for every loss of :data:`LOSSES`.
LOSS_CODES: dict[str, int] = {name: code for code, name in enumerate(LOSSES)}


def loss_code(name: str) -> int:
    """The :data:`LOSS_CODES` entry of a loss, or InputError naming the known ones."""
    try:
        return LOSS_CODES[name]
    except KeyError:
        raise InputError(f'unknown loss {name!r}; known: {", ".join(LOSSES)}') from None


def check_loss(name: str, scale: float) -> int:
    """The :data:`LOSS_CODES` entry of a loss, checking its soft threshold (> 0).

    Raises
    ------
    InputError
        An unknown loss (the known ones named) or a scale that is not positive.
    """
    code = loss_code(name)
    if not scale > 0:
        raise InputError(f'loss scale must be > 0, got {scale}')
    return code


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
    check_loss(name, scale)
    loss = LOSSES[name]
    c2 = float(scale) ** 2
    value = loss(np.asarray(s, dtype=float) / c2)
    return LossValue(value.rho * c2, value.drho, value.d2rho / c2)


#: Elements numpy's float64 ``sum`` adds pairwise at most in one block, and adds block
#: sums of in turn (its reduction buffer); :func:`numpy_sum` follows both.
_PAIRWISE_BLOCK = 128
_REDUCE_BUFFER = 8192


@kernel(F8(IN_F1, I8, I8))
def _pairwise_sum(values, start, count):  # pragma: no cover  (compiled)
    """The pairwise summation of numpy of ``values[start:start + count]``."""
    if count < 8:
        total = 0.0
        for i in range(start, start + count):
            total += values[i]
        return total
    if count <= _PAIRWISE_BLOCK:
        r0, r1, r2, r3 = values[start], values[start + 1], values[start + 2], values[start + 3]
        r4, r5, r6, r7 = (values[start + 4], values[start + 5], values[start + 6],
                          values[start + 7])
        i = 8
        whole = count - count % 8
        while i < whole:
            k = start + i
            r0 += values[k]
            r1 += values[k + 1]
            r2 += values[k + 2]
            r3 += values[k + 3]
            r4 += values[k + 4]
            r5 += values[k + 5]
            r6 += values[k + 6]
            r7 += values[k + 7]
            i += 8
        total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < count:
            total += values[start + i]
            i += 1
        return total
    half = count // 2
    half -= half % 8
    return _pairwise_sum(values, start, half) + _pairwise_sum(values, start + half,
                                                              count - half)


@kernel(F8(IN_F1))
def numpy_sum(values):  # pragma: no cover  (compiled)
    """``np.sum`` of a contiguous float64 vector, to the last bit (the same additions)."""
    total = 0.0
    start = 0
    while start < values.size:
        count = min(_REDUCE_BUFFER, values.size - start)
        total += _pairwise_sum(values, start, count)
        start += count
    return total


@kernel(F8(IN_F1, IN_B1, F8, I8, F8, OUT_F1, OUT_F1, OUT_F1))
def robust_cost(residuals, valid, sigma, code, scale, z, weight,
                rho):  # pragma: no cover  (compiled; tested against evaluate_loss)
    """One observation type's whitened residuals, IRLS weights and robust cost (eq. 10–11).

    For every residual: ``z = r / σ`` and, with ``c = scale``, ``ρ(z²) = c² ρ₁(z² / c²)``
    of the loss ``code`` (:data:`LOSS_CODES`) and its ``ρ′``: what
    :func:`evaluate_loss` gives, element by element the same numbers.

    Parameters
    ----------
    residuals : ndarray, shape (m,)
        Raw residuals, in the unit of ``sigma``.
    valid : ndarray of bool, shape (m,)
        Rows the model explains; the others get ``ρ = ρ′ = 0``.
    sigma : float
        A priori standard deviation (eq. 10).
    code : int
        The loss.
    scale : float
        Its soft threshold c, in units of σ (> 0).
    z, weight, rho : ndarray, shape (m,)
        Out: ``r / σ``, ``ρ′`` (0 on invalid rows) and ``ρ`` (0 on invalid rows).

    Returns
    -------
    float
        ``½ Σ ρ``, summed as ``np.sum`` sums.
    """
    c2 = scale * scale
    for i in range(residuals.size):
        zi = residuals[i] / sigma
        z[i] = zi
        u = (zi * zi) / c2
        if code == 0:                                   # linear
            value, slope = u, 1.0
        elif code == 1:                                 # huber
            if u <= 1.0:
                value, slope = u, 1.0
            else:
                root = math.sqrt(max(u, HUBER_FLOOR))
                value, slope = 2.0 * root - 1.0, 1.0 / root
        elif code == 2:                                 # soft_l1
            root = math.sqrt(1.0 + u)
            value, slope = 2.0 * (root - 1.0), 1.0 / root
        elif code == 3:                                 # cauchy
            value, slope = math.log1p(u), 1.0 / (1.0 + u)
        else:                                           # geman_mcclure
            t = u + 2.0
            value, slope = 2.0 * u / t, 4.0 / (t * t)
        if valid[i]:
            rho[i] = value * c2
            weight[i] = slope
        else:
            rho[i] = 0.0
            weight[i] = 0.0
    return 0.5 * numpy_sum(rho)
