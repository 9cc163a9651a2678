"""Whatever starts node processes stops them: on SIGINT, on SIGTERM and on its own death (issue 14).

A small supervisor (tic_bringup.launch.Graph inside a main wrapped by stops_cleanly, as the
experiment runner is) starts two real nodes. Before, SIGTERM ended the supervisor and left the
nodes running as orphans on the same ROS domain, and Ctrl-C ended with a KeyboardInterrupt
traceback. Every wait here is a bound, not a speed figure.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

pytestmark = pytest.mark.graph

_SUPERVISOR = """
import sys, time
from pathlib import Path
from tic_bringup.launch import Graph, stops_cleanly

@stops_cleanly("supervisor")
def main():
    with Graph(Path(sys.argv[1])) as graph:
        nodes = [graph.start("tic_bringup", "interface_echo", "echo"),
                 graph.start("tic_reactive", "reactive_node", "reactive")]
        print(" ".join(str(n.process.pid) for n in nodes), flush=True)
        while True:
            graph.check()
            time.sleep(0.1)

sys.exit(main())
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"            # a zombie has exited (its new parent may not have reaped it yet)


def _wait_gone(pids, timeout):
    deadline = time.monotonic() + timeout
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def _start(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", _SUPERVISOR, str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2, proc.communicate(timeout=10)
    # both nodes up (their logs say so) before the signal, so that they have handlers installed
    deadline = time.monotonic() + 30
    logs = [tmp_path / "logs" / "echo.log", tmp_path / "logs" / "reactive.log"]
    while not all(p.exists() and p.stat().st_size > 0 for p in logs) and time.monotonic() < deadline:
        time.sleep(0.1)
    return proc, pids


@pytest.mark.parametrize("sig, code, how", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGINT, 130, "SIGINT")])
def test_a_signal_to_the_supervisor_stops_every_node_and_says_so(tmp_path, sig, code, how):
    proc, pids = _start(tmp_path)
    try:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert proc.returncode == code, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("supervisor:")]
    assert len(lines) == 1 and how in lines[0], err
    assert "stopped the node processes echo, reactive" in lines[0] and "logs" in lines[0], lines
    assert _wait_gone(pids, 5.0) == [], "node processes outlived their supervisor"


def test_the_nodes_do_not_outlive_a_killed_supervisor(tmp_path):
    proc, pids = _start(tmp_path)
    try:
        proc.send_signal(signal.SIGKILL)          # no handler can run: the kernel's PDEATHSIG does
        proc.communicate(timeout=10)
        left = _wait_gone(pids, 10.0)
    finally:
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert left == [], "node processes outlived their SIGKILLed supervisor"
    for name in ("echo", "reactive"):             # they stopped through their SIGTERM path, cleanly
        assert "Traceback" not in (tmp_path / "logs" / f"{name}.log").read_text()
