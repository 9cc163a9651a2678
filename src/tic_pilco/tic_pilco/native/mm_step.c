/* The rest of one moment-matching call in C: everything moment_matching.gaussian_moments does around the
 * output pairs' n x n work (mm_pairs.c, tic_mm_moments), so that a compiled call is one ctypes call.
 *
 * C99 and libm only; built into the same libtic_mm.so as mm_pairs.c by scripts/setup.sh (same flags, no
 * -ffast-math). The numpy code of moment_matching.py is the oracle (test_native_step.py). What is here,
 * in the order of gaussian_moments (module docstring of moment_matching.py for the formulas):
 *   - per output a: the eigen-decomposition of S~_a = Lam_a^-1/2 Sigma Lam_a^-1/2 (cyclic Jacobi: D is
 *     small, and the moments do not depend on the eigenbasis, only the rounding does), B_a^-1, the whitened
 *     offsets v_ai, w_ai = B_a^-1 nu_i, q_ai, M_a, g_a = dM_a/dmu and C = Sigma g^T;
 *   - the factors of every output pair (diagonal pairs: ratio or bounded-exponent form; off-diagonal:
 *     Cholesky of Sigma + P^-1 for the log-determinant and its inverse), the stable variance's
 *     q^T W q = |L1^-1 q|^2 - |L2^-1 L1^-1 q|^2 (forward substitution on the caller's factors, read in
 *     place, C- or Fortran-ordered), then tic_mm_moments;
 *   - with derivatives: H_a, T3_a, the pairs' dS/dmu and dS/dSigma, dg/dSigma, dC/dmu and dC/dSigma.
 * Returns 0, -1 when memory could not be allocated, -2 when a matrix that must be positive definite is not
 * (the caller then runs the numpy path, which raises its own error). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

int tic_mm_moments(int P, int n, int D, int grad, const double *nu, const double *Lm, const double *Ql,
                   const double *cl, const double *Rm, const double *Qr, const double *cr, const double *am,
                   const double *bm, const double *weights, const double *s, const double *s_col,
                   const int *flags, double *S, double *sumG, double *sumu, double *U2, const double *Lb,
                   const double *Rb, int *series_degree_out, double *row1, double *col1);
void tic_exp_array(int n, const double *x, double *out);      /* mm_pairs.c: the kernel's vector exp */

#define RATIO_FORM_MAX_EXPONENT 300.0 /* moment_matching._RATIO_FORM_MAX_EXPONENT */
#define F_RATIO 1
#define F_SYMMETRIC 2
#define F_UNWEIGHTED 8
#define F_DIRECT 16
#define F_RATIO_DMU 32 /* flags_out only: a diagonal pair whose dS/dmu took ratio_dmu (diag_pair_bounded) */
#define TIC_PI 3.14159265358979323846 /* M_PI is POSIX, not C99 */

/* sum_i x_i (y_i when y), in four-lane partial sums (gcc keeps a plain double reduction scalar without
 * -ffast-math; the vector extension is GCC's, as in mm_pairs.c) */
typedef double v4d __attribute__((vector_size(32)));
static double vsum(const double *x, const double *y, int n) {
    v4d acc = {0.0, 0.0, 0.0, 0.0};
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        v4d a, b;
        memcpy(&a, x + i, sizeof a);
        if (y) {
            memcpy(&b, y + i, sizeof b);
            a *= b;
        }
        acc += a;
    }
    double out = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (; i < n; ++i) out += y ? x[i] * y[i] : x[i];
    return out;
}

/* out[r][i] (+)= sum_{c < C} A[r * ars + c * acs] x[c][i] for r < R, i < n: a small matrix times the rows of
 * x (rows xs apart; out's os apart), summed in the order of c; accumulate != 0 adds to out. Also used by
 * mm_pairs.c (the pass factors' columns). */
static inline __attribute__((always_inline)) void
rows_times(int R, int C, int n, const double *A, int ars, int acs, const double *x, size_t xs, double *restrict out,
           size_t os, int accumulate) {
    for (int r = 0; r < R; ++r) {
        double *o = out + (size_t)r * os;
        if (!accumulate)
            for (int i = 0; i < n; ++i) o[i] = 0.0;
        for (int c = 0; c < C; ++c) {
            const double a = A[(size_t)r * ars + (size_t)c * acs], *xc = x + (size_t)c * xs;
            for (int i = 0; i < n; ++i) o[i] += a * xc[i];
        }
    }
}

void tic_rows_times(int R, int C, int n, const double *A, int ars, int acs, const double *x, size_t xs, double *out,
                    size_t os, int accumulate) {
    rows_times(R, C, n, A, ars, acs, x, xs, out, os, accumulate);
}

/* Symmetric eigen-decomposition A = V diag(lam) V^T of a small D x D matrix by cyclic Jacobi rotations;
 * V column k is the k-th eigenvector (V[i * D + k]). A is read, not changed. */
