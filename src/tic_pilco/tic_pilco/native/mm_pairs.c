/* Fused kernel of tic_pilco's moment matching: the n x n work of every GP output pair.
 *
 * C99 plus GCC's vector extension (also understood by Clang), no dependency beyond libc. Built by
 * scripts/setup.sh into libtic_mm.so next to this file and loaded by tic_pilco.native_kernel through
 * ctypes; the numpy code of moment_matching.py is the fallback and the test oracle
 * (test_native_kernel.py: 1e-10 relative, or within numpy's own round-off where the sums cancel).
 *
 * Entry point tic_mm_moments (at the end): for every output pair p it builds, from the support
 * points' offsets nu (n, D) and a few D x D matrices, the rank K = D + 2 factors of the exponent
 * z_ij = left_p[i] . right_p[j], and with weights Wt_p (n, n) and scale vectors a_p (rows), b_p
 * (columns) computes what the numpy path (moment_matching._pairs_numpy) computes in chunks of n x n
 * arrays:
 *     ratio pairs:  S_p = sum_ij a_i Wt_ij expm1(z_ij) b_j,    G_ij = a_i Wt_ij exp(z_ij) b_j
 *     exp pairs:    S_p = sum_ij a_i Wt_ij exp(z_ij) b_j,      G_ij = a_i Wt_ij exp(z_ij) b_j
 *     with grad:    sum_ij G_ij, sum_ij G_ij u_ij, sum_ij G_ij u_ij u_ij^T  (u_ij = A_i + Bm_j)
 * Ratio pairs with derivatives also return the row and column sums of a_i Wt_ij expm1(z_ij) b_j (row1, col1:
 * the stable dS/dmu of mm_step.c, issue 25; a symmetric pair's col1, its row1, is not written), from the same pass (one more store and FMA per entry for the
 * column sums of an unweighted pair, whose G column sums then follow from them) or series.
 * A pair may have no weight matrix (Wt = 1, flag bit 3): the off-diagonal output pairs (ratio form since
 * issue 25: z = log(Q_ij / (q^a_i q^b_j)), a = beta_a o q^a, b = beta_b o q^b; or the bounded form), whose
 * input-independent matrix beta_a beta_b^T o exp(quadratic form) the caller folds into z (the
 * quadratic form) and into a, b (beta): nothing n x n is read for them. One pass over the rows
 * (one_pair) does the n x n part with one exp per entry and no n x n temporary; with derivatives
 * it accumulates the D + 1 sums GB_i = sum_j G_ij Rg_j in registers. A symmetric pair (the
 * diagonal pairs: z and Wt symmetric) visits only j >= i (half the exps): for J alone the mirrored
 * entry is counted twice; with derivatives (one_pair_sym_grad) it is also scattered into row j's
 * sums, a load, an FMA and a store per sum, which costs less than the exp it saves (J + dJ 10-18 %
 * faster on the speed_vs_pilco workloads, issue 25, session 21; until then visited whole).
 *
 * exp and expm1: one branch-free routine (range reduction x = k ln2 + r, |r| <= ln2/2, Taylor
 * series of expm1(r) to degree 13 (Estrin's scheme), truncation below 1.2e-17 relative; exp = 2^k (p + 1),
 * expm1 = 2^k p + (2^k - 1)), so the loops vectorise without -ffast-math and expm1 keeps full
 * relative precision for tiny arguments. Arguments below -708 are raised to -708: the result
 * is 3e-308 instead of 0 (an absolute change no sum here can see); arguments above 709 cannot occur
 * (the numpy side switches a pair to the bounded-exponent form before exp(z) could exceed e^300).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

#define LN2_HI 6.93147180369123816490e-01 /* ln 2, high part with trailing zero bits */
#define LN2_LO 1.90821492927058770002e-10 /* ln 2 - LN2_HI */
#define INV_LN2 1.44269504088896338700e+00
#define SHIFT 6755399441055744.0          /* 1.5 * 2^52: adding it rounds to an integer */

/* LANES float64 lanes (GCC/Clang vector extension): 8 (one AVX-512 register) when built for
 * x86-64-v4, else 4 (AVX2 with x86-64-v3, two SSE registers with x86-64-v2); written out because
 * gcc does not vectorise the scalar form of these loops by itself. */
#ifndef LANES
#if defined(__AVX512F__)
#define LANES 8
#else
#define LANES 4
#endif
#endif
typedef double vd __attribute__((vector_size(8 * LANES)));
typedef int64_t vi __attribute__((vector_size(8 * LANES)));

/* *out_e = exp(x), *out_m = expm1(x), lane by lane. */
static inline __attribute__((always_inline)) void exp_expm1(vd x, vd *out_e, vd *out_m, int want_m) {
    const vd zero = {0.0};
    const vi izero = {0};
    const vd lo = zero - 708.0, shift = zero + SHIFT, one = zero + 1.0;
    const vi bias = izero + (0x4338000000000000LL - 1023);
    vi below = x < lo;                                      /* lane mask: -1 or 0 */
    x = (vd)(((vi)x & ~below) | ((vi)lo & below));
    vd t = x * INV_LN2 + shift;
    vd kf = t - shift;
    vd r = (x - kf * LN2_HI) - kf * LN2_LO;
    /* expm1(r) = r + r^2 sum_{k=0}^{11} r^k / (k+2)!, the sum by Estrin's scheme (dependency depth
     * 4 instead of Horner's 12: the loop is bound by latency otherwise) */
    vd r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
    vd b0 = r * (1.0 / 6.0) + 0.5, b1 = r * (1.0 / 120.0) + 1.0 / 24.0;
    vd b2 = r * (1.0 / 5040.0) + 1.0 / 720.0, b3 = r * (1.0 / 362880.0) + 1.0 / 40320.0;
    vd b4 = r * (1.0 / 39916800.0) + 1.0 / 3628800.0, b5 = r * (1.0 / 6227020800.0) + 1.0 / 479001600.0;
    vd c0 = b1 * r2 + b0, c1 = b3 * r2 + b2, c2 = b5 * r2 + b4;
    vd p = (c1 * r4 + c0) + c2 * r8;
    p = r + r2 * p;                                        /* expm1(r) */
    vd scale = (vd)(((vi)t - bias) << 52);              /* 2^k */
    *out_e = scale * p + scale;
    if (want_m) *out_m = scale * p + (scale - one);      /* want_m is a constant where inlined */
}

static inline vd loadv(const double *p) { vd v; memcpy(&v, p, sizeof v); return v; }
static inline void storev(double *p, vd v) { memcpy(p, &v, sizeof v); }
static inline double hsum(vd v) {
    double out = 0.0;
    for (int l = 0; l < LANES; ++l) out += v[l];
    return out;
}

#ifndef PREFETCH_LINES
#define PREFETCH_LINES 16    /* 8-32 measured: 16 as good as 32 within the noise, 8 a few % slower */
#endif

/* One block's entries, without the sums: *src = Wt_ij expm1(z_ij) (ratio) or Wt_ij exp(z_ij), *ev = Wt_ij exp(z_ij)
 * (the same arithmetic as pair_block's). */
