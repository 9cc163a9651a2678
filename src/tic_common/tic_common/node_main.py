"""One start-up and shut-down for every node process of the project.

    def main(args=None) -> int:
        return run_node("reactive_node", ReactiveNode, args=args, errors=(CalibrationError,))

``run_node`` gives every node the same behaviour at its edges:

* Bad input is one line on stderr and exit code 1, never a traceback: an invalid parameter
  (ValueError from the node's own checks, rclpy's ParameterException for a wrong type or a value
  outside the declared range), a malformed ``--params-file`` or ``-p`` rule (rcl refuses them in
  ``rclpy.init``, which is why the init is inside the try), an unreadable file (OSError), and
  whatever error types the node adds. The line names the node and what was wrong.
* SIGTERM (what ``timeout``, CI, a service manager or our own supervisor sends) stops the node
  like Ctrl-C, within a second even while the main thread computes: a Python handler installed
  before ``rclpy.init`` raises ``Terminated`` in the main thread; rclpy, which installs its own
  handler over it, calls ours first and shuts its context down from a thread of its own, a moment
  later (under load the context was still up in our handler; measured: a node busy in a loop
  outlived SIGTERM with rclpy's handler alone).
* While the body runs, a signal that lands in rclpy's own Python code (an executor building a
  ``Task``, taking a message) is only recorded: raising there can leave a half-built rclpy object
  whose ``__del__`` prints a traceback at exit (seen in CI). rclpy's handler shuts the context down,
  which ends its spin, and ``run_node`` then returns ``interrupted_code``. Should the main thread
  still be in the body ``SIGNAL_AGAIN_S`` later, the signal is delivered to it again (a wake-up,
  recorded wherever it lands, so the body's own work after its spin is not cut short): that wakes an
  executor that went back to an unbounded wait before the context went down (rclpy's signal thread
  wakes the executors first and shuts the contexts down after, and nothing wakes them then: an idle
  node, e.g. a tracker without frames, waited for ever; seen in CI, reproduced in
  test_signal_inside_rclpy.py). Should it still be there ``MAX_WAIT_FOR_RCLPY_S`` after the first
  signal (a loop that never asks ``rclpy.ok()``, rclpy's handler disabled), the signal is delivered
  again every ``SIGNAL_AGAIN_S`` and the interrupt raised wherever it is, until the body is left (one
  raised inside a ``__del__`` is lost: Python prints it as "Exception ignored"). Once the body
  has returned nothing is raised any more (the shut-down below must not be cut short).
* A node whose clean-up needs the middleware after a signal (the recorder: the messages DDS still holds
  for its subscriptions are the file's tail) runs with ``rclpy_signal_handlers=False``: rclpy's
  handlers are not installed, so a signal does not shut the context down, and its body uses
  ``spin_until_signal``: the executor spins in a thread, the main thread waits (a signal raises there,
  in our code), and the node's ``on_signal`` runs while the executor still takes messages, with
  further SIGINT/SIGTERM ignored (bounded by the node's own timeout; our supervisor escalates to
  SIGKILL after 10 s per signal).
* Shut-down (destroy the node, rclpy.shutdown) runs once, with further SIGINT/SIGTERM ignored so
  that a second signal cannot cut it short with a traceback (our supervisor escalates to SIGKILL);
  the previous handlers are restored afterwards.
* The end of a node process is bounded: when run_node is the process's own main (``args`` None, the
  main thread: what ``ros2 run`` starts), an exit watchdog starts with the shut-down. A process still
  alive ``EXIT_WATCHDOG_S`` later (seen once in CI: a tracker that never ended after SIGTERM, 20 s)
  prints one line naming the stage it is stuck in, every thread's Python stack, and exits: with the
  node's own code when its shut-down had finished (stuck in the interpreter's exit, e.g. the
  middleware's teardown), with 1 when it was stuck in the shut-down itself. Should the interpreter be
  too far into its exit to run that thread, SIGALRM ``EXIT_ALARM_MARGIN_S`` later ends the process
  (exit status 142, with faulthandler's stacks if it can still print them).

A node started by our supervisor (``tic_bringup.launch.Graph``, which sets ``TIC_SUPERVISOR_PID``) also
watches that its supervisor is still its parent (``watch_supervisor``): the kernel's parent-death SIGTERM is
the first line, this the second (SIGTERM to itself, SIGKILL ``ORPHAN_KILL_S`` later).

A node that hangs can be asked where: ``kill -USR1 <pid>`` writes every thread's Python stack to its
stderr (``faulthandler``, which works while the main thread is blocked inside C++, e.g. in rclpy's wait);
the node goes on running.

Every ``--params-file`` is read before rcl sees it (``tic_common.parameters.check_params_files``), so
a malformed one is named with the place that is wrong.

Exit codes: 0 after a normal end or a signal (``interrupted_code`` to change it), 1 for bad input
(``bad_input_code``; the recording tools use 2), or what ``body`` returns.
"""

