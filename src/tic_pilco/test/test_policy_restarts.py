"""PilcoLearner's policy_restarts: random starts beside the warm start, the lowest predicted J wins.

The plant is x' = x + 0.5 u, u in [-1, 1], learned by a real GP from random transitions; the cost is
saturating around x = 0.4. The warm start b = pi/2, A = 0 puts gSat at its maximum, where du/dA and
du/db are zero: a stationary point of J whose search cannot move (u = +1 at every step, x runs past the
target). A start in the squash's linear range can reach the target.
"""

import math

import numpy as np
import pytest

from tic_pilco.costs import SaturatingCost
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.pilco import PilcoLearner
from tic_pilco.policies import LinearPolicy

TARGET = 0.4
HORIZON = 8


def plant(x, u):
    return x + 0.5 * u


def learner(restarts: int, seed: int = 0) -> PilcoLearner:
    rng = np.random.default_rng(1)
    policy = LinearPolicy(1, 1, [-1.0], [1.0], A=np.zeros((1, 1)), b=np.array([math.pi / 2]))
    pilco = PilcoLearner(policy, SaturatingCost(1, [0], [TARGET], 0.2), lambda: GPDynamicsModel(n_restarts=0),
                         HORIZON, np.zeros(1), 1e-4 * np.eye(1), max_policy_iter=30, policy_restarts=restarts,
                         restart_rng=np.random.default_rng(seed))
    for _ in range(4):                           # random transitions over the reachable range
        x = [rng.uniform(-0.5, 0.5)]
        u = rng.uniform(-1.0, 1.0, size=(HORIZON, 1))
        for t in range(HORIZON):
            x.append(plant(x[-1], u[t, 0]))
        pilco.add_rollout(np.array(x)[:, None], u)
    pilco.fit_model()
    return pilco


def true_final_state(policy) -> float:
    x = 0.0
    for _ in range(HORIZON):
        x = plant(x, float(policy(np.array([x]))[0]))
    return x


def test_the_saturated_warm_start_is_a_stationary_point_its_search_keeps():
    pilco = learner(restarts=0)
    result = pilco.improve_policy()
    assert result.start == 0
    assert result.J == pytest.approx(result.J_initial, rel=1e-9, abs=1e-12)
    assert true_final_state(pilco.policy) == pytest.approx(HORIZON * 0.5, abs=1e-9)   # u = +1 throughout


def test_a_random_restart_leaves_it_and_the_lowest_J_wins():
    plain, restarted = learner(restarts=0), learner(restarts=2)
    stuck = plain.improve_policy()
    result = restarted.improve_policy()
    assert result.start in (1, 2)
    assert result.J < 0.5 * stuck.J                                     # far below the warm start's optimum
    assert result.J_initial == pytest.approx(stuck.J_initial, rel=1e-12)   # the report keeps the warm start's J
    assert np.array_equal(restarted.policy.get_theta(), result.theta)
    assert restarted.predict().J == pytest.approx(result.J, rel=1e-9)   # the winner's J is the policy's J
    assert abs(true_final_state(restarted.policy) - TARGET) < 0.1       # and on the true plant it gets there
    assert result.n_evaluations > stuck.n_evaluations                   # every search's evaluations counted


def test_restarts_are_reproducible_from_their_generator():
    a, b, c = learner(2, seed=5), learner(2, seed=5), learner(2, seed=6)
    ta, tb, tc = (x.improve_policy().theta for x in (a, b, c))
    assert np.array_equal(ta, tb)
    assert not np.array_equal(ta, tc)


def test_a_negative_restart_count_is_refused():
    with pytest.raises(ValueError, match="policy_restarts must be >= 0"):
        PilcoLearner(LinearPolicy(1, 1, [-1.0], [1.0]), SaturatingCost(1, [0], [TARGET], 0.2),
                     lambda: GPDynamicsModel(), HORIZON, np.zeros(1), np.eye(1), policy_restarts=-1)
