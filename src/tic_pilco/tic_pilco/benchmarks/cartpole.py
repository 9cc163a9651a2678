"""Cart-pole swing-up, PILCO's headline benchmark, with pilco-matlab's scenario settings.

Scenario (pilco-matlab a0b48b7, scenarios/cartPole: settings_cp.m, loss_cp.m, dynamics_cp.m,
cartPole_learn.m; Deisenroth & Rasmussen, ICML 2011, sec. 4): a cart of mass M = 0.5 kg on a
rail with viscous friction b = 0.1 N s/m, a uniform pole of mass m = 0.5 kg and length l = 0.5 m
hinged on it, gravity 9.82 m/s^2, a horizontal force |u| <= 10 N on the cart, dt = 0.1 s, T = 4 s
(H = 40 steps), state x = (x_c, v, dtheta, theta) with theta = 0 hanging, x0 ~ N(0, 0.1^2 I),
target theta = pi (upright) with the cart at x_c = 0.

Dynamics, written here from the Lagrangian (not taken from dynamics_cp.m): the pole's centre of mass
is at (x_c + l/2 sin theta, -l/2 cos theta), its inertia about the centre m l^2 / 12, so
    T = 1/2 (M + m) v^2 + 1/2 m l cos(theta) v dtheta + 1/6 m l^2 dtheta^2,  V = -1/2 m g l cos(theta),
and the Euler-Lagrange equations with the force u - b v on the cart are the linear system
    [[M + m, m l/2 cos theta], [m l/2 cos theta, m l^2 / 3]] [dv, ddtheta]
        = [u - b v + m l/2 sin(theta) dtheta^2, -m g l/2 sin theta],
solved at every evaluation and integrated by RK4 (20 sub-steps per period, zero-order hold; pilco-
matlab: ode45). A test checks energy conservation (b = 0, u = 0) and the energy balance with friction
and force, an oracle that shares nothing with this derivation.

As in settings_cp.m:
  * angi = [4]: the state is augmented by (sin theta, cos theta); the GP sees (x_c, v, dtheta, sin,
    cos, u) (dyni = [1 2 3 5 6]) and learns the differences of all four states (difi = [1 2 3 4]);
    the policy sees (x_c, v, dtheta, sin, cos) (poli = [1 2 3 5 6]);
  * the cost is loss_cp's: 1 - exp(-d^2 / (2 0.25^2)), d the distance of the tip (x_c + l sin theta,
    -l cos theta) from the upright tip over the origin (0, l) (costs.TrigSaturatingCost);
  * the policy is congp with nc = 10 pseudo-inputs drawn from the Gaussian approximation of the
    augmented x0 on the policy inputs, pseudo-targets 0.1 N(0, 1), lengthscales (1, 1, 1, 0.7, 0.7)
    (policy.p.hyp = log([1 1 1 0.7 0.7 1 0.01])), squashed to +-10 N by gSat;
  * measurement noise std 0.01 on each of the four states (plant.noise = 0.01^2 I), J = 1 random
    rollout (uniform forces), then up to N = 15 policy updates, opt.length = 150;
  * the GP: full up to 300 points, FITC with 300 pseudo-inputs above (dynmodel.induce).

Success, stricter than a single good rollout: the policy applied in a trial passes when, on the true
(noise-free) system, the tip stays within the cost's width (0.25 m) of the upright tip over the origin
at every state of the last second (t = 3.0 .. 4.0 s, 11 states) in each of n_check fresh rollouts from
x0 ~ N(mu0, S0) (default 10 of 10). "Trials to success" counts rollouts including the random one.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np

from tic_pilco.benchmarks.integrate import rk4_hold
from tic_pilco.costs import TrigSaturatingCost
from tic_pilco.gp import FitcTraining, GPDynamicsModel
from tic_pilco.optimize import PolicyOptimiser
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import PseudoTargetRBFPolicy, RandomActionPolicy
from tic_pilco.trig import TrigAugmentation

ANGLE_INDEX = 3                        # theta in x = (x_c, v, dtheta, theta): settings_cp.m's angi = [4]


@dataclass(frozen=True)
class CartPoleScenario:
    """settings_cp.m / dynamics_cp.m / loss_cp.m values (module docstring)."""

    cart_mass: float = 0.5            # [kg] M
    pole_mass: float = 0.5            # [kg] m
    pole_length: float = 0.5          # [m] l (the whole pole; cost.p)
    friction: float = 0.1             # [N s/m] b, cart on rail
    gravity: float = 9.82             # [m/s^2], pilco-matlab's value
    dt: float = 0.1                   # [s]
    duration: float = 4.0             # [s] T
    u_max: float = 10.0               # [N] policy.maxU
    cost_width: float = 0.25          # [m] cost.width
    n_basis: int = 10                 # nc
    policy_log_lengthscales: tuple = (0.0, 0.0, 0.0, math.log(0.7), math.log(0.7))
    initial_std: float = 0.1          # S0 = 0.1^2 I
    noise_std: float = 0.01           # plant.noise = 0.01^2 I
    substeps: int = 20
    success_window: float = 1.0       # [s]

    @property
    def horizon(self) -> int:
        return int(math.ceil(self.duration / self.dt - 1e-9))

    @property
    def initial_mean(self) -> np.ndarray:
        return np.zeros(4)

    @property
    def initial_cov(self) -> np.ndarray:
        return self.initial_std ** 2 * np.eye(4)

    def derivative(self, z, u):
        """dz/dt for z = (x_c, v, dtheta, theta) under force u, from the Lagrangian (module docstring)."""
        _, v, dtheta, theta = z
        M, m, l, g = self.cart_mass, self.pole_mass, self.pole_length, self.gravity
        c, s = math.cos(theta), math.sin(theta)
        a11, a12, a22 = M + m, 0.5 * m * l * c, m * l * l / 3.0
        r1 = u - self.friction * v + 0.5 * m * l * s * dtheta ** 2
        r2 = -0.5 * m * g * l * s
        det = a11 * a22 - a12 * a12           # > 0: (M + m) m l^2/3 - m^2 l^2/4 cos^2 >= m l^2 (M/3 + m/12)
        return np.array([v, (a22 * r1 - a12 * r2) / det, (a11 * r2 - a12 * r1) / det, dtheta])

    def energy(self, z) -> float:
        """Kinetic plus potential energy [J] (potential zero at the hinge height)."""
        _, v, dtheta, theta = z
        M, m, l = self.cart_mass, self.pole_mass, self.pole_length
        return (0.5 * (M + m) * v ** 2 + 0.5 * m * l * math.cos(theta) * v * dtheta
                + m * l * l * dtheta ** 2 / 6.0 - 0.5 * m * self.gravity * l * math.cos(theta))

    def step(self, z, u):
        """Noise-free state after one period with the force held constant (RK4)."""
        return rk4_hold(self.derivative, z, u, self.dt, self.substeps)

    def augmentation(self) -> TrigAugmentation:
        """x -> (x_c, v, dtheta, sin theta, cos theta) for the policy and the GP (poli = dyni = [1 2 3 5 6])."""
        return TrigAugmentation(4, [ANGLE_INDEX])

    def tip_distance(self, states):
        """Distance [m] of the pole's tip from the upright tip over the origin, (0, l), per state (N, 4)."""
        states = np.atleast_2d(np.asarray(states, dtype=float))
        l = self.pole_length
        dx = states[:, 0] + l * np.sin(states[:, ANGLE_INDEX])
        dy = -l * np.cos(states[:, ANGLE_INDEX]) - l
        return np.hypot(dx, dy)

    def holds_upright(self, true_states) -> bool:
        """The tip within cost_width of the target at every state of the last success_window."""
        window = int(round(self.success_window / self.dt)) + 1
        return bool(np.all(self.tip_distance(true_states[-window:]) < self.cost_width))

    def cost(self) -> TrigSaturatingCost:
        """loss_cp.m: W = C^T C / w^2 on v = (x_c, v, dtheta, theta, sin, cos),
        C = [[1, 0, 0, 0, l, 0], [0, 0, 0, 0, 0, l]], target z = (0, 0, 0, pi, 0, -1)."""
        l = self.pole_length
        C = np.zeros((2, 6))
        C[0, 0], C[0, 4], C[1, 5] = 1.0, l, l
        return TrigSaturatingCost(4, [ANGLE_INDEX], target=[0.0, 0.0, 0.0, math.pi, 0.0, -1.0],
                                  weight_matrix=C.T @ C / self.cost_width ** 2)

    def rollout(self, policy, rng, policy_input=None):
        """Apply a policy for the horizon from x0 ~ N(mu0, S0).

        Returns (measured (H+1, 4), actions (H, 1), true (H+1, 4)); the policy acts on the measured
        states (measurement noise std noise_std), as in pilco-matlab's rollout.m."""
        if policy_input is None:
            policy_input = self.augmentation().policy_input
        true = [rng.multivariate_normal(self.initial_mean, self.initial_cov)]
        measured = [true[0] + rng.normal(0.0, self.noise_std, 4)]
        actions = []
        for _ in range(self.horizon):
            u = float(np.clip(np.asarray(policy(policy_input(measured[-1]))).reshape(-1)[0], -self.u_max, self.u_max))
            actions.append([u])
            true.append(self.step(true[-1], u))
            measured.append(true[-1] + rng.normal(0.0, self.noise_std, 4))
        return np.asarray(measured), np.asarray(actions), np.asarray(true)

    def initial_policy(self, rng) -> PseudoTargetRBFPolicy:
        aug = self.augmentation()
        mean, cov = aug.joint(self.initial_mean, self.initial_cov)
        p = aug.policy_inputs
        policy = PseudoTargetRBFPolicy(p.size, 1, -self.u_max, self.u_max, n_basis=self.n_basis)
        return policy.randomize(rng, centre_mean=mean[p], centre_cov=cov[np.ix_(p, p)],
                                log_lengthscale=np.asarray(self.policy_log_lengthscales), target_scale=0.1)


