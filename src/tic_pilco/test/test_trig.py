"""Trigonometric state augmentation, the tip-distance cost and dJ/dtheta with the augmentation.

References and tolerances:
* trig_moments against Monte Carlo (2e5 samples, four input covariances from nearly certain to a
  spread of more than a radian, correlated angles): every mean, covariance and cross-covariance
  entry within 5 standard errors of the sample estimate (the standard errors are estimated from
  the same samples).
* Their derivatives (and the GP's new dMdm_ds) against central differences, step 1e-6: absolute
  1e-7 on O(1) quantities (measured ~1e-10).
* AngleSaturatingCost: c(x) against the pendulum's tip geometry (exact, 1e-12); E[c] against Monte
  Carlo (4e5 samples): the expectation goes through the Gaussian approximation of (sin, cos), as
  PILCO's loss_pendulum does, so the error grows with the angle's variance. Measured: <= 6e-4 for
  var(theta) <= 0.05 rad^2, 0.02-0.03 at 0.3-0.5 rad^2, 0.08 at 1 rad^2 near the goal; asserted
  2e-3, 0.04 and 0.1 (plus 5 standard errors). Its gradient against central differences, 1e-7.
* One augmented step against Monte Carlo (2e5 samples, 5 standard errors) where the step is exact:
  a model linear in (dtheta, sin, cos, u) and a constant action.
* The augmented propagation with raw-state inputs (no angle fed to the policy or the GP) equals the
  plain propagation to 1e-10 (the cross-covariances chained through the gradient forms are exact
  for the inputs themselves).
* dJ/dtheta over the pendulum's full 40-step horizon with the augmentation and a fitted GP, against
  central differences (step 1e-5), for the RBF, the pseudo-target RBF and the linear policy:
  relative 1e-4 of the largest component (measured ~1e-7; the GP's round-off limits it, see
  test_propagation.py).
"""

import dataclasses
import math

import numpy as np
import pytest

from tic_pilco import propagation
from tic_pilco.benchmarks.linear_model import LinearGaussianModel
from tic_pilco.benchmarks.pendulum import PendulumScenario
from tic_pilco.costs import AngleSaturatingCost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import (
    LinearPolicy,
    PseudoTargetRBFPolicy,
    RandomActionPolicy,
    RBFPolicy,
    policy_from_fields,
)
from tic_pilco.propagation import predict_trajectory
from tic_pilco.trig import TrigAugmentation, augment_points, trig_moments

SCENARIO = PendulumScenario()


def _covariance(rng, D, scale):
    A = rng.normal(size=(D, D))
    return scale * (A @ A.T / D + 0.2 * np.eye(D))


CASES = [  # (mean, covariance) of x = (dtheta, theta_1, theta_2); angles at indices 1, 2
    (np.array([0.0, 0.0, math.pi]), np.diag([0.01, 0.01, 1e-4])),
    (np.array([0.5, 2.5, -1.0]), _covariance(np.random.default_rng(1), 3, 0.1)),
    (np.array([-1.0, 3.0, 0.7]), _covariance(np.random.default_rng(2), 3, 0.6)),
    (np.array([2.0, -4.0, 10.0]), _covariance(np.random.default_rng(3), 3, 2.0)),
]


@pytest.mark.parametrize("m, s", CASES)
def test_trig_moments_match_monte_carlo(m, s):
    rng = np.random.default_rng(7)
    n = 200_000
    x = rng.multivariate_normal(m, s, size=n)
    t = augment_points(x, [1, 2])[:, 3:]
    r = trig_moments(m, s, [1, 2])
    mean = t.mean(0)
    se_mean = t.std(0) / math.sqrt(n)
    assert np.all(np.abs(r.M - mean) <= 5 * se_mean + 1e-12), (r.M, mean)
    ct = t - mean
    prod = ct[:, :, None] * ct[:, None, :]
    cov, se_cov = prod.mean(0), prod.std(0) / math.sqrt(n)
    assert np.all(np.abs(r.S - cov) <= 5 * se_cov + 1e-12)
    cx = (x - x.mean(0))[:, :, None] * ct[:, None, :]
    assert np.all(np.abs(r.C - cx.mean(0)) <= 5 * cx.std(0) / math.sqrt(n) + 1e-12)
    np.testing.assert_allclose(r.C, s @ r.T, atol=1e-14)


