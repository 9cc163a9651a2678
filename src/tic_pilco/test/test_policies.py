"""Policies: analytic derivatives vs central finite differences, moments vs Monte Carlo, theta layout.

Tolerances. Finite differences: central, step 1e-6 along random directions (symmetric ones for the
covariance), compared with the analytic directional derivative to 1e-6 relative to the largest
entry (truncation error O(eps^2) ~ 1e-12, round-off ~ 1e-10). Monte Carlo: 2e5 samples; a
tolerance of 5 standard errors of the estimate (computed from the samples themselves).
"""

import numpy as np
import pytest

from tic_pilco.policies import LinearPolicy, PolicyKind, RandomActionPolicy, RBFPolicy, Squashing, policy_from_fields

D, F = 4, 3
LOWER, UPPER = [0.3, 0.3, 0.3], [0.9, 0.9, 0.9]
OFFSET = np.array([0.5, 2.0, 2.0, 2.0])
SCALE = np.array([0.7, 1.5, 2.0, 2.5])
N_MC = 200_000


def random_cov(rng, dim, scale):
    B = rng.standard_normal((dim, dim)) * scale
    return B @ B.T + 0.05 * scale ** 2 * np.eye(dim)


def make_policy(kind, rng):
    if kind == "linear":
        return LinearPolicy(D, F, LOWER, UPPER, state_offset=OFFSET, state_scale=SCALE).randomize(rng, 0.6)
    return RBFPolicy(D, F, LOWER, UPPER, n_basis=6, state_offset=OFFSET,
                     state_scale=SCALE).randomize(rng, log_lengthscale=0.2, weight_scale=1.0)


def directional_fd(fun, eps=1e-6):
    plus, minus = fun(eps), fun(-eps)
    return [(p - q) / (2 * eps) for p, q in zip(plus, minus, strict=True)]


@pytest.mark.parametrize("kind", ["linear", "rbf"])
def test_derivatives_match_finite_differences(kind):
    rng = np.random.default_rng(3)
    policy = make_policy(kind, rng)
    m = OFFSET + SCALE * rng.standard_normal(D) * 0.5
    s = random_cov(rng, D, 0.5) * np.outer(SCALE, SCALE)
    r = policy.moments(m, s)
    theta0 = policy.get_theta()
    dm = rng.standard_normal(D)
    ds = rng.standard_normal((D, D))
    ds = (ds + ds.T) * np.outer(SCALE, SCALE)
    dth = rng.standard_normal(theta0.size)

    def outs(mm, ss, th):
        q = policy.set_theta(th).moments(mm, ss)
        return q.M, q.S, q.C

    cases = {
        "m": (lambda e: outs(m + e * dm, s, theta0),
              (r.dM_dm @ dm, r.dS_dm @ dm, r.dC_dm @ dm)),
        "s": (lambda e: outs(m, s + e * ds, theta0),
              (np.einsum("fij,ij->f", r.dM_ds, ds), np.einsum("abij,ij->ab", r.dS_ds, ds),
               np.einsum("abij,ij->ab", r.dC_ds, ds))),
        "theta": (lambda e: outs(m, s, theta0 + e * dth),
                  (r.dM_dp @ dth, r.dS_dp @ dth, r.dC_dp @ dth)),
    }
    for name, (fun, analytic) in cases.items():
        numeric = directional_fd(fun)
        for label, fd, an in zip(("M", "S", "C"), numeric, analytic, strict=True):
            scale = max(np.abs(fd).max(), 1e-3)
            assert np.abs(fd - an).max() <= 1e-6 * scale, f"{kind} d{label}/d{name}"
    policy.set_theta(theta0)