static inline __attribute__((always_inline)) void
pair_entries(int j, int K, int ratio, int weighted, int poly, int np, const double *pc, const double *Li,
             const double *RT, const double *wrow, vd *src_out, vd *ev_out) {
    /* the rank-K product in three independent partial sums: one chain of K dependent FMAs
     * made the loop latency-bound (measured 1.6x slower at K = 9) */
    /* the last two columns are the row term (left_i[K-2], times right's column of ones) and the
     * column term (right_j[K-1], times left's one): added, not multiplied */
    vd z0 = Li[K - 2] + loadv(RT + (size_t)(K - 1) * np + j), z1 = {0.0}, z2 = {0.0};
    for (int c = 0; c < K - 2; c += 3) {
        z0 += Li[c] * loadv(RT + (size_t)c * np + j);
        if (c + 1 < K - 2) z1 += Li[c + 1] * loadv(RT + (size_t)(c + 1) * np + j);
        if (c + 2 < K - 2) z2 += Li[c + 2] * loadv(RT + (size_t)(c + 2) * np + j);
    }
    vd z = z0 + (z1 + z2);
    vd ev, mv = {0.0};
    if (ratio && poly) {
        /* |z| <= delta small (short_series_degree): expm1 by its Taylor polynomial, Horner */
        vd h = (vd){0.0} + pc[poly];
        for (int k = poly - 1; k >= 1; --k) h = h * z + pc[k];
        mv = h * z;
        ev = mv + 1.0;
    } else {
        exp_expm1(z, &ev, &mv, ratio);
    }
    vd src = ratio ? mv : ev;
    if (weighted) {
        vd w = loadv(wrow + j);
        src *= w;
        ev *= w;                                      /* G_ij / (a_i b_j) */
    }
    *src_out = src;
    *ev_out = ev;
}

/* One block of LANES entries (j .. j + LANES - 1) of row i of a pair: the exponent z_ij from the rank-K
 * factors, exp or expm1 of it, the weighted row sum into *racc and the fused GB sums into acc. */
static inline __attribute__((always_inline)) void
pair_block(int j, int K, int Dg, int ratio, int weighted, int poly, int fused, int keep_e, int keep_m, int np,
           const double *pc, const double *Li, const double *RT, const double *wrow, const double *srow,
           const double *RgT, double *e, double *em, vd *racc, vd *acc) {
    vd src, ev;
    pair_entries(j, K, ratio, weighted, poly, np, pc, Li, RT, wrow, &src, &ev);
    *racc += src * loadv(srow + j);
    if (keep_m) storev(em + j, src);                  /* Wt_ij expm1(z_ij): the ratio pair's column sums */
    if (fused) {
        for (int d = 0; d < Dg; ++d) acc[d] += ev * loadv(RgT + (size_t)d * np + j);
    }
    if (keep_e) storev(e + j, ev);
}

/* Row i of a pair matrix Wt (n, n), read in place: its last block may run past the row end into the next row
 * (finite numbers, multiplied by the zero padding of the column scale); only the very last row is copied into
 * wlast, so that nothing past the array is read. The next row's segment (from the diagonal's block when
 * from_diagonal) starts a new stream, a jump past its lower part: its first lines are asked for now, so that
 * they arrive while this row is computed. */
static inline __attribute__((always_inline)) const double *
weighted_row(const double *Wt, double *wlast, int n, int i, int from_diagonal) {
    const double *wrow = Wt + (size_t)i * n;
    if (i == n - 1) {
        memcpy(wlast, wrow, sizeof(double) * (size_t)n);
        wrow = wlast;
    }
    if (i + 1 < n) {
        const double *next = Wt + (size_t)(i + 1) * n + (from_diagonal ? ((i + 1) & ~(LANES - 1)) : 0);
        for (int k = 0; k < PREFETCH_LINES; ++k) __builtin_prefetch(next + 8 * k, 0, 3);
    }
    return wrow;
}

/* A symmetric pair with derivatives (the diagonal pairs: z and Wt symmetric, the row and column scales equal):
 * only the entries j >= i are computed, half the exps and rank-K products. Entry (i, j > i) adds to row i's sums
 * as in one_pair and, mirrored, to row j's: GS[d][j] += ev_ij RgT[d][i], RS[j] += src_ij srow_i (a load, an
 * FMA and a store per sum and block, against the ~25 operations of the exp and the product it saves). The
 * diagonal entry counts once. Outputs as one_pair's for a symmetric pair: S, GBT, rowm (no column sums: they
 * are the row sums). srow: the column scale, zero-padded to np; GS: Dg + 1 rows of np doubles of scratch. */
static inline __attribute__((always_inline)) void
one_pair_sym_grad(int n, int K, int Dg, int ratio, int weighted, int poly, const double *pc, const double *left,
                  const double *RT, const double *Wt, const double *s, const double *srow, const double *RgT,
                  double *S_out, double *GBT, double *rowm, double *wlast, double *GS) {
    const int np = n + LANES;
    double *RS = GS + (size_t)Dg * np;
    memset(GS, 0, sizeof(double) * (size_t)(Dg + 1) * np);
    vd lane;
    for (int l = 0; l < LANES; ++l) lane[l] = (double)l;
    double S = 0.0;
    for (int i = 0; i < n; ++i) {
        const int j0 = i & ~(LANES - 1);                  /* lane-aligned start */
        const double *Li = left + (size_t)i * K;
        const double *wrow = weighted ? weighted_row(Wt, wlast, n, i, 1) : NULL;
        double rgi[16];
        for (int d = 0; d < Dg; ++d) rgi[d] = RgT[(size_t)d * np + i];
        const double si = srow[i];
        vd acc[16], racc = {0.0};
        for (int d = 0; d < Dg; ++d) acc[d] = (vd){0.0};
        /* padding lanes (j >= n) add nothing to row i (srow and RgT are zero there) and scatter only into the
         * padding of GS and RS, which is never read */
        for (int j = j0; j < n; j += LANES) {
            vd src, ev;
            pair_entries(j, K, ratio, weighted, poly, np, pc, Li, RT, wrow, &src, &ev);
            vd src_own = src, ev_own = ev, src_mir = src, ev_mir = ev;
            if (j == j0) {                                /* the block of the diagonal */
                const vd jv = lane + (double)j, iv = (vd){0.0} + (double)i;
                const vi own = jv >= iv, mirror = jv > iv;
                src_own = (vd)((vi)src & own);
                ev_own = (vd)((vi)ev & own);
                src_mir = (vd)((vi)src & mirror);
                ev_mir = (vd)((vi)ev & mirror);
            }
            racc += src_own * loadv(srow + j);
            for (int d = 0; d < Dg; ++d) acc[d] += ev_own * loadv(RgT + (size_t)d * np + j);
            for (int d = 0; d < Dg; ++d) storev(GS + (size_t)d * np + j, loadv(GS + (size_t)d * np + j) + ev_mir * rgi[d]);
            storev(RS + j, loadv(RS + j) + src_mir * si);
        }
        for (int d = 0; d < Dg; ++d) GBT[(size_t)d * n + i] = GS[(size_t)d * np + i] + hsum(acc[d]);
        const double row = RS[i] + hsum(racc);
        S += s[i] * row;
        if (rowm) rowm[i] = s[i] * row;
    }
    *S_out = S;
}

