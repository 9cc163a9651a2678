"""In-process ROS tests of the tracker node (private Context, executor thread, bounded waits)."""

import math
import threading
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from tic_msgs.msg import ObjectState  # noqa: E402
from tic_tracker.image_conversion import numpy_to_image_fields  # noqa: E402
from tic_tracker.tracker_node import TrackerNode  # noqa: E402

camera_model = pytest.importorskip("tic_hand_driver.camera_model")

pytestmark = pytest.mark.ros


class Rig:
    """Tracker node plus a test node that plays the camera and listens to the outputs."""

    def __init__(self, ros_context, **parameters):
        overrides = [Parameter(k, value=v) for k, v in parameters.items()]
        self.tracker = ros_context.add(TrackerNode(context=ros_context.context, parameter_overrides=overrides))
        self.node = ros_context.add(rclpy.create_node("tracker_test_rig", context=ros_context.context))
        self.camera = camera_model.CameraModel(camera_model.CameraParams())
        self.rng = np.random.default_rng(0)
        self.image_pub = self.node.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
        self.info_pub = self.node.create_publisher(CameraInfo, "camera/camera_info", qos_profile_sensor_data)
        self.states, self.poses = [], []
        self.lock = threading.Lock()
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(ObjectState, "object/state", self._keep(self.states), reliable)
        self.node.create_subscription(PoseStamped, "object/pose", self._keep(self.poses), reliable)
        self.rezero = self.node.create_client(Trigger, "object/rezero")

    def _keep(self, store):
        def callback(msg):
            with self.lock:
                store.append(msg)
        return callback

    def connected(self):
        return (self.image_pub.get_subscription_count() > 0 and self.info_pub.get_subscription_count() > 0
                and self.node.count_publishers("object/state") > 0)

    def camera_info(self):
        info = self.camera.camera_info()
        msg = CameraInfo()
        msg.header.frame_id = info["frame_id"]
        msg.width, msg.height, msg.distortion_model = info["width"], info["height"], info["distortion_model"]
        msg.d, msg.k, msg.r, msg.p = info["d"], info["k"], info["r"], info["p"]
        return msg

    def image(self, yaw, sec, encoding="bgr8"):
        frame = self.camera.render(yaw, 0.0, self.rng)
        if encoding == "mono8":
            frame = frame[:, :, 0].copy()
        msg = Image(**numpy_to_image_fields(frame, encoding))
        msg.header.stamp = Time(sec=sec, nanosec=123)
        msg.header.frame_id = "camera_optical_frame"
        return msg


@pytest.fixture
def rig(ros_context, wait):
    rig = Rig(ros_context)
    assert wait(rig.connected, 5.0)
    return rig


def publish_until(wait, rig, msg, count_before, timeout=3.0):
    """Sensor-data QoS is best effort: resend the frame until one state comes back."""
    def arrived():
        with rig.lock:
            if len(rig.states) > count_before:
                return True
        rig.image_pub.publish(msg)
        return False
    return wait(arrived, timeout, period=0.1)


def publish_until_stamp(wait, rig, msg, timeout=5.0):
    """Resend the frame until a state with its stamp comes back."""
    def arrived():
        with rig.lock:
            if any(s.header.stamp.sec == msg.header.stamp.sec for s in rig.states):
                return True
        rig.image_pub.publish(msg)
        return False
    return wait(arrived, timeout, period=0.1)


