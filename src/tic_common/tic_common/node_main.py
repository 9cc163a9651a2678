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
* Shut-down (destroy the node, rclpy.shutdown) runs once, with further SIGINT/SIGTERM ignored so
  that a second signal cannot cut it short with a traceback (our supervisor escalates to SIGKILL);
  the previous handlers are restored afterwards.

Every ``--params-file`` is read before rcl sees it (``tic_common.parameters.check_params_files``), so
a malformed one is named with the place that is wrong.

Exit codes: 0 after a normal end or a signal (``interrupted_code`` to change it), 1 for bad input
(``bad_input_code``; the recording tools use 2), or what ``body`` returns.
"""

from __future__ import annotations

import os
import re
import signal
import sys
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


def _raise_terminated(signum, frame):
    _signalled.set()
    raise Terminated()


def _raise_interrupt(signum, frame):
    _signalled.set()
    raise KeyboardInterrupt()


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
        try:
            if node is not None:
                node.destroy_node()
        finally:
            if rclpy.ok():
                rclpy.shutdown()
            for sig, handler in previous.items():     # as before (a test may call main in-process)
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