/* One pair. RT (K, n + LANES) and RgT (Dg, n + LANES) are the transposed right factors, zero-padded to a
 * multiple of LANES; buf scratch of n + LANES doubles a row: 4 rows (e, the last weighted row, the column
 * scale, em), then Dg + 1 rows for one_pair_sym_grad's GS and RS; GBT (Dg, n) the transposed GB accumulator. */
static inline __attribute__((always_inline)) void
one_pair(int n, int K, int Dg, int ratio, int symmetric, int want_col, int weighted, int poly,
                     const double *pc, const double *left, const double *RT, const double *Wt, const double *s,
                     const double *sc, const double *RgT, double *S_out, double *GBT, double *colw,
                     double *rowm, double *colm, double *buf) {
    const int np = n + LANES;
    double *e = buf, *wlast = buf + np, *srow = buf + 2 * np, *em = buf + 3 * np;
    /* the column scale, zero-padded to whole blocks (the padding lanes then add nothing); s is the
     * row scale (the same vector for a symmetric pair) */
    memcpy(srow, sc, sizeof(double) * (size_t)n);
    for (int j = n; j < np; ++j) srow[j] = 0.0;
    if (symmetric && Dg > 0 && Dg <= 16) {
        one_pair_sym_grad(n, K, Dg, ratio, weighted, poly, pc, left, RT, Wt, s, srow, RgT, S_out, GBT, rowm, wlast,
                          buf + 4 * (size_t)np);
        return;
    }
    double S = 0.0;
    symmetric = symmetric && Dg == 0;
    if (Dg) memset(GBT, 0, sizeof(double) * (size_t)Dg * n);
    if (want_col) memset(colw, 0, sizeof(double) * (size_t)n);
    /* a ratio pair with derivatives also gives the row and column sums of a_i Wt_ij expm1(z_ij) b_j (rowm,
     * colm: the stable dS/dmu of mm_step.c); for an unweighted pair G's column sums follow from colm as
     * colw_j = colm_j / b_j + sum_i a_i (exp = expm1 + 1), so the entries e_ij need not be kept for them */
    const int keep_m = ratio && want_col && colm != NULL;
    const int colw_from_m = keep_m && !weighted;
    if (keep_m) memset(colm, 0, sizeof(double) * (size_t)n);
    for (int i = 0; i < n; ++i) {
        const int j0 = symmetric ? (i & ~(LANES - 1)) : 0;              /* lane-aligned start */
        const double *Li = left + (size_t)i * K;
        const double *wrow = weighted ? weighted_row(Wt, wlast, n, i, symmetric) : NULL;
        if (symmetric) {
            for (int j = j0; j < i; ++j) srow[j] = 0.0;       /* j < i: counted by the mirror */
            srow[i] = 0.5 * s[i];                           /* the diagonal once after x2 */
        }
        /* two row sums, one per block of the unrolled loop: a single one made every block wait for the
         * previous block's FMA (a loop-carried chain of its latency) */
        vd racc0 = {0.0}, racc1 = {0.0};
        /* fused: GB's Dg sums accumulate in registers (Dg a compile-time constant <= 9 here) */
        const int fused = Dg > 0 && Dg <= 9;
        /* the entries e_ij are kept only where a later loop reads them (the unfused GB sums, the column
         * sums); J alone needs none (a store per block saved) */
        const int keep_e = (Dg > 0 && !fused) || (want_col && !colw_from_m);
        vd acc[9] = {{0.0}};
        int j = j0;
        /* unrolled for S alone; with GB's sums the blocks share acc (no chain to break) */
        for (; Dg == 0 && j + LANES < n; j += 2 * LANES) {
            pair_block(j, K, Dg, ratio, weighted, poly, fused, keep_e, keep_m, np, pc, Li, RT, wrow, srow, RgT, e, em,
                       &racc0, acc);
            pair_block(j + LANES, K, Dg, ratio, weighted, poly, fused, keep_e, keep_m, np, pc, Li, RT, wrow, srow, RgT, e, em,
                       &racc1, acc);
        }
        for (; j < n; j += LANES)
            pair_block(j, K, Dg, ratio, weighted, poly, fused, keep_e, keep_m, np, pc, Li, RT, wrow, srow, RgT, e, em,
                       &racc0, acc);
        vd racc = racc0 + racc1;
        if (fused)
            for (int d = 0; d < Dg; ++d) GBT[(size_t)d * n + i] = hsum(acc[d]);
        if (symmetric)
            for (int j = j0; j <= i; ++j) srow[j] = sc[j];
        double row = hsum(racc);
        if (symmetric) row *= 2.0;
        S += s[i] * row;
        if (rowm) rowm[i] = s[i] * row;
        for (int d0 = 0; !fused && d0 < Dg; d0 += 4) {
            const int nd = Dg - d0 < 4 ? Dg - d0 : 4;
            const double *R0 = RgT + (size_t)d0 * np;
            const double *R1 = nd > 1 ? R0 + np : R0, *R2 = nd > 2 ? R0 + 2 * np : R0, *R3 = nd > 3 ? R0 + 3 * np : R0;
            vd a0 = {0.0}, a1 = a0, a2 = a0, a3 = a0;
            for (int j = 0; j < n; j += LANES) {
                vd ev = loadv(e + j);
                a0 += ev * loadv(R0 + j);
                a1 += ev * loadv(R1 + j);
                a2 += ev * loadv(R2 + j);
                a3 += ev * loadv(R3 + j);
            }
            GBT[(size_t)d0 * n + i] = hsum(a0);
            if (nd > 1) GBT[(size_t)(d0 + 1) * n + i] = hsum(a1);
            if (nd > 2) GBT[(size_t)(d0 + 2) * n + i] = hsum(a2);
            if (nd > 3) GBT[(size_t)(d0 + 3) * n + i] = hsum(a3);
        }
        if (want_col && !colw_from_m) {
            const double si = s[i];
            for (int j = 0; j < n; ++j) colw[j] += si * e[j];
        }
        if (keep_m) {
            const double si = s[i];
            for (int j = 0; j < n; ++j) colm[j] += si * em[j];
        }
    }
    if (keep_m) {
        double sum_a = 0.0;
        for (int i = 0; i < n; ++i) sum_a += s[i];
        for (int j = 0; j < n; ++j) {
            if (colw_from_m) colw[j] = colm[j] + sum_a;
            colm[j] *= sc[j];
        }
    }
    *S_out = S;
}

/* sum_i x_i y_i (z_i when z), vectorised (gcc keeps a scalar double reduction without -ffast-math) */
static inline double dot3(const double *x, const double *y, const double *z, int n) {
    vd acc = {0.0};
    int i = 0;
    for (; i + LANES <= n; i += LANES) {
        vd t = loadv(x + i) * loadv(y + i);
        acc += z ? t * loadv(z + i) : t;
    }
    double out = hsum(acc);
    for (; i < n; ++i) out += z ? x[i] * y[i] * z[i] : x[i] * y[i];
    return out;
}

