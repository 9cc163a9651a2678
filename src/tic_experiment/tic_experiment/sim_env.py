"""The trial's environment in one process, without ROS: the same pure modules the nodes wrap.

    sim_hand       -> tic_hand_driver.hand_model.HandModel and camera_model.CameraModel
    tracker        -> tic_tracker.marker_pose.MarkerTracker (real ArUco detection on rendered pixels)
    reactive_node  -> tic_reactive.slip_law.ReactiveController, one command per tactile sample
    executor       -> rollout.StateAssembler / RolloutBuffer, outcome.SlipRule on the simulator truth

Stepped on the simulator's clock, as fast as the CPU allows, so the full Table I (60 trials) runs
in minutes instead of hours. Differences from the graph, kept on purpose: no DDS latency (the
graph's tactile-to-command latency is about a millisecond, a tenth of the tactile period), and the
camera is rendered once per control step (the executor only ever uses the latest yaw at a step),
not at 30 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tic_bringup.learning import LearnerSettings, TicLearner, learner_force_scale
from tic_bringup.outcome import GoalSpec, RolloutOutcome, SlipRule, judge_rollout
from tic_bringup.rollout import (
    GRAPH_CAMERA_LATENCY_S,
    Addition,
    RolloutBuffer,
    RolloutRecord,
    RolloutSettings,
    StateAssembler,
    Strategy,
    policy_slew_rate,
    state_indices,
)
from tic_bringup.trial import ObjectDropped, RolloutRequest, TrialResult, run_trial


@dataclass(frozen=True)
class InProcessConfig:
    tactile_rate: float = 100.0  # [Hz] as sim_hand's default
    reactive_gain: tuple | None = None  # default: tic_reactive's DEFAULT_GAIN
    alpha_des: float | None = None  # the reflex's set point of eq. (9); default: the paper's (SlipLaw's)
    policy_slew_rate: float = 0.0  # [stroke/s] as reactive_node's default (the paper: none); see Addition
    slip_rule: SlipRule = SlipRule()
    camera_rate: float = 30.0  # [Hz] as sim_hand's camera
    ready_timeout: float = 2.0  # [s] of simulated time to wait for the first detection at the grasp
    # [s] camera frames during the hold (the goal is judged at the last one). 2 s: the tracker keeps its
    # lock over a slow hold, and each frame of the 8-marker ring costs about 0.1 s to render.
    hold_frame_period: float = 2.0
    use_camera: bool = True  # False: yaw from the truth (only for fast unit tests of the loop)
    # [s] age of the yaw at each step: the camera frame the step uses is taken this long before the
    # step's boundary. 0 here = a frame at the boundary (unit tests of the loop); the experiment runner
    # gives GRAPH_CAMERA_LATENCY_S, the graph's. Rounded to tactile ticks.
    camera_latency: float = 0.0
    # SimParams fields scaled after the trial's randomisation ((field, factor) pairs): a sensitivity band's
    # level (tic_experiment.band); () = the object file's constants, as Table I runs them.
    sim_scales: tuple = ()


class InProcessHandEnv:
    def __init__(self, obj, seed: int, config: InProcessConfig | None = None, calibration=None):
        """obj: the object (tic_objects ObjectSpec, loaded once by the caller) or its name (loaded here)."""
        from tic_hand_driver.hand_model import HandModel, randomized_params, scaled_params
        from tic_hand_driver.sim_camera import camera_rng
        from tic_reactive.calibration import SlipCalibration
        from tic_reactive.reactive_node import DEFAULT_GAIN
        from tic_reactive.slip_law import ControllerConfig, ReactiveController, SlipLaw

        self.config = config or InProcessConfig()
        self.object = obj = _object(obj)
        self.params = scaled_params(randomized_params(obj, seed), self.config.sim_scales)
        self.model = HandModel(self.params, seed=seed)
        if calibration is None:  # the object file's calibration, as the graph's reactive_node loads it
            calibration = SlipCalibration.load(obj.slip_calibration_file)
        self.calibration = calibration
        gain = self.config.reactive_gain or DEFAULT_GAIN
        self.controller = ReactiveController(ControllerConfig(
            law=SlipLaw(gain=gain, calibration=self.calibration,
                        **({} if self.config.alpha_des is None else {"alpha_des": self.config.alpha_des})),
            tactile_timeout=0.05, policy_timeout=1e9,
            policy_slew_rate=self.config.policy_slew_rate))
        self._rng = camera_rng(seed)
        self._camera = self._tracker = None
        if self.config.use_camera:
            from tic_hand_driver.camera_model import CameraModel
            from tic_hand_driver.sim_camera import camera_params_for
            from tic_tracker.marker_layout import MarkerLayout
            from tic_tracker.marker_pose import CameraIntrinsics, MarkerTracker, TrackerConfig

            self._camera = CameraModel(camera_params_for(obj, self.params))
            info = self._camera.camera_info()
            # The tracker gets the object file's layout with its nominal radius, as the graph's tracker
            # does (marker_layout_file), not the trial's randomised radius that only the renderer knows.
            self._tracker = MarkerTracker(TrackerConfig(
                layout=MarkerLayout.from_mapping(obj.marker_layout)))
            self._tracker.set_intrinsics(CameraIntrinsics.from_camera_info(
                info["k"], info["d"], info["width"], info["height"], info["distortion_model"]))

    # --- the Environment protocol -------------------------------------------------------------
    def reset(self, operator_confirmed: bool = False):
        from tic_hand_driver.hand_model import ResetOutcome

        if self.model.reset_grasp(operator_confirmed) is ResetOutcome.REFUSED_DROPPED:
            raise ObjectDropped("reset refused: the object was dropped and no operator confirmed")
        lower, upper = self.model.grasp_bounds
        # As reactive_node on hand/grasp_bounds: the command equals the hold state until a policy speaks.
        self.controller.new_grasp(lower, upper, self.model.hold_stroke)
        if self._tracker is not None and operator_confirmed:
            # The yaw reference is the grasp the operator set up. A re-grasp between rollouts does not
            # re-centre the object, so its yaw there is measured against that reference, not zeroed.
            self._tracker.rezero()
        return lower, upper

    def _observe(self, assembler: StateAssembler) -> None:
        truth = self.model.truth
        if self._tracker is None:
            assembler.add_object(True, truth.yaw)
            return
        image = self._camera.render(truth.yaw, -truth.slip_displacement, self._rng)
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        observation = self._tracker.process(grey, self.model.time)
        assembler.add_object(observation.detected, observation.yaw)

    def _tick(self, assembler: StateAssembler | None, stats: list):
        reading = self.model.read_tactile()
        now = self.model.time
        out = self.controller.step(reading.force, now, now, reading.valid)
        if out.command is not None:
            self.model.step(np.asarray(out.command), 1.0 / self.config.tactile_rate)
        if assembler is not None:
            assembler.add_tactile(reading.force)
        if math.isfinite(out.energy):
            stats[0] += out.energy
            stats[1] += 1
            stats[2] += int(out.reaction)
        stats[3] = np.asarray(out.command if out.command is not None else self.model.command)

    def run_rollout(self, policy, request: RolloutRequest) -> tuple[RolloutRecord, RolloutOutcome]:
        settings = request.settings
        self.controller.set_enabled(request.strategy.reactive_enabled)
        names = request.strategy.state_names
        index = state_indices(names)
        ticks_per_step = max(1, round(settings.dt * self.config.tactile_rate))
        assembler, buffer = StateAssembler(), RolloutBuffer(settings.dt)
        stats = [0.0, 0, 0, self.model.command]
        # u_p until a policy speaks is the re-grasp's hold stroke (controller.new_grasp in reset)
        initial_command = np.array(self.model.hold_stroke, dtype=float)
        # Settle at the grasp until the tracker has a detection (as the executor waits for a fresh
        # state): at most `ready_timeout` of simulated time, one camera frame at a time.
        frame_ticks = max(1, round(self.config.tactile_rate / self.config.camera_rate))
        for _ in range(max(1, int(self.config.ready_timeout * self.config.camera_rate))):
            for _ in range(frame_ticks):
                self._tick(assembler, stats)
            self._observe(assembler)
            if assembler.ready:
                break
        slip_rule, max_slip, slipped = self.config.slip_rule, 0.0, False
        # Slip is judged per rollout (as the tracker's marker height is on the real hand): the slide of
        # this rollout, from where the re-grasp left the object (earlier creep is not re-centred).
        slip0 = self.model.truth.slip_displacement
        if not assembler.ready:
            buffer.notes = [f"no marker detection within {self.config.ready_timeout} s at the grasp"]
            record = RolloutRecord(settings.dt, np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)),
                                   np.zeros(0), np.zeros(0, dtype=int), np.zeros(0, dtype=bool),
                                   notes=buffer.notes)
            return record, RolloutOutcome.ABORTED
        assembler.sample()
        stats[:3] = [0.0, 0, 0]
        lag_ticks = min(ticks_per_step - 1, max(0, round(self.config.camera_latency * self.config.tactile_rate)))

        def run_step():   # the step's ticks, with its camera frame lag_ticks before the boundary
            for _ in range(ticks_per_step - lag_ticks):
                self._tick(assembler, stats)
            self._observe(assembler)
            for _ in range(lag_ticks):
                self._tick(assembler, stats)

        run_step()
        u_p = None
        for step in range(settings.horizon + 1):
            x, detected = assembler.sample()
            energy = stats[0] / stats[1] if stats[1] else 0.0
            buffer.add_state(x, detected, energy, stats[2])
            if step > 0:
                buffer.add_action(u_p, stats[3])
            stats[:3] = [0.0, 0, 0]
            truth = self.model.truth
            max_slip = max(max_slip, truth.slip_displacement - slip0)
            if slip_rule.slipped(truth.slip_displacement - slip0, truth.dropped):
                slipped = True
                break
            if step == settings.horizon:
                break
            u_p = np.asarray(policy(x[index]), dtype=float)
            self.controller.set_policy(u_p, now=self.model.time)
            run_step()
        hold_ticks = int(settings.hold_time * self.config.tactile_rate)
        frame_every = max(1, round(self.config.hold_frame_period * self.config.tactile_rate))
        end = StateAssembler()   # the tracker during the hold: the goal is judged at its end
        end.yaw = float(buffer.states[-1][0])
        for i in range(1, hold_ticks + 1):
            if slipped:
                break
            self._tick(None, stats)
            if i % 10 == 0:
                truth = self.model.truth
                max_slip = max(max_slip, truth.slip_displacement - slip0)
                slipped = slip_rule.slipped(truth.slip_displacement - slip0, truth.dropped)
            if i % frame_every == 0 or i == hold_ticks:
                end.yaw_fresh = False   # seen = detected in the last frame of the hold
                self._observe(end)
        record = buffer.finish(slipped, max_slip)
        record.initial_command = initial_command
        if hold_ticks and not slipped:
            record.end_hold(end.yaw, end.yaw_fresh)
        return record, judge_rollout(record.final_yaw, slipped, request_goal(request),
                                     final_yaw_seen=record.final_yaw_seen)


def _object(obj):
    """An ObjectSpec as it is, or a name loaded once here (tests and benchmarks name the object)."""
    if hasattr(obj, "physical"):
        return obj
    from tic_objects.objects import load_object

    return load_object(obj)


def request_goal(request: RolloutRequest) -> GoalSpec:
    return GoalSpec(request.metadata["goal_yaw"], request.metadata.get("goal_tolerance", math.radians(5.0)))


def run_inprocess_trial(args, obj, strategy: Strategy, trial: int, seed: int) -> TrialResult:
    """The experiment runner's in-process backend (same arguments as the graph backend); obj is the
    object (ObjectSpec) or its name, loaded once here and passed down."""
    obj = _object(obj)
    object_name = obj.name
    env, learner, settings, goal = inprocess_trial_parts(args, obj, strategy, seed)
    return run_trial(env, learner, strategy, settings, goal, experiment=f"{strategy.value}_{object_name}",
                     object_name=object_name, trial=trial, seed=seed, max_rollouts=args.max_rollouts,
                     progress=lambda line: print("   " + line, flush=True))


def inprocess_trial_parts(args, obj, strategy: Strategy, seed: int):
    """(env, learner, rollout settings, goal) of an in-process trial of `obj` (ObjectSpec) at `seed`, as
    the runner's arguments set them: what run_inprocess_trial runs, and what the transfer check
    (tic_experiment.transfer) learns on and runs a learned policy on."""
    additions = Addition.parse(getattr(args, "additions", ()))
    calibration = None
    if getattr(args, "calibration_file", None):   # a band level's own slip calibration (tic_experiment.band)
        from tic_reactive.calibration import SlipCalibration

        calibration = SlipCalibration.load(args.calibration_file)
    sim_scales = tuple((name, float(factor)) for name, factor in (getattr(args, "sim_scales", None) or {}).items())
    # the reflex's K and alpha_des when the run set them (experiment --gain / --alpha-des: its settings)
    gain, alpha_des = getattr(args, "reflex_gain", None), getattr(args, "reflex_alpha_des", None)
    env = InProcessHandEnv(obj, seed, InProcessConfig(policy_slew_rate=policy_slew_rate(additions),
                                                      camera_latency=getattr(args, "camera_latency",
                                                                             GRAPH_CAMERA_LATENCY_S),
                                                      sim_scales=sim_scales,
                                                      reactive_gain=None if gain is None else tuple(gain),
                                                      alpha_des=alpha_des),
                           calibration=calibration)
    overrides = dict(getattr(args, "learner_overrides", {}))
    if alpha_des is not None:   # the TIC cost's E_r and the visuo-tactile f_des follow the reflex's set point
        overrides["alpha_des"] = float(alpha_des)
    goal = GoalSpec(obj.goal_turn_rad)
    settings = RolloutSettings(args.dt, args.horizon, args.hold_time)
    learner = TicLearner(strategy, LearnerSettings(horizon=args.horizon, phi_des=goal.phi_des,
                                                   max_policy_iter=args.max_policy_iter,
                                                   force_scale=learner_force_scale(env.calibration),
                                                   additions=additions, **overrides),
                         seed=seed)
    return env, learner, settings, goal
