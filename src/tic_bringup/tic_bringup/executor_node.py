"""rollout_executor: runs one policy on the hand per `execute_rollout` goal.

Message in, library call, message out: the learning state comes from rollout.StateAssembler, the
policy from tic_pilco (policy_io.policy_from_msg), the outcome from outcome.judge_rollout. Each
rollout is recorded to MCAP (tic_recording.recorder.RolloutRecorder) when recording is on.

Per goal: switch the reactive loop on/off (reactive/enable), wait for a fresh state, then for each
of the T steps sample x_t, publish u_p = pi(x_t) on policy/command (re-published at
`policy_publish_rate` so the reactive node never sees a stale policy), then hold the last command
for `hold_time` while watching for slip. Slip is judged from `slip_source`: "truth" (sim/truth, for
evaluation in simulation only; the truth never reaches a controller) or "vision" (the tracker's
marker height; for the real hand).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import SetBool

from tic_bringup.outcome import GoalSpec, RolloutOutcome, SlipRule, judge_rollout
from tic_bringup.policy_io import policy_from_msg
from tic_bringup.rollout import (
    FULL_STATE_NAMES,
    RolloutBuffer,
    RolloutRecord,
    RolloutSettings,
    StateAssembler,
    StreamWatchdog,
    state_indices,
)
from tic_bringup.rollout_gate import RolloutGate
from tic_common import realtime
from tic_common.node_main import run_node, spin_until_signal
from tic_common.parameters import declare
from tic_msgs.action import ExecuteRollout
from tic_msgs.msg import ObjectState, PolicyCommand, ReactiveState, SimTruth, Tactile
from tic_recording.mcap_writer import RecordingError, RecordingStorageError, prepare_output_dir

# [s] the end of the hold: the marker counts as seen at the end when the tracker detected it within this
# last stretch (15 frames at 30 Hz); the judged yaw is its latest detection.
HOLD_END_WINDOW = 0.5
HOLD_CHECK_S = 0.05       # [s] the hold's check period (slip, silent streams, a signal)

@dataclass(frozen=True)
class ExecutorConfig:
    slip_source: str
    slip_displacement: float
    goal_yaw: float
    goal_tolerance: float
    state_timeout: float
    stream_timeout: float
    policy_publish_rate: float
    record: bool
    record_dir: str

    def __post_init__(self):
        if self.slip_source not in ("truth", "vision"):
            raise ValueError(f"slip_source={self.slip_source!r}: use 'truth' (simulation) or 'vision' (real hand)")


class RolloutExecutor(Node):
    def __init__(self, **kwargs):
        super().__init__("rollout_executor", **kwargs)
        self.config = ExecutorConfig(
            slip_source=declare(self, "slip_source", "truth", "where slip is judged: 'truth' (sim) or 'vision'"),
            slip_displacement=declare(self, "slip_displacement", 0.005, "[m] slip beyond this ends a rollout",
                                       (0.0005, 0.1)),
            goal_yaw=declare(self, "goal_yaw", math.radians(70.0), "[rad] phi_des", (-math.pi, math.pi)),
            goal_tolerance=declare(self, "goal_tolerance", math.radians(5.0), "[rad] goal half-width", (0.001, 1.0)),
            state_timeout=declare(self, "state_timeout", 15.0,
                                   "[s] wait for tracker, tactile and the reactive node before failing", (0.1, 120.0)),
            stream_timeout=declare(self, "stream_timeout", 2.0,
                                    "[s] a sensor stream silent this long mid-rollout aborts the rollout (a node "
                                    "died); well above the slowest stream's period (camera 33 ms)", (0.05, 60.0)),
            policy_publish_rate=declare(self, "policy_publish_rate", 50.0, "[Hz] policy/command re-publish rate",
                                         (1.0, 1000.0)),
            record=declare(self, "record", True, "record every rollout to MCAP"),
            record_dir=declare(self, "record_dir", "runs/recordings", "folder for the rollout recordings"),
        )
        # before the executor's threads start: they inherit it
        self.nice = realtime.apply_nice(self, declare(self, *realtime.NICE_PARAMETER))
        self.goal = GoalSpec(self.config.goal_yaw, self.config.goal_tolerance)
        self.slip_rule = SlipRule(self.config.slip_displacement)
        self._lock = threading.Lock()
        self._assembler = StateAssembler()
        self._energy_sum = 0.0
        self._energy_count = 0
        self._reactions = 0
        self._applied = np.zeros(3)
        self._truth: SimTruth | None = None
        self._height_ref: float | None = None
        self._slip_ref: float | None = None   # truth slip displacement at the rollout's start
        self._height = 0.0
        self._policy_command: np.ndarray | None = None
        streams = ["tactile", "object/state", "reactive/state"]
        if self.config.slip_source == "truth":
            streams.append("sim/truth")
        self._watchdog = StreamWatchdog(streams, self.config.stream_timeout)

        sensors = ReentrantCallbackGroup()
        self.create_subscription(Tactile, "tactile", self._on_tactile, 10, callback_group=sensors)
        self.create_subscription(ObjectState, "object/state", self._on_object, 10, callback_group=sensors)
        self.create_subscription(ReactiveState, "reactive/state", self._on_reactive, 10, callback_group=sensors)
        self.create_subscription(SimTruth, "sim/truth", self._on_truth, 10, callback_group=sensors)
        self._command_pub = self.create_publisher(PolicyCommand, "policy/command", 10)
        self._enable_client = self.create_client(SetBool, "reactive/enable",
                                                 callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(1.0 / self.config.policy_publish_rate, self._republish, callback_group=sensors)
        self._recorder = None
        self.recorder_node = None
        self.recorder_spinner: RecorderSpinner | None = None   # set by _spin, which runs it
        if self.config.record:
            from tic_recording.recorder import DEFAULT_TOPICS, RolloutRecorder

            try:
                # Checked now, not at the first rollout: a bad folder stops the node at start.
                prepare_output_dir(self.config.record_dir)
            except RecordingStorageError as error:
                raise ValueError(f"parameter record_dir={self.config.record_dir!r} is invalid: {error}; give a "
                                 "writable folder (or -p record:=false)") from None
            # A node of its own (same process, same context, so the same remappings and namespace),
            # spun by a SingleThreadedExecutor in a thread of its own (RecorderSpinner, started by
            # _spin): the recorder takes ~650 messages a second, and on this node's MultiThreadedExecutor
            # its dispatch thread was busy 87 % of the time (py-spy) with the wait set of both, the
            # recorder lost 2000-7600 of the 100 Hz messages per rollout even on an idle machine and fell
            # up to 10 s behind (its reader depth). stop() (from the action thread) drains while the
            # recorder's callbacks keep running.
            self.recorder_node = rclpy.create_node(f"{self.get_name()}_recorder", namespace=self.get_namespace(),
                                                   context=self.context)
            self._recorder = RolloutRecorder(self.recorder_node, DEFAULT_TOPICS, Path(self.config.record_dir),
                                             on_error=self._on_recording_error)
        self._recording_error: str | None = None
        # set by a SIGINT/SIGTERM (stop_after_signal): a running rollout ends as ABORTED with this
        # message and its recording is closed with its outcome; no new goal is accepted
        self._interrupted: str | None = None
        # held from a goal's acceptance to the end of its execute callback (rollout_gate: a signal
        # between the two must still wait for that rollout's result)
        self._gate = RolloutGate()
        self._server = ActionServer(
            self, ExecuteRollout, "execute_rollout", self._execute, goal_callback=self._on_goal,
            cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=MutuallyExclusiveCallbackGroup())
        self.get_logger().info(f"rollout_executor ready (slip judged by {self.config.slip_source})")

    # --- sensor callbacks: only store --------------------------------------------------------
    def _on_tactile(self, msg: Tactile):
        with self._lock:
            self._watchdog.arrived("tactile", time.monotonic())
            self._assembler.add_tactile(msg.force)

    def _on_object(self, msg: ObjectState):
        with self._lock:
            self._watchdog.arrived("object/state", time.monotonic())
            self._assembler.add_object(msg.detected, msg.yaw)
            if msg.detected:
                self._height = msg.height

    def _on_reactive(self, msg: ReactiveState):
        with self._lock:
            self._watchdog.arrived("reactive/state", time.monotonic())
            self._energy_sum += msg.energy
            self._energy_count += 1
            self._reactions += int(msg.reaction)
            self._applied = np.asarray(msg.u, dtype=float)

    def _on_truth(self, msg: SimTruth):
        with self._lock:
            self._watchdog.arrived("sim/truth", time.monotonic())
            self._truth = msg

    def _on_recording_error(self, error):
        # A full disk or a write failure ends the rollout at once: never a silent gap in the data.
        self._recording_error = f"recording failed: {error}"

    def _republish(self):
        if self._policy_command is None:
            return
        msg = PolicyCommand(stroke=[float(v) for v in self._policy_command])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._command_pub.publish(msg)

    # --- rollout --------------------------------------------------------------------------------
    def _on_goal(self, goal):
        if self._interrupted:
            self.get_logger().warning(f"rejecting goal: {self._interrupted}")
            return GoalResponse.REJECT
        try:
            RolloutSettings(goal.dt, goal.horizon, goal.hold_time)
            policy_from_msg(goal.policy, goal.horizon)
        except ValueError as error:
            self.get_logger().error(f"rejecting goal: {error}")
            return GoalResponse.REJECT
        if not self._gate.try_accept():
            self.get_logger().warning("rejecting goal: a rollout is already running")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _slip_now(self) -> tuple[bool, float]:
        with self._lock:
            if self.config.slip_source == "truth":
                if self._truth is None:
                    return False, 0.0
                # Per rollout, like the vision source: the slide since the rollout started (a re-grasp
                # does not re-centre the object, so earlier creep stays in the truth's displacement).
                d = self._truth.slip_displacement - (self._slip_ref or 0.0)
                return self.slip_rule.slipped(d, self._truth.dropped), d
            drop = (self._height_ref - self._height) if self._height_ref is not None else 0.0
            return self.slip_rule.slipped(drop, False), drop

    def _silent_streams(self, where: str, period: float) -> str | None:
        """An error naming the streams that went silent (a node died mid-rollout), or None.

        ``period``: the time since the previous check this check was meant to come after; any more is
        this process's own delay (StreamWatchdog.silent)."""
        with self._lock:
            now = time.monotonic()
            if not self._watchdog.silent(now, period):
                return None
            return (f"{where}: {self._watchdog.describe(now)}. The rollout is not used for learning; its "
                    f"recording up to here is kept.")

    def _take_step_statistics(self) -> tuple[float, int, np.ndarray]:
        with self._lock:
            energy = self._energy_sum / self._energy_count if self._energy_count else 0.0
            reactions = self._reactions
            self._energy_sum, self._energy_count, self._reactions = 0.0, 0, 0
            return energy, reactions, self._applied.copy()

    def _set_reactive(self, enabled: bool) -> str | None:
        if not self._enable_client.wait_for_service(timeout_sec=self.config.state_timeout):
            return "reactive/enable service not available: is reactive_node running?"
        future = self._enable_client.call_async(SetBool.Request(data=enabled))
        deadline = time.monotonic() + self.config.state_timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        if not future.done() or not future.result().success:
            return f"reactive/enable({enabled}) failed"
        return None

    def _wait_ready(self) -> str | None:
        deadline = time.monotonic() + self.config.state_timeout
        while time.monotonic() < deadline:
            if self._interrupted:
                return self._interrupted
            with self._lock:
                if self._assembler.ready:
                    return None
            time.sleep(0.02)
        return (f"no tracker yaw and tactile within {self.config.state_timeout} s: "
                "are the tracker and the hand driver (or sim_hand) running?")

    def _execute(self, goal_handle):
        with self._gate.running():
            return self._run(goal_handle)

    def _run(self, goal_handle):
        goal = goal_handle.request
        settings = RolloutSettings(goal.dt, goal.horizon, goal.hold_time)
        policy = policy_from_msg(goal.policy, goal.horizon)
        names = list(goal.policy.state_names) or list(FULL_STATE_NAMES)
        state_index = state_indices(names)
        metadata = json.loads(goal.metadata_json) if goal.metadata_json else {}
        recording = ""
        error = None
        self._recording_error = None
        if self._recorder is not None:
            metadata = {**metadata, **self._rollout_metadata(goal, settings, metadata)}
            spinner = self.recorder_spinner
            if spinner is not None and not spinner.alive:
                # its thread ended (an exception in a recorder callback): nothing would be recorded
                error = (f"cannot record the rollout: the recorder's thread has stopped ({spinner.failure!r}); "
                         "restart rollout_executor")
            else:
                try:
                    self._recorder.start(goal.experiment or "rollout", goal.trial, goal.rollout, metadata)
                except (RecordingError, ValueError) as failure:   # ValueError: a name the file cannot carry
                    error = f"cannot record the rollout: {failure}"
        error = error or self._set_reactive(goal.reactive_enabled) or self._wait_ready()
        buffer = RolloutBuffer(settings.dt)
        slipped, max_slip, aborted = False, 0.0, error is not None
        if not aborted:
            with self._lock:
                self._height_ref = self._height
                self._slip_ref = self._truth.slip_displacement if self._truth is not None else 0.0
                self._watchdog.restart(time.monotonic())
            self._take_step_statistics()
            self._assembler.sample()  # discard the pre-rollout average
            next_time = time.monotonic()
            for step in range(settings.horizon + 1):
                next_time += settings.dt if step else 0.0
                while time.monotonic() < next_time:
                    time.sleep(min(0.005, max(0.0, next_time - time.monotonic())))
                with self._lock:
                    x, detected = self._assembler.sample()
                energy, reactions, applied = self._take_step_statistics()
                buffer.add_state(x, detected, energy, reactions)
                if step > 0:
                    buffer.add_action(self._policy_command, applied)
                slip, displacement = self._slip_now()
                max_slip = max(max_slip, displacement)
                if goal_handle.is_cancel_requested or self._recording_error or self._interrupted:
                    aborted, error = True, self._recording_error or self._interrupted or "cancelled"
                    break
                error = self._silent_streams(f"step {step} of {settings.horizon}", settings.dt if step else 0.0)
                if error:
                    aborted = True
                    break
                goal_handle.publish_feedback(
                    ExecuteRollout.Feedback(step=step, yaw=float(x[0]), reactive_energy=energy))
                if slip:
                    slipped = True
                    break
                if step < settings.horizon:
                    self._policy_command = np.asarray(policy(x[state_index]), dtype=float)
                    self._republish()
            hold_end = time.monotonic() + settings.hold_time
            end_window = False   # the goal is judged on the yaw at the end of the hold
            while not slipped and not aborted and time.monotonic() < hold_end:
                time.sleep(HOLD_CHECK_S)
                if not end_window and time.monotonic() >= hold_end - HOLD_END_WINDOW:
                    with self._lock:
                        self._assembler.sample()   # from here on, a detection counts as "seen at the end"
                    end_window = True
                slip, displacement = self._slip_now()
                max_slip = max(max_slip, displacement)
                slipped = slip
                error = self._interrupted or self._silent_streams("while holding the last command", HOLD_CHECK_S)
                aborted = error is not None
        result = ExecuteRollout.Result()
        if len(buffer.states) == len(buffer.actions) + 1 and buffer.states:
            record = buffer.finish(slipped, max_slip)
            if not slipped and not aborted and settings.hold_time > 0.0:
                with self._lock:
                    x_end, seen_end = self._assembler.sample()
                record.end_hold(x_end[0], seen_end)
        else:
            record = None

        def judge(aborted_now: bool) -> RolloutOutcome:
            return judge_rollout(record.final_yaw if record else float("nan"), slipped, self.goal, aborted_now,
                                 final_yaw_seen=record.final_yaw_seen if record else False)

        outcome = judge(aborted)
        with self._lock:
            stall_total, stall_max = self._watchdog.stall_total, self._watchdog.stall_max
        if stall_max > 0.25:
            self.get_logger().warning(
                f"rollout {goal.rollout}: this process was not scheduled for up to {stall_max:.2f} s at a time "
                f"({stall_total:.2f} s in all; not counted as silent streams): the machine is saturated, and the "
                "policy acted on state that old. Run fewer other processes beside the graph.")
        # The recording is stopped after the judge, so that its end metadata holds the outcome.
        if self._recorder is not None and self._recorder.recording:
            end = {"outcome": outcome.name, "final_yaw": record.final_yaw if record else None,
                   "final_yaw_seen": bool(record.final_yaw_seen) if record else False,
                   "slipped": slipped, "aborted": aborted, "error": error or "", "slip_displacement": max_slip,
                   "reactions": int(record.total_reactions) if record else 0,
                   "executor_stall_s": {"total": stall_total, "max": stall_max}}
            try:
                stopped = self._recorder.stop(end)
                recording = str(stopped)
                summary = f"recording {stopped.summary()}"
                lossy = (any(stopped.lost.values()) or any(stopped.dropped.values()) or stopped.unaccounted
                         or stopped.tail_unverified)
                # Two call sites: rclpy's logger refuses one call site with changing severities.
                if lossy:
                    self.get_logger().warning(summary)
                else:
                    self.get_logger().info(summary)
            except RecordingError as failure:
                aborted, error = True, f"recording failed: {failure}"
                outcome = judge(aborted)
        self._policy_command = None
        self._fill_result(result, record, names, outcome, error, max_slip, recording, settings)
        if aborted:
            self.get_logger().error(f"rollout aborted: {error}")
            goal_handle.abort() if not goal_handle.is_cancel_requested else goal_handle.canceled()
        else:
            goal_handle.succeed()
        return result

    def destroy_node(self):
        if self.recorder_node is not None:
            self._recorder.destroy()            # a file still open is closed, not lost
            self.recorder_node.destroy_node()
            self.recorder_node = None
        return super().destroy_node()

    def stop_after_signal(self, timeout: float = 15.0) -> None:
        """SIGINT/SIGTERM (spin_until_signal; the executor still spins): end a running rollout now, as
        ABORTED with a message saying why, and wait (bounded) until its recording is closed with that
        outcome and the learner has its result."""
        self._interrupted = ("the rollout executor was stopped by a signal (SIGINT or SIGTERM); "
                             "the recording up to here is kept")
        if not self._gate.busy:
            return                    # no rollout accepted or running: nothing to end or to deliver
        # an accepted goal whose execute callback has not begun runs now (the executor still spins),
        # sees the signal and ends ABORTED at once
        if not self._gate.wait_idle(timeout):
            self.get_logger().error(f"the running rollout did not end within {timeout:.0f} s of the signal")
            return
        # The action server sends the result after the execute callback has returned, as a task of
        # this executor, and DDS delivers it from its own threads: both need the process to live on a
        # little (measured: with the node shut down at once, the learner got no result within 30 s
        # under load, every time).
        time.sleep(RESULT_DELIVERY_S)

    def _rollout_metadata(self, goal, settings: RolloutSettings, request_metadata: dict) -> dict:
        """What a rollout file must say about how it was run (start metadata, beside the request's)."""
        msg = goal.policy
        policy = {
            "policy_type": msg.policy_type, "state_names": list(msg.state_names), "state_dim": int(msg.state_dim),
            "action_dim": int(msg.action_dim), "theta": [float(v) for v in msg.theta],
            "action_lower": [float(v) for v in msg.action_lower], "action_upper": [float(v) for v in msg.action_upper],
            "state_offset": [float(v) for v in msg.state_offset], "state_scale": [float(v) for v in msg.state_scale],
            "seed": int(msg.seed),
        }
        return {
            "policy": policy,
            "seed": request_metadata.get("seed", int(msg.seed)),
            "rollout_settings": {"dt": settings.dt, "horizon": settings.horizon, "hold_time": settings.hold_time,
                                 "reactive_enabled": bool(goal.reactive_enabled)},
            "goal": {"goal_yaw": self.goal.phi_des, "goal_tolerance": self.goal.tolerance},
            "slip": {"source": self.config.slip_source, "displacement_limit": self.config.slip_displacement},
        }

    def _fill_result(self, result, record: RolloutRecord | None, names, outcome: RolloutOutcome, error,
                     max_slip: float, recording: str, settings: RolloutSettings):
        traj = result.trajectory
        traj.dt = settings.dt
        traj.state_names = list(FULL_STATE_NAMES)
        traj.state_dim, traj.action_dim = len(FULL_STATE_NAMES), 3
        if record is not None:
            traj.length = record.length
            traj.states = record.states.ravel().tolist()
            traj.actions = record.actions.ravel().tolist()
            traj.applied = record.applied.ravel().tolist()
            traj.reactive_energy = record.reactive_energy.tolist()
            traj.reactions = [int(v) for v in record.reactions]
            traj.yaw_detected = [bool(v) for v in record.yaw_detected]
            result.outcome.final_yaw = record.final_yaw
            result.outcome.reactions = record.total_reactions
        result.outcome.outcome = int(outcome)
        result.outcome.slip_displacement = float(max_slip)
        result.outcome.recording = recording
        result.outcome.message = error or outcome.name.lower()