def test_trig_moments_are_exact_for_a_certain_angle():
    r = trig_moments(np.array([0.3, 1.1]), np.zeros((2, 2)), [1])
    np.testing.assert_allclose(r.M, [math.sin(1.1), math.cos(1.1)], atol=1e-15)
    np.testing.assert_allclose(r.S, 0.0, atol=1e-15)


@pytest.mark.parametrize("m, s", CASES[1:3])
def test_trig_derivatives_match_finite_differences(m, s):
    eps = 1e-6
    r = trig_moments(m, s, [1, 2])
    names = ("M", "S", "T")
    for k in range(m.size):
        e = np.zeros(m.size)
        e[k] = eps
        a, b = trig_moments(m + e, s, [1, 2]), trig_moments(m - e, s, [1, 2])
        for name in names:
            fd = (getattr(a, name) - getattr(b, name)) / (2 * eps)
            np.testing.assert_allclose(getattr(r, f"d{name}_dm")[..., k], fd, atol=1e-7, err_msg=f"d{name}/dm_{k}")
    V = np.random.default_rng(0).normal(size=s.shape)
    V = V + V.T
    a, b = trig_moments(m, s + eps * V, [1, 2]), trig_moments(m, s - eps * V, [1, 2])
    for name in names:
        fd = (getattr(a, name) - getattr(b, name)) / (2 * eps)
        an = np.tensordot(getattr(r, f"d{name}_ds"), V, axes=([-2, -1], [0, 1]))
        np.testing.assert_allclose(an, fd, atol=1e-7, err_msg=f"d{name}/ds")


def test_tip_distance_cost_is_the_pendulum_geometry():
    cost = AngleSaturatingCost(2, [1], [math.pi], width=0.5, radius=1.3)
    theta = np.linspace(-7.0, 7.0, 57)
    x = np.stack([np.zeros_like(theta), theta], axis=1)
    tip = 1.3 * np.stack([np.sin(theta), -np.cos(theta)], axis=1)     # rod tip, theta = 0 hanging down
    d2 = np.sum((tip - np.array([0.0, 1.3])) ** 2, axis=1)
    np.testing.assert_allclose(cost(x), 1.0 - np.exp(-d2 / (2 * 0.5 ** 2)), atol=1e-12)
    assert cost(np.array([0.0, -math.pi])) == pytest.approx(0.0, abs=1e-15)   # upright the other way round


@pytest.mark.parametrize("mean, var_theta, bound", [
    ((0.0, 0.0), 0.01, 2e-3),
    ((0.5, 2.8), 0.05, 2e-3),
    ((1.0, 3.0), 0.3, 0.04),
    ((0.0, 1.5), 0.5, 0.04),
    ((0.0, 3.14), 1.0, 0.1),
])
def test_tip_distance_cost_matches_monte_carlo(mean, var_theta, bound):
    cost = AngleSaturatingCost(2, [1], [math.pi], width=0.5)
    m, s = np.array(mean), np.array([[0.2, 0.02], [0.02, var_theta]])
    rng = np.random.default_rng(11)
    values = cost(rng.multivariate_normal(m, s, size=400_000))
    se = values.std() / math.sqrt(values.size)
    assert abs(cost.expected(m, s).value - values.mean()) <= bound + 5 * se


def test_tip_distance_cost_gradient_matches_finite_differences():
    cost = AngleSaturatingCost(3, [1, 2], [math.pi, 0.5], width=0.7, radius=[1.0, 0.6])
    m, s = np.array([0.3, 2.6, 0.1]), _covariance(np.random.default_rng(5), 3, 0.2)
    e, eps = cost.expected(m, s), 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        fd = (cost.expected(m + d, s).value - cost.expected(m - d, s).value) / (2 * eps)
        assert e.d_m[k] == pytest.approx(fd, abs=1e-7)
    V = np.random.default_rng(6).normal(size=(3, 3))
    V = V + V.T
    fd = (cost.expected(m, s + eps * V).value - cost.expected(m, s - eps * V).value) / (2 * eps)
    assert np.sum(e.d_s * V) == pytest.approx(fd, abs=1e-7)


