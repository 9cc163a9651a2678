"""The compiled kernel's choice of form per off-diagonal output pair (issue 25): its error estimate against the
bounded form's measured error.

Standalone: python bench/off_pair_estimate.py [--steps K]
native/mm_step.c keeps an off-diagonal pair in the bounded form (S_ab = sum_ij beta_a,i Q_ij beta_b,j - M_a M_b,
the faster one) where its rounding-error estimate
    u (|s_a|_2 T_b + T_a |s_b|_2),  s_ai = |beta_a,i| E[k_a(x, x_i)^2]^1/2,  T_a = sum_i s_ai,
is below 1e-6 of max_c S_cc (and the same times the derivative factor for dS/dmu, against max_c |dS_cc/dmu|), and
takes the ratio form (no cancellation) elsewhere (off_pair_bounded). This script recomputes that estimate here in
numpy, from the GP summary and the input alone (no code shared with the kernel), and sets it beside the bounded
form's actual error, native_kernel.set_off_pair_form("bounded"), per pair:
  - on the library's workload (tic_pilco.benchmarks.workload, n = 440, D = 7, E = 4) at S0 = 0.01 I, 1 I and 100 I,
    every K-th of the 40 steps' inputs (from the numpy path), against the numpy path (every pair in the ratio form;
    the two ratio-form codes agree to 7e-10 there: the reference at this size is out of reach in mpmath);
  - on test_mp_reference.py's cases (n = 30, D = 3, E = 2) against the 60-digit reference.
Errors normwise relative (max over the array's entries of |x - ref|, over max |ref|), the estimate relative to the
same scale as the kernel uses (the diagonal entries' largest). An estimate is honest where error / estimate <= 1.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from tic_pilco import gp as gp_module
from tic_pilco import moment_matching, native_kernel
from tic_pilco.benchmarks.workload import M0, workload_cost, workload_policy
from tic_pilco.propagation import predict_trajectory

HERE = Path(__file__).resolve().parent
TEST_DIR = HERE.parent / "src" / "tic_pilco" / "test"
U = 2.0**-53
TOLERANCE = 1e-6          # mm_step.c OFF_PAIR_TOLERANCE


def _module(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def estimates(gp, mu, Sigma):
    """Per off-diagonal pair (a, b): the S estimate and the dS/dmu estimate (absolute), and the two scales'
    denominators are left to the caller. The formulas of mm_step.c off_pair_bounded, written out again."""
    X, beta, ell, sf2 = gp.support, gp.beta, gp.lengthscales, gp.signal_var
    n, D = X.shape
    nu = X - mu
    T, T2, Tn, Tw = [], [], [], []
    for a in range(beta.shape[0]):
        quad = np.einsum("id,de,ie->i", nu, np.linalg.inv(np.diag(ell[a]**2) / 2 + Sigma), nu)
        det = np.linalg.det(np.eye(D) + 2 * Sigma / ell[a][None, :]**2)
        s = np.abs(beta[a]) * sf2[a] * det**-0.25 * np.exp(-0.25 * quad)
        w = np.linalg.solve(np.diag(ell[a]**2) + Sigma, nu.T).T
        T.append(s.sum())
        T2.append(np.sqrt(np.sum(s * s)))
        Tn.append(np.sum(s * np.abs(nu).max(1)))
        Tw.append(np.sum(s * np.abs(w).max(1)))
    out = {}
    E = beta.shape[0]
    for a in range(E):
        for b in range(a + 1, E):
            p_inv = 1 / (1 / ell[a]**2 + 1 / ell[b]**2)
            b_inf = np.abs(np.linalg.inv(Sigma + np.diag(p_inv))).sum(1).max()
            est = U * (T2[a] * T[b] + T[a] * T2[b])
            omega = b_inf * (Tn[a] / T[a] + Tn[b] / T[b]) + Tw[a] / T[a] + Tw[b] / T[b]
            out[a, b] = (est, est * omega)
    return out


def pair_rows(gp, mu, Sigma, ref_S, ref_dS):
    """(error S, estimate S, error dS/dmu, estimate dS/dmu) per off-diagonal pair, normwise relative."""
    native_kernel.set_off_pair_form("bounded")
    try:
        got = moment_matching.gaussian_moments(gp, mu, Sigma, grad=True, backend="compiled")
    finally:
        native_kernel.set_off_pair_form(None)
    E = ref_S.shape[0]
    scale_S = np.max(np.diag(ref_S))
    scale_dS = np.max(np.abs(ref_dS[np.arange(E), np.arange(E)]))
    rows = []
    for (a, b), (est, est_d) in estimates(gp, mu, Sigma).items():
        rows.append((abs(got.S[a, b] - ref_S[a, b]) / np.max(np.abs(ref_S)), est / scale_S,
                     np.max(np.abs(got.dS_dm[a, b] - ref_dS[a, b])) / np.max(np.abs(ref_dS)), est_d / scale_dS))
    return np.array(rows)


def summary(name, rows):
    kept = np.mean((rows[:, 1] <= TOLERANCE) & (rows[:, 3] <= TOLERANCE))
    print(f"| {name} | {rows[:, 0].max():.2g} | {rows[:, 1].min():.2g} .. {rows[:, 1].max():.2g} | "
          f"{np.max(rows[:, 0] / rows[:, 1]):.2g} | {rows[:, 2].max():.2g} | {rows[:, 3].min():.2g} .. "
          f"{rows[:, 3].max():.2g} | {np.max(rows[:, 2] / rows[:, 3]):.2g} | {kept:.0%} |")


def main():
    import argparse
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3, help="every K-th step of the workload's 40 (default 3)")
    args = parser.parse_args()
    if not native_kernel.available():
        raise SystemExit(f"the compiled kernel {native_kernel.library_path()} is not built: run scripts/setup.sh")
    bench_pilco = _module(HERE / "bench_pilco.py", "bench_pilco")
    print("bounded form's error (set_off_pair_form('bounded')) and the kernel's estimate, per off-diagonal pair; "
          "'kept': the share of pairs whose both estimates are below 1e-6 (the bounded form is chosen there)")
    print("| inputs | S error max | S estimate | S error / estimate max | dS/dm error max | dS/dm estimate | "
          "dS/dm error / estimate max | kept |")
    print("|---|---|---|---|---|---|---|---|")
    model = bench_pilco.workload_model(440)
    policy, cost = workload_policy(), workload_cost()
    for c in (0.01, 1.0, 100.0):
        seen = []
        original = gp_module.gaussian_moments

        def record(gp, mu, Sigma, grad=True, backend=None, seen=seen, original=original):
            seen.append((gp, mu.copy(), Sigma.copy()))
            return original(gp, mu, Sigma, grad=grad, backend=backend)

        gp_module.gaussian_moments = record
        native_kernel.set_backend("numpy")
        try:
            predict_trajectory(policy, model, cost, M0, c * np.eye(4), 40, grad=False)
        finally:
            gp_module.gaussian_moments = original
            native_kernel.set_backend(None)
        rows = []
        for gp, mu, Sigma in seen[::args.steps]:
            ref = moment_matching.gaussian_moments(gp, mu, Sigma, grad=True, backend="numpy")
            rows.append(pair_rows(gp, mu, Sigma, ref.S, ref.dS_dm))
        summary(f"workload, S0 = {c:g} I, {len(rows)} steps x 6 pairs (against numpy)", np.vstack(rows))
    sys.path.insert(0, str(TEST_DIR))
    cases = _module(TEST_DIR / "test_mp_reference.py", "test_mp_reference")
    for name in cases.CASES:
        rows = []
        for spread in cases.SPREADS:
            gp, _, mu, shape = cases._setup(name)
            ref = cases._reference(name, spread)
            rows.append(pair_rows(gp, mu, spread**2 * shape, np.array(ref["S"], dtype=float),
                                  np.array(ref["dS_dm"], dtype=float)))
        summary(f"test_mp_reference {name}, spreads {', '.join(map(str, cases.SPREADS))} (against 60 digits)",
                np.vstack(rows))


if __name__ == "__main__":
    main()
