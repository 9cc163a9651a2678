"""Moment matching at Gaussian inputs: Monte Carlo, deterministic limit and finite-difference checks.

Plain pytest, no ROS. The models are fitted in deliberately non-unit scales so that the
normalisation round trip (m, s in; M, S, C out; and every derivative) is part of what is tested.

Monte Carlo reference (for x ~ N(m, s), n = 2e5 samples): with the GP posterior mean mu(x) and latent
variance v(x) at each sample,
    E[f]          = E[mu(x)]
    cov[f_a, f_b] = cov[mu_a(x), mu_b(x)] + delta_ab E[v_a(x)]       (law of total covariance;
                                                                   outputs are independent GPs)
    cov[x, f]     = cov[x, mu(x)].
Each estimate is a sample mean of per-sample terms, so its standard error (SE) comes from the same
samples; the tolerance is 5 SE per entry (a false alarm per entry has probability ~6e-7) plus
1e-9 for entries that are exactly zero.
"""

import numpy as np
import pytest

from tic_pilco.gp import GPDynamicsModel

X_SCALE = np.array([2.0, 0.5, 1.0])
X_SHIFT = np.array([1.0, -0.3, 0.0])
Y_SCALE = np.array([3.0, 0.2, 1.0])


def _problem(n, seed):
    rng = np.random.default_rng(seed)
    Z = rng.uniform(-2, 2, size=(n, 3))
    F = np.c_[np.sin(Z[:, 0]) * np.cos(0.7 * Z[:, 1]),
              0.4 * Z[:, 0] * Z[:, 2] - 0.3 * Z[:, 1],
              np.exp(-0.5 * Z[:, 2] ** 2)]
    Y = F + 0.05 * rng.normal(size=F.shape)
    return Z * X_SCALE + X_SHIFT, Y * Y_SCALE


@pytest.fixture(scope="module")
def full_model():
    X, Y = _problem(80, seed=0)
    model = GPDynamicsModel(n_restarts=0, max_iter=100, random_state=0).fit(X, Y)
    assert not model.is_sparse_
    return model


@pytest.fixture(scope="module")
def sparse_model():
    X, Y = _problem(240, seed=1)
    model = GPDynamicsModel(n_restarts=0, max_iter=60, sparse_threshold=120, n_inducing=25,
                            random_state=0).fit(X, Y)
    assert model.is_sparse_
    return model


@pytest.fixture(params=["full", "sparse"])
def model(request, full_model, sparse_model):
    return full_model if request.param == "full" else sparse_model


# For the finite-difference checks through the model: the same problems with a noise floor of 20%
# of each target's std. S contains beta^T Q beta - tr(K^-1 Q) - M^2, a difference of terms as large
# as |beta|^2 and |K^-1|, so its round-off grows with the signal-to-noise ratio (~1e-8 sf^2 at the
# default floor), and a finite difference divides that by h. The lower SNR keeps the round-off small
# enough for central differences to test the derivatives to ~1e-6. The formulas themselves are
# also checked, free of any conditioning, on a synthetic summary in
# test_moment_formulas_match_finite_differences_to_high_precision.
@pytest.fixture(scope="module", params=["full", "sparse"])
def fd_model(request):
    if request.param == "full":
        X, Y = _problem(80, seed=0)
        return GPDynamicsModel(n_restarts=0, max_iter=100, noise_floor=0.2, random_state=0).fit(X, Y)
    X, Y = _problem(240, seed=1)
    return GPDynamicsModel(n_restarts=0, max_iter=60, sparse_threshold=120, n_inducing=25,
                           noise_floor=0.2, random_state=0).fit(X, Y)


M_IN = np.array([1.3, -0.2, 0.4])


def _input_covariances():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(3, 3))
    corr = A @ A.T
    d = np.sqrt(np.diag(corr))
    corr = corr / np.outer(d, d)  # a correlation matrix with sizeable off-diagonals
    return {
        "small": np.diag((0.05 * X_SCALE) ** 2),
        "correlated": 0.3**2 * np.outer(X_SCALE, X_SCALE) * corr,
        "broad": 0.9**2 * np.outer(X_SCALE, X_SCALE) * (0.5 * corr + 0.5 * np.eye(3)),
    }


