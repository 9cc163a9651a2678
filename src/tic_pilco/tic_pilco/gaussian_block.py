"""The Gaussian-integral building block shared by the RBF policy and the saturating costs.

For x ~ N(m, s) and an unnormalised Gaussian bump k(x) = exp(-1/2 (x - c)^T L^-1 (x - c)) with
a diagonal L, the expectation is closed form (Deisenroth & Rasmussen 2011, eq. (14)/(21); the
TPAMI 2015 paper's eq. (25), where the same integral gives the saturating cost):

    G = E[k(x)] = |I + s L^-1|^(-1/2) exp(-1/2 nu^T (L + s)^-1 nu),   nu = m - c.      (G)

With Q = L + s and a = Q^-1 nu, log G = 1/2 log|L| - 1/2 log|Q| - 1/2 nu^T a, so

    dG/dm = -G a,        dG/dc = G a,        dG/ds = 1/2 G (a a^T - Q^-1),
    dG/dL_dd = 1/2 G (1 / L_dd - Q^-1_dd + a_d^2).

With a full positive semi-definite weight matrix W in place of L^-1 (PILCO's lossSat.m: the cost
on any linear combination of the inputs, W = C^T C / w^2, possibly singular), write W = R R
(R = W^1/2, symmetric PSD) and Q = I + R s R (positive definite even for a singular W):

    G = E[exp(-1/2 (x - c)^T W (x - c))] = |Q|^(-1/2) exp(-1/2 nu^T a),  a = R Q^-1 R nu,       (GW)
    dG/dm = -G a,        dG/ds = 1/2 G (a a^T - R Q^-1 R),

which is (G) with (L + s)^-1 = R Q^-1 R when W = L^-1 (`evaluate_weighted`).

All derivatives with respect to the matrix s are full partial derivatives of the formula with s
treated as a general matrix: contracted with any symmetric perturbation they give the exact
directional derivative, which is the convention used throughout tic_pilco.
Pure numpy/scipy, no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs


class NotPositiveDefiniteError(np.linalg.LinAlgError):
    """A matrix that must be positive definite (an input covariance plus a width) is not."""


def cholesky(matrix: np.ndarray, what: str):
    """Cholesky factor of a symmetric positive-definite matrix, with an error that names it.

    Returns (c, True) as scipy.linalg.cho_factor(matrix, lower=True) does (the same LAPACK potrf, the
    same numbers), for cho_solve below or scipy's. LAPACK is called directly: these matrices are D x D
    (D <= ~10) and scipy's wrappers cost ~20 us per call, several times the factorisation, at
    several calls per predicted step.
    """
    matrix = np.asarray(matrix, dtype=float)
    info = -1
    if matrix.ndim == 2 and matrix.shape[0] == matrix.shape[1] and np.isfinite(matrix).all():
        c, info = dpotrf(matrix, lower=1, clean=0)
    if info != 0:
        raise NotPositiveDefiniteError(
            f"{what} is not positive definite (eigenvalues {np.linalg.eigvalsh(0.5 * (matrix + matrix.T))}); "
            "check that the input covariance is symmetric positive semi-definite and finite")
    return c, True


def cho_solve(factor, b: np.ndarray) -> np.ndarray:
    """A^-1 b from `cholesky(A)` (LAPACK potrs, as scipy.linalg.cho_solve, without its wrapper)."""
    c, lower = factor
    x, info = dpotrs(c, b, lower=int(lower))
    if info != 0:
        raise ValueError(f"cho_solve: LAPACK potrs failed (info {info})")
    return x


@dataclass(frozen=True)
class GaussianBlock:
    """G (eq. (G)) for one covariance s and many centres c_i sharing the width matrix L = diag(widths_sq).

    Attributes: value (n,), a (n, D) = Q^-1 (m - c_i), q_inv (D, D) = Q^-1 (needed explicitly as a
    term of dG/ds; obtained by a Cholesky solve, never by an inverse). From `evaluate_weighted`
    (eq. (GW)): a = R Q^-1 R (m - c_i), q_inv = R Q^-1 R, widths_sq None.
    """

    value: np.ndarray
    a: np.ndarray
    q_inv: np.ndarray
    widths_sq: np.ndarray

    @classmethod
    def evaluate(cls, m: np.ndarray, s: np.ndarray, centres: np.ndarray,
                 widths_sq: np.ndarray) -> GaussianBlock:
        dim = m.shape[0]
        factor = cholesky(np.diag(widths_sq) + s, "width matrix L + input covariance s")
        nu = m[None, :] - centres                                   # (n, D)
        a = cho_solve(factor, nu.T).T                              # (n, D), a_i = Q^-1 nu_i
        log_det_q = 2.0 * np.sum(np.log(np.diag(factor[0])))
        log_value = 0.5 * np.sum(np.log(widths_sq)) - 0.5 * log_det_q - 0.5 * np.sum(nu * a, axis=1)
        q_inv = cho_solve(factor, np.eye(dim))
        return cls(value=np.exp(log_value), a=a, q_inv=0.5 * (q_inv + q_inv.T), widths_sq=widths_sq)

    @classmethod
    def evaluate_weighted(cls, m: np.ndarray, s: np.ndarray, centres: np.ndarray,
                          weight_root: np.ndarray) -> GaussianBlock:
        """Eq. (GW) with W = weight_root @ weight_root (R symmetric PSD, e.g. from `weight_root`)."""
        R = weight_root
        dim = m.shape[0]
        factor = cholesky(np.eye(dim) + R @ s @ R, "I + W^1/2 s W^1/2 (weight matrix and input covariance)")
        nu = m[None, :] - centres
        Rnu = nu @ R
        a = cho_solve(factor, Rnu.T).T @ R                         # R Q^-1 R nu_i (R symmetric)
        log_det_q = 2.0 * np.sum(np.log(np.diag(factor[0])))
        log_value = -0.5 * log_det_q - 0.5 * np.sum(nu * a, axis=1)
        q_inv = R @ cho_solve(factor, R)
        return cls(value=np.exp(log_value), a=a, q_inv=0.5 * (q_inv + q_inv.T), widths_sq=None)

    def d_m(self) -> np.ndarray:
        """dG_i/dm, (n, D)."""
        return -self.value[:, None] * self.a

    def d_s(self) -> np.ndarray:
        """dG_i/ds, (n, D, D)."""
        outer = self.a[:, :, None] * self.a[:, None, :]
        return 0.5 * self.value[:, None, None] * (outer - self.q_inv[None])

    def d_log_width(self) -> np.ndarray:
        """dG_i/d log(l_d) where L_dd = l_d^2 (so d/dlog l = 2 L_dd d/dL_dd), (n, D)."""
        if self.widths_sq is None:
            raise ValueError("d_log_width needs diagonal widths; this block was built from a full weight matrix")
        lam = self.widths_sq
        return self.value[:, None] * (1.0 - lam * np.diag(self.q_inv)[None, :] + lam[None, :] * self.a ** 2)


def weight_root(W, what: str = "weight matrix W") -> np.ndarray:
    """R = W^1/2 of a symmetric positive semi-definite W (eigen-decomposition), with a clear error otherwise."""
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] != W.shape[1] or not np.all(np.isfinite(W)):
        raise ValueError(f"{what} must be a finite square matrix, got shape {W.shape}")
    scale = max(float(np.max(np.abs(W))), np.finfo(float).tiny)
    if np.max(np.abs(W - W.T)) > 1e-12 * scale:
        raise ValueError(f"{what} must be symmetric (max |W - W^T| = {np.max(np.abs(W - W.T)):.3g})")
    lam, V = np.linalg.eigh(0.5 * (W + W.T))
    if lam[0] < -1e-12 * scale:
        raise ValueError(f"{what} must be positive semi-definite (smallest eigenvalue {lam[0]:.3g})")
    R = (V * np.sqrt(np.maximum(lam, 0.0))) @ V.T
    return 0.5 * (R + R.T)
