"""bench/speed_vs_pilco.py's export to pilco-matlab's terms is the same prediction problem (no Octave here).

The bench compares J and dJ with pilco-matlab's value.m; this checks the algebra it relies on, in our own
code only: the folded linear policy w x + b equals tic_pilco's A (x - offset) / scale + b before the
squashing, the centred action range with the GP's action column shifted gives the same moments, and the
gradient map from pilco's (w, b) back to theta is the transpose of the map theta -> (w, b) (pullback checked
on random directions).
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from tic_pilco.gp import GPDynamicsModel

BENCH = Path(__file__).resolve().parents[3] / "bench" / "speed_vs_pilco.py"


@pytest.fixture(scope="module")
def bench():
    if not BENCH.exists():
        pytest.skip(f"{BENCH} not in this checkout")
    spec = importlib.util.spec_from_file_location("speed_vs_pilco", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod                      # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", ["library-1", "cartpole-swing-0.01"])
def test_export_is_the_same_prediction_problem(bench, name):
    w = bench.WORKLOADS[name]()
    out = bench.to_pilco(w)
    pol, rng = w.policy, np.random.default_rng(3)
    x = rng.normal(size=(5, pol.state_dim)) * pol.state_scale + pol.state_offset
    ours = ((x - pol.state_offset) / pol.state_scale) @ pol.A.T + pol.b
    np.testing.assert_allclose(x @ out["w"].T + out["b"].ravel(), ours, rtol=1e-12, atol=1e-12)
    mid = 0.5 * (pol.action_upper + pol.action_lower)
    np.testing.assert_allclose(out["maxU"].ravel(), 0.5 * (pol.action_upper - pol.action_lower))
    # the GP on the shifted action column, at the shifted input, predicts what ours does
    shifted = GPDynamicsModel.from_hyperparameters(out["X"], out["Y"], out["hyp"].T, prior_mean="zero")
    F = pol.action_dim
    m = w.X[7].copy()
    s = 0.05 * np.diag(w.X.std(0) ** 2)
    m_shift = m.copy()
    m_shift[-F:] -= mid
    a, b = w.model.predict_moments(m, s, grad=False), shifted.predict_moments(m_shift, s, grad=False)
    np.testing.assert_allclose(b.M, a.M, rtol=1e-9, atol=1e-12 * np.abs(a.M).max())
    # S is a difference of terms of size |beta|^2 (its round-off ~1e-8 of its scale, test_moment_matching):
    # the shifted column changes the normalisation and so the rounding, nothing else
    np.testing.assert_allclose(b.S, a.S, rtol=0, atol=1e-8 * np.abs(a.S).max())


def test_gradient_map_is_the_pullback(bench):
    w = bench.WORKLOADS["library-1"]()
    pol, rng = w.policy, np.random.default_rng(4)

    def pilco_params(theta):
        pol.set_theta(theta)
        out = bench.to_pilco(w)
        return np.concatenate([out["w"].ravel(), out["b"].ravel()])

    theta0 = pol.get_theta().copy()
    F, D = pol.A.shape
    for _ in range(3):
        g_w, g_b = rng.normal(size=(F, D)), rng.normal(size=F)
        dtheta = rng.normal(size=theta0.size)
        # the map is affine in theta: its directional derivative is a difference, exact up to round-off
        dp = pilco_params(theta0 + dtheta) - pilco_params(theta0)
        lhs = float(np.concatenate([g_w.ravel(), g_b]) @ dp)
        rhs = float(bench.our_gradient_from_pilco(w, g_w, g_b) @ dtheta)
        assert rhs == pytest.approx(lhs, rel=1e-10)
    pol.set_theta(theta0)
