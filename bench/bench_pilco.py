"""Benchmark of tic_pilco's prediction: J and J + dJ/dtheta against data size and horizon, a hand update.

Standalone: python bench/bench_pilco.py [--repeats N] [--quick] [--profile] [--backend numpy|compiled|direct|both|all]
    [--sections 12345] [--steps]
1. The issue-12 workload (tic_pilco.benchmarks.workload): n = 440 transitions, 4 states + 3 actions
   (D = 7), 4 output GPs, horizon 40, linear policy with gSat, saturating cost on the yaw, m0 = 0,
   S0 = 0.01 I; the GP built from fixed hyperparameters (no fit). Goals (issue 12): J <= 0.05 s,
   J + dJ <= 0.15 s on one core.
2. J and J + dJ at n in {110, 220, 440, 880} x H in {10, 20, 40}, and the exponents of a
   least-squares fit t ~ n^a (at each H) and t ~ H^b (at each n).
3. One policy update at the hand's size, as tic_bringup.learning.TicLearner makes it: 11 rollouts x
   16 steps of the toy hand (N = 176), TIC cost, linear policy, GPDynamicsModel(n_restarts=1), at
   most 40 L-BFGS-B iterations (LearnerSettings' defaults). Goal (issue 12): <= 2 s median.
4. Peak memory (tracemalloc) of one J + dJ at n = 880, H = 40, and of building that GP.
5. Accuracy of the compiled kernel on the workload: J, dJ/dtheta and the predicted trajectory against
   the numpy path, beside numpy's own round-off (the same GP with its support points permuted).
6. (only when asked: --sections 6) The spread suite (issue 25): the workload with S0 = c I, c from 0.01
   (the library's, near-deterministic) to 100, compiled: the largest predicted input std_d / l_ad
   (any output a, dimension d, step), J and J + dJ with the off-diagonal pairs' form chosen per pair and with
   every one in the ratio form (alternating calls), how many off-diagonal pair-steps took the ratio / bounded
   form, how many diagonal ones' dS/dmu took ratio_dmu, and how many took the series / short expm1 or the full
   pass.
--steps times one moment-matching call alone at the workload's step-20 input (its input from the
numpy path; numpy and compiled, the latter one C call (native/mm_step.c)) and the whole compiled step
(policy, joint Gaussian, that call, chain rule; native_kernel.CompiledStep): minima of 40 calls, wall ms.
Times are process CPU seconds (time.process_time, one BLAS thread), medians over repeats; the
machine is shared, so quote medians and the load printed at the start.
"""
# ruff: noqa: E402  (the BLAS thread settings below must precede the numpy import)

from __future__ import annotations

import os

# Small matrices (7 x 7 covariances, N <= a few hundred): OpenBLAS threads only contend on this
# 2-core machine. Must be set before numpy is imported; an explicit setting in the environment wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import cProfile
import io
import pstats
import statistics
import time
import tracemalloc

import numpy as np

from tic_pilco import gp as gp_module
from tic_pilco import moment_matching, native_kernel, propagation
from tic_pilco.benchmarks.toy_hand import ToyHand, hand_initial_state
from tic_pilco.benchmarks.workload import LOG_HYP, M0, S0, workload_cost, workload_data, workload_policy
from tic_pilco.costs import tic_cost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import LinearPolicy, RandomActionPolicy
from tic_pilco.propagation import predict_trajectory

SIZES = (110, 220, 440, 880)
HORIZONS = (10, 20, 40)


def workload_model(n: int) -> GPDynamicsModel:
    X, Y = workload_data(n_rollouts=int(np.ceil(n / 40)))
    return GPDynamicsModel.from_hyperparameters(X[:n], Y[:n], LOG_HYP, prior_mean="zero")


def use(b: str | None) -> None:
    """Select a configuration: numpy, compiled, or direct (the compiled kernel without its series forms:
    every pair by the entry-by-entry pass with the full exp routine, as before the series; issue 12)."""
    native_kernel.set_backend(None if b is None else ("compiled" if b == "direct" else b))
    native_kernel.set_series(None if b is None else b != "direct")


