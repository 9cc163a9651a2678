"""The trial's learner: tic_pilco's PilcoLearner configured for one of the paper's strategies.

Choices the paper leaves open (docs/experiment.md):
  - the GP learns x_{t+1} - x_t from (x_t, u_p,t): the reactive correction is part of the closed
    loop the policy acts on, so the model predicts what happens when the policy asks for u_p;
  - the policy is the paper's linear u_p = A x + b (eq. 4), saturated to the grasp bounds with
    PILCO's gSat squashing (tic_pilco's default since issue 12); its input is normalised (yaw / 1 rad,
    forces / force scale) so that one weight scale suits every input;
  - cost widths: the paper's literal exp(-||e||^2) (width 1/sqrt(2) in rad and N);
  - the visuo-tactile f_des is the force at alpha_des for the object's calibration (equal forces
    f with exp(-3 (f / s)^2) = alpha_des), the rule TIC's alpha_des follows; the paper's literal
    2 N per finger is the addition paper_fdes_2N (below the force the simulated objects need);
  - x_0 ~ N(mean of the observed initial states, their covariance + a floor), as PILCO does;
  - the first rollout is a random linear policy (the paper's "initialized randomly") at the weight scale
    first_policy_weight_scale derives; pilco-matlab's per-step random actions are the addition
    random_actions_first.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

import numpy as np

from tic_bringup.rollout import POLICY_RESTARTS, Addition, RolloutRecord, RolloutSettings, Strategy, state_indices
from tic_pilco.costs import PAPER_F_DES_N, PAPER_WIDTH, tic_cost, visual_cost, visuo_tactile_cost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.optimize import PolicyOptimiser
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import LinearPolicy, RandomActionPolicy, RBFPolicy

# Fewest measured transitions (marker seen at both ends) a GP is fitted on. Fewer: the update returns
# another exploratory random policy (trial item "no seed crashes a run"). Two is what a GP with a
# fitted noise level needs at all; one transition per output dimension would still fit, but says
# nothing about the action's effect.
MIN_GP_TRANSITIONS = 2


class PolicyKind(enum.StrEnum):
    LINEAR = "linear"  # the paper's eq. 4
    RBF = "rbf"  # PILCO's radial-basis-function policy (an option; not in the paper)


@dataclass(frozen=True)
class LearnerSettings:
    horizon: int = RolloutSettings.horizon  # the prediction's steps: a rollout's
    policy_kind: PolicyKind = PolicyKind.LINEAR  # a PolicyKind or its name
    n_basis: int = 10  # RBF policy only
    # L-BFGS-B iterations per update: PILCO's own budget, pilco-matlab's opt.length = 150 line searches (its
    # scenarios' settings files). 40 until session 25; every update stopped at that cap with J still falling,
    # and 150 learned more tuning trials (docs/experiment.md, "The policy search's budget")
    max_policy_iter: int = 150
    gp_restarts: int = 1
    force_scale: float = 5.0  # [N] tic_reactive.calibration default; replaced by the calibration file
    alpha_des: float = 0.25
    phi_des: float = np.radians(70.0)
    initial_std_floor: np.ndarray | None = None  # per state dim; default (1 deg, 0.1 N)
    additions: tuple = ()  # rollout.Addition values (strings or members): the row's named additions
    explore_margin: float = 0.25  # random_actions_first: strokes uniform in [lower + m span, upper - m span]
    angle_width: float = PAPER_WIDTH  # [rad] width w of E_p = 1 - exp(-(phi - phi_des)^2 / (2 w^2)), every strategy

    def __post_init__(self):
        object.__setattr__(self, "additions", Addition.parse(self.additions))
        try:
            object.__setattr__(self, "policy_kind", PolicyKind(self.policy_kind))
        except ValueError:
            raise ValueError(f"unknown policy kind {self.policy_kind!r}; allowed: "
                             f"{[k.value for k in PolicyKind]}") from None


def _gsat_variance(sigma: float) -> float:
    """Var[gSat(z)] for z ~ N(0, sigma^2), gSat(z) = (9 sin z + sin 3z) / 8, in closed form
    (E[sin^2(a z)] = (1 - exp(-2 a^2 sigma^2)) / 2, E[sin z sin 3z] = (exp(-2 sigma^2) - exp(-8 sigma^2)) / 2)."""
    s2 = sigma * sigma
    sin2 = lambda a: 0.5 * (1.0 - math.exp(-2.0 * a * a * s2))  # noqa: E731
    cross = 0.5 * (math.exp(-2.0 * s2) - math.exp(-8.0 * s2))
    return (81.0 * sin2(1.0) + 18.0 * cross + sin2(3.0)) / 64.0


def uniform_spread_sigma() -> float:
    """The std of the squashing's input z ~ N(0, sigma^2) at which the squashed command gSat(z) has the
    spread of a uniform draw over the whole grasp range (std 1/sqrt(3) of the half-range): about 0.514."""
    lo, hi = 1e-3, 3.0   # Var[gSat] rises monotonically from 0 to past 1/3 on this interval
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _gsat_variance(mid) < 1.0 / 3.0 else (lo, mid)
    return 0.5 * (lo + hi)


def first_policy_weight_scale(strategy: Strategy, alpha_des: float = 0.25) -> float:
    """The std of every entry of A and b in the first rollout's random linear policy (paper eq. 4, sec. V:
    "the policy is initialized randomly"), from the policy's own parameterisation and the command range.

    u = squash(A x_n + b), x_n the normalised state (yaw / 1 rad, forces / force scale). With A, b ~ N(0, w^2)
    the pre-squash value at the state x_n* the trial starts from has variance w^2 (1 + |x_n*|^2). A random
    initialisation that prefers no command should spread the command over the grasp range as a uniform draw
    does, which needs that variance to be uniform_spread_sigma()^2; so w = sigma* / sqrt(1 + |x_n*|^2).
    x_n* is the nominal start: yaw 0 (the grasp is the yaw reference), and for the strategies that see the
    forces three equal forces at alpha_des (the reflex's set point), |f_n|^2 = -ln alpha_des. Visual RL:
    w = 0.514; visuo-tactile RL and TIC (alpha_des = 0.25): w = 0.333. The same command spread at the start
    for every strategy, so the rows meet the same exploration. Not chosen from outcomes (docs/experiment.md).
    """
    force_norm2 = 0.0 if strategy is Strategy.VISUAL_RL else -math.log(alpha_des)
    return uniform_spread_sigma() / math.sqrt(1.0 + force_norm2)


def learner_force_scale(calibration) -> float:
    """[N] the TIC cost's alpha_slip normalisation: the mean of the slip calibration's per-finger force
    scales (tic_reactive.calibration.SlipCalibration, the file the reactive node loads)."""
    return float(np.mean(calibration.force_scale))


def force_at_alpha(force_scale: float, alpha: float) -> float:
    """[N] the per-finger force f at which three equal forces give alpha_slip = exp(-3 (f / s)^2) = alpha."""
    if not (0.0 < alpha < 1.0 and force_scale > 0.0):
        raise ValueError(f"need 0 < alpha < 1 and force_scale > 0, got alpha={alpha}, force_scale={force_scale}")
    return float(force_scale) * math.sqrt(-math.log(alpha) / 3.0)


def f_des(settings: LearnerSettings) -> tuple[float, float, float]:
    """[N] the visuo-tactile cost's desired force per finger (eq. 14) under the row's additions."""
    if Addition.PAPER_FDES_2N in settings.additions:
        return tuple(PAPER_F_DES_N)
    return (force_at_alpha(settings.force_scale, settings.alpha_des),) * 3


def build_cost(strategy: Strategy, settings: LearnerSettings):
    if strategy is Strategy.VISUAL_RL:
        return visual_cost(phi_des=settings.phi_des, width=settings.angle_width)
    if strategy is Strategy.VISUO_TACTILE_RL:
        return visuo_tactile_cost(phi_des=settings.phi_des, f_des=f_des(settings), angle_width=settings.angle_width)
    lambda1 = 1.0 if Addition.NO_ER_COST in settings.additions else 0.5   # no_Er_cost: lambda2 = 0
    return tic_cost(phi_des=settings.phi_des, force_scale=settings.force_scale, alpha_des=settings.alpha_des,
                    lambda1=lambda1, angle_width=settings.angle_width)


class TicLearner:
    """Implements trial.Learner for one strategy."""

    def __init__(self, strategy: Strategy, settings: LearnerSettings | None = None, seed: int = 0):
        self.strategy = strategy
        self.settings = settings or LearnerSettings()
        self.cost = build_cost(strategy, self.settings)
        self.state_names = strategy.state_names
        self._dim = len(self.state_names)
        self._rng = np.random.default_rng(seed)
        self._pilco: PilcoLearner | None = None
        self._seen = 0
        self.last_report = None
        self.explorations = 0   # updates that fell back to another random rollout (too few data)
        self.last_update_line = ""  # tic_pilco's one-line summary of the last update (also logged)

    def _state_scale(self) -> np.ndarray:
        return np.array([1.0] + [self.settings.force_scale] * (self._dim - 1))

    def initial_policy(self, bounds, rng: np.random.Generator):
        """The first rollout of a trial: the paper's "policy initialized randomly" (Fig. 7, sec. V).

        The paper's protocol (the default): a linear policy u_p = squash(A x_n + b) (eq. 4) with A and b
        drawn from N(0, w^2), w = first_policy_weight_scale (the command spread of a uniform draw over the
        grasp range at the trial's nominal start). The addition random_actions_first instead applies
        per-step random actions as pilco-matlab's first rollouts do: a new uniform draw every step from
        the middle half of the grasp range ([lower + span/4, upper - span/4], explore_margin).
        """
        lower, upper = (np.asarray(b, dtype=float) for b in bounds)
        if Addition.RANDOM_ACTIONS_FIRST in self.settings.additions:
            margin = self.settings.explore_margin * (upper - lower)
            return RandomActionPolicy(self._dim, 3, lower + margin, upper - margin, seed=int(rng.integers(2**31)))
        policy = LinearPolicy(self._dim, 3, lower, upper, state_offset=0.0, state_scale=self._state_scale())
        return policy.randomize(rng, weight_scale=first_policy_weight_scale(self.strategy, self.settings.alpha_des))

    def _initial_state(self, records: list[RolloutRecord]):
        x0 = np.array([r.learning_data(self.state_names)[0][0] for r in records if r.length > 0])
        floor = self.settings.initial_std_floor
        if floor is None:
            floor = np.array([np.radians(1.0)] + [0.1] * (self._dim - 1))
        mean = x0.mean(axis=0)
        cov = np.cov(x0.T).reshape(self._dim, self._dim) if len(x0) > 1 else np.zeros((self._dim, self._dim))
        return mean, cov + np.diag(floor**2)

    def _new_policy(self, lower, upper, rng):
        kwargs = dict(state_offset=0.0, state_scale=self._state_scale())
        if self.settings.policy_kind is PolicyKind.RBF or Addition.RBF_POLICY in self.settings.additions:
            policy = RBFPolicy(self._dim, 3, lower, upper, n_basis=self.settings.n_basis, **kwargs)
        else:
            policy = LinearPolicy(self._dim, 3, lower, upper, **kwargs)
        return policy.randomize(rng)

    def _policy_optimiser(self) -> PolicyOptimiser:
        """L-BFGS-B (the default), or minimize.m's BFGS line search with the addition minimize_search."""
        if Addition.MINIMIZE_SEARCH in self.settings.additions:
            return PolicyOptimiser.BFGS_LINE_SEARCH
        return PolicyOptimiser.LBFGSB

    def _restarts(self) -> dict:
        """PilcoLearner's policy_restarts and restart_rng for the addition policy_restarts (none without it:
        the learner's own random stream is then drawn from exactly as before)."""
        if Addition.POLICY_RESTARTS not in self.settings.additions:
            return {}
        seed = int(self._rng.integers(2**31))
        return {"policy_restarts": POLICY_RESTARTS, "restart_rng": np.random.default_rng(seed)}

    def update(self, records: list[RolloutRecord], bounds):
        lower, upper = bounds
        usable = [r for r in records if r.length > 0]
        if not usable:   # no rollout got as far as one step: nothing to learn from yet
            self.last_report = None
            self.explorations += 1
            return self.initial_policy(bounds, self._rng)
        mean, cov = self._initial_state(usable)
        carry = Addition.PREV_COMMAND in self.settings.additions
        if self._pilco is None:
            self._pilco = PilcoLearner(
                self._new_policy(lower, upper, self._rng), self.cost,
                lambda: GPDynamicsModel(n_restarts=self.settings.gp_restarts, random_state=0),
                self.settings.horizon, mean, cov, max_policy_iter=self.settings.max_policy_iter,
                carry_previous_action=carry, policy_optimiser=self._policy_optimiser(), **self._restarts())
        for record in records[self._seen:]:
            if record.length > 0:
                states = record.states[:, state_indices(self.state_names)]
                if carry and record.initial_command is None:
                    raise ValueError(f"addition {Addition.PREV_COMMAND.value!r}: the rollout record has no "
                                     "initial_command (the hold stroke the rollout started from); its environment "
                                     "must set it (sim_env and graph_env do)")
                # Transitions into a step where the marker was not seen hold a stale yaw: left out.
                self._pilco.add_rollout(states, record.actions, valid=record.measured_transitions(),
                                        initial_action=record.initial_command)
        self._seen = len(records)
        n_data = self._pilco.training_data()[0].shape[0] if self._pilco.n_rollouts else 0
        if n_data < MIN_GP_TRANSITIONS:
            # Too few measured transitions to fit a GP (e.g. the marker was out of view in all but
            # one step): explore once more, as the first rollout did, instead of stopping the trial.
            self.last_report = None
            self.explorations += 1
            return self.initial_policy(bounds, self._rng)
        self._pilco.initial_mean, self._pilco.initial_cov = mean, cov
        if carry:   # the re-grasp's hold stroke: the same in every rollout of a trial, up to round-off
            self._pilco.initial_action = np.mean([r.initial_command for r in usable], axis=0)
        self.last_report = self._pilco.update()
        # GP fit (iterations, NLML), optimiser (iterations, status, J) and PSD repairs of this update
        self.last_update_line = self.last_report.summary()
        logging.getLogger(__name__).info(self.last_update_line)
        return self._pilco.policy

    def rollout_cost(self, record: RolloutRecord) -> float:
        """Mean instantaneous cost over the rollout's states (what Figs. 5, 7 and 11 plot)."""
        return float(np.mean(self.cost(record.states[:, state_indices(self.state_names)])))
