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


_SPIN_WITHOUT_RCLPY_HANDLER = r"""
import os, signal, sys, threading, time
import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from tic_common.node_main import Terminated, install_signal_handlers

install_signal_handlers()
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)   # nobody shuts the context down
node = Node("probe_spinner")
node.create_timer(0.01, lambda: None)                        # the executor wakes every 10 ms
threading.Timer(0.5, os.kill, args=(os.getpid(), signal.SIGTERM)).start()
sent = time.monotonic() + 0.5
try:
    rclpy.spin(node)
    print("spin returned")
except Terminated:
    print(f"stopped {time.monotonic() - sent:.2f}")
finally:
    node.destroy_node()
    rclpy.shutdown()
"""


@pytest.mark.graph
def test_a_main_thread_that_never_leaves_rclpy_is_still_stopped():
    # Without rclpy's handler its spin never ends on its own: the deferral must give up (after
    # node_main.MAX_DEFERRAL_S, 1 s) and raise inside rclpy rather than leave the node running.
    proc = subprocess.run([sys.executable, "-c", _SPIN_WITHOUT_RCLPY_HANDLER], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("stopped "), (proc.stdout, proc.stderr)
    assert float(proc.stdout.split()[1]) >= 0.9, "raised before the deferral's bound: was it deferred at all?"
