"""transfer: a policy learned on one simulator, run on another (the sim-to-sim check of issue 22).

    ./tic run tic_experiment transfer --learned-on runs/cup_identified.yaml --run-on src/tic_objects/config/cup.yaml
    ./tic run tic_experiment transfer --learned-on A.yaml --run-on B.yaml --both-ways --trials 5 --rollouts 10

A user who identified a simulator of their hand (tic_sysid identify) wants to know how much a wrong
constant costs before trusting what Table I says there. This learns a policy on one object file's
simulator (one in-process trial, as Table I runs it: the same seeds, learner, reflex and camera model),
then runs the policy the trial ended with on the other file's simulator for `--rollouts` fresh grasps of
the same trial's hand, and on its own simulator as the control, and counts the outcomes: in the goal,
not in the goal, slipped. `--both-ways` does the reverse too. With hidden-truth draws (tic_sysid's
validation: the truth written as an object file, and the file identify wrote from its recordings) the
gap between the two rows is what the identification's errors cost; on a real hand the "other" simulator
is the rig itself (experiment --hand real).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

from tic_bringup.learning import LearnerSettings
from tic_bringup.outcome import RolloutOutcome, TrialStatus
from tic_bringup.rollout import GRAPH_CAMERA_LATENCY_S, RolloutSettings, Strategy
from tic_bringup.trial import RolloutRequest, run_trial
from tic_experiment.plan import SEED_SETS, trial_seed
from tic_experiment.sim_env import inprocess_trial_parts


@dataclass
class TransferRow:
    """One direction: policies learned on `learned_on`, each run on `learned_on` and on `run_on`."""

    learned_on: str
    run_on: str
    trials: int = 0
    learned: int = 0                                          # trials whose learning met the goal
    own: dict = field(default_factory=Counter)                 # outcome name -> rollouts on learned_on
    other: dict = field(default_factory=Counter)               # outcome name -> rollouts on run_on
    own_yaw_deg: list = field(default_factory=list)            # each rollout's final yaw on learned_on
    other_yaw_deg: list = field(default_factory=list)          # ... and on run_on

    def to_dict(self) -> dict:
        return {**asdict(self), "own": dict(self.own), "other": dict(self.other)}   # asdict would rebuild Counters

    @staticmethod
    def rates(counts) -> str:
        total = sum(counts.values())
        if not total:
            return "-"
        return (f"{counts.get('IN_GOAL', 0)}/{total} in the goal, {counts.get('SLIPPED', 0)}/{total} slipped")


class _Remembering:
    """An Environment that remembers the last policy it ran (the policy a trial ended with)."""

    def __init__(self, env):
        self.env, self.policy = env, None

    def reset(self, operator_confirmed: bool = False):
        return self.env.reset(operator_confirmed)

    def run_rollout(self, policy, request):
        self.policy = policy
        return self.env.run_rollout(policy, request)


def run_policy(args, spec, strategy: Strategy, seed: int, policy, rollouts: int) -> list[tuple[RolloutOutcome, float]]:
    """`policy` on the trial hand of `spec` at `seed`, `rollouts` times from a fresh placement: (outcome,
    final yaw [deg]) of each."""
    env, _, settings, goal = inprocess_trial_parts(args, spec, strategy, seed)
    outcomes = []
    for index in range(rollouts):
        env.reset(operator_confirmed=True)
        request = RolloutRequest(strategy, settings, f"transfer_{spec.name}", 0, index,
                                 {"strategy": strategy.value, "object": spec.name, "seed": seed,
                                  "goal_yaw": goal.phi_des, "dt": settings.dt, "horizon": settings.horizon})
        record, outcome = env.run_rollout(policy, request)
        outcomes.append((outcome, math.degrees(record.final_yaw)))
    return outcomes


def transfer(args, learned_on, run_on, strategy: Strategy, seeds, rollouts: int, progress=print) -> TransferRow:
    """Policies learned on `learned_on` (ObjectSpec) at each seed, run on both simulators."""
    row = TransferRow(str(learned_on.path), str(run_on.path))
    for trial, seed in enumerate(seeds):
        env, learner, settings, goal = inprocess_trial_parts(args, learned_on, strategy, seed)
        remembering = _Remembering(env)
        result = run_trial(remembering, learner, strategy, settings, goal, experiment=f"transfer_{learned_on.name}",
                           object_name=learned_on.name, trial=trial, seed=seed, max_rollouts=args.max_rollouts,
                           progress=lambda line: None)
        row.trials += 1
        row.learned += result.status == TrialStatus.LEARNED.value
        own = run_policy(args, learned_on, strategy, seed, remembering.policy, rollouts)
        other = run_policy(args, run_on, strategy, seed, remembering.policy, rollouts)
        row.own.update(o.name for o, _ in own)
        row.other.update(o.name for o, _ in other)
        row.own_yaw_deg += [yaw for _, yaw in own]
        row.other_yaw_deg += [yaw for _, yaw in other]
        progress(f"trial {trial + 1}/{len(seeds)} (seed {seed}): {result.status} after {len(result.rollouts)} "
                 f"rollouts; its policy on {learned_on.path.name}: {TransferRow.rates(Counter(o.name for o, _ in own))}"
                 f"; on {run_on.path.name}: {TransferRow.rates(Counter(o.name for o, _ in other))}")
    return row


def parse_args(argv):
    p = argparse.ArgumentParser(prog="transfer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--learned-on", type=Path, required=True, metavar="OBJECT_FILE",
                   help="the object file whose simulator the policy is learned on (an identified file, say)")
    p.add_argument("--run-on", type=Path, required=True, metavar="OBJECT_FILE",
                   help="the object file whose simulator the learned policy is then run on")
    p.add_argument("--both-ways", action="store_true", help="also learn on --run-on and run on --learned-on")
    p.add_argument("--strategy", choices=[s.value for s in Strategy], default=Strategy.TIC.value)
    p.add_argument("--trials", type=int, default=5, help="policies learned per direction (one trial each)")
    p.add_argument("--rollouts", type=int, default=10, help="rollouts of each learned policy on each simulator")
    p.add_argument("--seed-set", choices=tuple(SEED_SETS), default="tuning")
    p.add_argument("--max-rollouts", type=int, default=11, help="of a learning trial (paper: 11)")
    p.add_argument("--dt", type=float, default=RolloutSettings.dt)
    p.add_argument("--horizon", type=int, default=RolloutSettings.horizon)
    p.add_argument("--hold-time", type=float, default=RolloutSettings.hold_time)
    p.add_argument("--max-policy-iter", type=int, default=LearnerSettings.max_policy_iter,
                   help=f"L-BFGS-B iterations per policy update (default {LearnerSettings.max_policy_iter}, PILCO's)")
    p.add_argument("--out", type=Path, default=None, help="JSON of the rows (default: print only)")
    args = p.parse_args(argv)
    if args.trials < 1 or args.rollouts < 1 or args.max_rollouts < 1:
        p.error("--trials, --rollouts and --max-rollouts must be >= 1")
    return args


def main(argv=None) -> int:
    from tic_common.files import FileFormatError, OutputError, atomic_write, check_writable_file
    from tic_objects.objects import load_object

    args = parse_args(argv)
    try:
        a, b = load_object(args.learned_on), load_object(args.run_on)
        if args.out is not None:
            check_writable_file(args.out, "--out")
    except (FileFormatError, OutputError) as error:
        print(f"transfer: {error}", file=sys.stderr)
        return 2
    if a.name != b.name:
        print(f"transfer: note: {args.learned_on} is object {a.name!r}, {args.run_on} is {b.name!r}", file=sys.stderr)
    trial_args = SimpleNamespace(dt=args.dt, horizon=args.horizon, hold_time=args.hold_time,
                                 max_rollouts=args.max_rollouts, max_policy_iter=args.max_policy_iter,
                                 camera_latency=GRAPH_CAMERA_LATENCY_S)
    strategy = Strategy(args.strategy)
    seeds = [trial_seed(a.name, trial, SEED_SETS[args.seed_set]) for trial in range(args.trials)]
    directions = [(a, b)] + ([(b, a)] if args.both_ways else [])
    rows = []
    for learned_on, run_on in directions:
        print(f"learning {args.trials} {strategy.value} policies on {learned_on.path}, each run {args.rollouts} "
              f"times on it and on {run_on.path}", flush=True)
        rows.append(transfer(trial_args, learned_on, run_on, strategy, seeds, args.rollouts,
                             progress=lambda line: print("  " + line, flush=True)))
    print("| learned on | trials learned | its policies on the same simulator | on the other |")
    print("|---|---|---|---|")
    for row in rows:
        print(f"| {Path(row.learned_on).name} (then {Path(row.run_on).name}) | {row.learned}/{row.trials} | "
              f"{TransferRow.rates(row.own)} | {TransferRow.rates(row.other)} |")
    if args.out is not None:
        try:
            atomic_write(args.out, json.dumps({"strategy": strategy.value, "seeds": seeds, "rollouts": args.rollouts,
                                               "rows": [row.to_dict() for row in rows]}, indent=2))
        except OutputError as error:
            print(f"transfer: {error}", file=sys.stderr)
            return 2
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