def mc_moments(policy, m, s, rng, fn=None):
    X = rng.multivariate_normal(m, s, size=N_MC)
    U = policy(X) if fn is None else fn(X)
    Xc, Uc = X - X.mean(0), U - U.mean(0)
    cov_u = Uc.T @ Uc / N_MC
    cross = Xc.T @ Uc / N_MC
    # standard errors of each estimate (sample-based, no model assumption)
    se_mean = U.std(0) / np.sqrt(N_MC)
    se_cov = np.sqrt(np.var(Uc[:, :, None] * Uc[:, None, :], axis=0) / N_MC)
    se_cross = np.sqrt(np.var(Xc[:, :, None] * Uc[:, None, :], axis=0) / N_MC)
    return (U.mean(0), se_mean), (cov_u, se_cov), (cross, se_cross)


@pytest.mark.parametrize("cov_scale", [0.1, 0.5, 1.5])
def test_linear_policy_moments_match_monte_carlo(cov_scale):
    """For u~ = A x + b the sine moments and Stein's cross-covariance are exact: MC within 5 s.e."""
    rng = np.random.default_rng(11)
    policy = make_policy("linear", rng)
    m = OFFSET + 0.3 * SCALE
    s = random_cov(rng, D, cov_scale) * np.outer(SCALE, SCALE)
    r = policy.moments(m, s)
    (mean, se_m), (cov, se_c), (cross, se_x) = mc_moments(policy, m, s, rng)
    assert np.all(np.abs(r.M - mean) <= 5 * se_m + 1e-12)
    assert np.all(np.abs(r.S - cov) <= 5 * se_c + 1e-12)
    assert np.all(np.abs(r.C - cross) <= 5 * se_x + 1e-12)


@pytest.mark.parametrize("cov_scale", [0.1, 0.5, 1.5])
def test_rbf_pre_squash_moments_are_exact(cov_scale):
    """Before the sine, the RBF network's mean, covariance and input covariance are exact integrals."""
    rng = np.random.default_rng(5)
    policy = make_policy("rbf", rng)
    m_n = rng.standard_normal(D) * 0.3
    s_n = random_cov(rng, D, cov_scale)
    pre = policy._pre_squash_moments(m_n, s_n)
    (mean, se_m), (cov, se_c), (cross, se_x) = mc_moments(policy, m_n, s_n, rng, fn=policy._pre_squash_point)
    assert np.all(np.abs(pre.M - mean) <= 5 * se_m + 1e-12)
    assert np.all(np.abs(pre.S - cov) <= 5 * se_c + 1e-12)
    assert np.all(np.abs(pre.V - cross) <= 5 * se_x + 1e-12)


def test_rbf_squashed_moments_are_close_to_monte_carlo():
    """After the sine, the RBF output is not Gaussian before squashing, so the moments are PILCO's
    approximation: mean and covariance within 0.01 (actions span 0.6) at a moderate input spread,
    the cross-covariance (Stein's lemma, exact only for jointly Gaussian x, u~) within 0.03 per
    input standard deviation; exact as s -> 0."""
    rng = np.random.default_rng(8)
    policy = make_policy("rbf", rng)
    m = OFFSET + 0.2 * SCALE
    s = random_cov(rng, D, 0.3) * np.outer(SCALE, SCALE)
    r = policy.moments(m, s)
    (mean, _), (cov, _), (cross, _) = mc_moments(policy, m, s, rng)
    assert np.abs(r.M - mean).max() < 0.01
    assert np.abs(r.S - cov).max() < 0.01
    per_std = np.sqrt(np.diag(s))[:, None]
    assert np.abs((r.C - cross) / per_std).max() < 0.03
    tiny = policy.moments(m, 1e-10 * np.eye(D))
    np.testing.assert_allclose(tiny.M, policy(m), atol=1e-8)


def test_actions_stay_within_bounds():
    rng = np.random.default_rng(2)
    policy = LinearPolicy(D, F, LOWER, UPPER).randomize(rng, weight_scale=50.0)
    U = policy(rng.standard_normal((1000, D)) * 10)
    assert np.all(U >= np.array(LOWER) - 1e-12) and np.all(U <= np.array(UPPER) + 1e-12)
    assert U.min() < 0.31 and U.max() > 0.89        # large gains really saturate at both ends