class TrialOutcome(enum.Enum):
    SUCCESS = "success"               # a trial's policy passed the strict test
    NOT_WITHIN_BUDGET = "not_within_budget"


@dataclass(frozen=True)
class LearnerSettings:
    """How tic_pilco's learner is configured for the benchmark (a row of the comparison)."""

    name: str = "pilco_settings"
    optimiser: PolicyOptimiser = PolicyOptimiser.BFGS_LINE_SEARCH   # minimize.m's BFGS (its default below 1000)
    max_policy_iter: int = 150        # opt.length: line searches (L-BFGS-B: iterations)
    evaluations_per_line_search: int = 30   # opt.MFEPLS
    gp_restarts: int = 0              # train.m: one start (the previous hyperparameters)
    gp_warm_start: bool = True        # train.m starts from dynmodel.hyp
    sparse_threshold: int = 300       # dynmodel.induce = zeros(300, 0, 1): FITC above 300 points
    n_inducing: int = 300
    gp_fitc_training: FitcTraining = FitcTraining.FULL_GP_HYPERPARAMETERS   # train.m: full-GP hyp, then pseudo-inputs
    gp_max_iter: int = 300            # trainOpt(1) = 300 line searches
    gp_max_snr: float = 1000.0        # train.m's curb.snr = 1000 (the library's default: 500)
    restart_line_search: bool = False  # optimize_policy's restart_after_line_search_failure
    policy_restarts: int = 0          # PilcoLearner's policy_restarts: searches from fresh policies as well


