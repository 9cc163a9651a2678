"""The hand's own predictions as benchmark workloads (issue 25; bench/bench_pilco.py section 7).

Two workloads from the simulated hand in-process (sim_env: the hand model, the reactive controller, ArUco
tracking on rendered frames), both predicted by the learner the experiment uses (tic_bringup.learning.
TicLearner: GPDynamicsModel fitted on the rollouts, the strategy's cost, linear policy + gSat, L-BFGS-B):

  * trial_predictions: one Table I trial (run_inprocess_trial with the experiment's defaults: dt 0.25 s,
    H = 16, hold 10 s, 40 policy iterations, up to 11 rollouts) and the prediction of every update it
    makes, at the update's own data size, fitted GP, optimised policy and initial distribution. n is what
    the trial collected (16 per rollout with a measured yaw), D = 7 (yaw, 3 forces, 3 strokes), E = 4.
  * sized_prediction: the section's size n ~ 440, H = 40 from the same simulated hand: rollouts of the
    trial's first policy (random linear, paper sec. V) from repeated grasps of one hand (one seed) until at
    least n_target measured transitions (not sub-sampled: n is the rollouts' total, 16 a rollout), then one
    TicLearner update with horizon 40 and the prediction it optimised.
"""

from __future__ import annotations

import copy
import math
import types
from dataclasses import dataclass

import numpy as np

from tic_bringup.learning import LearnerSettings, TicLearner, learner_force_scale
from tic_bringup.outcome import GoalSpec
from tic_bringup.rollout import GRAPH_CAMERA_LATENCY_S, RolloutSettings, Strategy
from tic_bringup.trial import RolloutRequest
from tic_experiment import sim_env
from tic_pilco.propagation import predict_trajectory


@dataclass
class HandPrediction:
    """One prediction as the learner made it: call predict(grad) for J (and dJ/dtheta)."""

    model: object
    policy: object
    cost: object
    m0: np.ndarray
    s0: np.ndarray
    horizon: int
    carried: int
    rollouts: int

    @property
    def n(self) -> int:
        """The GP's support points (the transitions; a FITC model's pseudo-inputs)."""
        return int(self.model._summary.support.shape[0])

    @property
    def dims(self) -> tuple[int, int]:
        """(D, E): the GP's inputs and outputs."""
        return int(self.model._summary.support.shape[1]), int(self.model._summary.beta.shape[0])

    def predict(self, grad: bool = False):
        return predict_trajectory(self.policy, self.model, self.cost, self.m0, self.s0, self.horizon, grad=grad,
                                  carried_actions=self.carried)


def _snapshot(learner: TicLearner, rollouts: int) -> HandPrediction:
    p = learner._pilco
    m0, s0, carried = p._start()
    return HandPrediction(p.model_, copy.deepcopy(p.policy), p.cost, m0, s0, p.horizon, carried, rollouts)


def trial_predictions(seed: int = 1000, obj: str = "cup", strategy: Strategy = Strategy.TIC,
                      max_rollouts: int = 11) -> list[HandPrediction]:
    """Every update's prediction in one in-process Table I trial (the experiment's defaults)."""
    snapshots: list[HandPrediction] = []

    class Recording(TicLearner):
        def update(self, records, bounds):
            policy = super().update(records, bounds)
            if self.last_report is not None:
                snapshots.append(_snapshot(self, len(records)))
            return policy

    args = types.SimpleNamespace(dt=RolloutSettings.dt, horizon=RolloutSettings.horizon,
                                 hold_time=RolloutSettings.hold_time, max_policy_iter=LearnerSettings.max_policy_iter,
                                 max_rollouts=max_rollouts)
    original = sim_env.TicLearner
    sim_env.TicLearner = Recording
    try:
        sim_env.run_inprocess_trial(args, obj, strategy, trial=0, seed=seed)
    finally:
        sim_env.TicLearner = original
    return snapshots


def sized_prediction(seed: int = 1000, obj: str = "cup", strategy: Strategy = Strategy.TIC, n_target: int = 440,
                     horizon: int = 40, max_policy_iter: int = 40) -> HandPrediction:
    """The learner's prediction at about n_target transitions of one simulated hand, horizon `horizon`."""
    env = sim_env.InProcessHandEnv(obj, seed, sim_env.InProcessConfig(camera_latency=GRAPH_CAMERA_LATENCY_S))
    goal = GoalSpec(env.object.goal_turn_rad)
    settings = RolloutSettings()
    learner = TicLearner(strategy, LearnerSettings(horizon=horizon, phi_des=goal.phi_des,
                                                   max_policy_iter=max_policy_iter,
                                                   force_scale=learner_force_scale(env.calibration)), seed=seed)
    rng = np.random.default_rng(seed)
    records, n, index = [], 0, 0
    while n < n_target:
        index += 1
        bounds = env.reset(operator_confirmed=True)     # a fresh grasp each time (a dropped object is re-placed)
        request = RolloutRequest(strategy, settings, "workload", 0, index,
                                 {"strategy": strategy.value, "object": obj, "seed": seed, "goal_yaw": goal.phi_des,
                                  "goal_tolerance": math.radians(5.0), "dt": settings.dt,
                                  "horizon": settings.horizon})
        record, _ = env.run_rollout(learner.initial_policy(bounds, rng), request)
        if record.length > 0:
            records.append(record)
            n += int(np.sum(record.measured_transitions()))
    learner.update(records, bounds)
    return _snapshot(learner, len(records))
