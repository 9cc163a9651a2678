"""Moment matching against a 60-digit reference (issue 25): M, S, C and all their derivatives.

The reference (mp_reference.py, mpmath) is the textbook form of [T]/[D] written out at 60 digits and
shares no code with tic_pilco (the only thing in common is the float64 data, hyperparameters and
input). Cases (normalised units, as gaussian_moments sees them), n = 30, D = 3, E = 2:

* "benign": lengthscales ~1 among 30 points, noise 1e-2, targets of zero mean, the input 0.3 from a point;
* "cancelling": lengthscales ~5 (K + sn^2 I has condition number ~1e12), noise 1e-4, targets offset by
  3 (so M ~ 3 while the predicted variance is ~1e-8), the input 0.01 from a data point: the case where
  S = E[ff] - M M^T loses everything (issue 25: off-diagonal entries 280 % off, dS/dm 0.1-1 off).

Each at input spreads (standard deviation / shortest lengthscale) 0.3, 1e-4, 1e-6 and 1e-8.
Errors are normwise: max |x - ref| / max |ref| over the array. The floor is the float64 GP itself:
beta = K^-1 y and W = K^-1 carry ~cond(K) eps, which is why M agrees to 1e-11 and not 1e-16 in the
cancelling case; measured errors of the numpy path are in the table of docs/pilco.md ("Accuracy").
"""

import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from tic_pilco import native_kernel
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.moment_matching import gaussian_moments

pytest.importorskip("mpmath")
sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib puts no test dir on sys.path
from mp_reference import ReferenceGP  # noqa: E402

CASES = {"benign": dict(seed=0, length=1.0, noise=1e-2, offset=0.0, away=0.3),
         "cancelling": dict(seed=2, length=5.0, noise=1e-4, offset=3.0, away=0.01)}
SPREADS = (0.3, 1e-4, 1e-6, 1e-8)
FIELDS = ("M", "S", "C", "dM_dm", "dS_dm", "dC_dm", "dM_ds", "dS_ds", "dC_ds")
# the numpy path's bounds; measured maxima over both cases and all spreads in the comments
NUMPY_TOL = {"M": 1e-9,        # 3.1e-10 (cancelling case, the float64 beta's conditioning)
             "S": 1e-6,        # 2.6e-7 (was 2e3 before issue 25's ratio form of the off-diagonal pairs)
             "C": 1e-8,        # 2.2e-9
             "dM_dm": 1e-8, "dC_dm": 1e-8, "dM_ds": 1e-8, "dC_ds": 1e-8,    # <= 2.5e-9
             "dS_dm": 1e-6,    # 3.2e-8 (was 61 before)
             "dS_ds": 1e-7}    # 9.1e-9 (was 3.0e-6: the heat-equation form subtracted M H from B^-1 U2 B^-1 / 2)
# the compiled kernel (issue 25: off-diagonal pairs in the ratio form, dS/dmu of every ratio pair from the
# expm1 row and column sums); measured maxima over both cases and all spreads in the comments
COMPILED_TOL = {**{k: 3 * v for k, v in NUMPY_TOL.items()},
                "S": 3e-6,       # 1.5e-6 (cancelling, spread 1e-4: S_11; the float64 pair matrix beta beta^T - W,
                                 # entries 2e11, carries eps of them: numpy's sum is 2.6e-7 there by its order, and
                                 # 0.2-1.7e-6 for either code over 6 permutations of the support points)
                "dS_dm": 1e-7,   # 3.1e-8 (cancelling, spread 1e-4; was 64 before)
                "dS_ds": 2e-5}   # 7.0e-6 (cancelling, spread 1e-6: still B^-1 U2 B^-1 - M H in C, whose round-off
                                 # depends on the support points' order and on OpenBLAS's kernel for the inputs:
                                 # max 5.1 / 7.0 / 5.1e-6, median 2.7 / 1.5 / 2.7e-6 over 16 orders with
                                 # OPENBLAS_CORETYPE Haswell / SkylakeX / Zen, on an AMD EPYC; gp0d 1.6e-6)
# where pilco-matlab's gp0d is within 1e-6 (the benign case, 4e-11 at worst, docs/pilco.md "Accuracy") the
# compiled kernel must be within 3e-11 in S and dS/dm: there it keeps the bounded form of the off-diagonal pair
# and of the diagonal pairs' dS/dmu (mm_step.c off_pair_bounded, diag_pair_bounded: error estimates ~2e-11 of the
# scale, below their 1e-6), measured 1.4e-12 (S, spread 1e-4) and 7.8e-12 (dS/dm, spread 1e-6; gp0d 8.1e-12);
# everything in the ratio form (set_off_pair_form("ratio")): 1.4e-13, 9.3e-14
BENIGN_TOL = {"S": 3e-11, "dS_dm": 3e-11}