/* out_i = exp(x_i) by the kernel's vector routine (arguments below -708 give exp(-708)); for mm_step.c's
 * per-point sums. */
void tic_exp_array(int n, const double *x, double *out) {
    int i = 0;
    for (; i + LANES <= n; i += LANES) {
        vd e, m;
        exp_expm1(loadv(x + i), &e, &m, 0);
        storev(out + i, e);
    }
    if (i < n) {
        vd xv = {0.0}, e, m;
        for (int l = 0; i + l < n; ++l) xv[l] = x[i + l];
        exp_expm1(xv, &e, &m, 0);
        for (int l = 0; i + l < n; ++l) out[i + l] = e[l];
    }
}

/* ---- The series form of an exp pair (no weight matrix, not the ratio form) ----------------------------
 * The exponent of such a pair is z_ij = row_i + col_j + l_i . r_j (row_i = left_i[D], col_j = right_j[D+1],
 * l_i, r_j the first D columns of the factors). When the input is narrow against the lengthscales the cross
 * term is tiny (|l_i . r_j| <= 1e-4 at most steps of the issue-12 workload), and
 *     exp(l . r) = sum_{|alpha| <= p} l^alpha r^alpha / alpha! + remainder,  |remainder| <= delta^(p+1)/(p+1)! e^delta
 * for |l . r| <= delta (Taylor's theorem for e^t, t = l . r, and the multinomial theorem for t^k). With p the
 * smallest degree for which the remainder is below 2^-53 of e^(l . r) >= e^-delta, every entry is what the
 * exp routine above gives to within its own rounding, and every sum over i and j factorises:
 *     sum_ij a_i e^z_ij b_j = sum_alpha (1/alpha!) (sum_i a_i e^row_i l_i^alpha) (sum_j b_j e^col_j r_j^alpha),
 * O(n M) work for M = C(D + p, p) monomials instead of O(n^2 D) (the n x n sum is never formed; it also
 * cancels less: the weights beta alternate in sign, and each factor's sum is one dot product). The caller
 * passes factors Lb, Rb of the same cross term (Lb^T Rb = Lm^T Rm; moment_matching: nu_i and C nu_j) whose
 * bound delta is closer to the true max |l . r| than that of the pass's own factors. */
#define SERIES_MAX_DEGREE 10
#define SERIES_MAX_TERMS 4096

/* The ratio pairs' expm1 when every |z_ij| <= delta is small: the Taylor polynomial of degree p,
 * |expm1(z) - sum_{k=1}^p z^k/k!| <= |z|^(p+1)/(p+1)! e^|z| and |expm1(z)| >= |z| e^-|z|, so the smallest p
 * with delta^p/(p+1)! e^(2 delta) <= 2^-53 is exact to rounding (p FMAs instead of the ~25 operations of
 * exp_expm1's range reduction and degree-13 series); 0 when p would exceed SHORT_MAX_DEGREE (no gain). */
#define SHORT_MAX_DEGREE 8
/* an upper bound of e^(2 delta) for 0 <= delta < 0.5: its Taylor series to degree 3 plus 2 delta^4, which
 * exceeds the series' terms from degree 4 on (< (2 delta)^4 / 24 / (1 - 2 delta / 5) < delta^4) */
static double exp_2delta_bound(double delta) {
    return 1.0 + 2.0 * delta * (1.0 + delta * (1.0 + delta * (2.0 / 3.0 + delta)));
}

static int short_series_degree(double delta) {
    if (!(delta < 0.25)) return 0;
    const double e2 = exp_2delta_bound(delta);
    double t = 1.0;                                     /* delta^p / (p+1)! at p = 0 */
    for (int p = 1; p <= SHORT_MAX_DEGREE; ++p) {
        t *= delta / (p + 1);
        if (t * e2 <= 0x1p-53) return p;
    }
    return 0;
}

/* max_i |left_i . right_j| bound: min(Cauchy-Schwarz, sum_c max|L_c| max|R_c|) over the first Kc columns */
static double cross_bound(int n, int Kc, const double *LT, const double *RT, int np) {
    double l2 = 0.0, r2 = 0.0, dabs = 0.0;
    for (int i = 0; i < n; ++i) {
        double sl = 0.0, sr = 0.0;
        for (int c = 0; c < Kc; ++c) {
            sl += LT[(size_t)c * np + i] * LT[(size_t)c * np + i];
            sr += RT[(size_t)c * np + i] * RT[(size_t)c * np + i];
        }
        if (sl > l2) l2 = sl;
        if (sr > r2) r2 = sr;
    }
    for (int c = 0; c < Kc; ++c) {
        double ml = 0.0, mr = 0.0;
        for (int i = 0; i < n; ++i) {
            const double x = fabs(LT[(size_t)c * np + i]), y = fabs(RT[(size_t)c * np + i]);
            if (x > ml) ml = x;
            if (y > mr) mr = y;
        }
        dabs += ml * mr;
    }
    const double cs = sqrt(l2 * r2);
    return dabs < cs ? dabs : cs;
}

/* smallest p with delta^(p+1)/(p+1)! e^(2 delta) <= 2^-53 (the remainder relative to e^-delta), -1 if none <= max */
static int series_degree(double delta) {
    if (!(delta < 0.5)) return -1;                      /* also NaN */
    const double e2 = exp_2delta_bound(delta);
    double t = delta;                                   /* delta^(p+1) / (p+1)! */
    for (int p = 0; p <= SERIES_MAX_DEGREE; ++p) {
        if (t * e2 <= 0x1p-53) return p;
        t *= delta / (p + 2);
    }
    return -1;
}

/* The ratio form's degree: the remainder relative to |l . r| itself, not to e^(l . r) (the sum is of expm1, whose
 * entries are of the order of the exponent): smallest p with delta^p/(p+1)! e^(2 delta) <= 2^-53, as
 * short_series_degree; 0 for delta = 0 (nothing uncertain: expm1 is the row and column terms'), -1 if none. */
static int ratio_series_degree(double delta) {
    if (delta == 0.0) return 0;
    if (!(delta < 0.5)) return -1;
    const double e2 = exp_2delta_bound(delta);
    double t = 1.0;
    for (int p = 1; p <= SERIES_MAX_DEGREE; ++p) {
        t *= delta / (p + 1);
        if (t * e2 <= 0x1p-53) return p;
    }
    return -1;
}

/* number of monomials of total degree <= p in D variables, C(D + p, p), or SERIES_MAX_TERMS + 1 when larger */
static int series_terms(int D, int p) {
    double m = 1.0;
    for (int k = 1; k <= p; ++k) m = m * (D + k) / k;
    return m > SERIES_MAX_TERMS ? SERIES_MAX_TERMS + 1 : (int)(m + 0.5);
}

/* The monomials graded by degree, each the product of an earlier one (parent) with one variable (var), the
 * variables of a monomial non-decreasing; coef = 1 / alpha!. Returns the count. */