COVS = _input_covariances()


@pytest.mark.parametrize("cov_name", list(COVS))
def test_moments_match_monte_carlo(model, cov_name):
    s = COVS[cov_name]
    n = 200_000
    rng = np.random.default_rng(42)
    x = rng.multivariate_normal(M_IN, s, size=n)
    mu, v = model.predict(x)
    r = model.predict_moments(M_IN, s, grad=False)

    def check(terms, analytic, what, roundoff=0.0):
        est = terms.mean(0)
        se = terms.std(0) / np.sqrt(n)
        err = np.abs(analytic - est)
        tol = 5 * se + 1e-9 + roundoff
        assert np.all(err <= tol), f"{what}: |analytic - MC| = {err} > 5 SE + round-off = {tol}"

    check(mu, r.M, "mean")
    dmu = mu - mu.mean(0)
    cov_terms = dmu[:, :, None] * dmu[:, None, :]
    idx = np.arange(mu.shape[1])
    cov_terms[:, idx, idx] += v  # + E[var] on the diagonal
    # S's own round-off, ~1e-8 sf^2 at high SNR (see fd_model), allowed on top of the MC error
    sf = np.array([hp.signal_std for hp in model.hyperparameters_])
    check(cov_terms, r.S, "covariance", roundoff=1e-7 * np.outer(sf, sf))
    check((x - x.mean(0))[:, :, None] * dmu[:, None, :], r.C, "input-output covariance")


def test_deterministic_input_reduces_to_predict(model):
    r = model.predict_moments(M_IN, np.zeros((3, 3)), grad=False)
    mean, var = model.predict(M_IN[None, :])
    signal_var = np.array([hp.signal_std**2 for hp in model.hyperparameters_])
    # M = beta^T q sums terms of size |beta| sf^2, so its round-off is ~1e-12 sf (BLAS-order dependent)
    np.testing.assert_allclose(r.M, mean[0], rtol=1e-8, atol=1e-9 * np.sqrt(signal_var.max()))
    # predict() gets the variance from |L^-1 k|^2; moment matching from sf^2 - tr(K^-1 Q) with
    # Q = k k^T here: the cancellation leaves an absolute error of ~1e-8 sf^2 (see fd_model)
    np.testing.assert_array_less(np.abs(np.diag(r.S) - var[0]), 1e-7 * signal_var)
    off_diagonal = r.S - np.diag(np.diag(r.S))
    np.testing.assert_array_less(np.abs(off_diagonal), 1e-7 * np.sqrt(np.outer(signal_var, signal_var)))
    np.testing.assert_allclose(r.C, 0.0, atol=1e-14)


@pytest.mark.parametrize("cov_name", list(COVS))
def test_output_covariance_is_symmetric_positive_semidefinite(model, cov_name):
    r = model.predict_moments(M_IN, COVS[cov_name], grad=False)
    np.testing.assert_array_equal(r.S, r.S.T)
    assert np.linalg.eigvalsh(r.S)[0] > -1e-10 * np.max(np.abs(r.S))
    # the joint covariance of (x, f) must be PSD too
    joint = np.block([[COVS[cov_name], r.C], [r.C.T, r.S]])
    assert np.linalg.eigvalsh(joint)[0] > -1e-8 * np.max(np.abs(joint))


# --------------------------------------------------------------------------- derivatives vs FD

def _symmetric_directions(s, seed, k=3):
    """Random symmetric directions scaled like s (so s +- h V stays positive definite), and one
    off-diagonal pair alone."""
    rng = np.random.default_rng(seed)
    sd = np.sqrt(np.diag(s))
    out = []
    for _ in range(k):
        V = rng.normal(size=(3, 3))
        out.append((V + V.T) / 2 * np.outer(sd, sd))
    pair = np.zeros((3, 3))
    pair[0, 2] = pair[2, 0] = sd[0] * sd[2]
    out.append(pair)
    return out


