"""A signal that lands while the main thread runs rclpy's own Python code leaves nothing half-built.

Seen in CI: SIGTERM raised Terminated between the first lines of a ``Task.__init__`` that a
MultiThreadedExecutor was running in the main thread; at exit the half-built Task's ``__del__``
printed "AttributeError: 'Task' object has no attribute '_exception'" with a traceback. The probe
builds rclpy Tasks in a loop, as an executor does, and is signalled at 30 different moments: no
object may be left half-built (Python's unraisable hook sees every failing ``__del__``) and every
signal must still stop the loop (the handler asks again until the main thread is in our code).
Before the fix 7 of these 30 signals left a half-built Task.
"""

import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

_PROBE = r"""
import gc, os, signal, sys, threading, time
from rclpy.task import Task
from tic_common.node_main import Terminated, install_signal_handlers, restore_sigterm_handler

unraisable = []
sys.unraisablehook = lambda u: unraisable.append(repr(u.exc_value))
previous = signal.getsignal(signal.SIGTERM)
install_signal_handlers()
stopped = 0
for trial in range(30):
    def send():
        time.sleep(0.005 + 0.0013 * trial)          # a different moment of the loop each time
        os.kill(os.getpid(), signal.SIGTERM)
    threading.Thread(target=send).start()
    try:
        while True:
            Task(lambda: None)
    except Terminated:
        stopped += 1
    gc.collect()
restore_sigterm_handler(previous)
print(stopped, len(unraisable), unraisable[:3])
"""


def test_sigterm_inside_rclpy_code_stops_the_loop_and_leaves_no_half_built_object():
    proc = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    stopped, unraisable, examples = proc.stdout.split(" ", 2)
    assert int(stopped) == 30, proc.stdout
    assert int(unraisable) == 0, f"half-built objects after a signal: {examples}"
    assert "Traceback" not in proc.stderr, proc.stderr
