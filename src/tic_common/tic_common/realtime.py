"""Real-time priority for the hand loop, the way ros2_control's controller_manager asks for it.

controller_manager runs its update loop at SCHED_FIFO priority 50 when the user may (its
``realtime`` group and rtprio limit), prints whether it got it, optionally locks its memory, and
goes on at normal priority when refused. ``request_realtime`` does the same for a node process of
the hand loop (hand_driver, sim_hand, reactive): pure, no rclpy; the node logs ``result.message``.

Why every thread of the process, not one: the loop is not one thread here. A tactile sample
passes the FSR reader thread (or sim_hand's executor), the DDS receive threads and the executor of
the next process, and in Python all of them share one interpreter lock. One SCHED_FIFO thread
waiting for the lock held by a normal-priority thread that a busy process has preempted is a
priority inversion: it waits as long as the normal thread does. So the priority goes to every
thread present (``/proc/self/task``), and threads started later inherit it from their creator
(Linux keeps the policy across pthread_create). Long work that is not the loop does not run in
such a process: sim_hand's camera renderer (12-60 ms per frame) is a process of its own at normal
priority (tic_hand_driver.camera_process says why, measured).

Granting it on a real machine (docs/hardware.md): a group with an rtprio limit (controller_manager's
``realtime`` group: ``@realtime - rtprio 99`` and ``@realtime - memlock unlimited`` in
/etc/security/limits.conf, then log in again; ``ulimit -r`` shows the limit), or CAP_SYS_NICE on
the interpreter; in a container ``--cap-add=SYS_NICE --ulimit rtprio=99``, and the container's cgroup
must allow real-time runtime (with cgroup v1 ``cpu.rt_runtime_us`` is 0 by default there: refused
even as root). The kernel keeps 5 % of each second for normal tasks (``sched_rt_runtime_us`` 950000
of 1000000), so a runaway real-time thread cannot lock the machine up.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import enum
import os
import resource
from dataclasses import dataclass
from pathlib import Path

# controller_manager's default (its thread_priority parameter); 1-99, higher preempts lower
DEFAULT_PRIORITY = 50
MAX_PRIORITY = 99
_MCL_CURRENT, _MCL_FUTURE = 1, 2         # sys/mman.h

HOW_TO_GRANT = (
    "to grant it: add the user to a group with an rtprio limit (sudo groupadd -f realtime; "
    "sudo usermod -aG realtime $USER; in /etc/security/limits.conf '@realtime - rtprio 99' and "
    "'@realtime - memlock unlimited'; log in again; 'ulimit -r' then shows 99), or give the "
    "interpreter CAP_SYS_NICE; in a container: --cap-add=SYS_NICE --ulimit rtprio=99 (docs/hardware.md)")


class RealtimeOutcome(enum.Enum):
    GRANTED = "granted"
    REFUSED = "refused"          # the kernel said no: the process runs at normal priority
    OFF = "off"                  # realtime_priority 0: not asked
    UNSUPPORTED = "unsupported"  # no SCHED_FIFO on this OS
    NOT_OWN_PROCESS = "not applied"  # the node runs inside another program (a test): not its process


# The priority belongs to the process. Only a node that is its process's own main (run_node from a
# console script: tic_common.node_main calls claim_process) changes it; a node built inside a test or
# a benchmark leaves that program's priority alone (a whole pytest process at SCHED_FIFO would
# preempt everything else on the machine).
_owns_process = False


def claim_process() -> None:
    global _owns_process
    _owns_process = True


@dataclass(frozen=True)
class RealtimeResult:
    outcome: RealtimeOutcome
    priority: int                # asked for (0: off)
    threads: int                 # threads that run at it (0 unless granted)
    memory_locked: bool
    message: str                 # one line for the log: what was granted, or why not and what to do

    @property
    def granted(self) -> bool:
        return self.outcome is RealtimeOutcome.GRANTED


def _thread_ids() -> list[int]:
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return [0]                   # 0: the calling thread


def rt_limit() -> str:
    """RLIMIT_RTPRIO as `ulimit -r` shows it."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)


def _rt_runtime() -> str:
    try:
        value = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
    except (OSError, ValueError):
        return "unknown"
    return "unthrottled" if value < 0 else f"{value / 1e4:.0f} % of each second"


def _lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE), as controller_manager's lock_memory; "" or why not."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        errno = ctypes.get_errno()
        return f"{os.strerror(errno)} (RLIMIT_MEMLOCK: raise 'memlock' in /etc/security/limits.conf)"
    return ""