from __future__ import annotations

import enum
import faulthandler
import os
import random
import re
import signal
import sys
import sysconfig
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

from tic_common import realtime
from tic_common.parameters import check_params_files

RCLError = _rclpy.RCLError      # raised by rclpy.init for malformed ROS arguments and parameter files


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: stop like Ctrl-C (a KeyboardInterrupt, so every handler of it applies)."""


# Set by our handlers: a signal arrived. An interrupt raised while rclpy was inside C++ (taking a
# message, building its Python object) can surface as another exception, e.g. pybind11's
# "RuntimeError: Unable to convert call argument '0' to Python object", before the context is shut
# down; after a signal every exception is treated as the interrupt it is.
_signalled = threading.Event()


SIGNAL_AGAIN_S = 0.1          # [s] a signal recorded inside rclpy's code is delivered again after this
MAX_WAIT_FOR_RCLPY_S = 0.5    # [s] a signal recorded inside rclpy's code is raised after this
EXIT_WATCHDOG_S = 5.0         # [s] from the start of the shut-down to the process's end (supervisor: SIGKILL at 10 s)
EXIT_ALARM_MARGIN_S = 3       # [s] after the watchdog: SIGALRM, for an interpreter too far in its exit

_RCLPY_DIR = os.path.dirname(rclpy.__file__) + os.sep
_STDLIB_DIR = os.path.realpath(sysconfig.get_paths()["stdlib"]) + os.sep


class _Phase(enum.Enum):
    OUTSIDE = "outside run_node"      # a signal raises where it lands (our supervisor, a test)
    BODY = "make_node and the body"   # inside rclpy's code: record it, let the context end the spin
    CLEANUP = "destroy and shutdown"  # nothing is raised: the shut-down runs to its end


class _Interrupts:
    """What the handlers do, by run_node's phase; the phase is the main thread's (the handlers run
    there), the lock guards it against the fallback timer's thread."""

    def __init__(self):
        # Reentrant: a second signal can run its handler in the main thread while that thread holds
        # the lock (in the first handler, or in enter()); a plain Lock would deadlock it there.
        self.lock = threading.RLock()
        self.phase = _Phase.OUTSIDE
        self.forced = False                     # the timer fired: raise wherever the main thread is
        self.waking = False                     # the next signal is the timer's wake-up, not a new one
        self.timer: threading.Timer | None = None

    def enter(self, phase: _Phase) -> None:
        with self.lock:
            self.phase, self.forced, self.waking = phase, False, False
            timer, self.timer = self.timer, None
        if timer is not None:
            timer.cancel()

    def handle(self, error: type[KeyboardInterrupt], signum: int, frame) -> None:
        _signalled.set()
        with self.lock:
            phase, forced = self.phase, self.forced
            # the wake-up is recorded wherever it lands: it repeats a signal already recorded, and
            # raising it in our code would cut short what the body does after its spin ended
            if phase is _Phase.BODY and forced and (_in_run_node(frame) or _in_finaliser(frame)):
                # the body has ended (an earlier forced interrupt left it): not again; or the main
                # thread runs a __del__, where a raise is printed as "Exception ignored" and lost:
                # the next delivery comes SIGNAL_AGAIN_S later
                return
            if phase is _Phase.BODY and not forced and (self.waking or _inside_rclpy(frame)):
                self.waking = False
                if self.timer is None:
                    self.timer = threading.Timer(SIGNAL_AGAIN_S, self._force, args=(signum,))
                    self.timer.daemon = True
                    self.timer.start()
                return
        if phase is _Phase.CLEANUP:
            return
        raise error()

    def _force(self, signum: int) -> None:
        # First wake the main thread: rclpy's signal thread triggers every executor's SIGINT guard
        # condition and only then shuts the contexts down, from C++ (no on_shutdown callback runs).
        # An executor that took the wake-up, found its context still up and went back to an
        # unbounded wait in between is woken by nothing else (an idle node: no timer, no message;
        # seen in CI, a tracker still running 20 s after SIGTERM). The signal delivered again to
        # the main thread wakes every wait (rclpy's handler triggers the guard conditions again, a
        # blocking call returns with EINTR); its handler records it wherever it lands (``waking``),
        # and the spin ends on the context that is now down.
        # (sent under the lock: the main thread cannot leave the body, and later restore a default
        # action that would kill the process, before the signal is delivered)
        with self.lock:
            if self.phase is not _Phase.BODY:
                return
            self.waking = True
            signal.pthread_kill(threading.main_thread().ident, signum)
        time.sleep(MAX_WAIT_FOR_RCLPY_S - SIGNAL_AGAIN_S)
        # still in rclpy's code (a loop that never asks rclpy.ok(), rclpy's handler disabled): the
        # signal again, and this time its handler raises wherever the main thread is. Repeated until
        # the body is left: an interrupt raised inside a __del__ (a Future collected in the loop) is
        # printed as "Exception ignored" and lost, and the loop goes on (seen in CI: a body that
        # builds Tasks in a loop outlived the single forced signal for 60 s)
        while True:
            with self.lock:
                if self.phase is not _Phase.BODY:
                    return
                self.forced = True
                signal.pthread_kill(threading.main_thread().ident, signum)
            # jittered: a body whose loop has a period near SIGNAL_AGAIN_S must not be met at the same
            # point (a __del__) every time
            time.sleep(SIGNAL_AGAIN_S * random.uniform(0.3, 1.0))


