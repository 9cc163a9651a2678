"""The end of a node process is bounded (tic_common.node_main.ExitWatchdog).

Seen once in CI: a tracker still running 20 s after SIGTERM, where it was stuck unknown. Each probe is a
node process (run_node as its main) whose end hangs at one stage; the oracle is the process table (it
ended, with which status) and its stderr (the stage named, the stuck thread's stack printed).
"""

import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

PROBE = r"""
import sys, threading, time
import tic_common.node_main as node_main
from rclpy.node import Node

node_main.EXIT_WATCHDOG_S = 1.0
node_main.EXIT_ALARM_MARGIN_S = 1
stage = sys.argv[1]


def never_ending_thread():
    while True:
        time.sleep(0.05)


def holds_the_interpreter():
    import ctypes
    ctypes.PyDLL(None).sleep(60)     # C code that keeps the GIL: no Python thread can run


class Probe(Node):
    def destroy_node(self):
        if stage == "destroy":
            while True:
                time.sleep(0.05)     # a shut-down of ours that never ends
        if stage == "gil":
            holds_the_interpreter()  # as a middleware teardown stuck in C without releasing the GIL
        return super().destroy_node()


def body(node):
    if stage == "exit":              # a non-daemon thread: the interpreter's exit waits for it
        threading.Thread(target=never_ending_thread, name="stuck").start()
    return 0 if stage != "clean" else 3


sys.exit(node_main.run_node("probe_exit", lambda: Probe("probe_exit"), body))
"""


def run_probe(stage):
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", PROBE, stage], capture_output=True, text=True, timeout=60)
    return proc.returncode, proc.stderr, time.monotonic() - start


def test_a_process_stuck_after_its_shut_down_ends_with_its_code_and_says_where():
    code, err, _ = run_probe("exit")
    assert code == 0, err                      # the shut-down had finished: the node's own code
    assert "still running 1 s after its shut-down began, stuck in the interpreter's exit" in err, err
    assert "never_ending_thread" in err, err   # the stuck thread's stack


def test_a_process_stuck_in_its_shut_down_ends_with_1():
    code, err, _ = run_probe("destroy")
    assert code == 1, err
    assert "stuck in its shut-down (destroy_node, rclpy.shutdown)" in err, err
    assert "destroy_node" in err, err


def test_an_interpreter_that_cannot_run_the_watchdog_is_ended_by_sigalrm():
    code, err, _ = run_probe("gil")
    assert code == -signal.SIGALRM, (code, err)
    assert "holds_the_interpreter" in err, err  # faulthandler's stacks before the default action


def test_a_process_that_ends_by_itself_is_not_touched():
    code, err, elapsed = run_probe("clean")
    assert code == 3, err
    assert "still running" not in err, err
    time.sleep(max(0.0, 2.5 - elapsed))        # past the watchdog and the alarm: nothing left behind
