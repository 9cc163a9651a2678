"""GraphEnvironment.run_rollout trusts only an outcome the executor finished (in-process ROS tier).

Found running a row with an addition through the graph: the recorder refused the experiment name
'tic+prev_command_cup', the executor's action callback raised, rclpy aborted the goal with a default
result, and that result's outcome field (0 = IN_GOAL) made the learner count two empty rollouts as
in goal and the trial as learned. A goal that did not succeed is now an ABORTED rollout that names
what happened.
"""

import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.action import ActionServer  # noqa: E402
from rclpy.node import Node  # noqa: E402

from tic_bringup.graph_env import GraphEnvironment, GraphError  # noqa: E402
from tic_bringup.outcome import RolloutOutcome  # noqa: E402
from tic_bringup.rollout import RolloutSettings, Strategy  # noqa: E402
from tic_bringup.trial import RolloutRequest  # noqa: E402
from tic_msgs.action import ExecuteRollout  # noqa: E402
from tic_msgs.msg import RolloutOutcome as OutcomeMsg  # noqa: E402
from tic_pilco.policies import LinearPolicy  # noqa: E402


def _raising(goal_handle):
    raise ValueError("experiment name 'x+y' must start with a letter or digit")


def _aborting(goal_handle):
    result = ExecuteRollout.Result()
    result.outcome.outcome = OutcomeMsg.OUTCOME_ABORTED
    result.outcome.message = "tactile silent for 1.2 s at step 3 of 16"
    goal_handle.abort()
    return result


def _in_goal(goal_handle):
    result = ExecuteRollout.Result()
    result.outcome.outcome = OutcomeMsg.OUTCOME_IN_GOAL
    result.trajectory.dt = 0.25
    goal_handle.succeed()
    return result


@pytest.mark.ros
@pytest.mark.parametrize("execute, outcome, note", [
    (_raising, RolloutOutcome.ABORTED, "no result: the executor failed inside its callback"),
    (_aborting, RolloutOutcome.ABORTED, "ended aborted: tactile silent"),
    (_in_goal, RolloutOutcome.IN_GOAL, None),                   # the oracle: a finished goal is believed
])
def test_only_a_finished_goal_gives_its_outcome(ros_context, execute, outcome, note):
    server_node = ros_context.add(Node("fake_executor", context=ros_context.context))
    client_node = ros_context.add(Node("fake_learner", context=ros_context.context))
    server = ActionServer(server_node, ExecuteRollout, "execute_rollout", execute_callback=execute)
    try:
        env = GraphEnvironment(client_node, timeout=10.0)
        policy = LinearPolicy(4, 3, np.zeros(3), np.ones(3))
        request = RolloutRequest(Strategy.TIC, RolloutSettings(dt=0.25, horizon=1, hold_time=0.0), "x+y", 0, 1, {})
        record, got = env.run_rollout(policy, request)
        assert got is outcome
        if note is None:
            assert not any("ended" in n for n in record.notes)
        else:
            assert any(note in n for n in record.notes), record.notes
    finally:
        server.destroy()


@pytest.mark.ros
def test_a_missing_node_is_named_while_waited_for_and_when_given_up(ros_context, capfd):
    # a learner started before its graph (or without one node) said nothing for its whole timeout
    # In a namespace of its own: the relative "execute_rollout" then names no server of an earlier test
    # (one left in the graph was found in two fresh-clone runs, and answered nothing).
    client_node = ros_context.add(Node("lonely_learner", namespace=f"/lonely_{os.getpid()}",
                                       context=ros_context.context))
    env = GraphEnvironment(client_node, timeout=3.0)
    policy = LinearPolicy(4, 3, np.zeros(3), np.ones(3))
    request = RolloutRequest(Strategy.TIC, RolloutSettings(dt=0.25, horizon=1, hold_time=0.0), "x", 0, 1, {})
    with pytest.raises(GraphError, match="execute_rollout not available: is rollout_executor running"):
        env.run_rollout(policy, request)
    err = capfd.readouterr().err
    assert err.count("waiting for the execute_rollout action (up to 3 s, parameter timeout)") == 1, err
