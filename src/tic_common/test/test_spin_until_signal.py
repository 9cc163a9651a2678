"""run_node(..., rclpy_signal_handlers=False) with spin_until_signal: after SIGINT/SIGTERM the context is
still up and the executor still spins while the node's on_signal runs (the recorder drains its
subscriptions there), a second signal does not cut on_signal short, and the process exits with the
interrupted code and no traceback.

Whole processes (one signalled run_node each), with a real executor and a timer that counts its calls.
"""

import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

PROBE = r"""
import sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from tic_common.node_main import run_node, spin_until_signal


class Ticker(Node):
    def __init__(self):
        super().__init__("ticker")
        self.ticks = 0
        self.create_timer(0.01, self.tick)

    def tick(self):
        self.ticks += 1


def body(node):
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def on_signal():
        before = node.ticks
        print(f"on_signal context_ok={rclpy.ok()}", flush=True)
        time.sleep(1.0)          # the test sends a second signal meanwhile
        print(f"ticks_during_on_signal={node.ticks - before}", flush=True)
        print(f"context_ok_after_1s={rclpy.ok()}", flush=True)

    print("spinning", flush=True)
    return spin_until_signal(executor, on_signal)


sys.exit(run_node("ticker", Ticker, body, rclpy_signal_handlers=%(handlers)s, interrupted_code=130))
"""


def run_probe(signum, handlers=False):
    process = subprocess.Popen([sys.executable, "-c", PROBE % {"handlers": handlers}], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        deadline = time.monotonic() + 30.0
        for line in process.stdout:                 # bounded: the process is killed in finally
            lines.append(line.strip())
            if line.startswith("spinning"):
                time.sleep(0.3)
                process.send_signal(signum)
            if line.startswith("on_signal"):
                time.sleep(0.2)
                process.send_signal(signum)         # a second signal while on_signal runs
            if time.monotonic() > deadline:
                break
        process.wait(timeout=15)
    finally:
        if process.poll() is None:
            process.kill()
        err = process.stderr.read()
        process.stdout.close()
        process.stderr.close()
    return process.returncode, lines, err


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_on_signal_runs_with_the_context_up_and_the_executor_spinning(signum):
    code, lines, err = run_probe(signum)
    assert code == 130, (lines, err)
    assert "Traceback" not in err, err
    assert "on_signal context_ok=True" in lines and "context_ok_after_1s=True" in lines, lines
    ticks = [int(line.split("=")[1]) for line in lines if line.startswith("ticks_during_on_signal")]
    # 1 s of a 100 Hz timer; a saturated machine may run it late, never not at all
    assert ticks and ticks[0] >= 10, lines


def test_with_rclpy_handlers_the_context_goes_down_under_on_signal():
    # The contrast that motivates the option: rclpy's own handler shuts the context down, from its own
    # thread, so it may still be up when on_signal starts (seen under load) but is down 1 s later
    code, lines, err = run_probe(signal.SIGINT, handlers=True)
    assert code == 130, (lines, err)
    assert "Traceback" not in err, err
    assert "context_ok_after_1s=False" in lines, lines
