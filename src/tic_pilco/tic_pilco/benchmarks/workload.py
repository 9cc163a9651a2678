"""The issue-12 workload: the size at which tic_pilco's speed is judged (benchmarks and tests only).

n transitions of the toy hand (tic_pilco.benchmarks.toy_hand) under uniform random strokes, in
rollouts of 40 steps: 4 states + 3 actions (D = 7) -> 4 state differences (E = 4). The prediction
around it: horizon 40, a linear policy, a saturating cost on the yaw, m0 = 0, S0 = 0.01 I. The GP is
built from fixed hyperparameters (those fitted on the 440-point set at commit 47920ab, stored in
test/fixtures/pilco_oracle.npz) so that timings at other n measure the prediction, not a fit.
"""

from __future__ import annotations

import numpy as np

from tic_pilco.benchmarks.toy_hand import ToyHand
from tic_pilco.costs import SaturatingCost
from tic_pilco.policies import LinearPolicy, RandomActionPolicy

SEED = 12
ROLLOUT_STEPS = 40
M0, S0 = np.zeros(4), 0.01 * np.eye(4)
# per output GP: [log l_1..log l_7, log sf, log sn] in original units (the 440-point fit of 47920ab)
LOG_HYP = np.array([
    [4.133168, 4.957565, 5.299784, 5.022961, 1.878436, 1.926942, 2.685882, 0.540854, -4.678370],
    [4.131287, 2.791323, 5.363062, 5.357461, -0.695295, 2.751845, 2.777833, 1.524498, -2.985731],
    [4.138122, 5.393963, 3.310799, 5.358100, 2.744924, -0.668934, 2.786363, 1.652743, -3.051587],
    [4.109518, 5.368790, 5.295108, 3.382844, 2.722532, 2.762174, -0.477891, 1.784644, -2.900536],
])


def workload_data(n_rollouts: int = 11, seed: int = SEED):
    """X (n, 7) = (state, action), Y (n, 4) = next state - state, n = n_rollouts x 40."""
    rng = np.random.default_rng(seed)
    hand = ToyHand()
    X, Y = [], []
    for k in range(n_rollouts):
        x0 = np.array([0.0, 1.0, 1.0, 1.0]) + rng.normal(0.0, [0.05, 0.2, 0.2, 0.2])
        xs, us = hand.rollout(RandomActionPolicy(4, 3, 0.3, 0.9, seed=seed * 100 + k), x0, ROLLOUT_STEPS, rng)
        X.append(np.hstack([xs[:-1], us]))
        Y.append(np.diff(xs, axis=0))
    return np.vstack(X), np.vstack(Y)


def workload_policy(rng=None) -> LinearPolicy:
    rng = np.random.default_rng(SEED) if rng is None else rng
    return LinearPolicy(4, 3, 0.3, 0.9, state_offset=[0.5, 3, 3, 3], state_scale=[0.5, 3, 3, 3]).randomize(rng, 0.5)


def workload_cost() -> SaturatingCost:
    return SaturatingCost(4, [0], [0.5], 0.5)