def _case(seed, length, noise, offset, away, n=30, D=3, E=2):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, D))
    Y = np.c_[np.sin(X[:, 0]) + 0.5 * X[:, 1] * X[:, 2], np.cos(X[:, 1]) * X[:, 0]][:, :E]
    Y = Y + noise * rng.normal(size=Y.shape) + offset
    theta = np.c_[np.log(length * rng.uniform(0.8, 1.5, (E, D))), np.log(rng.uniform(0.7, 1.2, (E, 1))),
                  np.full((E, 1), np.log(noise))]
    rng = np.random.default_rng(100 + seed)
    mu = X[3] + away * rng.normal(size=D)
    A = rng.normal(size=(D, D))
    shape = A @ A.T / D + 0.2 * np.eye(D)
    shape /= np.sqrt(np.max(np.diag(shape)))                  # largest std = spread x shortest lengthscale
    return X, Y, theta, mu, shape * np.exp(theta[:, :D]).min()**2


@cache
def _setup(name):
    X, Y, theta, mu, shape = _case(**CASES[name])
    summary, _ = GPDynamicsModel()._build_predictor(X, Y, theta, None)
    return summary, ReferenceGP(X, Y, theta), mu, shape


@cache
def _reference(name, spread):
    summary, ref, mu, shape = _setup(name)
    return ref.moments_with_derivatives(mu, spread**2 * shape)


def _errors(name, spread, backend):
    summary, _, mu, shape = _setup(name)
    got = gaussian_moments(summary, mu, spread**2 * shape, grad=True, backend=backend)
    ref = _reference(name, spread)
    return {k: float(np.max(np.abs(getattr(got, k) - np.array(ref[k]))) / np.max(np.abs(ref[k]))) for k in FIELDS}


@pytest.mark.parametrize("spread", SPREADS)
@pytest.mark.parametrize("name", list(CASES))
def test_numpy_path_matches_the_60_digit_reference(name, spread):
    err = _errors(name, spread, "numpy")
    bad = {k: f"{v:.2g}" for k, v in err.items() if not v < NUMPY_TOL[k]}
    assert not bad, f"{name}, spread {spread:g}: {bad}"


@pytest.mark.skipif(not native_kernel.available(), reason="compiled kernel not built (scripts/setup.sh)")
@pytest.mark.parametrize("spread", SPREADS)
@pytest.mark.parametrize("name", list(CASES))
def test_compiled_kernel_against_the_60_digit_reference(name, spread):
    err = _errors(name, spread, "compiled")
    tol = {**COMPILED_TOL, **(BENIGN_TOL if name == "benign" else {})}
    bad = {k: f"{v:.2g}" for k, v in err.items() if not v < tol[k]}
    assert not bad, f"{name}, spread {spread:g}: {bad}"


@pytest.mark.skipif(not native_kernel.available(), reason="compiled kernel not built (scripts/setup.sh)")
@pytest.mark.parametrize("spread", SPREADS)
def test_compiled_kernel_with_and_without_its_series_forms(spread):
    # the ratio form's series (mm_pairs.c series_pair, constant monomial split off) and short expm1 polynomial
    # against the entry-by-entry pass with the full exp routine: the same S and dS/dm to their round-off
    summary, _, mu, shape = _setup("cancelling")
    ref = _reference("cancelling", spread)
    errs = []
    for series in (True, False):
        native_kernel.set_series(series)
        try:
            got = gaussian_moments(summary, mu, spread**2 * shape, grad=True, backend="compiled")
        finally:
            native_kernel.set_series(None)
        errs.append({k: float(np.max(np.abs(getattr(got, k) - np.array(ref[k]))) / np.max(np.abs(ref[k])))
                     for k in ("S", "dS_dm")})
    for e in errs:
        assert e["S"] < COMPILED_TOL["S"] and e["dS_dm"] < COMPILED_TOL["dS_dm"], errs


