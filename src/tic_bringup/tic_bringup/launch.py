"""A small process supervisor for the graph (there is no `launch` wheel on this set-up).

Starts nodes as separate processes, resolved like `ros2 run` (cli.resolve_executable), each with
its own log file; notices a node that dies and names it with the tail of its log; stops all of
them with SIGINT, then SIGTERM, then SIGKILL, each with a bounded wait.

The children never outlive the supervisor: each runs in its own process group (a terminal's Ctrl-C
reaches only the supervisor, which stops them in order) and asks the kernel for SIGTERM when the
supervisor dies (PR_SET_PDEATHSIG), so even a SIGKILL of the supervisor stops them (and each node
started through run_node watches that the supervisor stays its parent: the second line); every node
exits on SIGTERM within a second (tic_common.node_main). While a Graph is open, SIGTERM to the
supervisor raises like Ctrl-C, so the `with` block stops the nodes. ``stops_cleanly`` wraps a
command's main: an interrupt ends with one line saying what was stopped and what was kept.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tic_bringup.cli import resolve_executable
from tic_common.node_main import SUPERVISOR_ENV, Terminated, install_sigterm_handler

_PR_SET_PDEATHSIG = 1                     # linux/prctl.h
_LIBC = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)   # loaded before any fork
# what the last Graph.stop stopped, for the one line of stops_cleanly: (names, log folder)
_last_stop: dict = {}


def _die_with(parent_pid: int):
    """preexec_fn: SIGTERM this child when the supervisor dies, even by SIGKILL (Linux)."""
    def preexec():
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:        # the supervisor died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)
    return preexec


class NodeDied(RuntimeError):
    """A supervised node exited while the graph was meant to run."""


def ros_args(parameters: dict | None = None, remappings: dict | None = None, name: str | None = None) -> list[str]:
    args = ["--ros-args"]
    if name:
        args += ["-r", f"__node:={name}"]
    for key, value in (remappings or {}).items():
        args += ["-r", f"{key}:={value}"]
    for key, value in (parameters or {}).items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = "[" + ",".join(repr(v) if isinstance(v, str) else str(v) for v in value) + "]"
        elif isinstance(value, str):
            text = _yaml_string(value)
        else:
            text = str(value)
        args += ["-p", f"{key}:={text}"]
    return args


def _yaml_string(value: str) -> str:
    """value as rcl reads a -p override (YAML): plain when YAML reads it back as that string, else quoted.
    An empty string ("-p frame_id:=" is refused by rcl), "true", "1.5" or "null" would not survive plain."""
    import yaml

    try:
        if value and yaml.safe_load(value) == value:
            return value
    except yaml.YAMLError:
        pass
    return "'" + value.replace("'", "''") + "'"


@dataclass
class NodeProcess:
    name: str
    process: subprocess.Popen
    log_path: Path

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"


@dataclass
class Graph:
    log_dir: Path
    env: dict = field(default_factory=lambda: dict(os.environ))
    nodes: list[NodeProcess] = field(default_factory=list)

    def start(self, package: str, executable: str, name: str, parameters: dict | None = None,
              remappings: dict | None = None) -> NodeProcess:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = resolve_executable(package, executable)
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "w")  # noqa: SIM115 - owned by the child process until it exits
        # own session: a terminal's Ctrl-C reaches the supervisor only, which stops the nodes in order
        # the supervisor's pid: the node also watches that it stays its parent (node_main.watch_supervisor)
        env = {**self.env, SUPERVISOR_ENV: str(os.getpid())}
        process = subprocess.Popen([str(path), *ros_args(parameters, remappings)], stdout=log,
                                   stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                   preexec_fn=_die_with(os.getpid()))
        log.close()
        node = NodeProcess(name, process, log_path)
        self.nodes.append(node)
        return node

    def check(self, except_for: tuple[str, ...] = ()) -> None:
        for node in self.nodes:
            if node.name not in except_for and node.process.poll() is not None:
                raise NodeDied(f"node '{node.name}' exited with code {node.process.returncode}; "
                               f"last lines of {node.log_path}:\n{node.tail()}")

    def wait(self, node: NodeProcess, timeout: float, poll: float = 0.5, on_line=None) -> int:
        """Wait for `node` to exit while checking that the others stay alive.

        on_line: called with each new line of the node's log as it appears (progress display).
        """
        deadline = time.monotonic() + timeout
        offset = 0

        def follow():
            nonlocal offset
            if on_line is None:
                return
            try:
                with open(node.log_path, errors="replace") as log:
                    log.seek(offset)
                    text = log.read()
            except OSError:
                return
            complete = text[: text.rfind("\n") + 1]
            offset += len(complete.encode())
            for line in complete.splitlines():
                on_line(line)

        while node.process.poll() is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"node '{node.name}' did not finish within {timeout:.0f} s (log: {node.log_path})")
            self.check(except_for=(node.name,))
            follow()
            time.sleep(poll)
        follow()
        return node.process.returncode

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        codes = {}
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [n for n in self.nodes if n.process.poll() is None]
            if not alive:
                break
            for node in alive:
                try:
                    os.killpg(node.process.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout
            for node in alive:
                try:
                    node.process.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for node in self.nodes:
            codes[node.name] = node.process.poll()
        if codes:
            _last_stop.update(names=list(codes), log_dir=self.log_dir)
        self.nodes.clear()
        return codes

    def __enter__(self) -> Graph:
        # SIGTERM (timeout, CI, a service manager) must end the with-block like Ctrl-C, so that the
        # nodes are stopped here rather than orphaned; the previous handler is restored on exit
        self._previous_sigterm = None
        if threading.current_thread() is threading.main_thread():
            self._previous_sigterm = signal.getsignal(signal.SIGTERM)
            install_sigterm_handler()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop()
        finally:
            if self._previous_sigterm is not None:
                signal.signal(signal.SIGTERM, self._previous_sigterm)


def stops_cleanly(command: str):
    """Decorator for a supervising command's main: Ctrl-C or SIGTERM end it with one line saying
    what was stopped and what was kept (no traceback), exit code 130 / 143."""
    def wrap(main):
        @functools.wraps(main)
        def wrapper(*args, **kwargs):
            previous = signal.getsignal(signal.SIGTERM)
            install_sigterm_handler()
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt as stop:
                how = "SIGTERM" if isinstance(stop, Terminated) else "Ctrl-C (SIGINT)"
                if _last_stop:
                    stopped = (f"stopped the node processes {', '.join(_last_stop['names'])}; kept their "
                               f"logs in {_last_stop['log_dir']} and every result and recording written so far")
                else:
                    stopped = "no node processes were running; kept every result written so far"
                print(f"{command}: interrupted by {how}: {stopped} (a rerun resumes)", file=sys.stderr, flush=True)
                return 143 if isinstance(stop, Terminated) else 130
            finally:
                signal.signal(signal.SIGTERM, previous)
        return wrapper
    return wrap
