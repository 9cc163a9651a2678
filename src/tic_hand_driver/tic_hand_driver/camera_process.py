"""sim_hand's camera in a process of its own: it renders and publishes camera/image_raw and
camera/camera_info, so no frame ever holds the physics tick's interpreter lock.

Why a process (measured, docs/reactive.md "The sim path's camera"): rendered in a thread of
sim_hand, a frame's render, its Image message and its publish each held the interpreter lock for
milliseconds at a time (a 1 kHz SCHED_FIFO probe thread beside them was held up 3.9 ms at p99 and
11 ms at most by the render, 4.3 ms by a 0.9 MB publish), and every tick and every hand/command the
tick waits for needs that lock: with eight busy processes the tactile -> hand/command p99 was 7-15 ms.
A render in a child that handed the bytes back to sim_hand to publish (tried, commit 75f99da) keeps
the publish, the largest single hold, in the tick's interpreter; here the child publishes itself.

The hand-over is one-way and tiny: each physics tick writes its state's (yaw, height, stamp) as a
32-byte record into a pipe (``CameraFeed.post``: a few microseconds, no lock shared with the child).
Before each frame the child drains the pipe and renders the newest record, which is the state the
thread version read at the same moment, and stamps the frame with that state's tick time (the
exposure): the images' stamps and age are those of the thread version (docs/simulator.md). The
pacing is the thread version's too: camera_rate_hz, a frame it is late for is dropped, not caught up.

The child is a node named ``<sim_hand's name>_camera`` in sim_hand's namespace, on sim_hand's domain,
publishing to the topic names sim_hand resolved (its remappings hold). It ends when sim_hand closes
the pipe (destroy_node) or dies (end of file on the pipe; and PR_SET_PDEATHSIG on Linux), and on
SIGINT/SIGTERM (Ctrl-C reaches the whole process group) without a traceback.

Priority: the child starts at normal priority (it is started from a SCHED_FIFO thread, whose policy
it would inherit: the first statement puts it back). When sim_hand's real-time priority was granted
it runs at nice -20 (realtime.FAVOURED_NICE), as the renderer thread did, so its frame
rate under load stays what it was; the fair scheduler still gives every other process its share.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from tic_common.realtime import FAVOURED_NICE

# one record per physics tick: yaw [rad], height [m], stamp [ns since the epoch; -1: none, the child
# stamps with its own clock], a spare int (0). 32 bytes < PIPE_BUF: each write is atomic.
RECORD = struct.Struct("<ddqq")
NO_STAMP = -1
# (os.sched_setscheduler before anything else: the interpreter starts with the policy of the thread
# that started it, SCHED_FIFO in a real-time sim_hand; then the nice value, argv[3], for the whole
# start-up: at nice 0 with the cores saturated its imports took more than 10 s; every thread started
# later inherits both)
_BOOTSTRAP = ("import os, sys\n"
              "if hasattr(os, 'sched_setscheduler'):\n"
              "    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
              "if sys.argv[3] != '0':\n"
              "    try:\n"
              "        os.setpriority(os.PRIO_PROCESS, 0, int(sys.argv[3]))\n"
              "    except OSError:\n"
              "        pass\n"
              "import json\n"
              "sys.path[:0] = json.loads(sys.argv[1])\n"
              "from tic_hand_driver.camera_process import child_main\n"
              "sys.exit(child_main())\n")


@dataclass(frozen=True)
class CameraSettings:
    """What the child needs, pickled to its stdin (CameraParams pickled apart: its module imports
    numpy and OpenCV, which the child loads only after leaving the real-time policy)."""

    camera_params: bytes          # pickle of camera_model.CameraParams
    seed: int                     # the trial seed: the noise stream sim_camera.camera_rng(seed)
    rate_hz: float
    node_name: str
    namespace: str
    image_topic: str              # fully resolved by sim_hand (its remappings applied)
    info_topic: str
    domain_id: int
    favoured: bool                # nice -20 (sim_hand's real-time priority was granted)


class CameraFeed:
    """sim_hand's side: starts the child, hands it each tick's state, stops it."""

    def __init__(self, settings: CameraSettings, on_exit=None):
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        self._closing = False
        self._dropped = 0
        # the parent's sys.path, so the child imports what sim_hand imported (an installed or a
        # source tree alike); stdin carries the settings
        self._process = subprocess.Popen(
            [sys.executable, "-c", _BOOTSTRAP, json.dumps(sys.path), str(self._read_fd),
             str(FAVOURED_NICE if settings.favoured else 0)],
            stdin=subprocess.PIPE, pass_fds=(self._read_fd,), close_fds=True)
        os.close(self._read_fd)
        try:
            self._process.stdin.write(pickle.dumps(settings))
            self._process.stdin.close()
        except OSError:
            pass                                    # the child died at once: the watcher reports it
        self._on_exit = on_exit
        self._watcher = threading.Thread(target=self._watch, name="sim_camera_watch", daemon=True)
        self._watcher.start()

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def dropped(self) -> int:
        """Records not written because the pipe was full (the child stalled for seconds)."""
        return self._dropped

    def post(self, yaw: float, height: float, stamp_ns: int | None) -> None:
        """The state a frame taken now would show (called by every physics tick; never blocks)."""
        if self._closing:
            return
        try:
            os.write(self._write_fd, RECORD.pack(float(yaw), float(height),
                                                 NO_STAMP if stamp_ns is None else int(stamp_ns), 0))
        except BlockingIOError:
            self._dropped += 1                      # the child is stuck: it reads the newest anyway
        except OSError:
            pass                                    # the child is gone (the watcher reported it)

    def _watch(self) -> None:
        code = self._process.wait()                 # waitpid: without the interpreter lock
        if not self._closing and self._on_exit is not None:
            self._on_exit(code)

    def close(self, timeout: float = 3.0) -> None:
        """End of file for the child, which then ends; terminated if it has not within timeout."""
        if self._closing:
            return
        self._closing = True
        try:
            os.close(self._write_fd)
        except OSError:
            pass
        try:
            self._process.wait(timeout)
        except subprocess.TimeoutExpired:
            self._process.terminate()
            try:
                self._process.wait(timeout)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()


def newest_record(fd: int, last: tuple) -> tuple[tuple, bool]:
    """Drain the pipe (non-blocking) and return (the newest whole record or ``last``, end of file)."""
    data = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            break
        if not chunk:
            return _last_whole(data, last), True
        data += chunk
    return _last_whole(data, last), False


def _last_whole(data: bytes, last: tuple) -> tuple:
    whole = len(data) - len(data) % RECORD.size     # writes are atomic, so no partial record; checked
    if whole == 0:
        return last
    return RECORD.unpack_from(data, whole - RECORD.size)[:3]


def camera_info_msg(info: dict):
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    msg.header.frame_id = info["frame_id"]
    msg.width, msg.height = int(info["width"]), int(info["height"])
    msg.distortion_model = info["distortion_model"]
    msg.d = [float(v) for v in info["d"]]
    msg.k = [float(v) for v in info["k"]]
    msg.r = [float(v) for v in info["r"]]
    msg.p = [float(v) for v in info["p"]]
    return msg


def _die_with_parent() -> None:
    """SIGTERM when the parent ends (Linux prctl PR_SET_PDEATHSIG); elsewhere the pipe's EOF does it."""
    try:
        import ctypes
        import ctypes.util
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)               # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def publish_frame(camera, rng, record: tuple, node, image_pub, info_pub, info) -> None:
    """Render the record's state and publish it, stamped with the record's tick time (the exposure),
    not the end of the render; without a stamp (before the first tick, after a reset) the clock's now."""
    from sensor_msgs.msg import Image

    yaw, height, stamp_ns = record
    frame = camera.render(yaw, height, rng)
    image = Image()
    if stamp_ns == NO_STAMP:
        image.header.stamp = node.get_clock().now().to_msg()
    else:
        image.header.stamp.sec, image.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    image.header.frame_id = info.header.frame_id
    image.height, image.width = frame.shape[0], frame.shape[1]
    image.encoding = "bgr8"
    image.is_bigendian = 0
    image.step = frame.shape[1] * 3
    image.data = frame.tobytes()
    info.header.stamp = image.header.stamp
    image_pub.publish(image)
    info_pub.publish(info)


