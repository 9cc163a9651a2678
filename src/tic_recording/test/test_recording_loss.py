"""No silent loss: each file compared with what its publishers sent (in-process ROS, private Context).

The oracle is the publishers' own log: every message carries its index (force[0]) and the
publisher notes the wall time around each publish(). A message published after start() returned
and before stop() was called must be in the file, or counted as lost; what the file holds must
be contiguous except where the recorder counted a loss (the counted number equals the holes).
"""

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from tic_msgs.msg import Tactile  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.mcap_check import check_mcap  # noqa: E402
from tic_recording.mcap_writer import END_METADATA_NAME, START_METADATA_NAME  # noqa: E402
from tic_recording.recorder import RolloutRecorder  # noqa: E402
from tic_recording.write_pipeline import SequenceCheck  # noqa: E402

pytestmark = pytest.mark.ros

TOPICS = {"tactile": "tic_msgs/msg/Tactile", "hand/tactile_copy": "tic_msgs/msg/Tactile",
          "quiet/tactile": "tic_msgs/msg/Tactile"}


class Publishers:
    """Publishes Tactile with an index on each topic at `rate` from a thread, logging publish times."""

    def __init__(self, node, topics, rate=200.0, qos=10):
        self.pubs = {t: node.create_publisher(Tactile, t, qos) for t in topics}
        self.rate = rate
        self.log = {t: [] for t in topics}  # (index, wall ns before publish, wall ns after publish)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def matched(self):
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def _run(self):
        k = 0
        start = time.monotonic()
        while not self._stop.is_set():
            for topic, pub in self.pubs.items():
                msg = Tactile()
                msg.force = [float(k), 0.0, 0.0]
                before = time.time_ns()
                pub.publish(msg)
                self.log[topic].append((k, before, time.time_ns()))
            k += 1
            delay = start + k / self.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(5.0)


def check_against_publishers(result, publishers, started_ns, stop_called_ns):
    """Every required message is in the file or counted lost; holes inside the file = counted loss."""
    bag = read_bag(result)
    assert bag.complete, bag.problem
    for topic, log in publishers.log.items():
        name = "/" + topic
        indices = np.rint(bag[name].array("force")[:, 0]).astype(int) if len(bag[name]) else np.zeros(0, int)
        assert len(set(indices.tolist())) == len(indices), f"{name}: a message written twice"
        required = {k for k, before, after in log if before > started_ns and after < stop_called_ns}
        present = set(indices.tolist())
        missing = required - present  # published inside the window, not in the file
        holes = set(range(int(indices.min()), int(indices.max()) + 1)) - present if len(indices) else set()
        assert result.lost[name] >= len(missing | holes), (
            f"{name}: {len(missing | holes)} published messages not in the file, {result.lost[name]} counted "
            f"(first {sorted(missing | holes)[:5]})")
        assert result.received[name] == result.counts[name] + result.decimated[name] + result.dropped[name]
        assert result.sequence_check[name] == SequenceCheck.OK
    assert result.unaccounted == 0
    assert check_mcap(result.path) == []


def record_while_publishing(ros_context, wait, tmp_path, seconds=1.5, options=None):
    source = ros_context.add(Node("loss_publisher", context=ros_context.context))
    node = ros_context.add(Node("loss_recorder", context=ros_context.context))
    publishers = Publishers(source, ["tactile", "hand/tactile_copy"])
    recorder = RolloutRecorder(node, TOPICS, tmp_path, options=options)
    assert wait(publishers.matched, 10.0)
    publishers.start()
    time.sleep(0.3)
    recorder.start("loss", 0, 1)
    started_ns = time.time_ns()
    time.sleep(seconds)
    stop_called_ns = time.time_ns()
    result = recorder.stop({"outcome": "IN_GOAL"})  # while the publishers keep publishing
    time.sleep(0.2)
    publishers.stop()
    recorder.destroy()
    return result, publishers, started_ns, stop_called_ns


def test_file_holds_everything_published_between_start_and_stop(ros_context, wait, tmp_path):
    result, publishers, started_ns, stop_called_ns = record_while_publishing(ros_context, wait, tmp_path)
    check_against_publishers(result, publishers, started_ns, stop_called_ns)
    assert result.counts["/tactile"] > 150  # 1.5 s at 200 Hz, minus what a loaded machine delays
    assert "/quiet/tactile" not in result.tail_unverified  # nobody publishes it: nothing to wait for
    end = read_bag(result).metadata[END_METADATA_NAME]
    assert end["outcome"] == "IN_GOAL" and end["unaccounted"] == 0
    assert end["lost_before_recorder_counts"] == result.lost and end["message_counts"] == result.counts