def request_realtime(priority: int, lock_memory: bool = False) -> RealtimeResult:
    """SCHED_FIFO at ``priority`` (1-99) for every thread of this process; 0: leave it as it is.

    Never raises for a refusal: the result says what happened and what to do. ValueError for a
    priority outside 0-99 (a parameter's range is checked before)."""
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"real-time priority {priority} is outside 0..{MAX_PRIORITY} (0 = off)")
    if priority == 0:
        return RealtimeResult(RealtimeOutcome.OFF, 0, 0, False,
                              "real-time priority off (realtime_priority 0): normal priority")
    if not hasattr(os, "sched_setscheduler"):
        return RealtimeResult(RealtimeOutcome.UNSUPPORTED, priority, 0, False,
                              "real-time priority not supported on this OS: normal priority")
    param = os.sched_param(priority)
    # (not with SCHED_RESET_ON_FORK: Linux applies it to every clone, threads too, and the threads
    # started later, the serial readers, would run at normal priority; measured)
    policy = os.SCHED_FIFO
    done, refusal = 0, ""
    for tid in _thread_ids():
        try:
            os.sched_setscheduler(tid, policy, param)
            done += 1
        except ProcessLookupError:
            continue                     # the thread ended meanwhile
        except OSError as error:
            refusal = error.strerror or str(error)
            break
    if refusal:
        # undo a partial grant: all threads at one priority, or the inversion the docstring explains
        for tid in _thread_ids():
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        return RealtimeResult(
            RealtimeOutcome.REFUSED, priority, 0, False,
            f"real-time priority SCHED_FIFO {priority} refused ({refusal}; ulimit -r is {rt_limit()}): the hand "
            f"loop runs at normal priority and can miss its deadline on a loaded machine; {HOW_TO_GRANT}")
    why_not_locked = _lock_memory() if lock_memory else ""
    locked = "" if not lock_memory else (f"; memory NOT locked: {why_not_locked}" if why_not_locked
                                         else "; memory locked (mlockall)")
    return RealtimeResult(
        RealtimeOutcome.GRANTED, priority, done, lock_memory and not why_not_locked,
        f"real-time priority granted: SCHED_FIFO {priority} on {done} threads of process {os.getpid()} "
        f"(real-time tasks may use {_rt_runtime()}){locked}")


# The two parameters every node of the hand loop declares (in its own table, once), and the
# read-only one it sets to what the kernel granted: ``ros2 param get /hand_driver realtime_status``.
PRIORITY_PARAMETER = ("realtime_priority", DEFAULT_PRIORITY,
                      "SCHED_FIFO priority of this node's threads, as ros2_control's controller_manager "
                      "(50); 0 = off. Needs an rtprio limit or CAP_SYS_NICE (docs/hardware.md); refused: "
                      "a warning and normal priority", (0, MAX_PRIORITY))
LOCK_MEMORY_PARAMETER = ("lock_memory", False, "mlockall the process's memory when real-time priority is "
                         "granted (no page faults in the loop; needs a memlock limit)", None)
STATUS_PARAMETER = "realtime_status"


def apply_realtime(node, priority: int, lock_memory: bool) -> RealtimeResult:
    """request_realtime for a node's process; logs the outcome once (info when granted or off,
    a warning with what to do when refused) and declares the read-only ``realtime_status``."""
    from tic_common.parameters import declare  # rclpy's types; this module stays importable without

    if _owns_process or priority == 0:
        result = request_realtime(priority, lock_memory)
    else:
        result = RealtimeResult(RealtimeOutcome.NOT_OWN_PROCESS, priority, 0, False,
                                f"real-time priority {priority} not applied: this node runs inside another "
                                "program's process (a test or a benchmark); started as its own process it asks")
    if result.outcome is RealtimeOutcome.REFUSED or (lock_memory and result.granted and not result.memory_locked):
        node.get_logger().warning(result.message)
    else:
        node.get_logger().info(result.message)
    declare(node, STATUS_PARAMETER, f"{result.outcome.value}: {result.message}",
            "set by the node at start: the real-time priority the kernel granted, or why not", read_only=True)
    return result


