"""tic_common.realtime: SCHED_FIFO for every thread of a node's process, a clear refusal, a fallback.

The probes run in subprocesses: a granted priority would otherwise make the whole pytest process
real-time. The oracle for "may this process have real-time priority" is the kernel itself, asked
through chrt(1), which shares no code with the module; refusal is forced with setpriv(1), which
drops CAP_SYS_NICE from the bounding set (root keeps no way to get it back), under RLIMIT_RTPRIO 0.
"""

import json
import os
import shutil
import subprocess
import sys

import pytest

from tic_common import realtime

_PROBE = r"""
import json, os, sys, threading
from tic_common import realtime

before = threading.Event(); stop = threading.Event()
def worker(evt):
    evt.set(); stop.wait(10)

started = threading.Event()
threading.Thread(target=worker, args=(started,), daemon=True).start()   # exists before the request
started.wait()
result = realtime.request_realtime(int(sys.argv[1]), lock_memory=sys.argv[2] == "lock")
later = threading.Event()
threading.Thread(target=worker, args=(later,), daemon=True).start()     # created after: inherits
later.wait()
policies = realtime.process_policies(os.getpid())
print(json.dumps({"outcome": result.outcome.value, "threads": result.threads, "message": result.message,
                  "locked": result.memory_locked,
                  "policies": {str(k): v for k, v in policies.items()}}))
stop.set()
"""


def _kernel_allows_fifo() -> bool:
    chrt = shutil.which("chrt")
    if chrt is None:
        pytest.skip("chrt(1) not installed: no independent check of what the kernel allows")
    return subprocess.run([chrt, "-f", "10", "true"], capture_output=True).returncode == 0


def _probe(priority: int, *prefix: str, lock: bool = False) -> dict:
    out = subprocess.run([*prefix, sys.executable, "-c", _PROBE, str(priority), "lock" if lock else "-"],
                         capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_priority_is_granted_to_every_thread_exactly_when_the_kernel_allows_it():
    allowed = _kernel_allows_fifo()
    result = _probe(20)
    fifo = {tid: tuple(p) == (os.SCHED_FIFO, 20) for tid, p in result["policies"].items()}
    if allowed:
        assert result["outcome"] == "granted", result["message"]
        assert "SCHED_FIFO 20" in result["message"] and result["threads"] >= 2
        # the threads before the request and the one created after it
        assert all(fifo.values()), result["policies"]
    else:
        assert result["outcome"] == "refused"
        assert not any(fifo.values())


def test_refusal_says_why_and_how_to_grant_and_leaves_every_thread_at_normal_priority():
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("setpriv(1) not installed: cannot take CAP_SYS_NICE away")
    prefix = (setpriv, "--bounding-set=-sys_nice", "--inh-caps=-sys_nice")
    # the oracle agrees that this process may not: chrt under the same restriction fails
    assert subprocess.run([*prefix, "chrt", "-f", "10", "true"], capture_output=True).returncode != 0
    result = _probe(50, "prlimit", "--rtprio=0", *prefix)
    assert result["outcome"] == "refused"
    message = result["message"]
    for needed in ("SCHED_FIFO 50 refused", "Operation not permitted", "ulimit -r is 0", "limits.conf",
                   "rtprio", "CAP_SYS_NICE", "--cap-add=SYS_NICE", "normal priority"):
        assert needed in message, (needed, message)
    assert all(tuple(p) == (os.SCHED_OTHER, 0) for p in result["policies"].values()), result["policies"]


def test_memory_lock_is_reported():
    if not _kernel_allows_fifo():
        pytest.skip("real-time priority refused here: mlockall is only tried once it is granted")
    result = _probe(10, lock=True)
    assert result["outcome"] == "granted"
    assert result["locked"] == ("memory locked (mlockall)" in result["message"])
    assert result["locked"] or "memory NOT locked" in result["message"]


def test_off_and_bad_priorities():
    policy = realtime.thread_policy()
    assert realtime.request_realtime(0).outcome is realtime.RealtimeOutcome.OFF
    assert realtime.thread_policy() == policy                   # off: nothing changed
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="outside 0..99"):
            realtime.request_realtime(bad)


