"""The PILCO learner: rollouts -> GP dynamics model -> policy optimisation (pure, no rclpy).

One policy update (paper sec. IV-B; PILCO Algorithm 1, Deisenroth & Rasmussen 2011):
  1. the data of all rollouts so far: inputs (x_t, u_t), targets x_{t+1} - x_t;
  2. fit the GP dynamics model (one GP per state dimension, tic_pilco.gp);
  3. minimise J(theta) = sum_t E[c(x_t)] (eq. (5)) by L-BFGS-B from the current theta (warm start).
The learner owns neither the robot nor the simulator: rollouts are handed to add_rollout, and the
improved policy is read from .policy.

With angle_indices (PILCO's plant.angi) the state is augmented by (sin, cos) of those angles
(tic_pilco.trig): the GP inputs are (v[model_inputs], u), the policy sees v[policy_inputs] (a
rollout executor gets that vector from learner.policy_input(x)), the targets stay the differences
of the raw state, and the cost acts on the raw state.

With carry_previous_action the GP also sees the action of the step before, (x_t, u_{t-1}, u_t) ->
x_{t+1} - x_t, and the prediction carries it as a state (tic_pilco.propagation.propagate_step_carried):
for actuators that lag their command it is where the fingers are still going. Each rollout then
needs the command in force when it starts (add_rollout's initial_action), and the prediction starts
from initial_action (set it like initial_mean). Not combined with angle_indices.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace

import numpy as np

from tic_pilco.optimize import PolicyOptimiser, PolicyOptimResult, optimize_policy
from tic_pilco.propagation import PolicyObjective, PredictedTrajectory, predict_trajectory
from tic_pilco.trig import TrigAugmentation


@dataclass(frozen=True)
class UpdateReport:
    """What one policy update did; summary() is the learner's one-line log of it."""

    n_data: int
    fit_seconds: float
    optimise_seconds: float
    optimisation: PolicyOptimResult
    prediction: PredictedTrajectory     # predicted trajectory of the improved policy
    gp_kind: str = ""                    # "full" or "fitc" (GPDynamicsModel.kind_)
    gp_iterations: int = -1              # L-BFGS-B iterations of the GP fit, all outputs and starts
    gp_nlml: tuple = ()                  # per output: -log p(Y_a | X), original units
    psd_repairs: int = 0                 # predictive covariances clipped to PSD during the update

    def summary(self) -> str:
        opt = self.optimisation
        nlml = ", ".join(f"{v:.1f}" for v in self.gp_nlml)
        return (f"PILCO update: N = {self.n_data}; GP fit {self.fit_seconds:.2f} s ({self.gp_kind or '?'}, "
                f"{self.gp_iterations} iterations, NLML [{nlml}]); policy {self.optimise_seconds:.2f} s "
                f"({opt.n_iterations} iterations, {opt.n_evaluations} evaluations, {opt.status.value}, "
                f"J {opt.J_initial:.4g} -> {opt.J:.4g}{f', from random restart {opt.start}' if opt.start else ''}); "
                f"PSD repairs {self.psd_repairs}")


