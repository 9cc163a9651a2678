"""Regression oracle and numerical accuracy of the issue-12 rewrite of the moment matching.

* fixtures/pilco_oracle.npz holds the issue-12 workload (n = 440, D = 7, E = 4, H = 40, linear
  policy with the plain sine squashing, saturating cost on the yaw, m0 = 0, S0 = 0.01 I) evaluated by
  the implementation BEFORE the rewrite (fixtures/make_pilco_oracle.py, commit 47920ab). The model is
  rebuilt here with the public GPDynamicsModel.from_hyperparameters (data-mean prior, as then).
  Tolerances: J to 2e-9 relative (measured 1e-9). dJ, the trajectory and the one-step S carry the
  round-off of the old S (its diagonal entries were up to 1.6e-5 wrong, measured against extended
  precision below), so they are compared at 1e-6 .. 3e-6 normwise; M, C and every derivative of the
  mean and cross-covariance at 1e-9.
* An extended-precision (80-bit long double) evaluation of the textbook formula of one step's S
  (every n x n entry of Q^ab, then S_ab = beta_a^T Q^ab beta_b - M_a M_b + delta_ab (sf^2 - tr(W_a Q^aa)))
  is the oracle for the variances: the new diagonal must be at least 5x closer to it than the old.
* At signal-to-noise 1000 and a near-deterministic input the predicted variance must not go
  negative and must equal the point variance predict() computes by Cholesky solves.
"""

from pathlib import Path

import numpy as np
import pytest

from tic_pilco.costs import SaturatingCost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.moment_matching import gaussian_moments
from tic_pilco.policies import LinearPolicy
from tic_pilco.propagation import predict_trajectory

ORACLE = Path(__file__).parent / "fixtures" / "pilco_oracle.npz"


@pytest.fixture(scope="module")
def oracle():
    o = dict(np.load(ORACLE))
    D = o["X"].shape[1]
    log_hyp = o["theta_normalised"].copy()             # normalised units -> original units
    log_hyp[:, :D] += np.log(o["x_std"])
    log_hyp[:, D:] += np.log(o["y_std"])[:, None]
    o["model"] = GPDynamicsModel.from_hyperparameters(o["X"], o["Y"], log_hyp, prior_mean="data_mean")
    o["policy"] = LinearPolicy(4, 3, 0.3, 0.9, state_offset=[0.5, 3, 3, 3], state_scale=[0.5, 3, 3, 3],
                               squashing="sine").set_theta(o["policy_theta"])
    o["cost"] = SaturatingCost(4, [0], [float(o["cost_target"])], float(o["cost_width"]))
    return o


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("noise", [False, True])
def test_workload_reproduces_the_pre_rewrite_numbers(oracle, noise):
    o = oracle
    tag = "noise" if noise else "nonoise"
    traj = predict_trajectory(o["policy"], o["model"], o["cost"], o["m0"], o["s0"], int(o["horizon"]), grad=True,
                              add_observation_noise_to_predictions=noise)
    assert traj.J == pytest.approx(float(o[f"J_{tag}"]), rel=2e-9)
    assert _rel(traj.grad, o[f"dJ_{tag}"]) < 1e-6
    assert _rel(traj.means, o[f"means_{tag}"]) < 1e-7
    assert _rel(traj.covs, o[f"covs_{tag}"]) < 3e-6


def test_one_step_moments_reproduce_the_pre_rewrite_numbers(oracle):
    r = oracle["model"].predict_moments(oracle["step_m"], oracle["step_s"], grad=True)
    for name in ("M", "C", "dM_dm", "dM_ds", "dC_dm", "dC_ds", "dMdm_ds"):
        assert _rel(getattr(r, name), oracle[f"step_{name}"]) < 1e-9, name
    assert _rel(r.S, oracle["step_S"]) < 1e-6
    assert _rel(r.dS_ds, oracle["step_dS_ds"]) < 1e-7
    assert _rel(r.dS_dm, oracle["step_dS_dm"]) < 1e-5


def _chol_inverse_ld(A):
    """Inverse and log-determinant of a small SPD long-double matrix (Cholesky by hand)."""
    n = A.shape[0]
    L = np.zeros_like(A)
    for j in range(n):
        L[j, j] = np.sqrt(A[j, j] - np.sum(L[j, :j] ** 2))
        for i in range(j + 1, n):
            L[i, j] = (A[i, j] - np.sum(L[i, :j] * L[j, :j])) / L[j, j]
    Li = np.zeros_like(A)
    for c in range(n):
        for i in range(n):
            Li[i, c] = ((1.0 if i == c else 0.0) - np.sum(L[i, :i] * Li[:i, c])) / L[i, i]
    return Li.T @ Li, 2 * np.sum(np.log(np.diag(L)))


