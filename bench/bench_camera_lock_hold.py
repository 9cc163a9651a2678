"""How long one simulated camera frame keeps a real-time thread of the same interpreter waiting.

Why sim_hand's camera is a process of its own (tic_hand_driver/camera_process.py): a SCHED_FIFO 50
thread (the physics tick's place) sleeps 1 ms at a time beside a thread at nice -20 that renders the
cup's camera frames, builds their Image messages and publishes them (sim_hand's renderer thread until
commit 5ae8326). The thread's wake-up lateness, per phase of the frame, is how long it waited for the
interpreter lock (and a core). Needs the priority (root or an rtprio limit); without it the figures
include ordinary scheduling delays and say so.

Usage (after source scripts/env.sh; about 5 s):
    python bench/bench_camera_lock_hold.py --frames 60
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args(argv)
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from tic_hand_driver.camera_model import CameraModel
    from tic_hand_driver.hand_model import params_from_object
    from tic_hand_driver.sim_camera import camera_params_for, camera_rng
    from tic_objects.objects import load_object

    sys.setswitchinterval(0.0005)                 # as the real-time sim_hand had it
    spec = load_object("cup")
    camera, rng = CameraModel(camera_params_for(spec, params_from_object(spec))), camera_rng(1)
    rclpy.init(domain_id=200 + os.getpid() % 30)
    node = rclpy.create_node("camera_lock_hold")
    pub = node.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
    phase, lateness, stop, granted = ["between frames"], {}, threading.Event(), []

    def ticker():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
            granted.append(True)
        except OSError:
            pass
        last = time.perf_counter()
        while not stop.is_set():
            time.sleep(0.001)
            now = time.perf_counter()
            lateness.setdefault(phase[0], []).append(now - last - 0.001)
            last = now

    thread = threading.Thread(target=ticker)
    thread.start()
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -20)
    except OSError:
        pass
    time.sleep(0.5)
    for i in range(args.frames):
        phase[0] = "render"
        frame = camera.render(0.1 * i, 0.0, rng)
        phase[0] = "message (tobytes, data)"
        image = Image()
        image.height, image.width, image.encoding = frame.shape[0], frame.shape[1], "bgr8"
        image.step = frame.shape[1] * 3
        image.data = frame.tobytes()
        phase[0] = "publish"
        pub.publish(image)
        phase[0] = "between frames"
        time.sleep(0.02)
    stop.set()
    thread.join()
    node.destroy_node()
    rclpy.shutdown()
    priority = "granted" if granted else "REFUSED (normal priority)"
    print(f"{args.frames} frames; the 1 kHz thread at SCHED_FIFO 50: {priority}; "
          f"load average {os.getloadavg()[0]:.1f}")
    for name, values in lateness.items():
        v = np.array(values) * 1e3
        print(f"  {name:24s} {v.size:5d} wake-ups, late p50 {np.percentile(v, 50):.2f} p99 {np.percentile(v, 99):.2f} "
              f"max {v.max():.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