def test_theta_layout_and_message_round_trip():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((F, D))
    b = rng.standard_normal(F)
    linear = LinearPolicy(D, F, LOWER, UPPER, A=A, b=b, state_offset=OFFSET, state_scale=SCALE)
    theta = linear.get_theta()
    np.testing.assert_array_equal(theta[:D], A[0])              # row-major A first
    np.testing.assert_array_equal(theta[-F:], b)
    rbf = make_policy("rbf", rng)
    theta = rbf.get_theta()
    np.testing.assert_array_equal(theta[:D], rbf.centres[0])
    np.testing.assert_array_equal(theta[6 * D:6 * D + D], rbf.log_lengthscales)
    x = OFFSET + rng.standard_normal((5, D))
    for policy in (linear, rbf):
        fields = policy.to_fields()
        assert fields["policy_type"] == policy.kind.value
        rebuilt = policy_from_fields(fields)
        np.testing.assert_array_equal(rebuilt(x), policy(x))
    random = policy_from_fields({"policy_type": "random", "state_dim": D, "action_dim": F,
                                 "action_lower": LOWER, "action_upper": UPPER, "seed": 7})
    assert random.kind is PolicyKind.RANDOM
    a = random(x[0])
    assert np.all((a >= 0.3) & (a <= 0.9))


def test_random_first_policy_is_reproducible_and_varied():
    p1 = make_policy("rbf", np.random.default_rng(9))
    p2 = make_policy("rbf", np.random.default_rng(9))
    p3 = make_policy("rbf", np.random.default_rng(10))
    np.testing.assert_array_equal(p1.get_theta(), p2.get_theta())
    assert not np.allclose(p1.get_theta(), p3.get_theta())
    r1 = RandomActionPolicy(D, F, LOWER, UPPER, seed=1)
    r2 = RandomActionPolicy(D, F, LOWER, UPPER, seed=1)
    np.testing.assert_array_equal(r1(np.zeros(D)), r2(np.zeros(D)))


