"""The direct LAPACK/BLAS calls of the small per-step linear algebra (issue 12, third step).

gaussian_block.cholesky / cho_solve call potrf / potrs directly and moment_matching._solve_lower
calls trsv directly, to avoid scipy's per-call argument handling. Oracles: scipy's own wrappers of
the same routines (the results must be identical, not merely close) and np.linalg.solve (an
independent solver, 1e-10 relative on well-conditioned systems).
"""

import numpy as np
import pytest
from scipy.linalg import cho_factor, solve_triangular
from scipy.linalg import cho_solve as scipy_cho_solve

from tic_pilco.gaussian_block import NotPositiveDefiniteError, cho_solve, cholesky
from tic_pilco.moment_matching import _solve_lower


def _spd(n, rng):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


@pytest.mark.parametrize("n", [1, 3, 7, 12])
def test_cholesky_and_solve_match_scipy_and_numpy(n):
    rng = np.random.default_rng(n)
    K = _spd(n, rng)
    factor = cholesky(K, "test matrix")
    ref = cho_factor(K, lower=True)
    assert factor[1] is True
    assert np.array_equal(np.tril(factor[0]), np.tril(ref[0]))
    for b in (rng.normal(size=n), rng.normal(size=(n, 4))):
        x = cho_solve(factor, b)
        assert np.array_equal(x, scipy_cho_solve(ref, b))
        np.testing.assert_allclose(x, np.linalg.solve(K, b), rtol=1e-10, atol=1e-12)


def test_cholesky_refuses_what_is_not_positive_definite():
    with pytest.raises(NotPositiveDefiniteError, match="my matrix is not positive definite"):
        cholesky(np.array([[1.0, 2.0], [2.0, 1.0]]), "my matrix")
    with pytest.raises(NotPositiveDefiniteError):
        cholesky(np.array([[1.0, np.nan], [np.nan, 1.0]]), "nan matrix")
    with pytest.raises(NotPositiveDefiniteError):
        cholesky(np.array([[1.0, 0.0], [0.0, np.inf]]), "inf matrix")


@pytest.mark.parametrize("order", ["C", "F"])
def test_solve_lower_matches_solve_triangular(order):
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(_spd(40, rng))
    L = np.asarray(L, order=order)
    b = rng.normal(size=40)
    got = _solve_lower(L, b)
    assert np.array_equal(got, solve_triangular(L, b, lower=True, check_finite=False))
    np.testing.assert_allclose(L @ got, b, rtol=1e-12, atol=1e-12)
    # a non-contiguous factor takes scipy's path and gives the same numbers
    wide = np.zeros((40, 80))
    wide[:, ::2] = L
    assert np.allclose(_solve_lower(wide[:, ::2], b), got, rtol=1e-13, atol=0)
