"""sim_hand: the simulated hand and object as a ROS 2 node (a thin adapter around hand_model).

Publishes the same topics as hand_driver (tactile, hand/state, hand/grasp_bounds) plus the camera
(camera/image_raw, camera/camera_info, rendered by camera_model) and sim/truth (evaluation only).
Subscribes hand/command; serves hand/reset_grasp (refused after a drop unless operator_confirmed).

Timing: the physics runs on its own clock of ticks of exactly 1 / tactile_rate_hz; each tick advances
the model by that step and publishes one sample stamped with the tick's nominal time. A wall timer
paces the ticks: when a timer callback comes late (a loaded machine), the ticks that fell due are run
back to back (at most MAX_CATCH_UP_TICKS at once, beyond that the simulation lags and says so), so the
published rate stays the configured one and the physics is a function of the seed and the command
sequence only, never of callback jitter. The camera renders and publishes in a child process
(camera_process) from the state each tick hands it.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.time import Time

from tic_common import realtime
from tic_common.node_main import run_node
from tic_common.parameters import declare
from tic_hand_driver.hand_model import PRESETS, HandModel, ResetOutcome, params_from_object, randomized_params
from tic_msgs.msg import GraspBounds, HandCommand, HandState, SimTruth, Tactile
from tic_msgs.srv import ResetGrasp

RELIABLE_10 = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
LATCHED_1 = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# How far below the fingers a dropped object is drawn: out of the camera's view.
DROPPED_HEIGHT_M = -0.5
# Ticks run in one late timer callback at most; more than that and the simulation falls behind.
MAX_CATCH_UP_TICKS = 10


@dataclass(frozen=True)
class SimNodeConfig:
    """Snapshot of the node's parameters, read once at start."""

    object: str
    seed: int
    randomise: bool
    tactile_rate_hz: float
    camera_rate_hz: float
    fsr_calibration_file: str
    realtime_priority: int = realtime.DEFAULT_PRIORITY
    lock_memory: bool = False
    reflex_in_process: bool = False


# name: (default, description, (low, high) or None)
PARAMETERS = {
    "object": ("cup", f"object preset, one of {sorted(PRESETS)}", None),
    "seed": (0, "seed of the trial: object/sensor randomisation and all sensor noise", (0, 2**31 - 1)),
    "randomise": (True, "draw object and sensor parameters from the seed (false: the nominal preset)", None),
    "tactile_rate_hz": (100.0, "[Hz] tactile, hand/state and sim/truth rate; each tick advances the "
                        "physics by exactly 1/rate", (100.0, 1000.0)),
    "camera_rate_hz": (30.0, "[Hz] camera/image_raw and camera_info rate; 0 switches the camera off",
                       (0.0, 60.0)),
    "fsr_calibration_file": ("", "FSR calibration YAML (tic_hand_driver.fsr_calibration) used to turn "
                             "simulated counts into newtons; empty: the per-part calibration of the trial",
                             None),
    # the physics tick is the hand loop's first stage here; the camera thread stays at normal priority
    realtime.PRIORITY_PARAMETER[0]: realtime.PRIORITY_PARAMETER[1:],
    realtime.LOCK_MEMORY_PARAMETER[0]: realtime.LOCK_MEMORY_PARAMETER[1:],
    "reflex_in_process": (False, "run the reactive slip law (tic_reactive) in this process, in the physics "
                          "tick: tactile -> law -> the next tick's command with no middleware hop; publishes "
                          "hand/command and reactive/state as reactive_node does, takes its parameters, and "
                          "ignores hand/command from others (start no reactive_node beside it)", None),
}


def validate_parameters(values: dict) -> SimNodeConfig:
    """Check parameter values; the error names the parameter, the bad value and what is allowed."""
    if values["object"] not in PRESETS:
        raise ValueError(f"parameter 'object' = {values['object']!r}: choose one of {sorted(PRESETS)}")
    for name in ("seed", "tactile_rate_hz", "camera_rate_hz", "realtime_priority"):
        low, high = PARAMETERS[name][2]
        value = values[name]
        if not (isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high):
            raise ValueError(f"parameter '{name}' = {value!r}: allowed range [{low}, {high}]")
    return SimNodeConfig(object=str(values["object"]), seed=int(values["seed"]),
                         randomise=bool(values["randomise"]), tactile_rate_hz=float(values["tactile_rate_hz"]),
                         camera_rate_hz=float(values["camera_rate_hz"]),
                         fsr_calibration_file=str(values["fsr_calibration_file"]),
                         realtime_priority=int(values.get("realtime_priority", realtime.DEFAULT_PRIORITY)),
                         lock_memory=bool(values.get("lock_memory", False)),
                         reflex_in_process=bool(values.get("reflex_in_process", False)))


