"""The metric distance to the skin from the field's values: compiled loops.

DESIGN.md §6's pseudo-distance ``D = sqrt(G)``, ``G = −½ ln F`` (clamped at
``sqrt(G_MIN)`` deep inside the body), its metric scale ``s = 1 / |∇D|`` with
``|∇D| = |∇F| / (4 F D)``, and the metric residual ``r = s (D − D_T)`` with its
derivative factor ``∂r/∂F = −s / (4 F D)`` (the pose Jacobian is that factor times
``∂F/∂θ``): :mod:`bodyfit_ros.fit.observations` describes what they mean. Here they are
one pass over the points each, element by element the same numbers as the numpy
expressions they replace (the tests keep those as the oracle).
"""

import math

import numpy as np

from bodyfit_ros.compiled import kernel
from bodyfit_ros.fit.kernel_types import F8, IN_F1, IN_F2, OUT_B1, OUT_F1, VOID

#: Smallest G used for D = sqrt(G) (deep inside the body), dimensionless.
G_MIN = 0.01
#: Largest metric scale s = 1/|∇D|, metres (where the field is nearly flat).
MAX_SCALE_M = 1.0
#: Smallest field value the model is taken to reach a point with (dimensionless; below
#: it ``ln F`` and the divisions by F are meaningless).
MIN_FIELD = 1e-300
#: Smallest |∇D| the metric scale divides by, per metre.
MIN_GRAD_D = 1e-12


@kernel(VOID(IN_F1, IN_F2, OUT_F1))
def _scale_kernel(F, grad, scale):  # pragma: no cover  (compiled)
    for i in range(F.size):
        f = F[i]
        reached = f > MIN_FIELD
        D = math.sqrt(max(-0.5 * math.log(f if reached else 1.0), G_MIN))
        norm = math.sqrt(grad[i, 0] * grad[i, 0] + grad[i, 1] * grad[i, 1]
                         + grad[i, 2] * grad[i, 2])
        grad_D = norm / max(4.0 * f * D, MIN_FIELD)
        s = 1.0 / max(grad_D, MIN_GRAD_D) if reached and grad_D > 0 else 0.0
        scale[i] = min(s, MAX_SCALE_M)


@kernel(VOID(IN_F1, IN_F1, F8, OUT_F1, OUT_B1, OUT_F1))
def _residual_kernel(F, scale, D_T, r, valid, factor):  # pragma: no cover  (compiled)
    with_factor = factor.size > 0
    for i in range(F.size):
        f = F[i]
        reached = f > MIN_FIELD
        G = -0.5 * math.log(f if reached else 1.0)
        D = math.sqrt(max(G, G_MIN))
        ok = reached and scale[i] > 0
        valid[i] = ok
        r[i] = scale[i] * (D - D_T) if ok else 0.0
        if with_factor:
            factor[i] = -scale[i] / max(4.0 * f * D, MIN_FIELD) if ok and G >= G_MIN else 0.0


def metric_scale_of_field(F: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """``s = 1 / |∇D|`` (metres per unit of D) from the field and its gradient.

    Parameters
    ----------
    F : ndarray, shape (N,)
        Field values, dimensionless.
    grad : ndarray, shape (N, 3)
        ``∂F/∂x``, 1/m.

    Returns
    -------
    ndarray, shape (N,)
        0 where the field does not reach the point or is flat; at most
        :data:`MAX_SCALE_M`.
    """
    scale = np.empty(len(F))
    _scale_kernel(np.ascontiguousarray(F, dtype=np.float64),
                  np.ascontiguousarray(grad, dtype=np.float64), scale)
    return scale


def metric_residual(F: np.ndarray, scale: np.ndarray, skin_distance: float,
                    with_factor: bool = True):
    """The metric residual ``s (D − D_T)`` of field values, and ``∂r/∂F``.

    Parameters
    ----------
    F : ndarray, shape (N,)
        Field values, dimensionless.
    scale : ndarray, shape (N,)
        The metric scale held, metres.
    skin_distance : float
        ``D_T = sqrt(−½ ln T)``, D on the skin.
    with_factor : bool
        Also ``∂r/∂F``.

    Returns
    -------
    r : ndarray, shape (N,)
        Metres; 0 where not valid.
    valid : ndarray of bool, shape (N,)
        The field reaches the point and the scale is positive.
    factor : ndarray, shape (N,) or None
        ``−s / (4 F D)``, 0 where not valid or where D is clamped (m per unit of F).
    """
    count = len(F)
    r = np.empty(count)
    valid = np.empty(count, dtype=np.bool_)
    factor = np.empty(count if with_factor else 0)
    _residual_kernel(np.ascontiguousarray(F, dtype=np.float64),
                     np.ascontiguousarray(scale, dtype=np.float64), float(skin_distance),
                     r, valid, factor)
    return r, valid, (factor if with_factor else None)
