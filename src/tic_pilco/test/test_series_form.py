"""The compiled kernel's short forms (native/mm_pairs.c) against an extended-precision sum written here.

Plain pytest, no ROS. Two forms replace the entry-by-entry exp when the exponents are small:
* the series form of an exp pair without weights (series_pair): sum_ij a_i e^z_ij b_j and its derivative
  sums from monomial features, never forming the n x n matrix;
* the short Taylor polynomial of expm1 in the ratio (diagonal) pairs.
The oracle is numpy in long double (64-bit mantissa where the platform has it), built directly from the
definitions in native_kernel.moments' docstring: left_i = [Lm nu_i, cl + nu_i^T Ql nu_i, 1], right_j =
[Rm nu_j, 1, cr + nu_j^T Qr nu_j], z_ij = left_i . right_j, G_ij = a_i W_ij e^z_ij b_j, u_ij = am o nu_i +
bm o nu_j. It shares no code with the kernel. Tolerance: 1e-13 of the sum of absolute values of the
terms (the rounding of a double sum of such terms is ~n eps of it; the forms' truncation is below 2^-53
per entry by construction).
"""

import numpy as np
import pytest

from tic_pilco import native_kernel

pytestmark = pytest.mark.skipif(not native_kernel.available(),
                                reason="compiled kernel not built (scripts/setup.sh needs gcc)")

LD = np.longdouble


def _oracle(nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, a, b, W=None, ratio=False):
    """S, sumG, sumu, U2 and the matching sums of absolute values, in long double."""
    nu = nu.astype(LD)
    left = np.c_[nu @ Lm.T.astype(LD), cl + np.einsum("id,de,ie->i", nu, Ql.astype(LD), nu), np.ones(len(nu), LD)]
    right = np.c_[nu @ Rm.T.astype(LD), np.ones(len(nu), LD), cr + np.einsum("id,de,ie->i", nu, Qr.astype(LD), nu)]
    z = left @ right.T
    w = np.ones_like(z) if W is None else W.astype(LD)
    ab = a.astype(LD)[:, None] * w * b.astype(LD)[None, :]
    G = ab * np.exp(z)
    S = (ab * np.expm1(z)).sum() if ratio else G.sum()
    S_abs = np.abs(ab * (np.expm1(z) if ratio else np.exp(z))).sum()
    u = am.astype(LD) * nu[:, None, :] + bm.astype(LD) * nu[None, :, :]          # (n, n, D)
    sumu = np.einsum("ij,ijd->d", G, u)
    U2 = np.einsum("ij,ijd,ije->de", G, u, u)
    absG = np.abs(G)
    return (S, G.sum(), sumu, U2), (S_abs, absG.sum(), np.einsum("ij,ijd->d", absG, np.abs(u)),
                                    np.einsum("ij,ijd,ije->de", absG, np.abs(u), np.abs(u)))


def _pair(rng, n, D, cross, signed):
    """One exp pair's factors: a cross term of size ~cross, negative semi-definite row/column forms."""
    nu = rng.normal(size=(n, D))
    Lm = cross * rng.normal(size=(D, D)) / D
    Rm = rng.normal(size=(D, D)) / D
    A, B = rng.normal(size=(2, D, D))
    Ql, Qr = -0.1 * A @ A.T / D, -0.1 * B @ B.T / D
    cl, cr = rng.uniform(-1.0, 1.0), 0.0
    am, bm = rng.uniform(0.2, 0.8, (2, D))
    a, b = (rng.normal(size=(2, n)) if signed else rng.uniform(0.5, 1.5, (2, n)))
    return nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, a, b


def _kernel(nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, a, b, flag, grad, W=None, series=True, series_factors=None):
    n, D = nu.shape
    weights = np.zeros((0, n, n)) if W is None else W[None]
    deg = np.zeros(1, dtype=np.intc)
    out = native_kernel.moments(nu, Lm[None], Ql[None], np.array([cl]), Rm[None], Qr[None], np.array([cr]),
                                am[None], bm[None], weights, a[None], b[None], np.array([flag]), grad,
                                series=series, degrees_out=deg,
                                series_factors=None if series_factors is None
                                else (series_factors[0][None], series_factors[1][None]))
    S, sumG, sumu, U2 = out
    return (S[0],) if not grad else (S[0], sumG[0], sumu[0], U2[0]), int(deg[0])


def _check(got, ref, ref_abs, what):
    for k, (g, r, s) in enumerate(zip(got, ref, ref_abs, strict=False)):
        err = float(np.max(np.abs(np.asarray(g, dtype=LD) - r)))
        tol = 1e-13 * float(np.max(s))
        assert err <= tol, f"{what}, output {k}: error {err:.3g} against tolerance {tol:.3g}"