def side_by_side(backends, fns, repeats: int) -> dict:
    """Median CPU seconds of every (backend, name), the backends' calls alternating (same load)."""
    times = {}
    for b in backends:                                            # warm-up of each
        use(b)
        for fn in fns.values():
            fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            for b in backends:
                use(b)
                t0 = time.process_time()
                fn()
                times.setdefault((b, name), []).append(time.process_time() - t0)
    use(None)
    return {k: statistics.median(v) for k, v in times.items()}


def cpu_median(fn, repeats: int) -> float:
    fn()                                                          # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def predict(model, policy, cost, horizon: int, grad: bool):
    return lambda: predict_trajectory(policy, model, cost, M0, S0, horizon, grad=grad)


def step_input(model, policy, cost, step: int = 20):
    """The GP's input (mu, Sigma) at one step of the workload's trajectory (numpy path)."""
    seen = []
    original = gp_module.gaussian_moments

    def record(summary, mu, Sigma, grad=True, backend=None):
        seen.append((mu.copy(), Sigma.copy()))
        return original(summary, mu, Sigma, grad=grad, backend=backend)

    gp_module.gaussian_moments = record
    native_kernel.set_backend("numpy")
    try:
        predict_trajectory(policy, model, cost, M0, S0, step + 1, grad=False)
    finally:
        gp_module.gaussian_moments = original
        native_kernel.set_backend(None)
    return seen[step]


def min_ms(fn, calls: int = 40) -> float:
    best = float("inf")
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def series_degrees(model, policy, cost, s0=None, quiet: bool = False, grad: bool = False):
    """Which form each output pair took at each of the 40 steps of one J (native_kernel.gaussian_moments'
    degrees_out and flags_out): counts of the off-diagonal pairs' series degree (-1: the entry-by-entry pass)
    and of the ratio pairs' short expm1 degree (0: the full exp routine). Taken on the step-by-step path
    (propagate_step, each moment-matching call one C call), whose inputs are the C trajectory's up to round-off.
    s0: the initial state covariance (default the workload's S0). Returns (off, ratio, spread, off_ratio): the
    two counts, the largest ratio predicted input std_d / lengthscale_ad (over outputs a, dimensions d, steps)
    and (off-diagonal pair-steps in the ratio form (mm_step.c off_pair_bounded; the rest the bounded form),
    diagonal pair-steps whose dS/dmu took ratio_dmu (diag_pair_bounded; 0 without grad)). grad: which call's
    choice is counted (J + dJ's also bounds dS/dmu's cancellation, so it may take the ratio form where J's does
    not)."""
    original = native_kernel.gaussian_moments
    off, ratio = {}, {}
    spread = [0.0]
    off_ratio = [0, 0]

    def record(gp, mu, Sigma, grad, **k):
        spread[0] = max(spread[0], float(np.max(np.sqrt(np.diag(Sigma))[None, :] / gp.lengthscales)))
        P = gp.beta.shape[0] * (gp.beta.shape[0] + 1) // 2
        deg, flags = np.zeros(P, dtype=np.intc), np.zeros(P, dtype=np.intc)
        out = original(gp, mu, Sigma, grad, degrees_out=deg, flags_out=flags)
        for p, flag in enumerate(flags):
            if flag & native_kernel.UNWEIGHTED:
                off[int(deg[p])] = off.get(int(deg[p]), 0) + 1
                off_ratio[0] += bool(flag & native_kernel.RATIO)
            else:
                off_ratio[1] += bool(flag & native_kernel.RATIO_DMU)
            if not flag & native_kernel.UNWEIGHTED and flag & native_kernel.RATIO:
                short = -1 - int(deg[p])
                ratio[short] = ratio.get(short, 0) + 1
        return out

    use("compiled")
    native_kernel.gaussian_moments = record
    compiled_step = propagation._compiled_step
    propagation._compiled_step = lambda *a: None        # the step by step path, whose calls can be watched
    try:
        predict_trajectory(policy, model, cost, M0, S0 if s0 is None else s0, 40, grad=grad)
    finally:
        native_kernel.gaussian_moments = original
        propagation._compiled_step = compiled_step
        use(None)
    if not quiet:
        print("  off-diagonal pairs, series degree (-1: pass) x count over 40 steps:",
              ", ".join(f"{d}: {c}" for d, c in sorted(off.items())))
        print("  ratio pairs, short expm1 degree (0: full exp routine) x count:",
              ", ".join(f"{d}: {c}" for d, c in sorted(ratio.items())))
        print(f"  off-diagonal pairs in the ratio form: {off_ratio[0]} of {sum(off.values())}"
              + (f"; diagonal pairs' dS/dmu by ratio_dmu: {off_ratio[1]}" if grad else ""))
    return off, ratio, spread[0], off_ratio