static int series_monomials(int D, int p, int *parent, int *var, double *coef, int *lastv, int *mult) {
    int m = 1, start = 0, end = 1;
    parent[0] = -1; var[0] = 0; coef[0] = 1.0; lastv[0] = 0; mult[0] = 0;
    for (int k = 1; k <= p; ++k) {
        for (int idx = start; idx < end; ++idx) {
            for (int d = lastv[idx]; d < D; ++d) {
                parent[m] = idx; var[m] = d; lastv[m] = d;
                mult[m] = (k > 1 && lastv[idx] == d) ? mult[idx] + 1 : 1;
                coef[m] = coef[idx] / mult[m];
                ++m;
            }
        }
        start = end;
        end = m;
    }
    return m;
}

/* Would the series do this pair for less than the entry-by-entry pass? Returns its degree or -1. The bound
 * on |l_i . r_j| is the smaller of Cauchy-Schwarz (max |l| max |r|) and sum_c max|l_c| max|r_c|. The cost
 * rule compares vector operations: the pass does ~37 (J) or ~45 (with derivatives) per 4 entries, the series
 * 3 (J) or 2 Dg + 5 per monomial and 4 rows; a factor 2 margin for the series' memory traffic. */
static int series_choice(int n, int D, int Dg, int ratio, const double *LT, const double *RT, int np, int *pg_out) {
    const double delta = cross_bound(n, D, LT, RT, np);
    const int p = ratio ? ratio_series_degree(delta) : series_degree(delta);
    if (p < 0) return -1;
    /* the G sums (GB, colw: dS/dSigma's B^-1 U2 B^-1 - sum G B^-1, a difference at the precision of G itself)
     * need the series only relative to e^(l . r): their degree pg <= p (the ratio form's S, row and column
     * sums are relative to l . r, one or two degrees more) */
    int pg = ratio ? series_degree(delta) : p;
    if (pg < 0 || pg > p) pg = p;
    *pg_out = pg;
    const double M = series_terms(D, p), MG = series_terms(D, pg);
    if (M > SERIES_MAX_TERMS || Dg > 16) return -1;
    const double cost_series = (M * (Dg ? 5.0 : 3.0) + (Dg ? MG * 2.0 * Dg : 0.0)) * 2.0;
    const double cost_pass = (double)n * (Dg ? 45.0 : 37.0);
    return cost_series < cost_pass ? p : -1;
}

/* The series form of one exp pair: the same outputs as one_pair (S; with Dg the transposed GB sums
 * GBT[d][i] = sum_j e^z_ij RgT[d][j] and colw[j] = sum_i a_i e^z_ij). scratch holds series_scratch(...)
 * doubles, mono 4 M ints. */
static size_t series_scratch(int n, int M, int Dg) {
    const size_t np = (size_t)n + LANES;
    return (size_t)M * (2 + (Dg > 0 ? Dg : 1)) + (2 * (size_t)M + 5 + (Dg > 0 ? Dg : 1)) * np;
}

/* The series' G sums, its last stage (series_pair): WR[alpha][d] = scale coef_alpha sum_j PR[alpha][j] G[d][j], then
 * GBT[d][i] = er_i sum_alpha WR[alpha][d] PL[alpha][i]. Dg is a compile-time constant where this is inlined
 * (series_gb's switch), so that the Dg sums stay in registers: with a run-time Dg they went through memory, and
 * each WR entry was a separate dot product, one chain of dependent FMAs (together 40 % of series_pair's time at
 * S0 = 100 I). Every sum is formed in the same order as before (dot3's blocks, horizontal sum and tail): the
 * results are bit for bit those of the separate loops. */
static inline __attribute__((always_inline)) void
series_gb_k(int n, int Dg, int MG, int np, double scale, const double *coef, const double *PL, const double *PR,
            const double *G, const double *er, double *WR, double *GBT) {
    for (int m = 0; m < MG; ++m) {
        const double *pr = PR + (size_t)m * np;
        vd acc[16];
        for (int d = 0; d < Dg; ++d) acc[d] = (vd){0.0};
        int i = 0;
        for (; i + LANES <= n; i += LANES) {
            const vd x = loadv(pr + i);
            for (int d = 0; d < Dg; ++d) acc[d] += x * loadv(G + (size_t)d * np + i);
        }
        for (int d = 0; d < Dg; ++d) {
            double dot = hsum(acc[d]);
            for (int k = i; k < n; ++k) dot += pr[k] * G[(size_t)d * np + k];
            WR[(size_t)m * Dg + d] = scale * coef[m] * dot;
        }
    }
    for (int i0 = 0; i0 < n; i0 += LANES) {
        vd acc[16];
        for (int d = 0; d < Dg; ++d) acc[d] = (vd){0.0};
        for (int m = 0; m < MG; ++m) {
            const vd ph = loadv(PL + (size_t)m * np + i0);
            const double *w = WR + (size_t)m * Dg;
            for (int d = 0; d < Dg; ++d) acc[d] += w[d] * ph;
        }
        const vd e = loadv(er + i0);
        for (int d = 0; d < Dg; ++d) {
            const vd v = acc[d] * e;
            for (int l = 0; l < LANES && i0 + l < n; ++l) GBT[(size_t)d * n + i0 + l] = v[l];
        }
    }
}

static void series_gb(int n, int Dg, int MG, int np, double scale, const double *coef, const double *PL,
                      const double *PR, const double *G, const double *er, double *WR, double *GBT) {
#define SERIES_GB(K) series_gb_k(n, K, MG, np, scale, coef, PL, PR, G, er, WR, GBT)
    switch (Dg) {
    case 1: SERIES_GB(1); break;   case 2: SERIES_GB(2); break;   case 3: SERIES_GB(3); break;
    case 4: SERIES_GB(4); break;   case 5: SERIES_GB(5); break;   case 6: SERIES_GB(6); break;
    case 7: SERIES_GB(7); break;   case 8: SERIES_GB(8); break;   case 9: SERIES_GB(9); break;
    case 10: SERIES_GB(10); break; case 11: SERIES_GB(11); break;
    default: SERIES_GB(Dg); break;                  /* series_choice allows Dg <= 16 */
    }
#undef SERIES_GB
}

/* ratio != 0: the pair is in the ratio form (S = sum_ij a_i expm1(z_ij) b_j, issue 25), the exponent's row and
 * column terms are bounded (z <= 300, mm_step.c) and taken unshifted, and
 *     expm1(z_ij) = e^row_i e^col_j (exp(l_i . r_j) - 1) + expm1(row_i) e^col_j + expm1(col_j),
 * so the constant monomial leaves the sum: S = sum_{alpha != 0} (1/alpha!) wl_alpha wr_alpha
 * + (sum_i a_i expm1(row_i)) wr_0 + (sum_i a_i)(sum_j b_j expm1(col_j)), every term of the order of S itself
 * (the 1 of exp(l . r) would otherwise be summed and subtracted again); with Dg the row and column sums of
 * a_i expm1(z_ij) b_j go to rowm, colm (as one_pair's). */
