"""tracker node: camera image + CameraInfo in, object pose and state out (thin adapter).

Subscribes  camera/image_raw (sensor_msgs/Image), camera/camera_info (sensor_msgs/CameraInfo),
            both with sensor-data QoS.
Publishes   object/state (tic_msgs/ObjectState) for every processed frame, detected or not, and
            object/pose (geometry_msgs/PoseStamped, marker centre in the camera frame) when detected;
            both carry the image's header (stamp and frame_id).
Service     object/rezero (std_srvs/Trigger): the next detection becomes the yaw / height reference.
            Frames exposed before the request (stamped up to STALE_WINDOW_S before the node's clock at
            the request) are dropped: they show the object before the re-grasp the caller has just made,
            and one of them taken as the reference offset every later yaw by the re-grasp's jump (measured
            on sim_hand: three of five excitation rollouts read 7-26 deg off, docs/identification.md).

All estimation is in tic_tracker.marker_pose; image decoding in tic_tracker.image_conversion.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from tic_common import realtime
from tic_common.node_main import run_node
from tic_common.parameters import declare
from tic_msgs.msg import ObjectState
from tic_tracker.image_conversion import ImageConversionError, image_to_numpy, to_grey8
from tic_tracker.marker_layout import MarkerLayout
from tic_tracker.marker_pose import CameraIntrinsics, DetectionStatus, MarkerTracker, TrackerConfig

# name: (default, description, range (lo, hi) or None)
_TRACKER_PARAMETERS = {
    "marker_dictionary": ("DICT_4X4_50", "OpenCV ArUco dictionary of the object's marker", None),
    "marker_id": (7, "id of the object's marker in the dictionary", (0, 999)),
    "marker_side": (0.015, "[m] side of the printed black square incl. border, along the surface", (0.001, 1.0)),
    "cylinder_radius": (0.035, "[m] radius of the cylinder the marker is glued on; 0 = flat marker", (0.0, 1.0)),
    "corner_noise_px": (0.4, "[px] floor of the corner noise sigma behind yaw_std and the pose decisions "
                        "(the detector's measured error, bench/tracker_corner_error.py)", (0.01, 10.0)),
    "decision_chi2": (9.0, "[1] score gap (chi^2 in corner-noise units) by which a pose must beat its mirror; "
                      "closer poses with different yaws flag the frame ambiguous", (1.0, 1000.0)),
    "history_timeout": (1.0, "[s] how long past detections feed the turn-rate predictor and yaw filter",
                        (0.0, 60.0)),
    "reference_wait": (0.5, "[s] a bundle waits this long for a first frame whose pose its mirror cannot "
                       "explain before taking the reference", (0.0, 60.0)),
    "max_turn_rate": (3.0, "[rad/s] fastest plausible object turn: the predictor's plausibility limit",
                      (0.1, 100.0)),
    "yaw_filter_accel": (1.0, "[rad/s^1.5] white-acceleration density of the constant-rate yaw filter; 0 = off",
                         (0.0, 1000.0)),
    "axis_motion_m": (0.002, "[m] lateral motion of the object's axis allowed against the reference",
                      (0.0001, 0.1)),
    "axis_motion_rad": (0.05, "[rad] tilt of the object's axis allowed against the reference", (0.001, 1.0)),
    "yaw_at_reference": (0.0, "[rad] yaw reported at the reference (first detection after a re-zero)",
                         (-math.pi, math.pi)),
    "max_reprojection_error_px": (2.5, "[px] RMS corner error above which a pose is rejected", (0.1, 50.0)),
    "consistency_chi2": (30.0, "[1] chi^2 of a marker's axis against the reference's beyond which it is not on "
                         "the object (a spare print, a moved marker) and is rejected", (1.0, 1e6)),
    "corner_shift_px": (0.2, "[px] RMS of the corner error common to a marker's four corners (invisible in the "
                        "fit's residual, parallax between markers): part of yaw_std (bench/tracker_corner_error.py)",
                        (0.0, 10.0)),
    "roi_margin_px": (24.0, "[px] after a detected frame the next is searched in the box of the layout projected "
                      "at that pose, widened by this (at least one marker side); the full frame when nothing of "
                      "the layout is found there; 0 = always the full frame", (0.0, 1000.0)),
}
_NODE_PARAMETERS = {
    "marker_layout_file": ("", "YAML with a top-level marker_layout key (e.g. the object file); replaces "
                           "marker_dictionary, marker_id, marker_side and cylinder_radius; empty = one marker", None),
    "camera_info_warn_period": (5.0, "[s] period of the warning while no valid CameraInfo has arrived",
                                (0.5, 600.0)),
    "image_queue_depth": (1, "[frames] depth of the camera/image_raw subscription (best effort, keep last): 1 = "
                          "always the newest frame, so a tracker slower than the camera drops stale frames "
                          "instead of reporting them late; larger to process every frame, e.g. when "
                          "replaying a recording into a tracker that must see what the live one saw", (1, 100)),
}


# [s] how far before a re-zero a frame's stamp counts as exposed before it (and is dropped): the graph's frames
# are 66-146 ms old when processed (docs/identification.md); a stamp further back is another clock's (a
# replay, a test's synthetic stamps), not a stale frame, and is processed as before
STALE_WINDOW_S = 1.0


@dataclass(frozen=True)
class NodeConfig:
    tracker: TrackerConfig
    camera_info_warn_period: float
    image_queue_depth: int


class TrackerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("tracker", **kwargs)
        self.config = self._read_parameters()
        self.nice = realtime.apply_nice(self, declare(self, *realtime.NICE_PARAMETER))
        self._tracker = MarkerTracker(self.config.tracker)
        self._frame_count = 0
        self._bad_images = 0
        self._rezero_time: float | None = None   # [s] the node's clock at the last object/rezero
        self.stale_frames = 0                     # diagnostic: frames dropped as exposed before a re-zero
        self._state_pub = self.create_publisher(
            ObjectState, "object/state", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._pose_pub = self.create_publisher(
            PoseStamped, "object/pose", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(CameraInfo, "camera/camera_info", self._on_camera_info, qos_profile_sensor_data)
        # sensor-data QoS with the configured depth: at the default 1 a frame waits behind no older one (in
        # the demo graph object states were 93 ms old, median, with sensor data's depth 5, and 86 ms with 1:
        # tic_experiment.yaw_lag; most of the age is rendering and detection, not the queue)
        self.create_subscription(Image, "camera/image_raw", self._on_image,
                                 QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.config.image_queue_depth,
                                            reliability=ReliabilityPolicy.BEST_EFFORT,
                                            durability=DurabilityPolicy.VOLATILE))
        self.create_service(Trigger, "object/rezero", self._on_rezero)
        self._info_timer = self.create_timer(self.config.camera_info_warn_period, self._warn_no_camera_info)
        layout = self._tracker.layout
        sides = sorted({m.side * 1e3 for m in layout.markers})
        self.get_logger().info(
            f"tracking {layout.dictionary} ids {list(layout.ids)}, side {'/'.join(f'{v:g}' for v in sides)} mm "
            f"on a {layout.cylinder_radius * 1e3:g} mm radius; waiting for camera/camera_info")

    # ------------------------------------------------------------------ parameters
    def _read_parameters(self) -> NodeConfig:
        values = {}
        for name, (default, description, bounds) in {**_TRACKER_PARAMETERS, **_NODE_PARAMETERS}.items():
            values[name] = declare(self, name, default, description, bounds)
        node_values = {name: values.pop(name) for name in _NODE_PARAMETERS}
        layout_file = str(node_values["marker_layout_file"])
        # MarkerLayout.load names the file and what is wrong in it (missing key, bad id, bad YAML).
        layout = MarkerLayout.load(layout_file) if layout_file else None
        # TrackerConfig validates the combination (dictionary name, id within it, radius vs side) and
        # raises ValueError naming the parameter, its value and the allowed range.
        return NodeConfig(tracker=TrackerConfig(layout=layout, **values),
                          camera_info_warn_period=float(node_values["camera_info_warn_period"]),
                          image_queue_depth=int(node_values["image_queue_depth"]))

    # ------------------------------------------------------------------ callbacks
    def _warn_no_camera_info(self):
        if self._tracker.has_intrinsics:
            self._info_timer.cancel()
            return
        self.get_logger().warning(
            "no valid camera/camera_info yet: not estimating poses (never from zero intrinsics); "
            "check that the camera driver publishes a calibrated CameraInfo")

    def _on_camera_info(self, msg: CameraInfo):
        try:
            intrinsics = CameraIntrinsics.from_camera_info(msg.k, msg.d, msg.width, msg.height,
                                                           msg.distortion_model)
        except ValueError as error:
            self.get_logger().warning(f"ignoring camera/camera_info: {error}", throttle_duration_sec=5.0)
            return
        if not self._tracker.has_intrinsics:
            self.get_logger().info(f"camera info received: fx={intrinsics.k[0, 0]:.1f} fy={intrinsics.k[1, 1]:.1f} "
                                   f"{intrinsics.width}x{intrinsics.height}")
        self._tracker.set_intrinsics(intrinsics)

    def _on_image(self, msg: Image):
        if not self._tracker.has_intrinsics:
            return  # the periodic warning says why; a pose from zero intrinsics would be meaningless
        try:
            grey = to_grey8(image_to_numpy(msg), msg.encoding)
        except ImageConversionError as error:
            self._bad_images += 1
            self.get_logger().error(f"dropping camera/image_raw frame ({self._bad_images} so far): {error}",
                                    throttle_duration_sec=2.0)
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if self._rezero_time is not None:
            if self._rezero_time - STALE_WINDOW_S < stamp < self._rezero_time:
                self.stale_frames += 1
                return   # exposed before the re-zero: the object before its re-grasp, not the new reference
            if stamp >= self._rezero_time:
                self._rezero_time = None   # the first frame after the re-zero has come
        observation = self._tracker.process(grey, stamp)
        if observation.duplicate_ids:
            self.get_logger().warning(
                f"marker ids {list(observation.duplicate_ids)} are in view more than once (a reflection, a "
                "spare print?): not used; remove the copies", throttle_duration_sec=5.0)
        if observation.rejected_ids:
            self.get_logger().warning(
                f"marker ids {list(observation.rejected_ids)} are not where the object is (a spare print, a "
                f"marker moved on the object?): not used; {self._tracker.rejected_markers} rejected so far",
                throttle_duration_sec=5.0)
        if observation.status is DetectionStatus.SIZE_MISMATCH:
            self.get_logger().warning(
                f"image is {msg.width}x{msg.height} but camera_info says a different size: not estimating; "
                "publish the CameraInfo that belongs to this image stream", throttle_duration_sec=5.0)
        self._frame_count += 1
        self._publish(msg.header, observation)

    def _publish(self, header, obs):
        state = ObjectState()
        state.header = header
        state.detected = obs.detected
        state.marker_id = obs.marker_id
        # NaN when not detected: a consumer that ignores `detected` gets no stale number to misuse.
        state.yaw, state.yaw_std, state.height = float(obs.yaw), float(obs.yaw_std), float(obs.height)
        state.quality = float(obs.quality)
        self._state_pub.publish(state)
        if not obs.detected:
            return
        pose = PoseStamped()
        pose.header = header
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, obs.translation)
        qx, qy, qz, qw = Rotation.from_matrix(obs.rotation).as_quat()
        pose.pose.orientation.x, pose.pose.orientation.y = float(qx), float(qy)
        pose.pose.orientation.z, pose.pose.orientation.w = float(qz), float(qw)
        self._pose_pub.publish(pose)

    def _on_rezero(self, _request, response):
        self._tracker.rezero()
        self._rezero_time = self.get_clock().now().nanoseconds * 1e-9
        response.success = True
        response.message = (f"reference cleared: the next detection becomes yaw = "
                            f"{self.config.tracker.yaw_at_reference:.4f} rad, height = 0")
        self.get_logger().info(response.message)
        return response


def main(args=None) -> int:
    # bad parameters: one line saying which and why, exit 1; SIGTERM stops it like Ctrl-C
    return run_node("tracker", TrackerNode, args=args)


if __name__ == "__main__":
    sys.exit(main())
