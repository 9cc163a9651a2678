"""RolloutGate: one rollout at a time, from its goal's acceptance to the end of its execution (plain tier).

The window it closes: the rollout executor's lock was taken in the execute callback only, so a signal
between a goal's acceptance and that callback found no rollout running and the learner got no result.
"""

import threading
import time

from tic_bringup.rollout_gate import RolloutGate


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_an_accepted_goal_holds_the_gate_before_its_execution_begins():
    gate = RolloutGate()
    assert not gate.busy and gate.try_accept()
    assert gate.busy                     # the window: accepted, its execute callback not yet called
    assert not gate.try_accept()         # a second goal is refused, not queued behind the first
    assert not gate.wait_idle(0.05)


def test_wait_idle_returns_when_the_accepted_goal_has_run():
    gate = RolloutGate()
    assert gate.try_accept()
    ran = threading.Event()

    def execute():
        time.sleep(0.2)                  # the executor picks the task up late
        with gate.running():
            time.sleep(0.2)
            ran.set()

    threading.Thread(target=execute, daemon=True).start()
    assert gate.wait_idle(10.0)          # a signal in the window waits for the rollout's end
    assert ran.is_set() and not gate.busy
    assert gate.try_accept()             # and the next goal is accepted


def test_the_gate_opens_when_the_execution_fails():
    gate = RolloutGate()
    assert gate.try_accept()
    try:
        with gate.running():
            raise RuntimeError("the execute callback raised")
    except RuntimeError:
        pass
    assert not gate.busy and gate.wait_idle(0.0)


def test_an_acceptance_never_executed_lapses():
    clock = FakeClock()
    gate = RolloutGate(accept_lapse=10.0, clock=clock)
    assert gate.try_accept()
    clock.now = 9.9
    assert gate.busy and not gate.try_accept()
    clock.now = 10.1                     # rclpy lost the task: one lost goal does not refuse the rest
    assert not gate.busy and gate.try_accept()


def test_a_running_rollout_does_not_lapse():
    clock = FakeClock()
    gate = RolloutGate(accept_lapse=1.0, clock=clock)
    assert gate.try_accept()
    with gate.running():
        clock.now = 100.0
        assert gate.busy and not gate.try_accept()
    assert not gate.busy
