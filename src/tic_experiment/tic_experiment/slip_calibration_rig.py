"""The paper's slip calibration (sec. IV-C, Fig. 4) on the real hand: samples through the graph, labels
from the tracker.

    ./tic run tic_experiment slip_samples --ros-args -p object:=cup -p samples:=50     # take them
    ./tic run tic_experiment slip_calibration --recordings runs/slip_samples --object cup --out-dir runs/slip

`slip_samples` is a client of the running graph (hand_driver or sim_hand, tracker, reactive_node,
rollout_executor with its recorder), as the learner is. Per sample, the `motion` procedure of
slip_calibration.py, which words the paper's "random motor commands and deactivating the reactive
control module": the operator puts the object back at the grasp (hand/reset_grasp, operator_confirmed),
then one ExecuteRollout goal with the reflex off holds the grasp for level_s (the tracker's frames of the
object's level), then one command drawn uniformly in the grasp bounds for settle_s (the motion) and
observe_s after (the paper's 10 s); the executor records it to MCAP.

`slip_calibration --recordings` labels each recording from what a rig measures (label_recording):
  force     the mean measured force over the last sample_window_s of the motion (the tactile stream);
  slide     the tracker's height below its level before the motion (the frames before the command
            first moves, averaged): a downward slide is positive;
  SLIPPED          the slide passed drop_slide_m, the tracker lost the object for the rest of the
                   recording, or the executor's slip rule ended the rollout (its slip_displacement), during
                   the motion or within quick_fall_s after it ("quickly slips");
  NOT_FIRMLY_HELD  else the slide at the end (the mean of the last end_window_s of frames: one frame's
                   0.3 mm noise would pass the 1 mm creep limit by chance within 300 frames) above
                   creep_limit_m ("slips within 10 s");
  FIRMLY_HELD      otherwise;
and fits the boundaries and the force scale exactly as the simulator's calibration does
(slip_calibration.fit_thresholds), writing the same YAML and Fig. 4's plot. The samples' commands
are drawn from `seed`, the recording names the sample (`<experiment>_trial<seed>_rollout<NN>.mcap`).
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tic_experiment.slip_calibration import CalibrationSample, LabelRules, _grasp_class

PROTOCOL = "tic_experiment.slip_samples"


@dataclass(frozen=True)
class VisionRules:
    """What the tracker's height must do for each label (see the module docstring)."""

    drop_slide_m: float = 0.005     # [m] a slide past this within quick_fall_s is a fall (the tracker's
                                    #   height noise is 0.3 mm a frame: 17 sigma)
    lost_s: float = 0.5             # [s] no detection for this long, to the recording's end: the object fell
    end_window_s: float = 0.5       # [s] frames averaged for the final slide
    pressing_stroke: float = 0.02   # [stroke] a finger commanded this far past its registered contact presses


DEFAULT_RULES, DEFAULT_VISION = LabelRules(), VisionRules()


class SampleRejected(ValueError):
    """A recording that is not a usable calibration sample; the message names the file and why."""