_interrupts = _Interrupts()


def _is_rclpy(frame) -> bool:
    return frame.f_code.co_filename.startswith(_RCLPY_DIR)


def _is_stdlib(frame) -> bool:
    return os.path.realpath(frame.f_code.co_filename).startswith(_STDLIB_DIR)


def _inside_rclpy(frame) -> bool:
    """The innermost frame that is not the standard library's (rclpy calls threading, inspect,
    enum, ...) belongs to rclpy. A callback of ours that rclpy runs is ours: it may be interrupted."""
    while frame is not None and _is_stdlib(frame) and not _is_rclpy(frame):
        frame = frame.f_back
    return frame is not None and _is_rclpy(frame)


def _in_run_node(frame) -> bool:
    """The innermost frame that is not the standard library's is _run_node itself: its except and
    finally clauses, after the body was left, before the clean-up phase begins."""
    while frame is not None and _is_stdlib(frame):
        frame = frame.f_back
    return frame is not None and frame.f_code is _run_node.__code__


def _in_finaliser(frame) -> bool:
    """Some frame of the main thread's stack is a __del__ (Python calls it from a deallocation and
    ignores whatever it raises)."""
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _raise_terminated(signum, frame):
    _interrupts.handle(Terminated, signum, frame)


def _raise_interrupt(signum, frame):
    _interrupts.handle(KeyboardInterrupt, signum, frame)