def _node_threads(module: str, *ros_args: str, needle: str = "real-time priority") -> tuple[dict, str]:
    """Start a node's process, wait for its real-time log line, return its threads' policies and the line."""
    import signal
    import time
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 80))
    proc = subprocess.Popen([sys.executable, "-m", module, "--ros-args", *ros_args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline, line = time.monotonic() + 30.0, ""
        while time.monotonic() < deadline and needle not in line:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "the node exited before its real-time line"
        assert needle in line, "no real-time log line within 30 s"
        time.sleep(0.5)                                         # its executor and DDS threads are up
        policies = realtime.process_policies(proc.pid)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    return policies, line


@pytest.mark.graph
def test_reactive_node_process_runs_every_thread_at_the_priority_or_says_why_not():
    pytest.importorskip("rclpy")
    allowed = _kernel_allows_fifo()
    policies, line = _node_threads("tic_reactive.reactive_node")
    if allowed:
        assert "granted: SCHED_FIFO 50" in line, line
        assert len(policies) >= 3 and all(p == (os.SCHED_FIFO, 50) for p in policies.values()), policies
    else:
        assert "refused" in line and "limits.conf" in line, line
        assert all(p[0] == os.SCHED_OTHER for p in policies.values())
    policies, line = _node_threads("tic_reactive.reactive_node", "-p", "realtime_priority:=0")
    assert "off (realtime_priority 0)" in line
    assert all(p[0] == os.SCHED_OTHER for p in policies.values()), policies


_NICE_PROBE = r"""
import json, os, sys, threading
from tic_common import realtime

stop = threading.Event()
def worker(evt):
    evt.set(); stop.wait(10)

started = threading.Event()
threading.Thread(target=worker, args=(started,), daemon=True).start()   # exists before the request
started.wait()
result = realtime.request_nice(int(sys.argv[1]))
later = threading.Event()
threading.Thread(target=worker, args=(later,), daemon=True).start()     # created after: inherits
later.wait()
# the oracle: the kernel's own per-thread nice, field 19 of /proc/<pid>/task/<tid>/stat
nices = {}
for tid in os.listdir(f"/proc/{os.getpid()}/task"):
    stat = open(f"/proc/{os.getpid()}/task/{tid}/stat").read()
    nices[tid] = int(stat.rsplit(")", 1)[1].split()[16])
print(json.dumps({"outcome": result.outcome.value, "threads": result.threads, "message": result.message,
                  "nices": nices}))
stop.set()
"""


def _nice_probe(value: int, *prefix: str) -> dict:
    out = subprocess.run([*prefix, sys.executable, "-c", _NICE_PROBE, str(value)], capture_output=True, text=True,
                         timeout=60, env=dict(os.environ))
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_nice_goes_to_every_thread_exactly_when_the_kernel_allows_it():
    # the oracle for "may this process lower its nice value": nice(1) itself
    allowed = subprocess.run(["nice", "-n", "-10", "true"], capture_output=True, text=True).stderr == ""
    result = _nice_probe(-10)
    if allowed:
        assert result["outcome"] == "granted", result["message"]
        assert result["threads"] >= 2
        assert set(result["nices"].values()) == {-10}, result["nices"]   # before and after the request
    else:
        assert result["outcome"] == "refused"
        assert -10 not in result["nices"].values()


def test_a_refused_nice_says_why_and_how_to_grant_it():
    setpriv = shutil.which("setpriv")
    if setpriv is None or shutil.which("prlimit") is None:
        pytest.skip("setpriv(1) or prlimit(1) not installed: cannot take CAP_SYS_NICE away")
    prefix = ("prlimit", "--nice=0", setpriv, "--bounding-set=-sys_nice", "--inh-caps=-sys_nice")
    # the oracle agrees that this process may not: nice(1) under the same restriction complains
    assert subprocess.run([*prefix, "nice", "-n", "-10", "true"], capture_output=True, text=True).stderr != ""
    result = _nice_probe(-10, *prefix)
    assert result["outcome"] == "refused"
    for needed in ("nice -10 refused", "limits.conf", "CAP_SYS_NICE", "docs/hardware.md"):
        assert needed in result["message"], (needed, result["message"])
    assert -10 not in result["nices"].values(), result["nices"]


def test_nice_zero_and_bad_values():
    before = os.getpriority(os.PRIO_PROCESS, 0)
    assert realtime.request_nice(0).outcome is realtime.RealtimeOutcome.OFF
    assert os.getpriority(os.PRIO_PROCESS, 0) == before
    for bad in (-21, 20):
        with pytest.raises(ValueError, match="outside -20..19"):
            realtime.request_nice(bad)
