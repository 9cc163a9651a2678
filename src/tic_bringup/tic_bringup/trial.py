"""One learning trial of the paper's protocol (sec. V), independent of where rollouts run.

    reset grasp -> rollout 1 with a random policy -> [fit GP on all rollouts -> optimise policy ->
    reset -> rollout k] ... until the trial is LEARNED, SLIPPED or runs out of rollouts.

The environment is anything with `reset(operator_confirmed) -> (lower, upper)` and
`run_rollout(policy, request) -> (RolloutRecord, RolloutOutcome)`: the ROS graph (graph_env, an
action client of the rollout executor) or the same pure modules stepped in-process (sim_env).
The learner is anything with `initial_policy(bounds, rng)` and `update(records, bounds) -> policy`
(tic_bringup.learning.PilcoLearner wraps tic_pilco).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from tic_bringup.outcome import GoalSpec, RolloutOutcome, TrialJudge, TrialStatus
from tic_bringup.rollout import RolloutRecord, RolloutSettings, Strategy


class ObjectDropped(RuntimeError):
    """The hand refused to re-grasp: the object fell after the last rollout was judged (e.g. while the
    hand held the last command during the policy update). Irreversible: the trial ends SLIPPED."""


@dataclass(frozen=True)
class RolloutRequest:
    strategy: Strategy
    settings: RolloutSettings
    experiment: str
    trial: int
    rollout: int
    metadata: dict = field(default_factory=dict)


class Environment(Protocol):
    def reset(self, operator_confirmed: bool = False) -> tuple[np.ndarray, np.ndarray]: ...

    def run_rollout(self, policy, request: RolloutRequest) -> tuple[RolloutRecord, RolloutOutcome]: ...


class Learner(Protocol):
    def initial_policy(self, bounds, rng: np.random.Generator): ...

    def update(self, records: list[RolloutRecord], bounds): ...

    def rollout_cost(self, record: RolloutRecord) -> float: ...


@dataclass
class RolloutSummary:
    index: int
    outcome: str
    cost: float  # mean instantaneous cost c(x_t) over the rollout (the paper's Figs. 5, 7, 11)
    final_yaw_deg: float
    reactions: int  # tactile samples with E_r > 0.25 (Fig. 8)
    slip_displacement_mm: float
    update_seconds: float  # GP training + policy optimisation before this rollout
    policy_type: str
    # Mean E_r = |alpha_slip - alpha_des| over the policy phase (eq. 10, each step's mean over its tactile
    # samples) and its largest step mean: what the TIC cost's second term sees. Fig. 8 counts reactions
    # (E_r > 0.25); these show how close the rollout came to one.
    mean_reactive_energy: float = float("nan")
    max_reactive_energy: float = float("nan")
    initial_yaw_deg: float = float("nan")  # where the re-grasp left the object (not re-centred)


@dataclass
class TrialResult:
    experiment: str
    strategy: str
    object_name: str
    trial: int
    seed: int
    status: str
    rollouts: list[RolloutSummary] = field(default_factory=list)
    wall_seconds: float = 0.0
    # Provenance (set by the experiment runner, tic_experiment.provenance; empty in a bare run_trial).
    additions: list[str] = field(default_factory=list)  # the Table I row's additions to the strategy
    seed_set: str = ""  # "evaluation", "tuning" or "custom:<base>" (experiment.SEED_SETS)
    commit: str = ""  # git describe --dirty of the code that ran the trial
    commit_sha: str = ""
    dirty: bool = False  # uncommitted changes below src/ when the trial ran
    code_version: str = ""  # content identity of src/ (provenance.code_version)
    config_hash: str = ""  # digest of `config`: resuming refuses a JSON whose hash differs from the plan's
    config: dict = field(default_factory=dict)  # everything that decides the result (provenance)
    tic_version: str = ""  # tic_bringup's package version
    error: str = ""  # the exception that ended the trial (status "aborted"), or ""

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @classmethod
    def from_dict(cls, data: dict) -> TrialResult:
        rollouts = [RolloutSummary(**r) for r in data.pop("rollouts", [])]
        return cls(**data, rollouts=rollouts)


def _energy_summary(record: RolloutRecord) -> tuple[float, float]:
    energy = np.asarray(record.reactive_energy, dtype=float)[1:]   # step 0 is before the policy acts
    energy = energy[np.isfinite(energy)]
    return (float(energy.mean()), float(energy.max())) if energy.size else (float("nan"), float("nan"))


def run_trial(env: Environment, learner: Learner, strategy: Strategy, settings: RolloutSettings,
              goal: GoalSpec, *, experiment: str, object_name: str, trial: int, seed: int,
              max_rollouts: int = 11, progress: Callable[[str], None] = print) -> TrialResult:
    rng = np.random.default_rng(seed)
    judge = TrialJudge(max_rollouts=max_rollouts)
    result = TrialResult(experiment, strategy.value, object_name, trial, seed, TrialStatus.RUNNING.value)
    records: list[RolloutRecord] = []
    started = time.monotonic()
    bounds = env.reset(operator_confirmed=True)  # the operator has just put the object in the hand
    policy = learner.initial_policy(bounds, rng)
    update_seconds = 0.0
    for index in range(1, max_rollouts + 1):
        request = RolloutRequest(strategy, settings, experiment, trial, index,
                                 {"strategy": strategy.value, "object": object_name, "seed": seed,
                                  "goal_yaw": goal.phi_des, "dt": settings.dt, "horizon": settings.horizon})
        record, outcome = env.run_rollout(policy, request)
        if outcome is RolloutOutcome.ABORTED:
            progress(f"[{experiment} trial {trial}] rollout {index} aborted: {'; '.join(record.notes)}")
            judge.add(outcome)
            break
        records.append(record)
        summary = RolloutSummary(
            index, outcome.name, float(learner.rollout_cost(record)), float(np.degrees(record.final_yaw)),
            record.total_reactions, 1000.0 * record.slip_displacement, update_seconds,
            getattr(getattr(policy, "kind", None), "value", type(policy).__name__),
            *_energy_summary(record), float(np.degrees(record.states[0, 0])) if len(record.states) else float("nan"))
        result.rollouts.append(summary)
        status = judge.add(outcome)
        progress(f"[{experiment} trial {trial}] rollout {index}/{max_rollouts}: {outcome.name:<11} "
                 f"yaw {summary.final_yaw_deg:6.1f} deg  cost {summary.cost:.3f}  "
                 f"reactions {summary.reactions:4d}  -> {status.value}")
        if status is not TrialStatus.RUNNING:
            break
        tic = time.monotonic()
        policy = learner.update(records, bounds)
        update_seconds = time.monotonic() - tic
        try:
            bounds = env.reset(operator_confirmed=False)
        except ObjectDropped as dropped:
            # It fell while the hand held it between rollouts: a slip of this trial, not a crash.
            progress(f"[{experiment} trial {trial}] the object fell after rollout {index}: {dropped} -> slipped")
            result.rollouts[-1].outcome = RolloutOutcome.SLIPPED.name
            judge.outcomes[-1] = RolloutOutcome.SLIPPED
            break
    result.status = judge.status.value
    result.wall_seconds = time.monotonic() - started
    return result
