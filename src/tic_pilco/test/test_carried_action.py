"""The previous action carried as a state: (x_t, u_{t-1}) -> (x_{t+1}, u_t) (propagate_step_carried).

References and tolerances:
* A dynamics model linear in z = (x, u_{t-1}, u_t) with Gaussian noise makes the step linear in the
  joint (x, u_{t-1}, u_t): given the policy's exact moments (a linear policy with gSat), every
  moment of (x_{t+1}, u_t) is exact, so Monte Carlo (2e5 samples, 5 standard errors) checks them all,
  cov[x_{t+1}, u_t] and cov[u_t, u_t] included.
* A model that ignores u_{t-1} must give the plain propagation's x moments and dJ/dtheta (a second
  implementation: propagation.propagate_step), to round-off.
* dJ/dtheta over the horizon against central differences: 1e-6 relative with the linear model,
  2e-3 with a GP fitted on a lagging toy hand (the GP's round-off, as in test_propagation).
"""

import math

import numpy as np
import pytest

from tic_pilco.benchmarks.linear_model import LinearGaussianModel
from tic_pilco.costs import tic_cost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import LinearPolicy, RandomActionPolicy
from tic_pilco.propagation import predict_trajectory, propagate_step_carried

D, F = 4, 3
LOWER, UPPER = 0.3, 0.9
OFFSET = np.array([0.5, 3.0, 3.0, 3.0])
SCALE = np.array([0.5, 3.0, 3.0, 3.0])


def _policy(rng):
    return LinearPolicy(D, F, LOWER, UPPER, state_offset=OFFSET, state_scale=SCALE).randomize(rng, 0.5)


def _carried_start():
    m = np.array([0.3, 2.0, 2.5, 3.0, 0.55, 0.6, 0.65])          # x, then the command in force
    s = np.zeros((D + F, D + F))
    s[:D, :D] = np.diag([0.2, 1.0, 1.0, 1.0]) ** 2
    s[D:, D:] = np.diag([0.02, 0.03, 0.01]) ** 2                  # an uncertain previous command
    s[0, D] = s[D, 0] = 0.5 * 0.2 * 0.02                          # correlated with the yaw
    return m, s


def test_carried_step_matches_monte_carlo_where_it_is_exact():
    rng = np.random.default_rng(3)
    G = rng.standard_normal((D, D + 2 * F)) * 0.3
    model = LinearGaussianModel(G, rng.standard_normal(D) * 0.1, 0.02 * np.eye(D))
    policy = _policy(rng)
    m, s = _carried_start()
    m1, s1, _, _ = propagate_step_carried(m, s, policy, model, F)
    n = 200_000
    v = rng.multivariate_normal(m, s, size=n)
    x, prev = v[:, :D], v[:, D:]
    u = policy(x)
    z = np.hstack([x, prev, u])
    nxt = np.hstack([x + z @ G.T + model.g + rng.multivariate_normal(np.zeros(D), model.Q, size=n), u])
    assert np.all(np.abs(m1 - nxt.mean(0)) <= 5 * nxt.std(0) / math.sqrt(n))
    c = nxt - nxt.mean(0)
    prod = c[:, :, None] * c[:, None, :]
    assert np.all(np.abs(s1 - prod.mean(0)) <= 5 * prod.std(0) / math.sqrt(n) + 1e-12)
    # the carried block is the policy's own covariance, and it is correlated with the next state
    assert np.abs(s1[:D, D:]).max() > 10 * (prod.std(0) / math.sqrt(n))[:D, D:].max()


def test_a_model_that_ignores_the_previous_action_gives_the_plain_prediction():
    rng = np.random.default_rng(4)
    G = rng.standard_normal((D, D + 2 * F)) * 0.15
    G[:, D:D + F] = 0.0                                            # u_{t-1} does not matter
    carried_model = LinearGaussianModel(G, rng.standard_normal(D) * 0.1, 0.01 * np.eye(D))
    plain_model = LinearGaussianModel(np.hstack([G[:, :D], G[:, D + F:]]), carried_model.g, carried_model.Q)
    policy, cost = _policy(rng), tic_cost()
    m, s = _carried_start()
    carried = predict_trajectory(policy, carried_model, cost, m, s, 12, carried_actions=F)
    plain = predict_trajectory(policy, plain_model, cost, m[:D], s[:D, :D], 12)
    np.testing.assert_allclose(carried.means[:, :D], plain.means, rtol=0, atol=1e-12)
    np.testing.assert_allclose(carried.covs[:, :D, :D], plain.covs, rtol=0, atol=1e-12)
    assert carried.J == pytest.approx(plain.J, rel=1e-12)
    np.testing.assert_allclose(carried.grad, plain.grad, rtol=1e-9, atol=1e-13)