# issue 25: the workload's initial covariance S0 = c I for these c, from the library's near-deterministic
# 0.01 to predictions whose spread reaches and passes the lengthscales
SPREAD_SUITE = (0.01, 0.1, 1.0, 10.0, 100.0)


def spread_suite(model, policy, cost, repeats: int) -> None:
    """J and J + dJ (compiled) and the share of pair-steps per form, per initial covariance of SPREAD_SUITE: the
    off-diagonal pairs' ratio / bounded form (in J's calls and in J + dJ's), their series / pass, the diagonal
    pairs' short expm1 / full exp. J and J + dJ with the form chosen per pair (the default) and with every
    off-diagonal pair in the ratio form (native_kernel.set_off_pair_form("ratio"), branch i25kernel's kernel),
    the two calls alternating (same load), medians of CPU seconds."""
    print("| S0 | max std_d / l_ad | J [s] chosen / all ratio | J + dJ [s] chosen / all ratio | off-diagonal "
          "pair-steps, ratio / bounded form: J, J + dJ | diagonal pair-steps' dS/dmu, ratio / bounded | "
          "off-diagonal: series / pass | diagonal: short expm1 / full exp |")
    print("|---|---|---|---|---|---|---|---|")
    for c in SPREAD_SUITE:
        s0 = c * np.eye(4)
        off, ratio, spread, (off_ratio, _) = series_degrees(model, policy, cost, s0, quiet=True)
        off_ratio_grad, diag_dmu = series_degrees(model, policy, cost, s0, quiet=True, grad=True)[3]
        use("compiled")
        t = {}
        for g in (False, True):
            def run(g=g, s0=s0):
                return predict_trajectory(policy, model, cost, M0, s0, 40, grad=g)

            for form in (None, "ratio"):                              # warm-up of each
                native_kernel.set_off_pair_form(form)
                run()
            for _ in range(repeats):
                for form in (None, "ratio"):
                    native_kernel.set_off_pair_form(form)
                    t0 = time.process_time()
                    run()
                    t.setdefault((g, form), []).append(time.process_time() - t0)
            native_kernel.set_off_pair_form(None)
        t = {k: statistics.median(v) for k, v in t.items()}
        n_off, n_ratio = sum(off.values()), sum(ratio.values())
        print(f"| {c:g} I | {spread:.3g} | {t[False, None]:.3f} / {t[False, 'ratio']:.3f} | {t[True, None]:.3f} / "
              f"{t[True, 'ratio']:.3f} | {off_ratio} / {n_off - off_ratio}, {off_ratio_grad} / "
              f"{n_off - off_ratio_grad} | {diag_dmu} / {n_ratio - diag_dmu} | "
              f"{n_off - off.get(-1, 0)} / {off.get(-1, 0)} of {n_off} | "
              f"{n_ratio - ratio.get(0, 0)} / {ratio.get(0, 0)} of {n_ratio} |")


def step_times(model, policy, cost, backends):
    """One moment-matching call alone at the step-20 input: minima over 40 calls, wall ms."""
    mu, Sigma = step_input(model, policy, cost)
    summary = model._summary
    use("numpy")
    traj = predict_trajectory(policy, model, cost, M0, S0, 20, grad=False)
    state = (traj.means[20], traj.covs[20])
    for grad in (False, True):
        def call(b, grad=grad):
            use(b)
            return moment_matching.gaussian_moments(summary, mu, Sigma, grad)

        row = [f"{b} {min_ms(lambda b=b: call(b)):.3f} ms" for b in backends]
        if "compiled" in backends:
            # the whole predicted step in C (native_kernel.CompiledStep: policy, joint, this call, chain rule)
            use("compiled")
            step = native_kernel.CompiledStep(policy, model)
            m, s = state
            P = policy.n_params
            sens = (np.zeros((m.size, P)), np.zeros((m.size, m.size, P))) if grad else ()
            ms = min_ms(lambda step=step, m=m, s=s, sens=sens: step(m, s, *sens))
            row.append(f"compiled whole step (policy, GP, chain rule) {ms:.3f} ms")
        use(None)
        print(f"  one step, {'J + dJ' if grad else 'J     '}: " + ", ".join(row))


