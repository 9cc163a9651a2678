"""The compiled augmented step (native/mm_step.c tic_aug_*, native_kernel.AugmentedStep) against its oracles.

predict_trajectory with a trig.TrigAugmentation runs the augmented step in C on the compiled backend (issues 25/26):
the trig moments of the angles, the policy on the augmented Gaussian (a LinearPolicy in C; the RBF policies'
moments in Python between the two C halves of a step), the GP, the joint's bookkeeping and the chain rule, and a
TrigSaturatingCost on the angles of the augmentation in C too. Its oracles:
  (a) the numpy step (propagation.propagate_step_augmented), with the same compiled GP kernel (the step's own
      arithmetic, to round-off) and with the numpy GP (the independent reference): J to 1e-10 relative, dJ/dtheta
      to 1e-7 relative of its largest entry, with and without gradients;
  (b) central differences of the compiled J in theta (step 1e-5, truncation ~1e-10 relative): within 1e-6 of the
      gradient's largest entry.
On the cart-pole workloads (tic_pilco.benchmarks.cartpole_workload, n = 440, H = 40) and on random small cases
(one or two angles, random policy and model inputs, linear + gSat / sine, RBF and pseudo-target RBF policies, the
trig cost in C or another cost in Python).
"""

from __future__ import annotations

import numpy as np
import pytest

from tic_pilco import native_kernel, propagation
from tic_pilco.benchmarks import cartpole_workload as cw
from tic_pilco.costs import SaturatingCost, TrigSaturatingCost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.policies import LinearPolicy, PseudoTargetRBFPolicy, RBFPolicy
from tic_pilco.propagation import predict_trajectory
from tic_pilco.trig import TrigAugmentation, augment_points

pytestmark = pytest.mark.skipif(not native_kernel.available(), reason="the compiled kernel is not built")

J_RTOL, DJ_RTOL, FD_RTOL = 1e-10, 1e-7, 1e-6


def _run(case, grad, path):
    """path: 'c' (the compiled augmented step), 'py' (the numpy step, compiled GP), 'np' (all numpy)."""
    policy, model, cost, aug, m0, s0, H = case
    saved = propagation._compiled_augmented
    try:
        if path != "c":
            propagation._compiled_augmented = lambda *args: None
        if path == "np":
            native_kernel.set_backend("numpy")
        return predict_trajectory(policy, model, cost, m0, s0, H, grad=grad, augmentation=aug)
    finally:
        propagation._compiled_augmented = saved
        native_kernel.set_backend(None)


def _errors(a, b):
    """Relative errors of J and of dJ (max |difference| / max |b|)."""
    ej = abs(a.J - b.J) / abs(b.J)
    eg = None if a.grad is None else float(np.max(np.abs(a.grad - b.grad)) / np.max(np.abs(b.grad)))
    return ej, eg


def _assert_compiled_is_used(case):
    policy, model, _, aug, *_ = case
    step = propagation._compiled_augmented(policy, model, aug)
    assert isinstance(step, native_kernel.AugmentedStep)