RESULT_DELIVERY_S = 1.0   # [s] after a signal: the rollout's result is sent and delivered meanwhile


class RecorderSpinner:
    """The recorder's node on a SingleThreadedExecutor in a thread of its own, until stop().

    Like spin_until_signal's thread: spin_once in a loop, so that the thread has left the executor
    before it is shut down."""

    def __init__(self, node, poll: float = 0.2, on_failure=None):
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._poll = poll
        self._stop = threading.Event()
        self._on_failure = on_failure
        self.failure: BaseException | None = None
        self._thread = threading.Thread(target=self._spin, name="recorder", daemon=True)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self._executor.context.ok():
                self._executor.spin_once(timeout_sec=self._poll)
        except ExternalShutdownException:
            pass
        except BaseException as error:  # noqa: BLE001 - raised by stop(), in the caller's thread
            self.failure = error
            if self._on_failure is not None:
                self._on_failure(error)   # a running rollout ends at its next step, not silently unrecorded

    def start(self) -> RecorderSpinner:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)
        self._executor.shutdown(timeout_sec=0.0)
        if self.failure is not None:
            raise self.failure


def _spin(node) -> int:
    # On SIGINT/SIGTERM the executor keeps spinning while a running rollout ends (ABORTED, its
    # recording drained and closed with the outcome, the result sent): rclpy's handlers are off.
    # The recorder's thread spins on until after that.
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    recorder = None
    if node.recorder_node is not None:
        recorder = node.recorder_spinner = RecorderSpinner(
            node.recorder_node, on_failure=lambda error: node._on_recording_error(
                f"the recorder's thread stopped: {error!r}")).start()
    try:
        return spin_until_signal(executor, node.stop_after_signal)
    finally:
        if recorder is not None:
            recorder.stop()


def main(args=None) -> int:
    # a start error (bad parameter, a recording that cannot be set up): one line, exit 1
    return run_node("rollout_executor", RolloutExecutor, _spin, args=args, errors=(RecordingError,),
                    rclpy_signal_handlers=False)


if __name__ == "__main__":
    sys.exit(main())
