"""Recorded tactile replayed into a fresh reactive node reproduces the recorded hand commands.

Record: the simulated hand (HandModel) in a 100 Hz loop publishes tactile, the grasp bounds
(latched, once, before recording starts) and a policy command that opens the index finger step
by step (so the reactive loop has to react); a live reactive node closes the loop; RolloutRecorder
records everything. Replay: the replay node plays tactile, policy/command and hand/grasp_bounds
with /clock into a second reactive node (namespace `replayed`, use_sim_time) and the commands it
sends are compared, stamp by stamp, with the recorded ones.
"""

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("tic_reactive.reactive_node")
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from tic_hand_driver.hand_model import PRESETS, HandModel  # noqa: E402
from tic_msgs.msg import GraspBounds, HandCommand, PolicyCommand, ReactiveState, Tactile  # noqa: E402
from tic_reactive.reactive_node import LATCHED_1, RELIABLE_10, ReactiveNode  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.recorder import RolloutRecorder  # noqa: E402
from tic_recording.replayer import ReplayNode  # noqa: E402

pytestmark = pytest.mark.ros

# [Hz] tactile. Lower than the graph's 100-200 Hz: every node of this test shares one Python
# process (and its GIL) on a loaded 2-core machine, and the reactive node's tactile queue is 10
# deep; at 100 Hz either reactive node missed up to 20 % of the samples in some runs.
RATE = 50.0
DURATION = 2.0  # [s]
TOPICS = {
    "tactile": "tic_msgs/msg/Tactile",
    "policy/command": "tic_msgs/msg/PolicyCommand",
    "hand/grasp_bounds": "tic_msgs/msg/GraspBounds",
    "hand/command": "tic_msgs/msg/HandCommand",
    "reactive/state": "tic_msgs/msg/ReactiveState",
}