def accuracy(policy, cost):
    """Section 5: the compiled path against numpy on the workload, beside numpy's own round-off."""
    X, Y = workload_data(n_rollouts=11)
    X, Y = X[:440], Y[:440]
    perm = np.random.default_rng(1).permutation(440)
    runs = {}
    for name, (Xs, Ys, backend) in {"numpy": (X, Y, "numpy"), "numpy, points permuted": (X[perm], Y[perm], "numpy"),
                                    "compiled": (X, Y, "compiled")}.items():
        native_kernel.set_backend(backend)
        model = GPDynamicsModel.from_hyperparameters(Xs, Ys, LOG_HYP, prior_mean="zero")
        runs[name] = predict_trajectory(policy, model, cost, M0, S0, 40, grad=True)
    native_kernel.set_backend(None)
    ref = runs["numpy"]

    def rel(a, b):
        a, b = np.asarray(a), np.asarray(b)
        return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(a))), 1e-300))

    for name in ("numpy, points permuted", "compiled"):
        r = runs[name]
        print(f"  {name:24s} J {rel(ref.J, r.J):.1e}  dJ/dtheta {rel(ref.grad, r.grad):.1e}  "
              f"means {rel(ref.means, r.means):.1e}  covariances {rel(ref.covs, r.covs):.1e}  (max-norm relative)")


def fitted_exponent(xs, ts) -> float:
    return float(np.polyfit(np.log(xs), np.log(ts), 1)[0])


