"""Recording throughput, CPU and drops at the graph's rates (standalone; `make bench ARGS=recording`).

The `recorder` executable runs as its own process (as in use); this script publishes the graph's
topics at their rates for WINDOW seconds per configuration, starts and stops the recording through
the recorder's services, and reports, side by side in one run:

* published vs received (written + decimated) per topic: drops = published - received;
* written bytes, MB/s, file size;
* the recorder process's CPU time over the window (utime + stime from /proc) as % of one core.

Each configuration runs twice, with Fast DDS's built-in transports and with the large-data
profile src/tic_bringup/config/fastdds_large_data.xml (both processes use it).

Rates: tactile, hand/command, reactive/state 200 Hz; hand/state, sim/truth 100 Hz; object/state,
object/pose, camera/camera_info 30 Hz; camera/image_raw 30 Hz 640x480 bgr8 rendered by the
simulated camera (CameraModel). Usage: python bench/bench_recording.py [--window 10] [--repeat 1]
[--busy 2] (--busy N: N unrelated busy processes saturate the cores during the bench).

Also reported: drops the recorder did not count (must be 0), the stop call's duration (it drains
what was published before it), the recorder's peak memory and its writer queue's peak.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from tic_bringup.cli import resolve_executable  # noqa: E402
from tic_msgs.msg import HandCommand, HandState, ObjectState, ReactiveState, SimTruth, Tactile  # noqa: E402
from tic_msgs.srv import StartRecording, StopRecording  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.mcap_check import check_mcap  # noqa: E402
from tic_recording.mcap_writer import END_METADATA_NAME  # noqa: E402

CONFIGS = {  # name -> recorder parameters
    "default (zstd, 5 MB budget, 1 image/s)": [],
    "all images, zstd": ["-p", "max_bytes:=0", "-p", "image_period:=0.0"],
    "all images, lz4": ["-p", "max_bytes:=0", "-p", "image_period:=0.0", "-p", "compression:=lz4"],
    "all images, none": ["-p", "max_bytes:=0", "-p", "image_period:=0.0", "-p", "compression:=none"],
}


def peak_rss_mb(pid: int) -> float:
    """The process's peak resident memory (VmHWM) [MB]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


class Graph(Node):
    """Publishes the graph's topics at their rates from one thread per rate group."""

    def __init__(self, frames, info, depth=10):
        super().__init__("bench_graph")
        reliable = depth  # docs/CONVENTIONS.md: reliable, keep last 10
        self.frames, self.info = frames, info
        self.pubs = {
            "tactile": (self.create_publisher(Tactile, "tactile", reliable), Tactile),
            "hand/command": (self.create_publisher(HandCommand, "hand/command", reliable), HandCommand),
            "reactive/state": (self.create_publisher(ReactiveState, "reactive/state", reliable), ReactiveState),
            "hand/state": (self.create_publisher(HandState, "hand/state", reliable), HandState),
            "sim/truth": (self.create_publisher(SimTruth, "sim/truth", reliable), SimTruth),
            "object/state": (self.create_publisher(ObjectState, "object/state", reliable), ObjectState),
            "object/pose": (self.create_publisher(PoseStamped, "object/pose", reliable), PoseStamped),
            "camera/camera_info": (self.create_publisher(CameraInfo, "camera/camera_info", qos_profile_sensor_data),
                                   CameraInfo),
            "camera/image_raw": (self.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data), Image),
        }
        self.groups = {200.0: ["tactile", "hand/command", "reactive/state"], 100.0: ["hand/state", "sim/truth"],
                       30.0: ["object/state", "object/pose", "camera/camera_info", "camera/image_raw"]}
        self.counts = dict.fromkeys(self.pubs, 0)
        self.published_ns = {topic: [] for topic in self.pubs}
        self.late = dict.fromkeys(self.groups, 0)

    def message(self, topic, k):
        _, cls = self.pubs[topic]
        if topic == "camera/image_raw":
            return self.frames[k % len(self.frames)]
        if topic == "camera/camera_info":
            return self.info
        msg = cls()
        msg.header.stamp = self.get_clock().now().to_msg()
        if topic == "tactile":
            msg.force = [1.0 + 0.001 * k, 2.0, 3.0]
        return msg

    def run_group(self, rate, seconds, stop):
        period = 1.0 / rate
        start = time.monotonic()
        k = 0
        while not stop.is_set() and time.monotonic() - start < seconds:
            for topic in self.groups[rate]:
                self.pubs[topic][0].publish(self.message(topic, k))
                self.counts[topic] += 1
                self.published_ns[topic].append(time.time_ns())  # after publish(): source stamp <= this
            k += 1
            delay = start + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                self.late[rate] += 1

    def all_matched(self):
        return all(p.get_subscription_count() > 0 for p, _ in self.pubs.values())