def stamp_key(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


class SimHand(Node):
    def __init__(self, context):
        super().__init__("replay_test_hand", context=context)
        self.model = HandModel(PRESETS["cup"], seed=3)
        self.model.reset_grasp()
        self.command = np.array(self.model.grasp_stroke, float)
        self.lock = threading.Lock()
        self.tactile = self.create_publisher(Tactile, "tactile", RELIABLE_10)
        self.policy = self.create_publisher(PolicyCommand, "policy/command", RELIABLE_10)
        self.bounds = self.create_publisher(GraspBounds, "hand/grasp_bounds", LATCHED_1)
        self.create_subscription(HandCommand, "hand/command", self._on_command, RELIABLE_10)

    def _on_command(self, msg):
        with self.lock:
            self.command = np.array(msg.stroke, float)

    def publish_bounds(self):
        lower, upper = self.model.grasp_bounds
        msg = GraspBounds()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.lower, msg.upper = [float(v) for v in lower], [float(v) for v in upper]
        self.bounds.publish(msg)

    def run(self, seconds):
        """Tactile at RATE; u_p moves the index and middle fingers every 0.2 s, published mid-period."""
        period = 1.0 / RATE
        start = time.monotonic()
        grasp = np.array(self.model.grasp_stroke, float)
        for k in range(int(seconds * RATE)):
            with self.lock:
                command = self.command.copy()
            self.model.step(command, period)
            reading = self.model.read_tactile()
            msg = Tactile()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.force = [float(f) for f in reading.force]
            msg.raw = [int(r) for r in reading.raw]
            msg.valid = [bool(v) for v in reading.valid]
            self.tactile.publish(msg)
            if k % 10 == 5:
                u_p = grasp + np.array([0.0, -0.01 * (k // 10), 0.02 * (k // 10)])
                time.sleep(period / 2)  # half-way between two samples: order survives replay
                policy = PolicyCommand()
                policy.header.stamp = self.get_clock().now().to_msg()
                policy.stroke = [float(v) for v in u_p]
                self.policy.publish(policy)
            time.sleep(max(0.0, start + (k + 1) * period - time.monotonic()))


# Stamp-age limits at their widest: a loaded 2-core machine can delay a callback by 100s of ms,
# which would turn samples stale at random in one run and not in the other.
# The replay compares commands sample by sample: no slew limit, whose output depends on arrival times.
TOLERANT = [Parameter("tactile_timeout", value=1.0), Parameter("policy_timeout", value=10.0),
            Parameter("policy_slew_rate", value=0.0)]


def settled(counts, wait, timeout=10.0):
    """Wait until the counts stop growing (all deliveries done)."""
    previous = [None]

    def stable():
        now = dict(counts())
        same = now == previous[0]
        previous[0] = now
        time.sleep(0.2)
        return same

    return wait(stable, timeout)


def test_replayed_tactile_reproduces_the_recorded_commands(ros_context, wait, tmp_path):
    context = ros_context.context
    ros_context.add(ReactiveNode(context=context, parameter_overrides=TOLERANT))
    hand = ros_context.add(SimHand(context))
    recorder_node = ros_context.add(Node("replay_test_recorder", context=context))
    recorder = RolloutRecorder(recorder_node, TOPICS, tmp_path)
    assert wait(lambda: hand.tactile.get_subscription_count() == 2 and hand.policy.get_subscription_count() == 2
                and hand.bounds.get_subscription_count() == 2, 10.0)
    hand.publish_bounds()
    time.sleep(0.5)  # the latched bounds reach both the reactive node and the recorder's cache
    path = recorder.start("replay_reactive", 0, 0)
    hand.policy.publish(PolicyCommand(stroke=[float(v) for v in hand.model.grasp_stroke]))
    hand.run(DURATION)
    n_tactile = int(DURATION * RATE)
    assert wait(lambda: recorder.counts.get("/tactile") == n_tactile, 10.0), recorder.counts
    assert settled(lambda: recorder.counts, wait)
    result = recorder.stop()
    bag = read_bag(path)
    assert result.counts["/hand/grasp_bounds"] == 1  # the latched message opens the file
    recorded = {stamp_key(m.header): np.array(m.stroke) for m in bag["hand/command"].messages}
    reactions = sum(bool(m.reaction) for m in bag["reactive/state"].messages)
    # Under load the live node may miss samples (its queue is 10 deep); most must be there.
    assert len(recorded) >= 0.8 * n_tactile, len(recorded)

    # --- replay into a fresh reactive node on simulated (recorded) time ---------------------------
    ros_context.add(ReactiveNode(context=context, namespace="replayed", parameter_overrides=[
        Parameter("use_sim_time", value=True), *TOLERANT]))
    listener = ros_context.add(Node("replay_test_listener", context=context))
    replayed = {}
    listener.create_subscription(
        HandCommand, "/replayed/hand/command",
        lambda m: replayed.__setitem__(stamp_key(m.header), np.array(m.stroke)), RELIABLE_10)
    replayed_policy = {}
    listener.create_subscription(
        ReactiveState, "/replayed/reactive/state",
        lambda m: replayed_policy.__setitem__(stamp_key(m.header), np.array(m.u_policy)), 300)
    player = ros_context.add(ReplayNode(context=context, parameter_overrides=[
        Parameter("bag", value=str(path)),
        Parameter("topics", value=["tactile", "policy/command", "hand/grasp_bounds"]),
        Parameter("remap", value=["tactile:=/replayed/tactile", "policy/command:=/replayed/policy/command",
                                  "hand/grasp_bounds:=/replayed/hand/grasp_bounds"]),
        Parameter("publish_clock", value=True),
        Parameter("rate", value=0.5),  # half speed: the replayed node keeps up on a loaded machine
        Parameter("wait_for_subscribers", value=10.0),
    ]))
    assert wait(player.done.is_set, 2 * DURATION + 20.0)
    assert settled(lambda: {"n": len(replayed), "s": len(replayed_policy)}, wait)

    # Recorded commands are matched with replayed ones by tactile stamp. The recording holds every
    # tactile sample, but either reactive node may miss a few under load (its subscription keeps
    # the last 10): at least 90 % of the recorded commands must find their replayed counterpart.
    common = sorted(set(recorded) & set(replayed))
    assert len(common) >= 0.9 * len(recorded), (len(common), len(recorded), len(replayed))
    recorded_policy = {stamp_key(m.header): np.array(m.u_policy) for m in bag["reactive/state"].messages}
    same_input = [k for k in common if np.allclose(recorded_policy[k], replayed_policy[k], atol=0, rtol=0)]
    difference = np.array([np.max(np.abs(recorded[k] - replayed[k])) for k in same_input])
    # Same tactile sample and same u_p: the same command, to float round-off, for every sample.
    assert np.all(difference < 1e-12), (np.count_nonzero(difference >= 1e-12), difference.max())
    # u_p differs only where a policy command and a tactile sample crossed each other in the
    # live graph (two topics, two DDS readers: their relative order is not guaranteed); that
    # happens only right at a policy change, never elsewhere.
    policy_times = bag["policy/command"].log_time_ns
    tactile_time = dict(zip((stamp_key(m.header) for m in bag["tactile"].messages),
                            bag["tactile"].log_time_ns, strict=True))
    crossed = [k for k in common if k not in set(same_input)]
    for k in crossed:
        distance = np.min(np.abs(policy_times - tactile_time[k])) * 1e-9
        assert distance < 0.5, f"u_p differs {distance:.3f} s away from any policy change"
    assert len(same_input) >= 0.8 * len(common), (len(same_input), len(common))
    # and the rollout was not trivial: the commands moved and the reactive term u_r took part.
    strokes = np.array([recorded[k] for k in common])
    assert np.ptp(strokes[:, 1]) > 0.01
    u_reactive = bag["reactive/state"].array("u_reactive")
    assert np.max(np.abs(u_reactive)) > 1e-3 and np.ptp(u_reactive[:, 0]) > 1e-4
    print(f"reproduced {len(same_input)} of {len(common)} commands exactly; {len(crossed)} with a crossed "
          f"policy update; {reactions} reactions recorded")
