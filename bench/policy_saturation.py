"""Where the learned linear policy sits on its gSat squashing, rollout by rollout (tuning seeds only).

For each rollout of an in-process trial: the share of policy steps at which a finger's pre-squash output u~
lies where gSat is flat (slope below a tenth of its value at u~ = 0, so the search's gradient through it is
nearly gone) and where the command sits within 2 % of the grasp bounds; with each update's optimiser status,
J before and after, and the predicted final yaw (mean, std). One JSON line per trial ("PROBE {...}").

    python bench/policy_saturation.py --object cup --first 20 --trials 7 --additions prev_command
"""

from __future__ import annotations

import argparse
import json
import time
from argparse import Namespace

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--object", default="cup")
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--additions", nargs="*", default=[])
    p.add_argument("--max-policy-iter", type=int, default=150)
    p.add_argument("--seed-base", type=int, default=5000, help="the tuning seeds (default); never the evaluation seeds")
    a = p.parse_args(argv)
    from tic_bringup import learning
    from tic_bringup.rollout import GRAPH_CAMERA_LATENCY_S, Strategy
    from tic_experiment import sim_env
    from tic_experiment.experiment import trial_seed
    from tic_pilco.policies import LinearPolicy

    updates, rollouts = [], []
    original_update = learning.TicLearner.update

    def update(self, records, bounds):
        policy = original_update(self, records, bounds)
        r = self.last_report
        if r is not None:
            updates.append(dict(status=r.optimisation.status.name, iterations=r.optimisation.n_iterations,
                                J_initial=round(r.optimisation.J_initial, 3), J=round(r.optimisation.J, 3),
                                predicted_yaw=round(float(np.degrees(r.prediction.means[-1][0])), 1),
                                predicted_std=round(float(np.degrees(np.sqrt(r.prediction.covs[-1][0, 0]))), 1)))
        return policy

    original_rollout = sim_env.InProcessHandEnv.run_rollout

    def rollout(self, policy, request):
        record, outcome = original_rollout(self, policy, request)
        row = dict(outcome=outcome.name, final_yaw=round(float(np.degrees(record.final_yaw)), 1))
        if isinstance(policy, LinearPolicy) and record.length:
            u_tilde = policy._pre_squash_point(policy._normalise(record.states[:-1, :policy.state_dim]))
            slope = (9.0 * np.cos(u_tilde) + 3.0 * np.cos(3.0 * u_tilde)) / 12.0   # d gSat / d u~, 1 at u~ = 0
            lower, upper = policy.action_lower, policy.action_upper
            near = (record.actions - lower < 0.02 * (upper - lower)) | (upper - record.actions < 0.02 * (upper - lower))
            row.update(flat_share=np.round((np.abs(slope) < 0.1).mean(axis=0), 2).tolist(),
                       at_bound_share=np.round(near.mean(axis=0), 2).tolist(),
                       gain_norm=round(float(np.linalg.norm(policy.A)), 2))
        rollouts.append(row)
        return record, outcome

    learning.TicLearner.update = update
    sim_env.InProcessHandEnv.run_rollout = rollout
    args = Namespace(dt=0.25, horizon=16, hold_time=10.0, max_rollouts=11, max_policy_iter=a.max_policy_iter,
                     additions=tuple(a.additions), camera_latency=GRAPH_CAMERA_LATENCY_S, learner_overrides={},
                     sim_scales={})
    for trial in range(a.first, a.first + a.trials):
        seed = trial_seed(a.object, Strategy.TIC, trial, a.seed_base)
        updates.clear()
        rollouts.clear()
        started = time.monotonic()
        result = sim_env.run_inprocess_trial(args, a.object, Strategy.TIC, trial, seed)
        print("PROBE " + json.dumps(dict(object=a.object, trial=trial, seed=seed, status=result.status,
                                         seconds=round(time.monotonic() - started),
                                         final_yaws=[round(x.final_yaw_deg) for x in result.rollouts],
                                         updates=list(updates), rollouts=list(rollouts))), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