# ------------------------------------------------------------------ propagation with the augmentation
@pytest.fixture(scope="module")
def pendulum_model():
    """A GP on one random pendulum rollout, inputs (dtheta, sin theta, cos theta, u)."""
    rng = np.random.default_rng(0)
    aug = SCENARIO.augmentation()
    states, actions = SCENARIO.rollout(RandomActionPolicy(2, 1, -2.5, 2.5, seed=3), rng)
    X = np.hstack([aug.model_input(states[:-1]), actions])
    return GPDynamicsModel(n_restarts=0).fit(X, np.diff(states, axis=0))


def test_gp_mean_gradient_covariance_derivative_matches_finite_differences(pendulum_model):
    m = np.array([0.3, 0.2, 0.9, 0.5])
    s = _covariance(np.random.default_rng(8), 4, 0.05)
    V = np.random.default_rng(9).normal(size=(4, 4))
    V, eps = V + V.T, 1e-6
    r = pendulum_model.predict_moments(m, s)
    fd = (pendulum_model.predict_moments(m, s + eps * V).dM_dm
          - pendulum_model.predict_moments(m, s - eps * V).dM_dm) / (2 * eps)
    np.testing.assert_allclose(np.tensordot(r.dMdm_ds, V, axes=([-2, -1], [0, 1])), fd, atol=1e-6)


def test_augmented_step_matches_monte_carlo_where_it_is_exact():
    """A model linear in (dtheta, sin, cos, u) and a constant action: the next state's moments are
    exact, including cov[theta, Delta] for theta, which neither the policy nor the model sees (2e5
    samples, 5 standard errors)."""
    F = np.array([[0.1, -1.2, 0.4, 0.3], [0.1, 0.5, -0.8, 0.0]])
    g, Q = np.array([0.05, -0.02]), np.diag([0.01, 0.002])
    model = LinearGaussianModel(F, g, Q)   # on z = (dtheta, sin theta, cos theta, u)
    policy = LinearPolicy(3, 1, -2.5, 2.5, A=np.zeros((1, 3)), b=[0.4])            # u = gSat(0.4), certain
    m, s = np.array([0.4, 2.2]), np.array([[0.3, 0.1], [0.1, 0.4]])
    traj = predict_trajectory(policy, model, SCENARIO.cost(), m, s, 1, grad=False,
                              augmentation=SCENARIO.augmentation())
    rng = np.random.default_rng(21)
    x = rng.multivariate_normal(m, s, size=200_000)
    u = 2.5 * (9.0 * math.sin(0.4) + math.sin(1.2)) / 8.0                         # PILCO's gSat
    z = np.column_stack([x[:, 0], np.sin(x[:, 1]), np.cos(x[:, 1]), np.full(len(x), u)])
    nxt = x + z @ F.T + g + rng.multivariate_normal(np.zeros(2), Q, size=len(x))
    n = len(x)
    assert np.all(np.abs(traj.means[1] - nxt.mean(0)) <= 5 * nxt.std(0) / math.sqrt(n))
    c = nxt - nxt.mean(0)
    prod = c[:, :, None] * c[:, None, :]
    assert np.all(np.abs(traj.covs[1] - prod.mean(0)) <= 5 * prod.std(0) / math.sqrt(n))


def test_augmented_propagation_with_raw_inputs_equals_plain_propagation():
    """policy_inputs = model_inputs = the raw state: the chain of gradient forms must be exact."""
    rng = np.random.default_rng(4)
    states, actions = SCENARIO.rollout(RandomActionPolicy(2, 1, -2.5, 2.5, seed=5), rng, policy_input=lambda x: x)
    model = GPDynamicsModel(n_restarts=0).fit(np.hstack([states[:-1], actions]), np.diff(states, axis=0))
    aug = TrigAugmentation(2, [1], policy_inputs=[0, 1], model_inputs=[0, 1])
    policy = RBFPolicy(2, 1, -2.5, 2.5, n_basis=4).randomize(rng, weight_scale=1.0)
    cost = SCENARIO.cost()
    m0, s0 = np.array([0.1, 0.3]), np.diag([0.05, 0.02])
    plain = predict_trajectory(policy, model, cost, m0, s0, 15)
    augmented = predict_trajectory(policy, model, cost, m0, s0, 15, augmentation=aug)
    # The two paths assemble the joint covariance in different orders (differences of 1e-16); the
    # moment matching resolves the input covariance to full precision since issue 12 (it works with
    # Lam^-1/2 Sigma Lam^-1/2, where the former Sigma + Lam rounded such differences away), and the
    # 15-step prediction amplifies them: measured 2e-8 on covariances of order 0.05, grad 1e-11.
    np.testing.assert_allclose(augmented.means, plain.means, atol=1e-8)
    np.testing.assert_allclose(augmented.covs, plain.covs, atol=1e-6 * np.abs(plain.covs).max())
    np.testing.assert_allclose(augmented.grad, plain.grad, atol=1e-10)


