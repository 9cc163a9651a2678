"""A signal that lands while the main thread runs rclpy's own Python code leaves nothing half-built.

Seen in CI: SIGTERM raised Terminated between the first lines of a ``Task.__init__`` that the rollout
executor's MultiThreadedExecutor was running in the main thread; at exit the half-built Task's
``__del__`` printed "AttributeError: 'Task' object has no attribute '_exception'" with a traceback.
run_node now only records a signal that lands in rclpy's code (rclpy's handler has shut the context
down, which ends the spin) and returns ``interrupted_code``; a main thread that stays in rclpy's code
is interrupted after ``MAX_WAIT_FOR_RCLPY_S``; nothing is raised once the body has returned (a first
fix, reverted, raised a deferred interrupt in run_node's clean-up).

Tiers: the frame classification and the init error are plain Python (no context); the rest are
whole processes, one signalled run_node each (rclpy's default context cannot be initialised again
after a signal shut it down), with a real spinning executor.
"""

import contextlib
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.task import Task  # noqa: E402

from tic_common import node_main  # noqa: E402


def test_a_frame_of_rclpy_is_rclpy_and_our_code_is_ours_also_under_the_stdlib():
    seen = {}

    @contextlib.contextmanager
    def ours():
        frame = sys._getframe()
        seen["stdlib over ours"] = node_main._inside_rclpy(frame.f_back)   # contextlib's __enter__
        yield

    def callback():
        frame = sys._getframe()
        seen["our callback"] = node_main._inside_rclpy(frame)
        seen["its caller"] = node_main._inside_rclpy(frame.f_back)         # Task.__call__, rclpy's
        with ours():
            pass

    Task(callback)()
    assert seen == {"our callback": False, "its caller": True, "stdlib over ours": False}


def test_an_unexpected_error_in_rclpy_init_is_raised_not_taken_for_an_interruption(monkeypatch):
    # Before rclpy.init the context is not ok either; that once made any such error a silent exit 0.
    def broken_init(args, rclpy_signal_handlers=True):
        raise RuntimeError("Context.init() must only be called once")
    monkeypatch.setattr(node_main, "_init_quietly", broken_init)
    with pytest.raises(RuntimeError, match="only be called once"):
        node_main.run_node("probe", lambda: None, args=[])


# One round per process (rclpy's default context cannot be initialised again after a signal shut it
# down): run_node with a MultiThreadedExecutor spinning ten 0.1 ms timers in the main thread (it
# builds a Task per callback there, as the rollout executor does), SIGTERM at a different moment of
# the spin in every round. Every round must end in run_node's interrupted code, within a bounded
# time, with no interrupt raised inside rclpy's code (where the innermost frame of the interrupt's
# traceback is rclpy's: where a half-built object comes from; the old handler raised there in most
# rounds), no object left half-built (Python's unraisable hook sees every failing __del__) and no
# traceback.
_ROUND = r"""
import os, signal, sys, threading, time
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from tic_common.node_main import run_node

RCLPY = os.path.dirname(rclpy.__file__)
unraisable, sent, raised_in_rclpy = [], [], []
sys.unraisablehook = lambda u: unraisable.append(repr(u.exc_value))

def make():
    node = Node("probe_spinner")
    for _ in range(10):
        node.create_timer(0.0001, lambda: None)
    return node

def body(node):
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    threading.Timer(float(sys.argv[1]), lambda: (sent.append(time.monotonic()),
                                                 os.kill(os.getpid(), signal.SIGTERM))).start()
    try:
        executor.spin()
    except KeyboardInterrupt as error:          # (rclpy's own ExternalShutdownException is how a spin ends)
        tb, landed = error.__traceback__, None
        while tb is not None:                   # the innermost frame before the handler's own
            if not tb.tb_frame.f_code.co_filename.endswith("node_main.py"):
                landed = tb.tb_frame
            tb = tb.tb_next
        raised_in_rclpy.append(landed.f_code.co_filename.startswith(RCLPY))
        raise
    finally:
        executor.shutdown(timeout_sec=2.0)
    return 0

code = run_node("probe_spinner", make, body, interrupted_code=143)
import gc; gc.collect()
print(code, time.monotonic() - sent[0], sum(raised_in_rclpy), len(unraisable), unraisable[:3])
"""