# Central differences with h = 1e-3 (times the input scale, or times s's scale for s). Measured on
# fd_model: the error against the analytic derivative is <= 7e-7 of the array's largest entry
# (truncation ~h^2 above h = 1e-3, round-off below it), and the round-off of S, ~1e-10 sf^2 at this
# SNR, adds an absolute ~1e-10 sf^2 / h. The tolerance, 1e-5 of the largest entry plus 1e-9 sf^2 / h,
# leaves a 10x margin on both and is still far below what a wrong or missing term (an O(1)
# relative error) gives.
H = 1e-3


def _assert_close(analytic, fd, what, roundoff):
    scale = max(np.max(np.abs(analytic)), 1e-12)
    err = np.max(np.abs(analytic - fd))
    tol = 1e-5 * scale + roundoff
    assert err <= tol, f"{what}: max |analytic - FD| = {err:.3g} > {tol:.3g} (scale {scale:.3g})"


def _roundoff(model, step):
    return 1e-9 * max(hp.signal_std**2 for hp in model.hyperparameters_) / step


@pytest.mark.parametrize("cov_name", ["small", "correlated", "broad"])
def test_derivatives_wrt_input_mean_match_finite_differences(fd_model, cov_name):
    model = fd_model
    s = COVS[cov_name]
    r = model.predict_moments(M_IN, s, grad=True)
    for name in ("M", "S", "C"):
        cols = []
        for j in range(3):
            e = np.zeros(3)
            e[j] = H * X_SCALE[j]
            plus = getattr(model.predict_moments(M_IN + e, s, grad=False), name)
            minus = getattr(model.predict_moments(M_IN - e, s, grad=False), name)
            cols.append((plus - minus) / (2 * e[j]))
        _assert_close(getattr(r, f"d{name}_dm"), np.stack(cols, axis=-1), f"d{name}/dm ({cov_name})",
                      _roundoff(model, H * np.min(X_SCALE)))


@pytest.mark.parametrize("cov_name", ["small", "correlated", "broad"])
def test_derivatives_wrt_input_covariance_match_symmetric_finite_differences(fd_model, cov_name):
    model = fd_model
    s = COVS[cov_name]
    r = model.predict_moments(M_IN, s, grad=True)
    for V in _symmetric_directions(s, seed=list(COVS).index(cov_name)):
        for name in ("M", "S", "C"):
            plus = getattr(model.predict_moments(M_IN, s + H * V, grad=False), name)
            minus = getattr(model.predict_moments(M_IN, s - H * V, grad=False), name)
            fd = (plus - minus) / (2 * H)
            analytic = np.tensordot(getattr(r, f"d{name}_ds"), V, axes=([-2, -1], [0, 1]))
            _assert_close(analytic, fd, f"d{name}/ds along a symmetric direction ({cov_name})",
                          _roundoff(model, H))


def test_moment_formulas_match_finite_differences_to_high_precision():
    # gaussian_moments on a random, well-scaled summary (arbitrary symmetric W, distinct lengthscales
    # per output): no fitted model, no cancellation, so the check can be tight. h = 1e-5 gives
    # truncation ~1e-10 and round-off ~1e-11 relative; the tolerance is 1e-7 of the largest entry.
    from tic_pilco.moment_matching import SEGPSummary, gaussian_moments

    rng = np.random.default_rng(0)
    n, D, E = 12, 3, 3
    A = rng.normal(size=(E, n, n))
    summary = SEGPSummary(support=rng.normal(size=(n, D)), beta=rng.normal(size=(E, n)),
                          W=0.05 * (A + np.swapaxes(A, 1, 2)),
                          lengthscales=np.exp(0.3 * rng.normal(size=(E, D)) + np.array([0.0, 0.5, 1.0])),
                          signal_var=np.exp(rng.normal(size=E)))
    mu = 0.3 * rng.normal(size=D)
    B = 0.5 * rng.normal(size=(D, D))
    Sigma = B @ B.T
    r = gaussian_moments(summary, mu, Sigma, grad=True)
    h = 1e-5
    for name in ("M", "S", "C"):
        fd = np.stack([(getattr(gaussian_moments(summary, mu + h * e, Sigma, grad=False), name)
                        - getattr(gaussian_moments(summary, mu - h * e, Sigma, grad=False), name)) / (2 * h)
                       for e in np.eye(D)], axis=-1)
        np.testing.assert_allclose(getattr(r, f"d{name}_dm"), fd, atol=1e-7 * np.max(np.abs(fd)))
        for V in _symmetric_directions(Sigma, seed=7):
            fd = (getattr(gaussian_moments(summary, mu, Sigma + h * V, grad=False), name)
                  - getattr(gaussian_moments(summary, mu, Sigma - h * V, grad=False), name)) / (2 * h)
            analytic = np.tensordot(getattr(r, f"d{name}_ds"), V, axes=([-2, -1], [0, 1]))
            np.testing.assert_allclose(analytic, fd, atol=1e-7 * max(np.max(np.abs(fd)), 1e-12))


