"""The hand workloads of bench_pilco.py's section 7 (issue 25) are the learner's predictions (no timing here)."""

import math

import numpy as np

from tic_bringup.rollout import RolloutSettings
from tic_experiment.hand_workload import sized_prediction, trial_predictions


def test_trial_predictions_are_every_update_of_the_trial():
    snaps = trial_predictions(max_rollouts=3)
    assert 1 <= len(snaps) <= 2
    for k, p in enumerate(snaps):
        assert p.rollouts == k + 1 and p.dims == (7, 4) and p.horizon == RolloutSettings.horizon and p.carried == 0
        assert 0 < p.n <= RolloutSettings.horizon * p.rollouts
        assert np.isfinite(p.predict().J)
    again = trial_predictions(max_rollouts=3)
    assert np.array_equal(again[0].policy.get_theta(), snaps[0].policy.get_theta())


def test_sized_prediction_reaches_the_target_size():
    p = sized_prediction(n_target=40, horizon=5, max_policy_iter=2)
    # each rollout adds at most a horizon's transitions
    assert p.n >= 40 and p.rollouts >= math.ceil(40 / RolloutSettings.horizon) and p.dims == (7, 4) and p.horizon == 5
    assert np.isfinite(p.predict(grad=True).J)
