"""Test-session set-up shared by every tier.

DDS isolation: each pytest session gets its own ROS_DOMAIN_ID and discovery stays on this
machine, so that parallel sessions (or a developer's running graph) never see each other.
Child processes started by tests inherit the environment.
"""

import os
import threading
import time

import pytest

_DOMAIN = str(int(os.environ.get("TIC_TEST_DOMAIN_ID", 1 + os.getpid() % 100)))
os.environ["ROS_DOMAIN_ID"] = _DOMAIN
# With the project's loopback Fast DDS profile (scripts/env.sh) the profile keeps DDS on 127.0.0.1 and
# the range must be SYSTEM_DEFAULT (LOCALHOST makes rmw_fastrtps add its built-in transport back).
_LOOPBACK_PROFILE = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", "").endswith("/fastdds_large_data.xml")
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT" if _LOOPBACK_PROFILE else "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# One BLAS thread: on this shared 2-core machine OpenBLAS's threads fight each other over the small
# matrix operations of the GP code (measured: tic_pilco's GP tests 15 s single-threaded vs 53 s with
# 2 threads under the same load). Must be set before numpy loads; an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def wait_for(predicate, timeout=5.0, period=0.01):
    """Poll predicate() until it is truthy or timeout [s] passes; returns its last value."""
    deadline = time.monotonic() + timeout
    value = predicate()
    while not value and time.monotonic() < deadline:
        time.sleep(period)
        value = predicate()
    return value


@pytest.fixture
def ros_context():
    """A private rclpy Context with a single-threaded executor spinning in a thread.

    Single-threaded on purpose: on this VM, rclpy's MultiThreadedExecutor delivers in-process
    messages at a few Hz while the other vCPU is idle (measured: 200 Hz published, 5-12 Hz received;
    about 180 Hz while the other core is busy), because every hand-off between its threads waits for
    an idle vCPU to wake. Tests call services and wait from the test thread, never inside callbacks.

    Yields an object with .context, .executor and .add(node); nodes added are destroyed and
    the context shut down at teardown, with bounded waits.
    """
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(_DOMAIN))
    executor = SingleThreadedExecutor(context=context)
    nodes = []

    class Handle:
        def __init__(self):
            self.context = context
            self.executor = executor

        def add(self, node):
            nodes.append(node)
            executor.add_node(node)
            return node

    thread = threading.Thread(target=executor.spin, daemon=True)
    handle = Handle()
    thread.start()
    try:
        yield handle
    finally:
        # Stop spinning and wait for the spin thread before destroying what it waits on.
        executor.shutdown(timeout_sec=2.0)
        thread.join(timeout=5.0)
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


@pytest.fixture
def wait():
    return wait_for