def label_recording(path, params, rules: LabelRules = DEFAULT_RULES,
                    vision: VisionRules = DEFAULT_VISION) -> CalibrationSample:
    """One recorded sample (slip_samples) as a CalibrationSample labelled from the tracker's height.

    params: the object's SimParams (hand_model.params_from_object of its file): the radius, the FSRs'
    active width and contact offsets, which say where each contact sits on its strip at a yaw (C1)."""
    from tic_hand_driver.hand_model import CONTACT_WALK_SIGN
    from tic_recording.bag_reader import BagReadError, read_bag

    path = Path(path)
    try:
        bag = read_bag(path)
    except (BagReadError, OSError) as error:
        raise SampleRejected(f"{path}: cannot be read ({error})") from None
    if not bag.complete:
        raise SampleRejected(f"{path}: truncated ({bag.problem}); take the sample again")
    info = bag.metadata.get("tic_rollout", {})
    sample = info.get("slip_sample") if isinstance(info, dict) else None
    if not isinstance(sample, dict) or not {"command", "settle_s", "lower"} <= set(sample):
        raise SampleRejected(f"{path}: no slip_sample metadata (command, settle_s, lower): not a recording of "
                             "slip_samples; record the samples with `./tic run tic_experiment slip_samples`")
    missing = [t for t in ("tactile", "object/state", "policy/command") if t not in bag or len(bag[t]) == 0]
    if missing:
        raise SampleRejected(f"{path}: topic(s) {missing} missing or empty (record with the rollout executor's "
                             "default topics)")
    command, contact = np.asarray(sample["command"], dtype=float), np.asarray(sample["lower"], dtype=float)
    # the motion starts with the executor's first policy command of the sample (the reflex is off)
    commands, command_times = bag["policy/command"].array("stroke"), bag["policy/command"].stamp
    at_command = np.flatnonzero(np.all(np.abs(commands - command) < 1e-6, axis=1))
    if len(at_command) == 0:
        raise SampleRejected(f"{path}: the executor never sent the sample's command {command.tolist()}")
    start = float(command_times[at_command[0]])
    end = start + float(sample["settle_s"])
    camera = bag["object/state"]
    detected = camera.array("detected").astype(bool)
    frame_times, height, yaw = camera.stamp[detected], camera.array("height")[detected], camera.array("yaw")[detected]
    before = frame_times <= start
    if before.sum() < 3:
        raise SampleRejected(f"{path}: {int(before.sum())} tracker frames before the motion: the object's level "
                             "is unknown (is the marker ring visible at the grasp?)")
    slide = float(np.mean(height[before])) - height
    tactile = bag["tactile"]
    times, force = tactile.stamp, tactile.array("force")
    record_end = float(max(times[-1], camera.stamp[-1]))
    fell = frame_times[(frame_times > start) & (slide > vision.drop_slide_m)]
    drop_time = float(fell[0]) if len(fell) else None
    last_seen = float(frame_times[-1])
    if drop_time is None and record_end - last_seen >= vision.lost_s and last_seen > start:
        drop_time = last_seen   # lost from view for good: it fell out of the camera's field
    end_info = bag.metadata.get("tic_rollout_end", {})
    if drop_time is None and isinstance(end_info, dict) and end_info.get("slipped") is True:
        drop_time = last_seen   # the executor's slip rule ended it there (its slide limit, slip_displacement)
    # the force sample: the end of the motion, or just before the fall when it fell during the motion (as
    # the simulator's procedure takes it)
    taken = min(end, drop_time, float(times[-1])) if drop_time is not None else min(end, float(times[-1]))
    window = (times > taken - rules.sample_window_s) & (times <= taken)
    if not np.any(window):
        raise SampleRejected(f"{path}: no tactile sample in the {rules.sample_window_s} s before {taken - start:.2f} s "
                             "of the motion")
    # A contact the turn carried past the edge of its FSR's active strip reads little however firmly it
    # presses (fsr_model A1): such a sample says nothing about the grip, and the simulator's calibration
    # leaves it out too. Where each contact sits follows from the tracker's yaw (C1: the walk R phi / 2).
    near = frame_times <= taken
    phi = float(np.mean(yaw[near][-3:])) if np.any(near) else float(yaw[0])
    position = np.asarray(params.fsr_contact_offset_m) + np.asarray(CONTACT_WALK_SIGN) * 0.5 * params.radius_m * phi
    pressing = command > contact + vision.pressing_stroke
    blind = bool(np.any(pressing & (np.abs(position) > 0.5 * params.fsr_active_width_m)))
    grasp_class = _grasp_class()
    tail = frame_times > last_seen - vision.end_window_s
    final_slide = float(np.mean(slide[tail]))
    if drop_time is not None and drop_time - end <= rules.quick_fall_s:
        label = grasp_class.SLIPPED
    elif final_slide > rules.creep_limit_m or drop_time is not None:
        label = grasp_class.NOT_FIRMLY_HELD
    else:
        label = grasp_class.FIRMLY_HELD
    return CalibrationSample(command, np.mean(force[window], axis=0), max(final_slide, 0.0),
                             None if drop_time is None else max(drop_time - end, 0.0), label, blind)


def label_recordings(paths, params, rules: LabelRules = DEFAULT_RULES, vision: VisionRules = DEFAULT_VISION,
                     report=print):
    """(samples, rejected messages): each unusable file named and left out, never a wrong label."""
    samples, rejected = [], []
    for path in paths:
        try:
            samples.append(label_recording(path, params, rules, vision))
        except SampleRejected as error:
            rejected.append(str(error))
            report(f"left out: {error}")
    return samples, rejected


