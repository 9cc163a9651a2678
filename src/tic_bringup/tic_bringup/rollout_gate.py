"""One rollout at a time, counted from the moment its goal is accepted (no rclpy here).

The rollout executor accepts a goal in its goal callback; rclpy runs the execute callback later, as a
task of the executor. A lock taken in the execute callback alone leaves a window between the two: a
signal there found "no rollout running", the node shut down at once, and the learner, whose goal had
been accepted, got no result. A second goal in that window was accepted too and waited for the lock.
RolloutGate closes the window: a goal holds the gate from its acceptance until its execute callback
ends. An acceptance whose execute callback never begins (rclpy shut down in between) lapses after
``accept_lapse`` seconds, so that one lost task cannot refuse every later goal.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

ACCEPT_LAPSE_S = 10.0   # [s] an accepted goal whose execution has not begun by then no longer holds the gate


class RolloutGate:
    def __init__(self, accept_lapse: float = ACCEPT_LAPSE_S, clock: Callable[[], float] = time.monotonic):
        self._accept_lapse = accept_lapse
        self._clock = clock
        self._changed = threading.Condition()
        self._accepted_at: float | None = None   # a goal accepted, its execution not begun
        self._running = False

    def _held(self) -> bool:
        """A goal runs, or one is accepted, not begun and not lapsed (call with the condition held)."""
        accepted_pending = self._accepted_at is not None and self._clock() - self._accepted_at < self._accept_lapse
        return self._running or accepted_pending

    @property
    def busy(self) -> bool:
        """A goal is accepted and not begun, or one is running."""
        with self._changed:
            return self._held()

    def try_accept(self) -> bool:
        """Take the gate for a new goal; False when another goal holds it."""
        with self._changed:
            if self._held():
                return False
            self._accepted_at = self._clock()
            return True

    @contextmanager
    def running(self) -> Iterator[None]:
        """Around the execute callback: the accepted goal runs, and the gate opens when it ends."""
        with self._changed:
            self._accepted_at = None
            self._running = True
        try:
            yield
        finally:
            with self._changed:
                self._running = False
                self._changed.notify_all()

    def wait_idle(self, timeout: float) -> bool:
        """Until no goal holds the gate (an accepted one has run and ended); False after timeout."""
        deadline = self._clock() + timeout
        with self._changed:
            while self._held():
                remaining = deadline - self._clock()
                if remaining <= 0:
                    return False
                # bounded waits: an acceptance lapses by the clock, not by a notification
                self._changed.wait(min(remaining, 0.05))
            return True