def _load_fsr_calibration(path: str):
    if not path:
        return None
    from tic_hand_driver.fsr_calibration import FsrCalibration
    return FsrCalibration.from_yaml(path)


class SimHandNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sim_hand", **kwargs)
        self.config = self._declare_and_read()
        cfg = self.config
        # every thread of this process (the camera is a process of its own at normal priority, see
        # camera_process)
        self.realtime = realtime.apply_realtime(self, cfg.realtime_priority, cfg.lock_memory)
        from tic_objects.objects import load_object

        self.object_spec = load_object(cfg.object)   # once; the physics and the camera take it from here
        self.sim_params = randomized_params(self.object_spec, cfg.seed) if cfg.randomise \
            else params_from_object(self.object_spec)
        self.model = HandModel(self.sim_params, seed=cfg.seed,
                               fsr_calibration=_load_fsr_calibration(cfg.fsr_calibration_file))
        self._period = 1.0 / cfg.tactile_rate_hz
        self._period_ns = round(1e9 / cfg.tactile_rate_hz)
        self._clock_origin_ns = None        # wall time of tick 0
        self._ticks = 0                     # ticks run (or skipped) since the origin
        self.lagged_ticks = 0               # ticks skipped because the machine could not keep up
        self._command = self.model.command
        self._reported = set()              # one warning per kind of bad command, not one per message

        physics_group = MutuallyExclusiveCallbackGroup()   # model access: tick, command, reset
        self._tactile_pub = self.create_publisher(Tactile, "tactile", RELIABLE_10)
        self._state_pub = self.create_publisher(HandState, "hand/state", RELIABLE_10)
        self._truth_pub = self.create_publisher(SimTruth, "sim/truth", RELIABLE_10)
        self._bounds_pub = self.create_publisher(GraspBounds, "hand/grasp_bounds", LATCHED_1)
        self._reflex = None
        if cfg.reflex_in_process:
            # the law from its one home; the command then comes from the tick itself, not the topic
            from tic_reactive.reactive_node import REFLEX_PARAMETERS, declare_reflex_parameters
            from tic_reactive.reflex_ports import ReflexPorts
            self._reflex = ReflexPorts(self, declare_reflex_parameters(self, REFLEX_PARAMETERS))
            self.get_logger().info(f"reflex in process: {self._reflex.describe()}")
        else:
            self.create_subscription(HandCommand, "hand/command", self._on_command, RELIABLE_10,
                                     callback_group=physics_group)
        self.create_service(ResetGrasp, "hand/reset_grasp", self._on_reset, callback_group=physics_group)
        self.create_timer(self._period, self._on_tick, callback_group=physics_group)
        self._setup_camera()
        self._publish_bounds()
        self.add_on_set_parameters_callback(self._refuse_parameter_changes)
        lower, upper = self.model.grasp_bounds
        self.get_logger().info(
            f"sim_hand: {cfg.object} ({'randomised' if cfg.randomise else 'nominal'}, seed {cfg.seed}), "
            f"tactile {cfg.tactile_rate_hz:g} Hz, camera {cfg.camera_rate_hz:g} Hz; grasp bounds "
            f"{np.round(lower, 3).tolist()} .. {np.round(upper, 3).tolist()}")

    # ---- parameters -------------------------------------------------------------------------
    def _declare_and_read(self) -> SimNodeConfig:
        values = {}
        for name, (default, description, bounds) in PARAMETERS.items():
            values[name] = declare(self, name, default, description, bounds, read_only=True)
        return validate_parameters(values)

    def _refuse_parameter_changes(self, changes):
        ours = [p.name for p in changes if p.name in PARAMETERS]
        if ours:
            return SetParametersResult(successful=False,
                                       reason=f"{ours} are read once at start; restart sim_hand to change them")
        return SetParametersResult(successful=True)

    # ---- camera -------------------------------------------------------------------------------
    def _setup_camera(self):
        self._camera = None
        if self.config.camera_rate_hz <= 0.0:
            self.get_logger().info("camera off (camera_rate_hz = 0)")
            return
        try:
            from tic_hand_driver.camera_model import CameraModel  # noqa: F401 - available here, in the child too
        except ImportError as error:
            self.get_logger().warning(f"camera model not available ({error}): no camera/image_raw")
            return
        import pickle

        from tic_hand_driver.camera_process import CameraFeed, CameraSettings
        from tic_hand_driver.sim_camera import camera_params_for

        # The camera renders and publishes in a process of its own (camera_process; its docstring has
        # the measurements): in a thread of this process its render, message and publish held the
        # interpreter lock the physics tick and the command it waits for need for up to 11 ms, and
        # with eight busy processes stamp -> hand/command p99 was 7-15 ms. As an executor callback
        # before that, a frame held up the tick behind it, whose catch-up then published bursts of up
        # to 10 ticks. Each tick hands the child its state (post, a few microseconds); the child
        # renders the newest at its frame time and stamps it with that tick's time, as before.
        # Markers and camera placement from the object file (tic_objects), the trial's true radius.
        settings = CameraSettings(
            camera_params=pickle.dumps(camera_params_for(self.object_spec, self.sim_params)),
            seed=self.config.seed, rate_hz=self.config.camera_rate_hz,
            node_name=f"{self.get_name()}_camera", namespace=self.get_namespace(),
            image_topic=self.resolve_topic_name("camera/image_raw"),
            info_topic=self.resolve_topic_name("camera/camera_info"),
            domain_id=self.context.get_domain_id(), favoured=self.realtime.granted)
        self._camera = CameraFeed(settings, on_exit=self._camera_exited)
        self._post_exposure(self.model.truth, None)

    def _camera_exited(self, code: int):
        if self.context.ok():
            self.get_logger().error(f"the camera process ({self.get_name()}_camera) exited with code {code}: "
                                    "no more camera/image_raw; its error is above in this log")

    def _post_exposure(self, truth, stamp):
        """Hand the camera the state a frame taken now would show (stamp None: its own clock's now)."""
        if self._camera is not None:
            height = DROPPED_HEIGHT_M if truth.dropped else -truth.slip_displacement
            self._camera.post(truth.yaw, height,
                              None if stamp is None else stamp.sec * 10**9 + stamp.nanosec)

    def destroy_node(self):
        if getattr(self, "_camera", None) is not None:
            self._camera.close()
        return super().destroy_node()

    # ---- physics --------------------------------------------------------------------------------
    def _on_command(self, msg: HandCommand):
        stroke = np.asarray(msg.stroke, dtype=float)
        if not np.all(np.isfinite(stroke)):
            self._warn_once("nan", f"hand/command {stroke.tolist()} has a non-finite stroke: ignored, "
                                   f"holding {np.round(self._command, 3).tolist()}")
            return
        clipped = np.clip(stroke, 0.0, 1.0)
        if np.any(clipped != stroke):
            self._warn_once("range", f"hand/command {stroke.tolist()} is outside the actuator range [0, 1]: "
                                     f"clipped to {clipped.tolist()}")
        self._command = clipped

    def _warn_once(self, kind: str, text: str):
        if kind not in self._reported:
            self._reported.add(kind)
            self.get_logger().warning(text + " (further such commands are handled the same way silently)")

    def _on_tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._clock_origin_ns is None:
            self._clock_origin_ns = now_ns - self._period_ns
        due = (now_ns - self._clock_origin_ns) // self._period_ns - self._ticks
        ahead_ns = self._clock_origin_ns + (self._ticks + 1) * self._period_ns - now_ns
        if due <= 0:
            # The timer's first callback came later than its grid (start-up), so the origin sat after
            # the grid and every later, punctual callback found its tick not yet due: it ran one
            # callback later, stamped up to a period (10 ms) before it was published (measured: stamp
            # -> hand/command 11.4 ms median at real-time priority, 1.4 ms of it the loop). Move the
            # origin back onto the callback (0 < ahead <= one period): a timer callback never comes
            # before its grid time, so the origin moves only until it sits on the grid, by the first
            # callback's lateness in all, and the simulated clock keeps real time.
            self._clock_origin_ns -= ahead_ns
            due = 1
        if due > MAX_CATCH_UP_TICKS:
            skipped = due - MAX_CATCH_UP_TICKS
            self.lagged_ticks += skipped
            self._ticks += skipped
            due = MAX_CATCH_UP_TICKS
            self.get_logger().warning(
                f"sim_hand cannot keep up with {self.config.tactile_rate_hz:g} Hz: the simulation lags real "
                f"time by {self.lagged_ticks * self._period:.3f} s in total", throttle_duration_sec=5.0)
        for _ in range(due):
            self._ticks += 1
            self._tick(Time(nanoseconds=self._clock_origin_ns + self._ticks * self._period_ns).to_msg())

    def _tick(self, stamp):
        self.model.step(self._command, self._period)
        reading = self.model.read_tactile()
        truth = self.model.truth
        self._post_exposure(truth, stamp)

        tactile = Tactile()
        tactile.header.stamp = stamp
        tactile.force = [float(v) for v in reading.force]
        tactile.raw = [int(v) for v in reading.raw]
        tactile.valid = [bool(v) for v in reading.valid]
        self._tactile_pub.publish(tactile)

        state = HandState()
        state.header.stamp = stamp
        state.stroke = [float(v) for v in truth.stroke]
        state.commanded_stroke = [float(v) for v in self._command]
        state.status = HandState.STATUS_OK
        self._state_pub.publish(state)

        out = SimTruth()
        out.header.stamp = stamp
        out.yaw, out.yaw_rate = truth.yaw, truth.yaw_rate
        out.slip_displacement, out.slip_velocity = truth.slip_displacement, truth.slip_velocity
        out.normal_force = [float(v) for v in truth.normal_force]
        out.stroke = [float(v) for v in truth.stroke]
        out.dropped = truth.dropped
        out.object_name = self.config.object
        self._truth_pub.publish(out)
        if self._reflex is not None:
            # the law on this sample, after hand/state (which reports the command this tick ran with);
            # its command drives the next tick, as a reactive_node's command that arrived before the
            # next tick would (the physics then no longer depends on DDS timing)
            command = self._reflex.on_sample(tactile.header, tactile.force, tactile.valid)
            if command is not None:
                self._command = np.clip(np.asarray(command, dtype=float), 0.0, 1.0)

    def _on_reset(self, request, response):
        was_dropped = self.model.dropped
        outcome = self.model.reset_grasp(operator_confirmed=request.operator_confirmed)
        response.grasp_stroke = [float(v) for v in self.model.hold_stroke]
        if outcome is ResetOutcome.REFUSED_DROPPED:
            response.success = False
            response.message = ("refused: the object was dropped (irreversible). Put it back into the hand, "
                                "then call again with operator_confirmed: true")
            self.get_logger().warning(f"hand/reset_grasp {response.message}")
            return response
        self._command = self.model.command
        self._post_exposure(self.model.truth, None)
        self._publish_bounds()
        response.success = True
        response.message = ("object put back by the operator; hand at the registered grasp" if was_dropped
                            else "hand back at the registered grasp strokes; the object is not re-centred "
                                 "(yaw offset and slip as they are)")
        self.get_logger().info(f"hand/reset_grasp: {response.message}")
        return response

    def _publish_bounds(self):
        lower, upper = self.model.grasp_bounds
        msg = GraspBounds()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.lower = [float(v) for v in lower]
        msg.upper = [float(v) for v in upper]
        msg.hold = [float(v) for v in self.model.hold_stroke]  # the command equals this state after a reset
        self._bounds_pub.publish(msg)


def _spin(node) -> int:
    # Single-threaded on purpose. With a MultiThreadedExecutor(2), sim_hand stopped publishing for
    # 0.7-2.9 s in every rollout of a whole-graph run on this 2-vCPU VM, and it fell 10 s behind
    # real time in 4 rollouts. The physics tick and the camera render then competed for the GIL
    # across two threads. Single-threaded, the longest tactile gap was 0.08-0.22 s and the lag
    # was 0.1 s (tests/test_learning_graph.py checks the gap). The camera renders in its own
    # plain thread (see _setup_camera), outside the executor.
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.spin()
    return 0


def main(args=None) -> int:
    # bad parameters or an unreadable calibration file: one line, exit 1; SIGTERM stops it like Ctrl-C
    return run_node("sim_hand", SimHandNode, _spin, args=args)


if __name__ == "__main__":
    sys.exit(main())