def test_tracks_rendered_frames_with_the_image_stamp(rig, wait):
    rig.info_pub.publish(rig.camera_info())
    assert wait(lambda: rig.tracker._tracker.has_intrinsics or rig.info_pub.publish(rig.camera_info()), 3.0,
                period=0.1)
    truth = [0.1, 0.4, 0.7, 1.0]   # the first frame is the reference: the node reports yaw - 0.1
    for i, yaw in enumerate(truth):
        assert publish_until(wait, rig, rig.image(yaw, sec=100 + i), len(rig.states))
    with rig.lock:
        states = list(rig.states)
        poses = list(rig.poses)
    by_stamp = {s.header.stamp.sec: s for s in states}
    for i, yaw in enumerate(truth):
        state = by_stamp[100 + i]
        assert state.detected and state.marker_id == 7
        assert state.header.stamp.nanosec == 123 and state.header.frame_id == "camera_optical_frame"
        assert state.yaw == pytest.approx(yaw - truth[0], abs=math.radians(3.0))
        # One marker, frames 1 s apart (each a restart of the yaw filter): with the detector's measured
        # corner noise (0.4 px) its one sigma is 5-10 deg here (reference + frame).
        assert 0.0 < state.yaw_std < math.radians(15.0) and 0.0 < state.quality <= 1.0
    assert {p.header.stamp.sec for p in poses} >= {100, 101, 102, 103}
    assert 0.15 < poses[0].pose.position.z < 0.3


def test_waits_without_camera_info_and_publishes_nothing(rig, wait):
    for i in range(5):
        rig.image_pub.publish(rig.image(0.2, sec=i))
    assert not wait(lambda: len(rig.states) > 0, 0.5)
    assert not rig.tracker._tracker.has_intrinsics


def test_zero_intrinsics_are_refused(rig, wait):
    bad = rig.camera_info()
    bad.k = [0.0] * 9
    for _ in range(3):
        rig.info_pub.publish(bad)
    assert not wait(lambda: rig.tracker._tracker.has_intrinsics, 0.5)


def test_malformed_image_is_dropped_and_the_node_keeps_working(rig, wait):
    assert wait(lambda: rig.tracker._tracker.has_intrinsics or rig.info_pub.publish(rig.camera_info()), 3.0,
                period=0.1)
    broken = rig.image(0.2, sec=1)
    broken.step = 100     # smaller than width * 3
    for _ in range(3):
        rig.image_pub.publish(broken)
    assert wait(lambda: rig.tracker._bad_images > 0, 3.0)
    assert publish_until(wait, rig, rig.image(0.2, sec=2, encoding="mono8"), 0)
    assert rig.states[0].detected


def test_rezero_service_resets_the_reference(rig, wait):
    assert wait(lambda: rig.tracker._tracker.has_intrinsics or rig.info_pub.publish(rig.camera_info()), 3.0,
                period=0.1)
    assert publish_until(wait, rig, rig.image(0.2, sec=1), 0)
    # The frames by their stamps: under load a re-sent copy of the first frame can arrive after the
    # second one's was sent (and a single-frame queue may drop that), so each is re-sent until its own
    # state is back.
    assert publish_until_stamp(wait, rig, rig.image(0.5, sec=2))
    second = next(s for s in reversed(list(rig.states)) if s.header.stamp.sec == 2)
    assert second.yaw == pytest.approx(0.3, abs=math.radians(3))
    assert rig.rezero.wait_for_service(timeout_sec=3.0)
    future = rig.rezero.call_async(Trigger.Request())
    assert wait(future.done, 3.0)
    assert future.result().success
    assert publish_until_stamp(wait, rig, rig.image(0.5, sec=3))
    latest = next(s for s in list(rig.states) if s.header.stamp.sec == 3)
    assert latest.detected and latest.yaw == 0.0 and latest.height == 0.0


def test_a_frame_exposed_before_a_rezero_does_not_become_the_reference(rig, wait):
    """A frame stamped just before object/rezero (the object before the caller's re-grasp, still in the
    camera's pipeline) is dropped; the first frame stamped after it is the reference (yaw 0). Before the
    guard the stale frame became the reference and the later frame read 0.4 rad instead of 0."""
    from tic_tracker.tracker_node import STALE_WINDOW_S

    assert wait(lambda: rig.tracker._tracker.has_intrinsics or rig.info_pub.publish(rig.camera_info()), 3.0,
                period=0.1)
    assert rig.rezero.wait_for_service(timeout_sec=3.0)
    before = rig.node.get_clock().now().nanoseconds * 1e-9
    future = rig.rezero.call_async(Trigger.Request())
    assert wait(future.done, 3.0) and future.result().success
    stale = rig.image(0.1, sec=0)
    # the exact time, not whole seconds: int() of it fell before the window when before's fraction was < 0.2
    exposed = before - 0.2 * STALE_WINDOW_S
    stale.header.stamp = Time(sec=int(exposed), nanosec=int((exposed - int(exposed)) * 1e9))
    assert wait(lambda: rig.tracker.stale_frames > 0 or rig.image_pub.publish(stale), 3.0, period=0.1)
    fresh = rig.image(0.5, sec=0)
    fresh.header.stamp = Time(sec=int(before) + 2, nanosec=0)
    assert publish_until(wait, rig, fresh, 0)
    states = list(rig.states)
    assert all(s.header.stamp.sec == fresh.header.stamp.sec for s in states), [s.header.stamp.sec for s in states]
    assert states[0].detected and states[0].yaw == 0.0


