"""Whole-graph tier: sim_hand and tracker as separate processes; the tracker's yaw follows the
simulator's true yaw while the thumb rolls the object, and both exit cleanly on SIGINT."""

import bisect
import math
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

pytestmark = pytest.mark.graph
rclpy = pytest.importorskip("rclpy")


def _start(package, executable, *ros_args):
    from tic_bringup.cli import resolve_executable

    path = resolve_executable(package, executable)
    return subprocess.Popen([str(path), "--ros-args", *ros_args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ))


def _stop(process):
    process.send_signal(signal.SIGINT)
    try:
        _, err = process.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        process.kill()
        _, err = process.communicate(timeout=5)
        pytest.fail(f"{process.args[0]} did not stop on SIGINT: {err}")
    return process.returncode, err


def test_tracker_follows_the_simulated_yaw(ros_context, wait):
    from rclpy.qos import qos_profile_sensor_data

    from tic_hand_driver.hand_model import PRESETS, HandModel
    from tic_msgs.msg import HandCommand, ObjectState, SimTruth

    sim = _start("tic_hand_driver", "sim_hand", "-p", "object:=cup", "-p", "randomise:=false", "-p", "seed:=0")
    from tic_objects.objects import object_file

    # sim_hand renders the object file's markers: the tracker is told the same file.
    tracker = _start("tic_tracker", "tracker", "-p", f"cylinder_radius:={PRESETS['cup'].radius_m}",
                     "-p", f"marker_layout_file:={object_file('cup')}")
    try:
        node = ros_context.add(rclpy.create_node("tracker_graph_probe", context=ros_context.context))
        lock = threading.Lock()
        truth, states = [], []

        def on_truth(msg):
            with lock:
                truth.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, msg.yaw))

        def on_state(msg):
            with lock:
                states.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, msg))

        node.create_subscription(SimTruth, "sim/truth", on_truth, qos_profile_sensor_data)
        node.create_subscription(ObjectState, "object/state", on_state, qos_profile_sensor_data)
        command_pub = node.create_publisher(HandCommand, "hand/command", 10)
        # Process start-up (wheel re-exec, DDS discovery) takes a few seconds on a loaded machine.
        assert wait(lambda: any(s.detected for _, s in states), 45.0), "no detection from the tracker"

        grasp = HandModel(PRESETS["cup"]).grasp_stroke
        # First a firmer grip (all fingers 0.2 past the grasp: a plain grasp lets the cup slip away),
        # then the thumb 0.08 further than the fingers: the object rolls (hand_model eq. R1) by ~27 deg.
        for thumb_extra, duration in ((0.0, 1.5), (0.08, 3.0)):
            command = HandCommand()
            command.stroke = [float(grasp[0] + 0.2 + thumb_extra), float(grasp[1] + 0.2), float(grasp[2] + 0.2)]
            t_end = time.monotonic() + duration
            while time.monotonic() < t_end:
                command_pub.publish(command)
                time.sleep(0.1)
        # Hold the rolled pose until the sample is big enough: at load 25 on the 2 cores the image path
        # has delivered 2 frames/s, so a fixed 4.5 s window gave 10 detections (a sample size, not a rate).
        t_end = time.monotonic() + 20.0
        while time.monotonic() < t_end:
            with lock:
                if sum(s.detected for _, s in states) > 20:
                    break
            command_pub.publish(command)
            time.sleep(0.1)
        with lock:
            truth_sorted = sorted(truth)
            detections = [(t, s) for t, s in states if s.detected]
        # At least 20 detections over the 4.5 s: on an idle 2-core VM the image path between the two
        # processes has been seen to deliver 7-30 frames/s (the statistics below need a sample, not a rate).
        assert len(detections) > 20
        times = [t for t, _ in truth_sorted]
        errors, true_yaws = [], []
        for stamp, state in detections:
            i = bisect.bisect_left(times, stamp)
            if 0 < i < len(times):
                true_yaw = truth_sorted[i - 1][1]   # the camera renders the last truth before its stamp
                true_yaws.append(true_yaw)
                errors.append(state.yaw - true_yaw)
        assert max(true_yaws) - min(true_yaws) > math.radians(15), "the object did not turn"
        errors = np.degrees(np.abs(errors))
        print(f"live graph: {len(errors)} detections, true yaw {math.degrees(min(true_yaws)):.1f}.."
              f"{math.degrees(max(true_yaws)):.1f} deg, |error| median {np.median(errors):.2f} deg, "
              f"95th pct {np.percentile(errors, 95):.2f} deg")
        # On rendered frames the 95th percentile is ~2.5 deg (docs/tracker.md); the live graph adds the
        # timing skew between a frame and the truth sample it is matched with.
        assert np.median(errors) < 2.0
        assert np.percentile(errors, 95) < 6.0
    finally:
        tracker_rc, tracker_err = _stop(tracker)
        sim_rc, sim_err = _stop(sim)
    assert tracker_rc == 0 and "Traceback" not in tracker_err, tracker_err
    assert sim_rc == 0 and "Traceback" not in sim_err, sim_err
