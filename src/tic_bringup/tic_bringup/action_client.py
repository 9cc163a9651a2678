"""An rclpy ActionClient that does not lose replies when it is called from another thread.

rclpy's ActionClient (Jazzy) sends a goal or result request and only then registers the future
that the reply completes (send_goal_async, _get_result_async). When the executor's thread takes
the reply in that window, execute() finds no pending request, logs "Ignoring unexpected goal
response. There may be more than one action server" and drops it: the caller then waits for a
reply that never comes. The learner and the tests call from their own thread while an executor
spins in another, and under load the window is a GIL switch (5 ms) wide: measured in CI-like runs
as a rollout goal unanswered for 60 s (tests/test_node_death.py). rclpy's service Client holds a
lock over the same two steps; this class does the same for actions.
"""

from __future__ import annotations

import threading

from rclpy.action import ActionClient


class ThreadSafeActionClient(ActionClient):
    """ActionClient whose request sending and reply handling are serialised by one lock."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._request_lock = threading.RLock()

    def send_goal_async(self, *args, **kwargs):
        with self._request_lock:
            return super().send_goal_async(*args, **kwargs)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    async def execute(self, taken_data):
        # The reply was taken already; looking up its request waits until the request is registered.
        with self._request_lock:
            return await super().execute(taken_data)
