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
import faulthandler, signal, sys, time
faulthandler.register(signal.SIGUSR1, all_threads=True)    # the test's diagnosis of a hang
# Ctrl-C as in a terminal: a test run started in the background (nohup, &) hands its children SIGINT
# ignored, and the supervisor then rightly ignores it (it hung the SIGINT case of a background run)
signal.signal(signal.SIGINT, signal.default_int_handler)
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


def _wchan(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/wchan").read_text() or "running"
    except OSError:
        return "gone"


def _signal_state(pid: int) -> dict:
    """The signal lines of /proc/<pid>/status and of each thread's (hexadecimal masks; SIGTERM is bit 15)."""
    def lines(path):
        try:
            return [line for line in Path(path).read_text().splitlines()
                    if line.split(":")[0] in ("ShdPnd", "SigPnd", "SigBlk", "SigIgn", "SigCgt", "Name")]
        except OSError:
            return ["gone"]
    return {"process": lines(f"/proc/{pid}/status"),
            **{t.name: lines(t / "status") for t in Path(f"/proc/{pid}/task").glob("*")}}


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
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            # Seen once in CI (2026-12-18, SIGINT): say where it hangs, not only that it does.
            alive = {pid: _wchan(pid) for pid in pids if _alive(pid)}
            proc.send_signal(signal.SIGUSR1)          # faulthandler: every thread's stack to stderr
            time.sleep(1.0)
            proc.kill()
            _, err = proc.communicate(timeout=10)
            pytest.fail(f"the supervisor did not exit within 60 s of {how}; nodes still alive (pid: kernel "
                        f"wait channel): {alive}; its stderr with its stacks:\n{err}")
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
        # which node, and where its threads wait in the kernel: the diagnosis of a node that hangs in its exit
        named = {pid: ("echo", "reactive")[pids.index(pid)] for pid in left}
        where = {named[pid]: sorted({(t / "wchan").read_text() for t in Path(f"/proc/{pid}/task").glob("*")
                                     if (t / "wchan").exists()}) for pid in left}
        # the signal's fate: pending for the process (ShdPnd) or a thread (SigPnd), blocked, caught, ignored;
        # and every thread's Python stack (run_node registers faulthandler on SIGUSR1)
        masks = {named[pid]: _signal_state(pid) for pid in left}
        for pid in left:
            os.kill(pid, signal.SIGUSR1)
        time.sleep(1.0 if left else 0.0)
        logs = {named[pid]: (tmp_path / "logs" / f"{named[pid]}.log").read_text()[-6000:] for pid in left}
    finally:
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert left == [], (f"node processes outlived their SIGKILLed supervisor: {where}; signal state: {masks}; "
                        f"their logs' ends: {logs}")
    for name in ("echo", "reactive"):             # they stopped through their SIGTERM path, cleanly
        text = (tmp_path / "logs" / f"{name}.log").read_text()
        assert "Traceback" not in text, text[-2000:]
        # and on the kernel's signal alone: their own watch of the supervisor (which sees the parent change
        # too) sent no second SIGTERM (one once landed in run_node's own except clause: a traceback)
        assert "is gone and no signal came" not in text, text[-2000:]


_PARENT_WITHOUT_PDEATHSIG = """
import os, subprocess, sys, time
from tic_bringup.cli import resolve_executable
from tic_common.node_main import SUPERVISOR_ENV
log = open(sys.argv[1], "w")
# as Graph.start, but without the kernel's parent-death signal: only the node's own watch can stop it
node = subprocess.Popen([str(resolve_executable("tic_bringup", "interface_echo")), "--ros-args", "-r", "__ns:=/orphan"],
                        stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                        env={**os.environ, SUPERVISOR_ENV: str(os.getpid())})
print(node.pid, flush=True)
time.sleep(600)
"""


def test_a_node_stops_itself_when_its_supervisor_is_gone_without_the_kernels_signal(tmp_path):
    log = tmp_path / "echo.log"
    proc = subprocess.Popen([sys.executable, "-c", _PARENT_WITHOUT_PDEATHSIG, str(log)], stdout=subprocess.PIPE,
                            text=True)
    pid = int(proc.stdout.readline())
    try:
        deadline = time.monotonic() + 30
        while not (log.exists() and "ready" in log.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "ready" in log.read_text(), log.read_text()
        proc.kill()
        proc.communicate(timeout=10)
        left = _wait_gone([pid], 10.0)
    finally:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
    text = log.read_text()
    assert left == [], f"the node outlived its supervisor by 10 s: {text[-2000:]}"
    assert f"its supervisor (pid {proc.pid}) is gone and no signal came: stopping" in text, text[-2000:]
    assert "SIGKILL" not in text and "Traceback" not in text, text[-2000:]     # its SIGTERM path stopped it


def test_only_a_supervisor_that_is_the_parent_is_watched(monkeypatch):
    from tic_common import node_main

    monkeypatch.setenv(node_main.SUPERVISOR_ENV, str(os.getppid()))
    assert node_main._supervisor_pid() == os.getppid()
    assert node_main.SUPERVISOR_ENV not in os.environ        # a process this one starts does not inherit it
    for other in (str(os.getpid()), "1", "", "x"):           # not our parent, init, unset, malformed
        monkeypatch.setenv(node_main.SUPERVISOR_ENV, other)
        assert node_main._supervisor_pid() is None


NODES = {"sim_hand": "tic_hand_driver", "hand_driver": "tic_hand_driver", "tracker": "tic_tracker",
         "reactive_node": "tic_reactive", "rollout_executor": "tic_bringup", "learner": "tic_bringup"}


@pytest.mark.slow   # six node start-ups side by side: 20-60 s on a loaded 2-core machine
def test_every_node_exits_on_sigterm_without_a_traceback(tmp_path):
    # the learner is the hard one: its main thread waits for the graph (here: forever, no graph),
    # and its executor spins in a second thread; before, it outlived SIGTERM, and once interrupted
    # it aborted at exit ("terminate called without an active exception", 134)
    from tic_bringup.cli import resolve_executable

    args = {"hand_driver": ["-p", f"hand_port:={tmp_path / 'h'}", "-p", f"fsr_port:={tmp_path / 'f'}"],
            "rollout_executor": ["-p", "record:=false"],
            "learner": ["-r", "__ns:=/alone", "-p", "timeout:=600.0"]}   # no graph: it keeps waiting
    procs = {}
    for name, package in NODES.items():
        log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 - the child owns it
        procs[name] = subprocess.Popen([str(resolve_executable(package, name)), "--ros-args", *args.get(name, [])],
                                       stdout=log, stderr=subprocess.STDOUT)
        log.close()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all((tmp_path / f"{n}.log").stat().st_size for n in NODES):
            time.sleep(0.1)
        time.sleep(1.0)
        alive = {n for n, p in procs.items() if p.poll() is None}
        assert alive == set(NODES), {n: (tmp_path / f"{n}.log").read_text()[-500:] for n in set(NODES) - alive}
        for proc in procs.values():
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
            time.sleep(0.1)
        hung = {n: p for n, p in procs.items() if p.poll() is None}
        if hung:
            # Seen once in CI (2026-12-22, the tracker): say where each one hangs, not only that it does
            # (run_node registers faulthandler on SIGUSR1: every thread's Python stack to the log)
            channels = {n: _wchan(p.pid) for n, p in hung.items()}
            for proc in hung.values():
                proc.send_signal(signal.SIGUSR1)
            time.sleep(2.0)
            pytest.fail(f"node(s) {sorted(hung)} still running 20 s after SIGTERM (kernel wait channel: {channels}); "
                        + "\n".join(f"--- {n}.log:\n{(tmp_path / f'{n}.log').read_text()[-6000:]}" for n in hung))
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    for name, proc in procs.items():
        text = (tmp_path / f"{name}.log").read_text()
        assert proc.returncode in (0, 130), f"{name}: exit {proc.returncode}\n{text[-1500:]}"
        assert "Traceback" not in text and "terminate called" not in text, f"{name}:\n{text[-1500:]}"
        # callbacks run after destroy_node (rclpy 7.1 leaves a MultiThreadedExecutor's pool running)
        assert "never retrieved" not in text, f"{name}:\n{text[-1500:]}"