def _pair_form_errors(name, spread, form):
    """The off-diagonal pair's flags and the compiled kernel's S and dS/dm errors against the reference, with the
    off-diagonal pairs' form chosen per pair (form None) or forced (native_kernel.set_off_pair_form)."""
    summary, _, mu, shape = _setup(name)
    ref = _reference(name, spread)
    flags = np.zeros(3, dtype=np.intc)
    native_kernel.set_off_pair_form(form)
    try:
        native_kernel.gaussian_moments(summary, mu, spread**2 * shape, True, flags_out=flags)
        got = gaussian_moments(summary, mu, spread**2 * shape, grad=True, backend="compiled")
    finally:
        native_kernel.set_off_pair_form(None)
    err = {k: float(np.max(np.abs(getattr(got, k) - np.array(ref[k]))) / np.max(np.abs(ref[k])))
           for k in ("S", "dS_dm")}
    return int(flags[2]), err


@pytest.mark.skipif(not native_kernel.available(), reason="compiled kernel not built (scripts/setup.sh)")
@pytest.mark.parametrize("spread", SPREADS)
def test_off_diagonal_form_is_chosen_where_the_bounded_form_cancels(spread):
    # issue 25: the off-diagonal pair takes the ratio form exactly where the bounded form (sum minus M_a M_b)
    # loses the 1e-6 against the 60-digit reference: in the cancelling case at every spread (bounded: S 4.9e-6 ..
    # 1.6e-2, dS/dm 5.6e-7 .. 1.3e-3 off), and keeps the faster bounded form in the benign case (1.4e-12 at most);
    # everything in the ratio form is as accurate there (the choice costs nothing that the tolerance would see)
    flag, err = _pair_form_errors("cancelling", spread, None)
    forced, err_bounded = _pair_form_errors("cancelling", spread, "bounded")
    assert flag & native_kernel.RATIO and not forced & native_kernel.RATIO
    assert max(err_bounded.values()) > 1e-6, err_bounded                 # the bounded form would fail here
    assert err["S"] < COMPILED_TOL["S"] and err["dS_dm"] < COMPILED_TOL["dS_dm"], err
    flag, err = _pair_form_errors("benign", spread, None)
    ratio, err_ratio = _pair_form_errors("benign", spread, "ratio")
    assert not flag & native_kernel.RATIO and ratio & native_kernel.RATIO
    assert err["S"] < BENIGN_TOL["S"] and err["dS_dm"] < BENIGN_TOL["dS_dm"], (err, err_ratio)
    assert err_ratio["S"] < BENIGN_TOL["S"] and err_ratio["dS_dm"] < BENIGN_TOL["dS_dm"], err_ratio


def test_reference_matches_monte_carlo_of_the_gp():
    # the reference itself against sampling: x ~ N(mu, Sigma), S_aa = var_x[mean_a(x)] + E_x[var_a(x)],
    # S_ab = cov_x[mean_a, mean_b] (independent GPs), M = E_x[mean], C = cov[x, mean]; the GP's mean and
    # variance at points from model.predict-like plain formulas here (1e5 samples, 5 standard errors)
    X, Y, theta, mu, shape = _case(**CASES["benign"])
    Sigma = 0.3**2 * shape
    ref = _reference("benign", 0.3)
    rng = np.random.default_rng(7)
    xs = rng.multivariate_normal(mu, Sigma, size=100_000)
    D = X.shape[1]
    means, variances = [], []
    for a in range(Y.shape[1]):
        ell, sf2, sn2 = np.exp(theta[a, :D]), np.exp(2 * theta[a, D]), np.exp(2 * theta[a, D + 1])
        K = sf2 * np.exp(-0.5 * (((X[:, None] - X[None]) / ell) ** 2).sum(-1)) + sn2 * np.eye(len(X))
        ks = sf2 * np.exp(-0.5 * (((xs[:, None] - X[None]) / ell) ** 2).sum(-1))
        means.append(ks @ np.linalg.solve(K, Y[:, a]))
        variances.append(sf2 - np.einsum("si,si->s", ks, np.linalg.solve(K, ks.T).T))
    f = np.array(means)
    n = xs.shape[0]
    for a in range(f.shape[0]):
        assert abs(f[a].mean() - ref["M"][a]) < 5 * f[a].std() / np.sqrt(n)
        total = f[a].var() + variances[a].mean()
        se = np.sqrt(np.var((f[a] - f[a].mean()) ** 2) / n + np.var(variances[a]) / n)
        assert abs(total - ref["S"][a][a]) < 5 * se
        for k in range(D):
            prod = (xs[:, k] - xs[:, k].mean()) * (f[a] - f[a].mean())
            assert abs(prod.mean() - ref["C"][k][a]) < 5 * prod.std() / np.sqrt(n)
