"""run_node at the edges of a node process: bad ROS arguments and SIGTERM (whole-process tier).

Each test starts a small node process through tic_common.node_main.run_node, as every project
node's main does, and checks what a user or a supervisor sees: one line and exit 1 for bad input,
a prompt and clean exit on SIGTERM even while the main thread is busy computing.
"""

import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

pytestmark = pytest.mark.graph

_NODE = """
import sys
from rclpy.node import Node
from tic_common.node_main import run_node

def make():
    node = Node("probe_node")
    node.declare_parameter("rate", 1.0)
    print("ready", flush=True)
    timers = []
    def spinning():                  # once spinning: after run_node's start-up warnings
        timers.pop().cancel()
        print("spinning", flush=True)
    timers.append(node.create_timer(0.01, spinning))
    return node

def busy(node):
    # a learner optimising in its main thread: no spin, no chance for rclpy to stop it
    while True:
        sum(range(100000))

body = busy if sys.argv[1] == "busy" else None
sys.exit(run_node("probe_node", make, body))
"""


def _start(mode, *ros_args):
    return subprocess.Popen([sys.executable, "-c", _NODE, mode, "--ros-args", *ros_args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("ros_args, names", [
    (["--params-file", "{bad}"], "bad.yaml"),                 # malformed YAML: rcl refuses it in rclpy.init
    (["--params-file", "{missing}"], "missing.yaml"),         # no such file
    (["-p", "rate"], "-p rate"),                              # a -p rule without :=value
    (["-p", "rate:=fast"], "rate"),                           # wrong type for a declared parameter
])
def test_bad_ros_arguments_are_one_line_and_exit_1(tmp_path, ros_args, names):
    bad = tmp_path / "bad.yaml"
    bad.write_text("probe_node:\n  ros__parameters:\n    rate: [1.0, 2.0\n")
    args = [a.format(bad=bad, missing=tmp_path / "missing.yaml") for a in ros_args]
    proc = _start("spin", *args)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, (out, err)
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("[probe_node] error: ") and names in lines[0], err


def _sigterm_when_ready(proc, settle, ready="ready"):
    """SIGTERM once the node says `ready` (make_node has returned) or `spinning`; its stderr. A bounded
    wait, not a speed figure."""
    try:
        while (line := proc.stdout.readline()) and line.strip() != ready:
            pass
        assert line.strip() == ready
        time.sleep(settle)
        proc.send_signal(signal.SIGTERM)
        return proc.communicate(timeout=10)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.parametrize("mode", ["spin", "busy"])
def test_sigterm_stops_the_node_cleanly_even_when_its_main_thread_is_busy(mode):
    proc = _start(mode)
    err = _sigterm_when_ready(proc, 0.3)      # before, a busy main thread outlived SIGTERM indefinitely
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err


def test_a_parameter_the_node_does_not_have_is_named_in_a_warning():
    # ROS ignores it silently: a typo such as -p rtae:=2.0 would leave the default in force unseen
    proc = _start("spin", "-p", "rtae:=2.0", "-p", "rate:=3.0")
    err = _sigterm_when_ready(proc, 0.0, ready="spinning")   # the warning is given before the spin
    warnings = [line for line in err.splitlines() if "ignored parameter" in line]
    assert len(warnings) == 1 and "['rtae']" in warnings[0] and "rate" in warnings[0], err
    assert proc.returncode == 0



_HALF_BUILT = """
import gc, sys
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from tic_common import node_main

node_main._install_unraisable_filter()
node_main._install_unraisable_filter()        # idempotent: chained once

def half_built_executor():
    context = Context()
    rclpy.init(context=context)
    rclpy.shutdown(context=context)
    try:
        SingleThreadedExecutor(context=context)
    except Exception as error:
        assert "context is not valid" in str(error), error
    else:
        raise AssertionError("an executor was built on a shut-down context")
    gc.collect()

class Noisy:
    def __del__(self):
        raise RuntimeError("an unrelated failure in a finaliser")

if sys.argv[1] == "signalled":
    node_main._signalled.set()
half_built_executor()
Noisy()
gc.collect()
print("end", flush=True)
"""


@pytest.mark.parametrize("signalled", [False, True])
def test_a_signal_that_shuts_the_context_down_under_a_half_built_executor_leaves_no_traceback(signalled):
    """rclpy's Executor.__init__ raises on a context a signal shut down; the half-built object's __del__
    then raises AttributeError at garbage collection. run_node's filter drops exactly that one, once a
    signal was recorded; without a signal it is printed, and so is every other unraisable exception.
    (In a child process: pytest replaces sys.unraisablehook with its own.)"""
    out = subprocess.run([sys.executable, "-c", _HALF_BUILT, "signalled" if signalled else "quiet"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "end", (out.stdout, out.stderr)
    assert ("_sigint_gc" in out.stderr) is not signalled, out.stderr
    assert "an unrelated failure in a finaliser" in out.stderr


_SECOND_SIGNAL = """
import sys
import rclpy
from rclpy.node import Node
from tic_common import node_main

def body(node):
    node_main._signalled.set()                 # a first signal arrived and ended the body by an error
    raise ValueError("the interrupt surfacing from inside rclpy")

def second_signal(initialised):                # a second SIGTERM lands in run_node's except clause
    raise node_main.Terminated()

node_main._stopping = second_signal
code = node_main.run_node("probe_node", lambda: Node("probe_node"), body, interrupted_code=7)
print("code", code, "rclpy ok", rclpy.ok(), flush=True)
"""


def test_a_second_signal_in_run_nodes_own_except_clause_is_the_interrupt_not_a_traceback():
    # seen in CI: the supervisor's death reached a node twice (the kernel's SIGTERM, then its own watch's)
    proc = subprocess.run([sys.executable, "-c", _SECOND_SIGNAL], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "code 7 rclpy ok False" in proc.stdout, proc.stdout + proc.stderr    # the shut-down ran