def hand_update(seed: int, n_rollouts: int = 11, horizon: int = 16, max_iter: int = 40):
    """One update as TicLearner makes it (LearnerSettings' defaults) on toy-hand data."""
    rng = np.random.default_rng(seed)
    hand = ToyHand()
    m0, s0 = hand_initial_state()
    policy = LinearPolicy(4, 3, 0.3, 0.9, state_offset=0.0, state_scale=[1.0, 5.0, 5.0, 5.0]).randomize(rng)
    learner = PilcoLearner(policy, tic_cost(), lambda: GPDynamicsModel(n_restarts=1, random_state=0), horizon,
                           m0, s0, max_policy_iter=max_iter)
    for k in range(n_rollouts):
        actions = RandomActionPolicy(4, 3, 0.45, 0.75, seed=seed * 100 + k)   # the middle half, as TicLearner
        xs, us = hand.rollout(actions, rng.multivariate_normal(m0, s0), horizon, rng)
        learner.add_rollout(xs, us)
    t0 = time.process_time()
    report = learner.update()
    return time.process_time() - t0, report, learner


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per configuration (default 5)")
    parser.add_argument("--quick", action="store_true", help="2 repeats, n <= 440, 2 hand updates (a smoke run)")
    parser.add_argument("--profile", action="store_true", help="print a cProfile of one J + dJ on the workload")
    parser.add_argument("--backend", choices=("numpy", "compiled", "direct", "both", "all"), default="both",
                        help="moment matching's n x n work: the numpy path, the compiled kernel "
                             "(native/mm_pairs.c, built by scripts/setup.sh), direct (that kernel without its "
                             "series forms), both (numpy and compiled) or all three side by side in section 1 "
                             "(alternating calls; the later sections then use the last). Default both")
    parser.add_argument("--sections", default="12345", help="which sections to run, e.g. 13 (default 12345)")
    parser.add_argument("--steps", action="store_true", help="section 1: also time one moment-matching call alone")
    args = parser.parse_args()
    repeats = 2 if args.quick else args.repeats
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores); BLAS threads {os.environ['OPENBLAS_NUM_THREADS']}; "
          "process CPU seconds, medians")

    backends = {"both": ["numpy", "compiled"], "all": ["numpy", "direct", "compiled"]}.get(args.backend, [args.backend])
    if ("compiled" in backends or "direct" in backends) and not native_kernel.available():
        raise SystemExit(f"the compiled kernel {native_kernel.library_path()} is not built: run scripts/setup.sh "
                         "(needs gcc), or pass --backend numpy")
    policy, cost = workload_policy(), workload_cost()
    model = workload_model(440)
    if "1" in args.sections:
        print("\n== 1. the issue-12 workload: n = 440, D = 7, E = 4, H = 40 ==")
        times = side_by_side(backends, {"J": predict(model, policy, cost, 40, False),
                                        "J + dJ": predict(model, policy, cost, 40, True)}, repeats)
        for what, goal in (("J", 0.05), ("J + dJ", 0.15)):
            row = "  ".join(f"{b} {times[b, what]:6.3f} s" for b in backends)
            best = min(times[b, what] for b in backends)
            ratio = "".join(f"  ({b} / compiled {times[b, what] / times['compiled', what]:.2f}x)"
                            for b in ("numpy", "direct") if b in backends and "compiled" in backends)
            print(f"{what:7s} {row}{ratio}  goal <= {goal} s: {'met' if best <= goal else 'NOT met'}")
    if args.steps:
        print("\n== one moment-matching call at the workload's step-20 input (minimum of 40 calls, wall) ==")
        step_times(model, policy, cost, backends)
        if "compiled" in backends:
            series_degrees(model, policy, cost)
    use(backends[-1])
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        predict(model, policy, cost, 40, True)()
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
        print(out.getvalue())

    if "2" in args.sections:
        print("\n== 2. scaling: J and J + dJ [s] ==")
        sizes = SIZES[:3] if args.quick else SIZES
        table = {}
        for n in sizes:
            m = model if n == 440 else workload_model(n)
            for H in HORIZONS:
                table[n, H] = (cpu_median(predict(m, policy, cost, H, False), repeats),
                               cpu_median(predict(m, policy, cost, H, True), repeats))
        print("    n " + "".join(f"   H={H:<2d} J   J+dJ" for H in HORIZONS))
        for n in sizes:
            print(f"{n:5d} " + "".join(f"  {table[n, H][0]:6.3f} {table[n, H][1]:6.3f}" for H in HORIZONS))
        for k, name in ((0, "J"), (1, "J + dJ")):
            a = [fitted_exponent(sizes, [table[n, H][k] for n in sizes]) for H in HORIZONS]
            b = [fitted_exponent(HORIZONS, [table[n, H][k] for H in HORIZONS]) for n in sizes]
            print(f"{name:7s} exponent in n (H = {', '.join(map(str, HORIZONS))}): "
                  f"{', '.join(f'{v:.2f}' for v in a)};  in H (n = {', '.join(map(str, sizes))}): "
                  f"{', '.join(f'{v:.2f}' for v in b)}")

    if "3" in args.sections:
        print("\n== 3. one policy update at the hand's size (N = 176, H = 16, 40 iterations, TIC cost) ==")
        totals, fits, opts = [], [], []
        for seed in range(2 if args.quick else repeats):
            total, report, _ = hand_update(seed)
            totals.append(total)
            fits.append(report.fit_seconds)
            opts.append(report.optimise_seconds)
            print(f"  seed {seed}: {total:5.2f} s CPU  {report.summary()}")
        med = statistics.median(totals)
        print(f"update median {med:.2f} s CPU (GP fit {statistics.median(fits):.2f} s, optimise "
              f"{statistics.median(opts):.2f} s wall; goal <= 2 s: {'met' if med <= 2 else 'NOT met'})")

    if "4" in args.sections:
        print("\n== 4. peak memory at n = 880 (tracemalloc) ==")
        tracemalloc.start()
        big = workload_model(880)
        held, build_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        predict(big, policy, cost, 40, True)()
        print(f"building the GP: peak {build_peak / 2**20:.1f} MiB, the model holds {held / 2**20:.1f} MiB; one J + dJ "
              f"(H = 40): peak {(tracemalloc.get_traced_memory()[1] - held) / 2**20:.1f} MiB above that")
        tracemalloc.stop()

    if "6" in args.sections and native_kernel.available():
        print("\n== 6. spread suite (issue 25): the workload from S0 = 0.01 I to 100 I, compiled ==")
        spread_suite(model, policy, cost, repeats)

    if "5" in args.sections and native_kernel.available():
        print("\n== 5. the compiled kernel against the numpy path on the workload (n = 440, H = 40) ==")
        accuracy(policy, cost)


if __name__ == "__main__":
    main()