# The rollout's data path outside the hand loop: the rollout executor (the policy's steps at 1/dt and the
# recorder) and the tracker (the yaw the policy acts on). They are not a fixed-period loop and their
# work comes in bursts (a recorder catching up, a full-frame search), so no SCHED_FIFO for them; at normal
# priority, though, eight busy processes on the two cores left the executor so little CPU that its
# recorder lost 2300-3700 messages per rollout and its watchdog saw every stream silent for 2 s
# (bench/bench_graph_under_load.py). At nice -10 the fair scheduler gives such a process weight 9548
# against 1024 for each nice-0 process: what it needs when it needs it, while nothing else is shut out.
DATA_PATH_NICE = -10
NICE_PARAMETER = ("nice", DATA_PATH_NICE,
                  "nice value of this node's threads (-20..19, lower = a larger share of the CPU under load; 0 = "
                  "unchanged). Below 0 needs a nice limit or CAP_SYS_NICE (docs/hardware.md); refused: a warning "
                  "and the nice value it had", (-20, 19))
NICE_STATUS_PARAMETER = "nice_status"


@dataclass(frozen=True)
class NiceResult:
    outcome: RealtimeOutcome
    nice: int                    # asked for
    threads: int                 # threads set to it
    message: str

    @property
    def granted(self) -> bool:
        return self.outcome is RealtimeOutcome.GRANTED


def nice_limit() -> str:
    """RLIMIT_NICE as the lowest nice value it allows (`ulimit -e` shows 20 - that)."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_NICE)
    return "any (unlimited)" if soft == resource.RLIM_INFINITY else f"{20 - soft} or higher"


def request_nice(value: int) -> NiceResult:
    """Every thread of this process at nice ``value`` (Linux keeps nice per thread; threads started
    later inherit their creator's); 0: leave it as it is. Never raises for a refusal."""
    if not -20 <= value <= 19:
        raise ValueError(f"nice {value} is outside -20..19 (0 = unchanged)")
    if value == 0:
        return NiceResult(RealtimeOutcome.OFF, 0, 0, "nice 0: normal share of the CPU")
    if not hasattr(os, "setpriority"):
        return NiceResult(RealtimeOutcome.UNSUPPORTED, value, 0, "nice not supported on this OS: unchanged")
    done, refusal = 0, ""
    for tid in _thread_ids():
        try:
            os.setpriority(os.PRIO_PROCESS, tid, value)
            done += 1
        except ProcessLookupError:
            continue
        except OSError as error:
            refusal = error.strerror or str(error)
            break
    if refusal:
        return NiceResult(
            RealtimeOutcome.REFUSED, value, done,
            f"nice {value} refused ({refusal}; the nice limit allows {nice_limit()}): this process keeps its "
            f"share of the CPU and can fall behind on a loaded machine; to grant it: '@realtime - nice "
            f"{value}' in /etc/security/limits.conf for the realtime group (docs/hardware.md), or CAP_SYS_NICE")
    return NiceResult(RealtimeOutcome.GRANTED, value, done,
                      f"nice {value} on {done} threads of process {os.getpid()}")


def apply_nice(node, value: int) -> NiceResult:
    """request_nice for a node's process (only when it is the process's own node, as apply_realtime);
    logs the outcome once and declares the read-only ``nice_status``."""
    from tic_common.parameters import declare

    if _owns_process or value == 0:
        result = request_nice(value)
    else:
        result = NiceResult(RealtimeOutcome.NOT_OWN_PROCESS, value, 0,
                            f"nice {value} not applied: this node runs inside another program's process")
    (node.get_logger().warning if result.outcome is RealtimeOutcome.REFUSED else node.get_logger().info)(
        result.message)
    declare(node, NICE_STATUS_PARAMETER, f"{result.outcome.value}: {result.message}",
            "set by the node at start: the nice value its threads got, or why not", read_only=True)
    return result


def reset_priority_in_child() -> None:
    """preexec_fn for a process started by a real-time one that must not inherit the priority."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


# sim_hand's camera process (camera_process) in a real-time sim_hand: not the loop, so not SCHED_FIFO
# (at SCHED_FIFO 1 a 30 Hz renderer ran ahead of every normal process and starved the graph: the
# rollout executor's recording lost most of its messages), but at nice -20 the fair scheduler rarely
# makes it wait (weight 88761 against 1024 at nice 0) while it still gives every other process its share.
FAVOURED_NICE = -20


_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def thread_policy(tid: int = 0) -> tuple[int, int]:
    """(policy, priority) of a thread (0: the calling one), a reset-on-fork flag masked off."""
    return os.sched_getscheduler(tid) & ~_RESET_ON_FORK, os.sched_getparam(tid).sched_priority


def process_policies(pid: int) -> dict[int, tuple[int, int]]:
    """(policy, priority) of every thread of process ``pid`` (a benchmark checks its children)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = thread_policy(int(tid))
        except OSError:
            continue
    return out