def install_sigterm_handler() -> None:
    """SIGTERM raises Terminated in the main thread. Call before rclpy.init (rclpy chains to it)."""
    signal.signal(signal.SIGTERM, _raise_terminated)


def install_signal_handlers() -> None:
    """SIGTERM raises Terminated, SIGINT KeyboardInterrupt, and both are remembered (_stopping)."""
    install_sigterm_handler()
    signal.signal(signal.SIGINT, _raise_interrupt)


def one_line(error: BaseException) -> str:
    """The error's text on one line, without rcl's source locations (", at /project/src/x.c:42")."""
    text = re.sub(r",? at /\S+:\d+", "", str(error))
    return " ".join(text.split()) or type(error).__name__


def describe(error: BaseException) -> str:
    if isinstance(error, RCLError):      # only rclpy.init's: malformed ROS arguments
        return (f"bad ROS arguments: {one_line(error)} (allowed: --ros-args -p name:=value, "
                "--params-file <readable YAML of node_name: {ros__parameters: {...}}>)")
    return one_line(error)


def _init_quietly(args, rclpy_signal_handlers: bool = True) -> None:
    """rclpy.init, with rcl's own "[ERROR] [rcl]: Failed to parse global arguments" line kept
    back when it fails (the one-line error says it, with the file); on success rcl's output is
    passed on unchanged."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            rclpy.init(args=args, signal_handler_options=None if rclpy_signal_handlers else SignalHandlerOptions.NO)
        except BaseException:
            os.dup2(saved, 2)
            raise
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read()
    if text:
        os.write(2, text)


def _warn_unknown_parameters(node) -> None:
    """One warning for parameters given on the command line or in a parameter file that the node
    does not have (a typo such as -p gian:=3, or a nested key): ROS ignores them silently. Not an
    error: a graph started by another branch's launcher may pass a parameter a node gains later."""
    overrides = getattr(node, "_parameter_overrides", None)
    declared = getattr(node, "_parameters", None)
    if not isinstance(overrides, dict) or not isinstance(declared, dict):
        return
    unknown = sorted(set(overrides) - set(declared))
    if unknown:
        node.get_logger().warning(f"ignored parameter(s) {unknown}: {node.get_name()} has no such parameter; "
                                  f"its parameters: {', '.join(sorted(declared))}")


def _stopping(initialised: bool) -> bool:
    """A signal arrived, or the default context was shut down after rclpy.init had succeeded (before
    it, the context is not ok either, and an error there is an error, not an interruption)."""
    if _signalled.is_set():
        return True
    if not initialised:
        return False
    try:
        return not rclpy.ok()
    except Exception:  # noqa: BLE001 - no context at all: nothing is running either
        return True


def shutdown_executor(executor, timeout: float = 2.0, spinner: threading.Thread | None = None) -> bool:
    """executor.shutdown, and for a MultiThreadedExecutor its thread pool too: callbacks it has queued but
    not started are dropped, running ones get what is left of timeout. True if none is left running.
    spinner: the thread running executor.spin, joined before the pool stops (it would submit to it).

    rclpy 7.1's MultiThreadedExecutor does not stop its pool on shutdown: queued callbacks then ran
    after destroy_node (at the interpreter's exit, which joins the pool), failed on the destroyed
    handles, and each printed "The following exception was never retrieved: cannot use Destroyable
    because destruction was requested" (4 such lines in a rollout_executor log after SIGTERM)."""
    deadline = time.monotonic() + timeout
    executor.shutdown(timeout_sec=timeout)
    if spinner is not None:
        spinner.join(max(0.0, deadline - time.monotonic()))
    pool = getattr(executor, "_executor", None)           # rclpy's own attribute (a ThreadPoolExecutor)
    if not isinstance(pool, ThreadPoolExecutor):
        return True
    pool.shutdown(wait=False, cancel_futures=True)
    for thread in list(getattr(pool, "_threads", ())):
        thread.join(max(0.0, deadline - time.monotonic()))
    return not any(thread.is_alive() for thread in getattr(pool, "_threads", ()))