def _fd_check(policy, model, cost, m, s, horizon, eps, rel, rng):
    traj = predict_trajectory(policy, model, cost, m, s, horizon, carried_actions=F)
    theta = policy.get_theta()
    for _ in range(3):
        d = rng.standard_normal(theta.size)
        J = [predict_trajectory(policy.set_theta(theta + sign * eps * d), model, cost, m, s, horizon, grad=False,
                                carried_actions=F).J for sign in (1.0, -1.0)]
        policy.set_theta(theta)
        assert traj.grad @ d == pytest.approx((J[0] - J[1]) / (2 * eps), rel=rel, abs=1e-9)
    return traj


def test_carried_gradient_over_horizon_linear_model():
    rng = np.random.default_rng(5)
    model = LinearGaussianModel(rng.standard_normal((D, D + 2 * F)) * 0.15, rng.standard_normal(D) * 0.1,
                        0.01 * np.eye(D))
    m, s = _carried_start()
    _fd_check(_policy(rng), model, tic_cost(), m, s, 15, 1e-6, 1e-6, rng)


class LaggingHand:
    """Yaw and three forces driven by fingers that move only part of the way to their command per step:
    the previous command is a hidden state of x alone."""

    def step(self, x, stroke, u, rng):
        stroke = stroke + 0.5 * (u - stroke)
        yaw = x[0] + 1.5 * (stroke[0] - 0.5 * (stroke[1] + stroke[2])) - 0.2 * x[0]
        forces = 8.0 * np.maximum(stroke - 0.35, 0.0)
        return np.concatenate([[yaw], forces]) + rng.normal(0, [0.01, 0.05, 0.05, 0.05]), stroke


def _lagging_rollouts(n_rollouts, steps, rng):
    hand, out = LaggingHand(), []
    for k in range(n_rollouts):
        hold = np.full(F, 0.6)
        stroke, x = hold.copy(), np.array([0.0, 2.0, 2.0, 2.0])
        policy = RandomActionPolicy(D, F, LOWER, UPPER, seed=k)
        xs, us = [x], []
        for _ in range(steps):
            u = policy(x)
            x, stroke = hand.step(x, stroke, u, rng)
            xs.append(x)
            us.append(u)
        out.append((np.array(xs), np.array(us), hold))
    return out


def test_carried_gradient_over_horizon_real_gp():
    rng = np.random.default_rng(6)
    learner = PilcoLearner(_policy(rng), tic_cost(), lambda: GPDynamicsModel(n_restarts=0, max_iter=100), 10,
                           np.array([0.0, 2.0, 2.0, 2.0]), np.diag([0.02, 0.1, 0.1, 0.1]) ** 2,
                           carry_previous_action=True, initial_action=np.full(F, 0.6))
    for states, actions, hold in _lagging_rollouts(3, 15, rng):
        learner.add_rollout(states, actions, initial_action=hold)
    X, _ = learner.training_data()
    assert X.shape == (45, D + 2 * F)
    learner.fit_model()
    m0, s0, _ = learner._start()
    traj = _fd_check(learner.policy, learner.model_, learner.cost, m0, s0, 10, 1e-4, 2e-3, rng)
    assert np.all(np.linalg.eigvalsh(traj.covs[1:]) > -1e-12)   # the carried block may be singular, never negative


def test_learner_builds_the_previous_action_into_the_training_inputs_and_asks_for_it():
    rng = np.random.default_rng(7)
    learner = PilcoLearner(_policy(rng), tic_cost(), GPDynamicsModel, 5, np.zeros(D), np.eye(D),
                           carry_previous_action=True)
    (states, actions, hold), = _lagging_rollouts(1, 6, rng)
    with pytest.raises(ValueError, match="initial_action"):
        learner.add_rollout(states, actions)
    with pytest.raises(ValueError, match="3 finite numbers"):
        learner.add_rollout(states, actions, initial_action=[0.6, np.nan, 0.6])
    assert learner.n_rollouts == 0                                 # nothing half-added
    learner.add_rollout(states, actions, initial_action=hold)
    X, Y = learner.training_data()
    np.testing.assert_array_equal(X[:, :D], states[:-1])
    np.testing.assert_array_equal(X[0, D:D + F], hold)
    np.testing.assert_array_equal(X[1:, D:D + F], actions[:-1])
    np.testing.assert_array_equal(X[:, D + F:], actions)
    learner.fit_model()
    with pytest.raises(RuntimeError, match="initial_action"):
        learner.predict()
    with pytest.raises(ValueError, match="angle_indices"):
        PilcoLearner(_policy(rng), tic_cost(), GPDynamicsModel, 5, np.zeros(D), np.eye(D),
                     carry_previous_action=True, angle_indices=[0])