static void series_pair(int n, int D, int Dg, int p, int pg, int ratio, const double *LT, const double *RT, const double *a,
                        const double *b, const double *RgT, double *S_out, double *GBT, double *colw, double *rowm,
                        double *colm, double *scratch, int *mono) {
    const int np = n + LANES;
    const int M = series_terms(D, p);
    int *parent = mono, *var = mono + M, *lastv = mono + 2 * M, *mult = mono + 3 * M;
    double *coef = scratch;
    double *PL = scratch + M, *PR = PL + (size_t)M * np, *er = PR + (size_t)M * np, *ec = er + np;
    double *G = ec + np, *wl = G + (size_t)(Dg > 0 ? Dg : 1) * np;
    double *wr = wl + (size_t)M * (Dg > 0 ? Dg : 1), *erm = wr + M, *ecm = erm + np, *Gc = ecm + np;
    series_monomials(D, p, parent, var, coef, lastv, mult);
    const double *row = LT + (size_t)D * np, *col = RT + (size_t)(D + 1) * np;
    double rmax = row[0], cmax = col[0];
    for (int i = 1; i < n; ++i) {
        if (row[i] > rmax) rmax = row[i];
        if (col[i] > cmax) cmax = col[i];
    }
    if (ratio) rmax = cmax = 0.0;
    const double scale = exp(rmax + cmax);
    /* exp (and expm1) of the row and column terms by the kernel's vector routine, a block of LANES at a time
     * (the padding's arguments 0: exp 1, expm1 0, zeroed below) */
    for (int i = 0; i < np; i += LANES) {
        vd xr = {0.0}, xc = {0.0}, e1, e2, m1 = {0.0}, m2 = {0.0};  /* m1, m2 read only in the ratio form; zeroed so the compiler can see it */
        for (int l = 0; l < LANES; ++l)
            if (i + l < n) { xr[l] = row[i + l] - rmax; xc[l] = col[i + l] - cmax; }
        exp_expm1(xr, &e1, &m1, ratio);             /* expm1 only for the ratio form's split */
        exp_expm1(xc, &e2, &m2, ratio);
        for (int l = 0; l < LANES && i + l < np; ++l) {
            const int in = i + l < n;
            er[i + l] = in ? e1[l] : 0.0;
            ec[i + l] = in ? e2[l] : 0.0;
            erm[i + l] = in && ratio ? m1[l] : 0.0;
            ecm[i + l] = in && ratio ? m2[l] : 0.0;
        }
    }
    /* monomial features, column-major over the support points: PL[alpha] = PL[parent] o l[var], and
     * wl[alpha] = sum_i a_i e^(row_i - rmax) l_i^alpha (the row side; the column side the same with b), each
     * feature's dot product while it is in cache. Without derivatives the features of the top degree are
     * nobody's parent and nothing reads them later: their sums come from the parent's and l[var] directly,
     * never stored (at D = 7, p = 3: 84 of 120 features, the bulk of the memory traffic). */
    for (int i = 0; i < np; ++i) PL[i] = PR[i] = 1.0;
    for (int i = 0; i < n; ++i) { G[i] = a[i] * er[i]; Gc[i] = b[i] * ec[i]; }
    wl[0] = dot3(G, PL, NULL, n);
    wr[0] = dot3(Gc, PR, NULL, n);
    const int M_store = Dg ? M : (p > 0 ? series_terms(D, p - 1) : 1);
    for (int m = 1; m < M; ++m) {
        const double *pl = PL + (size_t)parent[m] * np, *pr = PR + (size_t)parent[m] * np;
        const double *x = LT + (size_t)var[m] * np, *y = RT + (size_t)var[m] * np;
        if (m >= M_store) {
            wl[m] = dot3(G, pl, x, n);
            wr[m] = dot3(Gc, pr, y, n);
            continue;
        }
        double *ol = PL + (size_t)m * np, *orr = PR + (size_t)m * np;
        for (int i = 0; i < n; ++i) { ol[i] = pl[i] * x[i]; orr[i] = pr[i] * y[i]; }
        for (int i = n; i < np; ++i) ol[i] = orr[i] = 0.0;
        wl[m] = dot3(G, ol, NULL, n);
        wr[m] = dot3(Gc, orr, NULL, n);
    }
    double S = 0.0;
    if (ratio) {
        /* the constant monomial by the split above (S small against wl_0 wr_0 where nothing is uncertain) */
        double sum_a = 0.0, sum_b = 0.0;
        for (int i = 0; i < n; ++i) { sum_a += a[i]; sum_b += b[i]; }
        const double am1 = dot3(a, erm, NULL, n), bm1 = dot3(b, ecm, NULL, n);
        for (int m = 1; m < M; ++m) S += coef[m] * wl[m] * wr[m];
        S += am1 * wr[0] + sum_a * bm1;
        *S_out = S;
        if (Dg) {
            /* rowm_i = a_i (e^row_i sum_{alpha != 0} coef l_i^alpha wr_alpha + expm1(row_i) wr_0 + sum_j b_j
             * expm1(col_j)), colm_j likewise */
            for (int i = 0; i < n; ++i) rowm[i] = colm[i] = 0.0;
            for (int m = 1; m < M; ++m) {
                const double cl = coef[m] * wr[m], cr = coef[m] * wl[m];
                const double *pl = PL + (size_t)m * np, *pr = PR + (size_t)m * np;
                for (int i = 0; i < n; ++i) { rowm[i] += cl * pl[i]; colm[i] += cr * pr[i]; }
            }
            for (int i = 0; i < n; ++i) {
                rowm[i] = a[i] * (er[i] * rowm[i] + erm[i] * wr[0] + bm1);
                colm[i] = b[i] * (ec[i] * colm[i] + ecm[i] * wl[0] + am1);
            }
        }
    } else {
        for (int m = 0; m < M; ++m) S += coef[m] * wl[m] * wr[m];
        *S_out = scale * S;
    }
    if (!Dg) return;
    const int MG = series_terms(D, pg);              /* the G sums' monomials: the first MG (graded) */
    /* colw_j = e^(col_j - cmax) scale sum_alpha coef r_j^alpha wl[alpha] */
    memset(colw, 0, sizeof(double) * (size_t)n);
    for (int m = 0; m < MG; ++m) {
        const double w = scale * coef[m] * wl[m];
        const double *pr = PR + (size_t)m * np;
        for (int j = 0; j < n; ++j) colw[j] += w * pr[j];
    }
    for (int j = 0; j < n; ++j) colw[j] *= ec[j];
    /* WR[alpha][d] = sum_j e^(col_j - cmax) r_j^alpha RgT[d][j], then GBT[d][i] = e^(row_i - rmax) scale
     * sum_alpha coef WR[alpha][d] l_i^alpha (WR kept in the wl buffer, M x Dg) */
    for (int d = 0; d < Dg; ++d)
        for (int j = 0; j < n; ++j) G[(size_t)d * np + j] = ec[j] * RgT[(size_t)d * np + j];
    double *WR = wl;
    series_gb(n, Dg, MG, np, scale, coef, PL, PR, G, er, WR, GBT);
}