def spin_until_signal(executor, on_signal: Callable[[], None], poll: float = 0.2) -> int:
    """Spin executor in a thread until SIGINT/SIGTERM (or until its spin ends, e.g. a shut-down
    context), then run on_signal() while it still spins, and stop it.

    For run_node(..., rclpy_signal_handlers=False): the context is still up when the signal arrives,
    so on_signal can wait for messages (the recorder's drain). Further SIGINT/SIGTERM are ignored
    while on_signal runs (run_node restores the handlers afterwards); the interrupt then goes on to
    run_node, which returns its interrupted code. Returns 0 if the spin ended by itself.
    """
    failure: list[BaseException] = []
    stop, done = threading.Event(), threading.Event()

    def spin() -> None:
        # spin_once in our own loop, not executor.spin(): the thread must have left the executor
        # before it is shut down (rclpy's shutdown destroys the wait's guard condition without
        # waiting, and a daemon thread still inside rclpy's C++ wait at interpreter exit aborts
        # the process: "terminate called without an active exception")
        try:
            while not stop.is_set() and executor.context.ok():
                executor.spin_once(timeout_sec=poll)
        except ExternalShutdownException:
            pass
        except BaseException as error:  # noqa: BLE001 - handed to the main thread, raised there
            failure.append(error)
        finally:
            done.set()

    # The main thread waits on an Event, not on Thread.join: a KeyboardInterrupt raised inside join()
    # can leave the Thread object reporting the thread finished while it still runs (measured here,
    # Python 3.11: a later join() returned at once and the process aborted at exit as above).
    spinner = threading.Thread(target=spin, name="executor", daemon=True)
    spinner.start()
    try:
        try:
            while not done.wait(poll):
                pass                     # a signal raises here, in the standard library's wait
        except KeyboardInterrupt:
            if threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(sig, signal.SIG_IGN)
            on_signal()
            raise
        if failure:
            raise failure[0]
        return 0
    finally:
        stop.set()
        done.wait()               # at most one spin_once (poll) plus the callback it runs
        shutdown_executor(executor)


SUPERVISOR_ENV = "TIC_SUPERVISOR_PID"   # set by tic_bringup.launch.Graph for every node it starts
PARENT_POLL_S = 0.5           # [s] how often a supervised node looks whether its supervisor is still its parent
ORPHAN_GRACE_S = 2.0          # [s] for the kernel's parent-death SIGTERM to reach our handler first
ORPHAN_KILL_S = 10.0          # [s] from the orphan's own SIGTERM to its SIGKILL (the supervisor's escalation)


def watch_supervisor(name: str, supervisor_pid: int, poll: float = PARENT_POLL_S, grace: float = ORPHAN_GRACE_S,
                     kill_after: float = ORPHAN_KILL_S) -> threading.Thread:
    """A daemon thread that stops this process when its supervisor is no longer its parent.

    The supervisor asks the kernel for SIGTERM at its death (PR_SET_PDEATHSIG, tic_bringup.launch); this
    is the second line for a node that outlived a SIGKILLed supervisor all the same (seen in CI, about
    once in 20 runs: the node's log ended at its start-up line, no shut-down, no watchdog). Should no
    signal have reached run_node's handlers grace seconds after the parent changed, it says so on stderr
    and sends SIGTERM to its own process (the path every signal takes, see the module docstring); the
    grace keeps it from sending a second SIGTERM to a node already stopping on the kernel's (seen in CI
    with grace 0: the second one landed in run_node's own except clause). Should the process still run
    kill_after later, SIGKILL: what the supervisor would have done."""
    def watch() -> None:
        while os.getppid() == supervisor_pid:
            time.sleep(poll)
        deadline = time.monotonic() + grace
        while not _signalled.is_set() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not _signalled.is_set():
            sys.stderr.write(f"[{name}] its supervisor (pid {supervisor_pid}) is gone and no signal came: "
                             "stopping (SIGTERM to itself)\n")
            sys.stderr.flush()
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(kill_after)
        sys.stderr.write(f"[{name}] still running {kill_after:g} s after its supervisor died: SIGKILL\n")
        sys.stderr.flush()
        os.kill(os.getpid(), signal.SIGKILL)

    thread = threading.Thread(target=watch, name="supervisor-watch", daemon=True)
    thread.start()
    return thread