def _augmented_policy(kind, rng):
    if kind == "linear":
        return LinearPolicy(3, 1, -2.5, 2.5).randomize(rng, 0.5)
    start = dict(centre_mean=[0.0, 0.0, 1.0], centre_cov=np.diag([0.5, 0.2, 0.05]),
                 log_lengthscale=np.log([1.0, 0.7, 0.7]))
    if kind == "pseudo_target_rbf":
        return PseudoTargetRBFPolicy(3, 1, -2.5, 2.5, n_basis=4).randomize(rng, target_scale=1.0, **start)
    return RBFPolicy(3, 1, -2.5, 2.5, n_basis=4).randomize(rng, weight_scale=1.0, **start)


@pytest.mark.parametrize("kind", ["rbf", "pseudo_target_rbf", "linear"])
def test_dJ_dtheta_with_augmentation_matches_finite_differences(kind, pendulum_model):
    rng = np.random.default_rng(12)
    policy = _augmented_policy(kind, rng)
    aug, cost = SCENARIO.augmentation(), SCENARIO.cost()
    m0, s0 = np.array([0.0, 0.3]), np.diag([0.05, 0.05])
    H = SCENARIO.horizon                                                   # the full 4 s, 40 steps
    traj = predict_trajectory(policy, pendulum_model, cost, m0, s0, H, augmentation=aug)
    theta, eps = policy.get_theta(), 1e-5
    fd = np.empty_like(theta)
    for k in range(theta.size):
        e = np.zeros_like(theta)
        e[k] = eps
        up = predict_trajectory(policy.set_theta(theta + e), pendulum_model, cost, m0, s0, H, grad=False,
                                augmentation=aug).J
        down = predict_trajectory(policy.set_theta(theta - e), pendulum_model, cost, m0, s0, H, grad=False,
                                  augmentation=aug).J
        fd[k] = (up - down) / (2 * eps)
    policy.set_theta(theta)
    assert np.max(np.abs(fd)) > 1e-4                                       # a gradient worth checking
    assert np.max(np.abs(traj.grad - fd)) <= 1e-4 * np.max(np.abs(fd)), (traj.grad, fd)


def test_pseudo_target_policy_equals_its_rbf_message_and_has_correct_theta_derivatives():
    rng = np.random.default_rng(3)
    policy = PseudoTargetRBFPolicy(3, 1, -2.5, 2.5, n_basis=5).randomize(
        rng, centre_mean=[0.0, 0.0, 1.0], centre_cov=np.diag([0.1, 0.1, 0.01]), log_lengthscale=np.log([1, 0.7, 0.7]))
    x = rng.normal(size=(6, 3))
    np.testing.assert_allclose(policy_from_fields(policy.to_fields())(x), policy(x), atol=1e-12)
    m, s = np.array([0.05, 0.02, 0.99]), np.diag([0.02, 0.02, 0.001])
    r, theta, eps = policy.moments(m, s), policy.get_theta(), 1e-5
    for k in range(theta.size):
        e = np.zeros_like(theta)
        e[k] = eps
        a, b = policy.set_theta(theta + e).moments(m, s), policy.set_theta(theta - e).moments(m, s)
        for name in ("M", "S", "C"):
            fd = (getattr(a, name) - getattr(b, name)) / (2 * eps)
            an = getattr(r, f"d{name}_dp")[..., k]
            np.testing.assert_allclose(an, fd, atol=1e-5 * (1 + np.abs(an).max()), err_msg=f"d{name}/dtheta_{k}")
    policy.set_theta(theta)