class PilcoLearner:
    """Episodic PILCO around a moment-matched policy, a cost and a GP model factory.

    Parameters
    ----------
    policy : LinearPolicy | RBFPolicy, improved in place.
    cost : tic_pilco.costs.Cost on the same state.
    model_factory : callable returning an unfitted model with fit(X, Y) -> model and predict_moments
        (e.g. lambda: GPDynamicsModel(n_restarts=1)).
    horizon : prediction steps T.
    initial_mean, initial_cov : the distribution of x_0 for the long-term prediction.
    max_policy_iter : L-BFGS-B iteration budget per update.
    restart_after_line_search_failure : on a failed line search, go on from the best theta with a cleared
        memory while the budget lasts (tic_pilco.optimize.optimize_policy). Off by default.
    policy_optimiser : tic_pilco.optimize.PolicyOptimiser: L-BFGS-B (default; max_policy_iter iterations)
        or BFGS_LINE_SEARCH, pilco-matlab's minimize.m method (max_policy_iter line searches, each with at
        most max_evaluations_per_line_search evaluations; settings_cp.m: 150 and 30).
    policy_restarts : besides the warm start, this many searches from random policies
        (policy.randomize(restart_rng), the weights a new policy gets) with the same budget each; the
        lowest J wins. 0 (the default) is PILCO's single warm-started search. A warm start that saturates
        the squash (a policy at its stroke limits) sits where dJ/dtheta nearly vanishes, and its search
        cannot leave that optimum; a start in the squash's linear range can.
    restart_rng : numpy Generator for the restarts' policies (default: seeded 0).
    add_observation_noise_to_predictions : add the GP's observation-noise variances to every predicted
        state covariance. Off by default, as in PILCO (propagation.predict_trajectory).
    angle_indices : None (no augmentation), or the indices of angles in the raw state, augmented by
        their sine and cosine (module docstring); policy_inputs, model_inputs select the entries of
        the augmented state (x, sin, cos) the policy and the GP see (default: non-angle entries of x,
        then all sin/cos; see tic_pilco.trig.TrigAugmentation). The raw state's dimension is then
        that of initial_mean, and policy.state_dim must equal len(policy_inputs).
    """

    def __init__(self, policy, cost, model_factory, horizon: int, initial_mean, initial_cov,
                 max_policy_iter: int = 50, add_observation_noise_to_predictions: bool = False, angle_indices=None,
                 policy_inputs=None, model_inputs=None, carry_previous_action: bool = False, initial_action=None,
                 restart_after_line_search_failure: bool = False,
                 policy_optimiser: PolicyOptimiser = PolicyOptimiser.LBFGSB, max_evaluations_per_line_search: int = 30,
                 policy_restarts: int = 0, restart_rng: np.random.Generator | None = None):
        self.policy = policy
        self.cost = cost
        self.model_factory = model_factory
        self.horizon = int(horizon)
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.initial_mean = np.asarray(initial_mean, dtype=float)
        self.initial_cov = np.asarray(initial_cov, dtype=float)
        if carry_previous_action and angle_indices is not None:
            raise ValueError("carry_previous_action with angle_indices is not supported: use one of them")
        if angle_indices is None:
            if policy_inputs is not None or model_inputs is not None:
                raise ValueError("policy_inputs/model_inputs select entries of the augmented state; "
                                 "give angle_indices too (or leave both out)")
            self.augmentation = None
            D = policy.state_dim
        else:
            if self.initial_mean.ndim != 1:
                raise ValueError(f"initial_mean must be the raw state's mean (D,), got shape {self.initial_mean.shape}")
            D = self.initial_mean.shape[0]
            self.augmentation = TrigAugmentation(D, angle_indices, policy_inputs, model_inputs)
            if policy.state_dim != self.augmentation.policy_inputs.size:
                raise ValueError(f"the policy takes {policy.state_dim} inputs, the augmentation gives it "
                                 f"{self.augmentation.policy_inputs.size}: build the policy with "
                                 f"state_dim={self.augmentation.policy_inputs.size}")
        self.state_dim = D
        if self.initial_mean.shape != (D,) or self.initial_cov.shape != (D, D):
            raise ValueError(f"initial_mean/initial_cov must be ({D},) and ({D},{D}); got "
                             f"{self.initial_mean.shape}, {self.initial_cov.shape}")
        if cost.state_dim != D:
            raise ValueError(f"cost acts on {cost.state_dim} state dimensions, the policy on {D}")
        if int(max_policy_iter) < 1:
            raise ValueError(f"max_policy_iter must be >= 1, got {max_policy_iter}")
        self.carry_previous_action = bool(carry_previous_action)
        self.initial_action = None if initial_action is None else self._action_vector(initial_action, "initial_action")
        self.max_policy_iter = int(max_policy_iter)
        self.restart_after_line_search_failure = bool(restart_after_line_search_failure)
        try:
            self.policy_optimiser = PolicyOptimiser(policy_optimiser)
        except ValueError:
            raise ValueError(f"policy_optimiser must be one of {[m.value for m in PolicyOptimiser]}, "
                             f"got {policy_optimiser!r}") from None
        if int(max_evaluations_per_line_search) < 2:
            raise ValueError(f"max_evaluations_per_line_search must be >= 2, got {max_evaluations_per_line_search}")
        self.max_evaluations_per_line_search = int(max_evaluations_per_line_search)
        if int(policy_restarts) < 0:
            raise ValueError(f"policy_restarts must be >= 0, got {policy_restarts}")
        self.policy_restarts = int(policy_restarts)
        self.restart_rng = np.random.default_rng(0) if restart_rng is None else restart_rng
        self.add_observation_noise_to_predictions = bool(add_observation_noise_to_predictions)
        self._inputs: list[np.ndarray] = []
        self._targets: list[np.ndarray] = []
        self.model_ = None

    def _action_vector(self, value, name: str) -> np.ndarray:
        F = self.policy.action_dim
        value = np.asarray(value, dtype=float)
        if value.shape != (F,) or not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be {F} finite numbers (the command in force when a rollout starts), "
                             f"got {value.tolist()}")
        return value

    # ------------------------------------------------------------------------------- data
    def add_rollout(self, states, actions, valid=None, initial_action=None) -> None:
        """Add one rollout: states (T+1, D) x_0..x_T and the actions (T, F) u_0..u_{T-1}.

        valid (T,) bool, optional: which transitions x_t, u_t -> x_{t+1} are measurements. The
        others are left out of the GP's training data, e.g. a step whose sensor value was held
        over because the sensor saw nothing.

        Which action the model should see in the TIC configuration (the policy's u_p or the
        corrected u = u_p + u_r of eq. (7)) is the caller's choice; the learner takes what it is given.

        initial_action (F,): the command in force when the rollout starts (u_{-1}); required with
        carry_previous_action, ignored otherwise.

        A malformed rollout is rejected whole with a message, and the data already held are kept.
        """
        states = np.asarray(states, dtype=float)
        actions = np.asarray(actions, dtype=float)
        D, F = self.state_dim, self.policy.action_dim
        if states.ndim != 2 or states.shape[1] != D or states.shape[0] < 2:
            raise ValueError(f"states must be (T+1, {D}) with T >= 1, got {states.shape}")
        if actions.shape != (states.shape[0] - 1, F):
            raise ValueError(f"actions must be ({states.shape[0] - 1}, {F}) for {states.shape[0]} states, "
                             f"got {actions.shape}")
        bad = ~np.isfinite(states).all(axis=1)
        if bad.any() or not np.isfinite(actions).all():
            raise ValueError(f"rollout contains non-finite values (states at steps {np.flatnonzero(bad).tolist()}); "
                             "drop or repair those samples before adding the rollout")
        keep = np.ones(actions.shape[0], dtype=bool)
        if valid is not None:
            keep = np.asarray(valid, dtype=bool)
            if keep.shape != (actions.shape[0],):
                raise ValueError(f"valid must be ({actions.shape[0]},) for {actions.shape[0]} transitions, "
                                 f"got {keep.shape}")
        model_states = states[:-1] if self.augmentation is None else self.augmentation.model_input(states[:-1])
        if self.carry_previous_action:
            if initial_action is None:
                raise ValueError("carry_previous_action: give add_rollout the command in force when the rollout "
                                 "started (initial_action), the previous action of its first step")
            previous = np.vstack([self._action_vector(initial_action, "initial_action")[None], actions[:-1]])
            model_states = np.hstack([model_states, previous])
        self._inputs.append(np.hstack([model_states, actions])[keep])
        self._targets.append(np.diff(states, axis=0)[keep])

    def policy_input(self, x) -> np.ndarray:
        """What the policy is evaluated on for a measured raw state x (D,) or (N, D)."""
        x = np.asarray(x, dtype=float)
        return x if self.augmentation is None else self.augmentation.policy_input(x)

    @property
    def n_rollouts(self) -> int:
        return len(self._inputs)

    def training_data(self):
        """(X, Y): X (N, D+F) state-action pairs (augmented: (model inputs, action); carried: (x, u_{t-1}, u_t)),
        Y (N, D) state differences."""
        if not self._inputs:
            raise RuntimeError("no rollouts yet: call add_rollout with at least one (random) rollout first")
        return np.vstack(self._inputs), np.vstack(self._targets)

    # ------------------------------------------------------------------------------- learning
    def fit_model(self):
        X, Y = self.training_data()
        self.model_ = self.model_factory().fit(X, Y)
        return self.model_

    def _start(self):
        """The prediction's start: N(initial_mean, initial_cov), with the carried action appended (certain)."""
        if not self.carry_previous_action:
            return self.initial_mean, self.initial_cov, 0
        if self.initial_action is None:
            raise RuntimeError("carry_previous_action: set initial_action (the command in force when a rollout "
                               "starts) before predicting")
        D, F = self.state_dim, self.policy.action_dim
        s0 = np.zeros((D + F, D + F))
        s0[:D, :D] = self.initial_cov
        return np.concatenate([self.initial_mean, self._action_vector(self.initial_action, "initial_action")]), s0, F

    def predict(self, grad: bool = False) -> PredictedTrajectory:
        if self.model_ is None:
            raise RuntimeError("no dynamics model yet: call fit_model() (or update()) first")
        m0, s0, carried = self._start()
        return predict_trajectory(self.policy, self.model_, self.cost, m0, s0,
                                  self.horizon, grad=grad,
                                  add_observation_noise_to_predictions=self.add_observation_noise_to_predictions,
                                  augmentation=self.augmentation, carried_actions=carried)

    def improve_policy(self) -> PolicyOptimResult:
        if self.model_ is None:
            raise RuntimeError("no dynamics model yet: call fit_model() first")
        m0, s0, carried = self._start()
        objective = PolicyObjective(self.policy, self.model_, self.cost, m0, s0, self.horizon,
                                    add_observation_noise_to_predictions=self.add_observation_noise_to_predictions,
                                    augmentation=self.augmentation, carried_actions=carried)
        starts = [self.policy.get_theta()]
        for _ in range(self.policy_restarts):   # drawn on a copy: the policy keeps theta until the best is known
            starts.append(copy.deepcopy(self.policy).randomize(self.restart_rng).get_theta())
        results = [optimize_policy(objective, theta0, max_iter=self.max_policy_iter,
                                   restart_after_line_search_failure=self.restart_after_line_search_failure,
                                   method=self.policy_optimiser,
                                   max_evaluations_per_line_search=self.max_evaluations_per_line_search)
                   for theta0 in starts]
        k = int(np.argmin([r.J for r in results]))     # ties: the warm start
        result = results[k]
        if len(results) > 1:   # J_initial stays the warm start's: what this update improved on
            result = replace(result, J_initial=results[0].J_initial, start=k,
                             n_iterations=sum(r.n_iterations for r in results),
                             n_evaluations=sum(r.n_evaluations for r in results))
        self.policy.set_theta(result.theta)
        return result

    def update(self) -> UpdateReport:
        """One policy update: fit the model on all data, then optimise the policy (warm start)."""
        t0 = time.perf_counter()
        self.fit_model()
        t1 = time.perf_counter()
        result = self.improve_policy()
        t2 = time.perf_counter()
        prediction = self.predict()
        model = self.model_
        kind = getattr(model, "kind_", None)
        lml = getattr(model, "log_marginal_likelihood_", None)
        return UpdateReport(n_data=self.training_data()[0].shape[0], fit_seconds=t1 - t0,
                            optimise_seconds=t2 - t1, optimisation=result, prediction=prediction,
                            gp_kind="" if kind is None else kind.value,
                            gp_iterations=int(getattr(model, "n_iter_", -1)),
                            gp_nlml=() if lml is None else tuple(float(-v) for v in lml),
                            psd_repairs=int(getattr(model, "n_psd_repairs_", 0)))