def child_main() -> int:
    """The camera process (started by CameraFeed): argv[2] is the pipe's read end, argv[3] its nice
    value (set by the bootstrap), stdin the settings."""
    fd = int(sys.argv[2])
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    _die_with_parent()
    settings: CameraSettings = pickle.loads(sys.stdin.buffer.read())
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    from tic_hand_driver.camera_model import CameraModel
    from tic_hand_driver.sim_camera import camera_rng

    camera = CameraModel(pickle.loads(settings.camera_params))
    rng = camera_rng(settings.seed)
    context = rclpy.Context()
    rclpy.init(args=[], context=context, domain_id=settings.domain_id)
    node = rclpy.create_node(settings.node_name, namespace=settings.namespace, context=context,
                             use_global_arguments=False, start_parameter_services=False)
    try:
        image_pub = node.create_publisher(Image, settings.image_topic, qos_profile_sensor_data)
        info_pub = node.create_publisher(CameraInfo, settings.info_topic, qos_profile_sensor_data)
        info = camera_info_msg(camera.camera_info())
        os.set_blocking(fd, False)
        record = (0.0, 0.0, NO_STAMP)
        period = 1.0 / settings.rate_hz
        due = time.monotonic() + period
        while not stop.wait(max(0.0, due - time.monotonic())):
            due += period
            if due < time.monotonic():                       # fell behind: next frame one period from now
                due = time.monotonic() + period
            record, ended = newest_record(fd, record)
            if ended:                                        # sim_hand closed the pipe or is gone
                break
            try:
                publish_frame(camera, rng, record, node, image_pub, info_pub, info)
            except Exception as error:  # noqa: BLE001 - a bad frame: reported, the loop goes on
                if stop.is_set():
                    break
                node.get_logger().error(f"camera frame failed: {type(error).__name__}: {error}",
                                        throttle_duration_sec=5.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0
