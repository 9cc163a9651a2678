"""Long-term propagation, dJ/dtheta over a full horizon, the optimiser and the learner.

References and tolerances:
* An exact linear-Gaussian dynamics model (Delta = F z + g + w) makes the one-step map linear in
  the joint (x, u), so the predicted x_{t+1} moments follow exactly from the policy moments and
  can be checked against Monte Carlo (2e5 samples, 5 standard errors), and dJ/dtheta over the
  horizon is checked by central differences to 1e-6 relative.
* With the real GPDynamicsModel, dJ/dtheta over a 10-step horizon is checked by central
  differences (step 1e-4) to 2e-3 relative: the GP's predictive covariance carries round-off of
  order 1e-8 (S = E[f^2] - M^2 with a well-fitted, low-noise kernel matrix), which limits how
  small the step can be; see the report.
"""

import numpy as np
import pytest

from tic_pilco.benchmarks.linear_model import LinearGaussianModel as _LinearModel
from tic_pilco.benchmarks.toy_hand import ToyHand, hand_initial_state
from tic_pilco.costs import CostKind, make_cost, tic_cost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.optimize import OptimStatus, optimize_policy
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import LinearPolicy, RandomActionPolicy, RBFPolicy
from tic_pilco.propagation import PolicyObjective, predict_trajectory, propagate_step

LOWER, UPPER = 0.3, 0.9
OFFSET = np.array([0.5, 3.0, 3.0, 3.0])
SCALE = np.array([0.5, 3.0, 3.0, 3.0])


class LinearGaussianModel(_LinearModel):
    """Delta = F z + g + w on z = (x, u) (tic_pilco.benchmarks.linear_model), sampled as x + Delta."""

    def sample_step(self, x, u, rng):
        return x + self.sample_delta(np.hstack([x, u]), rng)


def make_policy(kind, state_dim, rng):
    offset, scale = (OFFSET, SCALE) if state_dim == 4 else (OFFSET[:1], SCALE[:1])
    if kind == "linear":
        return LinearPolicy(state_dim, 3, LOWER, UPPER, state_offset=offset, state_scale=scale).randomize(rng, 0.5)
    return RBFPolicy(state_dim, 3, LOWER, UPPER, n_basis=5, state_offset=offset,
                     state_scale=scale).randomize(rng, weight_scale=0.8)


def initial(state_dim):
    m0, s0 = hand_initial_state()
    return m0[:state_dim], s0[:state_dim, :state_dim]


def fd_check(policy, model, cost, m0, s0, horizon, eps, rel, rng):
    traj = predict_trajectory(policy, model, cost, m0, s0, horizon)
    theta = policy.get_theta()
    for _ in range(2):
        d = rng.standard_normal(theta.size)
        plus = predict_trajectory(policy.set_theta(theta + eps * d), model, cost, m0, s0, horizon, grad=False).J
        minus = predict_trajectory(policy.set_theta(theta - eps * d), model, cost, m0, s0, horizon, grad=False).J
        policy.set_theta(theta)
        fd = (plus - minus) / (2 * eps)
        assert traj.grad @ d == pytest.approx(fd, rel=rel, abs=1e-9)
    return traj


@pytest.mark.parametrize("kind", ["linear", "rbf"])
@pytest.mark.parametrize("cost_kind", list(CostKind))
def test_gradient_over_horizon_exact_model(kind, cost_kind):
    rng = np.random.default_rng(0)
    cost = make_cost(cost_kind)
    D = cost.state_dim
    model = LinearGaussianModel(rng.standard_normal((D, D + 3)) * 0.15, rng.standard_normal(D) * 0.1,
                                0.01 * np.eye(D))
    m0, s0 = initial(D)
    fd_check(make_policy(kind, D, rng), model, cost, m0, s0, horizon=15, eps=1e-6, rel=1e-6, rng=rng)


def test_one_step_moments_match_monte_carlo_with_linear_model():
    """With linear dynamics the step is exact given the policy moments (exact for the linear policy)."""
    rng = np.random.default_rng(1)
    D = 4
    model = LinearGaussianModel(rng.standard_normal((D, D + 3)) * 0.3, rng.standard_normal(D) * 0.1,
                                0.02 * np.eye(D))
    policy = make_policy("linear", D, rng)
    m = np.array([0.3, 2.0, 2.5, 3.0])
    s = np.diag([0.2, 1.0, 1.0, 1.0]) ** 2
    m1, s1, _, _ = propagate_step(m, s, policy, model)
    n = 200_000
    X = rng.multivariate_normal(m, s, size=n)
    X1 = model.sample_step(X, policy(X), rng)
    se_mean = X1.std(0) / np.sqrt(n)
    Xc = X1 - X1.mean(0)
    se_cov = np.sqrt(np.var(Xc[:, :, None] * Xc[:, None, :], axis=0) / n)
    assert np.all(np.abs(m1 - X1.mean(0)) < 5 * se_mean)
    assert np.all(np.abs(s1 - Xc.T @ Xc / n) < 5 * se_cov)