def _random_case(seed: int, n_angles: int, policy_kind: str, trig_cost: bool, H: int = 12):
    """A small random augmented prediction: D = 3 raw states, the angles among them, random policy and model
    inputs on v = (x, sin, cos), a GP from fixed random hyperparameters on n = 60 random points."""
    rng = np.random.default_rng(seed)
    D, F, n = 3, 1, 60
    angles = sorted(rng.choice(D, size=n_angles, replace=False).tolist())
    nv = D + 2 * n_angles
    nonangle = [i for i in range(D) if i not in angles]
    trig = list(range(D, nv))
    pin = np.array(nonangle + trig)
    gin = np.array(sorted(rng.choice(nv, size=nv - 1, replace=False).tolist()))
    aug = TrigAugmentation(D, angles, policy_inputs=pin, model_inputs=gin)
    x = rng.normal(scale=[0.8, 1.5, 1.0], size=(n, D))
    u = rng.uniform(-2.0, 2.0, size=(n, F))
    X = np.hstack([aug.model_input(x), u])
    Y = 0.3 * np.tanh(X @ rng.normal(size=(X.shape[1], D))) + 0.01 * rng.normal(size=(n, D))
    log_hyp = np.hstack([np.log(rng.uniform(0.7, 2.5, size=(D, X.shape[1]))),
                         np.log(rng.uniform(0.3, 1.0, size=(D, 1))), np.full((D, 1), np.log(0.02))])
    model = GPDynamicsModel.from_hyperparameters(X, Y, log_hyp, prior_mean="zero")
    Pn = pin.size
    if policy_kind in ("gsat", "sine"):
        policy = LinearPolicy(Pn, F, -2.0, 2.0, state_scale=rng.uniform(0.5, 2.0, size=Pn),
                              squashing=policy_kind).randomize(rng, 0.8)
    else:
        cls = PseudoTargetRBFPolicy if policy_kind == "pseudo_target_rbf" else RBFPolicy
        centre_cov = np.diag(rng.uniform(0.2, 1.0, size=Pn))
        policy = cls(Pn, F, -2.0, 2.0, n_basis=5)
        extra = {"target_scale": 1.0} if cls is PseudoTargetRBFPolicy else {"weight_scale": 1.0}
        policy.randomize(rng, centre_mean=np.zeros(Pn), centre_cov=centre_cov, log_lengthscale=np.log(0.8), **extra)
    if trig_cost:
        Cm = rng.normal(size=(2, nv))
        target = augment_points(rng.normal(size=D), angles)
        cost = TrigSaturatingCost(D, angles, target, Cm.T @ Cm / 0.7 ** 2)
    else:
        cost = SaturatingCost(D, [0, 2], [0.3, -0.2], width=[0.8, 1.1])
    m0 = rng.normal(scale=0.3, size=D)
    A = rng.normal(size=(D, D))
    s0 = 0.05 * (A @ A.T) / D + 0.01 * np.eye(D)
    return policy, model, cost, aug, m0, s0, H


RANDOM_CASES = [(seed, n_angles, kind, trig_cost)
                for seed, (n_angles, kind, trig_cost) in enumerate([
                    (1, "gsat", True), (2, "gsat", True), (1, "sine", True), (1, "gsat", False),
                    (1, "rbf", True), (2, "pseudo_target_rbf", True), (1, "pseudo_target_rbf", False),
                    (2, "rbf", False)])]


@pytest.fixture(scope="module", params=cw.ROWS, ids=lambda r: f"{r[0]}-{r[1]:g}")
def cartpole_case(request):
    kind, c = request.param
    model, policy, cost, aug, m0, s0, H = cw.cartpole_workload(s0_scale=c, kind=kind)
    return policy, model, cost, aug, m0, s0, H


@pytest.mark.parametrize("grad", [True, False], ids=["J+dJ", "J"])
def test_cartpole_workload_compiled_equals_the_numpy_step(cartpole_case, grad):
    _assert_compiled_is_used(cartpole_case)
    c = _run(cartpole_case, grad, "c")
    for path in ("py", "np"):
        ej, eg = _errors(c, _run(cartpole_case, grad, path))
        assert ej <= J_RTOL, (path, ej)
        if grad:
            assert eg <= DJ_RTOL, (path, eg)
        else:
            assert c.grad is None


@pytest.mark.parametrize("seed,n_angles,kind,trig_cost", RANDOM_CASES)
@pytest.mark.parametrize("grad", [True, False], ids=["J+dJ", "J"])
def test_random_small_cases_compiled_equals_the_numpy_step(seed, n_angles, kind, trig_cost, grad):
    case = _random_case(seed, n_angles, kind, trig_cost)
    _assert_compiled_is_used(case)
    c = _run(case, grad, "c")
    for path in ("py", "np"):
        ref = _run(case, grad, path)
        ej, eg = _errors(c, ref)
        assert ej <= J_RTOL, (path, ej)
        np.testing.assert_allclose(c.means, ref.means, rtol=0, atol=1e-9 * np.abs(ref.means).max())
        np.testing.assert_allclose(c.covs, ref.covs, rtol=0, atol=1e-9 * np.abs(ref.covs).max())
        if grad:
            assert eg <= DJ_RTOL, (path, eg)


@pytest.fixture
def one_formula():
    """The kernel with one formula for every pair (no series forms, every off-diagonal pair in the ratio form):
    its per-pair choices (exact to ~1e-11 relative in J, but not smooth in theta) would otherwise show in central
    differences of J at step 1e-5 (1e-11 x J / 1e-5 ~ 1e-4 of dJ on the cart-pole)."""
    native_kernel.set_series(False)
    native_kernel.set_off_pair_form("ratio")
    yield
    native_kernel.set_series(None)
    native_kernel.set_off_pair_form(None)


