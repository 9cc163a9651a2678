"""Frame time of the ArUco tracker at 640x480, one core: detection + pose (+ yaw, height, uncertainty),
with one marker and with three markers of a bundle in view, and the tracker NODE's image-to-pose latency.

Standalone: python bench/bench_tracker.py [--frames N] [--passes P] [--latency-seconds S]
OpenCV is pinned to one thread (cv2.setNumThreads(1)) so the figure is the cost on one core.
Frames come from the simulator's camera model (noise, blur, distortion) over yaw 0..70 deg and are
rendered before timing; the camera model's own render time is reported side by side (it is what
sim_hand pays per frame). Bundle: three markers 30 deg apart (ids 10-12), yaw -8..+8 deg so that all
three decode in every frame. Latency: the tracker node as its own process (the installed executable),
fed 640x480 bgr8 frames at 30 Hz; latency = arrival of object/state - the image's stamp (the same
system clock), with the single marker and with the example ring (marker_layout_file).
Goals (issue 11): pure module <= 3 ms median with three markers in view; node latency <= 10 ms median.
"""

import argparse
import math
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from tic_hand_driver.camera_model import CameraModel, CameraParams
from tic_tracker import accuracy
from tic_tracker.image_conversion import image_to_numpy, numpy_to_image_fields, to_grey8
from tic_tracker.marker_pose import MarkerTracker

PERIOD_MS = 1000.0 / 30.0


class _Msg:
    def __init__(self, fields):
        self.__dict__.update(fields)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--passes", type=int, default=3,
                        help="passes over the frames; the pass with the lowest median is reported, which "
                             "filters out load from other processes on the shared cores")
    parser.add_argument("--latency-seconds", type=float, default=10.0,
                        help="[s] of 30 Hz frames per node latency run; 0 skips the node")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    camera = CameraModel(CameraParams())
    rng = np.random.default_rng(0)
    yaws = np.radians(np.linspace(0.0, 70.0, args.frames))

    render_ms, frames = [], []
    for yaw in yaws:
        t0 = time.perf_counter()
        frames.append(camera.render(float(yaw), 0.0, rng))
        render_ms.append(1e3 * (time.perf_counter() - t0))
    messages = [_Msg(numpy_to_image_fields(f, "bgr8")) for f in frames]

    med = statistics.median
    best = None
    for _ in range(args.passes):
        tracker = MarkerTracker(accuracy.tracker_config_for(camera))
        tracker.set_intrinsics(accuracy.camera_intrinsics(camera))
        pose_tracker = MarkerTracker(accuracy.tracker_config_for(camera))
        pose_tracker.set_intrinsics(accuracy.camera_intrinsics(camera))
        convert_ms, detect_only_ms, pose_only_ms, track_ms = [], [], [], []
        detected = 0
        for i, msg in enumerate(messages):
            t0 = time.perf_counter()
            grey = to_grey8(image_to_numpy(msg), msg.encoding)
            t1 = time.perf_counter()
            obs = tracker.process(grey, i / 30.0)
            t2 = time.perf_counter()
            convert_ms.append(1e3 * (t1 - t0))
            track_ms.append(1e3 * (t2 - t1))
            detected += obs.detected
            # the split: detection alone, and pose + yaw + uncertainty alone on the same corners
            tracker._set_perimeter_rates(None)   # the full frame's size limits (process may leave a box's)
            t0 = time.perf_counter()
            tracker._detector.detectMarkers(grey)
            t1 = time.perf_counter()
            if obs.corners is not None:
                pose_tracker.process_corners(obs.corners, i / 30.0)
                pose_only_ms.append(1e3 * (time.perf_counter() - t1))
            detect_only_ms.append(1e3 * (t1 - t0))
        if best is None or med(track_ms) < med(best[3]):
            best = (convert_ms, detect_only_ms, pose_only_ms, track_ms, detected)
    convert_ms, detect_only_ms, pose_only_ms, track_ms, detected = best

    total = [c + t for c, t in zip(convert_ms, track_ms, strict=True)]
    print(f"tracker frame time, 640x480 bgr8, {len(messages)} frames (yaw 0..70 deg), 1 OpenCV thread, "
          f"best of {args.passes} passes")
    print(f"  Image -> grey (bgr8)         median {med(convert_ms):6.2f} ms")
    print(f"  detectMarkers only           median {med(detect_only_ms):6.2f} ms")
    print(f"  process (detect + pose + yaw) median {med(track_ms):6.2f} ms   p95 "
          f"{np.percentile(track_ms, 95):6.2f} ms   goal <= 5 ms")
    print(f"  conversion + process          median {med(total):6.2f} ms = "
          f"{100 * med(total) / PERIOD_MS:4.1f} % of the {PERIOD_MS:.1f} ms camera period "
          f"(ratio {med(total) / PERIOD_MS:.3f})")
    print(f"  pose + yaw + yaw_std only     median {med(pose_only_ms):6.2f} ms")
    print(f"  detected {detected}/{len(messages)} frames")
    print(f"camera model render (sim_hand's cost)  median {med(render_ms):6.2f} ms = "
          f"{100 * med(render_ms) / PERIOD_MS:4.1f} % of the period; render / track ratio "
          f"{med(render_ms) / med(track_ms):.2f}")
    assert math.isfinite(med(track_ms))
    bundle_frame_time(args)
    if args.latency_seconds > 0:
        node_latency(args.latency_seconds, None, "single marker (default parameters)")
        node_latency(args.latency_seconds, LAYOUT_FILE, "example ring (marker_layout_file)")