def _supervisor_pid() -> int | None:
    """The supervisor's pid if it is this process's parent. Taken out of the environment, so that a process
    this node starts does not take the node's supervisor for its own (its parent is the node)."""
    text = os.environ.pop(SUPERVISOR_ENV, "")
    try:
        pid = int(text)
    except ValueError:
        return None
    # not the parent (any more): the variable came from further up, or the supervisor died before this line,
    # which the parent-death check of its preexec_fn covers
    return pid if pid > 1 and os.getppid() == pid else None


class ExitWatchdog:
    """Bounds the end of a node process (see the module docstring): arm() at the start of the shut-down,
    finished(code) once run_node has its exit code. Only for a process whose main is run_node: it ends
    the process."""

    def __init__(self, name: str, timeout: float | None = None, alarm_margin: int | None = None):
        self.name = name
        self.timeout = EXIT_WATCHDOG_S if timeout is None else timeout
        self.alarm_margin = EXIT_ALARM_MARGIN_S if alarm_margin is None else alarm_margin
        self.code: int | None = None          # None: the shut-down has not finished

    def arm(self) -> None:
        # SIGALRM's default action ends the process at any stage; faulthandler prints the stacks first
        # while the interpreter can (chain=True: then the default action)
        faulthandler.register(signal.SIGALRM, all_threads=True, chain=True)
        signal.alarm(max(1, round(self.timeout + self.alarm_margin)))
        threading.Thread(target=self._watch, name="exit-watchdog", daemon=True).start()

    def finished(self, code: int) -> None:
        self.code = code

    def _watch(self) -> None:
        time.sleep(self.timeout)              # a daemon thread: it never runs again once the process ends
        code = self.code
        stage = ("its shut-down (destroy_node, rclpy.shutdown)" if code is None else
                 "the interpreter's exit after a finished shut-down (threads, the middleware's teardown)")
        try:
            sys.stderr.write(f"[{self.name}] warning: the process is still running {self.timeout:g} s after its "
                             f"shut-down began, stuck in {stage}; every thread's stack follows, then it exits "
                             f"with {1 if code is None else code}\n")
            sys.stderr.flush()
            faulthandler.dump_traceback(all_threads=True)
        finally:
            os._exit(1 if code is None else code)


def run_node(name: str, make_node: Callable[[], object], body: Callable[[object], int] | None = None,
             args=None, errors: tuple[type[BaseException], ...] = (), interrupted_code: int = 0,
             bad_input_code: int = 1, rclpy_signal_handlers: bool = True) -> int:
    """rclpy.init, make_node(), then body(node) (default: spin it); see the module docstring.

    rclpy_signal_handlers=False: rclpy's own signal handlers are not installed (the context outlives a
    signal); the body must then end on the interrupt itself, e.g. with spin_until_signal."""
    main_thread = threading.current_thread() is threading.main_thread()   # signals: main thread only
    # the process's own main (ros2 run, a console script), not a call from a test: its end is bounded,
    # and its node may ask for real-time priority for it (tic_common.realtime)
    watchdog = ExitWatchdog(name) if main_thread and args is None else None
    if watchdog is not None:
        realtime.claim_process()
        supervisor = _supervisor_pid()
        if supervisor is not None:
            watch_supervisor(name, supervisor)
    try:
        code = _run_node(name, make_node, body, args, errors, interrupted_code, bad_input_code,
                         rclpy_signal_handlers, main_thread, watchdog)
    except KeyboardInterrupt:
        if not (main_thread and _signalled.is_set()):
            raise
        # a second signal that landed in _run_node's own except clauses, after the body had ended (their
        # finally, the shut-down, has run by now): the node stops on a signal either way, without a traceback
        code = interrupted_code
    if watchdog is not None:
        watchdog.finished(code)
    return code


