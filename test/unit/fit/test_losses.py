import numpy as np
import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.losses import LOSSES, evaluate_loss


@pytest.mark.parametrize('name', sorted(LOSSES))
@pytest.mark.parametrize('scale', [0.5, 1.0, 3.0])
def test_loss_derivatives_match_central_differences(name, scale):
    s = np.array([0.01, 0.2, 0.9, 1.7, 4.0, 30.0, 400.0]) * scale ** 2
    h = 1e-6 * np.maximum(s, 1.0)
    value = evaluate_loss(name, s, scale)
    plus, minus = evaluate_loss(name, s + h, scale), evaluate_loss(name, s - h, scale)
    np.testing.assert_allclose(value.drho, (plus.rho - minus.rho) / (2 * h), rtol=1e-5)
    np.testing.assert_allclose(value.d2rho, (plus.drho - minus.drho) / (2 * h),
                               rtol=1e-4, atol=1e-12)


@pytest.mark.parametrize('name', sorted(LOSSES))
def test_losses_are_quadratic_near_zero(name):
    s = np.array([1e-6, 1e-5])
    value = evaluate_loss(name, s, 2.0)
    np.testing.assert_allclose(value.rho, s, rtol=1e-4)
    np.testing.assert_allclose(value.drho, 1.0, rtol=1e-4)


def test_robust_losses_grow_slower_than_quadratic():
    s = np.array([100.0])
    assert evaluate_loss('linear', s).rho[0] == pytest.approx(100.0)
    for name in ('huber', 'soft_l1', 'cauchy', 'geman_mcclure'):
        assert evaluate_loss(name, s).rho[0] < 25.0


def test_unknown_loss_and_bad_scale_are_rejected():
    with pytest.raises(InputError, match='unknown loss'):
        evaluate_loss('tukey_typo', np.ones(2))
    with pytest.raises(InputError, match='scale'):
        evaluate_loss('huber', np.ones(2), scale=0.0)
