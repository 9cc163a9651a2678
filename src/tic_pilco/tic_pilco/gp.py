"""GP dynamics model for PILCO: one SE-ARD GP per output, full or sparse (FITC), pure numpy/scipy.

References cited in comments:
* [R&W] C. E. Rasmussen, C. K. I. Williams, "Gaussian Processes for Machine Learning", MIT 2006:
  eq. (2.25)-(2.26) predictive mean/variance, eq. (2.30) log marginal likelihood, eq. (5.9) its
  gradient, Algorithm 2.1 (Cholesky-based prediction).
* [S&G] E. Snelson, Z. Ghahramani, "Sparse Gaussian processes using pseudo-inputs", NIPS 2005
  (FITC; the "SPGP" marginal likelihood and predictive distribution).
* [T] Deisenroth, Fox, Rasmussen, TPAMI 2015: targets are state differences (Sec. 3), moments at
  uncertain inputs (Sec. 4, implemented in moment_matching.py).
* PILCO's hyperparameter "curb": a smooth, steep penalty on lengthscales far from the data's
  spread and on extreme signal-to-noise ratios; the form used here is written out in `curb_penalty`.

Conventions. Inputs are normalised internally (z = (x - mean)/std per column); targets relative to
the prior mean, t = (y - prior mean)/scale, scale = the RMS of y - prior mean. The prior mean is
zero by default (PILCO's: gp0 and train.m centre nothing, so away from the data a predicted state
difference returns to 0, "nothing moves"); prior_mean="data_mean" gives the mean of the targets
(this package's convention before issue 12). Hyperparameters are optimised in the normalised space
as log-parameters theta_a = [log l_1..l_D, log sf, log sn]; everything public is in original units,
and `GPDynamicsModel.from_hyperparameters` builds a model from given ones (pilco-matlab's layout)
without fitting.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg import cholesky as _scipy_cholesky
from scipy.linalg import lapack as _lapack
from scipy.optimize import minimize

from .allocator import keep_large_blocks
from .moment_matching import (
    MomentResult,
    SEGPSummary,
    check_gaussian_input,
    gaussian_moments,
    pair_weights,
    scaled_sqdist,
    to_original_units,
)

__all__ = [
    "CholeskyFailedError",
    "CholeskyJitterWarning",
    "GPDynamicsModel",
    "PriorMean",
    "FitcTraining",
    "ModelKind",
    "OutputHyperparameters",
    "curb_penalty",
    "fitc_nlml",
    "full_nlml",
    "robust_cholesky",
    "se_kernel",
]

_LOG_2PI = math.log(2.0 * math.pi)


class ModelKind(enum.Enum):
    """Which GP approximation a fitted model uses."""

    FULL = "full"
    FITC = "fitc"


class FitcTraining(enum.Enum):
    """How a sparse (FITC) model is trained (GPDynamicsModel's fitc_training)."""

    JOINT = "joint"                      # pseudo-inputs and hyperparameters together on the FITC likelihood
    FULL_GP_HYPERPARAMETERS = "full_gp_hyperparameters"   # pilco-matlab's train.m: see GPDynamicsModel


class PriorMean(enum.Enum):
    """The GP prior mean of the targets (module docstring)."""

    ZERO = "zero"              # PILCO's
    DATA_MEAN = "data_mean"    # the mean of the training targets


class CholeskyJitterWarning(RuntimeWarning):
    """A Cholesky factorisation needed extra diagonal jitter to succeed."""


class CholeskyFailedError(np.linalg.LinAlgError):
    """A Cholesky factorisation failed even with the largest allowed jitter."""


def robust_cholesky(K: np.ndarray, what: str = "kernel matrix", hint: str = "",
                    max_relative_jitter: float = 1e-4) -> np.ndarray:
    """Lower Cholesky factor of K, adding escalating diagonal jitter only when needed.

    Tries K itself, then K + j I with j = 1e-10, 1e-9, ... up to `max_relative_jitter` times the
    mean diagonal; each retry that succeeds warns (CholeskyJitterWarning) with the jitter used, so a
    near-singular matrix is never fixed silently. If every try fails, raises CholeskyFailedError
    naming the matrix, its size, the largest jitter tried and `hint` (what the caller can change).
    """
    K = np.asarray(K, dtype=float)
    n = K.shape[0]
    if not np.all(np.isfinite(K)):
        raise CholeskyFailedError(
            f"{what} ({n}x{n}) contains NaN or inf, so it cannot be factorised. {hint}".strip()
        )
    try:
        return _scipy_cholesky(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        pass
    scale = float(np.mean(np.diag(K))) if n else 1.0
    scale = scale if scale > 0 else 1.0
    jitter = 1e-10 * scale
    while jitter <= max_relative_jitter * scale * (1 + 1e-12):
        try:
            L = _scipy_cholesky(K + jitter * np.eye(n), lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            jitter *= 10.0
            continue
        warnings.warn(
            f"{what} ({n}x{n}) was not numerically positive definite; added jitter {jitter:.1e} "
            f"({jitter / scale:.0e} of its mean diagonal) to factorise it",
            CholeskyJitterWarning,
            stacklevel=2,
        )
        return L
    raise CholeskyFailedError(
        f"Cholesky of the {what} ({n}x{n}) failed even with jitter {max_relative_jitter:.0e} x its mean "
        f"diagonal ({max_relative_jitter * scale:.3g}): the matrix is not positive definite. {hint}".strip()
    )


def _trsm(L: np.ndarray, B: np.ndarray, lower: bool, trans: bool = False) -> np.ndarray:
    """L^-1 B (trans: L^-T B) for a triangular factor L, by LAPACK's dtrtrs without the finite check.

    The factors come from robust_cholesky, which has checked its input; B is built from them."""
    X, info = _lapack.dtrtrs(L, B, lower=int(lower), trans=int(trans))
    if info != 0:
        raise CholeskyFailedError(f"triangular solve failed (LAPACK dtrtrs info {info}). {_FIT_HINT}")
    return X


def _inverse_from_cholesky(L: np.ndarray) -> np.ndarray:
    """K^-1 from K's lower Cholesky factor, for where every entry of K^-1 is needed (trace terms).

    LAPACK potri (L^-T L^-1 from the factor), 2-3x faster than cho_solve(L, I); fills one triangle,
    mirrored here. Linear systems are always solved with the factor, never with this matrix.
    """
    inv, info = _lapack.dpotri(L, lower=1)
    if info != 0:
        raise CholeskyFailedError(f"inverting a {L.shape[0]}x{L.shape[0]} matrix from its Cholesky factor "
                                  f"failed (LAPACK potri info={info}). {_FIT_HINT}")
    return np.tril(inv) + np.tril(inv, -1).T


_FIT_HINT = ("Try a larger noise_floor, removing duplicate or near-duplicate input rows, checking X and Y "
             "for outliers, or (sparse GP) fewer n_inducing.")


# ---------------------------------------------------------------------------------------------------
# Kernel
# ---------------------------------------------------------------------------------------------------

def _scaled_sqdist(A: np.ndarray, B: np.ndarray, lengthscales: np.ndarray) -> np.ndarray:
    """(a - b)^T Lam^-1 (a - b) for all row pairs, Lam = diag(lengthscales^2), from the differences
    (no cancellation at inputs far from zero, see moment_matching.scaled_sqdist)."""
    return scaled_sqdist(A, B, lengthscales)


def se_kernel(A: np.ndarray, B: np.ndarray, lengthscales: np.ndarray, signal_var: float,
              grad: bool = False):
    """SE-ARD kernel k(a, b) = sf^2 exp(-1/2 (a-b)^T Lam^-1 (a-b)) ([R&W] eq. (5.1) with ARD).

    With grad=True also returns dK/d[log l_1..log l_D, log sf] as an array (D+1, len(A), len(B)):
    dK/dlog l_d = K o (a_d - b_d)^2 / l_d^2,  dK/dlog sf = 2 K.
    """
    K = signal_var * np.exp(-0.5 * _scaled_sqdist(A, B, lengthscales))
    if not grad:
        return K
    D = A.shape[1]
    dK = np.empty((D + 1,) + K.shape)
    for d in range(D):
        diff = (A[:, d][:, None] - B[:, d][None, :]) / lengthscales[d]
        dK[d] = K * diff**2
    dK[D] = 2.0 * K
    return K, dK


# ---------------------------------------------------------------------------------------------------
# Hyperparameter penalty (PILCO's curb, our formulation)
# ---------------------------------------------------------------------------------------------------

def curb_penalty(theta: np.ndarray, max_lengthscale_ratio: float, max_snr: float, power: int):
    """Smooth penalty keeping hyperparameters in a sane region, and its gradient w.r.t. theta.

    In normalised inputs (unit spread per dimension), with theta = [log l (D), log sf, log sn]:
        pen = sum_d (log l_d / log r_l)^p + ((log sf - log sn) / log r_snr)^p
    p even and large (30): nearly zero inside |log l_d| < log r_l and SNR < r_snr, a steep wall
    outside. It stops lengthscales from running off to "irrelevant" (or collapsing) and the noise from
    collapsing, the two causes of ill-conditioned kernel matrices and overconfident models.
    """
    D = theta.size - 2
    log_l, log_sf, log_sn = theta[:D], theta[D], theta[D + 1]
    a = log_l / math.log(max_lengthscale_ratio)
    b = (log_sf - log_sn) / math.log(max_snr)
    pen = float(np.sum(a**power) + b**power)
    g = np.zeros_like(theta)
    g[:D] = power * a ** (power - 1) / math.log(max_lengthscale_ratio)
    db = power * b ** (power - 1) / math.log(max_snr)
    g[D] += db
    g[D + 1] -= db
    return pen, g


# ---------------------------------------------------------------------------------------------------
# Full GP negative log marginal likelihood
# ---------------------------------------------------------------------------------------------------

def full_nlml(theta: np.ndarray, X: np.ndarray, y: np.ndarray, grad: bool = True):
    """Negative log marginal likelihood of one full GP and its gradient w.r.t. theta.

    -log p(y|X) = 1/2 y^T K^-1 y + sum log diag(L) + n/2 log 2pi,  K = K_f + sn^2 I = L L^T  ([R&W] (2.30)).
    d/dtheta_k = 1/2 tr((K^-1 - alpha alpha^T) dK/dtheta_k), alpha = K^-1 y  ([R&W] (5.9), sign flipped).
    """
    n, D = X.shape
    ell, sf2, sn2 = np.exp(theta[:D]), math.exp(2 * theta[D]), math.exp(2 * theta[D + 1])
    Kf = se_kernel(X, X, ell, sf2)
    L = robust_cholesky(Kf + sn2 * np.eye(n), "GP kernel matrix K + sn^2 I", _FIT_HINT)
    alpha = cho_solve((L, True), y)
    nlml = 0.5 * float(y @ alpha) + float(np.sum(np.log(np.diag(L)))) + 0.5 * n * _LOG_2PI
    if not grad:
        return nlml
    # The gradient needs every entry of K^-1 (the trace term); systems are never solved with it.
    Gamma = _inverse_from_cholesky(L) - np.outer(alpha, alpha)
    g = np.empty(D + 2)
    # dK/dlog l_d = Kf o (z_id - z_jd)^2 with z = x / l (se_kernel's grad), contracted without
    # forming the D matrices: sum_ij G_ij (z_id - z_jd)^2 = 2 (G 1)^T z_d^2 - 2 z_d^T G z_d, G = Gamma o Kf
    G = Gamma * Kf
    # the expanded contraction is translation invariant: centred inputs keep it free of cancellation
    Zs = (X - X.mean(0)) / ell
    g[:D] = (G.sum(1) @ Zs**2) - np.sum(Zs * (G @ Zs), axis=0)
    g[D] = np.sum(G)  # 1/2 tr(Gamma 2 Kf)
    g[D + 1] = sn2 * np.trace(Gamma)  # dK/dlog sn = 2 sn^2 I
    return nlml, g


# ---------------------------------------------------------------------------------------------------
# FITC
# ---------------------------------------------------------------------------------------------------

_PREDICT_BLOCK = 2048  # rows per block in predict()
_INDUCING_JITTER = 1e-6  # part of the FITC model: K_MM + 1e-6 sf^2 I, identical in training and prediction


@dataclass
class _FitcFactors:
    """Cholesky-based pieces of one FITC GP ([S&G]); shapes M inducing, N data."""

    Lm: np.ndarray  # chol(K_MM)
    V: np.ndarray  # Lm^-1 K_MN (M, N)
    lam: np.ndarray  # Lambda = diag(K_NN - Q_NN) + sn^2 (N,)
    LA: np.ndarray  # chol(I + V Lambda^-1 V^T)
    Knm: np.ndarray
    Kmm: np.ndarray


def _fitc_factors(Z, X, ell, sf2, sn2):
    M = Z.shape[0]
    # K_MM carries a fixed jitter of 1e-6 sf^2 (part of the model, so its gradient is exact)
    Kmm = se_kernel(Z, Z, ell, sf2) + _INDUCING_JITTER * sf2 * np.eye(M)
    Knm = se_kernel(X, Z, ell, sf2)
    Lm = robust_cholesky(Kmm, "FITC inducing-point kernel matrix K_MM", _FIT_HINT)
    V = _trsm(Lm, Knm.T, lower=True)
    # Lambda = diag(K_NN - Q_NN) + sn^2, Q_NN = K_NM K_MM^-1 K_MN = V^T V; clip round-off below 0
    lam = np.maximum(sf2 - np.sum(V**2, 0), 0.0) + sn2
    A = np.eye(M) + (V / lam) @ V.T
    LA = robust_cholesky(A, "FITC matrix I + V Lambda^-1 V^T", _FIT_HINT)
    return _FitcFactors(Lm=Lm, V=V, lam=lam, LA=LA, Knm=Knm, Kmm=Kmm)


def fitc_nlml(theta: np.ndarray, Z: np.ndarray, X: np.ndarray, y: np.ndarray, grad: bool = True):
    """FITC negative log marginal likelihood of one GP and its gradients w.r.t. theta and Z.

    Model ([S&G]): y ~ N(0, Q_NN + Lambda), Q_NN = K_NM K_MM^-1 K_MN, Lambda = diag(K_NN - Q_NN) + sn^2 I.
    With V = Lm^-1 K_MN and A = I + V Lambda^-1 V^T = LA LA^T (matrix determinant lemma / Woodbury):
        -log p = 1/2 (y^T Lambda^-1 y - |LA^-1 V Lambda^-1 y|^2) + 1/2 sum log Lambda + sum log diag LA + N/2 log 2pi.
    Gradient: dNLML = 1/2 tr(Gamma dKt), Kt = Q_NN + Lambda, Gamma = Kt^-1 - alpha alpha^T. Writing U = K_MM^-1 K_MN,
    dQ = dK_NM U + U^T dK_MN - U^T dK_MM U and dLambda = diag(dK_NN - dQ) + dsn^2, this collapses to
        dNLML = tr(U Gamma' dK_NM) - 1/2 tr(U Gamma' U^T dK_MM) + 1/2 sum_n gamma_n (dK_NN,nn + dsn^2),
    with gamma = diag(Gamma), Gamma' = Gamma - diag(gamma); all O(N M^2), never an N x N matrix.
    Returns nlml, or (nlml, d_theta (D+2,), d_Z (M, D)).
    """
    N, D = X.shape
    M = Z.shape[0]
    ell, sf2, sn2 = np.exp(theta[:D]), math.exp(2 * theta[D]), math.exp(2 * theta[D + 1])
    f = _fitc_factors(Z, X, ell, sf2, sn2)
    r = y / f.lam
    c = solve_triangular(f.LA, f.V @ r, lower=True)
    nlml = (0.5 * (float(y @ r) - float(c @ c)) + 0.5 * float(np.sum(np.log(f.lam)))
            + float(np.sum(np.log(np.diag(f.LA)))) + 0.5 * N * _LOG_2PI)
    if not grad:
        return nlml
    Vl = f.V / f.lam  # V Lambda^-1
    # A^-1 V Lambda^-1 through its half, Wh = LA^-1 V Lambda^-1: Vl^T A^-1 Vl = Wh^T Wh
    Wh = _trsm(f.LA, Vl, lower=True)
    T = _trsm(f.LA, Wh, lower=True, trans=True)  # A^-1 V Lambda^-1 (M, N)
    # alpha = Kt^-1 y = Lambda^-1 y - Lambda^-1 V^T A^-1 V Lambda^-1 y   (Woodbury)
    alpha = r - Vl.T @ solve_triangular(f.LA.T, c, lower=False)
    diag_Kt_inv = 1.0 / f.lam - np.einsum("mn,mn->n", Wh, Wh)
    gamma = diag_Kt_inv - alpha**2
    # U Gamma' with U = K_MM^-1 K_MN = Lm^-T V. Since V V^T Lambda^-1 = A - I, V Kt^-1 = A^-1 V Lambda^-1 = T,
    # so U Gamma' = Lm^-T (T - (V alpha) alpha^T - V diag(gamma)): one triangular solve, no M x M x N product.
    UG = _trsm(f.Lm, T - np.outer(f.V @ alpha, alpha) - f.V * gamma, lower=True, trans=True)
    U = _trsm(f.Lm, f.V, lower=True, trans=True)  # K_MM^-1 K_MN
    F_nm = UG.T  # dNLML/dK_NM
    F_mm = 0.5 * UG @ U.T
    F_mm = 0.5 * (F_mm + F_mm.T)  # -dNLML/dK_MM
    # Contract with the kernel derivatives without forming them (se_kernel's grad gives their form):
    # dK/dlog l_d = K o (a_d - b_d)^2 / l_d^2, dK/dlog sf = 2 K, dk(x, z)/dz_d = k (x_d - z_d) / l_d^2.
    Gn = F_nm * f.Knm
    Hm = F_mm * (f.Kmm - _INDUCING_JITTER * sf2 * np.eye(M))  # the jitter does not depend on l or Z
    centre = X.mean(0)  # the expanded contractions below are translation invariant; centring avoids cancellation
    Xs, Zs = (X - centre) / ell, (Z - centre) / ell
    g = np.empty(D + 2)
    # sum_nm Gn (x_nd - z_md)^2 / l_d^2 and sum_mm' Hm (z_md - z_m'd)^2 / l_d^2, expanded
    g[:D] = (Gn.sum(1) @ Xs**2 - 2.0 * np.sum(Xs * (Gn @ Zs), 0) + Gn.sum(0) @ Zs**2) \
        - 2.0 * (Hm.sum(1) @ Zs**2 - np.sum(Zs * (Hm @ Zs), 0))
    g[D] = 2.0 * np.sum(Gn) - 2.0 * np.sum(F_mm * f.Kmm)  # K_MM's jitter scales with sf^2 too
    g[D] += 0.5 * float(np.sum(gamma)) * 2.0 * sf2  # dK_NN,nn / dlog sf = 2 sf^2
    g[D + 1] = 0.5 * float(np.sum(gamma)) * 2.0 * sn2
    # Pseudo-inputs: K_NM through its second argument, K_MM through both.
    inv_l2 = 1.0 / ell**2
    Xc, Zc = X - centre, Z - centre
    dZ = (Gn.T @ Xc - Gn.sum(0)[:, None] * Zc) * inv_l2
    dZ -= 2.0 * (Hm @ Zc - Hm.sum(1)[:, None] * Zc) * inv_l2
    return nlml, g, dZ


# ---------------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OutputHyperparameters:
    """Learned hyperparameters of one output GP, in original units of X and Y."""

    lengthscales: np.ndarray  # (D,)
    signal_std: float
    noise_std: float


class GPDynamicsModel:
    """One SE-ARD GP per output dimension; FITC with shared pseudo-inputs above a data threshold.

    Shaped like a scikit-learn estimator: hyperparameters of the procedure in __init__, fit(X, Y)
    returns self, learned state ends in "_".

    Parameters
    ----------
    n_restarts : int >= 0
        Extra random restarts of the hyperparameter optimisation beyond the default start
        (scikit-learn's n_restarts_optimizer convention); the best penalised objective wins.
    max_iter : int >= 1
        L-BFGS-B iteration limit per start (full GP) and for the joint FITC optimisation.
    sparse_threshold : int
        Use FITC when the number of data N exceeds this. Default 1000: the full GP is exact and, at
        the sizes of this project (the hand: at most 11 rollouts x 16-40 steps = 176-440 points; the
        pendulum: 440), fast enough (bench/bench_pilco.py), whereas FITC fitted 5.5 nats worse on one
        of the four GPs of the 440-point workload (issue 12). PILCO's own switch (300 data) is a
        choice of its MATLAB run times, not of the method.
    n_inducing : int >= 1
        Number of FITC pseudo-inputs (shared by all outputs), capped at N (PILCO's 300 by default).
    prior_mean : "zero" | "data_mean" (PriorMean)
        The GP prior mean of the targets: zero (PILCO's, default) or the mean of the training
        targets (module docstring).
    noise_floor : float > 0
        Lower bound on each output's noise std, as a fraction of that target's std. It keeps
        K + sn^2 I well conditioned (the usual reason Cholesky fails in PILCO ports).
    max_lengthscale_ratio, max_snr, penalty_power
        The curb penalty (see `curb_penalty`).
    random_state : int | None
        Seed for restarts and the pseudo-input subset.
    warm_start : bool
        When True and the model is already fitted on data of the same dimensions, fit() starts the
        optimisation from the previous hyperparameters in original units (lengthscales, signal and
        noise std; re-expressed in the new data's normalisation) and FITC pseudo-inputs, instead of
        the default start; random restarts still follow. PILCO refits after every rollout, and the previous
        solution is usually close: this saves most of the L-BFGS-B iterations.
    fitc_training : "joint" | "full_gp_hyperparameters" (FitcTraining)
        Above sparse_threshold: "joint" (default) optimises the pseudo-inputs and every output's
        hyperparameters together on the FITC likelihood plus the curb, the hyperparameters started from
        a full GP on a random subset of sparse_threshold points (or the previous fit); "full_gp_hyperparameters"
        is pilco-matlab's train.m: the hyperparameters from a full GP on all N points (curb included),
        then only the pseudo-inputs on the FITC likelihood with those hyperparameters held.

    Fitted attributes: is_sparse_, kind_ (ModelKind), hyperparameters_ (list of OutputHyperparameters,
    original units), log_marginal_likelihood_ (E,) unpenalised log p(Y_a | X) in original target units
    (FITC: the FITC approximation), n_features_in_ (D), n_outputs_ (E), inducing_inputs_ (M, D) or None,
    n_iter_ (L-BFGS-B iterations of the last fit, all outputs and starts), prior_mean_ (E,) the prior
    mean used, n_psd_repairs_ (predictive covariances predict_moments had to clip to PSD since the fit).
    """

    def __init__(self, n_restarts: int = 2, max_iter: int = 200, sparse_threshold: int = 1000,
                 n_inducing: int = 300, noise_floor: float = 1e-3, max_lengthscale_ratio: float = 100.0,
                 max_snr: float = 500.0, penalty_power: int = 30, random_state: int | None = 0,
                 warm_start: bool = False, prior_mean: str | PriorMean = PriorMean.ZERO,
                 fitc_training: str | FitcTraining = FitcTraining.JOINT):
        self.prior_mean = prior_mean
        self.fitc_training = fitc_training
        self.n_restarts = n_restarts
        self.max_iter = max_iter
        self.sparse_threshold = sparse_threshold
        self.n_inducing = n_inducing
        self.noise_floor = noise_floor
        self.max_lengthscale_ratio = max_lengthscale_ratio
        self.max_snr = max_snr
        self.penalty_power = penalty_power
        self.random_state = random_state
        self.warm_start = warm_start

    # ----------------------------------------------------------------------------- validation
    def _check_params(self):
        def bad(name, value, allowed):
            raise ValueError(f"GPDynamicsModel: {name}={value!r} is invalid; allowed: {allowed}")

        if not isinstance(self.n_restarts, (int, np.integer)) or self.n_restarts < 0:
            bad("n_restarts", self.n_restarts, "an integer >= 0")
        if not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 1:
            bad("max_iter", self.max_iter, "an integer >= 1")
        if not isinstance(self.sparse_threshold, (int, np.integer)) or self.sparse_threshold < 1:
            bad("sparse_threshold", self.sparse_threshold, "an integer >= 1")
        if not isinstance(self.n_inducing, (int, np.integer)) or self.n_inducing < 1:
            bad("n_inducing", self.n_inducing, "an integer >= 1")
        if not (np.isfinite(self.noise_floor) and 0.0 < self.noise_floor < 1.0):
            bad("noise_floor", self.noise_floor, "a fraction of the target std in (0, 1), e.g. 1e-3")
        if not self.max_lengthscale_ratio > 1.0:
            bad("max_lengthscale_ratio", self.max_lengthscale_ratio, "a number > 1")
        if not self.max_snr > 1.0:
            bad("max_snr", self.max_snr, "a number > 1")
        if not isinstance(self.warm_start, (bool, np.bool_)):
            bad("warm_start", self.warm_start, "True or False")
        if not isinstance(self.penalty_power, (int, np.integer)) or self.penalty_power < 2 or self.penalty_power % 2:
            bad("penalty_power", self.penalty_power, "an even integer >= 2")
        try:
            PriorMean(self.prior_mean)
        except ValueError:
            bad("prior_mean", self.prior_mean, [k.value for k in PriorMean])
        try:
            FitcTraining(self.fitc_training)
        except ValueError:
            bad("fitc_training", self.fitc_training, [k.value for k in FitcTraining])

    @staticmethod
    def _normalisation(X, Y, prior_mean):
        """Input mean/std, target offset (the prior mean) and scale (RMS about it).

        A constant column keeps unit scale (nothing to learn from it)."""
        x_mean, x_std = X.mean(0), X.std(0)
        y_mean = np.asarray(prior_mean, dtype=float)
        y_std = np.sqrt(np.mean((Y - y_mean) ** 2, axis=0))
        x_std = np.where(x_std > 1e-12 * np.maximum(1.0, np.abs(x_mean)), x_std, 1.0)
        y_std = np.where(y_std > 1e-12 * np.maximum(1.0, np.abs(Y).max(0)), y_std, 1.0)
        return x_mean, x_std, y_mean, y_std

    @staticmethod
    def _check_data(X, Y):
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if X.ndim != 2 or Y.ndim != 2:
            raise ValueError(
                f"X and Y must be 2-D arrays (N, D) and (N, E), got shapes {X.shape} and {Y.shape}; "
                "reshape a single column with .reshape(-1, 1)"
            )
        if X.shape[0] != Y.shape[0]:
            raise ValueError(f"X has {X.shape[0]} rows but Y has {Y.shape[0]}; they must pair up row by row")
        if X.shape[0] < 2:
            raise ValueError(f"need at least 2 data points to fit a GP, got {X.shape[0]}")
        for name, A in (("X", X), ("Y", Y)):
            bad_rows = np.flatnonzero(~np.all(np.isfinite(A), axis=1))
            if bad_rows.size:
                raise ValueError(
                    f"{name} contains NaN or inf in {bad_rows.size} row(s), first at row {bad_rows[0]}; "
                    "drop those samples before fitting (nothing was changed)"
                )
        return X, Y

    def _check_fitted(self):
        if not hasattr(self, "kind_"):
            raise RuntimeError("GPDynamicsModel is not fitted yet; call fit(X, Y) first")

    # ----------------------------------------------------------------------------- fitting
    def fit(self, X, Y) -> GPDynamicsModel:
        """Fit one GP per column of Y (state differences) on inputs X (state, action)."""
        self._check_params()
        X, Y = self._check_data(X, Y)
        N, D = X.shape
        E = Y.shape[1]
        prior = np.zeros(E) if PriorMean(self.prior_mean) is PriorMean.ZERO else Y.mean(0)
        x_mean, x_std, y_mean, y_std = self._normalisation(X, Y, prior)
        Xn = (X - x_mean) / x_std
        Yn = (Y - y_mean) / y_std
        rng = np.random.default_rng(self.random_state)
        self._iterations = 0
        previous = None
        if self.warm_start and hasattr(self, "_theta") and self._theta.shape == (E, D + 2):
            previous = self._previous_theta_in(x_std, y_std)

        sparse = N > self.sparse_threshold
        M = min(self.n_inducing, N)
        if sparse:
            keep_large_blocks()  # the FITC training's ~1 MB temporaries: no page faults per evaluation (allocator.py)
        if sparse and FitcTraining(self.fitc_training) is FitcTraining.FULL_GP_HYPERPARAMETERS:
            theta = np.stack([self._optimise_full(Xn, Yn[:, a], rng, None if previous is None else previous[a])
                              for a in range(E)])
            Z = self._optimise_pseudo_inputs(Xn, Yn, theta, self._first_pseudo_inputs(Xn, M, x_mean, x_std, previous,
                                                                                      rng))
        elif sparse:
            if previous is not None:
                theta0 = previous
            else:
                # hyperparameters first from a full GP on a random subset (cheap, gives FITC a good start)
                sub = rng.choice(N, size=min(self.sparse_threshold, N), replace=False)
                theta0 = np.stack([self._optimise_full(Xn[sub], Yn[sub, a], rng) for a in range(E)])
            theta, Z = self._optimise_fitc(Xn, Yn, theta0, self._first_pseudo_inputs(Xn, M, x_mean, x_std, previous,
                                                                                     rng))
        else:
            theta = np.stack([self._optimise_full(Xn, Yn[:, a], rng, None if previous is None else previous[a])
                              for a in range(E)])
            Z = None

        self._install(Xn, Yn, theta, Z, (x_mean, x_std, y_mean, y_std))
        self.n_iter_ = self._iterations
        return self

    def _first_pseudo_inputs(self, Xn, M, x_mean, x_std, previous, rng) -> np.ndarray:
        """The previous fit's pseudo-inputs (warm start, normalised anew), else M random data points."""
        if previous is not None and getattr(self, "inducing_inputs_", None) is not None \
                and self.inducing_inputs_.shape == (M, Xn.shape[1]):
            return (self.inducing_inputs_ - x_mean) / x_std
        return Xn[rng.choice(Xn.shape[0], size=M, replace=False)]

    def _optimise_pseudo_inputs(self, X, Y, theta, Z0) -> np.ndarray:
        """L-BFGS-B over the shared pseudo-inputs alone, the hyperparameters held (sum of the FITC NLMLs)."""
        def objective(v):
            Z = v.reshape(Z0.shape)
            total, gZ = 0.0, np.zeros_like(Z)
            for a in range(theta.shape[0]):
                nl, _, gz = fitc_nlml(theta[a], Z, X, Y[:, a])
                total += nl
                gZ += gz
            return total, gZ.ravel()

        res = minimize(objective, Z0.ravel(), jac=True, method="L-BFGS-B", options={"maxiter": int(self.max_iter)})
        self._iterations += int(res.nit)
        return res.x.reshape(Z0.shape)

    def _previous_theta_in(self, x_std, y_std) -> np.ndarray:
        """The fitted hyperparameters (original units) as log-parameters in a new normalisation.

        theta is normalised by the data's spread (l_n = l / x_std, sf_n = sf / y_std, sn_n = sn / y_std);
        new data bring a new spread, so the previous fit's theta itself would be other hyperparameters."""
        D = self.n_features_in_
        theta = self._theta.copy()
        theta[:, :D] += np.log(self._x_std) - np.log(x_std)
        theta[:, D:] += (np.log(self._y_std) - np.log(y_std))[:, None]
        return theta

    @classmethod
    def from_hyperparameters(cls, X, Y, log_hyp, prior_mean="zero", inducing_inputs=None, **params
                             ) -> GPDynamicsModel:
        """A model on data (X, Y) with given hyperparameters, without fitting (e.g. trained elsewhere).

        log_hyp (E, D+2): per output pilco-matlab's dynmodel.hyp column, [log l_1..log l_D, log sf,
        log sn] in original units of X and Y (pass hyp.T of a D+2 x E MATLAB array). prior_mean: "zero"
        (pilco-matlab's), "data_mean", or the prior mean itself, (E,) numbers. inducing_inputs (M, D):
        a FITC model on those pseudo-inputs; None: the full GP. Other keyword arguments are the
        constructor's (they matter for a later fit()). The posterior is exactly the GP's with these
        hyperparameters; log_marginal_likelihood_ is evaluated, n_iter_ is 0.
        """
        model = cls(**params)
        X, Y = cls._check_data(X, Y)
        N, D = X.shape
        E = Y.shape[1]
        log_hyp = np.asarray(log_hyp, dtype=float)
        if log_hyp.shape != (E, D + 2) or not np.all(np.isfinite(log_hyp)):
            raise ValueError(f"log_hyp must be finite with shape ({E}, {D + 2}) = (outputs, [log l_1..log l_{D}, "
                             f"log sf, log sn]), got {log_hyp.shape}; a pilco-matlab dynmodel.hyp is (D+2, E): pass .T")
        if isinstance(prior_mean, (str, PriorMean)):
            try:
                kind = PriorMean(prior_mean)
            except ValueError:
                raise ValueError(f"prior_mean must be one of {[k.value for k in PriorMean]} or {E} numbers, "
                                 f"got {prior_mean!r}") from None
            model.prior_mean = kind
            prior = np.zeros(E) if kind is PriorMean.ZERO else Y.mean(0)
        else:
            prior = np.asarray(prior_mean, dtype=float).reshape(-1)
            if prior.shape != (E,) or not np.all(np.isfinite(prior)):
                raise ValueError(f"prior_mean must be one of {[k.value for k in PriorMean]} or {E} finite numbers, "
                                 f"got {prior_mean!r}")
        x_mean, x_std, y_mean, y_std = cls._normalisation(X, Y, prior)
        theta = log_hyp.copy()
        theta[:, :D] -= np.log(x_std)
        theta[:, D:] -= np.log(y_std)[:, None]
        Z = None
        if inducing_inputs is not None:
            Zr = np.asarray(inducing_inputs, dtype=float)
            if Zr.ndim != 2 or Zr.shape[1] != D or not np.all(np.isfinite(Zr)):
                raise ValueError(f"inducing_inputs must be finite with shape (M, {D}), got {Zr.shape}")
            Z = (Zr - x_mean) / x_std
        model._install((X - x_mean) / x_std, (Y - y_mean) / y_std, theta, Z, (x_mean, x_std, y_mean, y_std))
        model.n_iter_ = 0
        return model

    def _install(self, Xn, Yn, theta, Z, normalisation):
        """Build the predictor and set every fitted attribute; nothing is replaced if a step fails."""
        N, D = Xn.shape
        E = Yn.shape[1]
        sparse = Z is not None
        x_mean, x_std, y_mean, y_std = normalisation
        summary, chol = self._build_predictor(Xn, Yn, theta, Z)
        lml = np.empty(E)
        for a in range(E):
            nl = (fitc_nlml(theta[a], Z, Xn, Yn[:, a], grad=False) if sparse
                  else full_nlml(theta[a], Xn, Yn[:, a], grad=False))
            lml[a] = -nl - N * math.log(y_std[a])  # change of variables y = y_mean + y_std t

        # everything succeeded: only now replace the fitted state (a failed refit keeps the old model)
        self._summary, self._chol = summary, chol
        self._x_mean, self._x_std, self._y_mean, self._y_std = x_mean, x_std, y_mean, y_std
        self.prior_mean_ = np.asarray(y_mean, dtype=float).copy()
        self._theta = theta
        self.log_marginal_likelihood_ = lml
        self.n_psd_repairs_ = 0
        self.kind_ = ModelKind.FITC if sparse else ModelKind.FULL
        self.is_sparse_ = sparse
        self.n_features_in_ = D
        self.n_outputs_ = E
        self.inducing_inputs_ = None if Z is None else Z * x_std + x_mean
        self.hyperparameters_ = [
            OutputHyperparameters(lengthscales=np.exp(theta[a, :D]) * x_std,
                                  signal_std=float(np.exp(theta[a, D]) * y_std[a]),
                                  noise_std=float(np.exp(theta[a, D + 1]) * y_std[a]))
            for a in range(E)
        ]

    def _bounds(self, D):
        # Hard bounds are wide safety rails; the curb penalty does the real work. The noise floor is hard.
        return [(math.log(1e-3), math.log(1e3))] * D + [(math.log(1e-3), math.log(1e3)),
                                                       (math.log(self.noise_floor), math.log(10.0))]

    def _start(self, D, rng, random: bool):
        # default start: unit lengthscales (data spread), unit signal, noise 10% of the target std
        theta = np.concatenate([np.zeros(D), [0.0, math.log(0.1)]])
        if random:
            theta = theta + np.concatenate([rng.normal(0.0, 1.0, D), rng.normal(0.0, 0.5, 1), rng.normal(0.0, 1.0, 1)])
        lo, hi = np.array(self._bounds(D)).T
        return np.clip(theta, lo + 1e-9, hi - 1e-9)

    def _objective_full(self, theta, X, y):
        nlml, g = full_nlml(theta, X, y)
        pen, gp = curb_penalty(theta, self.max_lengthscale_ratio, self.max_snr, self.penalty_power)
        return nlml + pen, g + gp

    def _optimise_full(self, X, y, rng, first_start=None) -> np.ndarray:
        D = X.shape[1]
        lo, hi = np.array(self._bounds(D)).T
        best = None
        for k in range(1 + self.n_restarts):
            if k == 0 and first_start is not None:
                theta0 = np.clip(first_start, lo + 1e-9, hi - 1e-9)
            else:
                theta0 = self._start(D, rng, random=k > 0)
            res = minimize(self._objective_full, theta0, args=(X, y), jac=True, method="L-BFGS-B",
                           bounds=self._bounds(D), options={"maxiter": int(self.max_iter)})
            self._iterations += int(res.nit)
            if np.isfinite(res.fun) and (best is None or res.fun < best.fun):
                best = res
        if best is None:
            raise RuntimeError(f"hyperparameter optimisation produced no finite objective. {_FIT_HINT}")
        return best.x

    def _optimise_fitc(self, X, Y, theta0, Z0):
        """Joint L-BFGS-B over shared pseudo-inputs and every output's hyperparameters (FITC NLML + curb)."""
        E, P = theta0.shape
        M, D = Z0.shape

        def unpack(v):
            return v[: M * D].reshape(M, D), v[M * D:].reshape(E, P)

        def objective(v):
            Z, theta = unpack(v)
            total, gZ, gT = 0.0, np.zeros_like(Z), np.zeros_like(theta)
            for a in range(E):
                nl, gt, gz = fitc_nlml(theta[a], Z, X, Y[:, a])
                pen, gp = curb_penalty(theta[a], self.max_lengthscale_ratio, self.max_snr, self.penalty_power)
                total += nl + pen
                gT[a] = gt + gp
                gZ += gz
            return total, np.concatenate([gZ.ravel(), gT.ravel()])

        bounds = [(None, None)] * (M * D) + self._bounds(D) * E
        v0 = np.concatenate([Z0.ravel(), theta0.ravel()])
        lo = np.array([b[0] if b[0] is not None else -np.inf for b in bounds])
        hi = np.array([b[1] if b[1] is not None else np.inf for b in bounds])
        v0 = np.clip(v0, lo + 1e-9, hi - 1e-9)
        res = minimize(objective, v0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": int(self.max_iter)})
        self._iterations += int(res.nit)
        return unpack(res.x)[::-1]

    def _build_predictor(self, Xn, Yn, theta, Z):
        """beta_a, W_a (see moment_matching.SEGPSummary) and Cholesky factors for each output."""
        E = theta.shape[0]
        D = Xn.shape[1]
        support = Xn if Z is None else Z
        n = support.shape[0]
        beta = np.empty((E, n))
        W = np.empty((E, n, n))
        chol = []
        for a in range(E):
            ell, sf2, sn2 = np.exp(theta[a, :D]), math.exp(2 * theta[a, D]), math.exp(2 * theta[a, D + 1])
            if Z is None:
                K = se_kernel(Xn, Xn, ell, sf2) + sn2 * np.eye(n)
                L = robust_cholesky(K, "GP kernel matrix K + sn^2 I", _FIT_HINT)
                beta[a] = cho_solve((L, True), Yn[:, a])  # beta = K^-1 y  ([R&W] Alg. 2.1)
                # moment matching needs all of W = K^-1 (the E[var] trace term); from the factor, once per fit
                W[a] = _inverse_from_cholesky(L)
                chol.append((L,))
            else:
                f = _fitc_factors(Z, Xn, ell, sf2, sn2)
                # FITC ([S&G]): Sigma_M = K_MM + K_MN Lambda^-1 K_NM = Lm A Lm^T,
                # beta = Sigma_M^-1 K_MN Lambda^-1 y,  W = K_MM^-1 - Sigma_M^-1
                c = solve_triangular(f.LA, f.V @ (Yn[:, a] / f.lam), lower=True)
                beta[a] = solve_triangular(f.Lm.T, solve_triangular(f.LA.T, c, lower=False), lower=False)
                Lm_inv = solve_triangular(f.Lm, np.eye(n), lower=True)
                LA_inv_Lm_inv = solve_triangular(f.LA, Lm_inv, lower=True)
                W[a] = Lm_inv.T @ Lm_inv - LA_inv_Lm_inv.T @ LA_inv_Lm_inv
                chol.append((f.Lm, f.LA))
            W[a] = 0.5 * (W[a] + W[a].T)
        lengthscales, signal_var = np.exp(theta[:, :D]), np.exp(2 * theta[:, D])
        summary = SEGPSummary(support=support, beta=beta, W=W, lengthscales=lengthscales, signal_var=signal_var,
                              pair_weights=pair_weights(support, beta, W, lengthscales, signal_var),
                              W_factors=tuple(chol))
        return summary, chol

    # ----------------------------------------------------------------------------- prediction
    def predict(self, Xs):
        """Posterior mean and LATENT variance (no observation noise) at deterministic inputs.

        Xs (n, D) -> mean (n, E), var (n, E), original units. Add hyperparameters_[a].noise_std**2 for
        the variance of a new noisy observation.
        """
        self._check_fitted()
        Xs = np.asarray(Xs, dtype=float)
        if Xs.ndim != 2 or Xs.shape[1] != self.n_features_in_:
            raise ValueError(f"Xs must have shape (n, {self.n_features_in_}), got {Xs.shape}")
        if not np.all(np.isfinite(Xs)):
            raise ValueError("Xs contains NaN or inf")
        Zs = (Xs - self._x_mean) / self._x_std
        mean = np.empty((Zs.shape[0], self.n_outputs_))
        var = np.empty_like(mean)
        # blocks of rows keep the (rows x n) kernel matrices in cache for large query sets
        for start in range(0, Zs.shape[0], _PREDICT_BLOCK):
            rows = slice(start, start + _PREDICT_BLOCK)
            mean[rows], var[rows] = self._predict_normalised(Zs[rows])
        var = np.maximum(var, 0.0)
        return mean * self._y_std + self._y_mean, var * self._y_std**2

    def _predict_normalised(self, Zs):
        g = self._summary
        mean = np.empty((Zs.shape[0], self.n_outputs_))
        var = np.empty_like(mean)
        for a in range(self.n_outputs_):
            ks = se_kernel(Zs, g.support, g.lengthscales[a], g.signal_var[a])
            mean[:, a] = ks @ g.beta[a]  # [R&W] (2.25)
            if not self.is_sparse_:
                v = solve_triangular(self._chol[a][0], ks.T, lower=True)
                var[:, a] = g.signal_var[a] - np.sum(v**2, 0)  # [R&W] (2.26)
            else:
                Lm, LA = self._chol[a]
                v = solve_triangular(Lm, ks.T, lower=True)
                w = solve_triangular(LA, v, lower=True)
                # sf^2 - k^T K_MM^-1 k + k^T Sigma_M^-1 k  ([S&G] predictive variance, latent)
                var[:, a] = g.signal_var[a] - np.sum(v**2, 0) + np.sum(w**2, 0)
        return mean, var

    def predict_moments(self, m, s, grad: bool = True) -> MomentResult:
        """Exact moments of the latent f(x) for x ~ N(m, s) (original units), see moment_matching.

        Returns MomentResult with M (E,), S (E, E) (latent: no observation noise), C = cov[x, f] (D, E)
        (the plain covariance, not PILCO's s^-1-scaled one) and, when grad, the derivatives
        dM_dm (E,D), dM_ds (E,D,D), dS_dm (E,E,D), dS_ds (E,E,D,D), dC_dm (D,E,D), dC_ds (D,E,D,D).
        Derivatives w.r.t. s are symmetric in their last two indices: for a symmetric perturbation
        ds, dF = sum_ij dF_ds[..., i, j] ds_ij.
        """
        self._check_fitted()
        m, s = check_gaussian_input(m, s, self.n_features_in_)
        mu = (m - self._x_mean) / self._x_std
        Sigma = s / np.outer(self._x_std, self._x_std)
        r = gaussian_moments(self._summary, mu, Sigma, grad=grad)
        # The variances are computed in a stable form (moment_matching), so S is PSD up to round-off
        # of its off-diagonal covariances; any negative eigenvalue left is clipped to 0 and counted
        # (n_psd_repairs_, reported per policy update), the derivatives are those of the formula.
        lam, V = np.linalg.eigh(r.S)
        if lam[0] < 0.0:
            self.n_psd_repairs_ += 1
            S = (V * np.maximum(lam, 0.0)) @ V.T
            r = dataclasses.replace(r, S=0.5 * (S + S.T))
        return to_original_units(r, self._x_std, self._y_std, self._y_mean)
