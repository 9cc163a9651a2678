"""The trial loop: its protocol with a scripted environment, and a short real trial in-process
(the simulator model, the reactive controller, real ArUco tracking on rendered images, PILCO)."""

import json
import math
import types

import numpy as np
import pytest

from tic_bringup.outcome import GoalSpec, RolloutOutcome
from tic_bringup.rollout import RolloutBuffer, RolloutSettings, Strategy
from tic_bringup.trial import run_trial


class ScriptedEnv:
    """Plays back a list of outcomes; counts resets (a test double for the protocol only)."""

    def __init__(self, outcomes):
        self.outcomes = list(outcomes)
        self.resets = []

    def reset(self, operator_confirmed=False):
        self.resets.append(operator_confirmed)
        return np.full(3, 0.3), np.full(3, 0.9)

    def run_rollout(self, policy, request):
        outcome = self.outcomes.pop(0)
        buffer = RolloutBuffer(request.settings.dt)
        yaw = math.radians(70.0) if outcome is RolloutOutcome.IN_GOAL else 0.0
        buffer.add_state([0, 1, 1, 1], True, 0.0, 0)
        buffer.add_action(policy(np.zeros(4)), [0.5] * 3)
        buffer.add_state([yaw, 1, 1, 1], True, 0.0, 2)
        return buffer.finish(outcome is RolloutOutcome.SLIPPED), outcome


class CountingLearner:
    def __init__(self):
        self.updates = 0

    def initial_policy(self, bounds, rng):
        return lambda x: np.full(3, 0.5)

    def update(self, records, bounds):
        self.updates += 1
        assert len(records) == self.updates
        return lambda x: np.full(3, 0.6)

    def rollout_cost(self, record):
        return 1.0 - math.exp(-(record.final_yaw - math.radians(70)) ** 2)


def _run(outcomes, max_rollouts=11):
    env, learner = ScriptedEnv(outcomes), CountingLearner()
    result = run_trial(env, learner, Strategy.TIC, RolloutSettings(horizon=1), GoalSpec(), experiment="t",
                       object_name="cup", trial=0, seed=0, max_rollouts=max_rollouts, progress=lambda _: None)
    return result, env, learner


def test_learned_after_two_consecutive_goals():
    O = RolloutOutcome
    result, env, learner = _run([O.NOT_IN_GOAL, O.IN_GOAL, O.IN_GOAL])
    assert result.status == "learned"
    assert [r.outcome for r in result.rollouts] == ["NOT_IN_GOAL", "IN_GOAL", "IN_GOAL"]
    assert learner.updates == 2  # no update after the deciding rollout
    assert env.resets == [True, False, False]  # only the first reset is the operator's
    assert result.rollouts[1].cost == pytest.approx(0.0) and result.rollouts[0].reactions == 2


def test_slip_ends_the_trial_at_once():
    O = RolloutOutcome
    result, env, learner = _run([O.NOT_IN_GOAL, O.SLIPPED, O.IN_GOAL])
    assert result.status == "slipped" and len(result.rollouts) == 2 and env.outcomes == [O.IN_GOAL]


def test_not_learned_when_rollouts_run_out():
    result, _, learner = _run([RolloutOutcome.NOT_IN_GOAL] * 3, max_rollouts=3)
    assert result.status == "not learned" and learner.updates == 2


@pytest.mark.slow
def test_short_real_trial_in_process():
    from tic_experiment.sim_env import run_inprocess_trial

    args = types.SimpleNamespace(dt=0.25, horizon=8, hold_time=2.0, max_policy_iter=10, max_rollouts=2)
    result = run_inprocess_trial(args, "cup", Strategy.TIC, trial=0, seed=1000)
    assert result.status in ("learned", "not learned", "slipped")
    assert 1 <= len(result.rollouts) <= 2
    first = result.rollouts[0]
    # The paper's protocol: the first rollout is the randomly initialised linear policy, no update before it.
    assert first.policy_type == "linear" and first.update_seconds == 0 and 0.0 <= first.cost <= 1.0
    if len(result.rollouts) == 2:
        assert result.rollouts[1].policy_type == "linear" and result.rollouts[1].update_seconds > 0
    # pilco-matlab's per-step random actions are the addition random_actions_first.
    args.max_rollouts, args.additions = 1, ("random_actions_first",)
    result = run_inprocess_trial(args, "cup", Strategy.TIC, trial=0, seed=1000)
    assert result.rollouts[0].policy_type == "random"


def test_demo_summary_says_what_was_learned_and_where_the_files_are(tmp_path):
    from tic_bringup.trial import RolloutSummary, TrialResult
    from tic_experiment.demo_summary import summarise

    assert "no trial result" in summarise(tmp_path)
    result = TrialResult("tic_cup", "tic", "cup", 0, 1000, "learned", [
        RolloutSummary(i, "IN_GOAL", 0.05, yaw, 0, 0.1, 1.0, "linear") for i, yaw in ((1, 12.0), (2, 68.0), (3, 71.0))])
    (tmp_path / "tic_cup_trial00.json").write_text(result.to_json())
    (tmp_path / "recordings").mkdir()
    for i in range(3):
        (tmp_path / "recordings" / f"r{i}.mcap").write_bytes(b"")
    (tmp_path / "REPORT.md").write_text("x")
    (tmp_path / "costs_cup_tic.png").write_bytes(b"")
    text = summarise(tmp_path)
    assert "LEARNED the turn after 3 rollouts" in text and "12, 68, 71" in text
    assert "3 MCAP files" in text and str(tmp_path / "REPORT.md") in text and "costs_cup_tic.png" in text
    assert "tic on the cup" in text
    # a row with additions is named as the row, not as its strategy alone
    data = json.loads(result.to_json())
    data["additions"] = ["prev_command"]
    (tmp_path / "tic_cup_trial00.json").write_text(json.dumps(data))
    assert "tic+prev_command on the cup" in summarise(tmp_path)


def test_an_object_that_fell_between_rollouts_ends_the_trial_slipped_not_in_an_error():
    from tic_bringup.trial import ObjectDropped

    class DropsAfterFirst(ScriptedEnv):
        def reset(self, operator_confirmed=False):
            if self.resets:   # the re-grasp after rollout 1: the object fell during the update
                raise ObjectDropped("reset refused: the object was dropped")
            return super().reset(operator_confirmed)

    env, learner = DropsAfterFirst([RolloutOutcome.NOT_IN_GOAL] * 3), CountingLearner()
    result = run_trial(env, learner, Strategy.TIC, RolloutSettings(horizon=1), GoalSpec(), experiment="t",
                       object_name="cup", trial=0, seed=0, progress=lambda _: None)
    assert result.status == "slipped" and len(result.rollouts) == 1
    assert result.rollouts[0].outcome == "SLIPPED"