def test_bad_input_is_rejected_with_a_message():
    policy = LinearPolicy(D, F, LOWER, UPPER)
    with pytest.raises(ValueError, match="theta of length 15"):
        policy.set_theta(np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        policy.set_theta(np.full(15, np.nan))
    np.testing.assert_array_equal(policy.get_theta(), np.zeros(15))   # the old theta is kept
    with pytest.raises(ValueError, match="must exceed action_lower"):
        LinearPolicy(D, F, [0.9] * 3, [0.3] * 3)
    with pytest.raises(ValueError, match=r"m \(4,\)"):
        policy.moments(np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="length n\\*\\(D\\+F\\)\\+D"):
        policy_from_fields({"policy_type": "rbf", "state_dim": D, "action_dim": F, "theta": [0.0] * 10,
                            "action_lower": LOWER, "action_upper": UPPER})


def test_fields_fill_a_policy_parameters_message():
    """to_fields() names exactly the fields of tic_msgs/PolicyParameters and round-trips through it."""
    msgs = pytest.importorskip("tic_msgs.msg")
    policy = make_policy("rbf", np.random.default_rng(12))
    msg = msgs.PolicyParameters(**policy.to_fields())
    assert msg.policy_type == msgs.PolicyParameters.TYPE_RBF
    fields = {name: getattr(msg, name) for name in policy.to_fields()}
    x = OFFSET + np.random.default_rng(13).standard_normal((4, D))
    np.testing.assert_array_equal(policy_from_fields(fields)(x), policy(x))


# --------------------------------------------------------------------------- issue 12: PILCO's gSat

def test_gsat_is_pilcos_saturation_and_the_default():
    # gSat.m: maxU * (9 sin u + sin 3u) / 8; at u = 1 with maxU = 2: 1.929 (the plain sine: 1.683)
    gsat = LinearPolicy(1, 1, -2.0, 2.0, b=[1.0])
    sine = LinearPolicy(1, 1, -2.0, 2.0, b=[1.0], squashing="sine")
    assert gsat.squashing is Squashing.GSAT
    assert gsat(np.zeros(1))[0] == pytest.approx(2.0 * (9 * np.sin(1.0) + np.sin(3.0)) / 8, rel=1e-15)
    assert gsat(np.zeros(1))[0] == pytest.approx(1.929, abs=5e-4)
    assert sine(np.zeros(1))[0] == pytest.approx(2.0 * np.sin(1.0), rel=1e-15)
    u = np.linspace(-10, 10, 2001)
    assert np.all(np.abs(LinearPolicy(1, 1, -2.0, 2.0, A=[[1.0]])(u[:, None])) <= 2.0)   # never beyond the bound
    with pytest.raises(ValueError, match="squashing must be one of"):
        LinearPolicy(1, 1, -2.0, 2.0, squashing="tanh")
    with pytest.raises(ValueError, match="cannot be sent"):
        sine.to_fields()


@pytest.mark.parametrize("kind", ["linear", "rbf"])
def test_gsat_moments_match_monte_carlo_and_finite_differences(kind):
    # Linear: u~ Gaussian, so the moments are exact (Monte Carlo 4e5 samples, 5 standard errors).
    # RBF: PILCO's Gaussian approximation of u~ (1 % of the action range allowed, as for the sine;
    # measured 0.3 %). Derivatives:
    # central differences, step 1e-6, 1e-6 of the largest entry.
    rng = np.random.default_rng(5)
    if kind == "linear":
        policy = LinearPolicy(3, 2, [-2, 0], [2, 1]).set_theta(rng.normal(size=8))
    else:
        policy = RBFPolicy(3, 2, [-2, 0], [2, 1], n_basis=4).randomize(rng, weight_scale=2.0)
    m = np.array([0.3, -0.2, 0.5])
    B = 0.3 * rng.normal(size=(3, 3))
    s = B @ B.T
    r = policy.moments(m, s)
    x = rng.multivariate_normal(m, s, size=400_000)
    u = policy(x)
    se = u.std(0) / np.sqrt(len(u))
    tol_m = 5 * se if kind == "linear" else 0.01 * (policy.action_upper - policy.action_lower)
    assert np.all(np.abs(r.M - u.mean(0)) <= tol_m)
    c = u - u.mean(0)
    if kind == "linear":
        prod = c[:, :, None] * c[:, None, :]
        assert np.all(np.abs(r.S - prod.mean(0)) <= 5 * prod.std(0) / np.sqrt(len(u)) + 1e-12)
        cross = (x - m)[:, :, None] * c[:, None, :]
        assert np.all(np.abs(r.C - cross.mean(0)) <= 5 * cross.std(0) / np.sqrt(len(u)) + 1e-12)
    h = 1e-6
    theta = policy.get_theta()
    for p in range(0, theta.size, 3):
        e = np.zeros_like(theta)
        e[p] = h
        up, down = policy.set_theta(theta + e).moments(m, s), policy.set_theta(theta - e).moments(m, s)
        policy.set_theta(theta)
        for name in ("M", "S", "C"):
            fd = (getattr(up, name) - getattr(down, name)) / (2 * h)
            np.testing.assert_allclose(getattr(r, f"d{name}_dp")[..., p], fd, atol=1e-6 * max(np.abs(fd).max(), 1e-3))
    V = np.array([[0.0, 1.0, 0.3], [1.0, 0.5, 0.0], [0.3, 0.0, -0.2]])
    for name in ("M", "S", "C"):
        fd = (getattr(policy.moments(m, s + h * V), name) - getattr(policy.moments(m, s - h * V), name)) / (2 * h)
        an = np.tensordot(getattr(r, f"d{name}_ds"), V, axes=([-2, -1], [0, 1]))
        np.testing.assert_allclose(an, fd, atol=1e-6 * max(np.abs(fd).max(), 1e-3))
        fd = np.stack([(getattr(policy.moments(m + h * e, s), name) - getattr(policy.moments(m - h * e, s), name))
                       / (2 * h) for e in np.eye(3)], axis=-1)
        np.testing.assert_allclose(getattr(r, f"d{name}_dm"), fd, atol=1e-6 * max(np.abs(fd).max(), 1e-3))


# --------------------------------------------------------------------------- issue 22: the open-loop schedule

def test_schedule_policy_returns_row_k_at_its_kth_call_and_round_trips():
    from tic_pilco.policies import SchedulePolicy, check_horizon

    rng = np.random.default_rng(22)
    commands = rng.uniform(LOWER, UPPER, size=(7, F))
    policy = SchedulePolicy(D, F, LOWER, UPPER, commands)
    assert policy.kind is PolicyKind.SCHEDULE and policy.horizon == 7
    fields = policy.to_fields()
    assert fields["policy_type"] == "schedule"
    # theta is the commands row-major: step k's F values at [k F, (k + 1) F)
    np.testing.assert_array_equal(np.asarray(fields["theta"])[3 * F:4 * F], commands[3])
    rebuilt = policy_from_fields(fields)
    assert isinstance(rebuilt, SchedulePolicy)
    states = rng.standard_normal((7, D))   # the state is ignored: open loop
    for k in range(7):
        np.testing.assert_array_equal(rebuilt(states[k]), commands[k])
        np.testing.assert_array_equal(policy(np.zeros(D)), commands[k])
    with pytest.raises(ValueError, match="7 steps are used up"):
        rebuilt(states[0])
    check_horizon(policy, 7)
    check_horizon(LinearPolicy(D, F, LOWER, UPPER), 3)   # a state policy runs any horizon
    for other in (6, 8):   # shorter and longer goals are both refused, naming both lengths
        with pytest.raises(ValueError, match=f"schedule policy of 7 steps cannot run a goal of horizon {other}"):
            check_horizon(policy, other)


def test_schedule_policy_refuses_commands_outside_the_bounds_or_of_the_wrong_shape():
    from tic_pilco.policies import SchedulePolicy

    good = np.tile(np.array(LOWER) + 0.1, (4, 1))
    bad = good.copy()
    bad[2, 1] = UPPER[1] + 1e-6
    with pytest.raises(ValueError, match=r"step 2's command .*entry 1.*outside action_lower"):
        SchedulePolicy(D, F, LOWER, UPPER, bad)
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="step 2's command .* is not finite"):
        SchedulePolicy(D, F, LOWER, UPPER, bad)
    with pytest.raises(ValueError, match="not a multiple of action_dim 3"):
        policy_from_fields({"policy_type": "schedule", "state_dim": D, "action_dim": F, "theta": [0.5] * 10,
                            "action_lower": LOWER, "action_upper": UPPER})
    with pytest.raises(ValueError, match="horizon >= 1"):
        SchedulePolicy(D, F, LOWER, UPPER, np.zeros((0, F)))
    with pytest.raises(ValueError, match="policy_type 'timed' is not one of"):
        policy_from_fields({"policy_type": "timed", "state_dim": D, "action_dim": F, "theta": [],
                            "action_lower": LOWER, "action_upper": UPPER})
    # the bounds themselves are allowed (the excitation clips to them)
    edge = np.vstack([LOWER, UPPER])
    np.testing.assert_array_equal(SchedulePolicy(D, F, LOWER, UPPER, edge)(None), LOWER)


def test_schedule_policy_through_a_policy_parameters_message():
    pytest.importorskip("tic_msgs.msg")
    from tic_bringup.policy_io import policy_from_msg, policy_to_msg
    from tic_msgs.msg import PolicyParameters
    from tic_pilco.policies import SchedulePolicy

    commands = np.random.default_rng(5).uniform(LOWER, UPPER, size=(5, F))
    msg = policy_to_msg(SchedulePolicy(D, F, LOWER, UPPER, commands), ["yaw", "f_thumb", "f_index", "f_middle"])
    assert msg.policy_type == PolicyParameters.TYPE_SCHEDULE
    rebuilt = policy_from_msg(msg, horizon=5)
    np.testing.assert_array_equal(np.array([rebuilt(None) for _ in range(5)]), commands)
    with pytest.raises(ValueError, match="of 5 steps cannot run a goal of horizon 6"):
        policy_from_msg(msg, horizon=6)
