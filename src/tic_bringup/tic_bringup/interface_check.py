"""Cross-process check of our interfaces over DDS: a topic, a service and an action of tic_msgs.

Two executables:
  interface_echo   serves: echoes `tactile` back on `reactive/state` (alpha_slip computed from the
                   forces so the reply depends on the request), answers `hand/reset_grasp`, and
                   executes `execute_rollout` goals with feedback and a trajectory result.
  interface_probe  exercises all three against a running echo, prints one JSON line with what it
                   measured and exits 0 on success, 1 on any failure or timeout.

Use it to check that two processes on this machine (or two machines) can talk with our types:
    ./tic run tic_bringup interface_echo &
    ./tic run tic_bringup interface_probe
"""

from __future__ import annotations

import json
import math
import sys
import time

import rclpy
from rclpy.action import ActionServer
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from tic_bringup.action_client import ThreadSafeActionClient
from tic_common.node_main import run_node
from tic_msgs.action import ExecuteRollout
from tic_msgs.msg import ReactiveState, Tactile
from tic_msgs.srv import ResetGrasp


def slip_coefficient(forces) -> float:
    """alpha_slip = exp(-||f||^2) (paper eq. 6) on raw newtons: enough for an echo check."""
    return math.exp(-sum(f * f for f in forces))


class InterfaceEcho(Node):
    def __init__(self):
        super().__init__("interface_echo")
        self._state_pub = self.create_publisher(ReactiveState, "reactive/state", 10)
        self.create_subscription(Tactile, "tactile", self._on_tactile, 10)
        self.create_service(ResetGrasp, "hand/reset_grasp", self._on_reset)
        self._action = ActionServer(self, ExecuteRollout, "execute_rollout", self._execute)
        self.get_logger().info("interface_echo ready (tactile -> reactive/state, hand/reset_grasp, execute_rollout)")

    def _on_tactile(self, msg: Tactile):
        out = ReactiveState()
        out.header = msg.header
        out.alpha_slip = slip_coefficient(msg.force)
        self._state_pub.publish(out)

    def _on_reset(self, request, response):
        response.success = bool(request.operator_confirmed)
        response.message = "confirmed" if request.operator_confirmed else "operator confirmation required"
        response.grasp_stroke = [0.5, 0.5, 0.5]
        return response

    def _execute(self, goal_handle):
        goal = goal_handle.request
        for step in range(goal.horizon):
            feedback = ExecuteRollout.Feedback(step=step, yaw=0.1 * step)
            goal_handle.publish_feedback(feedback)
        goal_handle.succeed()
        result = ExecuteRollout.Result()
        result.trajectory.length = goal.horizon
        result.trajectory.dt = goal.dt
        result.trajectory.states = [float(i) for i in range(goal.horizon + 1)]
        result.outcome.outcome = result.outcome.OUTCOME_NOT_IN_GOAL
        result.outcome.message = f"echo of a {goal.horizon}-step goal with policy '{goal.policy.policy_type}'"
        return result


class InterfaceProbe(Node):
    def __init__(self):
        super().__init__("interface_probe")
        self.replies: list[ReactiveState] = []
        self._tactile_pub = self.create_publisher(Tactile, "tactile", 10)
        self.create_subscription(ReactiveState, "reactive/state", self.replies.append, 10)
        self.reset_client = self.create_client(ResetGrasp, "hand/reset_grasp")
        self.action_client = ThreadSafeActionClient(self, ExecuteRollout, "execute_rollout")

    def spin_until(self, future_or_predicate, timeout: float):
        deadline = time.monotonic() + timeout
        done = future_or_predicate if callable(future_or_predicate) else future_or_predicate.done
        while not done() and time.monotonic() < deadline:
            rclpy.spin_once(self, timeout_sec=0.05)
        if not done():
            raise TimeoutError(f"no answer within {timeout} s")
        return None if callable(future_or_predicate) else future_or_predicate.result()

    def run(self, timeout: float) -> dict:
        report: dict = {}
        forces = [0.3, 0.4, 0.5]
        # Topic: publish until the echo's reply arrives (discovery takes a moment).
        deadline = time.monotonic() + timeout
        while not self.replies and time.monotonic() < deadline:
            msg = Tactile(force=forces)
            msg.header.stamp = self.get_clock().now().to_msg()
            self._tactile_pub.publish(msg)
            rclpy.spin_once(self, timeout_sec=0.1)
        if not self.replies:
            raise TimeoutError(f"no reactive/state echo within {timeout} s")
        report["topic_alpha_slip"] = self.replies[0].alpha_slip
        report["topic_expected"] = slip_coefficient(forces)
        # Service.
        if not self.reset_client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError("hand/reset_grasp not available")
        response = self.spin_until(self.reset_client.call_async(ResetGrasp.Request(operator_confirmed=True)), timeout)
        report["service_success"] = response.success
        # Action with feedback.
        if not self.action_client.wait_for_server(timeout_sec=timeout):
            raise TimeoutError("execute_rollout action server not available")
        feedback_steps: list[int] = []
        goal = ExecuteRollout.Goal(horizon=5, dt=0.2)
        goal.policy.policy_type = goal.policy.TYPE_LINEAR
        goal_handle = self.spin_until(
            self.action_client.send_goal_async(
                goal, feedback_callback=lambda f: feedback_steps.append(f.feedback.step)),
            timeout,
        )
        if not goal_handle.accepted:
            raise RuntimeError("execute_rollout goal rejected")
        result = self.spin_until(goal_handle.get_result_async(), timeout).result
        report["action_length"] = result.trajectory.length
        report["action_states"] = list(result.trajectory.states)
        report["action_message"] = result.outcome.message
        report["action_feedback_steps"] = feedback_steps
        return report


def echo_main() -> int:
    def body(node):
        rclpy.spin(node)
        return 0

    return run_node("interface_echo", InterfaceEcho, body)


def probe_main() -> int:
    def body(node):
        try:
            args = remove_ros_args(sys.argv)[1:]
            report = node.run(timeout=float(args[0]) if args else 15.0)
        except (TimeoutError, RuntimeError) as error:
            node.get_logger().error(f"interface check failed: {error}")
            return 1
        print(json.dumps(report), flush=True)
        return 0

    return run_node("interface_probe", InterfaceProbe, body)


if __name__ == "__main__":
    sys.exit(probe_main())