@pytest.fixture
def cpu_load():
    """Both cores saturated by two unrelated busy processes for the test's duration."""
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        yield busy
    finally:
        for process in busy:
            process.kill()
            process.wait(5)


def test_nothing_silently_lost_with_both_cores_saturated(ros_context, wait, tmp_path, cpu_load):
    result, publishers, started_ns, stop_called_ns = record_while_publishing(ros_context, wait, tmp_path)
    assert all(p.poll() is None for p in cpu_load), "the load ended early"
    check_against_publishers(result, publishers, started_ns, stop_called_ns)


def test_messages_overwritten_in_the_middleware_are_counted_exactly(ros_context, wait, tmp_path):
    # A reader queue of 3 and an executor blocked for 0.5 s while 200 Hz arrive: the middleware
    # overwrites samples the recorder never sees. Oracle: the publisher's indices.
    source = ros_context.add(Node("overwrite_publisher", context=ros_context.context))
    node = ros_context.add(Node("overwrite_recorder", context=ros_context.context))
    publishers = Publishers(source, ["tactile"])
    recorder = RolloutRecorder(node, {"tactile": "tic_msgs/msg/Tactile"}, tmp_path,
                               qos={"tactile": QoSProfile(depth=3, reliability=ReliabilityPolicy.RELIABLE)})
    assert wait(publishers.matched, 10.0)
    blocked = threading.Event()

    def block_once():
        if not blocked.is_set():
            blocked.set()
            time.sleep(0.5)  # the single-threaded executor delivers nothing meanwhile

    recorder.start("overwrite", 0, 0)
    publishers.start()
    time.sleep(0.3)
    timer = node.create_timer(0.01, block_once)
    assert wait(blocked.is_set, 5.0)
    time.sleep(1.0)
    publishers.stop()
    time.sleep(0.3)
    result = recorder.stop()
    node.destroy_timer(timer)
    recorder.destroy()
    published = {k for k, _, _ in publishers.log["tactile"]}
    written = set(np.rint(read_bag(result)["tactile"].array("force")[:, 0]).astype(int).tolist())
    assert result.lost["/tactile"] > 0, "the test did not provoke any middleware loss"
    assert result.lost["/tactile"] == len(published - written)
    assert result.counts["/tactile"] + result.lost["/tactile"] == len(published)
    assert f"lost before the recorder {result.lost['/tactile']} " in result.summary()


def test_two_publishers_on_a_topic_make_the_sequence_check_unavailable(ros_context, wait, tmp_path):
    first = ros_context.add(Node("first_publisher", context=ros_context.context))
    second = ros_context.add(Node("second_publisher", context=ros_context.context))
    node = ros_context.add(Node("two_recorder", context=ros_context.context))
    pubs = [first.create_publisher(Tactile, "tactile", 10), second.create_publisher(Tactile, "tactile", 10)]
    recorder = RolloutRecorder(node, {"tactile": "tic_msgs/msg/Tactile"}, tmp_path)
    assert wait(lambda: all(p.get_subscription_count() > 0 for p in pubs), 10.0)
    assert wait(lambda: len(node.get_publishers_info_by_topic("/tactile")) == 2, 10.0)
    recorder.start("two", 0, 0)
    for _ in range(20):
        for pub in pubs:
            pub.publish(Tactile())
    assert wait(lambda: recorder.counts.get("/tactile") == 40, 10.0)
    result = recorder.stop()
    recorder.destroy()
    assert result.sequence_check["/tactile"] == SequenceCheck.MULTIPLE_PUBLISHERS
    assert result.lost["/tactile"] == 0 and "loss not measurable" in result.summary()