@pytest.mark.parametrize("n, D, cross, signed, seed", [(90, 3, 1e-6, False, 0), (300, 7, 1e-6, False, 1),
                                                       (250, 5, 1e-5, True, 2), (400, 7, 3e-5, True, 3)])
def test_series_form_of_an_exp_pair_against_extended_precision(n, D, cross, signed, seed):
    rng = np.random.default_rng(seed)
    f = _pair(rng, n, D, cross, signed)
    ref, ref_abs = _oracle(*f)
    for grad in (False, True):
        got, deg = _kernel(*f, native_kernel.UNWEIGHTED, grad)
        assert deg >= 0, f"small cross term ({cross}) but the kernel did not take the series form"
        _check(got, ref, ref_abs, f"series degree {deg}, grad={grad}")
        direct, deg_direct = _kernel(*f, native_kernel.UNWEIGHTED, grad, series=False)
        assert deg_direct == -1
        _check(direct, ref, ref_abs, f"entry-by-entry pass, grad={grad}")


def test_series_degree_grows_with_the_cross_term_and_stops_where_it_would_not_pay():
    rng = np.random.default_rng(5)
    degrees = []
    for cross in (1e-12, 1e-7, 1e-4, 1e-2, 1.0):
        f = _pair(np.random.default_rng(7), 400, 4, cross, False)
        degrees.append(_kernel(*f, native_kernel.UNWEIGHTED, True)[1])
    assert degrees[:3] == sorted(degrees[:3]) and degrees[0] >= 0 and degrees[2] > degrees[0], degrees
    assert degrees[-1] == -1, f"a cross term of order 1 must use the pass, degrees {degrees}"
    # a large cross term through the pass is still right
    f = _pair(rng, 80, 3, 1.0, True)
    ref, ref_abs = _oracle(*f)
    got, deg = _kernel(*f, native_kernel.UNWEIGHTED, True)
    assert deg == -1
    _check(got, ref, ref_abs, "order-1 cross term")


def test_any_factors_of_the_cross_term_give_the_same_sums():
    """Any Lb = T Lm, Rb = T^-T Rm has Lb^T Rb = Lm^T Rm: the series must not depend on the choice."""
    rng = np.random.default_rng(9)
    f = _pair(rng, 300, 6, 1e-6, True)
    nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, a, b = f
    T = rng.normal(size=(6, 6)) + 3 * np.eye(6)
    series_factors = (T @ Lm, np.linalg.solve(T.T, Rm))
    ref, ref_abs = _oracle(*f)
    got, deg = _kernel(*f, native_kernel.UNWEIGHTED, True, series_factors=series_factors)
    assert deg >= 0
    _check(got, ref, ref_abs, "other factors")


@pytest.mark.parametrize("n, D, scale, seed", [(77, 3, 1e-8, 0), (150, 7, 1e-5, 1), (96, 5, 3e-3, 2)])
def test_short_expm1_polynomial_of_a_ratio_pair_against_extended_precision(n, D, scale, seed):
    """A symmetric weighted ratio pair with small exponents (a nearly deterministic input): the kernel's
    short polynomial (reported as degree -1 - p) against long double expm1, with signed weights."""
    rng = np.random.default_rng(seed)
    nu = rng.normal(size=(n, D))
    T = rng.normal(size=(D, D)) / D
    kappa = scale * rng.uniform(0.5, 1.0, D)
    Lm, Rm = kappa[:, None] * T, T
    rho = -scale**2 * rng.uniform(0.1, 0.5, D)
    Ql = Qr = (T.T * rho) @ T
    c0 = scale * rng.uniform(0.5, 2.0)
    am = bm = np.full(D, 0.5)
    q = rng.uniform(0.2, 1.0, n)
    beta = rng.normal(size=n)
    K = rng.normal(size=(n, n))
    W = np.outer(beta, beta) - (K + K.T) / 2                  # symmetric, like beta beta^T - K^-1
    ref, ref_abs = _oracle(nu, Lm, Ql, c0, Rm, Qr, 0.0, am, bm, q, q, W=W, ratio=True)
    flag = native_kernel.RATIO | native_kernel.SYMMETRIC
    for grad in (False, True):
        got, deg = _kernel(nu, Lm, Ql, c0, Rm, Qr, 0.0, am, bm, q, q, flag, grad, W=W)
        assert deg < -1, f"exponents of order {scale} but the full exp routine was used (degree report {deg})"
        _check(got, ref, ref_abs, f"short polynomial of degree {-1 - deg}, grad={grad}")
        full, deg_full = _kernel(nu, Lm, Ql, c0, Rm, Qr, 0.0, am, bm, q, q, flag, grad, W=W, series=False)
        assert deg_full == -1
        _check(full, ref, ref_abs, f"full exp routine, grad={grad}")