def _is_half_built_executor(unraisable) -> bool:
    """The one unraisable exception a signal may leave behind: rclpy's Executor.__init__ raises when a
    signal shut the context down while it ran (its guard condition needs a valid context; seen when
    SIGTERM lands while rclpy.spin builds its global executor), and the half-built object's __del__
    then reads the attribute __init__ never set (_sigint_gc). Nothing was lost: the spin never began."""
    return (_signalled.is_set() and unraisable.exc_type is AttributeError
            and getattr(unraisable.exc_value, "name", None) == "_sigint_gc"
            and getattr(unraisable.object, "__qualname__", "") == "Executor.__del__")


def _install_unraisable_filter() -> None:
    """Keep the stopping node's log free of that traceback; every other unraisable exception is printed
    as before (sys.unraisablehook chained, installed once per process)."""
    previous = sys.unraisablehook
    if getattr(previous, "_tic_filter", False):
        return

    def hook(unraisable):
        if not _is_half_built_executor(unraisable):
            previous(unraisable)

    hook._tic_filter = True
    sys.unraisablehook = hook


def _run_node(name, make_node, body, args, errors, interrupted_code, bad_input_code, rclpy_signal_handlers,
              main_thread, watchdog) -> int:
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
    if main_thread:
        install_signal_handlers()
        _install_unraisable_filter()
        faulthandler.register(signal.SIGUSR1, all_threads=True)   # where it hangs, see the docstring
    node = None
    initialised = False
    _signalled.clear()
    try:
        try:
            check_params_files(list(sys.argv if args is None else args))
            _init_quietly(args, rclpy_signal_handlers)
        except (RCLError, ValueError) as error:
            print(f"[{name}] error: {describe(error)}", file=sys.stderr, flush=True)
            return bad_input_code
        initialised = True
        if main_thread:
            _interrupts.enter(_Phase.BODY)
        node = make_node()
        _warn_unknown_parameters(node)
        if body is None:
            rclpy.spin(node)
            code = 0
        else:
            code = body(node)
        # a signal recorded inside rclpy's code ended the spin through the context, not by a raise
        return interrupted_code if _signalled.is_set() else code
    except (KeyboardInterrupt, ExternalShutdownException):
        return interrupted_code
    except (ValueError, ParameterException, OSError, *errors) as error:
        # (a ValueError after a signal is the interrupt surfacing from inside rclpy, see _signalled)
        if _stopping(initialised):
            return interrupted_code
        print(f"[{name}] error: {describe(error)}", file=sys.stderr, flush=True)
        return bad_input_code
    except Exception:
        # a callback that ran into the context a signal had just shut down (e.g. publishing on it), or
        # the interrupt itself surfacing from inside rclpy as another exception (see _signalled)
        if _stopping(initialised):
            return interrupted_code
        raise
    finally:
        # CLEANUP before anything else: a signal landing in our own code from here on (a second one, or
        # the forced re-delivery of a recorded one when the body's end took longer than
        # MAX_WAIT_FOR_RCLPY_S under load) must not raise in the clean-up; seen as a Terminated
        # traceback raised inside watchdog.arm()'s thread start, at load 5 (test_supervisor)
        if main_thread:
            _interrupts.enter(_Phase.CLEANUP)
        if watchdog is not None:
            watchdog.arm()
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
        try:
            if node is not None:
                node.destroy_node()
        finally:
            try:
                rclpy.try_shutdown()
            except RCLError:
                # rclpy's signal thread shut the context down between try_shutdown's check and its
                # shutdown (it does so a moment after the signal); anything else is an error
                if rclpy.ok():
                    raise
            for sig, handler in previous.items():     # as before (a test may call main in-process)
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
            if main_thread:
                _interrupts.enter(_Phase.OUTSIDE)
