"""The compiled moment-matching kernel (tic_pilco/native/mm_pairs.c) against the numpy path.

Plain pytest, no ROS. The numpy path of moment_matching.gaussian_moments is the oracle: the kernel
does the same n x n work of every output pair in another way (one fused pass per pair, its own
exp/expm1, symmetric diagonal pairs visited half, sums in another order), so any slip in it shows as
a difference far above round-off. Tolerance, per array (max-norm): 1e-9
relative (issue 12's requirement; 1e-10 failed on an AVX2 build, whose 4-lane sums are ordered otherwise
than the AVX-512 build's 8: dS_dm 4.7e-10 at D = 3, n = 120, a broad input), or, where the sums cancel,
10 times the numpy path's own round-off, measured by running it
on the same data in another order (a permutation of the support points changes every summation
order, not the mathematics). Cancellation is real: near-deterministic inputs make cov[f_a, f_b] a
difference of O(M^2) terms of size O(Sigma), and on the issue-12 workload the output pairs' weights
of 1e6 sum to 0.03, where numpy itself moves by 1e-6 relative under a permutation.
"""

import dataclasses

import numpy as np
import pytest

from tic_pilco import native_kernel
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.moment_matching import gaussian_moments

pytestmark = pytest.mark.skipif(not native_kernel.available(),
                                reason="compiled kernel not built (scripts/setup.sh needs gcc)")

FIELDS = ("M", "S", "C", "dM_dm", "dM_ds", "dS_dm", "dS_ds", "dC_dm", "dC_ds", "dMdm_ds")


def _random_summaries(D, E, n, rng):
    """A random GP summary, and the same GP with its support points permuted (numpy's own round-off)."""
    X = rng.normal(size=(n, D)) * rng.uniform(0.5, 2.0, D)
    Y = np.sin(X @ rng.normal(size=(D, E))) + 0.1 * rng.normal(size=(n, E))
    log_hyp = np.c_[np.log(rng.uniform(0.8, 3.0, (E, D))) + np.log(X.std(0)),
                    np.log(rng.uniform(0.5, 2.0, (E, 1))), np.log(rng.uniform(0.05, 0.2, (E, 1)))]
    perm = rng.permutation(n)
    return (GPDynamicsModel.from_hyperparameters(X, Y, log_hyp, prior_mean="zero")._summary,
            GPDynamicsModel.from_hyperparameters(X[perm], Y[perm], log_hyp, prior_mean="zero")._summary)


def _random_summary(D, E, n, rng):
    return _random_summaries(D, E, n, rng)[0]


# Since issue 25 the numpy path forms S and dS/dm in the ratio form (no cancellation), the kernel still
# as a full sum minus M_a M_b: for those two the agreement is bounded by the kernel's own round-off too
# (the compiled call on the permuted summary); their accuracy is test_mp_reference.py's. dS/dSigma is a
# difference in the kernel as well (B^-1 U2 B^-1 - sum G B^-1, mm_pairs.c): on the issue-12 workload its own
# round-off reaches 1.4e-9 relative over four permutations of the support points (2.2e-9 since the symmetric
# pairs' derivative pass visits j >= i only), above the 1e-9 bound that an order of the points can pass by luck.
CANCELLING_IN_C = ("S", "dS_dm", "dS_ds")


def _assert_agree(ref, other, got, what, got_other=None):
    """got within 1e-9 relative of ref, or (where the sums cancel) within 10x numpy's own round-off
    (for CANCELLING_IN_C also 10x the kernel's own, got_other: the compiled call on the permuted summary)."""
    for name in FIELDS:
        a, b, c = getattr(ref, name), getattr(other, name), getattr(got, name)
        if a is None:
            assert c is None
            continue
        scale = max(float(np.max(np.abs(a))), 1e-300)
        own = float(np.max(np.abs(a - b)))
        if got_other is not None and name in CANCELLING_IN_C:
            own = max(own, float(np.max(np.abs(c - getattr(got_other, name)))))
        err = float(np.max(np.abs(a - c)))
        assert err <= max(1e-9 * scale, 10 * own), \
            f"{name} ({what}): {err / scale:.3g} relative, numpy's own round-off {own / scale:.3g}"


def _relerr(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-300))


@pytest.mark.parametrize("D, E, n, seed", [(1, 1, 20, 0), (2, 3, 57, 1), (3, 5, 120, 2), (5, 2, 203, 3),
                                           (7, 4, 400, 4), (8, 5, 64, 5), (4, 1, 33, 6), (6, 3, 301, 7)])
def test_compiled_kernel_matches_numpy(D, E, n, seed):
    rng = np.random.default_rng(seed)
    gp, gp_perm = _random_summaries(D, E, n, rng)
    mu = gp.support[rng.integers(n)] + 0.3 * rng.normal(size=D)
    A = rng.normal(size=(D, D))
    for scale in (1e-6, 0.05, 1.0):                          # nearly deterministic to broad inputs
        Sigma = scale * (A @ A.T / D + 0.1 * np.eye(D))
        for grad in (False, True):
            ref = gaussian_moments(gp, mu, Sigma, grad=grad, backend="numpy")
            other = gaussian_moments(gp_perm, mu, Sigma, grad=grad, backend="numpy")
            got = gaussian_moments(gp, mu, Sigma, grad=grad, backend="compiled")
            _assert_agree(ref, other, got, f"D={D}, E={E}, n={n}, Sigma scale {scale}, grad={grad}",
                          gaussian_moments(gp_perm, mu, Sigma, grad=grad, backend="compiled"))


