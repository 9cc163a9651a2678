"""Cart-pole swing-up over several seeds with pilco-matlab's settings (tic_pilco.benchmarks.cartpole).

Standalone: python bench/cartpole_trials.py [--seeds 0 1 2 ...] [--max-updates 15] [--n-check 10]
            [--settings pilco_settings] [--json out.json] [--plot out.png]
            python bench/cartpole_trials.py --time-evaluation 10 [--settings ...]   (CPU of one J + dJ, by part)
            python bench/cartpole_trials.py --compare-optimisers SEED   (both optimisers, one first update)
            python bench/cartpole_trials.py --time-update 10 [--settings ...]   (one whole update at n = 400)
Each seed: one random rollout, then up to --max-updates policy updates; after each, the learning
rollout and the strict test (--n-check fresh rollouts from x0 ~ N(0, 0.1^2 I) on the true system,
each with the tip within 0.25 m of upright for the whole last second). A seed succeeds at the first
trial whose policy passes all of them; "trials" count rollouts including the random one (PILCO's
"7 trials, 17.5 s" in Deisenroth & Rasmussen, ICML 2011, counts the same way).
The comparison with pilco-matlab under Octave is bench/cartpole_pilco_matlab.py.
Not part of `make bench`: a seed takes several minutes to an hour on this machine.
"""
# ruff: noqa: E402  (the BLAS thread settings below must precede the numpy import)

from __future__ import annotations

import os

# see bench/pendulum_trials.py: small matrices, threads only contend on this 2-core machine
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import statistics
import subprocess
import time

from tic_pilco.benchmarks.cartpole import SETTINGS, CartPoleScenario, TrialOutcome, run_trial


def summarise(results, scenario: CartPoleScenario, within: int = 10) -> dict:
    """Successes within `within` trials, median trials to success, interaction time, median update time."""
    trials = [r.trials_to_success for r in results if r.outcome is TrialOutcome.SUCCESS]
    updates = [s for r in results for s in r.update_seconds]
    cpu = [s for r in results for s in r.update_cpu_seconds]
    at_400 = [s for r in results for s, n in zip(r.update_cpu_seconds, r.n_data, strict=True) if 360 <= n <= 440]
    ok = [t for t in trials if t <= within]
    return {
        "seeds": len(results),
        f"successes_within_{within}_trials": len(ok),
        "successes_within_budget": len(trials),
        "median_trials_to_success": statistics.median(trials) if trials else None,
        "median_interaction_seconds": statistics.median(trials) * scenario.duration if trials else None,
        "median_update_seconds": statistics.median(updates) if updates else None,
        "median_update_cpu_seconds": statistics.median(cpu) if cpu else None,
        "median_update_cpu_seconds_at_n_360_440": statistics.median(at_400) if at_400 else None,
    }