def test_covariance_derivatives_are_symmetric_in_the_last_two_indices(full_model):
    r = full_model.predict_moments(M_IN, COVS["correlated"], grad=True)
    for name in ("dM_ds", "dS_ds", "dC_ds"):
        arr = getattr(r, name)
        np.testing.assert_allclose(arr, np.swapaxes(arr, -1, -2), atol=1e-12 * np.max(np.abs(arr)))


def test_derivative_shapes_follow_the_api(full_model):
    r = full_model.predict_moments(M_IN, COVS["small"], grad=True)
    D, E = 3, 3
    assert r.M.shape == (E,) and r.S.shape == (E, E) and r.C.shape == (D, E)
    assert r.dM_dm.shape == (E, D) and r.dM_ds.shape == (E, D, D)
    assert r.dS_dm.shape == (E, E, D) and r.dS_ds.shape == (E, E, D, D)
    assert r.dC_dm.shape == (D, E, D) and r.dC_ds.shape == (D, E, D, D)
    assert full_model.predict_moments(M_IN, COVS["small"], grad=False).dS_ds is None


# --------------------------------------------------------------------------- bad input

def test_bad_gaussian_inputs_get_clear_errors(full_model):
    s = COVS["small"]
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        full_model.predict_moments(M_IN[:2], s)
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        full_model.predict_moments(M_IN, s[:2, :2])
    asym = s.copy()
    asym[0, 1] += 0.1
    with pytest.raises(ValueError, match="not symmetric.*symmetrise"):
        full_model.predict_moments(M_IN, asym)
    with pytest.raises(ValueError, match="not positive semi-definite"):
        full_model.predict_moments(M_IN, -s)
    with pytest.raises(ValueError, match="NaN"):
        full_model.predict_moments(np.array([np.nan, 0, 0]), s)


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("cov_name", list(COVS))
def test_mean_gradient_without_derivatives_is_the_finite_difference_of_the_mean(fd_model, cov_name, backend,
                                                                                 monkeypatch):
    """grad=False still gives dM/dm (the mean's by-product, what a J-only augmented step needs): the central
    difference of M over m (h = 1e-5 of each input's scale; its truncation ~h^2, round-off ~1e-11 / h), and
    bit for bit the dM_dm of grad=True. The other derivatives stay absent."""
    from tic_pilco import native_kernel
    if backend == "compiled" and not native_kernel.available():
        pytest.skip("compiled kernel not built (scripts/setup.sh needs gcc)")
    monkeypatch.setenv("TIC_PILCO_BACKEND", backend)
    s = COVS[cov_name]
    r = fd_model.predict_moments(M_IN, s, grad=False)
    assert r.dM_dm is not None and r.dM_ds is None and r.dS_ds is None and r.dMdm_ds is None
    np.testing.assert_array_equal(r.dM_dm, fd_model.predict_moments(M_IN, s, grad=True).dM_dm)
    fd = np.empty_like(r.dM_dm)
    for j in range(3):
        h = 1e-5 * X_SCALE[j]
        e = np.zeros(3)
        e[j] = h
        fd[:, j] = (fd_model.predict_moments(M_IN + e, s, grad=False).M
                    - fd_model.predict_moments(M_IN - e, s, grad=False).M) / (2 * h)
    np.testing.assert_allclose(r.dM_dm, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