# --- the graph client ------------------------------------------------------------------------------
def _node_class():
    from rclpy.node import Node

    from tic_bringup.graph_env import GraphEnvironment
    from tic_common.parameters import declare as declare_parameter

    class SlipSamplesNode(Node):
        def __init__(self, **kwargs):
            super().__init__("slip_samples", **kwargs)
            declare = functools.partial(declare_parameter, self)
            from tic_objects.objects import load_object

            self.object_name = load_object(declare("object", "cup", "object preset or file the hand holds")).name
            self.samples = declare("samples", 50, "samples to take (the paper: 50)", (1, 1000))
            self.seed = declare("seed", 0, "seed of the random commands", (0, 2**20))
            rules = LabelRules()
            self.dt = declare("dt", 0.05, "[s] control period of the held command", (0.01, 0.5))
            self.settle_s = declare("settle_s", rules.settle_s, "[s] the motion: the command held from the grasp "
                                    "(the actuators cover the span in about 1.25 s)", (0.1, 10.0))
            self.observe_s = declare("observe_s", rules.observe_s, "[s] held after the motion (the paper's 10 s)",
                                     (0.0, 120.0))
            self.level_s = declare("level_s", 0.5, "[s] the grasp held before the motion: the tracker's frames of "
                                   "the object's level, which the slide is measured from", (0.1, 10.0))
            self.experiment = declare("experiment", f"slip_samples_{self.object_name}", "names the recordings")
            self.env = GraphEnvironment(self, timeout=declare("timeout", 30.0, "[s] wait for other nodes",
                                                              (1.0, 600.0)))
            self.failed = False
            self.recordings: list[str] = []

        def run(self) -> None:
            from tic_bringup.graph_env import GraphError
            from tic_bringup.trial import ObjectDropped

            say = self.get_logger().info
            say(f"slip calibration: {self.samples} samples on {self.object_name}, each a random command held "
                f"{self.settle_s:g} s from the grasp and {self.observe_s:g} s after, the reflex off; place the "
                "object at the grasp before each (the hand re-grasps)")
            rng = np.random.default_rng([self.seed, 0xCA1])
            try:
                for index in range(self.samples):
                    if not self._sample(index, rng):
                        self.failed = True
                        return
            except (GraphError, ObjectDropped) as error:
                self.get_logger().error(f"slip_samples stopped: {error}")
                self.failed = True
                return
            folder = str(Path(self.recordings[0]).parent) if self.recordings else "<record_dir>"
            say(f"slip_samples done: {len(self.recordings)} recordings; label and fit them with `./tic run "
                f"tic_experiment slip_calibration --recordings {folder} --object {self.object_name} --out-dir <dir>`")

        def _sample(self, index: int, rng) -> bool:
            from tic_bringup.graph_env import GraphError
            from tic_bringup.outcome import RolloutOutcome
            from tic_bringup.rollout import RolloutSettings, Strategy
            from tic_bringup.trial import RolloutRequest
            from tic_pilco.policies import SchedulePolicy

            lower, upper = self.env.reset(operator_confirmed=True)
            hold = self.env.hold
            if hold is None:
                raise GraphError("hand/grasp_bounds carried no hold stroke: does the hand publish it?")
            command = rng.uniform(lower, upper)
            steps, level = max(1, math.ceil(self.settle_s / self.dt)), max(1, math.ceil(self.level_s / self.dt))
            # the reflex off, as the paper's calibration: Visual RL is the strategy whose rollouts run without it
            strategy = Strategy.VISUAL_RL
            # the grasp held first (the object's level), then the random command: the motion
            schedule = np.vstack([np.tile(np.clip(hold, lower, upper), (level, 1)), np.tile(command, (steps, 1))])
            policy = SchedulePolicy(len(strategy.state_names), 3, lower, upper, schedule)
            settings = RolloutSettings(self.dt, level + steps, self.observe_s)
            metadata = {"object": self.object_name, "protocol": PROTOCOL, "reflex": False,
                        "slip_sample": {"index": index, "seed": self.seed, "command": command.tolist(),
                                        "settle_s": steps * self.dt, "level_s": level * self.dt,
                                        "observe_s": self.observe_s,
                                        "lower": lower.tolist(), "upper": upper.tolist()}}
            request = RolloutRequest(strategy, settings, self.experiment, self.seed, index, metadata)
            record, outcome = self.env.run_rollout(policy, request)
            file = next((n.split(": ", 1)[1] for n in record.notes if n.startswith("recording: ")), "")
            # the task's goal means nothing here: a sample was either held to its end or ended by the slip rule
            ended = {RolloutOutcome.SLIPPED: "ended by the executor's slip rule",
                     RolloutOutcome.ABORTED: "ABORTED"}.get(outcome, "held to the end")
            line = (f"sample {index + 1}/{self.samples}: command {np.round(command, 3).tolist()}, {ended}, "
                    f"largest slide {record.slip_displacement * 1000:.1f} mm, {file or 'NOT recorded'}")
            if outcome is RolloutOutcome.ABORTED:
                self.get_logger().error(f"{line}: {record.notes[0] if record.notes else 'aborted'}")
                return False
            self.get_logger().info(line)
            if not file:
                self.get_logger().error("the rollout executor recorded nothing: start it with -p record:=true")
                return False
            self.recordings.append(file)
            return True

    return SlipSamplesNode


def main(args=None) -> int:
    from tic_bringup.learner_node import spin_and_run
    from tic_common.node_main import run_node

    return run_node("slip_samples", _node_class(), spin_and_run, args=args, interrupted_code=130)


if __name__ == "__main__":
    sys.exit(main())
