"""ThreadSafeActionClient keeps the goal reply that rclpy's ActionClient drops when the executor's
thread takes it between sending the request and registering its future (tests/test_node_death.py
failed this way under load). The window is widened here on purpose: the request's send returns
only after the server's reply has had time to arrive and be taken by the spinning executor."""

import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.action import ActionClient, ActionServer  # noqa: E402
from rclpy.node import Node  # noqa: E402

from tic_bringup.action_client import ThreadSafeActionClient  # noqa: E402
from tic_msgs.action import ExecuteRollout  # noqa: E402

WINDOW = 0.3  # [s] between sending the goal request and registering its future


def _slow_registration(client):
    """Make send_goal_request return late, as a preempted caller thread would."""
    handle = client._client_handle
    original = handle.send_goal_request

    class SlowHandle:
        def __getattr__(self, name):
            return getattr(handle, name)

        def send_goal_request(self, request):
            sequence = original(request)
            time.sleep(WINDOW)   # the reply arrives and the executor thread takes it meanwhile
            return sequence

    client._client_handle = SlowHandle()


def _server(node):
    def execute(goal_handle):
        goal_handle.succeed()
        return ExecuteRollout.Result()

    return ActionServer(node, ExecuteRollout, "race_rollout", execute_callback=execute)


@pytest.mark.ros
@pytest.mark.parametrize("client_class, answered", [(ThreadSafeActionClient, True), (ActionClient, False)])
def test_goal_reply_taken_before_registration(ros_context, wait, client_class, answered):
    server_node = ros_context.add(Node("race_server", context=ros_context.context))
    client_node = ros_context.add(Node("race_client", context=ros_context.context))
    server = _server(server_node)
    client = client_class(client_node, ExecuteRollout, "race_rollout")
    try:
        assert client.wait_for_server(timeout_sec=10.0)
        _slow_registration(client)
        future = {}
        caller = threading.Thread(target=lambda: future.setdefault("goal", client.send_goal_async(
            ExecuteRollout.Goal())), daemon=True)
        caller.start()
        caller.join(timeout=10.0)
        done = wait(lambda: future["goal"].done(), 5.0)
        # rclpy's own client loses the reply (the oracle that the window is real); ours keeps it.
        assert bool(done) is answered
        if answered:
            assert future["goal"].result().accepted
    finally:
        client.destroy()
        server.destroy()