def test_metadata_scalars_are_clean_and_qos_is_the_offer(ros_context, wait, tmp_path):
    source = ros_context.add(Node("qos_publisher", context=ros_context.context))
    node = ros_context.add(Node("qos_recorder", context=ros_context.context))
    # Transient local: a durability the recorder does not ask for, so it can only come from the offer.
    latched = source.create_publisher(Tactile, "tactile", QoSProfile(
        depth=5, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    own = node.create_publisher(Tactile, "own/tactile", QoSProfile(depth=7))  # the recording node's own
    recorder = RolloutRecorder(node, {"tactile": "tic_msgs/msg/Tactile", "own/tactile": "tic_msgs/msg/Tactile"},
                               tmp_path)
    assert wait(lambda: latched.get_subscription_count() > 0 and own.get_subscription_count() > 0, 10.0)
    assert wait(lambda: len(node.get_publishers_info_by_topic("/tactile")) == 1, 10.0)
    path = recorder.start("meta", 0, 0, {"hold_time": 10.0, "seed": 3, "state_names": ["yaw", "f1"]})
    result = recorder.stop({"outcome": "SLIPPED", "final_yaw": 0.5})
    recorder.destroy()
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        reader = make_reader(stream)
        raw = {m.name: m.metadata for m in reader.iter_metadata()}
        channel = next(c for c in reader.get_summary().channels.values() if c.topic == "/tactile")
    for name in (START_METADATA_NAME, END_METADATA_NAME):
        for key, value in raw[name].items():
            assert not value.endswith("...") and "\n..." not in value, (name, key, value)
    assert raw[START_METADATA_NAME]["hold_time"] == "10.0" and raw[END_METADATA_NAME]["outcome"] == "SLIPPED"
    bag = read_bag(result)
    assert bag.metadata[START_METADATA_NAME]["commit"] != ""
    offers = bag["tactile"].offered_qos
    assert len(offers) == 1 and offers[0].durability.value == "transient_local"
    assert offers[0].reliability.value == "reliable"
    # DDS discovery has no history/depth (rmw reports UNKNOWN, 0): the graph's convention for a
    # latched topic, keep-last 1, not "system_default, 0".
    assert [(i.qos_profile.depth) for i in node.get_publishers_info_by_topic("/tactile")] == [0]
    assert (offers[0].history.value, offers[0].depth) == ("keep_last", 1)
    # A publisher of the recording node itself: its real profile.
    assert [(o.history.value, o.depth) for o in bag["own/tactile"].offered_qos] == [("keep_last", 7)]
    assert "offered_qos_profiles" in channel.metadata


def test_a_publisher_heard_first_mid_stream_is_reported_as_unverified_start(ros_context, wait, tmp_path):
    source = ros_context.add(Node("early_publisher", context=ros_context.context))
    node = ros_context.add(Node("late_recorder", context=ros_context.context))
    early = source.create_publisher(Tactile, "tactile", 10)
    for _ in range(5):
        early.publish(Tactile())  # nobody listens yet: sequence numbers 1-5 are gone
    recorder = RolloutRecorder(node, {"tactile": "tic_msgs/msg/Tactile"}, tmp_path)
    assert wait(lambda: early.get_subscription_count() > 0, 10.0)
    recorder.start("late", 0, 0)
    for _ in range(5):
        early.publish(Tactile())
    assert wait(lambda: recorder.counts.get("/tactile") == 5, 10.0)
    result = recorder.stop()
    recorder.destroy()
    assert result.head_unverified == ("/tactile",) and "start not proven complete" in result.summary()
    assert read_bag(result).metadata[END_METADATA_NAME]["head_unverified"] == ["/tactile"]


def test_a_latched_topic_published_just_before_the_stop_is_not_an_unproven_tail(ros_context, wait, tmp_path):
    # Grasp bounds are latched and published once per grasp; a grasp just before a short rollout's
    # stop has no later message to wait for. It must neither hold the stop for drain_quiet nor be
    # reported as a tail the file cannot prove (seen when a rollout was stopped 1-2 s after a reset).
    from tic_msgs.msg import GraspBounds

    source = ros_context.add(Node("latched_publisher", context=ros_context.context))
    node = ros_context.add(Node("latched_recorder", context=ros_context.context))
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = source.create_publisher(GraspBounds, "hand/grasp_bounds", latched)
    recorder = RolloutRecorder(node, {"hand/grasp_bounds": "tic_msgs/msg/GraspBounds"}, tmp_path)
    assert wait(lambda: publisher.get_subscription_count() > 0, 10.0)
    recorder.start("latched", 0, 1)
    publisher.publish(GraspBounds())
    assert wait(lambda: recorder.received.get("/hand/grasp_bounds", 0) == 1, 10.0)
    stop_called = time.monotonic()
    result = recorder.stop()
    stop_took = time.monotonic() - stop_called
    recorder.destroy()
    assert result.counts["/hand/grasp_bounds"] == 1
    assert "/hand/grasp_bounds" not in result.tail_unverified, result.tail_unverified
    assert stop_took < recorder.options.drain_quiet, stop_took