@pytest.fixture(scope="module")
def hand_gp():
    """A GP fitted on three random rollouts of the toy hand (state 4, action 3)."""
    rng = np.random.default_rng(0)
    hand = ToyHand()
    m0, s0 = hand_initial_state()
    X, Y = [], []
    for k in range(3):
        xs, us = hand.rollout(RandomActionPolicy(4, 3, LOWER, UPPER, seed=k), rng.multivariate_normal(m0, s0),
                              15, rng)
        X.append(np.hstack([xs[:-1], us]))
        Y.append(np.diff(xs, axis=0))
    return GPDynamicsModel(n_restarts=0, max_iter=100).fit(np.vstack(X), np.vstack(Y))


@pytest.mark.parametrize("kind", ["linear", "rbf"])
@pytest.mark.parametrize("cost_kind", [CostKind.VISUO_TACTILE, CostKind.TIC])
def test_gradient_over_horizon_real_gp(hand_gp, kind, cost_kind):
    rng = np.random.default_rng(2)
    m0, s0 = initial(4)
    traj = fd_check(make_policy(kind, 4, rng), hand_gp, make_cost(cost_kind), m0, s0, horizon=10,
                    eps=1e-4, rel=2e-3, rng=rng)
    assert traj.means.shape == (11, 4) and traj.covs.shape == (11, 4, 4) and traj.costs.shape == (11,)
    assert np.all(np.linalg.eigvalsh(traj.covs) > 0)          # every predicted covariance stays PD


def test_gradient_real_gp_visual_cost():
    """Eq. (11) on the 1-D state phi, with a GP on (phi, u)."""
    rng = np.random.default_rng(3)
    hand = ToyHand()
    X, Y = [], []
    for k in range(3):
        xs, us = hand.rollout(RandomActionPolicy(4, 3, LOWER, UPPER, seed=k), np.array([0.0, 1, 1, 1]), 15, rng)
        X.append(np.hstack([xs[:-1, :1], us]))
        Y.append(np.diff(xs[:, :1], axis=0))
    gp = GPDynamicsModel(n_restarts=0, max_iter=100).fit(np.vstack(X), np.vstack(Y))
    m0, s0 = initial(1)
    for kind in ("linear", "rbf"):
        fd_check(make_policy(kind, 1, rng), gp, make_cost(CostKind.VISUAL), m0, s0, horizon=10, eps=1e-4,
                 rel=2e-3, rng=rng)


def test_optimiser_improves_and_respects_the_budget(hand_gp):
    rng = np.random.default_rng(4)
    policy = make_policy("linear", 4, rng)
    m0, s0 = initial(4)
    objective = PolicyObjective(policy, hand_gp, tic_cost(), m0, s0, horizon=8)
    result = optimize_policy(objective, policy.get_theta(), max_iter=5)
    assert result.J < result.J_initial
    assert result.n_iterations <= 5
    assert result.status in (OptimStatus.ITERATION_LIMIT, OptimStatus.CONVERGED)
    # warm start: a second run from the result starts exactly where the first ended
    again = optimize_policy(objective, result.theta, max_iter=1)
    assert again.J_initial == pytest.approx(result.J, rel=1e-12)
    # minimize.m's method on the same objective: fewer line searches than allowed, J lower than the start,
    # and J is the objective's value at the theta it returns
    bfgs = optimize_policy(objective, policy.get_theta(), max_iter=5, method="bfgs_line_search")
    assert bfgs.J < bfgs.J_initial and bfgs.n_iterations <= 5
    assert objective(bfgs.theta)[0] == pytest.approx(bfgs.J, rel=1e-12)
    with pytest.raises(ValueError, match="policy_optimiser must be one of"):
        PilcoLearner(policy, tic_cost(), lambda: hand_gp, 8, m0, s0, policy_optimiser="cg")


