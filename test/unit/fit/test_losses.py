import numpy as np
import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.losses import (
    LOSS_CODES,
    LOSSES,
    check_loss,
    evaluate_loss,
    loss_code,
    numpy_sum,
    robust_cost,
)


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


@pytest.mark.parametrize('count', [0, 1, 7, 8, 9, 127, 128, 129, 1000, 4001, 8192, 8193,
                                   20000])
def test_numpy_sum_adds_as_numpy_does(count):
    rng = np.random.default_rng(count)
    values = rng.normal(size=count) * np.exp(rng.normal(0.0, 5.0, count))
    assert numpy_sum(values) == np.sum(values)


@pytest.mark.parametrize('name', sorted(LOSSES))
@pytest.mark.parametrize('scale', [0.7, 2.0])
def test_compiled_robust_cost_is_the_loss_of_the_whitened_residuals(name, scale):
    rng = np.random.default_rng(3)
    residuals = rng.normal(0.0, 0.05, 5000) * np.exp(rng.normal(0.0, 2.0, 5000))
    valid = rng.random(5000) > 0.2
    sigma = 0.015
    z, weight, rho = np.empty(5000), np.empty(5000), np.empty(5000)
    cost = robust_cost(residuals, valid, sigma, loss_code(name), scale, z, weight, rho)
    # The numpy expressions the fit used before (FitProblem._part): the same numbers.
    want_z = residuals / sigma
    value = evaluate_loss(name, want_z * want_z, scale)
    np.testing.assert_array_equal(z, want_z)
    np.testing.assert_array_equal(weight, np.where(valid, value.drho, 0.0))
    np.testing.assert_array_equal(rho, np.where(valid, value.rho, 0.0))
    assert cost == 0.5 * float(np.sum(np.where(valid, value.rho, 0.0)))


def test_every_loss_has_a_compiled_code():
    assert sorted(LOSS_CODES.values()) == list(range(len(LOSSES)))
    assert [loss_code(name) for name in LOSSES] == list(range(len(LOSSES)))
    with pytest.raises(InputError, match='unknown loss'):
        loss_code('tukey_typo')


def test_check_loss_names_the_losses_and_wants_a_positive_scale():
    assert check_loss('cauchy', 2.0) == LOSS_CODES['cauchy']
    with pytest.raises(InputError, match='unknown loss'):
        check_loss('tukey_typo', 1.0)
    with pytest.raises(InputError, match='loss scale must be > 0'):
        check_loss('huber', 0.0)
