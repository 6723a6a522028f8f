import numpy as np
import pytest
import scipy.optimize

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.lm import (
    MIN_DAMPING_SHRINK,
    Linearization,
    LMOptions,
    LMStatus,
    damping_shrink,
    levenberg_marquardt,
)
from bodyfit_ros.fit.losses import evaluate_loss


def least_squares_problem(residuals, loss='linear', scale=1.0):
    """Wrap ``residuals(x) -> (r, J)`` as an IRLS linearisation with a robust loss."""
    def linearize(x):
        r, J = residuals(x)
        value = evaluate_loss(loss, r * r, scale)
        w = value.drho
        return Linearization(0.5 * value.rho.sum(), J.T @ (w * r), (J.T * w) @ J)
    return linearize


def rosenbrock(x):
    r = np.array([10 * (x[1] - x[0] ** 2), 1 - x[0]])
    J = np.array([[-20 * x[0], 10.0], [-1.0, 0.0]])
    return r, J


def test_rosenbrock_reaches_the_known_minimum():
    result = levenberg_marquardt(least_squares_problem(rosenbrock), np.array([-1.2, 1.0]),
                                 options=LMOptions(max_iterations=200))
    assert result.success, result.message
    np.testing.assert_allclose(result.x, [1.0, 1.0], atol=1e-6)
    assert result.cost < 1e-12 < result.initial_cost


def exponential_model(t, y):
    def residuals(x):
        e = np.exp(-x[1] * t)
        return x[0] * e + x[2] - y, np.column_stack([e, -x[0] * t * e, np.ones_like(t)])
    return residuals


def test_agrees_with_scipy_least_squares_on_a_curve_fit():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 4, 60)
    y = 2.5 * np.exp(-1.3 * t) + 0.5 + rng.normal(0, 0.02, t.size)
    residuals = exponential_model(t, y)
    ours = levenberg_marquardt(least_squares_problem(residuals), np.array([1.0, 0.5, 0.0]))
    theirs = scipy.optimize.least_squares(lambda x: residuals(x)[0], [1.0, 0.5, 0.0],
                                          jac=lambda x: residuals(x)[1], method='lm')
    assert ours.success
    np.testing.assert_allclose(ours.x, theirs.x, rtol=1e-5)


def test_robust_loss_ignores_gross_outliers():
    rng = np.random.default_rng(7)
    t = np.linspace(0, 4, 80)
    y = 2.5 * np.exp(-1.3 * t) + 0.5 + rng.normal(0, 0.02, t.size)
    y[::8] += rng.uniform(2, 5, y[::8].size)
    residuals = exponential_model(t, y)
    plain = levenberg_marquardt(least_squares_problem(residuals), np.array([1.0, 0.5, 0.0]))
    robust = levenberg_marquardt(least_squares_problem(residuals, 'cauchy', 0.05),
                                 np.array([1.0, 0.5, 0.0]))
    truth = np.array([2.5, 1.3, 0.5])
    assert np.abs(robust.x - truth).max() < 0.05
    assert np.abs(plain.x - truth).max() > 0.2


def test_bounds_are_respected_and_active_bound_is_a_solution():
    # Unconstrained minimum at (1, 1); with x0 <= 0.5 the minimum is on the bound.
    lower, upper = np.array([-2.0, -2.0]), np.array([0.5, 2.0])
    result = levenberg_marquardt(least_squares_problem(rosenbrock), np.array([-1.2, 1.0]),
                                 lower, upper, LMOptions(max_iterations=200))
    assert np.all(result.x <= upper) and np.all(result.x >= lower)
    np.testing.assert_allclose(result.x, [0.5, 0.25], atol=1e-5)


def test_non_finite_start_is_reported_not_hidden():
    def linearize(x):
        return Linearization(float('nan'), np.zeros(2), np.eye(2))
    result = levenberg_marquardt(linearize, np.zeros(2))
    assert result.status is LMStatus.NOT_FINITE and not result.success


def test_a_step_that_never_lowers_the_cost_stalls():
    # A wrong gradient sign: every step goes uphill, so the solver must give up cleanly.
    def linearize(x):
        return Linearization(float(x @ x), -2 * x, 2 * np.eye(2))
    result = levenberg_marquardt(linearize, np.array([1.0, 1.0]),
                                 options=LMOptions(max_damping=1e6))
    assert result.status is LMStatus.STALLED
    np.testing.assert_array_equal(result.x, [1.0, 1.0])


def test_bad_shapes_raise_the_project_error():
    with pytest.raises(InputError, match='x0'):
        levenberg_marquardt(least_squares_problem(rosenbrock), np.zeros((2, 2)))
    with pytest.raises(InputError, match='bounds'):
        levenberg_marquardt(least_squares_problem(rosenbrock), np.zeros(2), np.zeros(3))


def test_a_given_initial_linearisation_is_used_instead_of_evaluating_the_start():
    linearize = least_squares_problem(rosenbrock)
    x0 = np.array([-1.2, 1.0])
    calls = []

    def counted(x):
        calls.append(x.copy())
        return linearize(x)

    plain = levenberg_marquardt(counted, x0, options=LMOptions(max_iterations=20))
    first_calls = len(calls)
    calls.clear()
    given = levenberg_marquardt(counted, x0, options=LMOptions(max_iterations=20),
                                initial=linearize(x0))
    np.testing.assert_array_equal(given.x, plain.x)
    assert given.evaluations == plain.evaluations
    assert len(calls) == first_calls - 1
    assert not any(np.array_equal(x, x0) for x in calls)


def test_the_damping_shrink_is_nielsens_and_never_overflows():
    """Known values of max(1/3, 1 - (2g - 1)^3); a huge gain gives the minimum.

    A gain of 1e120 (the fuzz's points at 1e30 m) raised OverflowError before.
    """
    assert damping_shrink(0.5) == 1.0
    assert damping_shrink(0.75) == pytest.approx(1.0 - 0.5 ** 3)
    assert damping_shrink(0.25) == pytest.approx(1.0 + 0.5 ** 3)
    for gain in (1.0, 2.0, 1e120, float('inf')):
        assert damping_shrink(gain) == MIN_DAMPING_SHRINK
