"""Recorded camera images replayed into a fresh tracker reproduce the recorded yaw.

Record: frames of the simulated camera (CameraModel) along a yaw ramp are published with their
CameraInfo; a live tracker turns them into object/state; RolloutRecorder records images (full,
no decimation: max_bytes 0, image_period 0), camera info and object states. Replay: the replay
node plays images and camera info into a second tracker (namespace `replayed`) and the yaws are
compared frame by frame (matched by image stamp).
"""

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("tic_tracker.tracker_node")
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from tic_hand_driver.camera_model import CameraModel, CameraParams  # noqa: E402
from tic_msgs.msg import ObjectState  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.recorder import RecorderOptions, RolloutRecorder  # noqa: E402
from tic_recording.recording_policy import BudgetOptions  # noqa: E402
from tic_recording.replayer import ReplayNode  # noqa: E402
from tic_tracker.tracker_node import TrackerNode  # noqa: E402

pytestmark = pytest.mark.ros

FRAMES = 24
RATE = 10.0  # [Hz] slower than the camera's 30 Hz: 0.9 MB frames on a shared 2-core machine
YAW_TOLERANCE = 1e-3  # [rad]: the same pixels give the same pose; the reference frame may differ


def stamp_key(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def camera_info_msg(info, stamp):
    msg = CameraInfo()
    msg.header.stamp, msg.header.frame_id = stamp, info["frame_id"]
    msg.width, msg.height, msg.distortion_model = info["width"], info["height"], info["distortion_model"]
    msg.d, msg.k, msg.r, msg.p = ([float(v) for v in info[key]] for key in ("d", "k", "r", "p"))
    return msg


def image_msg(pixels, stamp):
    msg = Image()
    msg.header.stamp, msg.header.frame_id = stamp, "camera"
    msg.height, msg.width = pixels.shape[:2]
    msg.encoding, msg.step = "bgr8", pixels.shape[1] * 3
    msg.data = pixels.tobytes()
    return msg


def tracker_parameters(camera):
    p = camera.params
    return [Parameter("marker_dictionary", value=p.marker_dictionary), Parameter("marker_id", value=p.marker_id),
            Parameter("marker_side", value=p.marker_side), Parameter("cylinder_radius", value=p.cylinder_radius),
            # both trackers must process every frame to be compared frame by frame (the live default, 1,
            # keeps only the newest frame, and which frames a loaded tracker skips is a matter of timing)
            Parameter("image_queue_depth", value=20)]


class Collector:
    def __init__(self, node, topic):
        self.yaw = {}
        self._lock = threading.Lock()
        node.create_subscription(ObjectState, topic, self._on, 100)

    def _on(self, msg):
        with self._lock:
            self.yaw[stamp_key(msg.header)] = msg.yaw if msg.detected else None


def test_replayed_images_reproduce_the_recorded_yaw(ros_context, wait, tmp_path):
    context = ros_context.context
    camera = CameraModel(CameraParams())
    rng = np.random.default_rng(5)
    # The object rests for a few frames (the reference), then turns by 0.5 rad.
    yaws = np.concatenate([np.zeros(4), np.linspace(0.0, 0.5, FRAMES - 4)])
    frames = [camera.render(float(yaw), 0.0, rng) for yaw in yaws]
    info = camera.camera_info()

    ros_context.add(TrackerNode(context=context, parameter_overrides=tracker_parameters(camera)))
    source = ros_context.add(Node("replay_test_camera", context=context))
    image_pub = source.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
    info_pub = source.create_publisher(CameraInfo, "camera/camera_info", qos_profile_sensor_data)
    recorder_node = ros_context.add(Node("replay_test_recorder", context=context))
    recorder = RolloutRecorder(recorder_node, {
        "camera/image_raw": "sensor_msgs/msg/Image",
        "camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "object/state": "tic_msgs/msg/ObjectState",
    }, tmp_path, options=RecorderOptions(budget=BudgetOptions(max_bytes=0, image_period=0.0)))
    live = Collector(source, "object/state")  # what the live tracker published
    assert wait(lambda: image_pub.get_subscription_count() == 2 and info_pub.get_subscription_count() == 2, 10.0)
    time.sleep(0.5)
    path = recorder.start("replay_tracker", 0, 0)
    start = time.monotonic()
    for k, pixels in enumerate(frames):
        stamp = source.get_clock().now().to_msg()
        info_pub.publish(camera_info_msg(info, stamp))
        image_pub.publish(image_msg(pixels, stamp))
        time.sleep(max(0.0, start + (k + 1) / RATE - time.monotonic()))
    time.sleep(1.0)
    result = recorder.stop()
    bag = read_bag(path)
    recorded = {stamp_key(m.header): (m.yaw if m.detected else None) for m in bag["object/state"].messages}
    assert result.counts["/camera/image_raw"] >= 0.8 * FRAMES  # best effort: a frame may be lost
    # The file holds exactly what the live tracker published (object/state is reliable).
    assert wait(lambda: len(live.yaw) == len(recorded), 5.0)
    assert live.yaw == recorded
    detected = [k for k, yaw in recorded.items() if yaw is not None]
    assert len(detected) >= 0.5 * FRAMES, (len(detected), result.counts)

    ros_context.add(TrackerNode(context=context, namespace="replayed", parameter_overrides=tracker_parameters(camera)))
    listener = ros_context.add(Node("replay_test_listener", context=context))
    replayed = Collector(listener, "/replayed/object/state")
    player = ros_context.add(ReplayNode(context=context, parameter_overrides=[
        Parameter("bag", value=str(path)),
        Parameter("topics", value=["camera/image_raw", "camera/camera_info"]),
        Parameter("remap", value=["camera/image_raw:=/replayed/camera/image_raw",
                                  "camera/camera_info:=/replayed/camera/camera_info"]),
        Parameter("wait_for_subscribers", value=10.0),
    ]))
    assert wait(player.done.is_set, FRAMES / RATE + 20.0)
    wait(lambda: len(replayed.yaw) >= len(recorded), 5.0)  # let deliveries finish; checked below
    common = sorted(set(recorded) & set(replayed.yaw))
    assert len(common) >= 0.8 * len(recorded), (len(common), len(recorded), len(replayed.yaw))
    # The same frames are detected (or lost) in both runs ...
    assert [recorded[k] is None for k in common] == [replayed.yaw[k] is None for k in common]
    both = [k for k in common if recorded[k] is not None]
    difference = np.array([abs(recorded[k] - replayed.yaw[k]) for k in both])
    # ... and give the same yaw.
    assert np.all(difference < YAW_TOLERANCE), difference
    # The rollout was not trivial: the recorded yaw follows the 0.5 rad turn.
    assert np.ptp([recorded[k] for k in both]) > 0.3
    print(f"{len(common)} frames, {len(both)} detected: max |yaw recorded - yaw replayed| = {difference.max():.2e} rad")