def call(node, client, request, timeout=20.0):
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    if not future.done():
        raise RuntimeError(f"service {client.srv_name} did not answer in {timeout} s")
    return future.result()


def run_config(name, extra, graph, window, out_dir):
    recorder = subprocess.Popen(
        [str(resolve_executable("tic_recording", "recorder")), "--ros-args", "-p", f"out_dir:={out_dir}", *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        start_client = graph.create_client(StartRecording, "recorder/start")
        stop_client = graph.create_client(StopRecording, "recorder/stop")
        if not start_client.wait_for_service(timeout_sec=30.0):
            raise RuntimeError(f"recorder did not come up: {recorder.stderr.read() if recorder.poll() else ''}")
        deadline = time.monotonic() + 20
        while not graph.all_matched() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # discovery settles both ways before counting
        # Warm-up: the fresh recorder sees each publisher's sequence numbers before the start, as
        # the executor's recorder does (it subscribes at construction), so a loss at the very
        # start is measurable too.
        warm = threading.Event()
        warmers = [threading.Thread(target=graph.run_group, args=(rate, 0.5, warm)) for rate in graph.groups]
        for thread in warmers:
            thread.start()
        for thread in warmers:
            thread.join()
        time.sleep(0.5)
        tag = name.split(" ")[0].replace(",", "")
        reply = call(graph, start_client, StartRecording.Request(experiment=f"bench-{tag}-{len(os.listdir(out_dir))}",
                                                                 trial=0, rollout=0))
        if not reply.success:
            raise RuntimeError(reply.message)
        graph.counts = dict.fromkeys(graph.pubs, 0)
        graph.published_ns = {topic: [] for topic in graph.pubs}
        graph.late = dict.fromkeys(graph.groups, 0)
        cpu0, wall0 = cpu_seconds(recorder.pid), time.monotonic()
        stop = threading.Event()
        # The graph keeps publishing through the stop, as in a rollout: the recorder's stop takes
        # everything published before it (and proves it by the next message of each topic).
        threads = [threading.Thread(target=graph.run_group, args=(rate, window + 60.0, stop)) for rate in graph.groups]
        for thread in threads:
            thread.start()
        time.sleep(window)
        cpu1, wall1 = cpu_seconds(recorder.pid), time.monotonic()
        stop_started = time.monotonic()
        try:
            reply = call(graph, stop_client, StopRecording.Request())
        finally:
            stop.set()
            for thread in threads:
                thread.join()
        stop_seconds = time.monotonic() - stop_started
        if not reply.success:
            raise RuntimeError(reply.message)
        written = {t.lstrip("/"): int(c) for t, c in zip(reply.topics, reply.message_counts, strict=True)}
        decimated = {t.lstrip("/"): int(c) for t, c in zip(reply.topics, reply.decimated_counts, strict=True)}
        path = Path(reply.path)
        bag = read_bag(path)
        assert bag.complete, bag.problem
        end = bag.metadata[END_METADATA_NAME]
        file_problems = check_mcap(path)
        # Published before the recorder's stop time (surely: publish() had returned by then).
        published_before_stop = {t: sum(1 for ns in times if ns < end["stop_time_ns"])
                                 for t, times in graph.published_ns.items()}
        # Which tactile samples are missing (k from force[0] = 1 + 0.001 k): tells discovery
        # losses (a block at the start) from overload losses (scattered).
        k = np.rint((bag["tactile"].array("force")[:, 0] - 1.0) / 0.001).astype(int) if len(bag["tactile"]) else []
        missing = sorted(set(range(published_before_stop["tactile"])) - set(int(v) for v in k))
        graph.destroy_client(start_client)
        graph.destroy_client(stop_client)
        return {
            "published": published_before_stop, "written": written, "decimated": decimated,
            "size": path.stat().st_size, "cpu": (cpu1 - cpu0) / (wall1 - wall0), "wall": wall1 - wall0,
            "late": dict(graph.late), "missing_tactile": missing,
            "lost": {t.lstrip("/"): n for t, n in end["lost_before_recorder_counts"].items()},
            "dropped": {t.lstrip("/"): n for t, n in end["dropped_counts"].items()},
            "unaccounted": end["unaccounted"], "stop_seconds": stop_seconds,
            "peak_rss_mb": peak_rss_mb(recorder.pid), "peak_queued_mb": end["peak_queued_bytes"] / 1e6,
            "checker_problems": len(file_problems), "tail_unverified": end["tail_unverified"],
            "sequence_check": {t.lstrip("/"): v for t, v in end["sequence_check"].items() if v != "ok"},
        }
    finally:
        recorder.send_signal(2)
        try:
            recorder.wait(timeout=10)
        except subprocess.TimeoutExpired:
            recorder.kill()


def measure(args) -> dict:
    """Child process: run the configurations with this process's DDS transport settings."""
    from tic_hand_driver.camera_model import CameraModel, CameraParams

    camera = CameraModel(CameraParams())
    rng = np.random.default_rng(0)
    frames = []
    for yaw in np.linspace(0.0, 1.2, 8):
        pixels = camera.render(float(yaw), 0.0, rng)
        image = Image(height=pixels.shape[0], width=pixels.shape[1], encoding="bgr8", step=pixels.shape[1] * 3)
        image.data = pixels.tobytes()
        frames.append(image)
    info_dict = camera.camera_info()
    info = CameraInfo(width=info_dict["width"], height=info_dict["height"],
                      distortion_model=info_dict["distortion_model"])
    info.d, info.k, info.r, info.p = (list(map(float, info_dict[k])) for k in ("d", "k", "r", "p"))

    rclpy.init()
    graph = Graph(frames, info, depth=args.publisher_depth)
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(graph)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    results = {}
    try:
        with tempfile.TemporaryDirectory(prefix="bench_recording_") as out_dir:
            for name, extra in CONFIGS.items():
                if args.only not in name:
                    continue
                results[name] = [run_config(name, extra, graph, args.window, out_dir) for _ in range(args.repeat)]
    finally:
        executor.shutdown(timeout_sec=2.0)
        graph.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return results


def drops_of(run) -> int:
    """Messages published before the stop but neither written nor decimated (lost in transport or dropped)."""
    return sum(max(0, run["published"][t] - run["written"].get(t, 0) - run["decimated"].get(t, 0))
               for t in run["published"])


def silent_of(run) -> int:
    """Messages surely published before the stop that the recorder neither wrote, decimated nor counted
    as lost or dropped: must be 0. (A message published within microseconds of the stop may be in
    the file without being counted as published before it: hence the floor at 0 per topic.)"""
    return sum(max(0, run["published"][t] - run["written"].get(t, 0) - run["decimated"].get(t, 0)
                   - run["lost"].get(t, 0) - run["dropped"].get(t, 0)) for t in run["published"])


def report(all_results, args) -> None:
    print(f"\nrecording bench: window {args.window:g} s, {args.repeat} run(s) each (medians), reliable publisher "
          f"depth {args.publisher_depth}, recorder as its own process, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores, {args.busy} unrelated busy process(es)")
    print("drops = published - written - decimated; silent = drops the recorder did not count as lost or "
          "dropped (worst run); stop s = stop service call; RSS = recorder's peak resident memory; queue = "
          "most message bytes waiting for the writer thread; check = mcap_check problems")
    print(f"{'transport':12s} {'configuration':40s} {'MB':>7s} {'MB/s':>6s} {'CPU %':>6s} {'drops':>6s} "
          f"{'silent':>6s} {'stop s':>6s} {'RSS MB':>7s} {'queue MB':>8s} {'check':>5s} {'images kept/published':>22s}")
    base_cpu = None
    for transport, results in all_results.items():
        for name, runs in results.items():
            size = statistics.median(r["size"] for r in runs) / 1e6
            rate = statistics.median(r["size"] / r["wall"] for r in runs) / 1e6
            cpu = statistics.median(r["cpu"] for r in runs) * 100
            base_cpu = base_cpu or cpu
            drops = statistics.median(drops_of(r) for r in runs)
            silent = max(silent_of(r) for r in runs)  # the worst run: any silent loss shows
            stop_s = statistics.median(r["stop_seconds"] for r in runs)
            rss = statistics.median(r["peak_rss_mb"] for r in runs)
            queued = max(r["peak_queued_mb"] for r in runs)
            problems = max(r["checker_problems"] for r in runs)
            kept = statistics.median(r["written"]["camera/image_raw"] for r in runs)
            published = statistics.median(r["published"]["camera/image_raw"] for r in runs)
            print(f"{transport:12s} {name:40s} {size:7.2f} {rate:6.2f} {cpu:6.1f} {drops:6.0f} {silent:6.0f} "
                  f"{stop_s:6.2f} {rss:7.0f} {queued:8.1f} {problems:5d} "
                  f"{kept:10.0f}/{published:<5.0f} cpu x{cpu / base_cpu:4.2f}")
    print("\nper topic, first run: published/written/decimated (drops = published - written - decimated)")
    for transport, results in all_results.items():
        for name, runs in results.items():
            r = runs[0]
            lossy = [f"{t} {r['published'][t]}/{r['written'].get(t, 0)}/{r['decimated'].get(t, 0)}"
                     for t in r["published"]
                     if r["published"][t] != r["written"].get(t, 0) + r["decimated"].get(t, 0)]
            print(f"  {transport} / {name}: " + (", ".join(lossy) if lossy else "every message received"))
            counted = {t: (r["lost"].get(t, 0), r["dropped"].get(t, 0)) for t in r["published"]
                       if r["lost"].get(t, 0) or r["dropped"].get(t, 0)}
            if counted:
                print(f"    counted by the recorder (lost, dropped): {counted}")
            silent = {t: n for t in r["published"] if (n := r["published"][t] - r["written"].get(t, 0)
                      - r["decimated"].get(t, 0) - r["lost"].get(t, 0) - r["dropped"].get(t, 0)) > 0}
            if silent:
                print(f"    NOT counted: {silent}; sequence check: {r['sequence_check']}; "
                      f"tail unverified: {r['tail_unverified']}")
            if r["missing_tactile"]:
                m = r["missing_tactile"]
                print(f"    missing tactile samples: {len(m)}, first {m[:10]}")
            if any(r["late"].values()):
                print(f"    (the publisher itself fell behind its schedule in {r['late']} periods per rate group)")
    first = next(iter(all_results.values()))
    default = first[next(iter(first))][0]
    per_second = default["size"] / default["wall"]
    print(f"\ndefault recording: {default['size'] / 1e6:.2f} MB in {default['wall']:.1f} s, "
          f"i.e. {per_second / 1e6:.3f} "
          f"MB/s; a rollout of 4 s + 10 s hold (~15 s) takes about {min(per_second * 15, 5e6) / 1e6:.2f} MB "
          f"(the budget caps it at 5 MB)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--window", type=float, default=10.0, help="[s] publishing window per configuration")
    parser.add_argument("--repeat", type=int, default=1, help="runs per configuration (medians are printed)")
    parser.add_argument("--publisher-depth", type=int, default=10,
                        help="history depth of the reliable publishers (the graph uses 10)")
    parser.add_argument("--only", default="", help="run only configurations whose name contains this")
    parser.add_argument("--busy", type=int, default=0,
                        help="unrelated busy processes (python 'while True: pass') running during the bench")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print("RESULT " + json.dumps(measure(args)), flush=True)
        return 0
    # One child process per DDS transport setting (the profile must be set before rclpy starts).
    profile = Path(__file__).resolve().parents[1] / "src" / "tic_bringup" / "config" / "fastdds_large_data.xml"
    transports = {"builtin": {}, "large-data": {"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}}
    all_results = {}
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        return run_children(args, transports, all_results)
    finally:
        for process in busy:
            process.kill()
            process.wait(5)


def run_children(args, transports, all_results) -> int:
    for transport, env in transports.items():
        child_env = {k: v for k, v in os.environ.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"} | env
        command = [sys.executable, __file__, "--child", "--window", str(args.window), "--repeat", str(args.repeat),
                   "--publisher-depth", str(args.publisher_depth), "--only", args.only]
        done = subprocess.run(command, env=child_env, capture_output=True, text=True, timeout=600)
        lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
        if done.returncode != 0 or not lines:
            print(f"{transport}: bench child failed ({done.returncode}):\n{done.stderr[-2000:]}")
            return 1
        all_results[transport] = json.loads(lines[-1][len("RESULT "):])
        print(f"  measured transport {transport}", flush=True)
    report(all_results, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
