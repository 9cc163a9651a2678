"""The replay node publishes a bag's bytes with the recorded timing, rate, offset, selection, remap.

Bags are written by the test (BagWriter from rclpy-serialized messages), replayed in-process into
a subscriber that notes arrival times.
"""

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from tic_msgs.msg import PolicyCommand, Tactile  # noqa: E402
from tic_recording.mcap_writer import BagWriter, TopicSpec  # noqa: E402
from tic_recording.replay_plan import parse_remaps, plan_replay  # noqa: E402
from tic_recording.replayer import ReplayNode  # noqa: E402

PERIOD = 0.1  # [s] between recorded tactile samples
N = 21  # samples: the bag spans 2.0 s
T0 = 1_700_000_000 * 10**9


def make_bag(path):
    writer = BagWriter(path, {"/tactile": TopicSpec("tic_msgs/msg/Tactile"),
                              "/policy/command": TopicSpec("tic_msgs/msg/PolicyCommand")})
    for i in range(N):
        msg = Tactile()
        msg.force = [float(i), 0.0, 0.0]
        writer.write("/tactile", serialize_message(msg), T0 + int(i * PERIOD * 1e9))
        if i % 5 == 0:
            command = PolicyCommand()
            command.stroke = [i / N, 0.0, 0.0]
            writer.write("/policy/command", serialize_message(command), T0 + int(i * PERIOD * 1e9) + 1)
    writer.close()
    return path


class Listener:
    def __init__(self, node, msg_type, topic):
        self.arrivals, self.values = [], []
        self._lock = threading.Lock()
        node.create_subscription(msg_type, topic, self._on, 50)

    def _on(self, msg):
        with self._lock:
            self.arrivals.append(time.monotonic())
            self.values.append(float(msg.force[0]) if hasattr(msg, "force") else float(msg.stroke[0]))


def replay(ros_context, bag, **params):
    overrides = [Parameter("bag", value=str(bag)), Parameter("linger", value=0.0)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros_context.add(ReplayNode(context=ros_context.context, parameter_overrides=overrides))


@pytest.mark.ros
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_keeps_recorded_spacing_scaled_by_rate(ros_context, wait, tmp_path, rate):
    bag = make_bag(tmp_path / "timing.mcap")
    node = ros_context.add(Node("listener", context=ros_context.context))
    tactile = Listener(node, Tactile, "tactile")
    commands = Listener(node, PolicyCommand, "policy/command")
    player = replay(ros_context, bag, rate=rate)
    assert wait(player.done.is_set, 10.0)
    assert wait(lambda: len(tactile.values) == N, 5.0), len(tactile.values)
    assert tactile.values == [float(i) for i in range(N)]  # bytes replayed unchanged, in order
    assert wait(lambda: len(commands.values) == 5, 5.0) and commands.values == [i / N for i in range(0, N, 5)]
    expected = PERIOD / rate
    # On a loaded 2-core machine a thread can stall for ~0.25 s and then deliver a burst, so the
    # timing is checked with a statistic such bursts do not move: the Theil-Sen slope (median of
    # all pairwise slopes) of arrival time against message index must be within 20 % of the
    # recorded period divided by the rate.
    arrivals = np.array(tactile.arrivals)
    i, j = np.triu_indices(N, k=1)
    slope = np.median((arrivals[j] - arrivals[i]) / (j - i))
    assert abs(slope - expected) < 0.2 * expected, (slope, arrivals - arrivals[0])


@pytest.mark.ros
def test_replay_selection_offset_and_remap(ros_context, wait, tmp_path):
    bag = make_bag(tmp_path / "select.mcap")
    node = ros_context.add(Node("listener", context=ros_context.context))
    remapped = Listener(node, Tactile, "replay/tactile")
    original = Listener(node, Tactile, "tactile")
    commands = Listener(node, PolicyCommand, "policy/command")
    player = replay(ros_context, bag, rate=4.0, start_offset=0.5, topics=["tactile"],
                    remap=["tactile:=replay/tactile"], wait_for_subscribers=2.0)
    assert wait(player.done.is_set, 10.0)
    expected = [float(i) for i in range(N) if i * PERIOD >= 0.5 - 1e-9]
    assert expected[0] == 5.0
    assert wait(lambda: len(remapped.values) == len(expected), 5.0), remapped.values
    assert remapped.values == expected
    time.sleep(0.2)
    assert original.values == [] and commands.values == []  # remapped away / not selected


@pytest.mark.ros
def test_replay_rejects_bad_parameters_by_name(ros_context, tmp_path):
    bag = make_bag(tmp_path / "bad.mcap")
    with pytest.raises(ValueError, match="bag="):
        ReplayNode(context=ros_context.context, parameter_overrides=[Parameter("bag", value=str(tmp_path / "no.mcap"))])
    with pytest.raises(ValueError, match="topics="):
        replay(ros_context, bag, topics=["not/in/bag"])
    with pytest.raises(ValueError, match="remap="):
        replay(ros_context, bag, remap=["tactile-to-x"])


def test_plan_formula_against_hand_computed_times():
    messages = [(10**9 + int(t * 1e9), "/a" if k % 2 else "/b", bytes([k])) for k, t in
                enumerate([0.0, 0.1, 0.25, 0.7, 1.0])]
    plan = plan_replay(messages, rate=2.0, start_offset=0.2, remaps=parse_remaps(["a:=/x"]))
    # wall_i = (t_i - t_first - offset) / rate, for t_i - t_first >= offset
    assert [round(m.due, 9) for m in plan] == [0.025, 0.25, 0.4]
    assert [m.topic for m in plan] == ["/b", "/x", "/b"]
    assert plan_replay(messages, topics=["a"])[0].data == bytes([1])
    with pytest.raises(ValueError, match="rate"):
        plan_replay(messages, rate=0.0)