def _textbook_S_long_double(summary, mu, Sigma):
    ld = np.longdouble
    X, beta, W = summary.support.astype(ld), summary.beta.astype(ld), summary.W.astype(ld)
    lam, sf2 = (summary.lengthscales ** 2).astype(ld), summary.signal_var.astype(ld)
    nu = X - mu.astype(ld)
    Sig = Sigma.astype(ld)
    E = beta.shape[0]
    M = np.empty(E, dtype=ld)
    for a in range(E):
        Bi, logdet = _chol_inverse_ld(Sig + np.diag(lam[a]))
        q = sf2[a] * np.exp(-0.5 * (logdet - np.sum(np.log(lam[a]))) - 0.5 * np.einsum("id,de,ie->i", nu, Bi, nu))
        M[a] = beta[a] @ q
    S = np.empty((E, E), dtype=ld)
    for a in range(E):
        for b in range(a, E):
            p_inv = 1 / (1 / lam[a] + 1 / lam[b])
            Bi, logdet = _chol_inverse_ld(Sig + np.diag(p_inv))
            e = sf2[a] * sf2[b] * np.exp(-0.5 * np.sum((X[:, None] - X[None]) ** 2 / (lam[a] + lam[b]), -1))
            U = (nu * (p_inv / lam[a]))[:, None] + (nu * (p_inv / lam[b]))[None]
            Q = e * np.exp(-0.5 * (logdet - np.sum(np.log(p_inv))) - 0.5 * np.einsum("ijd,de,ije->ij", U, Bi, U))
            S[a, b] = S[b, a] = beta[a] @ Q @ beta[b] - M[a] * M[b] + (sf2[a] - np.sum(W[a] * Q) if a == b else 0)
    return S


def test_variances_are_closer_to_extended_precision_than_before(oracle):
    model = oracle["model"]
    mu = (oracle["step_m"] - model._x_mean) / model._x_std
    Sigma = oracle["step_s"] / np.outer(model._x_std, model._x_std)
    ref = np.outer(model._y_std, model._y_std) * _textbook_S_long_double(model._summary, mu, Sigma).astype(float)
    new = model.predict_moments(oracle["step_m"], oracle["step_s"], grad=False).S
    err_new = np.abs(np.diag(new - ref)) / np.diag(ref)
    err_old = np.abs(np.diag(oracle["step_S"] - ref)) / np.diag(ref)
    # measured: old up to 1.6e-5, new up to 1.7e-6 relative (the reference itself is good to ~1e-8)
    assert np.max(err_new) < np.max(err_old) / 5
    assert np.max(err_new) < 5e-6


def test_predicted_variance_stays_positive_at_high_signal_to_noise():
    # A smooth 1-output function, 60 points, noise 1e-4 of a unit signal (SNR 1e4): K + sn^2 I has
    # a condition number ~1e8 and K^-1 entries ~1e8, so the former explicit sf^2 - tr(K^-1 Q) lost
    # everything below ~1e-8 (issue 12: a true 1.1e-7 came out as -3.8e-7).
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(60, 2))
    Y = np.sin(X[:, :1]) * np.cos(X[:, 1:])
    log_hyp = np.log([[1.0, 1.0, 1.0, 1e-4]])
    model = GPDynamicsModel.from_hyperparameters(X, Y, log_hyp, prior_mean="zero")
    for x in (X[3] + 0.01, np.array([0.3, -0.4]), np.array([1.9, 1.9])):
        point_mean, point_var = model.predict(x[None])
        for sigma2 in (1e-14, 1e-10):
            r = model.predict_moments(x, sigma2 * np.eye(2), grad=False)
            assert r.S[0, 0] > 0.0
            # E_x[var(x)] + var_x[mean(x)] -> var(mu) as Sigma -> 0; the input spread adds at most
            # |grad mean|^2 sigma2 (~sigma2 here) to the point variance (>= 1e-9 at these inputs)
            assert r.S[0, 0] == pytest.approx(point_var[0, 0], rel=1e-3, abs=10 * sigma2)
            assert r.M[0] == pytest.approx(point_mean[0, 0], abs=1e-6)
    assert model.n_psd_repairs_ == 0


def test_psd_repairs_are_counted_and_leave_a_psd_covariance():
    # A summary whose W is 3 K^-1 (not a GP's) gives the formula a negative variance sf^2 - tr(W Q):
    # predict_moments must clip it to PSD, count it once, and leave a valid model untouched.
    rng = np.random.default_rng(1)
    X = rng.normal(size=(30, 2))
    Y = np.c_[np.sin(X[:, 0]), np.cos(X[:, 1])]
    model = GPDynamicsModel.from_hyperparameters(X, Y, np.log([[1.0, 1.0, 1.0, 0.1]] * 2), prior_mean="zero")
    m, s = np.array([0.2, -0.1]), 0.05 * np.eye(2)
    model.predict_moments(m, s, grad=False)
    assert model.n_psd_repairs_ == 0
    summary = model._summary
    bad = type(summary)(**{**summary.__dict__, "W": 3.0 * summary.W, "W_factors": None, "pair_weights": None})
    mu, Sigma = (m - model._x_mean) / model._x_std, s / np.outer(model._x_std, model._x_std)
    assert np.linalg.eigvalsh(gaussian_moments(bad, mu, Sigma, grad=False).S)[0] < 0   # the formula's S
    model._summary = bad
    r = model.predict_moments(m, s, grad=False)
    assert model.n_psd_repairs_ == 1
    assert np.linalg.eigvalsh(r.S)[0] >= -1e-15 * np.abs(r.S).max()