# The rows of the comparison: "pilco_settings" is settings_cp.m's configuration on tic_pilco's learner,
# with minimize.m's optimiser (tic_pilco.optimize.PolicyOptimiser.BFGS_LINE_SEARCH) and train.m's FITC
# training; the others are variations, each named for what it changes ("lbfgsb": scipy's L-BFGS-B and the
# joint FITC training, this row before issue 26's second session; restart_ls*: L-BFGS-B with restarts
# after a failed line search, and a full GP to 1000 points).
SETTINGS = {s.name: s for s in (
    LearnerSettings(),
    LearnerSettings(name="lbfgsb", optimiser=PolicyOptimiser.LBFGSB, gp_fitc_training=FitcTraining.JOINT),
    LearnerSettings(name="restart_ls", optimiser=PolicyOptimiser.LBFGSB, gp_fitc_training=FitcTraining.JOINT,
                    restart_line_search=True),
    LearnerSettings(name="pilco_restarts", policy_restarts=1),
    LearnerSettings(name="restart_ls_full_gp", optimiser=PolicyOptimiser.LBFGSB, restart_line_search=True,
                    sparse_threshold=1000, gp_max_snr=500.0),
)}


@dataclass
class TrialResult:
    seed: int
    settings: str
    outcome: TrialOutcome = TrialOutcome.NOT_WITHIN_BUDGET
    trials_to_success: int | None = None
    rollout_costs: list = field(default_factory=list)      # real cost sum per rollout (latent states)
    predicted_J: list = field(default_factory=list)
    passes: list = field(default_factory=list)             # fresh rollouts that held upright, per trial
    held_upright: list = field(default_factory=list)       # the learning rollout itself held upright
    update_seconds: list = field(default_factory=list)         # wall time of each update
    update_cpu_seconds: list = field(default_factory=list)     # this process's CPU time (one core: BLAS threads 1)
    fit_seconds: list = field(default_factory=list)
    n_data: list = field(default_factory=list)
    optimiser_status: list = field(default_factory=list)
    optimiser_evaluations: list = field(default_factory=list)   # J + dJ evaluations per update
    seconds: float = 0.0

    def to_dict(self) -> dict:
        out = dict(self.__dict__)
        out["outcome"] = self.outcome.value
        return out


