"""RolloutRecorder and the recorder node, in-process (private rclpy Context, bounded waits).

File contents are checked with the independent `rosbags` reader, not with our own.
"""

import errno
import os
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from tic_msgs.msg import ReactiveState, Tactile  # noqa: E402
from tic_msgs.srv import StartRecording, StopRecording  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.mcap_writer import END_METADATA_NAME, START_METADATA_NAME, RecordingError, RecordingStorageError  # noqa: E402
from tic_recording.recorder import RecorderNode, RecorderOptions, RolloutRecorder  # noqa: E402
from tic_recording.recording_policy import BudgetOptions  # noqa: E402

pytestmark = pytest.mark.ros

TOPICS = {
    "tactile": "tic_msgs/msg/Tactile",
    "reactive/state": "tic_msgs/msg/ReactiveState",
    "camera/image_raw": "sensor_msgs/msg/Image",
    "sim/truth": "tic_msgs/msg/SimTruth",  # nobody publishes it: recorded with 0 messages
}
SENSOR_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)


def rosbags_counts(path):
    with AnyReader([path]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def make_image(height, width, rng=None, stamp=0):
    image = Image()
    image.header.stamp.sec = stamp
    image.height, image.width, image.encoding, image.step = height, width, "rgb8", width * 3
    pixels = rng.integers(0, 256, height * width * 3, dtype=np.uint8) if rng is not None else np.zeros(
        height * width * 3, np.uint8)
    image.data = pixels.tobytes()
    return image


@pytest.fixture
def graph(ros_context, wait):
    """A publisher node with tactile (reliable), reactive state (reliable) and image (best effort)."""
    publisher_node = ros_context.add(Node("test_publisher", context=ros_context.context))
    recorder_node = ros_context.add(Node("test_recorder", context=ros_context.context))
    publishers = {
        "tactile": publisher_node.create_publisher(Tactile, "tactile", 10),
        "reactive/state": publisher_node.create_publisher(ReactiveState, "reactive/state", 10),
        "camera/image_raw": publisher_node.create_publisher(Image, "camera/image_raw", SENSOR_QOS),
    }
    return publisher_node, recorder_node, publishers


def wait_matched(wait, publishers):
    assert wait(lambda: all(p.get_subscription_count() > 0 for p in publishers.values()), 10.0), "no match"


def test_per_topic_counts_in_the_file_equal_what_was_published(graph, wait, tmp_path):
    _, node, publishers = graph
    recorder = RolloutRecorder(node, TOPICS, tmp_path, options=RecorderOptions(
        budget=BudgetOptions(max_bytes=0, image_period=0.0), chunk_size=4096))
    wait_matched(wait, publishers)
    path = recorder.start("unit", 1, 2, {"configuration": {"dt": 0.1}, "policy": {"theta": [0.5, -1.0]}})
    assert path.name == "unit_trial01_rollout02.mcap"
    published = {"/tactile": 0, "/reactive/state": 0, "/camera/image_raw": 0}
    for i in range(300):
        msg = Tactile()
        msg.force = [0.01 * i, 0.0, 1.0]
        publishers["tactile"].publish(msg)
        published["/tactile"] += 1
        if i % 3 == 0:
            publishers["reactive/state"].publish(ReactiveState(alpha_slip=i / 300))
            published["/reactive/state"] += 1
        if i % 30 == 0:
            publishers["camera/image_raw"].publish(make_image(48, 64, stamp=i))
            published["/camera/image_raw"] += 1
        time.sleep(0.001)
    assert wait(lambda: recorder.counts.get("/tactile") == 300 and
                recorder.counts.get("/reactive/state") == 100 and
                recorder.counts.get("/camera/image_raw") == 10, 10.0), recorder.counts
    result = recorder.stop({"outcome": "NOT_IN_GOAL"})
    assert result.counts == {**published, "/sim/truth": 0}
    assert rosbags_counts(result.path) == {**published, "/sim/truth": 0}
    bag = read_bag(result)  # RecordingResult is a path
    np.testing.assert_allclose(bag["tactile"].array("force")[:, 0], 0.01 * np.arange(300))
    assert bag.metadata[START_METADATA_NAME]["policy"] == {"theta": [0.5, -1.0]}
    assert bag.metadata[START_METADATA_NAME]["trial"] == 1
    assert "tic_recording" in bag.metadata[START_METADATA_NAME]["software_version"]
    assert bag.metadata[END_METADATA_NAME]["outcome"] == "NOT_IN_GOAL"
    assert bag.metadata[END_METADATA_NAME]["message_counts"]["/tactile"] == 300
    # Receive times come from the middleware and are ordered per topic.
    assert np.all(np.diff(bag["tactile"].log_time_ns) >= 0)
    recorder.destroy()


def test_offered_qos_of_the_publishers_is_stored(graph, wait, tmp_path):
    _, node, publishers = graph
    recorder = RolloutRecorder(node, TOPICS, tmp_path)
    wait_matched(wait, publishers)
    path = recorder.start("qos", 0, 0)
    recorder.stop()
    with AnyReader([path]) as reader:
        offers = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert offers["/camera/image_raw"][0].reliability.name == "BEST_EFFORT"
    assert offers["/tactile"][0].reliability.name == "RELIABLE"
    # DDS discovery carries no history/depth: like rosbag2 we store what the graph reports.
    assert offers["/tactile"][0].durability.name == "VOLATILE"
    recorder.destroy()


def test_images_are_decimated_to_keep_the_rollout_within_budget(graph, wait, tmp_path):
    _, node, publishers = graph
    budget = BudgetOptions(max_bytes=2_000_000, reserve_bytes=400_000, image_period=0.1)
    recorder = RolloutRecorder(node, TOPICS, tmp_path, options=RecorderOptions(budget=budget))
    wait_matched(wait, publishers)
    rng = np.random.default_rng(0)
    frames = [make_image(240, 320, rng) for _ in range(4)]  # noise: incompressible, 230 kB each
    recorder.start("budget", 0, 0)
    for i in range(60):  # 2 s of camera at 30 Hz and tactile at 150 Hz
        publishers["camera/image_raw"].publish(frames[i % 4])
        for _ in range(5):
            publishers["tactile"].publish(Tactile())
        time.sleep(1 / 30)
    assert wait(lambda: recorder.counts.get("/tactile") == 300, 10.0), recorder.counts
    result = recorder.stop()
    assert result.size_bytes <= budget.max_bytes
    image = "/camera/image_raw"
    assert result.received[image] == result.counts[image] + result.decimated[image]
    assert result.decimated[image] > 0 and result.counts[image] >= 2
    assert result.decimated["/tactile"] == 0 and result.counts["/tactile"] == 300
    bag = read_bag(result)
    assert np.all(np.diff(bag[image].log_time_ns) >= 0.1e9)  # never closer than image_period
    assert bag.metadata[END_METADATA_NAME]["decimated_counts"][image] == result.decimated[image]
    recorder.destroy()


def test_a_full_disk_stops_the_recording_and_is_reported(graph, wait, tmp_path):
    _, node, publishers = graph

    class FullAfter:
        def __init__(self, path, capacity=3000):
            self._file, self._capacity = open(path, "wb", buffering=0), capacity

        def write(self, data):
            if self._file.tell() + len(data) > self._capacity:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return self._file.write(data)

        def flush(self):
            pass

        def close(self):
            self._file.close()

    errors = []
    recorder = RolloutRecorder(node, TOPICS, tmp_path, on_error=errors.append,
                               options=RecorderOptions(chunk_size=1024, opener=FullAfter))
    wait_matched(wait, publishers)
    recorder.start("full", 0, 0)
    for _ in range(200):
        publishers["tactile"].publish(Tactile())
        time.sleep(0.001)
    assert wait(lambda: errors, 10.0), "the storage failure was not reported"
    assert isinstance(errors[0], RecordingStorageError) and errors[0].errno == errno.ENOSPC
    assert recorder.failure is errors[0]
    with pytest.raises(RecordingStorageError, match="No space left"):
        recorder.stop()
    assert not recorder.recording
    recorder.destroy()


def test_misuse_gets_clear_errors(graph, tmp_path):
    _, node, _ = graph
    blocker = tmp_path / "file"
    blocker.write_text("x")
    recorder = RolloutRecorder(node, TOPICS, blocker / "runs")
    with pytest.raises(RecordingStorageError, match="recording folder"):
        recorder.start("x", 0, 0)
    recorder.out_dir = tmp_path
    with pytest.raises(RecordingError, match="not recording"):
        recorder.stop()
    recorder.start("x", 0, 0)
    with pytest.raises(RecordingError, match="already recording"):
        recorder.start("x", 0, 1)
    recorder.stop()
    with pytest.raises(RecordingError, match="exists already"):
        recorder.start("x", 0, 0)
    with pytest.raises(ValueError, match="package/msg/Name"):
        RolloutRecorder(node, {"tactile": "Tactile"}, tmp_path)
    recorder.destroy()


def test_recorder_node_services(ros_context, wait, tmp_path):
    node = ros_context.add(RecorderNode(context=ros_context.context, parameter_overrides=[
        Parameter("out_dir", value=str(tmp_path)),
        Parameter("topics", value=["tactile", "reactive/state"]),
    ]))
    client_node = ros_context.add(Node("client", context=ros_context.context))
    publisher = client_node.create_publisher(Tactile, "tactile", 10)
    start = client_node.create_client(StartRecording, "recorder/start")
    stop = client_node.create_client(StopRecording, "recorder/stop")
    assert start.wait_for_service(timeout_sec=10.0) and stop.wait_for_service(timeout_sec=10.0)
    assert wait(lambda: publisher.get_subscription_count() > 0, 10.0)

    def call(client, request):
        future = client.call_async(request)
        assert wait(future.done, 10.0), "service call timed out"
        return future.result()

    reply = call(start, StartRecording.Request(experiment="node", trial=3, rollout=4,
                                               metadata_yaml="configuration: {K: [0.1, 0.2, 0.3]}"))
    assert reply.success, reply.message
    refused = call(start, StartRecording.Request(experiment="node", trial=3, rollout=5))
    assert not refused.success and "already recording" in refused.message
    for _ in range(50):
        publisher.publish(Tactile())
    assert wait(lambda: node.recorder.counts.get("/tactile") == 50, 10.0)
    reply = call(stop, StopRecording.Request(metadata_yaml=yaml.safe_dump({"outcome": "IN_GOAL"})))
    assert reply.success, reply.message
    assert dict(zip(reply.topics, reply.message_counts, strict=True)) == {"/tactile": 50, "/reactive/state": 0}
    assert rosbags_counts(tmp_path / "node_trial03_rollout04.mcap") == {"/tactile": 50, "/reactive/state": 0}
    again = call(stop, StopRecording.Request())
    assert not again.success and "not recording" in again.message
    bad = call(start, StartRecording.Request(experiment="a b", trial=0, rollout=0))
    assert not bad.success and "experiment name" in bad.message


@pytest.mark.parametrize("name,value,fragment", [
    ("compression", "gzip", "compression='gzip'"),
    ("topics", ["not_a_default_topic"], "give its type"),
    ("types", ["tic_msgs/msg/Tactile", "x"], "one type per topic"),
    ("reserve_bytes", 9_000_000, "reserve_bytes"),
])
def test_recorder_node_rejects_bad_parameters_by_name(ros_context, tmp_path, name, value, fragment):
    overrides = [Parameter("out_dir", value=str(tmp_path)), Parameter(name, value=value)]
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("(", r"\(")):
        RecorderNode(context=ros_context.context, parameter_overrides=overrides)