LAYOUT_FILE = Path(__file__).resolve().parents[1] / "src" / "tic_tracker" / "config" / "bundle_cup.yaml"


def bundle_frame_time(args):
    """process() with three markers of a bundle decoded in every frame, and with the object file's ring
    (src/tic_objects/config/cup.yaml, as the node builds it) over the cup's task range plus 30 deg each side
    (best of the passes)."""
    from tic_hand_driver.camera_model import LayoutMarker
    from tic_tracker.marker_layout import MarkerLayout, MarkerSpec

    azimuths = (-30.0, 0.0, 30.0)
    layout = MarkerLayout("DICT_4X4_50", 0.035, tuple(MarkerSpec(10 + i, 0.015, math.radians(a))
                                                       for i, a in enumerate(azimuths)))
    camera = CameraModel(CameraParams(marker_azimuth_at_zero_yaw=0.0, markers=tuple(
        LayoutMarker(m.marker_id, m.side, m.azimuth) for m in layout.markers)))
    _layout_frame_time(args, layout, camera, np.radians(np.linspace(-8.0, 8.0, args.frames)),
                       "bundle, three markers 30 deg apart", "(yaw -8..+8 deg)", only=3)
    import yaml

    ring_file = Path(__file__).resolve().parents[1] / "src" / "tic_objects" / "config" / "cup.yaml"
    ring = MarkerLayout.load(ring_file)
    section = yaml.safe_load(ring_file.read_text())
    camera = CameraModel(CameraParams(marker_azimuth_at_zero_yaw=-math.radians(section["camera"]["azimuth_deg"]))
                         .with_layout(section["marker_layout"]))
    _layout_frame_time(args, ring, camera, np.radians(np.linspace(-30.0, 100.0, args.frames)),
                       "object file's ring (cup.yaml, 16 markers)", "(yaw -30..+100 deg)", only=None)