def test_missing_marker_gives_detected_false_and_nan(rig, wait):
    assert wait(lambda: rig.tracker._tracker.has_intrinsics or rig.info_pub.publish(rig.camera_info()), 3.0,
                period=0.1)
    assert publish_until(wait, rig, rig.image(math.radians(130.0), sec=5), 0)   # marker round the back
    state = rig.states[0]
    assert not state.detected and math.isnan(state.yaw) and state.quality == 0.0


@pytest.mark.parametrize(("name", "value"), [("marker_id", 60), ("marker_dictionary", "DICT_NOPE")])
def test_bad_parameters_fail_at_start_naming_the_parameter(ros_context, name, value):
    with pytest.raises(ValueError, match=name):
        TrackerNode(context=ros_context.context, parameter_overrides=[Parameter(name, value=value)])


def test_out_of_range_parameter_is_refused_by_the_descriptor(ros_context):
    # tic_common.parameters turns rclpy's refusal into a ValueError naming the value and the range
    with pytest.raises(ValueError, match=r"marker_side=5\.0 is invalid: must be a number from"):
        TrackerNode(context=ros_context.context, parameter_overrides=[Parameter("marker_side", value=5.0)])


LAYOUT_FILE = str(Path(__file__).resolve().parents[1] / "config" / "bundle_cup.yaml")


def test_marker_layout_file_tracks_the_bundle(ros_context, wait):
    """The node with the example bundle: frames rendered by the simulator's camera with the same layout
    give the turn, from several markers at once (the bundle's ids)."""
    import yaml

    rig = Rig(ros_context, marker_layout_file=LAYOUT_FILE)
    with open(LAYOUT_FILE) as f:
        section = yaml.safe_load(f)["marker_layout"]
    rig.camera = camera_model.CameraModel(camera_model.CameraParams().with_layout(section))
    assert wait(rig.connected, 5.0)
    assert wait(lambda: rig.tracker._tracker.has_intrinsics or rig.info_pub.publish(rig.camera_info()), 3.0,
                period=0.1)
    truth = [0.0, 0.5, 1.0, 1.5]   # 0.5 rad apart: each frame a different pair of markers in view
    for i, yaw in enumerate(truth):
        assert publish_until(wait, rig, rig.image(yaw, sec=200 + i), len(rig.states))
    with rig.lock:
        by_stamp = {s.header.stamp.sec: s for s in rig.states}
    for i, yaw in enumerate(truth):
        state = by_stamp[200 + i]
        assert state.detected and state.marker_id == 10
        assert state.yaw == pytest.approx(yaw, abs=math.radians(2.0))


def test_bad_marker_layout_file_fails_at_start_naming_the_file(ros_context, tmp_path):
    bad = tmp_path / "object.yaml"
    bad.write_text("marker_layout:\n  dictionary: DICT_4X4_50\n  cylinder_radius_m: 0.035\n  markers: []\n")
    with pytest.raises(ValueError, match="object.yaml: marker_layout.markers has 0 items"):
        TrackerNode(context=ros_context.context, parameter_overrides=[Parameter("marker_layout_file", value=str(bad))])
    with pytest.raises(ValueError, match="none.yaml: does not exist"):
        TrackerNode(context=ros_context.context,
                    parameter_overrides=[Parameter("marker_layout_file", value=str(tmp_path / "none.yaml"))])