@pytest.mark.graph
def test_sigterm_during_a_multithreaded_spin_ends_every_round_cleanly():
    results = []
    delays = [0.2 + 0.0037 * k for k in range(24)]
    for batch in range(0, len(delays), 3):         # three at a time: the 2 cores stay busy
        procs = [subprocess.Popen([sys.executable, "-c", _ROUND, str(d)], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for d in delays[batch:batch + 3]]
        for proc in procs:
            out, err = proc.communicate(timeout=60)
            results.append((proc.returncode, out, err))
    for returncode, out, err in results:
        assert returncode == 0, err
        code, stop_s, raised_in_rclpy, unraisable = out.split(" ", 3)
        assert code == "143", out                      # the round saw the signal
        assert float(stop_s) < 3.0, out                # bounded, not a speed figure
        assert raised_in_rclpy == "0", f"an interrupt raised inside rclpy's code: {out}"
        assert unraisable.startswith("0 "), f"half-built objects after a signal: {out}"
        assert "Traceback" not in err and "Exception ignored" not in err, err


# A body that stays in rclpy's code and never asks rclpy.ok(): only the fallback stops it. And a
# clean-up that outlasts the fallback's bound: nothing may be raised in it.
_STUCK = r"""
import os, signal, sys, threading, time
from rclpy.node import Node
from rclpy.task import Task
from tic_common import node_main
from tic_common.node_main import MAX_WAIT_FOR_RCLPY_S, run_node

class SlowToDestroy(Node):
    def destroy_node(self):
        time.sleep(2 * MAX_WAIT_FOR_RCLPY_S)    # the fallback timer, were it armed, would fire now
        print("destroyed", flush=True)
        return super().destroy_node()

def stuck(node):
    threading.Timer(0.2, os.kill, args=(os.getpid(), signal.SIGTERM)).start()
    sent = time.monotonic() + 0.2
    try:
        while True:
            Task(lambda: None)
    finally:
        print(f"left the loop after {time.monotonic() - sent:.2f}", flush=True)

def returns_after_signal(node):
    os.kill(os.getpid(), signal.SIGTERM)
    deadline = time.monotonic() + 2.0
    while node.context.ok() and time.monotonic() < deadline:
        node.get_clock().now()                  # rclpy's code, until the context is shut down
    return 0

class SlowToCollect:
    def __del__(self):
        until = time.monotonic() + 0.04     # busy, not asleep: a sleep would hand the timer thread the GIL
        while time.monotonic() < until:       # in here every time, and every interrupt would land here
            pass

def lost_in_del(node):
    threading.Timer(0.2, os.kill, args=(os.getpid(), signal.SIGTERM)).start()
    sent = time.monotonic() + 0.2
    try:
        while not node_main._signalled.is_set():
            Task(lambda: None)                  # rclpy's code: the signal is mostly recorded, not raised
        while True:                             # from here 80 % of the time is in a __del__, where an
            SlowToCollect()                     # interrupt is printed as "Exception ignored" and lost
            until = time.monotonic() + 0.01
            while time.monotonic() < until:
                Task(lambda: None)
    finally:
        print(f"left the loop after {time.monotonic() - sent:.2f}", flush=True)

body = {"stuck": stuck, "returns": returns_after_signal, "lost_in_del": lost_in_del}[sys.argv[1]]
print("code", run_node("probe_stuck", lambda: SlowToDestroy("probe_stuck"), body, interrupted_code=143))
"""


@pytest.mark.graph
@pytest.mark.parametrize("mode", ["stuck", "returns", "lost_in_del"])
def test_a_body_stuck_in_rclpy_is_stopped_and_the_clean_up_is_never_interrupted(mode):
    # lost_in_del: the forced interrupt is delivered until the body is left, never raised in a __del__;
    # delivered once, as before the fix, it was lost in the __del__ in most runs and the process looped
    # for ever (seen in CI in the "stuck" mode, where a collected Future's __del__ swallowed it)
    proc = subprocess.run([sys.executable, "-c", _STUCK, mode], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    assert "destroyed" in lines and "code 143" in lines, (proc.stdout, proc.stderr)
    if mode in ("stuck", "lost_in_del"):
        left = float(next(line for line in lines if line.startswith("left")).split()[-1])
        # the fallback's bound (0.5 s) plus load, not a speed figure; lost_in_del: plus deliveries that
        # meet the __del__ (each about 0.065 s apart, 80 % of them: 0.8^60 = 2e-6 to need more than 4 s)
        assert left < (3.0 if mode == "stuck" else 6.0), proc.stdout
        # (the fallback raises wherever the main thread is, possibly inside Task.__init__: a
        # half-built Task's __del__ may then print at exit; that is the residual risk of a loop
        # that never leaves rclpy's code, documented in docs/hardware.md)
    else:
        assert "Traceback" not in proc.stderr, proc.stderr



# rclpy's signal thread triggers the SIGINT guard condition of every executor and shuts the contexts
# down only after the last (rclpy/src/rclpy/signal_handler.cpp: trigger_guard_conditions, then
# shutdown_contexts), from C++: no on_shutdown callback wakes anything. An executor woken by the first
# trigger whose handler only records the signal finds its context still up and goes back to an
# unbounded wait; an idle node (a subscription only: the tracker without frames) then waited for ever
# (seen once in CI, a tracker still running 20 s after SIGTERM). That window is microseconds wide;
# here it is widened with real rclpy: 60 000 other executors, whose guard conditions rclpy triggers
# after the spinning one's and before the shut-down (measured: the context goes down 3-4 ms after the
# handler ran; the code before this fix hung in 5 runs of 5). run_node's fallback delivers the signal
# again; the spin then ends on the context that is down, through rclpy's ExternalShutdownException.
_LATE_SHUTDOWN = r"""
import os, signal, sys, threading, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String
from tic_common import node_main

marks, others = {}, []
_handle = node_main._Interrupts.handle
def handle(self, error, signum, frame):
    marks.setdefault("context_up_in_handler", rclpy.ok())
    return _handle(self, error, signum, frame)
node_main._Interrupts.handle = handle

_spin = rclpy.spin
def spin(node, executor=None):
    try:
        _spin(node, executor)
    except BaseException as error:
        marks["spin_ended_by"] = type(error).__name__
        raise
rclpy.spin = spin

def make():
    node = Node("probe_idle")
    node.create_subscription(String, "/probe_idle/nobody", lambda message: None, 1)
    rclpy.get_global_executor()          # the spinning executor's guard condition first in rclpy's list
    others.extend(SingleThreadedExecutor() for _ in range(60000))
    def send():
        marks["sent"] = time.monotonic()
        os.kill(os.getpid(), signal.SIGTERM)
    threading.Timer(0.3, send).start()
    return node

code = node_main.run_node("probe_idle", make, interrupted_code=143)
print(code, marks["context_up_in_handler"], marks.get("spin_ended_by"),
      "%.3f" % (time.monotonic() - marks["sent"]), flush=True)
# The 60000 executors exist only to widen the race window; collecting them at interpreter exit took
# longer than the exit watchdog allows at load 10+ (SIGALRM while "Garbage-collecting"). The exit
# path under test ended above; leave without that collection.
os._exit(0)
"""


@pytest.mark.graph
def test_an_idle_spin_ends_when_rclpy_shuts_the_context_down_after_the_executor_went_back_to_its_wait():
    raced = 0
    # Until the window was hit (the handler saw the context up): 8 of 10 runs hit it on an idle machine
    # (4-6 s each), 0 of 3 in one fresh-clone CI run beside other work; 8 tries leave a miss rate of
    # 0.2^8 at the idle rate, 0.4 % if only half the runs hit.
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", _LATE_SHUTDOWN], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)      # run_node registers faulthandler: the stacks to stderr
            time.sleep(1.0)
            proc.kill()
            out, err = proc.communicate()
            pytest.fail(f"the idle node still spins 60 s after SIGTERM:\n{err[-4000:]}")
        assert proc.returncode == 0, err
        code, context_up, ended_by, after_s = out.split()
        assert code == "143", (out, err)
        assert ended_by == "ExternalShutdownException", out   # the spin ended on the context, nothing raised in it
        # SIGNAL_AGAIN_S plus the teardown under load: bounded, not a speed figure
        assert float(after_s) < 5.0, out
        assert "Traceback" not in err, err
        raced += context_up == "True"
        if raced:
            break
    if not raced:
        # Every run above ended as it must (exit 143, the spin ended on the context, no traceback, in time);
        # only the interleaving this test is for was not produced, which depends on the machine's speed
        # and load (session 17: missed in all 8 beside a niced benchmark on a faster CPU). Not a pass of
        # the race, so not reported as one.
        pytest.skip("the handler never saw the context still up in 8 runs: the race window was not hit at this "
                    "load (each run's exit was checked)")


# The wake-up above is the same signal delivered again, not a new one: it is recorded wherever it
# lands. Here the first signal is recorded inside rclpy's wait, the spin ends, and the body goes on
# with 0.3 s of its own work (longer than SIGNAL_AGAIN_S, shorter than MAX_WAIT_FOR_RCLPY_S), which
# the wake-up must not cut short (before it was recorded only inside rclpy, it raised there).
_WORK_AFTER_SPIN = r"""
import os, signal, sys, threading, time
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from tic_common import node_main

first = []
_handle = node_main._Interrupts.handle
def handle(self, error, signum, frame):
    if not first:
        first.append(node_main._inside_rclpy(frame))
    return _handle(self, error, signum, frame)
node_main._Interrupts.handle = handle

def body(node):
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Timer(0.3, os.kill, args=(os.getpid(), signal.SIGTERM)).start()
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass
    t = time.monotonic()
    while time.monotonic() - t < 0.3:      # our own work after the spin, busy so it is never in rclpy
        pass
    print("work done", flush=True)
    return 0

code = node_main.run_node("probe_after_spin", lambda: Node("probe_after_spin"), body, interrupted_code=143)
print("code", code, "first_inside_rclpy", first[0], flush=True)
"""


@pytest.mark.graph
def test_the_wake_up_does_not_interrupt_the_bodys_own_work_after_its_spin_ended():
    for _ in range(3):                  # until the first signal landed in rclpy's wait (not in our loop)
        proc = subprocess.run([sys.executable, "-c", _WORK_AFTER_SPIN], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        lines = proc.stdout.split("\n")
        last = next(line for line in lines if line.startswith("code")).split()
        if last[3] == "True":
            break
    else:
        pytest.fail(f"the first signal never landed inside rclpy's wait: the case was not set up\n{proc.stdout}")
    assert "work done" in lines and last[1] == "143", (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
