"""BFGS's inverse-Hessian update in tic_pilco.optimize (minimize.m's policy search, BFGS_LINE_SEARCH).

Oracle: the product form (I - rho t y') H (I - rho y t') + rho t t' (Nocedal & Wright, eq. 6.17),
algebraically equal to the expanded form the module uses, computed here independently, on unit-scale
vectors, with the step's scale put back by hand (the product form is unchanged when t and y are scaled,
its last term scales by alpha / beta). The tiny-curvature case divided by zero before ((t.y)^2 = 0).
And the search itself where |g|^2 underflows: five Visual RL + minimize_search + prev_command trials of
each object raised ZeroDivisionError on 1 / |g| there (Table I, e574f1e).
"""

import numpy as np
import pytest

from tic_pilco.optimize import OptimStatus, _bfgs_inverse_update, _bfgs_line_search


def product_form(H, t, y):
    rho = 1.0 / float(t @ y)
    left = np.eye(len(t)) - rho * np.outer(t, y)
    return left @ H @ left.T + rho * np.outer(t, t)


def spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T / n + 0.5 * np.eye(n)


def curved_pair(rng, n):
    """t, y of unit scale with t.y > 0 (y = B t for a positive definite B, as a convex J gives)."""
    t = rng.normal(size=n)
    return t, spd(rng, n) @ t


@pytest.mark.parametrize("seed", range(5))
def test_update_matches_the_product_form_and_the_secant_condition(seed):
    rng = np.random.default_rng(seed)
    H = spd(rng, 7)
    t, y = curved_pair(rng, 7)
    new = _bfgs_inverse_update(H, t, y)
    np.testing.assert_allclose(new, product_form(H, t, y), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(new @ y, t, rtol=1e-10, atol=1e-12)        # the new H maps y to t
    np.testing.assert_allclose(new, new.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(new) > 0)                            # stays positive definite


@pytest.mark.parametrize("alpha, beta", [(1e-90, 1e-80), (1e-120, 1e-60), (1e-160, 1e-5), (1e-200, 1e35)])
def test_tiny_curvature_is_the_same_update_not_a_division_by_zero(alpha, beta):
    rng = np.random.default_rng(11)
    H = spd(rng, 5)
    t1, y1 = curved_pair(rng, 5)
    t, y = alpha * t1, beta * y1
    assert float(t @ y) > 0.0 and float(t @ y) ** 2 == 0.0                 # the case that divided by zero
    new = _bfgs_inverse_update(H, t, y)
    rho1 = 1.0 / float(t1 @ y1)
    left = np.eye(5) - rho1 * np.outer(t1, y1)
    expected = left @ H @ left.T + (alpha / beta) * rho1 * np.outer(t1, t1)
    np.testing.assert_allclose(new, expected, rtol=1e-9, atol=1e-12 * np.max(np.abs(expected)))
    # H y (size |H| beta) cancels down to t (size alpha): the residual's floor is round-off of |H| |y|
    floor = 64 * np.finfo(float).eps * np.linalg.norm(new) * np.linalg.norm(y)
    np.testing.assert_allclose(new @ y, t, rtol=0, atol=floor)


@pytest.mark.parametrize("sign", [0.0, -1.0])
def test_no_update_without_positive_curvature(sign):
    rng = np.random.default_rng(3)
    H = spd(rng, 4)
    t = rng.normal(size=4)
    y = sign * t                                                          # t.y = 0 or < 0
    assert _bfgs_inverse_update(H, t, y) is H


def test_no_update_when_one_over_the_curvature_overflows():
    H = np.eye(3)
    t = np.array([1e-200, 0.0, 0.0])
    y = np.array([1e-120, 0.0, 0.0])                                      # t.y = 1e-320 (subnormal), 1 / t.y = inf
    assert float(t @ y) > 0.0
    assert _bfgs_inverse_update(H, t, y) is H


@pytest.mark.parametrize("scale", [1e-170, 1e-200, 1e-300])
def test_a_gradient_whose_square_underflows_ends_the_search_as_stationary(scale):
    """J = 1 + scale * sum(theta): g is not zero, but g.g underflows, so no descent can be measured."""
    direction = np.linspace(1.0, 2.0, 6)
    calls = []

    def objective(theta):
        calls.append(theta.copy())
        return 1.0 + scale * float(direction @ theta), scale * direction

    theta0 = np.full(6, 0.3)
    result = _bfgs_line_search(objective, theta0, max_line_searches=20, max_evals=30)
    assert result.status is OptimStatus.CONVERGED
    np.testing.assert_array_equal(result.theta, theta0)          # nothing measurable to improve: stays put
    assert result.J == pytest.approx(1.0 + scale * float(direction @ theta0))


def test_the_search_still_descends_where_the_gradient_is_small_but_representable():
    """The guard acts only below float's range: a gradient of 1e-100 (|g|^2 = 1e-200) still moves theta."""
    target = np.array([1.0, -2.0, 0.5])

    def objective(theta):
        r = theta - target
        return 1e-100 * float(r @ r), 2e-100 * r

    result = _bfgs_line_search(objective, np.zeros(3), max_line_searches=30, max_evals=30)
    assert result.status is not OptimStatus.CONVERGED or np.linalg.norm(result.theta - target) < 1e-6
    assert np.linalg.norm(result.theta - target) < 0.5 * np.linalg.norm(target)