def _central_differences(case, eps=1e-5):
    policy = case[0]
    theta = policy.get_theta()
    fd = np.empty_like(theta)
    try:
        for k in range(theta.size):
            e = np.zeros_like(theta)
            e[k] = eps
            policy.set_theta(theta + e)
            up = _run(case, False, "c").J
            policy.set_theta(theta - e)
            fd[k] = (up - _run(case, False, "c").J) / (2 * eps)
    finally:
        policy.set_theta(theta)
    return fd


@pytest.mark.parametrize("seed,n_angles,kind,trig_cost", [RANDOM_CASES[k] for k in (0, 2, 3, 4, 5, 6)])
def test_random_small_cases_compiled_dJ_matches_central_differences(seed, n_angles, kind, trig_cost, one_formula):
    case = _random_case(seed, n_angles, kind, trig_cost, H=8)
    c = _run(case, True, "c")
    fd = _central_differences(case)
    assert np.max(np.abs(c.grad - fd)) <= FD_RTOL * np.max(np.abs(fd))


def test_cartpole_compiled_dJ_matches_central_differences(one_formula):
    """The swinging linear policy at S0 = 0.1^2 I (its spread reaches the lengthscales), over 40 steps."""
    model, policy, cost, aug, m0, s0, H = cw.cartpole_workload(s0_scale=0.01, kind="swing")
    case = (policy, model, cost, aug, m0, s0, H)
    c = _run(case, True, "c")
    fd = _central_differences(case)
    assert np.max(np.abs(c.grad - fd)) <= FD_RTOL * np.max(np.abs(fd))


def test_refusal_falls_back_to_the_numpy_step(monkeypatch):
    """Where the C step refuses (here: forced), the trajectory is the numpy step's."""
    case = _random_case(0, 1, "gsat", True)
    monkeypatch.setattr(native_kernel.AugmentedStep, "trajectory", lambda self, *args: None)
    a = _run(case, True, "c")
    b = _run(case, True, "py")
    assert a.J == b.J and np.array_equal(a.grad, b.grad)


def _cartpole_congp_case(s0_scale):
    """settings_cp.m's policy (PseudoTargetRBFPolicy, 10 centres, gSat) on the cart-pole workload's GP."""
    from tic_pilco.benchmarks.cartpole import CartPoleScenario

    model, _, cost, aug, m0, _, H = cw.cartpole_workload(s0_scale=s0_scale)
    policy = CartPoleScenario().initial_policy(np.random.default_rng(3))
    theta = policy.get_theta()
    theta[-policy.n_basis:] *= 10.0                                   # targets N(0, 1): a policy that pushes
    policy.set_theta(theta)
    return policy, model, cost, aug, m0, s0_scale * np.eye(4), H


@pytest.mark.parametrize("s0_scale", [0.01, 1.0])
@pytest.mark.parametrize("grad", [True, False], ids=["J+dJ", "J"])
def test_cartpole_congp_policy_compiled_equals_the_numpy_step(s0_scale, grad):
    case = _cartpole_congp_case(s0_scale)
    step = propagation._compiled_augmented(case[0], case[1], case[3])
    assert step.spec[7] == 6                                          # pseudo-target RBF + gSat, in C
    c = _run(case, grad, "c")
    for path in ("py", "np"):
        ej, eg = _errors(c, _run(case, grad, path))
        assert ej <= J_RTOL, (path, ej)
        if grad:
            assert eg <= DJ_RTOL, (path, eg)


@pytest.mark.parametrize("k", [4, 5, 6, 7])
def test_rbf_policy_in_c_equals_its_python_moments_between_the_c_halves(k, monkeypatch):
    """The RBF policies' moments in C (rbf_presquash) against the same step with policy.moments (numpy) between
    the two C halves (AugmentedStep(policy_in_c=False)): the same arithmetic elsewhere, so to round-off."""
    case = _random_case(*RANDOM_CASES[k])
    c = _run(case, True, "c")
    original = native_kernel.AugmentedStep.__init__

    def python_policy(self, policy, model, augmentation, policy_in_c=True):
        original(self, policy, model, augmentation, policy_in_c=False)

    monkeypatch.setattr(native_kernel.AugmentedStep, "__init__", python_policy)
    step = propagation._compiled_augmented(case[0], case[1], case[3])
    assert step.spec[7] == 2
    p = _run(case, True, "c")
    ej, eg = _errors(c, p)
    assert ej <= 1e-12 and eg <= 1e-10, (ej, eg)