def test_optimiser_keeps_the_best_theta_when_the_objective_breaks():
    from scipy.optimize import rosen, rosen_der

    calls = {"n": 0}

    def objective(theta):           # Rosenbrock needs dozens of evaluations; it "breaks" at the 6th
        calls["n"] += 1
        if calls["n"] > 5:
            return np.nan, np.zeros_like(theta)
        return rosen(theta), rosen_der(theta)

    result = optimize_policy(objective, np.zeros(3), max_iter=50)
    assert result.status is OptimStatus.NONFINITE
    assert np.isfinite(result.J) and result.J <= result.J_initial
    with pytest.raises(ValueError, match="not finite at the warm start"):
        optimize_policy(lambda th: (np.inf, th), np.zeros(2))


def test_optimiser_restarts_after_a_failed_line_search_when_asked():
    # The gradient points uphill for the first 5 evaluations (a stretch where the curvature information
    # is wrong): L-BFGS-B's line search fails there. With restarts the search goes on from the best theta
    # with a cleared memory and reaches Rosenbrock's minimum (J = 0 at (1, 1, 1)); without, it stops.
    from scipy.optimize import rosen, rosen_der

    def make():
        calls = {"n": 0}

        def objective(theta):
            calls["n"] += 1
            g = rosen_der(theta)
            return rosen(theta), (-g if calls["n"] <= 5 else g)
        return objective

    once = optimize_policy(make(), np.zeros(3), max_iter=200)
    assert once.status is OptimStatus.LINE_SEARCH_FAILED and once.J == pytest.approx(once.J_initial)
    again = optimize_policy(make(), np.zeros(3), max_iter=200, restart_after_line_search_failure=True)
    assert again.J < 1e-8 and again.n_iterations <= 200
    np.testing.assert_allclose(again.theta, np.ones(3), atol=1e-4)


def test_optimiser_keeps_the_best_theta_when_the_prediction_fails_numerically():
    from scipy.optimize import rosen, rosen_der

    from tic_pilco.gaussian_block import NotPositiveDefiniteError

    calls = {"n": 0}

    def objective(theta):           # a predicted covariance "loses definiteness" at the 6th evaluation
        calls["n"] += 1
        if calls["n"] > 5:
            raise NotPositiveDefiniteError("covariance of the policy inputs is not positive definite")
        return rosen(theta), rosen_der(theta)

    result = optimize_policy(objective, np.zeros(3), max_iter=50)
    assert result.status is OptimStatus.INVALID_PREDICTION
    assert "evaluation 6" in result.message
    assert np.isfinite(result.J) and result.J <= result.J_initial

    def broken_from_the_start(theta):
        raise ValueError("input covariance s is not positive semi-definite")

    with pytest.raises(ValueError, match="not positive semi-definite"):   # at the warm start: raised as is
        optimize_policy(broken_from_the_start, np.zeros(2))


def test_learner_rejects_bad_rollouts_and_keeps_data():
    policy = LinearPolicy(4, 3, LOWER, UPPER)
    m0, s0 = initial(4)
    learner = PilcoLearner(policy, tic_cost(), lambda: GPDynamicsModel(n_restarts=0), 5, m0, s0)
    with pytest.raises(RuntimeError, match="no rollouts yet"):
        learner.training_data()
    learner.add_rollout(np.zeros((6, 4)), np.full((5, 3), 0.5))
    with pytest.raises(ValueError, match=r"actions must be \(5, 3\)"):
        learner.add_rollout(np.zeros((6, 4)), np.zeros((4, 3)))
    bad = np.zeros((6, 4))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"steps \[2\]"):
        learner.add_rollout(bad, np.zeros((5, 3)))
    X, Y = learner.training_data()
    assert X.shape == (5, 7) and Y.shape == (5, 4) and learner.n_rollouts == 1


def test_learner_leaves_out_transitions_that_are_not_measurements():
    policy = LinearPolicy(4, 3, LOWER, UPPER)
    m0, s0 = initial(4)
    learner = PilcoLearner(policy, tic_cost(), lambda: GPDynamicsModel(n_restarts=0), 5, m0, s0)
    states = np.arange(24, dtype=float).reshape(6, 4)
    actions = np.arange(15, dtype=float).reshape(5, 3) / 15.0
    learner.add_rollout(states, actions, valid=[True, False, True, True, False])
    X, Y = learner.training_data()
    np.testing.assert_array_equal(X[:, 4:], actions[[0, 2, 3]])     # rows 1 and 4 are gone, in order
    np.testing.assert_array_equal(X[:, :4], states[[0, 2, 3]])
    np.testing.assert_array_equal(Y, np.diff(states, axis=0)[[0, 2, 3]])
    with pytest.raises(ValueError, match=r"valid must be \(5,\)"):
        learner.add_rollout(states, actions, valid=[True, False])
    assert learner.n_rollouts == 1


