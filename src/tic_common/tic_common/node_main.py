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
  before ``rclpy.init`` raises ``Terminated`` in the main thread, and rclpy, which installs its own
  handler over it, shuts its context down and then calls it (measured: a node busy in a loop
  outlived SIGTERM with rclpy's handler alone).
* The interrupt is never raised inside rclpy's own Python code. Raised there (say between the first
  and the third line of a ``Future.__init__`` that the executor was running in the main thread) it
  leaves half-built objects behind, whose ``__del__`` then prints a traceback at exit (seen in CI:
  "AttributeError: 'Task' object has no attribute '_exception'"). When the main thread is inside
  rclpy, the handler defers it (rclpy has already shut its context down, which ends its spin):
  our frame that called into rclpy gets a trace function that raises at its next line or at the
  exception rclpy ends with, i.e. as soon as the main thread is back in our code. After 1 s
  (``MAX_DEFERRAL_S``) without that, it is raised wherever the main thread is.
* Shut-down (destroy the node, rclpy.shutdown) runs once, with further SIGINT/SIGTERM ignored so
  that a second signal cannot cut it short with a traceback (our supervisor escalates to SIGKILL);
  the previous handlers are restored afterwards.

Every ``--params-file`` is read before rcl sees it (``tic_common.parameters.check_params_files``), so
a malformed one is named with the place that is wrong.

Exit codes: 0 after a normal end or a signal (``interrupted_code`` to change it), 1 for bad input
(``bad_input_code``; the recording tools use 2), or what ``body`` returns.
"""

from __future__ import annotations

import _thread
import os
import re
import signal
import sys
import sysconfig
import tempfile
import threading
from collections.abc import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from tic_common.parameters import check_params_files

RCLError = _rclpy.RCLError      # raised by rclpy.init for malformed ROS arguments and parameter files


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: stop like Ctrl-C (a KeyboardInterrupt, so every handler of it applies)."""


# Set by our handlers: a signal arrived. An interrupt raised while rclpy was inside C++ (taking a
# message, building its Python object) can surface as another exception, e.g. pybind11's
# "RuntimeError: Unable to convert call argument '0' to Python object", before the context is shut
# down; after a signal every exception is treated as the interrupt it is.
_signalled = threading.Event()


_RCLPY_DIR = os.path.dirname(rclpy.__file__) + os.sep
_STDLIB_DIR = os.path.realpath(sysconfig.get_paths()["stdlib"]) + os.sep

MAX_DEFERRAL_S = 1.0        # [s] then the interrupt is raised wherever the main thread is


class _Deferral:
    """An interrupt that arrived while the main thread ran rclpy's code, raised when it is back in ours.

    The innermost of our frames on the main thread's stack (the one that called into rclpy) gets a
    local trace function, which raises at that frame's next event: the next line once rclpy returns
    into it, or the exception rclpy ends its spin with. A timer raises it wherever the main thread is
    after MAX_DEFERRAL_S, should that frame never run again (rclpy's handler disabled, so that nothing
    ends the spin). All state is the main thread's except the timer, which takes the lock.
    """

    def __init__(self):
        self.lock = threading.Lock()
        self.error: type[KeyboardInterrupt] | None = None   # the deferred interrupt
        self.force = False            # the timer fired: raise wherever the main thread is
        self.timer: threading.Timer | None = None
        self.frame = None             # the frame that carries our trace function
        self.previous_trace = None
        self.tracing = False

    def defer(self, error: type[KeyboardInterrupt], signum: int, frame) -> None:
        with self.lock:
            if self.error is None:
                self.error = error
            if self.timer is None:
                self.timer = threading.Timer(MAX_DEFERRAL_S, self._give_up, args=(signum,))
                self.timer.daemon = True
                self.timer.start()
        target = _our_frame(frame)
        if target is not None and target is not self.frame:
            target.f_trace = self._trace
            target.f_trace_lines = True
            self.frame = target
            if not self.tracing:        # a frame's f_trace is called only while the thread traces
                self.previous_trace, self.tracing = sys.gettrace(), True
                sys.settrace(_no_new_frames)

    def _trace(self, frame, event, arg):
        error = self.take()
        if error is not None:
            raise error()               # CPython then ends the thread's tracing itself
        return None

    def _give_up(self, signum: int) -> None:
        with self.lock:
            if self.error is None:
                return
            self.force = True
        _thread.interrupt_main(signum)  # runs our handler in the main thread, which now raises

    def take(self) -> type[KeyboardInterrupt] | None:
        """The deferred interrupt (None: none), and no more of it: no timer, no trace."""
        with self.lock:
            error, self.error, self.force = self.error, None, False
            timer, self.timer = self.timer, None
        if timer is not None:
            timer.cancel()
        if self.frame is not None:
            self.frame.f_trace, self.frame = None, None
        if self.tracing:
            self.tracing = False
            sys.settrace(self.previous_trace)
        return error

    def clear(self) -> None:
        """Before the previous handlers come back: nothing deferred reaches them."""
        with self.lock:
            timer = self.timer
        self.take()
        if timer is not None and timer is not threading.current_thread():
            timer.join()