void tic_sym_eig(int D, const double *A, double *lam, double *V, double *work) {
    double *a = work;
    memcpy(a, A, sizeof(double) * (size_t)D * D);
    for (int i = 0; i < D; ++i)
        for (int j = 0; j < D; ++j) V[i * D + j] = i == j;
    for (int sweep = 0; sweep < 60; ++sweep) {
        double off = 0.0, diag = 0.0;
        for (int p = 0; p < D; ++p) {
            diag += a[p * D + p] * a[p * D + p];
            for (int q = p + 1; q < D; ++q) off += a[p * D + q] * a[p * D + q];
        }
        if (off == 0.0 || off <= 1e-36 * diag) break;
        for (int p = 0; p < D; ++p) {
            for (int q = p + 1; q < D; ++q) {
                const double apq = a[p * D + q];
                if (apq == 0.0) continue;
                const double theta = (a[q * D + q] - a[p * D + p]) / (2.0 * apq);
                const double t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                const double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < D; ++k) {             /* A <- A J (columns p, q) */
                    const double akp = a[k * D + p], akq = a[k * D + q];
                    a[k * D + p] = c * akp - s * akq;
                    a[k * D + q] = s * akp + c * akq;
                }
                for (int k = 0; k < D; ++k) {             /* A <- J^T A (rows p, q) */
                    const double apk = a[p * D + k], aqk = a[q * D + k];
                    a[p * D + k] = c * apk - s * aqk;
                    a[q * D + k] = s * apk + c * aqk;
                }
                a[p * D + q] = a[q * D + p] = 0.0;
                for (int k = 0; k < D; ++k) {             /* V <- V J */
                    const double vkp = V[k * D + p], vkq = V[k * D + q];
                    V[k * D + p] = c * vkp - s * vkq;
                    V[k * D + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    for (int k = 0; k < D; ++k) lam[k] = a[k * D + k];
}

/* Lower Cholesky factor L (row-major, upper part zero) of a symmetric positive-definite A; -2 if it is not. */
int tic_cholesky(int D, const double *A, double *L) {
    for (int i = 0; i < D; ++i) {
        for (int j = 0; j <= i; ++j) {
            double s = A[i * D + j];
            for (int k = 0; k < j; ++k) s -= L[i * D + k] * L[j * D + k];
            if (i == j) {
                if (!(s > 0.0)) return -2;
                L[i * D + i] = sqrt(s);
            } else {
                L[i * D + j] = s / L[j * D + j];
            }
        }
        for (int j = i + 1; j < D; ++j) L[i * D + j] = 0.0;
    }
    return 0;
}

/* A^-1 from its Cholesky factor L (A = L L^T), symmetrised. work: D x D. */
static void inverse_from_cholesky(int D, const double *L, double *Ainv, double *work) {
    double *Li = work;                                 /* L^-1, lower */
    for (int j = 0; j < D; ++j) {
        for (int i = 0; i < D; ++i) {
            if (i < j) { Li[i * D + j] = 0.0; continue; }
            double s = i == j ? 1.0 : 0.0;
            for (int k = j; k < i; ++k) s -= L[i * D + k] * Li[k * D + j];
            Li[i * D + j] = s / L[i * D + i];
        }
    }
    for (int i = 0; i < D; ++i)
        for (int j = 0; j <= i; ++j) {
            double s = 0.0;
            for (int k = i; k < D; ++k) s += Li[k * D + i] * Li[k * D + j];
            Ainv[i * D + j] = Ainv[j * D + i] = s;
        }
}

/* y = L^-1 b for a lower-triangular n x n L read in place (only its lower triangle): row-major when
 * fortran == 0, else column-major (L[i][j] at j * n + i). */
static void solve_lower(int n, const double *L, int fortran, const double *b, double *y) {
    if (!fortran) {
        for (int i = 0; i < n; ++i) {
            const double *row = L + (size_t)i * n;
            double s = b[i];
            for (int j = 0; j < i; ++j) s -= row[j] * y[j];
            y[i] = s / row[i];
        }
    } else {
        /* by blocks of four columns: the block's small triangle first, then the rows below it take the
         * four columns' updates in one visit (the same FMAs in the same order as column by column, so the
         * same bits, with a quarter of the loads and stores of y and four streams of L in flight) */
        memcpy(y, b, sizeof(double) * (size_t)n);
        int j0 = 0;
        for (; j0 + 4 <= n; j0 += 4) {
            const double *c0 = L + (size_t)j0 * n, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n;
            const double y0 = (y[j0] /= c0[j0]);
            y[j0 + 1] -= c0[j0 + 1] * y0;
            y[j0 + 2] -= c0[j0 + 2] * y0;
            y[j0 + 3] -= c0[j0 + 3] * y0;
            const double y1 = (y[j0 + 1] /= c1[j0 + 1]);
            y[j0 + 2] -= c1[j0 + 2] * y1;
            y[j0 + 3] -= c1[j0 + 3] * y1;
            const double y2 = (y[j0 + 2] /= c2[j0 + 2]);
            y[j0 + 3] -= c2[j0 + 3] * y2;
            const double y3 = (y[j0 + 3] /= c3[j0 + 3]);
            for (int i = j0 + 4; i < n; ++i) {
                double t = y[i];
                t -= c0[i] * y0;
                t -= c1[i] * y1;
                t -= c2[i] * y2;
                t -= c3[i] * y3;
                y[i] = t;
            }
        }
        for (int j = j0; j < n; ++j) {
            const double *col = L + (size_t)j * n;
            const double yj = (y[j] /= col[j]);
            for (int i = j + 1; i < n; ++i) y[i] -= col[i] * yj;
        }
    }
}

/* q^T W_a q: from the factors (nf = 1: |L1^-1 q|^2; nf = 2: minus |L2^-1 L1^-1 q|^2), or W itself (nf = 0). */
static double quadratic_w(int n, int nf, const double *L1, int f1, const double *L2, int f2, const double *W,
                          const double *q, double *y, double *z) {
    double out = 0.0;
    if (nf == 0) {
        for (int i = 0; i < n; ++i) {
            double s = 0.0;
            for (int j = 0; j < n; ++j) s += W[(size_t)i * n + j] * q[j];
            out += q[i] * s;
        }
        return out;
    }
    solve_lower(n, L1, f1, q, y);
    for (int i = 0; i < n; ++i) out += y[i] * y[i];
    if (nf > 1) {
        solve_lower(n, L2, f2, y, z);
        for (int i = 0; i < n; ++i) out -= z[i] * z[i];
    }
    return out;
}

/* y = L^-T b for the lower-triangular L of solve_lower (same layouts); y may not alias b. */
static void solve_lower_T(int n, const double *L, int fortran, const double *b, double *y) {
    if (!fortran) {                               /* row i of L holds L[i][j], j <= i: column updates */
        memcpy(y, b, sizeof(double) * (size_t)n);
        for (int i = n - 1; i >= 0; --i) {
            const double *row = L + (size_t)i * n;
            const double yi = (y[i] /= row[i]);
            for (int j = 0; j < i; ++j) y[j] -= row[j] * yi;
        }
    } else {                                      /* column i holds L[j][i], j >= i: dot products */
        for (int i = n - 1; i >= 0; --i) {        /* in vsum's four partial sums: one chain was latency-bound */
            const double *col = L + (size_t)i * n;
            y[i] = (b[i] - vsum(col + i + 1, y + i + 1, n - i - 1)) / col[i];
        }
    }
}

/* out = W_a q from quadratic_w's forward solves y = L1^-1 q, z = L2^-1 y (W = L1^-T (I - L2^-T L2^-1) L1^-1),
 * or with W itself (nf = 0); t: 2 n doubles of scratch. Through the factors, not through the pair matrix
 * beta beta^T - W: at cond(K) 1e12 the latter's entries are 1e4 times W's (test_mp_reference's cancelling case),
 * and (beta M - W q) formed from its row sums kept no digit of dS/dmu. */
static void weighted_w(int n, int nf, const double *L1, int f1, const double *L2, int f2, const double *W,
                       const double *q, const double *y, const double *z, double *out, double *t) {
    if (nf == 0) {
        for (int i = 0; i < n; ++i) {
            double s = 0.0;
            for (int j = 0; j < n; ++j) s += W[(size_t)i * n + j] * q[j];
            out[i] = s;
        }
        return;
    }
    const double *v = y;
    if (nf > 1) {
        solve_lower_T(n, L2, f2, z, t);
        for (int i = 0; i < n; ++i) t[n + i] = y[i] - t[i];
        v = t + n;
    }
    solve_lower_T(n, L1, f1, v, out);
}

/* The ratio form of an off-diagonal pair (a, b) (moment_matching._centred_exponent, issue 25):
 *     z_ij = c0 + nu_i^T Ra nu_i + nu_j^T Rb nu_j + nu_i^T X nu_j = log(Q^ab_ij / (q^a_i q^b_j)),
 * T = (I + Sigma P)^-1 Sigma with P = Lam_a^-1 + Lam_b^-1, formed as P^-1/2 U diag(mu / (1 + mu)) U^T P^-1/2 from
 * P^1/2 Sigma P^1/2 = U diag(mu) U^T (no Sigma^-1, no difference), T_a = Lam_a^1/2 V_a diag(lam / (1 + lam)) V_a^T
 * Lam_a^1/2 likewise; X = Lam_a^-1 T Lam_b^-1 = Lm^T Rm with Lm = diag(sqrt(t)) U^T P^-1/2 Lam_a^-1, Rm the same
 * with Lam_b^-1 (|Lm nu_i| |Rm nu_j| is the Cauchy-Schwarz bound of the cross term); Ra = -1/2 Lam_a^-1 T Lam_b^-1
 * T_a Lam_a^-1, Rb with a and b exchanged; c0 = 1/2 (log|I + S~_a| + log|I + S~_b| - sum log1p(mu)).
 * Writes Lm, Rm, Ra (ql), Rb (qr), c0 and returns 1 when the exponent's bound c0 + max |Lm nu| max |Rm nu| is below
 * RATIO_FORM_MAX_EXPONENT, else 0 (nothing written: the bounded form stays). VL_a = Lam_a^-1/2 V_a (mm_step's
 * layout), nuT (D, n). work: 8 D^2 + 6 D + (D + 1) n doubles. */
static int ratio_off_pair(int n, int D, const double *Sigma, const double *ea, const double *eb, const double *lam_a,
                          const double *VLa, const double *lam_b, const double *VLb, double logdet_ab,
                          const double *nuT, double *lm, double *rm, double *ql, double *qr, double *c0_out,
                          double *work) {
    const int DD = D * D;
    double *A = work, *U = A + DD, *T = U + DD, *Ta = T + DD, *Tb = Ta + DD, *tmp = Tb + DD, *Lw = tmp + DD,
           *Rw = Lw + DD, *mu = Rw + DD, *sp = mu + D, *ila = sp + D, *ilb = ila + D, *tk = ilb + D, *ev = tk + D;
    for (int d = 0; d < D; ++d) {
        ila[d] = 1.0 / (ea[d] * ea[d]);
        ilb[d] = 1.0 / (eb[d] * eb[d]);
        sp[d] = sqrt(ila[d] + ilb[d]);
    }
    for (int i = 0; i < D; ++i)
        for (int j = 0; j < D; ++j) A[i * D + j] = sp[i] * Sigma[i * D + j] * sp[j];
    tic_sym_eig(D, A, mu, U, tmp);
    double logdet_p = 0.0;
    for (int k = 0; k < D; ++k) {
        const double m = mu[k] > 0.0 ? mu[k] : 0.0;      /* PSD: a -1e-17 eigenvalue is round-off */
        tk[k] = m / (1.0 + m);
        logdet_p += log1p(m);
    }
    const double c0 = 0.5 * (logdet_ab - logdet_p);
    for (int k = 0; k < D; ++k) {
        const double r = sqrt(tk[k]);
        for (int d = 0; d < D; ++d) {
            Lw[k * D + d] = r * U[d * D + k] / sp[d] * ila[d];
            Rw[k * D + d] = r * U[d * D + k] / sp[d] * ilb[d];
        }
    }
    /* the bound first: the ratio form only where exp(z) cannot overflow */
    double l2 = 0.0, r2 = 0.0;
    for (int side = 0; side < 2; ++side) {        /* by columns (D, n): the loops over the points vectorise */
        double *cols = ev, *sq = ev + (size_t)D * n, mx = 0.0;
        rows_times(D, D, n, side ? Rw : Lw, D, 1, nuT, (size_t)n, cols, (size_t)n, 0);
        for (int i = 0; i < n; ++i) sq[i] = 0.0;
        for (int k = 0; k < D; ++k)
            for (int i = 0; i < n; ++i) sq[i] += cols[(size_t)k * n + i] * cols[(size_t)k * n + i];
        for (int i = 0; i < n; ++i) mx = sq[i] > mx ? sq[i] : mx;
        if (side) r2 = mx; else l2 = mx;
    }
    if (!(c0 + sqrt(l2 * r2) < RATIO_FORM_MAX_EXPONENT)) return 0;
    for (int i = 0; i < D; ++i)
        for (int j = 0; j < D; ++j) {
            double t = 0.0, ta = 0.0, tb = 0.0;
            for (int k = 0; k < D; ++k) {
                t += U[i * D + k] * tk[k] * U[j * D + k];
                ta += VLa[i * D + k] * (lam_a[k] / (1.0 + lam_a[k])) * VLa[j * D + k];
                tb += VLb[i * D + k] * (lam_b[k] / (1.0 + lam_b[k])) * VLb[j * D + k];
            }
            T[i * D + j] = t / (sp[i] * sp[j]);
            Ta[i * D + j] = ta * (ea[i] * ea[i]) * (ea[j] * ea[j]);
            Tb[i * D + j] = tb * (eb[i] * eb[i]) * (eb[j] * eb[j]);
        }
    /* Ra = -1/2 La T Lb Ta La: tmp = T Lb Ta, then scaled; Rb = -1/2 Lb T La Tb Lb */
    for (int side = 0; side < 2; ++side) {
        const double *l1 = side ? ilb : ila, *l2v = side ? ila : ilb, *Tx = side ? Tb : Ta;
        double *out = side ? qr : ql;
        for (int i = 0; i < D; ++i)
            for (int j = 0; j < D; ++j) {
                double s = 0.0;
                for (int k = 0; k < D; ++k) s += T[i * D + k] * l2v[k] * Tx[k * D + j];
                tmp[i * D + j] = -0.5 * l1[i] * s * l1[j];
            }
        for (int i = 0; i < D; ++i)
            for (int j = 0; j < D; ++j) out[i * D + j] = 0.5 * (tmp[i * D + j] + tmp[j * D + i]);
    }
    memcpy(lm, Lw, sizeof(double) * (size_t)DD);
    memcpy(rm, Rw, sizeof(double) * (size_t)DD);
    *c0_out = c0;
    return 1;
}

/* dS_ab/dmu of a ratio pair without cancellation (moment_matching._ratio_dmu, issue 25): with r, c the row and
 * column sums of sa_i Wt_ij expm1(z_ij) sb_j (tic_mm_moments' row1, col1), alpha_i = (2 Ra + X)^T nu_i,
 * beta_j = (2 Rb + X^T)^T nu_j (X = Lm^T Rm, Ra = Ql, Rb = Qr of the pair), w the outputs' B^-1 nu:
 *     sum_i r_i (w^a_i - alpha_i) + sum_j c_j (w^b_j - beta_j)
 *     - diagonal: sum_i q_i (beta M - W q)_i (alpha_i + beta_i) + 2 sum_i (W q)_i q_i w_i  (W q by the factors)
 *     - off-diagonal: M_b sum_i bq^a_i alpha_i + M_a sum_j bq^b_j beta_j.
 * The sums over i of vectors linear in nu_i are taken as D x D matrices times sum_i c_i nu_i (for a diagonal pair
 * r = c and beta_i = alpha_i: X, Ra = Rb symmetric); q, beta, Wq: output a's (diagonal pair), nwork 2 n doubles. Aal, Bbe: D x D, Nr, Nc, Nx, Ny: D of scratch. Writes dmu (D). */
static void ratio_dmu(int n, int D, int a, int b, int p, const double *Lm, const double *Rm, const double *Ql,
                      const double *Qr, const double *r1, const double *c1, const double *nuT, const double *wa,
                      const double *wb, const double *bq, const double *M, const double *q,
                      const double *beta, const double *Wq, double *nwork, double *Aal, double *Bbe, double *Nr, double *Nc, double *Nx, double *Ny, double *dmu) {
    const size_t DD = (size_t)D * D;
    const double *lm = Lm + p * DD, *rm = Rm + p * DD, *ql = Ql + p * DD, *qr = Qr + p * DD;
    for (int d = 0; d < D; ++d)
        for (int e = 0; e < D; ++e) {
            double x = 0.0, xt = 0.0;                 /* X[d][e], X[e][d] */
            for (int k = 0; k < D; ++k) {
                x += lm[k * D + d] * rm[k * D + e];
                xt += lm[k * D + e] * rm[k * D + d];
            }
            Aal[d * D + e] = 2.0 * ql[d * D + e] + x;
            Bbe[d * D + e] = 2.0 * qr[d * D + e] + xt;
        }
    for (int d = 0; d < D; ++d) {
        Nr[d] = vsum(r1, nuT + (size_t)d * n, n);
        Nc[d] = a == b ? Nr[d] : vsum(c1, nuT + (size_t)d * n, n);
    }
    if (a == b) {
        /* a symmetric pair: column sums = row sums (col1 not written), beta_i = alpha_i; Wq = W_a q_a (weighted_w),
         * c = q o (beta M - W q) and Wq o q (not M beta o q - c: that difference of 1e6-sized terms kept 1e-4 of
         * dS/dmu in test_mp_reference's cancelling case) */
        double *c = nwork, *wqq = nwork + n;
        for (int i = 0; i < n; ++i) {
            c[i] = q[i] * (beta[i] * M[a] - Wq[i]);
            wqq[i] = Wq[i] * q[i];
        }
        for (int d = 0; d < D; ++d) Nx[d] = vsum(c, nuT + (size_t)d * n, n);
        for (int e = 0; e < D; ++e) {
            const double rw = vsum(r1, wa + (size_t)e * n, n);
            double s = 2.0 * rw - 2.0 * vsum(wqq, wa + (size_t)e * n, n);
            for (int d = 0; d < D; ++d) s -= (Nr[d] + Nx[d]) * (Aal[d * D + e] + Bbe[d * D + e]);
            dmu[e] = s;
        }
    } else {
        for (int d = 0; d < D; ++d) {
            Nx[d] = vsum(bq + (size_t)a * n, nuT + (size_t)d * n, n);
            Ny[d] = vsum(bq + (size_t)b * n, nuT + (size_t)d * n, n);
        }
        for (int e = 0; e < D; ++e) {
            double s = vsum(r1, wa + (size_t)e * n, n) + vsum(c1, wb + (size_t)e * n, n);
            for (int d = 0; d < D; ++d)
                s -= (Nr[d] + M[b] * Nx[d]) * Aal[d * D + e] + (Nc[d] + M[a] * Ny[d]) * Bbe[d * D + e];
            dmu[e] = s;
        }
    }
}

/* The pair (a, b)'s dS_ab/dmu (p its index): B_ab^-1 sum_ij G_ij u_ij - (g_a M_b + M_a g_b) (the bounded form's),
 * or for a ratio pair (flag F_RATIO) ratio_dmu's form without cancellation. sc: 2 D^2 + 4 D doubles of scratch,
 * nwork 2 n. Writes dmu (D). */
static void pair_dmu(int n, int D, int a, int b, int p, int flag, const double *Bab, const double *sumu,
                     const double *g, const double *M, const double *Lm, const double *Rm, const double *Ql,
                     const double *Qr, const double *row1, const double *col1, const double *nuT, const double *wT,
                     const double *bq, const double *q, const double *beta, const double *Wq, double *nwork,
                     double *sc, double *dmu) {
    const size_t DD = (size_t)D * D, nD = (size_t)n * D;
    const double *bab = Bab + (size_t)p * DD, *su = sumu + (size_t)p * D, *ga = g + (size_t)a * D,
                 *gb = g + (size_t)b * D;
    for (int i = 0; i < D; ++i) {
        double s = 0.0;
        for (int k = 0; k < D; ++k) s += bab[i * D + k] * su[k];
        dmu[i] = s - (ga[i] * M[b] + M[a] * gb[i]);
    }
    if (flag & F_RATIO)
        ratio_dmu(n, D, a, b, p, Lm, Rm, Ql, Qr, row1 + (size_t)p * n, col1 + (size_t)p * n, nuT, wT + nD * a,
                  wT + nD * b, bq, M, q + (size_t)a * n, beta + (size_t)a * n, Wq + (size_t)a * n, nwork, sc,
                  sc + DD, sc + 2 * DD, sc + 2 * DD + D, sc + 2 * DD + 2 * D, sc + 2 * DD + 3 * D, dmu);
}

/* Which off-diagonal pairs need the ratio form (issue 25). The bounded form sums
 *     S_ab = sum_ij t_ij - M_a M_b,   t_ij = beta_a,i Q^ab_ij beta_b,j,
 * and where the input is nearly deterministic, or beta is large against M (cond(K) high), both terms are far
 * larger than S_ab: the rounding of every t_ij (a few u, u = 2^-53: the exp routine's <= 2 ulp, the exponent's
 * rounding, u |x| on a term of size e^-x) is left in S_ab while S_ab itself is small. The error estimate: a row's
 * sum (or, in the series form, a column's) accumulates its terms' errors coherently, at most
 * u sum_j |t_ij| (the worst case), and the n rows' errors are independent, so they add as a random walk,
 * sqrt(sum_i (u sum_j |t_ij|)^2); either order of summation:
 *     |error S_ab| ~ u (|s_a|_2 T_b + T_a |s_b|_2),   T_a = sum_i s_ai,  |s_a|_2 = (sum_i s_ai^2)^1/2,
 * with s_ai = |beta_a,i| r_ai and Q^ab_ij <= r_ai r_bj (Cauchy-Schwarz in the input's distribution), r_ai =
 * E[k_a(x, x_i)^2]^1/2 = sf_a^2 |I + 2 S~_a|^-1/4 exp(-1/4 nu_i^T (Lam_a / 2 + Sigma)^-1 nu_i); M_a M_b (|M_a| <= T_a)
 * is below it. The bounded dS_ab/dmu = B_ab^-1 sum_ij t_ij u_ij - (g_a M_b + M_a g_b) (u_ij = pa o nu_i + pb o nu_j,
 * pa, pb in (0, 1)) carries the same estimate times the terms' weighted derivative factor
 *     omega_ab = |B_ab^-1|_inf (Tn_a / T_a + Tn_b / T_b) + Tw_a / T_a + Tw_b / T_b,
 * Tn_a = sum_i s_ai |nu_i|_inf, Tw_a = sum_i s_ai |w_ai|_inf (w = B^-1 nu, g_a's factor). Measured against the
 * bounded form's actual error (bench/bench_pilco.py's workload at S0 = 0.01 I .. 100 I, against numpy's ratio
 * form, and test_mp_reference's cases against the 60-digit reference) the estimate is 4x to 1e4x above it (error /
 * estimate 0.26 at most for S, 0.07 for dS/dmu), never below. The pair keeps the bounded form (the faster one: its
 * series has one or two degrees fewer, no expm1 row and column sums, no ratio_dmu) when both estimates are below
 * OFF_PAIR_TOLERANCE times the scale the errors are judged against: max_c S_cc for S (|S_ab| <= (S_aa S_bb)^1/2:
 * the normwise scale of S) and max_c |dS_cc/dmu|_inf for dS/dmu, both from the diagonal pairs, which are always in
 * the ratio form and computed first. A zero, negative or NaN scale takes the ratio form. The tolerance is the 1e-6
 * (normwise relative, against the 60-digit reference) the kernel is held to (issue 25, test_mp_reference.py). */
#ifndef OFF_PAIR_TOLERANCE
#define OFF_PAIR_TOLERANCE 1e-6
#endif

/* Tc: the per-output sums T, |s|_2, Tn, Tw above (4 E); returns 1 when the bounded form suffices for the pair. */
static int off_pair_bounded(int D, int E, int grad, int a, int b, const double *Tc, const double *bab,
                            double scale_S, double scale_dS) {
    const double u = 0x1p-53;
    const double *T = Tc, *T2 = Tc + E, *Tn = Tc + 2 * E, *Tw = Tc + 3 * E;
    const double est = u * (T2[a] * T[b] + T[a] * T2[b]);
    if (!(est <= OFF_PAIR_TOLERANCE * scale_S)) return 0;
    if (!grad) return 1;
    double binf = 0.0;                            /* |B_ab^-1|_inf, the largest absolute row sum */
    for (int i = 0; i < D; ++i) {
        double r = 0.0;
        for (int k = 0; k < D; ++k) r += fabs(bab[i * D + k]);
        binf = r > binf ? r : binf;
    }
    const double omega = binf * (Tn[a] / T[a] + Tn[b] / T[b]) + Tw[a] / T[a] + Tw[b] / T[b];
    return est * omega <= OFF_PAIR_TOLERANCE * scale_dS;
}

/* The same estimate for a diagonal pair's dS_aa/dmu, whose bounded form B_aa^-1 sum_ij G_ij u_ij - 2 g_a M_a has
 * G_ij = q_i (beta beta^T - W)_ij e^(z_ij) q_j, |W_ij| <= (W_ii W_jj)^1/2 (W positive definite): s_ai = (|beta_a,i| +
 * W_ii^1/2) r_ai in T, |s|_2, Tn, Tw (Td: 4 E), u_ij = (nu_i + nu_j) / 2. The value's own |dmu|_inf is the scale: where
 * the estimate is below OFF_PAIR_TOLERANCE of it the value is that accurate relative to itself (and so to max_c
 * |dS_cc/dmu|); a zero or NaN value takes ratio_dmu. Returns 1 when the bounded dmu suffices. */
static int diag_pair_bounded(int D, int E, int a, const double *Td, const double *bab, const double *dmu) {
    const double u = 0x1p-53;
    const double T = Td[a], T2 = Td[E + a], Tn = Td[2 * E + a], Tw = Td[3 * E + a];
    double binf = 0.0, vmax = 0.0;
    for (int i = 0; i < D; ++i) {
        double r = 0.0;
        for (int k = 0; k < D; ++k) r += fabs(bab[i * D + k]);
        binf = r > binf ? r : binf;
        vmax = fabs(dmu[i]) > vmax ? fabs(dmu[i]) : vmax;
    }
    const double est = u * 2.0 * T2 * T * (binf * Tn / T + 2.0 * Tw / T);
    return est <= OFF_PAIR_TOLERANCE * vmax;
}

/* One moment-matching call (gaussian_moments' compiled path), normalised units.
 * Inputs: X (n, D) support points, beta (E, n), ell (E, D) lengthscales, sf2 (E), diag_w (E, n, n) the diagonal
 * pairs' matrices beta beta^T - W, W (E, n, n) (read only for outputs with nf = 0), per output nf[a] factors at
 * fac[2a], fac[2a+1] (addresses) with fortran flags ford[2a], ford[2a+1]; mu (D), Sigma (D, D); direct bit 0
 * forbids the series forms (native_kernel.DIRECT); bit 1 takes the ratio form, bit 2 the bounded form for every
 * off-diagonal pair instead of off_pair_bounded's choice (native_kernel.set_off_pair_form; tests and benchmarks).
 * Outputs: M (E), S (E, E), C (D, E); dM_dm (E, D) if not NULL (also without grad); with grad dM_ds (E, D, D),
 * dS_dm (E, E, D),
 * dS_ds (E, E, D, D), dC_dm (D, E, D), dC_ds (D, E, D, D), dMdm_ds (E, D, D, D); flags_out, degrees_out
 * (P = E(E+1)/2 ints each) if not NULL: each pair's flags and series degree (as native_kernel.moments). */
int tic_mm_gaussian_moments(int n, int D, int E, int grad, int direct, const double *X, const double *beta,
                            const double *ell, const double *sf2, const double *diag_w, const double *W,
                            const int *nf, const long long *fac, const int *ford, const double *mu,
                            const double *Sigma, double *M, double *S, double *C, double *dM_dm, double *dM_ds,
                            double *dS_dm, double *dS_ds, double *dC_dm, double *dC_ds, double *dMdm_ds,
                            int *flags_out, int *degrees_out) {
    const int P = E * (E + 1) / 2, DD = D * D;
    const size_t nD = (size_t)n * D;
    const int ratio_everywhere = (direct >> 1) & 1, bounded_everywhere = (direct >> 2) & 1;
    direct &= 1;
    /* per-output and per-pair scratch */
    double *nu = malloc(sizeof(double) * nD);
    double *nuT = malloc(sizeof(double) * nD * 2), *wT = malloc(sizeof(double) * nD * E);
    double *vT = nuT + nD;
    double *q = malloc(sizeof(double) * (size_t)n * E), *bq = malloc(sizeof(double) * (size_t)n * E);
    double *sa = malloc(sizeof(double) * (size_t)n * P), *sb = malloc(sizeof(double) * (size_t)n * P);
    double *small = malloc(sizeof(double) * ((size_t)E * (3 * DD + 6 * D) + (size_t)P * (9 * DD + 3 * D + 6)
                                              + 4 * DD + 4 * D + 2 * (size_t)n + 9 * (size_t)E));
    int *flags = malloc(sizeof(int) * (size_t)P);
    /* the ratio pairs' row and column sums of sa_i Wt_ij expm1(z_ij) sb_j (P x n each); ratio_off_pair's scratch */
    double *row1 = grad ? malloc(sizeof(double) * (size_t)n * P * 2) : NULL, *col1 = row1 ? row1 + (size_t)n * P : NULL;
    double *nwork = malloc(sizeof(double) * (8 * (size_t)DD + 6 * (size_t)D + (size_t)(D + 3) * n));
    /* W_a q_a of the ratio outputs (dS/dmu, with grad), from quadratic_w's forward solves */
    double *Wq = grad ? malloc(sizeof(double) * (size_t)n * E) : NULL;
    /* quadratic_w's forward solves per output (y, z: 2 n each), kept for weighted_w where ratio_dmu is needed */
    double *yz = grad ? malloc(sizeof(double) * (size_t)n * E * 2) : NULL;
    if (!nu || !nuT || !wT || !q || !bq || !sa || !sb || !small || !flags || (grad && (!row1 || !Wq || !yz))
        || !nwork) {
        free(nu); free(nuT); free(wT); free(q); free(bq); free(sa); free(sb); free(small); free(flags);
        free(row1); free(nwork); free(Wq); free(yz);
        return -1;
    }
    double *ptr = small;
#define TAKE(name, count) double *name = ptr; ptr += (count)
    TAKE(lam, (size_t)E * D); TAKE(VL, (size_t)E * DD); TAKE(B_inv, (size_t)E * DD); TAKE(inv1, (size_t)E * D);
    TAKE(g, (size_t)E * D); TAKE(H, (size_t)E * DD); TAKE(kappa, (size_t)E * D); TAKE(rho, (size_t)E * D);
    TAKE(log1p_sum, (size_t)E);
    TAKE(Bab, (size_t)P * DD); TAKE(Lm, (size_t)P * DD); TAKE(Rm, (size_t)P * DD); TAKE(Ql, (size_t)P * DD);
    TAKE(Qr, (size_t)P * DD); TAKE(Lb, (size_t)P * DD); TAKE(Rb, (size_t)P * DD); TAKE(U2, (size_t)P * DD);
    TAKE(Xw, (size_t)P * DD);
    TAKE(am, (size_t)P * D); TAKE(bm, (size_t)P * D); TAKE(cl, (size_t)P); TAKE(cr, (size_t)P);
    TAKE(extra, (size_t)P); TAKE(Spairs, (size_t)P);
    TAKE(sumG, (size_t)P); TAKE(sumu, (size_t)P * D);
    TAKE(St, DD); TAKE(V, DD); TAKE(work, DD); TAKE(Lc, DD);
    TAKE(il, D); TAKE(pinv, D); TAKE(pa, D); TAKE(pb, D);
    TAKE(y1, n); TAKE(y2, n); TAKE(vmax_out, E); TAKE(Tc, 4 * (size_t)E); TAKE(Td, 4 * (size_t)E);
#undef TAKE
    int rc = 0;
    for (size_t k = 0; k < nD; ++k) nu[k] = X[k] - mu[k % D];
    for (int i = 0; i < n; ++i)
        for (int d = 0; d < D; ++d) nuT[(size_t)d * n + i] = nu[(size_t)i * D + d];
    /* ---- per output ---- */
    for (int a = 0; a < E; ++a) {
        double *la = lam + (size_t)a * D, *vl = VL + (size_t)a * DD, *bi = B_inv + (size_t)a * DD;
        double *i1 = inv1 + (size_t)a * D, *ga = g + (size_t)a * D;
        double *wa = wT + nD * a, *qa = q + (size_t)a * n, *bqa = bq + (size_t)a * n;   /* w by columns (D, n) */
        for (int d = 0; d < D; ++d) il[d] = 1.0 / ell[(size_t)a * D + d];
        for (int i = 0; i < D; ++i)
            for (int j = 0; j < D; ++j) St[i * D + j] = Sigma[i * D + j] * il[i] * il[j];
        tic_sym_eig(D, St, la, V, work);
        for (int i = 0; i < D; ++i)
            for (int k = 0; k < D; ++k) vl[i * D + k] = il[i] * V[i * D + k];
        double l1s = 0.0;
        for (int k = 0; k < D; ++k) {
            i1[k] = 1.0 / (1.0 + la[k]);
            l1s += log1p(la[k]);
        }
        log1p_sum[a] = l1s;
        for (int i = 0; i < D; ++i)
            for (int j = 0; j < D; ++j) {
                double s = 0.0;
                for (int k = 0; k < D; ++k) s += vl[i * D + k] * i1[k] * vl[j * D + k];
                bi[i * D + j] = s;
            }
        const double cq = log(sf2[a]) - 0.5 * l1s;
        /* by columns (loops over the n points that vectorise): v_k = sum_d VL[d, k] nu_d, the quadratic form
         * sum_k v_k^2 / (1 + lam_k), w_d = sum_k VL[d, k] v_k / (1 + lam_k) */
        double *quad = y1, *vv = y2;
        for (int i = 0; i < n; ++i) quad[i] = vv[i] = 0.0;
        rows_times(D, D, n, vl, 1, D, nuT, (size_t)n, vT, (size_t)n, 0);      /* vT[k] = sum_d VL[d, k] nuT[d] */
        for (int k = 0; k < D; ++k) {
            const double *col = vT + (size_t)k * n;
            for (int i = 0; i < n; ++i) {
                const double t = col[i] * col[i];
                quad[i] += t * i1[k];
                vv[i] += t;
            }
        }
        double vm = 0.0;
        for (int i = 0; i < n; ++i) vm = vv[i] > vm ? vv[i] : vm;
        vmax_out[a] = vm;
        for (int d = 0; d < D; ++d)
            for (int k = 0; k < D; ++k) work[d * D + k] = i1[k] * vl[d * D + k];
        rows_times(D, D, n, work, D, 1, vT, (size_t)n, wa, (size_t)n, 0);     /* wT[d] = sum_k VL i1 vT[k] */
        for (int i = 0; i < n; ++i) {
            qa[i] = exp(cq - 0.5 * quad[i]);
            bqa[i] = beta[(size_t)a * n + i] * qa[i];
        }
        const double Ma = vsum(bqa, NULL, n);
        for (int d = 0; d < D; ++d) ga[d] = vsum(bqa, wa + (size_t)d * n, n);
        M[a] = Ma;
        /* the off-diagonal pairs' error estimate (off_pair_bounded): T_a, |s_a|_2, Tn_a, Tw_a from
         * r_ai = sf_a^2 |I + 2 S~_a|^-1/4 exp(-1/4 sum_k v_k^2 / (lam_k + 1/2)) */
        {
            double *quad2 = nwork, l2s = 0.0, t = 0.0, t2 = 0.0, tn = 0.0, tw = 0.0;
            double dt = 0.0, dt2 = 0.0, dtn = 0.0, dtw = 0.0;     /* the diagonal pair's: |beta_i| + W_ii^1/2 */
            const double *Wa = W + (size_t)a * n * n;
            for (int i = 0; i < n; ++i) quad2[i] = 0.0;
            for (int k = 0; k < D; ++k) {
                const double *col = vT + (size_t)k * n, h = 1.0 / (la[k] + 0.5);
                for (int i = 0; i < n; ++i) quad2[i] += col[i] * col[i] * h;
                l2s += log1p(2.0 * la[k]);
            }
            const double cr2 = log(sf2[a]) - 0.25 * l2s;
            double *rexp = nwork + n;
            for (int i = 0; i < n; ++i) quad2[i] = cr2 - 0.25 * quad2[i];
            tic_exp_array(n, quad2, rexp);
            for (int i = 0; i < n; ++i) {
                const double ri = rexp[i], r = fabs(beta[(size_t)a * n + i]) * ri;
                const double rd = r + sqrt(fabs(Wa[(size_t)i * n + i])) * ri;
                double nm = 0.0, wm = 0.0;
                for (int d = 0; d < D; ++d) {
                    const double x = fabs(nu[(size_t)i * D + d]), w = fabs(wa[(size_t)d * n + i]);
                    nm = x > nm ? x : nm;
                    wm = w > wm ? w : wm;
                }
                t += r;
                t2 += r * r;
                tn += r * nm;
                tw += r * wm;
                dt += rd;
                dt2 += rd * rd;
                dtn += rd * nm;
                dtw += rd * wm;
            }
            Tc[a] = t;
            Tc[E + a] = sqrt(t2);
            Tc[2 * E + a] = tn;
            Tc[3 * E + a] = tw;
            Td[a] = dt;
            Td[E + a] = sqrt(dt2);
            Td[2 * E + a] = dtn;
            Td[3 * E + a] = dtw;
        }
    }
    for (int k = 0; k < D; ++k)
        for (int a = 0; a < E; ++a) {
            double s = 0.0;
            for (int l = 0; l < D; ++l) s += Sigma[k * D + l] * g[(size_t)a * D + l];
            C[k * E + a] = s;
        }
    /* ---- the pairs' factors: diagonal pairs first, then a < b (moment_matching.output_pairs) ---- */
    memset(Lb, 0, sizeof(double) * (size_t)P * DD);
    memset(Rb, 0, sizeof(double) * (size_t)P * DD);
    for (int a = 0; a < E; ++a) {
        const double *la = lam + (size_t)a * D, *vl = VL + (size_t)a * DD, *i1 = inv1 + (size_t)a * D;
        double *ka = kappa + (size_t)a * D, *ra = rho + (size_t)a * D;
        double *bab = Bab + (size_t)a * DD, *lm = Lm + (size_t)a * DD, *rm = Rm + (size_t)a * DD;
        double *ql = Ql + (size_t)a * DD, *qr = Qr + (size_t)a * DD;
        double c0 = log1p_sum[a], kmax = 0.0;
        for (int k = 0; k < D; ++k) {
            ka[k] = la[k] / (1.0 + 2.0 * la[k]);
            ra[k] = -la[k] * la[k] / (2.0 * (1.0 + 2.0 * la[k]) * (1.0 + la[k]));
            c0 -= 0.5 * log1p(2.0 * la[k]);
            if (ka[k] > kmax) kmax = ka[k];
        }
        const double vmax = vmax_out[a];
        const int ratio = c0 + kmax * vmax < RATIO_FORM_MAX_EXPONENT;
        const double cq = log(sf2[a]) - 0.5 * log1p_sum[a];
        /* T = VL^T (v_i = T nu_i): Lm = diag(kappa) T, Rm = T, Ql = Qr = T^T diag(rho) T */
        for (int k = 0; k < D; ++k)
            for (int d = 0; d < D; ++d) {
                lm[k * D + d] = ka[k] * vl[d * D + k];
                rm[k * D + d] = vl[d * D + k];
            }
        for (int i = 0; i < D; ++i)
            for (int j = 0; j < D; ++j) {
                double s = 0.0, sq = 0.0, sb2 = 0.0;
                for (int k = 0; k < D; ++k) {
                    s += vl[i * D + k] * ra[k] * vl[j * D + k];
                    sq += vl[i * D + k] * (-0.5 * i1[k]) * vl[j * D + k];
                    sb2 += vl[i * D + k] / (la[k] + 0.5) * vl[j * D + k];
                }
                ql[i * D + j] = qr[i * D + j] = ratio ? s : s + sq;
                bab[i * D + j] = sb2;
            }
        cl[a] = ratio ? c0 : c0 + cq;
        cr[a] = ratio ? 0.0 : cq;
        for (int d = 0; d < D; ++d) am[(size_t)a * D + d] = bm[(size_t)a * D + d] = 0.5;
        for (int i = 0; i < n; ++i)
            sa[(size_t)a * n + i] = sb[(size_t)a * n + i] = ratio ? q[(size_t)a * n + i] : 1.0;
        flags[a] = (ratio ? F_RATIO : 0) | F_SYMMETRIC | (direct ? F_DIRECT : 0);
        if (ratio) {
            const double *L1 = (const double *)(size_t)fac[2 * a], *L2 = (const double *)(size_t)fac[2 * a + 1];
            extra[a] = sf2[a] - quadratic_w(n, nf[a], L1, ford[2 * a], L2, ford[2 * a + 1],
                                            W + (size_t)a * n * n, q + (size_t)a * n, y1, y2);
            if (grad) {
                memcpy(yz + (size_t)a * 2 * n, y1, sizeof(double) * (size_t)n);
                memcpy(yz + (size_t)a * 2 * n + n, y2, sizeof(double) * (size_t)n);
            }
        } else {
            extra[a] = sf2[a] - M[a] * M[a];
        }
    }
    /* the diagonal pairs first (their S and dS/dmu are the scales off_pair_bounded judges the off-diagonal
     * pairs' bounded form against), then the off-diagonal ones */
    if (tic_mm_moments(E, n, D, grad, nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, diag_w, sa, sb, flags, Spairs,
                       grad ? sumG : NULL, grad ? sumu : NULL, grad ? U2 : NULL, Lb, Rb, degrees_out, row1, col1) != 0) {
        rc = -1;
        goto done;
    }
    double scale_S = 0.0, scale_dS = 0.0;
    for (int a = 0; a < E; ++a) {
        const double saa = Spairs[a] + extra[a];
        scale_S = saa > scale_S ? saa : scale_S;
        if (!grad) continue;
        /* dS_aa/dmu: the bounded form's B^-1 sum G u - 2 g_a M_a, kept where diag_pair_bounded's estimate is below
         * OFF_PAIR_TOLERANCE of the value itself, else the ratio pair's ratio_dmu (W_a q_a by the factors first) */
        double *dmu = dS_dm + ((size_t)a * E + a) * D;
        pair_dmu(n, D, a, a, a, 0, Bab, sumu, g, M, Lm, Rm, Ql, Qr, row1, col1, nuT, wT, bq, q, beta, Wq, nwork, St,
                 dmu);
        if ((flags[a] & F_RATIO) && (ratio_everywhere || !diag_pair_bounded(D, E, a, Td, Bab + (size_t)a * DD, dmu))) {
            const double *L1 = (const double *)(size_t)fac[2 * a], *L2 = (const double *)(size_t)fac[2 * a + 1];
            weighted_w(n, nf[a], L1, ford[2 * a], L2, ford[2 * a + 1], W + (size_t)a * n * n, q + (size_t)a * n,
                       yz + (size_t)a * 2 * n, yz + (size_t)a * 2 * n + n, Wq + (size_t)a * n, nwork);
            pair_dmu(n, D, a, a, a, flags[a], Bab, sumu, g, M, Lm, Rm, Ql, Qr, row1, col1, nuT, wT, bq, q, beta, Wq,
                     nwork, St, dmu);
            flags[a] |= F_RATIO_DMU;              /* after the diagonal pairs' tic_mm_moments: flags_out only */
        }
        for (int d = 0; d < D; ++d) scale_dS = fabs(dmu[d]) > scale_dS ? fabs(dmu[d]) : scale_dS;
    }
    int p = E;
    for (int a = 0; a < E; ++a)
        for (int b = a + 1; b < E; ++b, ++p) {
            const double *ea = ell + (size_t)a * D, *eb = ell + (size_t)b * D;
            double *bab = Bab + (size_t)p * DD, *lm = Lm + (size_t)p * DD, *rm = Rm + (size_t)p * DD;
            double *ql = Ql + (size_t)p * DD, *qr = Qr + (size_t)p * DD;
            double *lb = Lb + (size_t)p * DD, *rb = Rb + (size_t)p * DD;
            double logp = 0.0;
            for (int d = 0; d < D; ++d) {
                const double sqa = ea[d] * ea[d], sqb = eb[d] * eb[d];
                pinv[d] = 1.0 / (1.0 / sqa + 1.0 / sqb);
                pa[d] = pinv[d] / sqa;
                pb[d] = pinv[d] / sqb;
                logp += log(pinv[d]);
            }
            for (int i = 0; i < D; ++i)
                for (int j = 0; j < D; ++j) St[i * D + j] = Sigma[i * D + j] + (i == j ? pinv[i] : 0.0);
            if (tic_cholesky(D, St, Lc) != 0) { rc = -2; goto done; }
            double logdet = 0.0;
            for (int d = 0; d < D; ++d) logdet += 2.0 * log(Lc[d * D + d]);
            inverse_from_cholesky(D, Lc, bab, work);
            const double log_c = -0.5 * (logdet - logp);
            for (int i = 0; i < D; ++i) {
                const double sqa = ea[i] * ea[i], sqb = eb[i] * eb[i], dinv = 1.0 / (sqa + sqb);
                for (int j = 0; j < D; ++j) {
                    const double bij = bab[i * D + j];
                    lm[i * D + j] = -bij * pa[j] + (i == j ? 1.0 / sqa : 0.0);
                    rm[i * D + j] = i == j ? pb[i] : 0.0;
                    ql[i * D + j] = -0.5 * (pa[i] * bij * pa[j] + (i == j ? dinv : 0.0));
                    qr[i * D + j] = -0.5 * (pb[i] * bij * pb[j] + (i == j ? dinv : 0.0));
                    lb[i * D + j] = i == j;
                }
            }
            for (int i = 0; i < D; ++i)                   /* Rb = Lm^T Rm = Lm^T diag(pb) */
                for (int j = 0; j < D; ++j) rb[i * D + j] = lm[j * D + i] * pb[j];
            cl[p] = log_c + log(sf2[a] * sf2[b]);
            cr[p] = 0.0;
            for (int d = 0; d < D; ++d) {
                am[(size_t)p * D + d] = pa[d];
                bm[(size_t)p * D + d] = pb[d];
            }
            memcpy(sa + (size_t)p * n, beta + (size_t)a * n, sizeof(double) * (size_t)n);
            memcpy(sb + (size_t)p * n, beta + (size_t)b * n, sizeof(double) * (size_t)n);
            flags[p] = F_UNWEIGHTED | (direct ? F_DIRECT : 0);
            extra[p] = -M[a] * M[b];
            if (!bounded_everywhere
                && (ratio_everywhere || !off_pair_bounded(D, E, grad, a, b, Tc, bab, scale_S, scale_dS))
                && ratio_off_pair(n, D, Sigma, ea, eb, lam + (size_t)a * D, VL + (size_t)a * DD, lam + (size_t)b * D,
                                  VL + (size_t)b * DD, log1p_sum[a] + log1p_sum[b], nuT, lm, rm, ql, qr, cl + p,
                                  nwork)) {
                /* the ratio form (issue 25): z_ij = log(Q_ij / (q^a_i q^b_j)), S_ab = sum_ij bq^a_i expm1(z_ij) bq^b_j;
                 * G = bq^a exp(z) bq^b is the bounded form's G, so am, bm and Bab (dS/dSigma) stay */
                cr[p] = 0.0;
                memcpy(lb, lm, sizeof(double) * (size_t)DD);
                memcpy(rb, rm, sizeof(double) * (size_t)DD);
                memcpy(sa + (size_t)p * n, bq + (size_t)a * n, sizeof(double) * (size_t)n);
                memcpy(sb + (size_t)p * n, bq + (size_t)b * n, sizeof(double) * (size_t)n);
                flags[p] |= F_RATIO;
                extra[p] = 0.0;
            }
        }
    if (flags_out) memcpy(flags_out, flags, sizeof(int) * (size_t)P);
    if (P > E) {
        const size_t o = (size_t)E * DD, od = (size_t)E * D, on = (size_t)E * n;
        if (tic_mm_moments(P - E, n, D, grad, nu, Lm + o, Ql + o, cl + E, Rm + o, Qr + o, cr + E, am + od, bm + od,
                           NULL, sa + on, sb + on, flags + E, Spairs + E, grad ? sumG + E : NULL,
                           grad ? sumu + od : NULL, grad ? U2 + o : NULL, Lb + o, Rb + o,
                           degrees_out ? degrees_out + E : NULL, row1 ? row1 + on : NULL,
                           col1 ? col1 + on : NULL) != 0) {
            rc = -1;
            goto done;
        }
    }
    p = 0;
    for (int pass = 0; pass < 2; ++pass)
        for (int a = 0; a < E; ++a)
            for (int b = a + pass; b < (pass ? E : a + 1); ++b, ++p)
                S[a * E + b] = S[b * E + a] = Spairs[p] + extra[p];
    /* dM/dmu = g is the mean's own by-product: given without grad too, for the augmented propagation's
     * gradient form T_d = dM/dmu^T (Stein), which a J-only call needs but none of the other derivatives */
    if (dM_dm)
        for (size_t k = 0; k < (size_t)E * D; ++k) dM_dm[k] = g[k];
    if (!grad) goto done;

    /* ---- derivatives ---- */
    for (int a = 0; a < E; ++a) {
        const double *wa = wT + nD * a, *bqa = bq + (size_t)a * n, *bi = B_inv + (size_t)a * DD;
        const double *ga = g + (size_t)a * D;
        double *ha = H + (size_t)a * DD, *t3 = dMdm_ds + (size_t)a * DD * D;
        /* H_a = sum_i c_i w_i w_i^T and T3_a = sum_i c_i w_i (x) w_i (x) w_i (c = beta q) are symmetric in all
         * their indices: each distinct entry is one dot product over i, on the columns of w */
        for (int l = 0; l < D; ++l)
            for (int j = l; j < D; ++j) {
                const double *xl = wa + (size_t)l * n, *xj = wa + (size_t)j * n;
                for (int i = 0; i < n; ++i) y1[i] = bqa[i] * xl[i] * xj[i];
                ha[l * D + j] = ha[j * D + l] = vsum(y1, NULL, n);
                for (int k = j; k < D; ++k) {
                    const double t = vsum(y1, wa + (size_t)k * n, n);
                    t3[(l * D + j) * D + k] = t3[(l * D + k) * D + j] = t3[(j * D + l) * D + k] = t;
                    t3[(j * D + k) * D + l] = t3[(k * D + l) * D + j] = t3[(k * D + j) * D + l] = t;
                }
            }
        for (int l = 0; l < D; ++l)
            for (int j = 0; j < D; ++j) ha[l * D + j] -= M[a] * bi[l * D + j];
        /* dg_a/dSigma [l, j, k] = 1/2 (T3 - g_l Binv_jk - Binv_lj g_k - Binv_lk g_j) */
        for (int l = 0; l < D; ++l)
            for (int j = 0; j < D; ++j)
                for (int k = 0; k < D; ++k) {
                    double *t = t3 + (size_t)(l * D + j) * D + k;
                    *t = 0.5 * (*t - ga[l] * bi[j * D + k] - bi[l * D + j] * ga[k] - bi[l * D + k] * ga[j]);
                }
        for (int k = 0; k < DD; ++k) dM_ds[(size_t)a * DD + k] = 0.5 * ha[k];
    }
    p = 0;
    for (int pass = 0; pass < 2; ++pass)
        for (int a = 0; a < E; ++a)
            for (int b = a + pass; b < (pass ? E : a + 1); ++b, ++p) {
                const double *bab = Bab + (size_t)p * DD, *u2 = U2 + (size_t)p * DD;
                const double *ha = H + (size_t)a * DD, *hb = H + (size_t)b * DD;
                double *dmu = dS_dm + ((size_t)a * E + b) * D, *dsg = dS_ds + ((size_t)a * E + b) * DD;
                if (pass)                                   /* the diagonal pairs' before the off-diagonal setup */
                    pair_dmu(n, D, a, b, p, flags[p], Bab, sumu, g, M, Lm, Rm, Ql, Qr, row1, col1, nuT, wT, bq, q,
                             beta, Wq, nwork, St, dmu);
                double *xw = Xw + (size_t)p * DD;           /* B^-1 U2 B^-1 */
                for (int i = 0; i < D; ++i)
                    for (int j = 0; j < D; ++j) {
                        double s = 0.0;
                        for (int k = 0; k < D; ++k) s += u2[i * D + k] * bab[k * D + j];
                        work[i * D + j] = s;
                    }
                for (int i = 0; i < D; ++i)
                    for (int j = 0; j < D; ++j) {
                        double s = 0.0;
                        for (int k = 0; k < D; ++k) s += bab[i * D + k] * work[k * D + j];
                        xw[i * D + j] = 0.5 * (s - sumG[p] * bab[i * D + j])
                                        - 0.5 * (ha[i * D + j] * M[b] + M[a] * hb[i * D + j]);
                    }
                for (int i = 0; i < D; ++i)
                    for (int j = 0; j < D; ++j) dsg[i * D + j] = 0.5 * (xw[i * D + j] + xw[j * D + i]);
                if (a != b) {
                    memcpy(dS_dm + ((size_t)b * E + a) * D, dmu, sizeof(double) * D);
                    memcpy(dS_ds + ((size_t)b * E + a) * DD, dsg, sizeof(double) * DD);
                }
            }
    /* dC_dm[k, a, j] = (Sigma H_a)_kj; dC_ds[k, a, i, j] = sum_l Sigma_kl dg_ds[a, l, i, j]
     * + 1/2 (delta_ki g_aj + delta_kj g_ai) */
    for (int k = 0; k < D; ++k)
        for (int a = 0; a < E; ++a) {
            const double *ha = H + (size_t)a * DD, *dg = dMdm_ds + (size_t)a * DD * D, *ga = g + (size_t)a * D;
            double *cm = dC_dm + ((size_t)k * E + a) * D, *cs = dC_ds + ((size_t)k * E + a) * DD;
            for (int j = 0; j < D; ++j) {
                double s = 0.0;
                for (int l = 0; l < D; ++l) s += Sigma[k * D + l] * ha[l * D + j];
                cm[j] = s;
            }
            for (int ij = 0; ij < DD; ++ij) {
                double s = 0.0;
                for (int l = 0; l < D; ++l) s += Sigma[k * D + l] * dg[(size_t)l * DD + ij];
                cs[ij] = s;
            }
            for (int j = 0; j < D; ++j) {
                cs[k * D + j] += 0.5 * ga[j];
                cs[j * D + k] += 0.5 * ga[j];
            }
        }
done:
    free(nu); free(nuT); free(wT); free(q); free(bq); free(sa); free(sb); free(small); free(flags);
    free(row1); free(nwork); free(Wq); free(yz);
    return rc;
}

/* ==== The linear policy's moments (policies.LinearPolicy with gSat or the sine; policies.py) ====
 * A Gaussian block: moments M (F), S (F, F), V = cov[x, .] (D, F) of F quantities, and their derivatives along
 * X directions (dM (F, X), dS (F, F, X), dV (D, F, X)): the partials with respect to (m, s, theta) flattened into
 * one axis, or the total derivatives with respect to theta (the propagation's). The steps are those of
 * policies.py: the pre-squash linear moments, _linear_map, _squash. */
typedef struct {
    int F, D, X;
    double *M, *S, *V, *dM, *dS, *dV;
} gblock;

static size_t block_doubles(int F, int D, int X) {
    return (size_t)F * (1 + F + D) * (1 + (size_t)X);
}

static void block_init(gblock *b, int F, int D, int X, double *mem) {
    b->F = F; b->D = D; b->X = X;
    b->M = mem; mem += F;
    b->S = mem; mem += (size_t)F * F;
    b->V = mem; mem += (size_t)D * F;
    b->dM = mem; mem += (size_t)F * X;
    b->dS = mem; mem += (size_t)F * F * X;
    b->dV = mem;
}

/* y = T a, T (K, F): policies._linear_map */
static void block_linear_map(const gblock *in, int K, const double *T, gblock *out) {
    const int F = in->F, D = in->D, X = in->X;
    for (int k = 0; k < K; ++k) {
        double s = 0.0;
        for (int f = 0; f < F; ++f) s += T[k * F + f] * in->M[f];
        out->M[k] = s;
        for (int x = 0; x < X; ++x) {
            double t = 0.0;
            for (int f = 0; f < F; ++f) t += T[k * F + f] * in->dM[(size_t)f * X + x];
            out->dM[(size_t)k * X + x] = t;
        }
    }
    for (int k = 0; k < K; ++k)
        for (int l = 0; l < K; ++l) {
            double s = 0.0;
            for (int f = 0; f < F; ++f)
                for (int g = 0; g < F; ++g) s += T[k * F + f] * in->S[f * F + g] * T[l * F + g];
            out->S[k * K + l] = s;
            double *o = out->dS + ((size_t)k * K + l) * X;
            for (int x = 0; x < X; ++x) o[x] = 0.0;
            for (int f = 0; f < F; ++f)
                for (int g = 0; g < F; ++g) {
                    const double t = T[k * F + f] * T[l * F + g];
                    if (t == 0.0) continue;
                    const double *d = in->dS + ((size_t)f * F + g) * X;
                    for (int x = 0; x < X; ++x) o[x] += t * d[x];
                }
        }
    for (int d = 0; d < D; ++d)
        for (int k = 0; k < K; ++k) {
            double s = 0.0;
            for (int f = 0; f < F; ++f) s += in->V[d * F + f] * T[k * F + f];
            out->V[d * K + k] = s;
            double *o = out->dV + ((size_t)d * K + k) * X;
            for (int x = 0; x < X; ++x) o[x] = 0.0;
            for (int f = 0; f < F; ++f) {
                const double t = T[k * F + f];
                if (t == 0.0) continue;
                const double *dv = in->dV + ((size_t)d * F + f) * X;
                for (int x = 0; x < X; ++x) o[x] += t * dv[x];
            }
        }
}

/* u = mid + half sin(a) for a ~ N(M, S): policies._squash (exact Gaussian identities, Stein's lemma for C) */
static void block_sine(const gblock *in, const double *mid, const double *half, gblock *out, double *work) {
    const int F = in->F, D = in->D, X = in->X;
    double *damp = work, *sn = work + F, *cs = work + 2 * F, *ms = work + 3 * F;
    for (int a = 0; a < F; ++a) {
        damp[a] = exp(-0.5 * in->S[a * F + a]);
        sn[a] = sin(in->M[a]);
        cs[a] = cos(in->M[a]);
        ms[a] = damp[a] * sn[a];
        out->M[a] = mid[a] + half[a] * ms[a];
        const double c1 = half[a] * damp[a] * cs[a], c2 = -0.5 * half[a] * ms[a];
        const double *dm = in->dM + (size_t)a * X, *dsa = in->dS + ((size_t)a * F + a) * X;
        for (int x = 0; x < X; ++x) out->dM[(size_t)a * X + x] = c1 * dm[x] + c2 * dsa[x];
    }
    for (int a = 0; a < F; ++a)
        for (int b = 0; b < F; ++b) {
            const double va = in->S[a * F + a], vb = in->S[b * F + b], sab = in->S[a * F + b];
            const double diff = in->M[a] - in->M[b], summ = in->M[a] + in->M[b];
            const double Pp = exp(-0.5 * (va + vb - 2.0 * sab)), Rr = exp(-0.5 * (va + vb + 2.0 * sab));
            const double cd = cos(diff), cm = cos(summ), sd = sin(diff), sm = sin(summ);
            const double second = 0.5 * (Pp * cd - Rr * cm), hh = half[a] * half[b];
            out->S[a * F + b] = hh * (second - ms[a] * ms[b]);
            const double d_ma = 0.5 * (-Pp * sd + Rr * sm), d_mb = 0.5 * (Pp * sd + Rr * sm);
            const double d_var = 0.5 * (-0.5 * Pp * cd + 0.5 * Rr * cm), d_sab = 0.5 * (Pp * cd + Rr * cm);
            const double ka = hh * (d_ma - damp[a] * cs[a] * ms[b]), kb = hh * (d_mb - ms[a] * damp[b] * cs[b]);
            const double kva = hh * (d_var + 0.5 * ms[a] * ms[b]), kvb = hh * (d_var + 0.5 * ms[a] * ms[b]);
            const double kab = hh * d_sab;
            const double *dma = in->dM + (size_t)a * X, *dmb = in->dM + (size_t)b * X;
            const double *dsaa = in->dS + ((size_t)a * F + a) * X, *dsbb = in->dS + ((size_t)b * F + b) * X;
            const double *dsab = in->dS + ((size_t)a * F + b) * X;
            double *o = out->dS + ((size_t)a * F + b) * X;
            for (int x = 0; x < X; ++x)
                o[x] = ka * dma[x] + kb * dmb[x] + kva * dsaa[x] + kvb * dsbb[x] + kab * dsab[x];
        }
    for (int b = 0; b < F; ++b) {
        const double factor = half[b] * damp[b] * cs[b];
        const double dfm = -half[b] * damp[b] * sn[b], dfv = -0.5 * factor;
        const double *dmb = in->dM + (size_t)b * X, *dsbb = in->dS + ((size_t)b * F + b) * X;
        for (int d = 0; d < D; ++d) {
            const double v = in->V[d * F + b];
            out->V[d * F + b] = v * factor;
            const double *dv = in->dV + ((size_t)d * F + b) * X;
            double *o = out->dV + ((size_t)d * F + b) * X;
            for (int x = 0; x < X; ++x) o[x] = dv[x] * factor + v * (dfm * dmb[x] + dfv * dsbb[x]);
        }
    }
}

/* u = squash(pre) into out: kind 1 gSat (a = (u~, 3 u~), sin(a) exactly, u = mid + half (9/8 sin u~ + 1/8 sin 3u~)),
 * 0 the sine (policies._gsat, _squash). a2, s2: blocks of 2F quantities; T (2F F), Kt (F 2F), work (8 F), mid, half
 * (2F each): scratch. */
static void block_squash(int kind, const gblock *pre, const double *lower, const double *upper, gblock *a2,
                         gblock *s2, double *T, double *Kt, double *work, double *mid, double *half, gblock *out) {
    const int F = pre->F, F2 = 2 * F;
    double *M = out->M;
    if (kind == 1) {
        for (int k = 0; k < F2; ++k) {
            for (int f = 0; f < F; ++f) T[k * F + f] = (k % F == f) ? (k < F ? 1.0 : 3.0) : 0.0;
            mid[k] = 0.0;
            half[k] = 1.0;
        }
        block_linear_map(pre, F2, T, a2);
        block_sine(a2, mid, half, s2, work);
        for (int f = 0; f < F; ++f)
            for (int k = 0; k < F2; ++k)
                Kt[f * F2 + k] = (k % F == f) ? (k < F ? 9.0 / 8.0 : 1.0 / 8.0) * (0.5 * (upper[f] - lower[f])) : 0.0;
        block_linear_map(s2, F, Kt, out);
        for (int f = 0; f < F; ++f) M[f] += 0.5 * (upper[f] + lower[f]);
    } else {
        for (int f = 0; f < F; ++f) {
            mid[f] = 0.5 * (upper[f] + lower[f]);
            half[f] = 0.5 * (upper[f] - lower[f]);
        }
        block_sine(pre, mid, half, out, work);
    }
}

/* The moments of u = squash(A x + b) for x ~ N(m, s) (normalised units of the policy's input), with their
 * derivatives along X directions given by dm (D, X), ds (D, D, X), dA (F, D, X), db (F, X). kind: 0 the sine,
 * 1 gSat (policies.Squashing). Outputs M (F), S (F, F), V = cov[x, u] (D, F), dM (F, X), dS (F, F, X),
 * dV (D, F, X). Returns 0, or -1 when memory could not be allocated. */
int tic_policy_linear(int F, int D, int X, int kind, const double *A, const double *b, const double *lower,
                      const double *upper, const double *m, const double *s, const double *dm, const double *ds,
                      const double *dA, const double *db, double *M, double *S, double *V, double *dM, double *dS,
                      double *dV) {
    const int F2 = 2 * F;
    double *mem = malloc(sizeof(double) * (block_doubles(F, D, X) + 2 * block_doubles(F2, D, X)
                                           + (size_t)F2 * (F + F2 + 4) + (size_t)D * F + 4 * (size_t)F2));
    if (!mem) return -1;
    gblock pre, a2, s2, out;
    double *p = mem;
    block_init(&pre, F, D, X, p); p += block_doubles(F, D, X);
    block_init(&a2, F2, D, X, p); p += block_doubles(F2, D, X);
    block_init(&s2, F2, D, X, p); p += block_doubles(F2, D, X);
    double *T = p; p += (size_t)F2 * F;
    double *Kt = p; p += (size_t)F * F2;
    double *work = p; p += 4 * (size_t)F2;
    double *sAT = p; p += (size_t)D * F;
    double *mid = p; p += F2;
    double *half = p; p += F2;
    /* pre-squash: M = A m + b, S = A s A^T, V = s A^T, and their derivatives */
    for (int d = 0; d < D; ++d)
        for (int f = 0; f < F; ++f) {
            double t = 0.0;
            for (int e = 0; e < D; ++e) t += s[d * D + e] * A[f * D + e];
            sAT[d * F + f] = t;
            pre.V[d * F + f] = t;
        }
    for (int f = 0; f < F; ++f) {
        double t = b[f];
        for (int d = 0; d < D; ++d) t += A[f * D + d] * m[d];
        pre.M[f] = t;
        for (int g = 0; g < F; ++g) {
            double u = 0.0;
            for (int d = 0; d < D; ++d) u += A[f * D + d] * sAT[d * F + g];
            pre.S[f * F + g] = u;
        }
        for (int x = 0; x < X; ++x) {
            double u = db[(size_t)f * X + x];
            for (int d = 0; d < D; ++d) u += A[f * D + d] * dm[(size_t)d * X + x] + dA[((size_t)f * D + d) * X + x] * m[d];
            pre.dM[(size_t)f * X + x] = u;
        }
    }
    /* dS[f, g] = dA_f s A_g^T + A_f ds A_g^T + A_f s dA_g^T; dV[d, f] = ds_d A_f^T + s_d dA_f^T */
    for (int f = 0; f < F; ++f)
        for (int g = 0; g < F; ++g) {
            double *o = pre.dS + ((size_t)f * F + g) * X;
            for (int x = 0; x < X; ++x) o[x] = 0.0;
            for (int d = 0; d < D; ++d) {
                const double *daf = dA + ((size_t)f * D + d) * X, *dag = dA + ((size_t)g * D + d) * X;
                const double wf = sAT[d * F + g], wg = sAT[d * F + f];   /* (s A^T)[d, g], (A s)[f, d] = (s A^T)[d, f] */
                for (int x = 0; x < X; ++x) o[x] += daf[x] * wf + wg * dag[x];
                for (int e = 0; e < D; ++e) {
                    const double t = A[f * D + d] * A[g * D + e];
                    const double *dse = ds + ((size_t)d * D + e) * X;
                    for (int x = 0; x < X; ++x) o[x] += t * dse[x];
                }
            }
        }
    for (int d = 0; d < D; ++d)
        for (int f = 0; f < F; ++f) {
            double *o = pre.dV + ((size_t)d * F + f) * X;
            for (int x = 0; x < X; ++x) o[x] = 0.0;
            for (int e = 0; e < D; ++e) {
                const double af = A[f * D + e], sde = s[d * D + e];
                const double *dse = ds + ((size_t)d * D + e) * X, *dae = dA + ((size_t)f * D + e) * X;
                for (int x = 0; x < X; ++x) o[x] += dse[x] * af + sde * dae[x];
            }
        }
    out.F = F; out.D = D; out.X = X;
    out.M = M; out.S = S; out.V = V; out.dM = dM; out.dS = dS; out.dV = dV;
    block_squash(kind, &pre, lower, upper, &a2, &s2, T, Kt, work, mid, half, &out);
    free(mem);
    return 0;
}


static void chol_solve_cols(int k, const double *L, double *b, int cols);

/* The RBF policy's pre-squash moments (policies.RBFPolicy._pre_squash_moments, TPAMI 2015 eqs. (20)-(23)) in
 * forward mode: u~_f = sum_i beta_if exp(-1/2 (x - c_i)^T Lam^-1 (x - c_i)), Lam = diag(exp(2 log l)), at
 * x ~ N(m, s) (normalised units, Pn dims), nc centres, F outputs. Directions x < X: the input's dm (Pn, X),
 * ds (Pn, Pn, X) plus theta's own unit direction x (theta = [c (nc Pn), log l (Pn), beta (nc F)]; pseudo != 0:
 * the last block is the pseudo-targets t, beta = (K + sn2 I)^-1 t, policies.PseudoTargetRBFPolicy). Fills pre's
 * M, S, V = cov[x, u~] (Pn, F) and their derivatives. Returns 0, -1 (memory), -2 (a factorisation failed). */
static int rbf_presquash(int nc, int Pn, int F, int X, int pseudo, const double *c, const double *logl,
                         const double *beta, double sn2, const double *m, const double *s, const double *dm,
                         const double *ds, gblock *pre) {
    const int PP = Pn * Pn, n2 = nc * nc;
    const size_t need = 8 * (size_t)PP + 4 * (size_t)Pn + (size_t)nc * (2 * Pn + 4) + (size_t)n2 * (Pn + 6)
                        + (size_t)nc * F * 4 + (size_t)F * Pn * 2 + 2 * (size_t)n2 + (size_t)nc + 16;
    double *mem = malloc(sizeof(double) * need);
    if (!mem) return -1;
    double *p = mem;
#define TAKE(name, count) double *name = p; p += (count)
    TAKE(lam, Pn); TAKE(Q, PP); TAKE(L, PP); TAKE(Qi, PP); TAKE(Q2, PP); TAKE(L2, PP); TAKE(Q2i, PP); TAKE(tmp, PP);
    TAKE(dQ, PP);
    TAKE(a, (size_t)nc * Pn); TAKE(Gv, nc); TAKE(dG, nc); TAKE(da, (size_t)nc * Pn);
    TAKE(a2, (size_t)n2 * Pn); TAKE(Qm, n2); TAKE(dQm, n2); TAKE(KA, n2); TAKE(LA, n2); TAKE(dbeta, (size_t)nc * F);
    TAKE(rhs, (size_t)nc * F); TAKE(g, (size_t)F * Pn); TAKE(dg, (size_t)F * Pn); TAKE(dnu, Pn); TAKE(w, Pn);
    TAKE(Kc, n2);
#undef TAKE
    int rc = 0;
    double sum_logl = 0.0, logdet = 0.0, logdet2 = 0.0, half_lam = 0.0;
    for (int d = 0; d < Pn; ++d) {
        lam[d] = exp(2.0 * logl[d]);
        sum_logl += logl[d];
        half_lam += 0.5 * log(0.5 * lam[d]);
    }
    for (int i = 0; i < PP; ++i) {
        Q[i] = s[i];
        Q2[i] = s[i];
    }
    for (int d = 0; d < Pn; ++d) {
        Q[d * Pn + d] += lam[d];
        Q2[d * Pn + d] += 0.5 * lam[d];
    }
    if (tic_cholesky(Pn, Q, L) != 0 || tic_cholesky(Pn, Q2, L2) != 0) { rc = -2; goto done; }
    inverse_from_cholesky(Pn, L, Qi, tmp);
    inverse_from_cholesky(Pn, L2, Q2i, tmp);
    for (int d = 0; d < Pn; ++d) {
        logdet += 2.0 * log(L[d * Pn + d]);
        logdet2 += 2.0 * log(L2[d * Pn + d]);
    }
    /* first moments: G_i, a_i = Q^-1 (m - c_i), M, g = dM/dm, V = s g^T */
    for (int f = 0; f < F; ++f) {
        pre->M[f] = 0.0;
        for (int d = 0; d < Pn; ++d) g[f * Pn + d] = 0.0;
    }
    for (int i = 0; i < nc; ++i) {
        double *ai = a + (size_t)i * Pn;
        for (int d = 0; d < Pn; ++d) ai[d] = m[d] - c[i * Pn + d];
        double quad = 0.0;
        for (int d = 0; d < Pn; ++d) w[d] = ai[d];
        chol_solve_cols(Pn, L, ai, 1);
        for (int d = 0; d < Pn; ++d) quad += w[d] * ai[d];
        Gv[i] = exp(sum_logl - 0.5 * logdet - 0.5 * quad);
        for (int f = 0; f < F; ++f) {
            const double bg = beta[i * F + f] * Gv[i];
            pre->M[f] += bg;
            for (int d = 0; d < Pn; ++d) g[f * Pn + d] -= bg * ai[d];
        }
    }
    for (int d = 0; d < Pn; ++d)
        for (int f = 0; f < F; ++f) {
            double t = 0.0;
            for (int e = 0; e < Pn; ++e) t += s[d * Pn + e] * g[f * Pn + e];
            pre->V[d * F + f] = t;
        }
    /* second moments: Qm_ij = kappa_ij G2_ij, E2 = beta^T Qm beta, S = E2 - M M^T */
    for (int i = 0; i < nc; ++i)
        for (int j = 0; j < nc; ++j) {
            double *aij = a2 + ((size_t)i * nc + j) * Pn;
            double kq = 0.0, quad = 0.0;
            for (int d = 0; d < Pn; ++d) {
                const double dd = c[i * Pn + d] - c[j * Pn + d];
                kq += dd * dd / lam[d];
                aij[d] = m[d] - 0.5 * (c[i * Pn + d] + c[j * Pn + d]);
                w[d] = aij[d];
            }
            chol_solve_cols(Pn, L2, aij, 1);
            for (int d = 0; d < Pn; ++d) quad += w[d] * aij[d];
            Qm[i * nc + j] = exp(-0.25 * kq) * exp(half_lam - 0.5 * logdet2 - 0.5 * quad);
            if (pseudo) Kc[i * nc + j] = exp(-0.5 * kq);
        }
    for (int f = 0; f < F; ++f)
        for (int h = 0; h < F; ++h) {
            double t = 0.0;
            for (int i = 0; i < nc; ++i) {
                double r = 0.0;
                for (int j = 0; j < nc; ++j) r += Qm[i * nc + j] * beta[j * F + h];
                t += beta[i * F + f] * r;
            }
            pre->S[f * F + h] = t - pre->M[f] * pre->M[h];
        }
    for (int f = 0; f < F; ++f)
        for (int h = f + 1; h < F; ++h)
            pre->S[f * F + h] = pre->S[h * F + f] = 0.5 * (pre->S[f * F + h] + pre->S[h * F + f]);
    if (pseudo && X) {
        for (int i = 0; i < n2; ++i) KA[i] = Kc[i];
        for (int i = 0; i < nc; ++i) KA[i * nc + i] += sn2;
        if (tic_cholesky(nc, KA, LA) != 0) { rc = -2; goto done; }
    }
    /* the directions */
    const int nP = nc * Pn;
    for (int x = 0; x < X; ++x) {
        /* theta's own direction: dc (one entry), dlogl (one entry) or dbeta / dt (one entry) */
        int ci = -1, cd = -1, ld = -1, bi = -1, bf = -1;
        if (x < nP) { ci = x / Pn; cd = x % Pn; }
        else if (x < nP + Pn) ld = x - nP;
        else if (x < nP + Pn + nc * F) { bi = (x - nP - Pn) / F; bf = (x - nP - Pn) % F; }
        const double dl = ld >= 0 ? 1.0 : 0.0;
        for (int d = 0; d < Pn; ++d) w[d] = (d == ld) ? 2.0 * lam[d] : 0.0;     /* dLam */
        const double *dmx = dm, *dsx = ds;
        double trQ = 0.0, trQ2 = 0.0;
        for (int d = 0; d < Pn; ++d)
            for (int e = 0; e < Pn; ++e) {
                const double v = dsx[((size_t)d * Pn + e) * X + x];
                dQ[d * Pn + e] = v;
                trQ += Qi[e * Pn + d] * v;
                trQ2 += Q2i[e * Pn + d] * v;
            }
        for (int d = 0; d < Pn; ++d) {
            trQ += Qi[d * Pn + d] * w[d];
            trQ2 += Q2i[d * Pn + d] * 0.5 * w[d];
        }
        /* dbeta */
        for (int k = 0; k < nc * F; ++k) dbeta[k] = 0.0;
        if (!pseudo) {
            if (bi >= 0) dbeta[bi * F + bf] = 1.0;
        } else {
            /* dbeta = A^-1 (dt - dK beta), dK_ij = K_ij (-sum_d delta_d ddelta_d / lam_d + sum_d delta_d^2 dlogl_d / lam_d) */
            for (int k = 0; k < nc * F; ++k) rhs[k] = 0.0;
            if (bi >= 0) rhs[bi * F + bf] = 1.0;
            if (ci >= 0 || ld >= 0) {
                for (int i = 0; i < nc; ++i)
                    for (int j = 0; j < nc; ++j) {
                        double dk = 0.0;
                        if (ci >= 0 && (i == ci) != (j == ci)) {
                            const double dd = c[i * Pn + cd] - c[j * Pn + cd];
                            dk -= dd * (i == ci ? 1.0 : -1.0) / lam[cd];
                        }
                        if (ld >= 0) {
                            const double dd = c[i * Pn + ld] - c[j * Pn + ld];
                            dk += dd * dd / lam[ld];
                        }
                        if (dk == 0.0) continue;
                        dk *= Kc[i * nc + j];
                        for (int f = 0; f < F; ++f) rhs[i * F + f] -= dk * beta[j * F + f];
                    }
            }
            chol_solve_cols(nc, LA, rhs, F);
            for (int k = 0; k < nc * F; ++k) dbeta[k] = rhs[k];
        }
        /* first moments */
        for (int f = 0; f < F; ++f) {
            pre->dM[(size_t)f * X + x] = 0.0;
            for (int d = 0; d < Pn; ++d) dg[f * Pn + d] = 0.0;
        }
        for (int i = 0; i < nc; ++i) {
            const double *ai = a + (size_t)i * Pn;
            double *dai = da + (size_t)i * Pn;
            double lin = 0.0, qf = 0.0;
            for (int d = 0; d < Pn; ++d) {
                dnu[d] = dmx[(size_t)d * X + x] - (i == ci && d == cd ? 1.0 : 0.0);
                lin += ai[d] * dnu[d];
            }
            for (int d = 0; d < Pn; ++d) {
                double t = w[d] * ai[d];
                for (int e = 0; e < Pn; ++e) t += dQ[d * Pn + e] * ai[e];
                qf += ai[d] * t;
                dai[d] = dnu[d] - t;                                   /* dnu - dQ a */
            }
            chol_solve_cols(Pn, L, dai, 1);
            dG[i] = Gv[i] * (dl - 0.5 * trQ - lin + 0.5 * qf);
            for (int f = 0; f < F; ++f) {
                const double b = beta[i * F + f], db = dbeta[i * F + f];
                const double dbg = db * Gv[i] + b * dG[i];
                pre->dM[(size_t)f * X + x] += dbg;
                for (int d = 0; d < Pn; ++d) dg[f * Pn + d] -= dbg * ai[d] + b * Gv[i] * dai[d];
            }
        }
        for (int d = 0; d < Pn; ++d)
            for (int f = 0; f < F; ++f) {
                double t = 0.0;
                for (int e = 0; e < Pn; ++e) t += dsx[((size_t)d * Pn + e) * X + x] * g[f * Pn + e] + s[d * Pn + e] * dg[f * Pn + e];
                pre->dV[((size_t)d * F + f) * X + x] = t;
            }
        /* second moments */
        for (int i = 0; i < nc; ++i)
            for (int j = 0; j < nc; ++j) {
                const double *aij = a2 + ((size_t)i * nc + j) * Pn;
                double dk = 0.0, lin = 0.0, qf = 0.0;
                if (ci >= 0 && (i == ci) != (j == ci)) {
                    const double dd = c[i * Pn + cd] - c[j * Pn + cd];
                    dk -= 0.5 * dd * (i == ci ? 1.0 : -1.0) / lam[cd];
                }
                if (ld >= 0) {
                    const double dd = c[i * Pn + ld] - c[j * Pn + ld];
                    dk += 0.5 * dd * dd / lam[ld];
                }
                for (int d = 0; d < Pn; ++d) {
                    double dn = dmx[(size_t)d * X + x];
                    if (d == cd) dn -= 0.5 * ((i == ci ? 1.0 : 0.0) + (j == ci ? 1.0 : 0.0));
                    lin += aij[d] * dn;
                    double t = 0.5 * w[d] * aij[d];
                    for (int e = 0; e < Pn; ++e) t += dQ[d * Pn + e] * aij[e];
                    qf += aij[d] * t;
                }
                dQm[i * nc + j] = Qm[i * nc + j] * (dk + dl - 0.5 * trQ2 - lin + 0.5 * qf);
            }
        for (int f = 0; f < F; ++f)
            for (int h = 0; h < F; ++h) {
                double t = 0.0;
                for (int i = 0; i < nc; ++i)
                    for (int j = 0; j < nc; ++j)
                        t += (dbeta[i * F + f] * beta[j * F + h] + beta[i * F + f] * dbeta[j * F + h]) * Qm[i * nc + j]
                             + beta[i * F + f] * beta[j * F + h] * dQm[i * nc + j];
                pre->dS[((size_t)f * F + h) * X + x] = t - pre->dM[(size_t)f * X + x] * pre->M[h]
                                                       - pre->M[f] * pre->dM[(size_t)h * X + x];
            }
    }
done:
    free(mem);
    return rc;
}


/* The RBF policy's moments (kind 3 + 2 pseudo + gsat, pol as in the augmented step's spec comment): the
 * pre-squash block (rbf_presquash), then the squashing (block_squash), in the normalised input's units. */
static int rbf_policy(int nc, int Pn, int F, int X, int kind, const long long *pol, const double *m, const double *s,
                      const double *dm, const double *ds, double *M, double *S, double *V, double *dM, double *dS,
                      double *dV) {
#define ADDR(arr, k) ((const double *)(size_t)(arr)[k])
    const int F2 = 2 * F, pseudo = (kind - 3) >> 1, gsat = (kind - 3) & 1;
    double *mem = malloc(sizeof(double) * (block_doubles(F, Pn, X) + 2 * block_doubles(F2, Pn, X)
                                           + (size_t)F2 * (F + F2 + 4) + 4 * (size_t)F2 + 8));
    if (!mem) return -1;
    gblock pre, a2, s2, out;
    double *p = mem;
    block_init(&pre, F, Pn, X, p); p += block_doubles(F, Pn, X);
    block_init(&a2, F2, Pn, X, p); p += block_doubles(F2, Pn, X);
    block_init(&s2, F2, Pn, X, p); p += block_doubles(F2, Pn, X);
    double *T = p; p += (size_t)F2 * F;
    double *Kt = p; p += (size_t)F * F2;
    double *work = p; p += 4 * (size_t)F2;
    double *mid = p; p += F2;
    double *half = p; p += F2;
    int rc = rbf_presquash(nc, Pn, F, X, pseudo, ADDR(pol, 0), ADDR(pol, 1), ADDR(pol, 2), ADDR(pol, 7)[0], m, s, dm,
                           ds, &pre);
    if (rc == 0) {
        out.F = F; out.D = Pn; out.X = X;
        out.M = M; out.S = S; out.V = V; out.dM = dM; out.dS = dS; out.dV = dV;
        block_squash(gsat, &pre, ADDR(pol, 3), ADDR(pol, 4), &a2, &s2, T, Kt, work, mid, half, &out);
    }
    free(mem);
    return rc;
#undef ADDR
}

/* ==== One predicted step x_t -> x_{t+1} (propagation.propagate_step) with the linear policy and the GP ====
 * pol: addresses of A (F, D), b (F), lower, upper (F), state_offset, state_scale (D); kind as tic_policy_linear.
 * gp: addresses of support (n, D + F), beta (E, n), lengthscales (E, D + F), signal_var (E), diag_w (E, n, n),
 * W (E, n, n), nf (E ints), fac (2E addresses), ford (2E ints) (tic_mm_gaussian_moments' inputs) and of the
 * model's x_mean, x_std (D + F), y_mean, y_std (E = D) (gp.GPDynamicsModel.predict_moments' normalisation).
 * noise: D variances added to the predicted covariance of Delta, or NULL. m (D), s (D, D) and, with grad,
 * dm (D, P), ds (D, D, P), P = F D + F (theta = [A row-major, b]). Outputs m1, s1, dm1, ds1 likewise;
 * *repairs is incremented when the GP's predicted covariance had to be clipped to PSD (predict_moments).
 * Returns 0; -1 out of memory; -2 a factorisation failed; -3 the joint input covariance is not finite or not
 * positive semi-definite beyond round-off (check_gaussian_input's rule). On a nonzero return the caller runs
 * the numpy step, which raises the error that names the problem. */
/* The GP's input in its normalised units, from the joint (m_z, s_z) in original units: check_gaussian_input's
 * rule first (finite, positive semi-definite beyond round-off, 1e-6 of the largest entry; -3 otherwise), then
 * mu = (m_z - x_mean) / x_std, Sig = s_z / (x_std x_std^T), and with X > 0 the joint's sensitivities scaled
 * into the same units in place (dmu = dm_z / x_std, dSigma = ds_z / (x_std x_std^T): the GP's partials apply to
 * them as they are). lam, V, work: scratch of Dz, Dz x Dz and Dz x Dz doubles. The plain step (tic_step) and
 * the augmented one (aj_model) share it. */
static int gp_normalised_input(int Dz, int X, const double *x_mean, const double *x_std, const double *m_z,
                               const double *s_z, double *dm_z, double *ds_z, double *mu, double *Sig, double *lam,
                               double *V, double *work) {
    const int DzDz = Dz * Dz;
    double smax = 0.0;
    for (int k = 0; k < Dz; ++k)
        if (!isfinite(m_z[k])) return -3;
    for (int k = 0; k < DzDz; ++k) {
        if (!isfinite(s_z[k])) return -3;
        if (fabs(s_z[k]) > smax) smax = fabs(s_z[k]);
    }
    tic_sym_eig(Dz, s_z, lam, V, work);
    for (int k = 0; k < Dz; ++k)
        if (lam[k] < -1e-6 * smax) return -3;
    for (int i = 0; i < Dz; ++i) {
        mu[i] = (m_z[i] - x_mean[i]) / x_std[i];
        for (int j = 0; j < Dz; ++j) Sig[i * Dz + j] = s_z[i * Dz + j] / (x_std[i] * x_std[j]);
    }
    for (int j = 0; j < Dz && X > 0; ++j) {
        for (int x = 0; x < X; ++x) dm_z[(size_t)j * X + x] /= x_std[j];
        for (int k = 0; k < Dz; ++k) {
            const double q = 1.0 / (x_std[j] * x_std[k]);
            double *o = ds_z + ((size_t)j * Dz + k) * X;
            for (int x = 0; x < X; ++x) o[x] *= q;
        }
    }
    return 0;
}

/* The GP's moments of the normalised input (mu, Sig) as predict_moments gives them: tic_mm_gaussian_moments on
 * the GP packed in gp (its arrays by address), the PSD clip of S (counted in *repairs), then M and S in the
 * outputs' original units (C and the partials stay normalised: each caller scales what it uses). lam, V, work:
 * scratch of E, E x E and E x E doubles. The plain step (tic_step) and the augmented one (aj_model) share it. */
static int gp_moments_original_units(int n, int Dz, int E, int grad, int direct, const long long *gp, const double *mu,
                                     const double *Sig, double *M, double *S, double *C, double *gdM_dm,
                                     double *gdM_ds, double *gdS_dm, double *gdS_ds, double *gdC_dm, double *gdC_ds,
                                     double *gdMdm_ds, double *lam, double *V, double *work, int *repairs) {
#define ADDR(arr, k) ((const double *)(size_t)(arr)[k])
    const double *y_mean = ADDR(gp, 11), *y_std = ADDR(gp, 12);
    int rc = tic_mm_gaussian_moments(n, Dz, E, grad, direct, ADDR(gp, 0), ADDR(gp, 1), ADDR(gp, 2), ADDR(gp, 3),
                                     ADDR(gp, 4), ADDR(gp, 5), (const int *)(size_t)gp[6],
                                     (const long long *)(size_t)gp[7], (const int *)(size_t)gp[8], mu, Sig, M, S, C,
                                     gdM_dm, gdM_ds, gdS_dm, gdS_ds, gdC_dm, gdC_ds, gdMdm_ds, NULL, NULL);
#undef ADDR
    if (rc != 0) return rc;
    tic_sym_eig(E, S, lam, V, work);
    int neg = 0;
    for (int k = 0; k < E; ++k) neg |= lam[k] < 0.0;
    if (neg) {
        ++*repairs;
        for (int i = 0; i < E; ++i)
            for (int j = 0; j < E; ++j) {
                double t = 0.0;
                for (int k = 0; k < E; ++k) t += V[i * E + k] * (lam[k] > 0.0 ? lam[k] : 0.0) * V[j * E + k];
                work[i * E + j] = t;
            }
        for (int i = 0; i < E; ++i)
            for (int j = 0; j < E; ++j) S[i * E + j] = 0.5 * (work[i * E + j] + work[j * E + i]);
    }
    for (int a = 0; a < E; ++a) {
        M[a] = y_mean[a] + y_std[a] * M[a];
        for (int c = 0; c < E; ++c) S[a * E + c] *= y_std[a] * y_std[c];
    }
    return 0;
}

int tic_step(int D, int F, int n, int grad, int kind, int direct, const long long *pol, const long long *gp,
             const double *noise, const double *m, const double *s, const double *dm, const double *ds,
             double *m1, double *s1, double *dm1, double *ds1, int *repairs) {
#define ADDR(arr, k) ((const double *)(size_t)(arr)[k])
    const double *A = ADDR(pol, 0), *b = ADDR(pol, 1), *lower = ADDR(pol, 2), *upper = ADDR(pol, 3);
    const double *offset = ADDR(pol, 4), *scale = ADDR(pol, 5);
    const double *x_mean = ADDR(gp, 9), *x_std = ADDR(gp, 10), *y_std = ADDR(gp, 12);
    const int E = D, Dz = D + F, P = grad ? F * D + F : 0, X = P;
    const int DzDz = Dz * Dz;
    size_t need = (size_t)D * (1 + D) * (1 + (size_t)X) + (size_t)F * D * X + (size_t)F * X  /* m_n.., dA, db */
                  + (size_t)F * (1 + F + D) * (1 + (size_t)X)                                /* the policy's block */
                  + (size_t)Dz * (1 + Dz) * (1 + (size_t)X)                                  /* m_z, s_z, dm_z, ds_z */
                  + 3 * (size_t)DzDz + 2 * (size_t)Dz                                        /* Sigma, V, work, mu, lam */
                  + (size_t)E * (1 + E + Dz)                                                 /* M, S, C */
                  + (size_t)E * Dz * (1 + Dz) * (1 + (size_t)E + Dz) + (size_t)E * Dz * DzDz;  /* derivatives */
    double *mem = malloc(sizeof(double) * need);
    if (!mem) return -1;
    double *p = mem;
#define TAKE(name, count) double *name = p; p += (count)
    TAKE(m_n, D); TAKE(s_n, (size_t)D * D); TAKE(dm_n, (size_t)D * X); TAKE(ds_n, (size_t)D * D * X);
    TAKE(dA, (size_t)F * D * X); TAKE(db, (size_t)F * X);
    TAKE(Mu, F); TAKE(Su, (size_t)F * F); TAKE(Vu, (size_t)D * F); TAKE(dMu, (size_t)F * X);
    TAKE(dSu, (size_t)F * F * X); TAKE(dVu, (size_t)D * F * X);
    TAKE(m_z, Dz); TAKE(s_z, DzDz); TAKE(dm_z, (size_t)Dz * X); TAKE(ds_z, (size_t)DzDz * X);
    TAKE(Sig, DzDz); TAKE(Vz, DzDz); TAKE(work, DzDz); TAKE(mu, Dz); TAKE(lam, Dz);
    TAKE(M, E); TAKE(S, (size_t)E * E); TAKE(C, (size_t)Dz * E);
    TAKE(gdM_dm, (size_t)E * Dz); TAKE(gdM_ds, (size_t)E * DzDz); TAKE(gdS_dm, (size_t)E * E * Dz);
    TAKE(gdS_ds, (size_t)E * E * DzDz); TAKE(gdC_dm, (size_t)Dz * E * Dz); TAKE(gdC_ds, (size_t)Dz * E * DzDz);
    TAKE(gdMdm_ds, (size_t)E * Dz * DzDz);
#undef TAKE
    int rc = 0;
    /* 1. the policy at the normalised state, its derivatives along theta (through dm, ds and theta itself) */
    for (int i = 0; i < D; ++i) {
        m_n[i] = (m[i] - offset[i]) / scale[i];
        for (int j = 0; j < D; ++j) {
            const double k = 1.0 / (scale[i] * scale[j]);
            s_n[i * D + j] = s[i * D + j] * k;
            for (int x = 0; x < X; ++x) ds_n[((size_t)i * D + j) * X + x] = ds[((size_t)i * D + j) * X + x] * k;
        }
        for (int x = 0; x < X; ++x) dm_n[(size_t)i * X + x] = dm[(size_t)i * X + x] / scale[i];
    }
    memset(dA, 0, sizeof(double) * (size_t)F * D * X);
    memset(db, 0, sizeof(double) * (size_t)F * X);
    if (X) {
        for (int k = 0; k < F * D; ++k) dA[(size_t)k * X + k] = 1.0;
        for (int f = 0; f < F; ++f) db[(size_t)f * X + F * D + f] = 1.0;
    }
    if (tic_policy_linear(F, D, X, kind, A, b, lower, upper, m_n, s_n, dm_n, ds_n, dA, db, Mu, Su, Vu, dMu, dSu,
                          dVu) != 0) { rc = -1; goto done; }
    /* 2. the joint (x, u): m_z, s_z (symmetrised) and their sensitivities (cov[x, u] = diag(scale) V) */
    for (int i = 0; i < D; ++i) m_z[i] = m[i];
    for (int f = 0; f < F; ++f) m_z[D + f] = Mu[f];
    for (int i = 0; i < Dz; ++i)
        for (int j = 0; j < Dz; ++j) {
            double v;
            if (i < D && j < D) v = s[i * D + j];
            else if (i < D) v = scale[i] * Vu[i * F + (j - D)];
            else if (j < D) v = scale[j] * Vu[j * F + (i - D)];
            else v = Su[(i - D) * F + (j - D)];
            s_z[i * Dz + j] = v;
        }
    for (int i = 0; i < Dz; ++i)
        for (int j = i + 1; j < Dz; ++j) s_z[i * Dz + j] = s_z[j * Dz + i] = 0.5 * (s_z[i * Dz + j] + s_z[j * Dz + i]);
    /* the joint's sensitivities along theta (cov[x, u] = diag(scale) V, as above) */
    if (grad) {
        for (int i = 0; i < D; ++i) memcpy(dm_z + (size_t)i * X, dm + (size_t)i * X, sizeof(double) * X);
        memcpy(dm_z + (size_t)D * X, dMu, sizeof(double) * (size_t)F * X);
        for (int i = 0; i < Dz; ++i)
            for (int j = 0; j < Dz; ++j) {
                double *o = ds_z + ((size_t)i * Dz + j) * X;
                if (i < D && j < D) {
                    memcpy(o, ds + ((size_t)i * D + j) * X, sizeof(double) * X);
                } else if (i < D || j < D) {
                    const int d = i < D ? i : j, f = (i < D ? j : i) - D;
                    const double *dv = dVu + ((size_t)d * F + f) * X;
                    for (int x = 0; x < X; ++x) o[x] = scale[d] * dv[x];
                } else {
                    const double *u1 = dSu + ((size_t)(i - D) * F + (j - D)) * X, *u2 = dSu + ((size_t)(j - D) * F + (i - D)) * X;
                    for (int x = 0; x < X; ++x) o[x] = 0.5 * (u1[x] + u2[x]);
                }
            }
    }
    /* the GP's input in its normalised units (the sensitivities too), after check_gaussian_input's rule */
    rc = gp_normalised_input(Dz, X, x_mean, x_std, m_z, s_z, dm_z, ds_z, mu, Sig, lam, Vz, work);
    if (rc != 0) goto done;
    /* 3. the GP's moments (normalised units), the PSD clip of predict_moments, back to original units */
    rc = gp_moments_original_units(n, Dz, E, grad, direct, gp, mu, Sig, M, S, C, gdM_dm, gdM_ds, gdS_dm, gdS_ds,
                                   gdC_dm, gdC_ds, gdMdm_ds, lam, Vz, work, repairs);
    if (rc != 0) goto done;
    for (int k = 0; k < Dz; ++k)
        for (int a = 0; a < E; ++a) C[k * E + a] *= x_std[k] * y_std[a];
    /* 4. x_{t+1} = x_t + Delta_t */
    for (int i = 0; i < D; ++i) m1[i] = m[i] + M[i];
    for (int i = 0; i < D; ++i)
        for (int j = 0; j < D; ++j)
            work[i * D + j] = s[i * D + j] + S[i * E + j] + (i == j && noise ? noise[i] : 0.0) + C[i * E + j] + C[j * E + i];
    for (int i = 0; i < D; ++i)
        for (int j = 0; j < D; ++j) s1[i * D + j] = 0.5 * (work[i * D + j] + work[j * D + i]);
    if (!grad) goto done;
    /* 5. the sensitivities: the GP's moments' partials (normalised units) applied to the joint's sensitivities
     * (scaled into those units above); outputs scaled by y_std, x_std */
    /* dm1 = dm + y_std (dM/dmu dmu + dM/dSigma : dSigma) */
    rows_times(E, Dz, X, gdM_dm, Dz, 1, dm_z, (size_t)X, dm1, (size_t)X, 0);
    rows_times(E, DzDz, X, gdM_ds, DzDz, 1, ds_z, (size_t)X, dm1, (size_t)X, 1);
    for (int a = 0; a < E; ++a)
        for (int x = 0; x < X; ++x) dm1[(size_t)a * X + x] = dm[(size_t)a * X + x] + y_std[a] * dm1[(size_t)a * X + x];
    /* ds1 = ds + dSd + dCxd + dCxd^T, symmetrised; dSd[a, c] = y_a y_c (...), dCxd[k, a] = x_std_k y_a (...) */
    double *acc = ds_n;                                  /* (D, D, X) scratch: ds_n is no longer needed */
    for (int a = 0; a < D; ++a)
        for (int c = 0; c < D; ++c) {
            double *o = acc + ((size_t)a * D + c) * X;
            const double *gm = gdS_dm + ((size_t)a * E + c) * Dz, *gs = gdS_ds + ((size_t)a * E + c) * DzDz;
            const double *cm = gdC_dm + ((size_t)a * E + c) * Dz, *cs = gdC_ds + ((size_t)a * E + c) * DzDz;
            const double ks = y_std[a] * y_std[c], kc = 2.0 * x_std[a] * y_std[c];   /* dCxd enters twice */
            for (int j = 0; j < Dz; ++j) mu[j] = ks * gm[j] + kc * cm[j];            /* mu, work: scratch now */
            for (int jk = 0; jk < DzDz; ++jk) work[jk] = ks * gs[jk] + kc * cs[jk];
            rows_times(1, Dz, X, mu, 0, 1, dm_z, (size_t)X, o, (size_t)X, 0);
            rows_times(1, DzDz, X, work, 0, 1, ds_z, (size_t)X, o, (size_t)X, 1);
        }
    /* acc = dSd + 2 dCxd: ds1 = 1/2 (ds + ds^T) + 1/2 (acc + acc^T) = ds + dSd + dCxd + dCxd^T, symmetrised */
    for (int a = 0; a < D; ++a)
        for (int c = 0; c < D; ++c) {
            const double *o1 = acc + ((size_t)a * D + c) * X, *o2 = acc + ((size_t)c * D + a) * X;
            const double *d1 = ds + ((size_t)a * D + c) * X, *d2 = ds + ((size_t)c * D + a) * X;
            double *o = ds1 + ((size_t)a * D + c) * X;
            for (int x = 0; x < X; ++x) o[x] = 0.5 * ((d1[x] + d2[x]) + (o1[x] + o2[x]));
        }
done:
    free(mem);
    return rc;
#undef ADDR
}

/* ==== Expected costs (costs.py): SaturatingCost with widths, ReactiveEnergyCost, and their CostSums ====
 * A cost program of T terms: term t has kind[t] (0: the saturating cost 1 - G, costs.SaturatingCost; 1: the
 * reactive energy |alpha - alpha_des| with the folded normal, costs.ReactiveEnergyCost), weight[t], nI[t]
 * indices into the state; its indices, centres and squared widths follow the previous terms' in idx, tgt,
 * w2a (the reactive term: alpha's widths scale^2/2; its centre 0) and w2b (alpha^2's widths scale^2/4);
 * alpha_des[t]. value = constant + sum_t weight_t c_t, with d/dm (D) and d/ds (D, D). */
typedef struct {
    int T;
    double constant;
    const int *kind, *nI, *idx;
    const double *weight, *tgt, *w2a, *w2b, *alpha_des;
} cost_program;

/* G = E[exp(-1/2 (x_I - c)^T diag(w2)^-1 (x_I - c))] and its full-state gradients (gaussian_block.GaussianBlock
 * with one centre); gm (D), gs (D, D) are overwritten. Returns 0, or -2 when diag(w2) + s_II is not positive
 * definite. work: 4 k^2 + 2 k doubles. */
static int bump(int D, int k, const int *I, const double *c, const double *w2, const double *m, const double *s,
                double *G, double *gm, double *gs, double *work) {
    double *Q = work, *L = work + k * k, *Qi = work + 2 * k * k, *tmp = work + 3 * k * k;
    double *nu = work + 4 * k * k, *a = nu + k;
    for (int i = 0; i < k; ++i)
        for (int j = 0; j < k; ++j) Q[i * k + j] = s[I[i] * D + I[j]] + (i == j ? w2[i] : 0.0);
    if (tic_cholesky(k, Q, L) != 0) return -2;
    inverse_from_cholesky(k, L, Qi, tmp);
    double logdet = 0.0, logw = 0.0, quad = 0.0;
    for (int i = 0; i < k; ++i) {
        nu[i] = m[I[i]] - c[i];
        logdet += 2.0 * log(L[i * k + i]);
        logw += log(w2[i]);
    }
    for (int i = 0; i < k; ++i) {               /* a = Q^-1 nu by the two triangular solves */
        double t = nu[i];
        for (int j = 0; j < i; ++j) t -= L[i * k + j] * a[j];
        a[i] = t / L[i * k + i];
    }
    for (int i = k - 1; i >= 0; --i) {
        double t = a[i];
        for (int j = i + 1; j < k; ++j) t -= L[j * k + i] * a[j];
        a[i] = t / L[i * k + i];
    }
    for (int i = 0; i < k; ++i) quad += nu[i] * a[i];
    const double g = exp(0.5 * logw - 0.5 * logdet - 0.5 * quad);
    *G = g;
    memset(gm, 0, sizeof(double) * D);
    memset(gs, 0, sizeof(double) * D * D);
    for (int i = 0; i < k; ++i) {
        gm[I[i]] = -g * a[i];
        for (int j = 0; j < k; ++j) gs[I[i] * D + I[j]] = 0.5 * g * (a[i] * a[j] - Qi[i * k + j]);
    }
    return 0;
}

/* value, dv_dm (D), dv_ds (D, D) of the program at x ~ N(m, s). work: 6 D^2 + 6 D doubles. */
static int cost_eval(const cost_program *cp, int D, const double *m, const double *s, double *value, double *vm,
                     double *vs, double *work) {
    double *g1m = work, *g1s = work + D, *g2m = g1s + D * D, *g2s = g2m + D, *bw = g2s + D * D;
    *value = cp->constant;
    memset(vm, 0, sizeof(double) * D);
    memset(vs, 0, sizeof(double) * D * D);
    int off = 0;
    for (int t = 0; t < cp->T; ++t) {
        const int k = cp->nI[t];
        const int *I = cp->idx + off;
        const double w = cp->weight[t];
        double G1, part;
        if (bump(D, k, I, cp->tgt + off, cp->w2a + off, m, s, &G1, g1m, g1s, bw) != 0) return -2;
        if (cp->kind[t] == 0) {                      /* 1 - G */
            part = 1.0 - G1;
            for (int i = 0; i < D; ++i) vm[i] += w * -g1m[i];
            for (int i = 0; i < D * D; ++i) vs[i] += w * -g1s[i];
        } else {                                     /* |alpha - alpha_des|, folded normal on moment-matched alpha */
            double G2;
            if (bump(D, k, I, cp->tgt + off, cp->w2b + off, m, s, &G2, g2m, g2s, bw) != 0) return -2;
            const double var = G2 - G1 * G1, mu = G1 - cp->alpha_des[t];
            const double sigma = sqrt((var > 0.0 ? var : 0.0) + 1e-12);     /* ReactiveEnergyCost.VARIANCE_FLOOR */
            const double z = mu / sigma, pdf = exp(-0.5 * z * z) / sqrt(2.0 * TIC_PI);
            const double cdf = 0.5 * erfc(-z / sqrt(2.0));                      /* ndtr(z) */
            part = 2.0 * sigma * pdf + mu * (2.0 * cdf - 1.0);
            const double d_mu = 2.0 * cdf - 1.0, d_var = var > 0.0 ? 2.0 * pdf / (2.0 * sigma) : 0.0;
            for (int i = 0; i < D; ++i) vm[i] += w * (d_mu * g1m[i] + d_var * (g2m[i] - 2.0 * G1 * g1m[i]));
            for (int i = 0; i < D * D; ++i) vs[i] += w * (d_mu * g1s[i] + d_var * (g2s[i] - 2.0 * G1 * g1s[i]));
        }
        *value += w * part;
        off += k;
    }
    return 0;
}

static cost_program program_of(const long long *cost, int T, double constant) {
    cost_program cp = {T, constant, (const int *)(size_t)cost[0], (const int *)(size_t)cost[1],
                       (const int *)(size_t)cost[2], (const double *)(size_t)cost[3], (const double *)(size_t)cost[4],
                       (const double *)(size_t)cost[5], (const double *)(size_t)cost[6], (const double *)(size_t)cost[7]};
    return cp;
}

/* E[c(x)] of a cost program alone (its test): value, d/dm (D), d/ds (D, D). Returns 0, -1 (memory), -2. */
int tic_cost_expected(int D, const long long *cost, int T, double constant, const double *m, const double *s,
                      double *value, double *vm, double *vs) {
    double *work = malloc(sizeof(double) * (6 * (size_t)D * D + 6 * (size_t)D));
    if (!work) return -1;
    const cost_program cp = program_of(cost, T, constant);
    const int rc = cost_eval(&cp, D, m, s, value, vm, vs, work);
    free(work);
    return rc;
}

/* The whole trajectory (propagation.predict_trajectory): the cost at x_0 ... x_H and the H steps of tic_step
 * between them, dJ/dtheta accumulated forward. cost: addresses of kind, nI, idx (ints), weight, tgt, w2a, w2b,
 * alpha_des (doubles); T terms, constant. Outputs means (H+1, D), covs (H+1, D, D), costs (H+1) and, with
 * grad, total_grad (P). Returns tic_step's codes (nothing is counted in *repairs then: the caller runs the
 * numpy code instead). */
int tic_trajectory(int D, int F, int n, int H, int grad, int kind, int direct, const long long *pol,
                   const long long *gp, const double *noise, const long long *cost, int T, double constant,
                   const double *m0, const double *s0, double *means, double *covs, double *costs,
                   double *total_grad, int *repairs) {
    const int P = grad ? F * D + F : 0;
    const cost_program cp = program_of(cost, T, constant);
    const size_t sens = (size_t)D * P + (size_t)D * D * P;
    double *mem = calloc(2 * sens + (size_t)D * (1 + D) + 6 * (size_t)D * D + 6 * (size_t)D + 8 * (size_t)D * D + 4 * D,
                         sizeof(double));
    if (!mem) return -1;
    double *dmA = mem, *dsA = dmA + (size_t)D * P, *dmB = mem + sens, *dsB = dmB + (size_t)D * P;
    double *vm = mem + 2 * sens, *vs = vm + D, *work = vs + (size_t)D * D;
    int rc = 0, rep = 0;
    memcpy(means, m0, sizeof(double) * D);
    memcpy(covs, s0, sizeof(double) * D * D);
    for (int k = 0; k < P; ++k) total_grad[k] = 0.0;
    for (int t = 0;; ++t) {
        const double *m = means + (size_t)t * D, *s = covs + (size_t)t * D * D;
        if ((rc = cost_eval(&cp, D, m, s, costs + t, vm, vs, work)) != 0) break;
        if (grad)
            for (int p = 0; p < P; ++p) {
                double g = 0.0;
                for (int i = 0; i < D; ++i) g += vm[i] * dmA[(size_t)i * P + p];
                double h = 0.0;
                for (int ij = 0; ij < D * D; ++ij) h += vs[ij] * dsA[(size_t)ij * P + p];
                total_grad[p] += g + h;
            }
        if (t == H) break;
        rc = tic_step(D, F, n, grad, kind, direct, pol, gp, noise, m, s, dmA, dsA, means + (size_t)(t + 1) * D,
                      covs + (size_t)(t + 1) * D * D, dmB, dsB, &rep);
        if (rc != 0) break;
        double *x = dmA; dmA = dmB; dmB = x;
        x = dsA; dsA = dsB; dsB = x;
    }
    if (rc == 0) *repairs += rep;
    free(mem);
    return rc;
}

/* ==== The augmented step (propagation.propagate_step_augmented, issue 25/26) ====
 * The step keeps one joint Gaussian over v = (x, t, u, Delta) (propagation.py, A1-A4), here `ajoint`: its mean,
 * covariance and their total derivatives along the X theta-directions, grown one block at a time by aj_append
 * (propagation._JointGaussian.append). The blocks: A1 the exact trig moments of the angles (trig.trig_moments,
 * forward mode), A2 the policy on v[pidx] (the linear policy by tic_policy_linear; any other policy from its
 * partials, computed by the caller), A3 the GP on (v[gidx], u) (tic_mm_gaussian_moments with predict_moments'
 * checks, PSD clip and units; gradient form T_d = dM/dm), A4 x' = x + Delta. The trig cost
 * (costs.TrigSaturatingCost) is evaluated on the joint after A1, which is the cost's own Gaussian over
 * (x, sin, cos). spec (ints): D, I, Pn, G, F, X, n, kind, nc, then the I angle indices, the Pn policy inputs and
 * the G model inputs (indices into v). kind: 0 linear + sine, 1 linear + gSat (pol: tic_step's 6 addresses), 2 the
 * policy's partials are given (tic_aug_finish's `given`), 3 + 2 pseudo + gsat the RBF policy with nc centres
 * (pseudo: PseudoTargetRBFPolicy; gsat: gSat, else the sine; pol: addresses of centres (nc, Pn), log l (Pn),
 * weights (nc, F), lower, upper (F), offset, scale (Pn), sn2 (1)). */
typedef struct {
    int D, I, Pn, G, F, E, X, n, kind, nc, nmax, nv;
    const int *ang, *pidx, *gidx;
    double *m, *S, *dm, *dS;
} ajoint;

static void aj_spec(ajoint *J, const int *spec, int grad) {
    J->D = spec[0]; J->I = spec[1]; J->Pn = spec[2]; J->G = spec[3]; J->F = spec[4];
    J->X = grad ? spec[5] : 0; J->n = spec[6]; J->kind = spec[7]; J->nc = spec[8];
    J->E = J->D;
    J->ang = spec + 9; J->pidx = J->ang + J->I; J->gidx = J->pidx + J->Pn;
    J->nmax = J->D + 2 * J->I + J->F + J->E;
    J->nv = 0;
}

/* doubles of the joint itself and of the step's scratch (aj_scratch) */
static size_t aj_joint_doubles(const ajoint *J) {
    const size_t nm = (size_t)J->nmax;
    return nm * (1 + nm) * (1 + (size_t)J->X);
}

static size_t aj_scratch_doubles(const ajoint *J) {
    const size_t X = (size_t)J->X, nm = (size_t)J->nmax, K = 2 * (size_t)J->I, Pn = (size_t)J->Pn;
    const size_t F = (size_t)J->F, E = (size_t)J->E, Dz = (size_t)J->G + F, DzDz = Dz * Dz;
    size_t trig = K * (1 + K + J->D) * (1 + X) + 8 * (X + 1);                /* M, S, T (+ d), aj_cos_sin's */
    size_t pol = Pn * (1 + Pn) * (1 + X) + F * Pn * X + F * X               /* m_n, s_n, dm_n, ds_n, dA, db */
                 + F * (1 + F + Pn) * (1 + X)                                 /* Mu, Su, Vu (+ d) */
                 + 2 * Pn * F * (1 + X) + 2 * Pn * Pn;                        /* C, T_u (+ d), chol, work */
    size_t gp = Dz * (1 + Dz) * (1 + X) + 3 * DzDz + 2 * Dz + E * (1 + E + Dz)
                + E * Dz * (1 + Dz) * (1 + E + Dz) + E * Dz * DzDz             /* tic_step's GP block */
                + E * (1 + E + Dz) * (1 + X) + DzDz + E * E;                    /* M_d, S_d, T_d (+ d), row */
    size_t cross = nm * (nm + 1) * 2 + 16 * nm * nm;
    size_t most = trig > pol ? trig : pol;
    return most + gp + cross + 64;
}

static void aj_bind(ajoint *J, double *mem) {
    const size_t nm = (size_t)J->nmax, X = (size_t)J->X;
    J->m = mem; mem += nm;
    J->S = mem; mem += nm * nm;
    J->dm = mem; mem += nm * X;
    J->dS = mem;
}

/* the joint over x alone: m, s and, with X, dm (D, X), ds (D, D, X) */
static void aj_start(ajoint *J, const double *m, const double *s, const double *dm, const double *ds) {
    const int D = J->D, nm = J->nmax, X = J->X;
    J->nv = D;
    for (int i = 0; i < D; ++i) {
        J->m[i] = m[i];
        for (int j = 0; j < D; ++j) J->S[i * nm + j] = s[i * D + j];
        if (X) {
            memcpy(J->dm + (size_t)i * X, dm + (size_t)i * X, sizeof(double) * X);
            for (int j = 0; j < D; ++j)
                memcpy(J->dS + ((size_t)i * nm + j) * X, ds + ((size_t)i * D + j) * X, sizeof(double) * X);
        }
    }
}

/* propagation._JointGaussian.append: a block of K quantities with moments M (K), S (K, K) and gradient form
 * T (k, K) on the inputs idx (k): cov[v, new] = S_{v,idx} T; dM (K, X), dSb (K, K, X), dT (k, K, X) their
 * total derivatives (ignored without X). Returns the index of the block's first entry. work: nv K doubles. */
static int aj_append(ajoint *J, int k, const int *idx, int K, const double *M, const double *Sb, const double *T,
                     const double *dM, const double *dSb, const double *dT, double *work) {
    const int n = J->nv, nm = J->nmax, X = J->X;
    double *S = J->S, *dS = J->dS;
    double *cross = work;
    for (int v = 0; v < n; ++v)
        for (int c = 0; c < K; ++c) {
            double t = 0.0;
            for (int i = 0; i < k; ++i) t += S[v * nm + idx[i]] * T[i * K + c];
            cross[v * K + c] = t;
        }
    if (X) {
        for (int v = 0; v < n; ++v)
            for (int c = 0; c < K; ++c) {
                double *o = dS + ((size_t)v * nm + n + c) * X;
                for (int x = 0; x < X; ++x) o[x] = 0.0;
                for (int i = 0; i < k; ++i) {
                    const double t = T[i * K + c], sv = S[v * nm + idx[i]];
                    const double *d1 = dS + ((size_t)v * nm + idx[i]) * X, *d2 = dT + ((size_t)i * K + c) * X;
                    for (int x = 0; x < X; ++x) o[x] += d1[x] * t + sv * d2[x];
                }
                memcpy(dS + ((size_t)(n + c) * nm + v) * X, o, sizeof(double) * X);
            }
        for (int c = 0; c < K; ++c) {
            memcpy(J->dm + (size_t)(n + c) * X, dM + (size_t)c * X, sizeof(double) * X);
            for (int d = 0; d < K; ++d) {
                const double *a = dSb + ((size_t)c * K + d) * X, *b = dSb + ((size_t)d * K + c) * X;
                double *o = dS + ((size_t)(n + c) * nm + n + d) * X;
                for (int x = 0; x < X; ++x) o[x] = 0.5 * (a[x] + b[x]);
            }
        }
    }
    for (int v = 0; v < n; ++v)
        for (int w = v + 1; w < n; ++w) S[v * nm + w] = S[w * nm + v] = 0.5 * (S[v * nm + w] + S[w * nm + v]);
    for (int v = 0; v < n; ++v)
        for (int c = 0; c < K; ++c) S[v * nm + n + c] = S[(n + c) * nm + v] = cross[v * K + c];
    for (int c = 0; c < K; ++c) {
        J->m[n + c] = M[c];
        for (int d = 0; d < K; ++d) S[(n + c) * nm + n + d] = 0.5 * (Sb[c * K + d] + Sb[d * K + c]);
    }
    J->nv = n + K;
    return n;
}

/* mean, covariance (k, k) and, with X and dm not NULL, their derivatives dm (k, X), ds (k, k, X) of v[idx] */
static void aj_inputs(const ajoint *J, int k, const int *idx, double *m, double *s, double *dm, double *ds) {
    const int nm = J->nmax, X = dm ? J->X : 0;
    for (int i = 0; i < k; ++i) {
        m[i] = J->m[idx[i]];
        for (int j = 0; j < k; ++j) s[i * k + j] = J->S[idx[i] * nm + idx[j]];
        if (X) {
            memcpy(dm + (size_t)i * X, J->dm + (size_t)idx[i] * X, sizeof(double) * X);
            for (int j = 0; j < k; ++j)
                memcpy(ds + ((size_t)i * k + j) * X, J->dS + ((size_t)idx[i] * nm + idx[j]) * X, sizeof(double) * X);
        }
    }
}

/* E[cos(w^T x)], E[sin(w^T x)] for w = e_a + sg e_b (b < 0: w = e_a) and their derivatives along X:
 * trig._expected_cos_sin in forward mode (dc = -e dphase - c dvar / 2, de = c dphase - e dvar / 2) */
static void aj_cos_sin(const ajoint *J, int a, int b, double sg, double *c, double *e, double *dc, double *de) {
    const int nm = J->nmax, X = J->X;
    const double *S = J->S, *m = J->m;
    double phase = m[a], var = S[a * nm + a];
    if (b >= 0) {
        phase = m[a] + sg * m[b];
        var = (S[a * nm + a] + sg * S[b * nm + a]) + sg * (S[a * nm + b] + sg * S[b * nm + b]);
    }
    const double damp = exp(-0.5 * var);
    *c = damp * cos(phase);
    *e = damp * sin(phase);
    for (int x = 0; x < X; ++x) {
        double dph = J->dm[(size_t)a * X + x], dv = J->dS[((size_t)a * nm + a) * X + x];
        if (b >= 0) {
            dph += sg * J->dm[(size_t)b * X + x];
            dv += sg * (J->dS[((size_t)a * nm + b) * X + x] + J->dS[((size_t)b * nm + a) * X + x])
                  + J->dS[((size_t)b * nm + b) * X + x];
        }
        dc[x] = -*e * dph - 0.5 * *c * dv;
        de[x] = *c * dph - 0.5 * *e * dv;
    }
}

/* A1: (sin, cos) of the angles appended to the joint over x (trig.trig_moments; T = E[dt/dx]). work: scratch */
static void aj_trig(ajoint *J, double *work) {
    const int D = J->D, I = J->I, K = 2 * I, X = J->X;
    const size_t Xs = (size_t)(X ? X : 1);
    double *M = work, *S = M + K, *T = S + K * K, *dM = T + (size_t)D * K, *dS = dM + K * Xs, *dT = dS + (size_t)K * K * Xs;
    double *tmp = dT + (size_t)D * K * Xs;           /* 8 X: dc, de of the a - b and a + b terms */
    double *dcm = tmp, *dsm = tmp + Xs, *dcp = tmp + 2 * Xs, *dsp = tmp + 3 * Xs;
    int raw[64];
    double *after = tmp + 8 * Xs;
    for (int j = 0; j < I; ++j) {
        double c, e;
        aj_cos_sin(J, J->ang[j], -1, 0.0, &c, &e, dcm, dsm);
        M[2 * j] = e; M[2 * j + 1] = c;
        if (X) {
            memcpy(dM + (size_t)(2 * j) * X, dsm, sizeof(double) * X);
            memcpy(dM + (size_t)(2 * j + 1) * X, dcm, sizeof(double) * X);
        }
    }
    for (int j = 0; j < I; ++j)
        for (int k = 0; k < I; ++k) {
            const int a = J->ang[j], b = J->ang[k];
            double cm, sm, cp, sp;
            aj_cos_sin(J, a, b, -1.0, &cm, &sm, dcm, dsm);
            aj_cos_sin(J, a, b, 1.0, &cp, &sp, dcp, dsp);
            const int ss = 2 * j, cc = 2 * j + 1, sc = 2 * k, cs = 2 * k + 1;
            S[ss * K + sc] = 0.5 * (cm - cp);
            S[cc * K + cs] = 0.5 * (cm + cp);
            S[ss * K + cs] = 0.5 * (sp + sm);
            S[cc * K + sc] = 0.5 * (sp - sm);
            for (int x = 0; x < X; ++x) {
                dS[((size_t)ss * K + sc) * X + x] = 0.5 * (dcm[x] - dcp[x]);
                dS[((size_t)cc * K + cs) * X + x] = 0.5 * (dcm[x] + dcp[x]);
                dS[((size_t)ss * K + cs) * X + x] = 0.5 * (dsp[x] + dsm[x]);
                dS[((size_t)cc * K + sc) * X + x] = 0.5 * (dsp[x] - dsm[x]);
            }
        }
    for (int p = 0; p < K; ++p)
        for (int q = 0; q < K; ++q) {
            double *o = dS + ((size_t)p * K + q) * X;
            for (int x = 0; x < X; ++x) o[x] -= dM[(size_t)p * X + x] * M[q] + M[p] * dM[(size_t)q * X + x];
        }
    for (int p = 0; p < K; ++p)
        for (int q = 0; q < K; ++q) S[p * K + q] -= M[p] * M[q];
    for (int p = 0; p < K; ++p)
        for (int q = p + 1; q < K; ++q) S[p * K + q] = S[q * K + p] = 0.5 * (S[p * K + q] + S[q * K + p]);
    memset(T, 0, sizeof(double) * (size_t)D * K);
    if (X) memset(dT, 0, sizeof(double) * (size_t)D * K * X);
    for (int j = 0; j < I; ++j) {
        const int a = J->ang[j];
        T[a * K + 2 * j] = M[2 * j + 1];
        T[a * K + 2 * j + 1] = -M[2 * j];
        for (int x = 0; x < X; ++x) {
            dT[((size_t)a * K + 2 * j) * X + x] = dM[(size_t)(2 * j + 1) * X + x];
            dT[((size_t)a * K + 2 * j + 1) * X + x] = -dM[(size_t)(2 * j) * X + x];
        }
    }
    for (int i = 0; i < D; ++i) raw[i] = i;
    aj_append(J, D, raw, K, M, S, T, dM, dS, dT, after);
}

/* y = L^-1 b, then L^-T: A^-1 b for A = L L^T (row-major lower L, k x k), b with `cols` columns (k, cols),
 * in place */
static void chol_solve_cols(int k, const double *L, double *b, int cols) {
    for (int c = 0; c < cols; ++c) {
        for (int i = 0; i < k; ++i) {
            double t = b[(size_t)i * cols + c];
            for (int j = 0; j < i; ++j) t -= L[i * k + j] * b[(size_t)j * cols + c];
            b[(size_t)i * cols + c] = t / L[i * k + i];
        }
        for (int i = k - 1; i >= 0; --i) {
            double t = b[(size_t)i * cols + c];
            for (int j = i + 1; j < k; ++j) t -= L[j * k + i] * b[(size_t)j * cols + c];
            b[(size_t)i * cols + c] = t / L[i * k + i];
        }
    }
}

/* The trig cost (costs.TrigSaturatingCost) 1 - E[exp(-1/2 (v - z)^T W (v - z))] over v = the joint's first
 * nvt = D + 2I entries, W = R R (R symmetric, nvt x nvt): value and, with X, its total derivative (X) added to
 * grad. gaussian_block.GaussianBlock.evaluate_weighted. Returns 0 or -2 (I + R S R not positive definite). */
static int aj_trig_cost(const ajoint *J, const double *R, const double *z, double *value, double *grad, double *work) {
    const int nv = J->D + 2 * J->I, nm = J->nmax, X = J->X;
    double *Q = work, *L = Q + nv * nv, *Qi = L + nv * nv, *tmp = Qi + nv * nv, *RS = tmp + nv * nv;
    double *nu = RS + nv * nv, *y = nu + nv, *a = y + nv, *qinv = a + nv, *gs = qinv + nv * nv;
    for (int i = 0; i < nv; ++i)                       /* RS = R S */
        for (int j = 0; j < nv; ++j) {
            double t = 0.0;
            for (int k = 0; k < nv; ++k) t += R[i * nv + k] * J->S[k * nm + j];
            RS[i * nv + j] = t;
        }
    for (int i = 0; i < nv; ++i)
        for (int j = 0; j < nv; ++j) {
            double t = 0.0;
            for (int k = 0; k < nv; ++k) t += RS[i * nv + k] * R[k * nv + j];
            Q[i * nv + j] = t + (i == j ? 1.0 : 0.0);
        }
    for (int i = 0; i < nv; ++i)
        for (int j = i + 1; j < nv; ++j) Q[i * nv + j] = Q[j * nv + i] = 0.5 * (Q[i * nv + j] + Q[j * nv + i]);
    if (tic_cholesky(nv, Q, L) != 0) return -2;
    for (int i = 0; i < nv; ++i) nu[i] = J->m[i] - z[i];
    for (int j = 0; j < nv; ++j) {
        double t = 0.0;
        for (int i = 0; i < nv; ++i) t += nu[i] * R[i * nv + j];
        y[j] = t;
    }
    chol_solve_cols(nv, L, y, 1);
    double logdet = 0.0, quad = 0.0;
    for (int j = 0; j < nv; ++j) {
        double t = 0.0;
        for (int i = 0; i < nv; ++i) t += y[i] * R[i * nv + j];
        a[j] = t;
        logdet += 2.0 * log(L[j * nv + j]);
    }
    for (int i = 0; i < nv; ++i) quad += nu[i] * a[i];
    const double G = exp(-0.5 * logdet - 0.5 * quad);
    *value = 1.0 - G;
    if (!X) return 0;
    inverse_from_cholesky(nv, L, Qi, tmp);
    for (int i = 0; i < nv; ++i)                       /* tmp = R Q^-1, qinv = R Q^-1 R */
        for (int j = 0; j < nv; ++j) {
            double t = 0.0;
            for (int k = 0; k < nv; ++k) t += R[i * nv + k] * Qi[k * nv + j];
            tmp[i * nv + j] = t;
        }
    for (int i = 0; i < nv; ++i)
        for (int j = 0; j < nv; ++j) {
            double t = 0.0;
            for (int k = 0; k < nv; ++k) t += tmp[i * nv + k] * R[k * nv + j];
            qinv[i * nv + j] = t;
        }
    for (int i = 0; i < nv; ++i)
        for (int j = 0; j < nv; ++j)
            gs[i * nv + j] = 0.5 * G * (a[i] * a[j] - 0.5 * (qinv[i * nv + j] + qinv[j * nv + i]));
    for (int x = 0; x < X; ++x) {
        double g = 0.0;
        for (int i = 0; i < nv; ++i) {
            g -= G * a[i] * J->dm[(size_t)i * X + x];
            for (int j = 0; j < nv; ++j) g += gs[i * nv + j] * J->dS[((size_t)i * nm + j) * X + x];
        }
        grad[x] -= g;
    }
    return 0;
}

/* A2 with the linear policy (tic_policy_linear in forward mode, theta = [A row-major, b] the X directions) or
 * with the policy's partials given (kind 2: M (F), S (F, F), C (Pn, F), dM_dm (F, Pn), dM_ds (F, Pn, Pn),
 * dS_dm (F, F, Pn), dS_ds (F, F, Pn, Pn), dC_dm (Pn, F, Pn), dC_ds (Pn, F, Pn, Pn), dM_dp (F, X), dS_dp (F, F, X),
 * dC_dp (Pn, F, X), as 12 addresses). Appends u; returns its index, -1 (memory) or -2 (s_PP not positive
 * definite). */
static int aj_policy(ajoint *J, const long long *pol, const long long *given, double *work) {
#define ADDR(arr, k) ((const double *)(size_t)(arr)[k])
    const int Pn = J->Pn, F = J->F, X = J->X;
    const size_t Xs = (size_t)X;
    double *p = work;
#define TAKE(name, count) double *name = p; p += (count)
    TAKE(m_p, Pn); TAKE(s_p, (size_t)Pn * Pn); TAKE(dm_p, (size_t)Pn * Xs); TAKE(ds_p, (size_t)Pn * Pn * Xs);
    TAKE(dA, (size_t)F * Pn * Xs); TAKE(db, (size_t)F * Xs);
    TAKE(Mu, F); TAKE(Su, (size_t)F * F); TAKE(Vu, (size_t)Pn * F); TAKE(dMu, (size_t)F * Xs);
    TAKE(dSu, (size_t)F * F * Xs); TAKE(dVu, (size_t)Pn * F * Xs);
    TAKE(Cu, (size_t)Pn * F); TAKE(Tu, (size_t)Pn * F); TAKE(dCu, (size_t)Pn * F * Xs); TAKE(dTu, (size_t)Pn * F * Xs);
    TAKE(Lp, (size_t)Pn * Pn); TAKE(wk, (size_t)Pn * Pn);
#undef TAKE
    aj_inputs(J, Pn, J->pidx, m_p, s_p, dm_p, ds_p);
    if (J->kind == 2) {
        const double *gM = ADDR(given, 0), *gS = ADDR(given, 1), *gC = ADDR(given, 2);
        memcpy(Mu, gM, sizeof(double) * F);
        memcpy(Su, gS, sizeof(double) * F * F);
        memcpy(Cu, gC, sizeof(double) * Pn * F);
        if (X) {
            const int PP = Pn * Pn;
            /* totals: d/dm . dm_p + d/ds : ds_p + d/dp */
            memcpy(dMu, ADDR(given, 9), sizeof(double) * F * Xs);
            rows_times(F, Pn, X, ADDR(given, 3), Pn, 1, dm_p, Xs, dMu, Xs, 1);
            rows_times(F, PP, X, ADDR(given, 4), PP, 1, ds_p, Xs, dMu, Xs, 1);
            memcpy(dSu, ADDR(given, 10), sizeof(double) * F * F * Xs);
            rows_times(F * F, Pn, X, ADDR(given, 5), Pn, 1, dm_p, Xs, dSu, Xs, 1);
            rows_times(F * F, PP, X, ADDR(given, 6), PP, 1, ds_p, Xs, dSu, Xs, 1);
            memcpy(dCu, ADDR(given, 11), sizeof(double) * Pn * F * Xs);
            rows_times(Pn * F, Pn, X, ADDR(given, 7), Pn, 1, dm_p, Xs, dCu, Xs, 1);
            rows_times(Pn * F, PP, X, ADDR(given, 8), PP, 1, ds_p, Xs, dCu, Xs, 1);
        }
    } else {
        const int rbf = J->kind >= 3;
        const double *A = ADDR(pol, 0), *b = ADDR(pol, 1), *lower = ADDR(pol, 2 + rbf), *upper = ADDR(pol, 3 + rbf);
        const double *offset = ADDR(pol, 4 + rbf), *scale = ADDR(pol, 5 + rbf);
        double *m_n = Lp, *s_n = wk;                   /* Lp, wk are free until the solve below */
        for (int i = 0; i < Pn; ++i) {
            m_n[i] = (m_p[i] - offset[i]) / scale[i];
            for (int j = 0; j < Pn; ++j) s_n[i * Pn + j] = s_p[i * Pn + j] / (scale[i] * scale[j]);
        }
        /* the normalised directions: dm_n = dm_p / sc, ds_n = ds_p / (sc sc^T), in dCu / dTu's room (unused yet) */
        double *dm_n = dCu, *ds_n = NULL;
        double *mem = NULL;
        if (X) {
            mem = malloc(sizeof(double) * ((size_t)Pn * Pn * Xs + 1));
            if (!mem) return -1;
            ds_n = mem;
            for (int i = 0; i < Pn; ++i) {
                for (int x = 0; x < X; ++x) dm_n[(size_t)i * X + x] = dm_p[(size_t)i * X + x] / scale[i];
                for (int j = 0; j < Pn; ++j) {
                    const double k = 1.0 / (scale[i] * scale[j]);
                    for (int x = 0; x < X; ++x) ds_n[((size_t)i * Pn + j) * X + x] = ds_p[((size_t)i * Pn + j) * X + x] * k;
                }
            }
            if (J->kind <= 1) {
                memset(dA, 0, sizeof(double) * (size_t)F * Pn * Xs);
                memset(db, 0, sizeof(double) * (size_t)F * Xs);
                for (int k = 0; k < F * Pn; ++k) dA[(size_t)k * X + k] = 1.0;
                for (int f = 0; f < F; ++f) db[(size_t)f * X + F * Pn + f] = 1.0;
            }
        }
        int rc;
        if (J->kind <= 1) {
            rc = tic_policy_linear(F, Pn, X, J->kind, A, b, lower, upper, m_n, s_n, dm_n, ds_n, dA, db, Mu, Su, Vu,
                                   dMu, dSu, dVu);
        } else {
            rc = rbf_policy(J->nc, Pn, F, X, J->kind, pol, m_n, s_n, dm_n, ds_n, Mu, Su, Vu, dMu, dSu, dVu);
        }
        free(mem);
        if (rc != 0) return rc == -2 ? -2 : -1;
        for (int i = 0; i < Pn; ++i)
            for (int f = 0; f < F; ++f) {
                Cu[i * F + f] = scale[i] * Vu[i * F + f];
                for (int x = 0; x < X; ++x) dCu[((size_t)i * F + f) * X + x] = scale[i] * dVu[((size_t)i * F + f) * X + x];
            }
    }
    /* T_u = s_PP^-1 C; dT_u = s_PP^-1 (dC - ds_PP T_u) */
    if (tic_cholesky(Pn, s_p, Lp) != 0) return -2;
    memcpy(Tu, Cu, sizeof(double) * Pn * F);
    chol_solve_cols(Pn, Lp, Tu, F);
    if (X) {
        for (int i = 0; i < Pn; ++i)
            for (int f = 0; f < F; ++f) {
                double *o = dTu + ((size_t)i * F + f) * X;
                const double *c = dCu + ((size_t)i * F + f) * X;
                for (int x = 0; x < X; ++x) o[x] = c[x];
                for (int j = 0; j < Pn; ++j) {
                    const double t = Tu[j * F + f], *d = ds_p + ((size_t)i * Pn + j) * X;
                    for (int x = 0; x < X; ++x) o[x] -= d[x] * t;
                }
            }
        chol_solve_cols(Pn, Lp, dTu, F * X);
    }
    return aj_append(J, Pn, J->pidx, F, Mu, Su, Tu, dMu, dSu, dTu, p);
#undef ADDR
}

/* A3 (the GP on (v[gidx], u)) and A4 (x' = x + Delta): gp as tic_step's 13 addresses. Returns 0 or tic_step's
 * codes. */
static int aj_model(ajoint *J, int u0, int direct, const long long *gp, const double *noise, double *m1,
                    double *s1, double *dm1, double *ds1, int *repairs, double *work) {
#define ADDR(arr, k) ((const double *)(size_t)(arr)[k])
    const double *x_mean = ADDR(gp, 9), *x_std = ADDR(gp, 10), *y_std = ADDR(gp, 12);
    const int D = J->D, E = J->E, F = J->F, G = J->G, Dz = G + F, DzDz = Dz * Dz, X = J->X, nm = J->nmax;
    const size_t Xs = (size_t)X;
    const int grad = X > 0;
    int zin[64];
    for (int i = 0; i < G; ++i) zin[i] = J->gidx[i];
    for (int f = 0; f < F; ++f) zin[G + f] = u0 + f;
    double *p = work;
#define TAKE(name, count) double *name = p; p += (count)
    TAKE(m_z, Dz); TAKE(s_z, DzDz); TAKE(dm_z, (size_t)Dz * Xs); TAKE(ds_z, (size_t)DzDz * Xs);
    TAKE(Sig, DzDz); TAKE(Vz, DzDz); TAKE(wk, DzDz > E * E ? DzDz : E * E); TAKE(mu, Dz); TAKE(lam, Dz);
    TAKE(M, E); TAKE(S, (size_t)E * E); TAKE(C, (size_t)Dz * E);
    TAKE(gdM_dm, (size_t)E * Dz); TAKE(gdM_ds, (size_t)E * DzDz); TAKE(gdS_dm, (size_t)E * E * Dz);
    TAKE(gdS_ds, (size_t)E * E * DzDz); TAKE(gdC_dm, (size_t)Dz * E * Dz); TAKE(gdC_ds, (size_t)Dz * E * DzDz);
    TAKE(gdMdm_ds, (size_t)E * Dz * DzDz);
    TAKE(Td, (size_t)Dz * E); TAKE(dMd, (size_t)E * Xs); TAKE(dSd, (size_t)E * E * Xs); TAKE(dTd, (size_t)Dz * E * Xs);
    TAKE(row, DzDz);
#undef TAKE
    aj_inputs(J, Dz, zin, m_z, s_z, dm_z, ds_z);
    if (gp_normalised_input(Dz, X, x_mean, x_std, m_z, s_z, dm_z, ds_z, mu, Sig, lam, Vz, wk) != 0) return -3;
    int rc = gp_moments_original_units(J->n, Dz, E, grad, direct, gp, mu, Sig, M, S, C, gdM_dm, gdM_ds, gdS_dm,
                                       gdS_ds, gdC_dm, gdC_ds, gdMdm_ds, lam, Vz, wk, repairs);
    if (rc != 0) return rc;
    if (noise)
        for (int a = 0; a < E; ++a) S[a * E + a] += noise[a];
    for (int j = 0; j < Dz; ++j)
        for (int a = 0; a < E; ++a) Td[j * E + a] = y_std[a] * gdM_dm[a * Dz + j] / x_std[j];
    if (grad) {
        rows_times(E, Dz, X, gdM_dm, Dz, 1, dm_z, Xs, dMd, Xs, 0);
        rows_times(E, DzDz, X, gdM_ds, DzDz, 1, ds_z, Xs, dMd, Xs, 1);
        for (int a = 0; a < E; ++a)
            for (int x = 0; x < X; ++x) dMd[(size_t)a * X + x] *= y_std[a];
        rows_times(E * E, Dz, X, gdS_dm, Dz, 1, dm_z, Xs, dSd, Xs, 0);
        rows_times(E * E, DzDz, X, gdS_ds, DzDz, 1, ds_z, Xs, dSd, Xs, 1);
        for (int a = 0; a < E; ++a)
            for (int c = 0; c < E; ++c) {
                const double k = y_std[a] * y_std[c];
                double *o = dSd + ((size_t)a * E + c) * X;
                for (int x = 0; x < X; ++x) o[x] *= k;
            }
        /* dT_d[j, a] = y_a / x_j (2 dM_ds~[a, j, :] . dm~ + dMdm_ds~[a, j] : ds~) */
        for (int j = 0; j < Dz; ++j)
            for (int a = 0; a < E; ++a) {
                double *o = dTd + ((size_t)j * E + a) * X;
                for (int k = 0; k < Dz; ++k) row[k] = 2.0 * gdM_ds[((size_t)a * Dz + j) * Dz + k];
                rows_times(1, Dz, X, row, 0, 1, dm_z, Xs, o, Xs, 0);
                rows_times(1, DzDz, X, gdMdm_ds + ((size_t)a * Dz + j) * DzDz, 0, 1, ds_z, Xs, o, Xs, 1);
                const double k = y_std[a] / x_std[j];
                for (int x = 0; x < X; ++x) o[x] *= k;
            }
    }
    const int d0 = aj_append(J, Dz, zin, E, M, S, Td, dMd, dSd, dTd, p);
    /* A4: x' = x + Delta (the joint's first D entries plus the Delta block), symmetrised */
    for (int i = 0; i < D; ++i) m1[i] = J->m[i] + J->m[d0 + i];
    for (int i = 0; i < D; ++i)
        for (int k = 0; k < D; ++k)
            s1[i * D + k] = (J->S[i * nm + k] + J->S[(d0 + i) * nm + k])
                                        + (J->S[i * nm + d0 + k] + J->S[(d0 + i) * nm + d0 + k]);
    for (int i = 0; i < D; ++i)
        for (int k = i + 1; k < D; ++k) s1[i * D + k] = s1[k * D + i] = 0.5 * (s1[i * D + k] + s1[k * D + i]);
    if (!grad) return 0;
    for (int i = 0; i < D; ++i) {
        for (int x = 0; x < X; ++x) dm1[(size_t)i * X + x] = J->dm[(size_t)i * X + x] + J->dm[(size_t)(d0 + i) * X + x];
        for (int k = 0; k < D; ++k) {
            const double *a1 = J->dS + ((size_t)i * nm + k) * X, *a2 = J->dS + ((size_t)(d0 + i) * nm + k) * X;
            const double *a3 = J->dS + ((size_t)i * nm + d0 + k) * X, *a4 = J->dS + ((size_t)(d0 + i) * nm + d0 + k) * X;
            double *o = ds1 + ((size_t)i * D + k) * X;
            for (int x = 0; x < X; ++x) o[x] = (a1[x] + a2[x]) + (a3[x] + a4[x]);
        }
    }
    for (int i = 0; i < D; ++i)
        for (int k = i + 1; k < D; ++k) {
            double *o1 = ds1 + ((size_t)i * D + k) * X, *o2 = ds1 + ((size_t)k * D + i) * X;
            for (int x = 0; x < X; ++x) o1[x] = o2[x] = 0.5 * (o1[x] + o2[x]);
        }
    return 0;
#undef ADDR
}

/* Doubles of the workspace tic_aug_begin / tic_aug_finish share (the joint and the step's scratch). */
long long tic_aug_workspace(const int *spec, int grad) {
    ajoint J;
    aj_spec(&J, spec, grad);
    return (long long)(aj_joint_doubles(&J) + aj_scratch_doubles(&J));
}

static int aj_check(const ajoint *J) {
    if (J->D + 2 * J->I > 64 || J->G + J->F > 64 || J->Pn > 64 || J->D > 64) return -4;
    return 0;
}

/* The first half of an augmented step: the joint over x (m, s; with grad dm (D, X), ds (D, D, X)) and A1, kept in
 * ws (tic_aug_workspace doubles); with cost (R (nvt, nvt), z (nvt) addresses, nvt = D + 2I) the trig cost at x:
 * *value and, with grad, its total derivative added to cgrad (X). With m_p etc. not NULL the policy's inputs
 * (mean (Pn), cov (Pn, Pn), and with grad dm_p (Pn, X), ds_p (Pn, Pn, X)). Returns 0 or -2 / -4. */
int tic_aug_begin(const int *spec, int grad, double *ws, const long long *cost, const double *m, const double *s,
                  const double *dm, const double *ds, double *value, double *cgrad, double *m_p, double *s_p,
                  double *dm_p, double *ds_p) {
    ajoint J;
    aj_spec(&J, spec, grad);
    if (aj_check(&J)) return -4;
    aj_bind(&J, ws);
    double *scratch = ws + aj_joint_doubles(&J);
    aj_start(&J, m, s, dm, ds);
    aj_trig(&J, scratch);
    if (cost) {
        const int rc = aj_trig_cost(&J, (const double *)(size_t)cost[0], (const double *)(size_t)cost[1], value,
                                    cgrad, scratch);
        if (rc) return rc;
    }
    if (m_p) aj_inputs(&J, J.Pn, J.pidx, m_p, s_p, dm_p, ds_p);
    return 0;
}

/* The second half: A2 (pol: the linear policy's addresses; given: the partials, spec kind 2), A3, A4 on the joint
 * tic_aug_begin left in ws. Outputs m1 (D), s1 (D, D) and with grad dm1 (D, X), ds1 (D, D, X). Returns 0 or
 * tic_step's codes. */
int tic_aug_finish(const int *spec, int grad, int direct, double *ws, const long long *pol, const long long *given,
                   const long long *gp, const double *noise, double *m1, double *s1, double *dm1, double *ds1,
                   int *repairs) {
    ajoint J;
    aj_spec(&J, spec, grad);
    if (aj_check(&J)) return -4;
    aj_bind(&J, ws);
    J.nv = J.D + 2 * J.I;
    double *scratch = ws + aj_joint_doubles(&J);
    const int u0 = aj_policy(&J, pol, given, scratch);
    if (u0 < 0) return u0;
    return aj_model(&J, u0, direct, gp, noise, m1, s1, dm1, ds1, repairs, scratch);
}

/* The whole trajectory with the linear policy and the trig cost (propagation.predict_trajectory with an
 * augmentation): costs at x_0 .. x_H, means (H+1, D), covs (H+1, D, D), with grad total_grad (X). */
int tic_aug_trajectory(const int *spec, int H, int grad, int direct, const long long *pol, const long long *gp,
                       const double *noise, const long long *cost, const double *m0, const double *s0, double *means,
                       double *covs, double *costs, double *total_grad, int *repairs) {
    ajoint J;
    aj_spec(&J, spec, grad);
    if (aj_check(&J) || J.kind == 2) return -4;
    const int D = J.D, X = J.X;
    const size_t sens = (size_t)D * X + (size_t)D * D * X;
    const size_t need = aj_joint_doubles(&J) + aj_scratch_doubles(&J) + 2 * sens + 1;
    double *mem = malloc(sizeof(double) * need);
    if (!mem) return -1;
    double *ws = mem, *dmA = mem + aj_joint_doubles(&J) + aj_scratch_doubles(&J), *dsA = dmA + (size_t)D * X;
    double *dmB = dmA + sens, *dsB = dmB + (size_t)D * X;
    memset(dmA, 0, sizeof(double) * 2 * sens);
    for (int x = 0; x < X; ++x) total_grad[x] = 0.0;
    memcpy(means, m0, sizeof(double) * D);
    memcpy(covs, s0, sizeof(double) * D * D);
    int rc = 0, rep = 0;
    for (int t = 0;; ++t) {
        const double *m = means + (size_t)t * D, *s = covs + (size_t)t * D * D;
        rc = tic_aug_begin(spec, grad, ws, cost, m, s, dmA, dsA, costs + t, total_grad, NULL, NULL, NULL, NULL);
        if (rc || t == H) break;
        rc = tic_aug_finish(spec, grad, direct, ws, pol, NULL, gp, noise, means + (size_t)(t + 1) * D,
                            covs + (size_t)(t + 1) * D * D, dmB, dsB, &rep);
        if (rc) break;
        double *q = dmA; dmA = dmB; dmB = q;
        q = dsA; dsA = dsB; dsB = q;
    }
    if (rc == 0) *repairs += rep;
    free(mem);
    return rc;
}

/* The x86-64 ISA level this library was compiled for, from the compiler's predefined macros (what
 * -march set, not what the CPU has). The vector width decides the order of the kernel's reductions, so
 * libraries of two levels agree only to round-off, and round-off moves single learning trials: the
 * experiment records this string in each trial's configuration (tic_experiment.provenance). */
const char *tic_build_isa(void) {
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512DQ__) && defined(__AVX512VL__)
    return "x86-64-v4";
#elif defined(__AVX2__) && defined(__FMA__)
    return "x86-64-v3";
#elif defined(__SSE4_2__) && defined(__POPCNT__)
    return "x86-64-v2";
#elif defined(__x86_64__)
    return "x86-64";
#else
    return "generic";
#endif
}