def plot(results, path: str, n_check: int):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for r in results:
        trials = range(1, len(r.rollout_costs) + 1)
        a.plot(trials, r.rollout_costs, marker="o", label=f"seed {r.seed}")
        b.plot(range(2, len(r.passes) + 2), r.passes, marker="o")
    a.set_xlabel("trial (1 = random rollout)")
    a.set_ylabel("real cost of the rollout (sum over 40 steps)")
    a.legend(fontsize=7)
    b.set_xlabel("trial")
    b.set_ylabel(f"strict test: fresh rollouts held upright (of {n_check})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def _learner_on_random_rollouts(settings, rng, seeds):
    """A learner with the row's GP on one random rollout per entry of seeds, its model fitted; (learner, fit CPU s)."""
    from tic_pilco.benchmarks.cartpole import ANGLE_INDEX
    from tic_pilco.gp import GPDynamicsModel
    from tic_pilco.pilco import PilcoLearner
    from tic_pilco.policies import RandomActionPolicy

    scenario = CartPoleScenario()
    policy = scenario.initial_policy(rng)
    learner = PilcoLearner(policy, scenario.cost(), lambda: GPDynamicsModel(
        n_restarts=0, sparse_threshold=settings.sparse_threshold, n_inducing=settings.n_inducing,
        max_iter=settings.gp_max_iter, max_snr=settings.gp_max_snr, fitc_training=settings.gp_fitc_training),
        horizon=scenario.horizon,
        initial_mean=scenario.initial_mean, initial_cov=scenario.initial_cov, angle_indices=[ANGLE_INDEX],
        max_policy_iter=settings.max_policy_iter, policy_optimiser=settings.optimiser,
        max_evaluations_per_line_search=settings.evaluations_per_line_search,
        restart_after_line_search_failure=settings.restart_line_search,   # the row's search, as in run_trial
        policy_restarts=settings.policy_restarts)
    for k in seeds:
        measured, actions, _ = scenario.rollout(RandomActionPolicy(5, 1, -10, 10, seed=k), rng)
        learner.add_rollout(measured, actions)
    c0 = time.process_time()
    learner.fit_model()
    return learner, time.process_time() - c0


def compare_optimisers(seed: int, max_iter: int = 150):
    """Both policy optimisers from the same start on the same first update of a seed (run_trial's random
    rollout and initial policy, pilco_settings' GP): J before and after, evaluations, CPU."""
    import numpy as np

    from tic_pilco.optimize import PolicyOptimiser, optimize_policy

    for optimiser in PolicyOptimiser:
        learner, _ = _learner_on_random_rollouts(SETTINGS["pilco_settings"], np.random.default_rng(seed),
                                                 [seed + 10_000])
        c0 = time.process_time()
        r = optimize_policy(_objective(learner), learner.policy.get_theta(), max_iter=max_iter, method=optimiser)
        print(f"seed {seed}, {optimiser.value}: J {r.J_initial:.2f} -> {r.J:.2f}, {r.n_iterations} iterations, "
              f"{r.n_evaluations} evaluations, {r.status.value}, {time.process_time() - c0:.1f} s CPU", flush=True)


def _objective(learner):
    from tic_pilco.propagation import PolicyObjective

    return PolicyObjective(learner.policy, learner.model_, learner.cost, learner.initial_mean, learner.initial_cov,
                           learner.horizon, augmentation=learner.augmentation)


def time_evaluation(n_rollouts: int, settings, repeats: int = 3):
    """CPU seconds of one J + dJ at n = 40 x n_rollouts (random rollouts' data, the row's GP), one core."""
    import numpy as np

    learner, fit = _learner_on_random_rollouts(settings, np.random.default_rng(0), range(n_rollouts))
    model, policy = learner.model_, learner.policy
    objective = _objective(learner)
    theta = policy.get_theta()
    objective(theta)                              # first call: set-up outside the timing
    parts = _time_parts()                         # CPU of the step's parts, from here on
    times = []
    for i in range(repeats):
        c0 = time.process_time()
        objective(theta + 1e-3 * i)
        times.append(time.process_time() - c0)
    print(f"n = {learner.training_data()[0].shape[0]} ({model.kind_.value} GP): fit {fit:.2f} s CPU; "
          f"J + dJ {statistics.median(times):.3f} s CPU per evaluation (median of {repeats}: "
          f"{', '.join(f'{t:.3f}' for t in times)})")
    mean = sum(times) / repeats
    for name, seconds in parts.items():
        print(f"  {name}: {1000 * seconds / repeats:.0f} ms per evaluation ({100 * seconds / repeats / mean:.0f} %)")
    rest = "the rest (the joint's bookkeeping and the chain rule in propagation.py)"
    if not parts:                                 # the compiled augmented step: all of it in one C call
        rest = "the compiled augmented step (native_kernel.AugmentedStep: GP, policy, trig, cost, chain rule in C)"
    print(f"  {rest}: {1000 * (mean - sum(parts.values()) / repeats):.0f} ms")


def time_update(n_rollouts: int, settings):
    """One whole policy update at n = 40 x n_rollouts (random rollouts' data), as run_trial makes it, on one core.

    Its parts in CPU seconds: the GP fit from nothing (the first fit at this size), the refit warm-started from
    it (what a learning run does after each rollout), and the policy search (max_policy_iter line searches or
    iterations). Then what one evaluation costs: J + dJ (the search's CPU over its evaluations) and J alone
    (a prediction without derivatives), and the floor the evaluations set: evaluations x J alone, the time the
    search would take if the derivatives were free. System CPU (page faults of the allocator) is shown apart."""
    import resource

    import numpy as np

    def cpu():
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return usage.ru_utime, usage.ru_stime

    c0 = cpu()
    learner, _ = _learner_on_random_rollouts(settings, np.random.default_rng(0), range(n_rollouts))
    c1 = cpu()
    learner.model_.warm_start = True                 # run_trial's model: refitted from its previous fit
    learner.fit_model()
    c2 = cpu()
    result = learner.improve_policy()
    c3 = cpu()
    repeats = 5
    for _ in range(repeats):
        learner.predict(grad=False)
    c4 = cpu()

    def seconds(a, b):
        return (b[0] - a[0]) + (b[1] - a[1])

    n = learner.training_data()[0].shape[0]
    search = seconds(c2, c3)
    evaluations = max(result.n_evaluations, 1)
    j_alone = seconds(c3, c4) / repeats
    print(f"n = {n} ({learner.model_.kind_.value} GP), settings {settings.name} "
          f"({settings.optimiser.value}, {settings.max_policy_iter}), one core:")
    for name, a, b in (("GP fit from nothing", c0, c1), ("GP refit, warm-started", c1, c2),
                       ("policy search", c2, c3)):
        print(f"  {name}: {seconds(a, b):.2f} s CPU ({b[1] - a[1]:.2f} s of it system)")
    print(f"  policy search: {result.n_iterations} iterations, {result.n_evaluations} evaluations, "
          f"{result.status.value}; J + dJ {1000 * search / evaluations:.0f} ms per evaluation, "
          f"J alone {1000 * j_alone:.0f} ms")
    update = seconds(c1, c3)
    print(f"  the update a learning run makes (warm refit + search): {update:.1f} s CPU; "
          f"floor with free derivatives: {evaluations} x J alone = {evaluations * j_alone:.1f} s "
          f"(issue 26's goal: 10 s)")


def _time_parts() -> dict:
    """Wrap the parts of one predicted step so that their CPU time adds up in the returned dict (seconds)."""
    import tic_pilco.gp as gp
    from tic_pilco.costs import TrigSaturatingCost
    from tic_pilco.policies import PseudoTargetRBFPolicy
    from tic_pilco.trig import TrigAugmentation

    parts = {}

    def wrap(owner, attribute, name):
        inner = getattr(owner, attribute)

        def timed(*args, **kwargs):
            c0 = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                parts[name] = parts.get(name, 0.0) + time.process_time() - c0
        setattr(owner, attribute, timed)

    wrap(gp, "gaussian_moments", "GP moment matching (native_kernel or numpy)")
    wrap(PseudoTargetRBFPolicy, "moments", "RBF policy moments, gSat and d/dtheta (policies.py)")
    wrap(TrigAugmentation, "moments", "trig augmentation (trig.py)")
    wrap(TrigSaturatingCost, "expected", "cost expectation (costs.py)")
    return parts


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--max-updates", type=int, default=15, help="policy updates after the random rollout (N)")
    parser.add_argument("--n-check", type=int, default=10, help="fresh rollouts of the strict test")
    parser.add_argument("--settings", choices=sorted(SETTINGS), default="pilco_settings")
    parser.add_argument("--json", help="write the per-seed results and the summary here")
    parser.add_argument("--plot", help="write a PNG of the real cost and the strict test per trial here")
    parser.add_argument("--quiet", action="store_true", help="one line per seed instead of one per trial")
    parser.add_argument("--compare-optimisers", type=int, metavar="SEED",
                        help="only run both policy optimisers on that seed's first update (n = 40) from the same start")
    parser.add_argument("--time-update", type=int, metavar="ROLLOUTS",
                        help="only time one whole update (GP fit, warm refit, policy search; CPU) with the GP of "
                             "this many random rollouts (10: n = 400)")
    parser.add_argument("--time-evaluation", type=int, metavar="ROLLOUTS",
                        help="only time one J + dJ (CPU) with the GP of this many random rollouts (10: n = 400)")
    args = parser.parse_args()
    if args.compare_optimisers is not None:
        compare_optimisers(args.compare_optimisers)
        return
    if args.time_update:
        time_update(args.time_update, SETTINGS[args.settings])
        return
    if args.time_evaluation:
        time_evaluation(args.time_evaluation, SETTINGS[args.settings])
        return
    args.commit = _commit()            # at the start: the code this run imported
    scenario = CartPoleScenario()
    start = time.perf_counter()
    results = []
    for seed in args.seeds:
        result = run_trial(seed, scenario, SETTINGS[args.settings], max_updates=args.max_updates,
                           n_check=args.n_check, log=None if args.quiet else lambda s: print(s, flush=True))
        results.append(result)
        status = (f"success at trial {result.trials_to_success}" if result.outcome is TrialOutcome.SUCCESS
                  else f"no success within {1 + args.max_updates} trials")
        print(f"seed {seed:3d}: {status} ({result.seconds:.0f} s; median update "
              f"{statistics.median(result.update_seconds):.1f} s)", flush=True)
        if args.json:      # after every seed: a cut run keeps what it finished
            _write_json(args, results, scenario, start)
    summary = summarise(results, scenario)
    print(json.dumps(summary, indent=1))
    print(f"wall time {time.perf_counter() - start:.0f} s")
    if args.json:
        _write_json(args, results, scenario, start)
    if args.plot:
        plot(results, args.plot, args.n_check)


def _commit() -> str:
    """The checkout's commit, with -dirty when src/ or bench/ has uncommitted changes."""
    def git(*arguments):
        return subprocess.run(["git", *arguments], capture_output=True, text=True).stdout.strip()

    return git("rev-parse", "--short=12", "HEAD") + ("-dirty" if git("status", "--porcelain", "--", "src", "bench")
                                                     else "")


def _write_json(args, results, scenario, start):
    with open(args.json, "w") as f:
        json.dump({"command": "python bench/cartpole_trials.py " + " ".join(
                       f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                       for k, v in vars(args).items() if v not in (None, False) and k != "commit"),
                   "commit": args.commit, "settings": args.settings, "wall_seconds": time.perf_counter() - start,
                   "summary": summarise(results, scenario), "seeds": [r.to_dict() for r in results]}, f, indent=1)


if __name__ == "__main__":
    main()