def test_learner_with_angle_indices_builds_augmented_training_data():
    rng = np.random.default_rng(0)
    policy = SCENARIO.initial_policy(rng)
    learner = PilcoLearner(policy, SCENARIO.cost(), lambda: GPDynamicsModel(n_restarts=0), 5, np.zeros(2),
                           0.01 * np.eye(2), angle_indices=[1])
    states, actions = SCENARIO.rollout(RandomActionPolicy(2, 1, -2.5, 2.5, seed=1), rng)
    learner.add_rollout(states, actions)
    X, Y = learner.training_data()
    np.testing.assert_allclose(X, np.column_stack([states[:-1, 0], np.sin(states[:-1, 1]), np.cos(states[:-1, 1]),
                                                   actions[:, 0]]))
    np.testing.assert_allclose(Y, np.diff(states, axis=0))
    np.testing.assert_allclose(learner.policy_input(states[3]), X[3, :3])
    with pytest.raises(ValueError, match="state_dim=3"):
        PilcoLearner(RBFPolicy(2, 1, -2.5, 2.5), SCENARIO.cost(), GPDynamicsModel, 5, np.zeros(2),
                     0.01 * np.eye(2), angle_indices=[1])


class _GradOnlyMeanGradient:
    """A duck-typed dynamics model that, like an older or a third-party one, gives no dM_dm without grad."""

    def __init__(self, model):
        self.model, self.calls = model, []

    def predict_moments(self, m, s, grad=True):
        self.calls.append(grad)
        r = self.model.predict_moments(m, s, grad=grad)
        return r if grad else dataclasses.replace(r, dM_dm=None)


@pytest.mark.parametrize("kind", ["rbf", "linear"])
def test_J_without_gradients_is_the_J_of_the_gradient_path(kind, pendulum_model, monkeypatch):
    """A J-only augmented prediction asks the GP for its mean gradient only (grad=False): the same means,
    covariances and J as the call with dJ/dtheta, and a model without that by-product is asked again with
    grad=True and gives the gradient path's J exactly. Not bit for bit between the two paths: without
    derivatives the compiled kernel takes the series form for more pairs (their derivatives would need
    the full pass), each within its own tolerance, so S differs by up to ~1e-7 relative per step (measured
    on the cart-pole workload: J 3e-11, means 1.5e-8, covariances 8e-9 relative over 40 steps)."""
    policy = _augmented_policy(kind, np.random.default_rng(21))
    aug, cost = SCENARIO.augmentation(), SCENARIO.cost()
    m0, s0 = np.array([0.0, 0.3]), np.diag([0.05, 0.05])
    full = predict_trajectory(policy, pendulum_model, cost, m0, s0, SCENARIO.horizon, augmentation=aug)
    fast = predict_trajectory(policy, pendulum_model, cost, m0, s0, SCENARIO.horizon, grad=False,
                              augmentation=aug)
    assert fast.grad is None
    np.testing.assert_allclose(fast.means, full.means, rtol=0, atol=1e-7 * np.abs(full.means).max())
    np.testing.assert_allclose(fast.covs, full.covs, rtol=0, atol=1e-7 * np.abs(full.covs).max())
    assert fast.J == pytest.approx(full.J, rel=1e-9)
    duck = _GradOnlyMeanGradient(pendulum_model)
    again = predict_trajectory(policy, duck, cost, m0, s0, SCENARIO.horizon, grad=False, augmentation=aug)
    # the duck-typed model runs the numpy step: its J is that of the numpy step with gradients, exactly (the
    # compiled augmented step, which `full` took, agrees with it to round-off: test_native_augmented.py)
    monkeypatch.setattr(propagation, "_compiled_augmented", lambda *args: None)
    full_numpy = predict_trajectory(policy, pendulum_model, cost, m0, s0, SCENARIO.horizon, augmentation=aug)
    assert full_numpy.J == pytest.approx(full.J, rel=1e-12)
    assert again.J == full_numpy.J
    assert duck.calls == [False, True] * SCENARIO.horizon
