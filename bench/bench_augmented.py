"""CPU time of one augmented prediction (J, and J + dJ/dtheta) on the cart-pole (issues 25/26), for old/new runs.

Standalone: python bench/bench_augmented.py [--repeats N] [--rbf-cache FILE] [--label NAME]
Rows: the four cart-pole workloads of bench_pilco.py section 7 (tic_pilco.benchmarks.cartpole_workload: n = 440,
D = 6, E = 4, H = 40, linear policy + gSat, loss_cp's cost) and the RBF (congp, 10 centres) evaluation of
cartpole_trials.py --time-evaluation 10 (pilco_settings: FITC GP on 10 random rollouts, n = 400). The RBF row's
model and policy are fitted once and pickled to --rbf-cache (default /tmp/tic_bench_rbf400.pkl), so that runs of
different code (e.g. main against a branch, alternating processes) time the same prediction. Only public API is
used, so the script runs unchanged on older code. Times: process CPU seconds, medians of --repeats calls after one
warm-up, one BLAS thread (set OPENBLAS_NUM_THREADS=1 before starting). Prints one line per row and a JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import time


def _rbf_case(path):
    if os.path.exists(path):
        with open(path, "rb") as f:
            return pickle.load(f)
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import cartpole_trials as ct

    learner, _ = ct._learner_on_random_rollouts(ct.SETTINGS["pilco_settings"], np.random.default_rng(0), range(10))
    case = (learner.policy, learner.model_, learner.cost, learner.augmentation, learner.initial_mean,
            learner.initial_cov, learner.horizon)
    with open(path, "wb") as f:
        pickle.dump(case, f)
    return case


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--rbf-cache", default="/tmp/tic_bench_rbf400.pkl")
    parser.add_argument("--label", default="")
    parser.add_argument("--no-rbf", action="store_true")
    args = parser.parse_args()
    from tic_pilco.benchmarks import cartpole_workload as cw
    from tic_pilco.propagation import predict_trajectory

    cases = []
    for kind, c in cw.ROWS:
        model, policy, cost, aug, m0, s0, H = cw.cartpole_workload(s0_scale=c, kind=kind)
        cases.append((f"cart-pole {kind} linear S0={c:g}I", (policy, model, cost, aug, m0, s0, H)))
    if not args.no_rbf:
        cases.append(("cart-pole RBF(10) FITC n=400", _rbf_case(args.rbf_cache)))
    out = {}
    for name, (policy, model, cost, aug, m0, s0, H) in cases:
        row = {}
        for grad in (False, True):
            predict_trajectory(policy, model, cost, m0, s0, H, grad=grad, augmentation=aug)
            times = []
            for _ in range(args.repeats):
                t0 = time.process_time()
                traj = predict_trajectory(policy, model, cost, m0, s0, H, grad=grad, augmentation=aug)
                times.append(time.process_time() - t0)
            row["J+dJ" if grad else "J"] = statistics.median(times)
            row["value"] = traj.J
        out[name] = row
        print(f"{args.label} {name}: J {row['J']:.4f} s, J + dJ {row['J+dJ']:.4f} s (J = {row['value']:.12g})",
              flush=True)
    print("JSON " + json.dumps({"label": args.label, "rows": out}))


if __name__ == "__main__":
    main()