void tic_rows_times(int R, int C, int n, const double *A, int ars, int acs, const double *x, size_t xs, double *out,
                    size_t os, int accumulate);                                            /* mm_step.c */

/* The first D columns of a factor, out[c] = sum_d M[c, d] nuT[d] (columns of np entries, the padding zero). */
static void pass_columns(int n, int D, int np, const double *M, const double *nuT, double *out) {
    tic_rows_times(D, D, n, M, D, 1, nuT, (size_t)np, out, (size_t)np, 0);
    for (int c = 0; c < D; ++c)
        for (int i = n; i < np; ++i) out[(size_t)c * np + i] = 0.0;
}

/* The whole per-pair work of one moment-matching call from small per-pair matrices: the factors
 * left/right/right_g built here from nu (n, D), the pair loop above, and the reductions the
 * derivatives need, so that nothing of size n passes through Python (at n = 176 the ~30 numpy calls
 * that built and reduced those arrays cost as much as the pair loop). For pair p (D x D matrices
 * row-major, D-vectors am, bm; nu_i the i-th row of nu):
 *     left_i  = [Lm nu_i, cl + nu_i^T Ql nu_i, 1],   right_j = [Rm nu_j, 1, cr + nu_j^T Qr nu_j],
 *     A_i = am o nu_i,  Bm_j = bm o nu_j,  right_g_j = [b_j Bm_j, b_j]   (a = s, b = s_col)
 * and the outputs (G_ij = a_i Wt_ij exp(z_ij) b_j, u_ij = A_i + Bm_j):
 *     S_p; with grad sumG_p = sum_ij G_ij, sumu_p = sum_ij G_ij u_ij (D),
 *     U2_p = sum_ij G_ij u_ij u_ij^T (D x D).
 * Everything of length n runs over columns (nu transposed), elementwise or with dot3.
 * Returns 0, or -1 when scratch memory could not be allocated. */
#if defined(__GNUC__) && defined(__x86_64__) && !defined(TIC_NO_CLONES)
__attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#endif
int tic_mm_moments(int P, int n, int D, int grad, const double *nu, const double *Lm, const double *Ql,
                   const double *cl, const double *Rm, const double *Qr, const double *cr, const double *am,
                   const double *bm, const double *weights, const double *s, const double *s_col,
                   const int *flags, double *S, double *sumG, double *sumu, double *U2, const double *Lb,
                   const double *Rb, int *series_degree_out, double *row1, double *col1) {
    const int K = D + 2, Dg = grad ? D + 1 : 0, np = n + LANES;
    double *left = malloc(sizeof(double) * (size_t)n * K);
    double *LT = malloc(sizeof(double) * (size_t)np * K);
    double *RT = calloc((size_t)np * K, sizeof(double));
    double *RgT = calloc((size_t)np * (Dg > 0 ? Dg : 1), sizeof(double));
    double *GBT = malloc(sizeof(double) * (size_t)n * (Dg > 0 ? Dg : 1));
    double *colw = malloc(sizeof(double) * (size_t)n);
    double *buf = calloc((size_t)(4 + (Dg > 0 ? Dg + 1 : 0)) * np, sizeof(double));   /* one_pair's, GS */
    double *nuT = calloc((size_t)np * D, sizeof(double));
    double *work = calloc((size_t)np * 4, sizeof(double));
    double *bl = calloc((size_t)np * K, sizeof(double)), *br = calloc((size_t)np * K, sizeof(double));
    if (!left || !LT || !RT || !RgT || !GBT || !colw || !buf || !nuT || !work || !bl || !br) {
        free(left); free(LT); free(RT); free(RgT); free(GBT); free(colw); free(buf); free(nuT); free(work);
        free(bl); free(br);
        return -1;
    }
    for (int i = 0; i < n; ++i)
        for (int d = 0; d < D; ++d) nuT[(size_t)d * np + i] = nu[(size_t)i * D + d];
    double pc[SHORT_MAX_DEGREE + 1];                 /* 1/k!, the short expm1 polynomial's coefficients */
    pc[0] = 1.0;
    for (int k = 1; k <= SHORT_MAX_DEGREE; ++k) pc[k] = pc[k - 1] / k;
    double *tmp = work, *quad = work + np, *rowv = work + 2 * np, *colv = work + 3 * np;
    size_t w_next = 0;
    for (int p = 0; p < P; ++p) {
        const size_t pd = (size_t)p * D * D;
        const double *lm = Lm + pd, *ql = Ql + pd, *rm = Rm + pd, *qr = Qr + pd;
        const double *ap = am + (size_t)p * D, *bp = bm + (size_t)p * D;
        const double *a = s + (size_t)p * n, *b = s_col + (size_t)p * n;
        /* columns of left and right: LT[c] = sum_d Lm[c,d] nuT[d], the quadratic forms as
         * sum_c nuT[c] o (sum_d Q[c,d] nuT[d]) */
        const int f = flags[p];
        const int weighted = !((f >> 3) & 1);
        const int symmetric = (f >> 1) & 1;
        /* an exp pair without weights may take the series form (series_pair above) unless the caller
         * asked for the entry-by-entry pass (flag bit 4); its pass factors Lm nu, Rm nu are then only
         * formed if the series is not chosen (the same numbers, later) */
        const int direct = (f >> 4) & 1;
        const int ratio = f & 1;
        const int series_candidate = !weighted && !symmetric && !direct;
        for (int side = 0; side < 2; ++side) {
            const double *M = side ? rm : lm, *Q = side ? qr : ql;
            double *out = side ? RT : LT;
            for (int i = 0; i < n; ++i) quad[i] = 0.0;
            for (int c = 0; c < D; ++c) {
                for (int i = 0; i < n; ++i) tmp[i] = 0.0;
                for (int d = 0; d < D; ++d) {
                    const double q = Q[c * D + d];
                    const double *x = nuT + (size_t)d * np;
                    for (int i = 0; i < n; ++i) tmp[i] += q * x[i];
                }
                const double *x = nuT + (size_t)c * np;
                for (int i = 0; i < n; ++i) quad[i] += x[i] * tmp[i];
            }
            if (!series_candidate) pass_columns(n, D, np, M, nuT, out);
            double *c1 = out + (size_t)D * np, *c2 = out + (size_t)(D + 1) * np;
            const double cst = side ? cr[p] : cl[p];
            for (int i = 0; i < n; ++i) {
                if (side) { c1[i] = 1.0; c2[i] = cst + quad[i]; }
                else { c1[i] = cst + quad[i]; c2[i] = 1.0; }
            }
        }
        if (Dg) {
            for (int c = 0; c < D; ++c) {
                const double *x = nuT + (size_t)c * np;
                double *g = RgT + (size_t)c * np;
                for (int i = 0; i < n; ++i) g[i] = b[i] * bp[c] * x[i];
            }
            for (int i = 0; i < n; ++i) RgT[(size_t)D * np + i] = b[i];
        }
        const double *Wp = weighted ? weights + w_next * n * n : NULL;
        w_next += (size_t)weighted;
        const int want_col = grad && !symmetric;
        /* the ratio pairs' row and column sums of a_i Wt_ij expm1(z_ij) b_j (row1, col1: P x n, with grad) */
        double *r1 = (grad && ratio && row1) ? row1 + (size_t)p * n : NULL;
        double *c1 = (grad && ratio && col1) ? col1 + (size_t)p * n : NULL;
        int sp = -1, spg = -1;
        if (series_candidate) {
            /* the series' cross factors l = Lb nu, r = Rb nu (rows 0..D-1 of bl, br; rows D, D+1 the pair's
             * own row and column terms, as in LT and RT) */
            pass_columns(n, D, np, Lb + pd, nuT, bl);
            pass_columns(n, D, np, Rb + pd, nuT, br);
            memcpy(bl + (size_t)D * np, LT + (size_t)D * np, sizeof(double) * (size_t)np);
            memcpy(br + (size_t)(D + 1) * np, RT + (size_t)(D + 1) * np, sizeof(double) * (size_t)np);
            sp = series_choice(n, D, Dg, ratio, bl, br, np, &spg);
        }
        int poly = 0;
        if (sp < 0) {
            if (series_candidate) {                   /* the pass after all: its factors now */
                pass_columns(n, D, np, lm, nuT, LT);
                pass_columns(n, D, np, rm, nuT, RT);
            }
            for (int i = 0; i < n; ++i)
                for (int c = 0; c < K; ++c) left[(size_t)i * K + c] = LT[(size_t)c * np + i];
            poly = (ratio && !direct) ? short_series_degree(cross_bound(n, K, LT, RT, np)) : 0;
        }
        if (sp >= 0) {
            const int M = series_terms(D, sp);
            double *scratch = malloc(sizeof(double) * series_scratch(n, M, Dg));
            int *mono = malloc(sizeof(int) * 4 * (size_t)M);
            if (!scratch || !mono) {
                free(scratch); free(mono);
                free(left); free(LT); free(RT); free(RgT); free(GBT); free(colw); free(buf); free(nuT); free(work);
                free(bl); free(br);
                return -1;
            }
            series_pair(n, D, Dg, sp, spg, ratio, bl, br, a, b, RgT, S + p, GBT, colw, r1, c1, scratch, mono);
            free(scratch); free(mono);
            if (series_degree_out) series_degree_out[p] = sp;
        } else {
        if (series_degree_out) series_degree_out[p] = poly ? -1 - poly : -1;
#define MOM_PAIR(KK, RR, DG, WW) one_pair(n, KK, DG, RR, symmetric, want_col, WW, poly, pc, left, RT, Wp, a, b, RgT, \
                                          S + p, GBT, colw, DG ? r1 : NULL, DG ? c1 : NULL, buf)
#define MOM_W(KK, RR, WW) (Dg == 0 ? MOM_PAIR(KK, RR, 0, WW) : MOM_PAIR(KK, RR, KK - 1, WW))
/* J's ratio pairs with weights (the diagonal pairs) are the pass's bulk: their short expm1 degree is made a
 * compile-time constant too (the Horner loop unrolled, no per-block branch on it) */
#define MOM_JP(KK, PP) (Dg == 0 ? one_pair(n, KK, 0, 1, symmetric, 0, 1, PP, pc, left, RT, Wp, a, b, RgT, S + p, GBT, \
                                           colw, NULL, NULL, buf) \
                                  : one_pair(n, KK, KK - 1, 1, symmetric, want_col, 1, PP, pc, left, RT, Wp, a, b, RgT, \
                                             S + p, GBT, colw, r1, c1, buf))
