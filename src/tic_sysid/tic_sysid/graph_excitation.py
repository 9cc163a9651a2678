"""excite_graph: the excitation protocol through the running graph, recorded like any rollout.

    ./tic run tic_sysid excite_graph --ros-args -p object:=cup -p rollouts:=5 -p duration:=8.0

A client of the graph (hand_driver or sim_hand, tracker, reactive_node, rollout_executor with its
recorder), as the learner is: for each rollout it re-grasps (hand/reset_grasp; tic_bringup's
GraphEnvironment), reads the grasp bounds and hold stroke the hand registered (hand/grasp_bounds),
samples `excitation.excitation_schedule(seed, hold, lower, upper)` at the control period `dt` and
sends it to the rollout executor as one ExecuteRollout goal: a tic_pilco SchedulePolicy (step k's
command is row k), the reflex on. The executor records the rollout to MCAP in its `record_dir`
(`<experiment>_trial<seed>_rollout<NN>.mcap`), the input of `identify`. Rollout i uses the schedule
of seed `seed * 1000 + i`, as the in-process `excite` does, so both record the same commands.

One line per rollout (outcome, steps, largest slide, the reflex's reactions, the file); a node that
is not running is named in one line (exit 1). A thin adapter: the protocol is excitation.py's, the
graph machinery tic_bringup's.
"""

from __future__ import annotations

import functools
import sys

import numpy as np
from rclpy.node import Node

from tic_bringup.graph_env import GraphEnvironment, GraphError
from tic_bringup.learner_node import spin_and_run
from tic_bringup.outcome import RolloutOutcome
from tic_bringup.rollout import RolloutSettings, Strategy
from tic_bringup.trial import ObjectDropped, RolloutRequest
from tic_common.node_main import run_node
from tic_common.parameters import declare as declare_parameter
from tic_sysid.excitation import ExcitationSettings, excitation_horizon, excitation_policy

PROTOCOL = "tic_sysid.excitation"


def rollout_seed(seed: int, index: int) -> int:
    """The schedule's seed of rollout `index` (the in-process `excite` uses the same)."""
    return int(seed) * 1000 + int(index)


class ExciteGraphNode(Node):
    def __init__(self, **kwargs):
        super().__init__("excite_graph", **kwargs)
        declare = functools.partial(declare_parameter, self)   # (name, default, description, bounds)
        from tic_objects.objects import load_object

        object_name = declare("object", "cup", "object preset or object file the hand holds (recorded in each "
                              "file's metadata; identify refuses a file of another object)")
        self.object_name = load_object(object_name).name
        self.rollouts = declare("rollouts", 5, "excitation rollouts to run", (1, 500))
        self.seed = declare("seed", 0, "rollout i plays the schedule of seed seed*1000+i", (0, 2**20))
        # segments last 0.3-1.2 s (excitation.py): a period of at most 0.15 s gives each two steps or more
        self.settings = RolloutSettings(
            dt=declare("dt", 0.05, "[s] control period the schedule is sampled at", (0.01, 0.15)),
            horizon=1,   # replaced below: the schedule's length at dt
            hold_time=declare("hold_time", 1.0, "[s] hold of the last command after the schedule", (0.0, 120.0)))
        self.excitation = ExcitationSettings(
            duration_s=declare("duration", 12.0, "[s] schedule length of one rollout", (1.0, 50.0)))
        horizon = excitation_horizon(self.excitation, self.settings.dt)
        if horizon > 1000:
            raise ValueError(f"duration {self.excitation.duration_s} s at dt {self.settings.dt} s is {horizon} steps; "
                             "the rollout executor runs at most 1000: raise dt or shorten duration")
        self.settings = RolloutSettings(self.settings.dt, horizon, self.settings.hold_time)
        self.place_each = declare("place_each_rollout", True,
                                  "start every rollout from a fresh placement (hand/reset_grasp with "
                                  "operator_confirmed, tracker re-zeroed); false: only the first, then the hand "
                                  "re-grasps on its own")
        self.experiment = declare("experiment", f"excitation_{self.object_name}", "names the recordings")
        self.env = GraphEnvironment(self, timeout=declare("timeout", 30.0, "[s] wait for other nodes", (1.0, 600.0)))
        self.failed = False
        self.recordings: list[str] = []

    def run(self) -> None:
        say = self.get_logger().info
        settings = self.settings
        say(f"excitation: {self.rollouts} rollouts of {self.excitation.duration_s:g} s ({settings.horizon} steps of "
            f"{settings.dt:g} s, then {settings.hold_time:g} s hold), reflex on, object {self.object_name}; "
            "recorded by the rollout executor")
        try:
            for index in range(self.rollouts):
                if not self._rollout(index):
                    self.failed = True
                    return
        except (GraphError, ObjectDropped) as error:
            self.get_logger().error(f"excitation stopped: {error}")
            self.failed = True
            return
        say(f"excitation done: {len(self.recordings)} recordings; identify them with `./tic run tic_sysid identify "
            f"--bags {' '.join(self.recordings[:1])}{' ...' if len(self.recordings) > 1 else ''} "
            f"--object {self.object_name} --out <file>.yaml` (or give their folder)")

    def _rollout(self, index: int) -> bool:
        """One rollout; False when the graph failed it (the reason is logged)."""
        log = self.get_logger()
        lower, upper = self.env.reset(operator_confirmed=self.place_each or index == 0)
        hold = self.env.hold
        if hold is None:
            raise GraphError("hand/grasp_bounds carried no hold stroke: does the hand publish it?")
        seed = rollout_seed(self.seed, index)
        policy = excitation_policy(seed, hold, lower, upper, self.settings.dt, self.excitation,
                                   state_dim=len(Strategy.TIC.state_names))
        metadata = {"object": self.object_name, "seed": seed, "reflex": True, "protocol": PROTOCOL,
                    "excitation": {"duration_s": self.excitation.duration_s, "dt": self.settings.dt,
                                   "hold": hold.tolist(), "lower": lower.tolist(), "upper": upper.tolist()}}
        request = RolloutRequest(Strategy.TIC, self.settings, self.experiment, self.seed, index, metadata)
        record, outcome = self.env.run_rollout(policy, request)
        file = next((note.split(": ", 1)[1] for note in record.notes if note.startswith("recording: ")), "")
        steps = len(record.actions)
        # the task's goal means nothing here: a rollout either ran its schedule or was ended by a slip
        ended = {RolloutOutcome.SLIPPED: "SLIPPED (ended by the executor's slip rule; the file is kept)",
                 RolloutOutcome.ABORTED: "ABORTED"}.get(outcome, "complete")
        line = (f"rollout {index + 1}/{self.rollouts} (seed {seed}): {ended}, {steps}/{self.settings.horizon} "
                f"steps, largest slide {record.slip_displacement * 1000:.1f} mm, "
                f"{int(np.sum(record.reactions))} reflex reactions, {file or 'NOT recorded'}")
        if outcome is RolloutOutcome.ABORTED:
            log.error(f"{line}: {record.notes[0] if record.notes else 'aborted'}")
            return False
        log.info(line)
        if not file:
            log.error("the rollout executor recorded nothing: start it with -p record:=true (its default)")
            return False
        self.recordings.append(file)
        return True


def main(args=None) -> int:
    # a bad parameter: one line, exit 1; a node of the graph missing: one line, exit 1; Ctrl-C: 130
    return run_node("excite_graph", ExciteGraphNode, spin_and_run, args=args, interrupted_code=130)


if __name__ == "__main__":
    sys.exit(main())
