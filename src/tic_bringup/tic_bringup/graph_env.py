"""The trial's environment over the ROS graph: hand/reset_grasp and the execute_rollout action.

Used by the learner node; every wait is bounded and a missing node is named in the error.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

import numpy as np
from action_msgs.msg import GoalStatus
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from tic_bringup.action_client import ThreadSafeActionClient
from tic_bringup.outcome import RolloutOutcome
from tic_bringup.policy_io import policy_to_msg
from tic_bringup.rollout import FULL_STATE_NAMES, RolloutRecord
from tic_bringup.trial import ObjectDropped, RolloutRequest
from tic_msgs.action import ExecuteRollout
from tic_msgs.msg import GraspBounds
from tic_msgs.srv import ResetGrasp


class GraphError(RuntimeError):
    """A node of the graph did not answer in time (its name is in the message)."""


def _wait(future, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            raise GraphError(f"{what}: no answer within {timeout:.0f} s")
        time.sleep(0.01)
    return future.result()


QUIET_WAIT_S = 2.0    # [s] a wait for another node longer than this is logged (a graph starting up)


class GraphEnvironment:
    def __init__(self, node: Node, timeout: float = 30.0):
        self.node = node
        self.timeout = timeout
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._hold: np.ndarray | None = None
        self._bounds_event = threading.Event()
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(GraspBounds, "hand/grasp_bounds", self._on_bounds, latched)
        self._reset = node.create_client(ResetGrasp, "hand/reset_grasp")
        self._rezero = node.create_client(Trigger, "object/rezero")
        self._action = ThreadSafeActionClient(node, ExecuteRollout, "execute_rollout")

    def _wait_for(self, wait: Callable[[float], bool], what: str) -> bool:
        """wait(timeout) for another node, saying once what it waits for when that takes a while (a
        learner started before the graph, or with a node missing, is otherwise silent for the timeout)."""
        if wait(min(QUIET_WAIT_S, self.timeout)):
            return True
        if self.timeout <= QUIET_WAIT_S:
            return False
        self.node.get_logger().info(f"waiting for {what} (up to {self.timeout:.0f} s, parameter timeout)")
        return wait(self.timeout - QUIET_WAIT_S)

    @property
    def hold(self) -> np.ndarray | None:
        """The hold strokes of the latest hand/grasp_bounds (the command the hand holds after a reset)."""
        return None if self._hold is None else self._hold.copy()

    def _on_bounds(self, msg: GraspBounds):
        self._bounds = (np.array(msg.lower, dtype=float), np.array(msg.upper, dtype=float))
        self._hold = np.array(msg.hold, dtype=float)   # the command until a policy speaks
        self._bounds_event.set()

    def reset(self, operator_confirmed: bool = False):
        if not self._wait_for(lambda t: self._reset.wait_for_service(timeout_sec=t), "the hand/reset_grasp service"):
            raise GraphError("hand/reset_grasp not available: is sim_hand or hand_driver running?")
        self._bounds_event.clear()
        response = _wait(self._reset.call_async(ResetGrasp.Request(operator_confirmed=operator_confirmed)),
                         self.timeout, "hand/reset_grasp")
        if not response.success:
            if "dropped" in response.message:   # sim_hand / hand_driver: irreversible until an operator helps
                raise ObjectDropped(f"hand/reset_grasp refused: {response.message}")
            raise GraphError(f"hand/reset_grasp refused: {response.message}")
        if not self._bounds_event.wait(self.timeout) and self._bounds is None:
            raise GraphError("no hand/grasp_bounds after the reset: does the hand publish them?")
        # The operator set the object up: its yaw there is the reference of the trial. A re-grasp
        # between rollouts does not re-centre the object, so it is measured against that reference.
        if not operator_confirmed:
            return self._bounds
        if not self._wait_for(lambda t: self._rezero.wait_for_service(timeout_sec=t), "the object/rezero service"):
            raise GraphError("object/rezero not available: is the tracker running?")
        answer = _wait(self._rezero.call_async(Trigger.Request()), self.timeout, "object/rezero")
        if not answer.success:
            raise GraphError(f"object/rezero failed: {answer.message}")
        return self._bounds

    def run_rollout(self, policy, request: RolloutRequest):
        if not self._wait_for(lambda t: self._action.wait_for_server(timeout_sec=t), "the execute_rollout action"):
            raise GraphError("execute_rollout not available: is rollout_executor running?")
        goal = ExecuteRollout.Goal()
        goal.policy = policy_to_msg(policy, request.strategy.state_names)
        goal.horizon = request.settings.horizon
        goal.dt = request.settings.dt
        goal.hold_time = request.settings.hold_time
        goal.reactive_enabled = request.strategy.reactive_enabled
        goal.experiment, goal.trial, goal.rollout = request.experiment, request.trial, request.rollout
        goal.metadata_json = json.dumps(request.metadata)
        handle = _wait(self._action.send_goal_async(goal), self.timeout, "execute_rollout goal")
        if not handle.accepted:
            raise GraphError("execute_rollout rejected the goal (see the executor's log)")
        budget = self.timeout + request.settings.horizon * request.settings.dt + request.settings.hold_time
        response = _wait(handle.get_result_async(), budget, "execute_rollout result")
        result = response.result
        record = record_from_result(result)
        record.initial_command = None if self._hold is None else self._hold.copy()
        if response.status != GoalStatus.STATUS_SUCCEEDED:
            # An executor that failed inside its callback leaves a default result, whose outcome
            # field reads IN_GOAL (0): never trust an outcome the executor did not finish.
            record.notes.append(unfinished_rollout_note(response.status, result))
            return record, RolloutOutcome.ABORTED
        return record, RolloutOutcome(result.outcome.outcome)


def unfinished_rollout_note(status: int, result) -> str:
    names = {GoalStatus.STATUS_ABORTED: "aborted", GoalStatus.STATUS_CANCELED: "canceled"}
    said = result.outcome.message or "no result: the executor failed inside its callback (see its log)"
    return f"execute_rollout ended {names.get(status, f'with goal status {status}')}: {said}"


def record_from_result(result) -> RolloutRecord:
    traj = result.trajectory
    T, D = traj.length, len(FULL_STATE_NAMES)
    states = np.array(traj.states, dtype=float).reshape(-1, D) if traj.states else np.zeros((0, D))
    record = RolloutRecord(
        dt=traj.dt, states=states, actions=np.array(traj.actions, dtype=float).reshape(T, 3),
        applied=np.array(traj.applied, dtype=float).reshape(T, 3),
        reactive_energy=np.array(traj.reactive_energy, dtype=float),
        reactions=np.array(traj.reactions, dtype=int), yaw_detected=np.array(traj.yaw_detected, dtype=bool),
        slipped=result.outcome.outcome == RolloutOutcome.SLIPPED, final_yaw=result.outcome.final_yaw,
        slip_displacement=result.outcome.slip_displacement)
    record.notes.append(result.outcome.message)
    if result.outcome.recording:
        record.notes.append(f"recording: {result.outcome.recording}")
    return record