def test_compiled_kernel_bounded_exponent_diagonal_pairs():
    """Inputs spread far beyond the lengthscales switch the diagonal pairs to the bounded form."""
    gp, gp_perm = _random_summaries(3, 2, 80, np.random.default_rng(11))
    Sigma = 1e3 * np.eye(3)
    _assert_agree(gaussian_moments(gp, np.zeros(3), Sigma, backend="numpy"),
                  gaussian_moments(gp_perm, np.zeros(3), Sigma, backend="numpy"),
                  gaussian_moments(gp, np.zeros(3), Sigma, backend="compiled"), "broad input",
                  gaussian_moments(gp_perm, np.zeros(3), Sigma, backend="compiled"))


def test_compiled_kernel_on_the_workload_within_the_numpy_paths_own_roundoff():
    from tic_pilco.benchmarks.workload import LOG_HYP, workload_data
    X, Y = workload_data()
    gp = GPDynamicsModel.from_hyperparameters(X, Y, LOG_HYP, prior_mean="zero")._summary
    perm = np.random.default_rng(0).permutation(len(X))
    gp_perm = GPDynamicsModel.from_hyperparameters(X[perm], Y[perm], LOG_HYP, prior_mean="zero")._summary
    rng = np.random.default_rng(1)
    for k in range(3):
        mu = gp.support[rng.integers(len(X))] + 0.1 * rng.normal(size=7)
        A = rng.normal(size=(7, 7))
        Sigma = (0.001, 0.05, 0.3)[k] * A @ A.T / 7
        _assert_agree(gaussian_moments(gp, mu, Sigma, backend="numpy"),
                      gaussian_moments(gp_perm, mu, Sigma, backend="numpy"),
                      gaussian_moments(gp, mu, Sigma, backend="compiled"), f"workload, case {k}",
                      gaussian_moments(gp_perm, mu, Sigma, backend="compiled"))


def test_backend_choice_and_bad_names():
    with pytest.raises(ValueError, match="allowed: 'numpy', 'compiled'"):
        native_kernel.resolve_backend("fortran")
    assert native_kernel.resolve_backend("numpy") is native_kernel.Backend.NUMPY
    assert native_kernel.resolve_backend() is native_kernel.Backend.COMPILED


def test_missing_library_falls_back_to_numpy_with_one_warning(monkeypatch):
    monkeypatch.setitem(native_kernel._state, "lib", None)
    monkeypatch.setitem(native_kernel._state, "tried", True)
    monkeypatch.setitem(native_kernel._state, "warned", False)
    monkeypatch.setitem(native_kernel._state, "backend", None)
    monkeypatch.delenv("TIC_PILCO_BACKEND", raising=False)
    gp = _random_summary(2, 2, 30, np.random.default_rng(3))
    with pytest.warns(RuntimeWarning, match="compiled moment-matching kernel not found"):
        r1 = gaussian_moments(gp, np.zeros(2), 0.1 * np.eye(2))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # a second call must not warn again
        r2 = gaussian_moments(gp, np.zeros(2), 0.1 * np.eye(2))
    assert np.array_equal(r1.S, r2.S)
    with pytest.raises(RuntimeError, match="could not be loaded"):
        native_kernel.resolve_backend("compiled")
    assert dataclasses.is_dataclass(r1)


@pytest.mark.parametrize("D, E, n, seed", [(3, 3, 120, 100), (7, 4, 300, 101)])
def test_compiled_kernel_far_from_the_data(D, E, n, seed):
    """Inputs 2-8 data standard deviations away: the off-diagonal pairs' folded exponent (the pair
    matrix's quadratic form expanded into row, column and cross terms, issue 12 third step) then
    adds large terms of both signs; the kernel must still agree with the numpy path, whose bounded
    exponent is formed from the differences themselves."""
    rng = np.random.default_rng(seed)
    gp, gp_perm = _random_summaries(D, E, n, rng)
    std = gp.support.std(0)
    A = rng.normal(size=(D, D))
    Sigma = 0.05 * (A @ A.T / D + 0.1 * np.eye(D)) * np.outer(std, std)
    for shift in (2.0, 4.0, 8.0):
        mu = gp.support.mean(0) + shift * std * rng.choice([-1.0, 1.0], D)
        ref = gaussian_moments(gp, mu, Sigma, grad=True, backend="numpy")
        other = gaussian_moments(gp_perm, mu, Sigma, grad=True, backend="numpy")
        got = gaussian_moments(gp, mu, Sigma, grad=True, backend="compiled")
        _assert_agree(ref, other, got, f"D={D}, E={E}, n={n}, {shift} standard deviations away")
