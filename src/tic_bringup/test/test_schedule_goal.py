"""The rollout executor accepts a schedule policy (tic_msgs TYPE_SCHEDULE) only for a goal of the
schedule's own length: it calls its policy once per control step from step 0, so step k runs row k,
and a schedule shorter than the horizon would run out mid-rollout (in-process ROS, private Context)."""

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.action import GoalResponse  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from tic_bringup.executor_node import RolloutExecutor  # noqa: E402
from tic_bringup.policy_io import policy_to_msg  # noqa: E402
from tic_msgs.action import ExecuteRollout  # noqa: E402
from tic_pilco.policies import SchedulePolicy  # noqa: E402

pytestmark = pytest.mark.ros

LOWER, UPPER = np.array([0.2, 0.25, 0.3]), np.array([0.75, 0.8, 0.85])


def goal_of(rows: int, horizon: int) -> ExecuteRollout.Goal:
    commands = np.random.default_rng(rows).uniform(LOWER, UPPER, size=(rows, 3))
    goal = ExecuteRollout.Goal(horizon=horizon, dt=0.05, hold_time=0.5, reactive_enabled=True)
    goal.policy = policy_to_msg(SchedulePolicy(4, 3, LOWER, UPPER, commands), ["yaw", "f_thumb", "f_index", "f_middle"])
    return goal


def test_a_schedule_runs_only_a_goal_of_its_own_length(ros_context):
    node = RolloutExecutor(context=ros_context.context, parameter_overrides=[Parameter("record", value=False)])
    try:
        assert node._on_goal(goal_of(20, 21)) is GoalResponse.REJECT   # shorter than the horizon
        assert node._on_goal(goal_of(20, 19)) is GoalResponse.REJECT   # rows that would never be sent
        assert node._on_goal(goal_of(20, 20)) is GoalResponse.ACCEPT
    finally:
        node.destroy_node()
