"""learner: runs one learning trial over the graph and writes its result as JSON, then exits.

    ./tic run tic_bringup learner --ros-args -p strategy:=tic -p object_name:=cup -p trial:=0 \
        -p seed:=0 -p output:=runs/tic_cup_trial00.json

The trial logic is tic_bringup.trial.run_trial; the environment is graph_env.GraphEnvironment
(hand/reset_grasp and the rollout executor's execute_rollout action); the learner is
learning.TicLearner (tic_pilco). Exit code 0 when the trial ran to an outcome (learned, not
learned or slipped), 1 when the graph failed (the JSON then says "aborted").
"""

from __future__ import annotations

import functools
import math
import sys
import threading

from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from tic_bringup.graph_env import GraphEnvironment, GraphError
from tic_bringup.learning import LearnerSettings, TicLearner
from tic_bringup.outcome import GoalSpec, TrialStatus
from tic_bringup.rollout import Addition, RolloutSettings, Strategy
from tic_bringup.trial import TrialResult, run_trial
from tic_common.files import OutputError, atomic_write, check_writable_file
from tic_common.node_main import run_node, shutdown_executor
from tic_common.parameters import declare as declare_parameter


class LearnerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("learner", **kwargs)

        declare = functools.partial(declare_parameter, self)   # (name, default, description, bounds)

        strategy = declare("strategy", "tic", "visual | visuo_tactile | tic (paper sec. V)")
        try:
            self.strategy = Strategy(strategy)
        except ValueError:
            raise ValueError(f"parameter strategy={strategy!r}: use one of {[s.value for s in Strategy]}") from None
        self.object_name = declare("object_name", "cup", "object preset (names the results)")
        self.trial = declare("trial", 0, "trial index", (0, 9999))
        self.seed = declare("seed", 0, "seed of the random first policy and the policy initialisation", (0, 2**31 - 1))
        self.max_rollouts = declare("max_rollouts", 11, "rollouts per trial (paper: 11)", (1, 100))
        self.experiment = declare("experiment", "tic_cup", "experiment name (recordings, results)")
        self.output = declare("output", "", "JSON file for the trial result ('' = do not write)")
        if self.output:   # proved writable now, not after a whole trial of learning
            try:
                check_writable_file(self.output, "trial result file")
            except OutputError as error:
                raise ValueError(f"parameter output={self.output!r} is invalid: {error}") from None
        self.rollout = RolloutSettings(
            dt=declare("dt", RolloutSettings.dt, "[s] control period", (0.01, 5.0)),
            horizon=declare("horizon", RolloutSettings.horizon, "control steps per rollout", (1, 1000)),
            hold_time=declare("hold_time", 10.0, "[s] hold after the policy (paper: 10 s)", (0.0, 120.0)))
        goal = GoalSpec(declare("goal_yaw", math.radians(70.0), "[rad] phi_des", (-math.pi, math.pi)),
                        declare("goal_tolerance", math.radians(5.0), "[rad] goal half-width", (0.001, 1.0)))
        self.goal = goal
        self.learner_settings = LearnerSettings(
            horizon=self.rollout.horizon, phi_des=goal.phi_des,
            policy_kind=declare("policy", "linear", "linear (paper eq. 4) | rbf; anything else is refused"),
            max_policy_iter=declare("max_policy_iter", LearnerSettings.max_policy_iter,
                                    "L-BFGS-B iterations per policy update (PILCO's opt.length)", (1, 1000)),
            force_scale=declare("force_scale", 5.0, "[N] force normalisation of alpha_slip in the TIC cost",
                                (0.01, 100.0)),
            alpha_des=declare("alpha_des", 0.25, "alpha_des of the TIC cost's E_r, eq. (10): reactive_node's set point "
                              "(paper 0.25)", (0.01, 0.99)),
            additions=self._declare_additions())
        self.env = GraphEnvironment(self, timeout=declare("timeout", 30.0, "[s] wait for other nodes", (1.0, 600.0)))
        self.result: TrialResult | None = None
        self.failed = False

    def _declare_additions(self) -> tuple:
        """The row's named additions (rollout.Addition values; none = the paper's method)."""
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.parameter import Parameter

        descriptor = ParameterDescriptor(description="named additions of the trial's row (rollout.Addition: "
                                         + ", ".join(a.value for a in Addition) + "); empty: the paper's method")
        value = self.declare_parameter("additions", Parameter.Type.STRING_ARRAY, descriptor).value
        try:
            return Addition.parse(list(value or ()))
        except ValueError as error:
            raise ValueError(f"parameter additions: {error}") from None

    def run(self) -> None:
        learner = TicLearner(self.strategy, self.learner_settings, seed=self.seed)
        log = self.get_logger()
        try:
            self.result = run_trial(
                self.env, learner, self.strategy, self.rollout, self.goal, experiment=self.experiment,
                object_name=self.object_name, trial=self.trial, seed=self.seed,
                max_rollouts=self.max_rollouts, progress=log.info)
        except GraphError as error:
            log.error(f"trial aborted: {error}")
            self.failed = True
            self.result = TrialResult(self.experiment, self.strategy.value, self.object_name, self.trial,
                                      self.seed, TrialStatus.ABORTED.value)
        if self.result.status == TrialStatus.ABORTED.value:
            self.failed = True
        self.write_result()
        log.info(f"trial {self.trial} ({self.strategy.label}, {self.object_name}): {self.result.status}")


    def write_result(self) -> None:
        """The trial result to ``output``, atomically: a full disk leaves no partial JSON, the node fails
        and the result is in its log instead (one line), so that it is not lost."""
        if not self.output:
            return
        log = self.get_logger()
        try:
            log.info(f"trial result written to {atomic_write(self.output, self.result.to_json(), 'trial result')}")
        except OutputError as error:
            self.failed = True
            log.error(f"{error}; the result, so that it is not lost: {self.result.to_json().replace(chr(10), ' ')}")


def spin_and_run(node) -> int:
    """node.run() in the main thread while an executor spins the node in another; 1 if node.failed.

    The body of a client command that drives the graph (the learner, tic_sysid's excite_graph)."""
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        node.run()   # the main thread learns; SIGTERM interrupts it there (tic_common.node_main)
    finally:
        # also when interrupted: a spinner left inside rclpy's wait at exit aborts the process
        # ("terminate called without an active exception", exit 134)
        shutdown_executor(executor, spinner=spinner)   # its pool too: no callback after destroy_node
    return 1 if node.failed else 0


def main(args=None) -> int:
    # a bad parameter: one line, exit 1; SIGINT/SIGTERM: exit 130, within a second even mid-optimisation
    return run_node("learner", LearnerNode, spin_and_run, args=args, interrupted_code=130)


if __name__ == "__main__":
    sys.exit(main())