def _no_new_frames(frame, event, arg):
    return None                         # tracing on (for our one frame), but no other frame traced


_deferral = _Deferral()


def _is_rclpy(frame) -> bool:
    return frame.f_code.co_filename.startswith(_RCLPY_DIR)


def _is_stdlib(frame) -> bool:
    return os.path.realpath(frame.f_code.co_filename).startswith(_STDLIB_DIR)


def _innermost(frame, skip):
    """The innermost frame from `frame` outwards for which skip(frame) is false, or None."""
    while frame is not None and skip(frame):
        frame = frame.f_back
    return frame


def _our_frame(frame):
    """The innermost frame that is neither rclpy's nor the standard library's, or None."""
    return _innermost(frame, lambda f: _is_rclpy(f) or _is_stdlib(f))


def _inside_rclpy(frame) -> bool:
    """The innermost frame that is not the standard library's (rclpy calls inspect, threading,
    enum, ...) belongs to rclpy."""
    first = _innermost(frame, lambda f: _is_stdlib(f) and not _is_rclpy(f))
    return first is not None and _is_rclpy(first)


def _signal_main_thread(error: type[KeyboardInterrupt], signum: int, frame) -> None:
    _signalled.set()
    with _deferral.lock:
        forced = _deferral.force
    if not forced and _inside_rclpy(frame):
        _deferral.defer(error, signum, frame)
        return
    raise (_deferral.take() or error)()


def _raise_terminated(signum, frame):
    _signal_main_thread(Terminated, signum, frame)


def _raise_interrupt(signum, frame):
    _signal_main_thread(KeyboardInterrupt, signum, frame)


def install_sigterm_handler() -> None:
    """SIGTERM raises Terminated in the main thread. Call before rclpy.init (rclpy chains to it)."""
    signal.signal(signal.SIGTERM, _raise_terminated)


def restore_sigterm_handler(previous) -> None:
    """Undo install_sigterm_handler: nothing deferred pending, then the previous handler (None: default)."""
    _deferral.clear()
    signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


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


def _init_quietly(args) -> None:
    """rclpy.init, with rcl's own "[ERROR] [rcl]: Failed to parse global arguments" line kept
    back when it fails (the one-line error says it, with the file); on success rcl's output is
    passed on unchanged."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            rclpy.init(args=args)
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


def _stopping() -> bool:
    """A signal arrived, or the default context was shut down, while work was running."""
    if _signalled.is_set():
        return True
    try:
        return not rclpy.ok()
    except Exception:  # noqa: BLE001 - no context at all: nothing is running either
        return True


def run_node(name: str, make_node: Callable[[], object], body: Callable[[object], int] | None = None,
             args=None, errors: tuple[type[BaseException], ...] = (), interrupted_code: int = 0,
             bad_input_code: int = 1) -> int:
    """rclpy.init, make_node(), then body(node) (default: spin it); see the module docstring."""
    main_thread = threading.current_thread() is threading.main_thread()   # signals: main thread only
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
    if main_thread:
        install_signal_handlers()
    node = None
    try:
        try:
            check_params_files(list(sys.argv if args is None else args))
            _init_quietly(args)
        except (RCLError, ValueError) as error:
            print(f"[{name}] error: {describe(error)}", file=sys.stderr, flush=True)
            return bad_input_code
        node = make_node()
        _warn_unknown_parameters(node)
        if body is None:
            rclpy.spin(node)
            return 0
        return body(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        return interrupted_code
    except (ValueError, ParameterException, OSError, *errors) as error:
        # (a ValueError after a signal is the interrupt surfacing from inside rclpy, see _signalled)
        if _stopping():
            return interrupted_code
        print(f"[{name}] error: {describe(error)}", file=sys.stderr, flush=True)
        return bad_input_code
    except Exception:
        # a callback that ran into the context a signal had just shut down (e.g. publishing on it), or
        # the interrupt itself surfacing from inside rclpy as another exception (see _signalled)
        if _stopping():
            return interrupted_code
        raise
    finally:
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
        _deferral.clear()
        try:
            if node is not None:
                node.destroy_node()
        finally:
            if rclpy.ok():
                rclpy.shutdown()
            for sig, handler in previous.items():     # as before (a test may call main in-process)
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