def strict_test(scenario: CartPoleScenario, policy, policy_input, rng, n_check: int) -> int:
    """How many of n_check fresh rollouts (true system) hold the tip upright for the last second."""
    return sum(scenario.holds_upright(scenario.rollout(policy, rng, policy_input)[2]) for _ in range(n_check))


def run_trial(seed: int, scenario: CartPoleScenario = CartPoleScenario(), settings: LearnerSettings = LearnerSettings(),
              max_updates: int = 15, n_check: int = 10, stop_at_success: bool = True, log=None) -> TrialResult:
    """One learning run: a random rollout, then up to max_updates PILCO updates, each followed by a
    learning rollout and the strict test of that policy (n_check fresh rollouts, not added to the data)."""
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    check_rng = np.random.default_rng(seed + 1_000_000)     # the test's own draws: do not shift the learning's
    cost = scenario.cost()
    policy = scenario.initial_policy(rng)
    def new_gp():
        return GPDynamicsModel(n_restarts=settings.gp_restarts, max_iter=settings.gp_max_iter,
                               sparse_threshold=settings.sparse_threshold, n_inducing=settings.n_inducing,
                               max_snr=settings.gp_max_snr, warm_start=settings.gp_warm_start, random_state=seed,
                               fitc_training=settings.gp_fitc_training)

    gp = new_gp()          # warm start: the same model refitted after every rollout, as train.m does
    learner = PilcoLearner(policy, cost, (lambda: gp) if settings.gp_warm_start else new_gp,
                           horizon=scenario.horizon, initial_mean=scenario.initial_mean,
                           initial_cov=scenario.initial_cov, max_policy_iter=settings.max_policy_iter,
                           angle_indices=[ANGLE_INDEX], restart_after_line_search_failure=settings.restart_line_search,
                           policy_restarts=settings.policy_restarts,
                           restart_rng=np.random.default_rng(seed + 3_000_000),
                           policy_optimiser=settings.optimiser,
                           max_evaluations_per_line_search=settings.evaluations_per_line_search)
    result = TrialResult(seed=seed, settings=settings.name)
    measured, actions, true = scenario.rollout(
        RandomActionPolicy(5, 1, -scenario.u_max, scenario.u_max, seed=seed + 10_000), rng)
    learner.add_rollout(measured, actions)
    result.rollout_costs.append(float(np.sum(cost(true[1:]))))
    for update in range(max_updates):
        t0, c0 = time.perf_counter(), time.process_time()
        report = learner.update()
        result.update_seconds.append(time.perf_counter() - t0)
        result.update_cpu_seconds.append(time.process_time() - c0)
        result.fit_seconds.append(report.fit_seconds)
        result.n_data.append(report.n_data)
        result.optimiser_status.append(report.optimisation.status.value)
        result.optimiser_evaluations.append(report.optimisation.n_evaluations)
        result.predicted_J.append(float(report.prediction.J))
        measured, actions, true = scenario.rollout(policy, rng, learner.policy_input)
        learner.add_rollout(measured, actions)
        result.rollout_costs.append(float(np.sum(cost(true[1:]))))
        result.held_upright.append(scenario.holds_upright(true))
        passes = strict_test(scenario, policy, learner.policy_input, check_rng, n_check)
        result.passes.append(passes)
        trial = update + 2
        if log is not None:
            log(f"seed {seed} trial {trial}: N = {report.n_data}, predicted J {report.prediction.J:.2f}, real "
                f"{result.rollout_costs[-1]:.2f}, held upright {result.held_upright[-1]}, strict test "
                f"{passes}/{n_check}; update {result.update_seconds[-1]:.1f} s wall, "
                f"{result.update_cpu_seconds[-1]:.1f} s CPU (GP {report.fit_seconds:.1f} s wall, "
                f"{report.gp_kind}), {report.optimisation.n_iterations} iterations, "
                f"{report.optimisation.n_evaluations} evaluations, "
                f"{report.optimisation.status.value}")
        if result.trials_to_success is None and passes == n_check:
            result.trials_to_success = trial
            result.outcome = TrialOutcome.SUCCESS
            if stop_at_success:
                break
    result.seconds = time.perf_counter() - start
    return result
