"""Whole-graph tier: a node that dies mid-rollout ends the rollout with a clear error and loses nothing.

sim_hand, tracker, reactive_node and rollout_executor run as separate processes; the test is the
learner's side (tic_bringup.graph_env.GraphEnvironment on a private Context). A first, healthy
rollout must not trip the executor's stream watchdog. Half-way through the next rollout, sim_hand
is killed with SIGKILL, as a crashed driver would be. The rollout must come back ABORTED within
the executor's stream timeout, the message must name the streams that went silent and the node
behind them, and the recording of the rollout up to the crash must be a complete, readable MCAP
file. Without the check the executor would carry on with the last force and yaw held and hand the
learner a frozen state.
"""

import signal
import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402

from tic_bringup.graph_env import GraphEnvironment  # noqa: E402
from tic_bringup.launch import Graph  # noqa: E402
from tic_bringup.outcome import RolloutOutcome  # noqa: E402
from tic_bringup.rollout import RolloutSettings, Strategy  # noqa: E402
from tic_bringup.trial import RolloutRequest  # noqa: E402
from tic_experiment.experiment import start_rollout_nodes  # noqa: E402
from tic_msgs.msg import PolicyCommand  # noqa: E402
from tic_pilco.policies import RandomActionPolicy  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.mcap_writer import END_METADATA_NAME  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

STREAM_TIMEOUT = 1.0   # [s] the executor's stream_timeout in this test
HORIZON, DT = 150, 0.1  # a 15 s rollout; sim_hand is killed after about 2 s of it, so a rollout that
# ran to its end would finish ~13 s after the kill: the bound below tells an abort from that with room
ABORT_BOUND = STREAM_TIMEOUT + 9.0   # [s] after the kill (CI under load took 5.4 s once, 8.5 s in session 17);
                                     # still well before the 15 s horizon's end


def open_graph_environment(graph, ros_context, record_dir, node_name, seed):
    """The rollout nodes in graph, a GraphEnvironment on the test's context after a grasp, and a random
    policy inside the middle half of the grasp bounds."""
    start_rollout_nodes(graph, "cup", 3, True, record_dir, {"stream_timeout": STREAM_TIMEOUT})
    node = ros_context.add(Node(node_name, context=ros_context.context))
    env = GraphEnvironment(node, timeout=60.0)
    lower, upper = env.reset(operator_confirmed=True)
    policy = RandomActionPolicy(4, 3, lower + 0.25 * (upper - lower), upper - 0.25 * (upper - lower), seed=seed)
    return env, policy


STEPS_BEFORE_THE_FAULT = 20   # policy steps (2 s at DT) the rollout has made when the fault is injected


def start_long_rollout(env, policy, name):
    """A HORIZON-step rollout in a thread, STEPS_BEFORE_THE_FAULT steps into it when this returns.

    The steps are counted on policy/command, the executor's own output, as changes of the command (the
    random policy draws a new one each step; the executor re-publishes the current one at 50 Hz, and the
    hold of an earlier rollout before this one starts): a fixed sleep assumed the goal was accepted within
    a second, and on a loaded machine the action server was not yet even discovered when the fault came
    (the executor then died before it accepted the goal, which nobody answers)."""
    request = RolloutRequest(Strategy.TIC, RolloutSettings(DT, HORIZON, 1.0), name, 0, 1, {"test": True})
    answer = {}
    steps = threading.Semaphore(0)

    last = []

    def on_command(message):
        stroke = tuple(message.stroke)
        if last and stroke != last[-1]:
            answer.setdefault("first_step", time.monotonic())
            steps.release()
        last[:] = [stroke]

    listener = env.node.create_subscription(PolicyCommand, "policy/command", on_command, 10)

    def run():
        answer["started"] = time.monotonic()
        answer["result"] = env.run_rollout(policy, request)
        answer["finished"] = time.monotonic()

    runner = threading.Thread(target=run, daemon=True)
    runner.start()
    deadline = time.monotonic() + 90.0        # the goal's discovery and acceptance under load, then the steps
    try:
        for _ in range(STEPS_BEFORE_THE_FAULT):
            assert steps.acquire(timeout=max(0.0, deadline - time.monotonic())), \
                f"the rollout made fewer than {STEPS_BEFORE_THE_FAULT} steps within 90 s: {answer}"
    finally:
        env.node.destroy_subscription(listener)
    assert runner.is_alive(), f"the rollout ended before the node was stopped: {answer}"
    return runner, answer


