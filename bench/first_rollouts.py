"""The random first rollout of each trial, alone (no learning): does it slip, how far does it turn,
how close does the reflex come to a reaction? One line per (object, strategy). Tuning seeds only.

    python bench/first_rollouts.py --objects cup bottle --strategies tic visual --trials 10
    python bench/first_rollouts.py --objects bottle --strategies tic --sim-scale friction_coefficient=0.75

The camera is replaced by the true yaw (InProcessConfig(use_camera=False)): this measures the physics
and the reflex, not the tracker. Seeds: trial_seed(object, strategy, trial, --seed-base), default 5000.
"""

from __future__ import annotations

import argparse
import math

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["cup", "bottle"])
    p.add_argument("--strategies", nargs="+", default=["tic", "visual"])
    p.add_argument("--additions", nargs="*", default=[])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed-base", type=int, default=5000)
    p.add_argument("--explore-margin", type=float, default=0.25, help="LearnerSettings.explore_margin")
    p.add_argument("--sim-scale", nargs="+", default=[], metavar="FIELD=FACTOR",
                   help="multiply SimParams fields after each trial's randomisation (as the experiment runner's "
                        "--sim-scale; the reflex keeps the object file's calibration)")
    a = p.parse_args(argv)
    from tic_bringup.learning import LearnerSettings, TicLearner
    from tic_bringup.rollout import Addition, RolloutSettings, Strategy, policy_slew_rate
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.experiment import parse_scales, trial_seed
    from tic_experiment.sim_env import InProcessConfig, InProcessHandEnv
    from tic_objects.objects import load_object

    scales = tuple(parse_scales(a.sim_scale).items())
    additions = Addition.parse(a.additions)
    for obj in a.objects:
        spec = load_object(obj)   # once per object, passed down
        for strategy in map(Strategy, a.strategies):
            slips, turns, reactions, energies = 0, [], [], []
            for trial in range(a.trials):
                seed = trial_seed(obj, strategy, trial, a.seed_base)
                env = InProcessHandEnv(spec, seed, InProcessConfig(use_camera=False, sim_scales=scales,
                                                                  policy_slew_rate=policy_slew_rate(additions)))
                bounds = env.reset(operator_confirmed=True)
                learner = TicLearner(strategy, LearnerSettings(explore_margin=a.explore_margin,
                                                               additions=additions), seed=seed)
                policy = learner.initial_policy(bounds, np.random.default_rng(seed))
                request = RolloutRequest(strategy, RolloutSettings(), "first", trial, 1,
                                         {"goal_yaw": spec.goal_turn_rad})
                record, _ = env.run_rollout(policy, request)
                slips += record.slipped
                turns.append(math.degrees(float(np.max(np.abs(record.states[:, 0])))))
                reactions.append(record.total_reactions)
                energies.append(float(np.max(record.reactive_energy[1:])) if record.length else math.nan)
            print(f"{obj:6s} {strategy.value:13s} {'+'.join(a.additions) or '-':12s} margin {a.explore_margin:.2f}"
                  f"{''.join(f' {k} x{v:g}' for k, v in scales)}: slipped "
                  f"{slips}/{a.trials}; max |yaw| median {np.median(turns):.0f} deg (range {min(turns):.0f}-"
                  f"{max(turns):.0f}); reactions median {np.median(reactions):.0f} (max {max(reactions)}); largest "
                  f"step-mean E_r median {np.nanmedian(energies):.2f} (max {np.nanmax(energies):.2f})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