def _layout_frame_time(args, layout, camera, yaws, name: str, sweep: str, only: int | None):
    from tic_tracker.marker_pose import TrackerConfig

    rng = np.random.default_rng(1)
    greys = [cv2.cvtColor(camera.render(float(y), 0.0, rng), cv2.COLOR_BGR2GRAY) for y in yaws]
    best, used = None, []
    for _ in range(args.passes):
        tracker = MarkerTracker(TrackerConfig(layout=layout))
        tracker.set_intrinsics(accuracy.camera_intrinsics(camera))
        times, cpu, used = [], [], []
        for i, grey in enumerate(greys):
            t0, c0 = time.perf_counter(), time.thread_time()
            obs = tracker.process(grey, i / 30.0)
            times.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.thread_time() - c0))
            used.append(len(obs.marker_ids))
        if best is None or statistics.median(times) < statistics.median(best[0]):
            best = (times, cpu)
    keep = [only is None or n == only for n in used]
    wall = [t for t, k in zip(best[0], keep, strict=True) if k]
    cpu = [t for t, k in zip(best[1], keep, strict=True) if k]
    counts = {n: used.count(n) for n in sorted(set(used))}
    print(f"{name}, {len(greys)} frames {sweep}, best of {args.passes} passes; markers in the fit: {counts}")
    print(f"  process{'' if only is None else f' with {only} markers in the fit'}: {len(wall)} frames, "
          f"median {statistics.median(wall):6.2f} ms   p95 {np.percentile(wall, 95):6.2f} ms   goal <= 3 ms")
    # CPU time of this thread only: what the frame costs, without the time other processes took the core.
    print(f"  the same, thread CPU time: median {statistics.median(cpu):6.2f} ms   "
          f"p95 {np.percentile(cpu, 95):6.2f} ms")


def node_latency(seconds: float, layout_file, name: str):
    """Image stamp -> object/state arrival, tracker node in its own process, frames at 30 Hz."""
    import os
    import signal
    import subprocess
    import threading

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    from tic_bringup.cli import resolve_executable
    from tic_msgs.msg import ObjectState

    args = ["--ros-args", "-p", "camera_info_warn_period:=600.0"]
    camera = CameraModel(CameraParams())
    if layout_file is not None:
        import yaml

        args += ["-p", f"marker_layout_file:={layout_file}"]
        camera = CameraModel(CameraParams().with_layout(yaml.safe_load(Path(layout_file).read_text())["marker_layout"]))
    process = subprocess.Popen([str(resolve_executable("tic_tracker", "tracker")), *args],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_tracker_latency", context=context)
    lock = threading.Lock()
    latencies, detected = [], []

    def on_state(msg):
        now = time.time()
        with lock:
            latencies.append(1e3 * (now - (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)))
            detected.append(msg.detected)

    node.create_subscription(ObjectState, "object/state", on_state, QoSProfile(depth=50,
                             reliability=ReliabilityPolicy.RELIABLE))
    image_pub = node.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
    info_pub = node.create_publisher(CameraInfo, "camera/camera_info", qos_profile_sensor_data)
    info = camera.camera_info()
    info_msg = CameraInfo(width=info["width"], height=info["height"], distortion_model=info["distortion_model"],
                          d=info["d"], k=info["k"], r=info["r"], p=info["p"])
    rng = np.random.default_rng(2)
    yaws = np.radians(np.linspace(0.0, 60.0, 90))
    frames = [numpy_to_image_fields(camera.render(float(y), 0.0, rng), "bgr8") for y in yaws]
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        deadline = time.time() + 15.0
        while time.time() < deadline and image_pub.get_subscription_count() == 0:
            time.sleep(0.1)
        for _ in range(20):
            info_pub.publish(info_msg)
            time.sleep(0.05)
        with lock:
            latencies.clear()
            detected.clear()
        start = time.time()
        k = 0
        while time.time() - start < seconds:
            msg = Image(**frames[k % len(frames)])
            now = time.time()
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1.0) * 1e9)
            image_pub.publish(msg)
            if k % 30 == 0:
                info_pub.publish(info_msg)
            k += 1
            time.sleep(max(0.0, start + k / 30.0 - time.time()))
        time.sleep(0.5)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        process.send_signal(signal.SIGINT)
        try:
            process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
    with lock:
        lat = list(latencies)
        det = sum(detected)
    if not lat:
        print(f"node latency, {name}: no object/state received (is the workspace built?)")
        return
    print(f"node latency, {name}: {len(lat)} states of {k} frames sent at 30 Hz, {det} detected: "
          f"median {statistics.median(lat):6.2f} ms   p95 {np.percentile(lat, 95):6.2f} ms   goal median <= 10 ms")


if __name__ == "__main__":
    main()