def test_hand_killed_mid_rollout_aborts_it_and_keeps_the_recording(ros_context, tmp_path):
    record_dir = tmp_path / "recordings"
    with Graph(tmp_path / "logs") as graph:
        env, policy = open_graph_environment(graph, ros_context, record_dir, "dying_node_test", seed=1)
        hand = next(node for node in graph.nodes if node.name == "sim_hand")
        graph.check()

        # First a healthy rollout: the watchdog must not fire, and the per-step detection flags
        # must come back through the action result. How many steps see the marker depends on
        # where the random policy turns the object: it decodes from about -5 to 75 deg.
        healthy, healthy_outcome = env.run_rollout(
            policy, RolloutRequest(Strategy.TIC, RolloutSettings(DT, 20, 0.5), "healthy", 0, 1, {}))
        assert healthy_outcome is not RolloutOutcome.ABORTED, healthy.notes
        assert healthy.states.shape == (21, 4) and healthy.yaw_detected.shape == (21,)
        assert healthy.yaw_detected.any(), healthy.yaw_detected
        env.reset(operator_confirmed=True)

        runner, answer = start_long_rollout(env, policy, "dying")
        hand.process.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        runner.join(timeout=30.0)
        assert not runner.is_alive(), "no rollout result within 30 s of the hand's death"
        graph.check(except_for=("sim_hand",))   # the other nodes survive the hand's death

    record, outcome = answer["result"]
    assert outcome is RolloutOutcome.ABORTED, record.notes
    message = record.notes[0]
    # The first stream over the timeout may be object/state (the camera images come from sim_hand at
    # 30 Hz, tactile at 100 Hz); either way the message names the hand's streams.
    assert "tactile for" in message and "hand_driver or sim_hand" in message, message
    assert "recording up to here is kept" in message
    # It ended within the stream timeout plus a few control periods, not at the end of the horizon.
    assert answer["finished"] - killed < ABORT_BOUND, answer["finished"] - killed
    assert answer["finished"] - answer["first_step"] < HORIZON * DT

    recordings = sorted(record_dir.glob("dying_trial00_rollout01*.mcap"))
    assert len(recordings) == 1, list(record_dir.iterdir())
    bag = read_bag(recordings[0])
    assert bag.complete, bag.problem
    assert len(bag["tactile"]) > 50 and len(bag["policy/command"]) > 10   # 2 s of data before the crash
    assert bag.metadata[END_METADATA_NAME]["aborted"] is True, bag.metadata[END_METADATA_NAME]


def test_executor_signalled_mid_rollout_aborts_it_and_closes_the_recording_with_its_outcome(ros_context, tmp_path):
    # Ctrl-C of the graph (or SIGTERM from a supervisor) reaches the rollout executor mid-rollout: the
    # rollout ends at once as ABORTED with a message saying why, the learner still gets that result,
    # and the recording is drained and closed with the outcome in its end metadata (its context
    # outlives the signal). Before, rclpy's handler shut the context down: the learner got no result
    # and the file was closed without the rollout's outcome.
    record_dir = tmp_path / "recordings"
    with Graph(tmp_path / "logs") as graph:
        env, policy = open_graph_environment(graph, ros_context, record_dir, "signalled_executor_test", seed=2)
        executor = next(node for node in graph.nodes if node.name == "rollout_executor")
        runner, answer = start_long_rollout(env, policy, "signalled")
        executor.process.send_signal(signal.SIGINT)
        signalled, signalled_wall_ns = time.monotonic(), time.time_ns()
        runner.join(timeout=30.0)
        assert not runner.is_alive(), "no rollout result within 30 s of the signal"
        assert executor.process.wait(timeout=30.0) == 0
        graph.check(except_for=("rollout_executor",))

    record, outcome = answer["result"]
    assert outcome is RolloutOutcome.ABORTED, record.notes
    assert "stopped by a signal" in record.notes[0], record.notes
    # one control period plus the recording's drain (the other nodes still stream: a message
    # published after the stop proves each topic's tail within a period or two)
    assert answer["finished"] - signalled < ABORT_BOUND, answer["finished"] - signalled
    recordings = sorted(record_dir.glob("signalled_trial00_rollout01*.mcap"))
    assert len(recordings) == 1, list(record_dir.iterdir())
    bag = read_bag(recordings[0])
    assert bag.complete, bag.problem
    end = bag.metadata[END_METADATA_NAME]
    assert end["aborted"] is True and end["outcome"] == "ABORTED", end
    assert "stopped by a signal" in end["error"], end
    assert not end["tail_unverified"], end
    # Everything up to the signal is in the file (the drain waits for a message published after the
    # stop, which comes after the signal). How much came before it depends on how long the goal took
    # to start under load, so the test asks for the tail, not for a count.
    assert len(bag["tactile"]) > 0 and len(bag["policy/command"]) > 0
    last_tactile_ns = int(bag["tactile"].log_time_ns[-1])
    assert last_tactile_ns >= signalled_wall_ns - 200_000_000, (last_tactile_ns - signalled_wall_ns) * 1e-9