#define MOM_J(KK) do { switch (poly) { \
            case 1: MOM_JP(KK, 1); break; case 2: MOM_JP(KK, 2); break; case 3: MOM_JP(KK, 3); break; \
            case 4: MOM_JP(KK, 4); break; case 5: MOM_JP(KK, 5); break; case 6: MOM_JP(KK, 6); break; \
            case 7: MOM_JP(KK, 7); break; case 8: MOM_JP(KK, 8); break; default: MOM_JP(KK, 0); break; } \
        } while (0)
/* poly is 0..SHORT_MAX_DEGREE (short_series_degree); MOM_J's default case is the full exp routine */
#define MOM(KK) do { \
            if (weighted && (f & 1)) MOM_J(KK); \
            else if (weighted) MOM_W(KK, 0, 1); \
            else if (f & 1) MOM_W(KK, 1, 0); \
            else MOM_W(KK, 0, 0); \
        } while (0)
        switch (K) {
        case 3: MOM(3); break;
        case 4: MOM(4); break;
        case 5: MOM(5); break;
        case 6: MOM(6); break;
        case 7: MOM(7); break;
        case 8: MOM(8); break;
        case 9: MOM(9); break;
        case 10: MOM(10); break;
        default: MOM_PAIR(K, f & 1, Dg, weighted); break;
        }
#undef MOM
#undef MOM_J
#undef MOM_JP
#undef MOM_W
#undef MOM_PAIR
        }
        if (!grad) continue;
        /* row_i = a_i GBT[D][i] (GBT[D][i] = sum_j Wt_ij e_ij b_j); col_j = b_j colw_j, = row_j for a
         * symmetric pair; U2 = A^T diag(row) A + Bm^T diag(col) Bm + X + X^T, X = sum_i a_i A_i GB_i[:D]^T */
        for (int i = 0; i < n; ++i) {
            rowv[i] = a[i] * GBT[(size_t)D * n + i];
            colv[i] = symmetric ? rowv[i] : b[i] * colw[i];
        }
        double *su = sumu + (size_t)p * D, *u2 = U2 + pd;
        {
            double sg = 0.0;
            int i = 0;
            vd acc = {0.0};
            for (; i + LANES <= n; i += LANES) acc += loadv(rowv + i);
            sg = hsum(acc);
            for (; i < n; ++i) sg += rowv[i];
            sumG[p] = sg;
        }
        for (int c = 0; c < D; ++c) {
            const double *x = nuT + (size_t)c * np;
            su[c] = ap[c] * dot3(rowv, x, NULL, n) + bp[c] * dot3(colv, x, NULL, n);
            for (int e = c; e < D; ++e) {
                const double *y = nuT + (size_t)e * np;
                const double r2 = dot3(rowv, x, y, n), c2 = symmetric ? r2 : dot3(colv, x, y, n);
                u2[c * D + e] = ap[c] * ap[e] * r2 + bp[c] * bp[e] * c2;
            }
        }
        for (int c = 0; c < D; ++c)
            for (int e = 0; e < c; ++e) u2[c * D + e] = u2[e * D + c];
        for (int c = 0; c < D; ++c) {
            const double *x = nuT + (size_t)c * np;
            for (int e = 0; e < D; ++e) {
                const double X = ap[c] * dot3(a, x, GBT + (size_t)e * n, n);
                u2[c * D + e] += X;
                u2[e * D + c] += X;
            }
        }
    }
    free(left); free(LT); free(RT); free(RgT); free(GBT); free(colw); free(buf); free(nuT); free(work);
    free(bl); free(br);
    return 0;
}