def test_short_learning_run_on_the_toy_hand():
    """One random rollout, then two PILCO updates with the TIC cost: the executed policy's real cost
    drops clearly below the random rollout's (the same scenario every run: seeded)."""
    rng = np.random.default_rng(5)
    hand = ToyHand()
    m0, s0 = hand_initial_state()
    cost = tic_cost(phi_des=0.5)
    horizon = 10
    policy = LinearPolicy(4, 3, LOWER, UPPER, state_offset=OFFSET, state_scale=SCALE).randomize(rng, 0.1)
    learner = PilcoLearner(policy, cost, lambda: GPDynamicsModel(n_restarts=0, max_iter=100), horizon, m0, s0,
                           max_policy_iter=30)
    xs, us = hand.rollout(RandomActionPolicy(4, 3, LOWER, UPPER, seed=1), rng.multivariate_normal(m0, s0),
                          horizon, rng)
    learner.add_rollout(xs, us)
    random_cost = cost(xs).sum()
    for _ in range(2):
        report = learner.update()
        assert report.optimisation.J <= report.optimisation.J_initial
        xs, us = hand.rollout(policy, rng.multivariate_normal(m0, s0), horizon, rng)
        learner.add_rollout(xs, us)
    learned_cost = cost(xs).sum()
    assert learned_cost < 0.6 * random_cost, (random_cost, learned_cost)


def test_bfgs_line_search_reaches_the_rosenbrock_minimum_with_wolfe_steps():
    # Oracle: Rosenbrock's known minimum J = 0 at (1, ..., 1); every accepted point must lower J
    # (the sufficient-decrease half of the line search) and the budget counts line searches.
    from scipy.optimize import rosen, rosen_der

    from tic_pilco.optimize import PolicyOptimiser

    values = []

    def objective(theta):
        values.append(rosen(theta))
        return rosen(theta), rosen_der(theta)

    result = optimize_policy(objective, np.full(4, -1.0), max_iter=150, method=PolicyOptimiser.BFGS_LINE_SEARCH)
    assert result.J < 1e-10
    np.testing.assert_allclose(result.theta, np.ones(4), atol=1e-5)
    assert result.n_iterations <= 150 and result.n_evaluations == len(values)
    few = optimize_policy(objective, np.full(4, -1.0), max_iter=3, method="bfgs_line_search")
    assert few.n_iterations == 3 and few.status is OptimStatus.ITERATION_LIMIT and few.J < few.J_initial
    # each line search is capped at its evaluation budget
    capped = optimize_policy(objective, np.full(4, -1.0), max_iter=5, method="bfgs_line_search",
                             max_evaluations_per_line_search=3)
    assert capped.n_evaluations <= 1 + 5 * 3


def test_bfgs_line_search_bisects_back_from_a_failing_prediction_and_extrapolates_on_flat_ground():
    # A prediction that fails beyond |theta| > 2 (as a covariance that loses definiteness far out) does
    # not end the search: the trial step is bisected back. The objective is a flat plateau (gradient 1e-8,
    # like the saturating cost far from the goal) around a well at theta = 1.5: the first step of
    # length |g| / (1 + |g|^2) ~ 1e-8 must be extrapolated (by up to 5x per evaluation) to get anywhere.
    from tic_pilco.gaussian_block import NotPositiveDefiniteError
    from tic_pilco.optimize import PolicyOptimiser

    def objective(theta):
        if np.any(np.abs(theta) > 2.0):
            raise NotPositiveDefiniteError("covariance not positive definite")
        r2 = float(np.sum((theta - 1.5) ** 2))
        J = -np.exp(-r2 / 0.5) - 1e-8 * float(np.sum(theta))
        g = np.exp(-r2 / 0.5) * 2.0 * (theta - 1.5) / 0.5 - 1e-8
        return J, g

    result = optimize_policy(objective, np.zeros(2), max_iter=60, method=PolicyOptimiser.BFGS_LINE_SEARCH)
    assert result.status is not OptimStatus.INVALID_PREDICTION
    np.testing.assert_allclose(result.theta, 1.5, atol=1e-3)
    with pytest.raises(ValueError, match="bounds"):
        optimize_policy(objective, np.zeros(2), bounds=[(0, 1)] * 2, method="bfgs_line_search")
