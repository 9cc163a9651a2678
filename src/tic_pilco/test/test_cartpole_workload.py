"""The cart-pole workload of bench_pilco.py's section 7 (issue 25) is what it claims (no timing here)."""

import numpy as np
import pytest

from tic_pilco.benchmarks import cartpole_workload as cw
from tic_pilco.benchmarks.spread import max_input_spread
from tic_pilco.propagation import predict_trajectory


def test_data_sizes_and_determinism():
    X, Y = cw.cartpole_data()
    assert X.shape == (440, 6) and Y.shape == (440, 4)      # 11 rollouts x 40 steps; (x, v, dtheta, sin, cos, u)
    X2, Y2 = cw.cartpole_data()
    assert np.array_equal(X, X2) and np.array_equal(Y, Y2)
    assert not np.array_equal(X, cw.cartpole_data(seed=cw.SEED + 1)[0])
    np.testing.assert_allclose(X[:, 3] ** 2 + X[:, 4] ** 2, 1.0, atol=1e-12)
    assert np.all(np.abs(X[:, 5]) <= 10.0)
    # the data covers the swing: the pole passes the horizontal (cos theta < 0) in several rollouts
    swung = [np.min(X[40 * k:40 * (k + 1), 4]) < 0.0 for k in range(cw.N_ROLLOUTS)]
    assert sum(swung) >= 4


def test_stored_hyperparameters_are_the_fit_on_this_data():
    np.testing.assert_allclose(cw.fit_log_hyp(), cw.LOG_HYP, atol=1e-3)


@pytest.mark.parametrize("kind, c, low, high", [("random", 0.01, 0.0, 0.5), ("random", 1.0, 0.5, np.inf),
                                                ("swing", 0.01, 1.0, np.inf)])
def test_workload_sizes_and_spread(kind, c, low, high):
    model, policy, cost, aug, m0, s0, H = cw.cartpole_workload(s0_scale=c, kind=kind)
    summary = model._summary
    assert summary.support.shape == (440, 6) and summary.beta.shape == (4, 440) and H == 40
    assert policy.state_dim == 5 and policy.action_dim == 1 and s0.shape == (4, 4)
    np.testing.assert_allclose(s0, c * np.eye(4))
    traj = {}
    spread = max_input_spread(lambda: traj.setdefault("t", predict_trajectory(policy, model, cost, m0, s0, H,
                                                                               grad=False, augmentation=aug)))
    assert low < spread < high
    assert traj["t"].means.shape == (41, 4) and np.isfinite(traj["t"].J)
    # deterministic for the seed
    policy2 = cw.cartpole_workload(s0_scale=c, kind=kind)[1]
    assert np.array_equal(policy.get_theta(), policy2.get_theta())
