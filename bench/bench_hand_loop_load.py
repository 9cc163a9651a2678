"""The hand loop under load: tactile -> reflex -> hand command with busy processes on the cores,
with and without real-time priority, side by side in one run (issue 23).

Two paths, each as the graph runs them (every node its own process, DDS between them):

* driver: hand_driver on the emulated Artichoke firmware and FSR board (pty emulators, in this
  process) and reactive_node; the FSR board sends at 200 Hz.
* sim: sim_hand (camera on, 30 Hz, as in the experiment) and reactive_node; 100 Hz ticks.

Loads: idle, 2 and 8 busy processes at normal priority; half of them pure-Python loops, half
numpy Cholesky solves of 300 x 300 matrices (what the learner's GP optimisation does between
rollouts), so "8 busy" also means "the learner optimising". Each load runs twice in a row, with the
nodes at ``realtime_priority`` 50 (SCHED_FIFO, every thread) and at 0 (normal priority), the order
alternating, so both see the same machine.

Measured per run, from a probe in this process that subscribes to what the recorder records:
* stamp -> hand/command: when the command for a tactile sample (it carries the sample's stamp)
  arrives at the probe, minus the stamp (the sample time: board clock mapped, or the sim's tick).
  The law ran before the command was published, so this bounds the sample's age at the law.
* stale share: reactive/state messages for a sample with STATUS_STALE_TACTILE (older than the
  default tactile_timeout 50 ms when the law saw it), over all per-sample states; watchdog
  states (no sample for 50 ms) are counted apart.
* missed cycles: samples whose command never arrived or arrived later than one sample period.
This process (emulators and probe) runs at SCHED_FIFO 60 when it may: a real FSR board does not
slow down when the host is loaded, and the probe's own delay should not be measured.
* stamp -> tactile: the same for the tactile message itself, one hop from the hand's process.
* images (sim path): rate and age (receipt minus the exposure stamp) of camera/image_raw at a meter
  process at the probe's priority (what the camera delivers).
A third variant per load, "inproc", runs the reflex inside the hand's process (``reflex_in_process``:
read -> law -> write in one loop, no reactive_node) at the same priority. There the command is
applied before it is published, so its stamp -> hand/command at the probe (one hop) is an upper
bound of the loop's latency; the stale share is the law's own view, as for the other variants.

Usage (after source scripts/env.sh; ~4 min with the defaults):
    python bench/bench_hand_loop_load.py
    python bench/bench_hand_loop_load.py --paths sim --loads 0,8 --duration 8
    python bench/bench_hand_loop_load.py --paths sim --sim-node /tmp/sim_node_old.py   # another version
"""

from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tic_common.realtime import process_policies, request_realtime, reset_priority_in_child

BOUNDS_HOLD = [0.5, 0.55, 0.6]        # the driver's fixed-rig grasp (grasp_stroke)
PROBE_PRIORITY = 60                    # above the nodes' 50: the "hardware" and the meter
TACTILE_TIMEOUT_S = 0.05               # reactive_node's default
SIM_CAMERA_HZ = 30.0                   # sim_hand's default (--sim-camera-hz)

_BUSY = {
    "python": "while True:\n    pass\n",
    "numpy": ("import numpy as np\nrng = np.random.default_rng(0)\na = rng.standard_normal((300, 300))\n"
              "k = a @ a.T + 300 * np.eye(300)\nwhile True:\n    np.linalg.solve(np.linalg.cholesky(k), a)\n"),
}


def start_busy(n: int) -> list[subprocess.Popen]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    kinds = ["python", "numpy"] * n
    # (every child of this real-time process is started at normal priority: it would inherit ours)
    return [subprocess.Popen([sys.executable, "-c", _BUSY[kinds[i]]], env=env, preexec_fn=reset_priority_in_child)
            for i in range(n)]


def stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@dataclass
class Record:
    lock: threading.Lock = field(default_factory=threading.Lock)
    tactile: list = field(default_factory=list)      # stamps [ns]
    tactile_age: list = field(default_factory=list)  # receipt - stamp [s]: one hop from the hand's process
    commands: dict = field(default_factory=dict)     # stamp_ns -> receipt - stamp [s]
    states: list = field(default_factory=list)       # (status, per_sample, loop active)
    measuring: bool = False


class Probe:
    """A node in this process with its own context and executor thread."""

    def __init__(self, domain: int, publish_policy: bool = True):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from tic_msgs.msg import HandCommand, PolicyCommand, ReactiveState, Tactile
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("load_probe", context=self.context)
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
        self.rec = Record()
        clock = self.node.get_clock()

        def now_s():
            return clock.now().nanoseconds * 1e-9

        def stamp_of(msg):
            return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

        def on_tactile(msg):
            t = now_s()
            if self.rec.measuring:
                with self.rec.lock:
                    self.rec.tactile.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
                    self.rec.tactile_age.append(t - stamp_of(msg))

        def on_command(msg):
            t = now_s()
            if self.rec.measuring:
                with self.rec.lock:
                    key = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                    self.rec.commands.setdefault(key, t - stamp_of(msg))

        def on_state(msg):
            if self.rec.measuring:
                with self.rec.lock:
                    # the watchdog's states carry NaN alpha and no sample
                    self.rec.states.append((msg.status, bool(np.isfinite(msg.alpha_slip)), bool(msg.active)))

        self.node.create_subscription(Tactile, "tactile", on_tactile, qos)
        self.node.create_subscription(HandCommand, "hand/command", on_command, qos)
        self.node.create_subscription(ReactiveState, "reactive/state", on_state, qos)
        self.policy_pub = self.node.create_publisher(PolicyCommand, "policy/command", qos)
        self.policy_cls = PolicyCommand
        # in the whole graph the rollout executor sends the policy; the probe only listens
        self.publish_policy = publish_policy
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        next_policy = time.monotonic()
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.01)
            if self.publish_policy and time.monotonic() >= next_policy:   # 10 Hz, as the rollout executor sends
                next_policy += 0.1
                self.policy_pub.publish(self.policy_cls(stroke=BOUNDS_HOLD))

    def close(self):
        import rclpy
        self._stop.set()
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


# The camera's meter: a process of its own that takes every image (sensor-data QoS) and prints how many
# came and how old they were (receipt minus the exposure stamp). At the probe's priority (inherited
# from this process), so it measures what the camera delivers, not its own wait for a core (at
# normal priority, with 8 busy processes, it took 1-3 images a second whatever the camera did); not in
# the probe: 27 MB/s of images in the probe's executor would delay its tactile and command callbacks.
_IMAGE_METER = """
import json, select, sys, time
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
rclpy.init()
node = rclpy.create_node("load_image_meter")
ages, measuring, first = [], [False], [True]
def on_image(msg):
    if first[0]:
        first[0] = False
        print("first", flush=True)
    if measuring[0]:
        now = node.get_clock().now().nanoseconds
        ages.append((now - (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)) * 1e-9)
node.create_subscription(Image, "camera/image_raw", on_image, qos_profile_sensor_data)
while not select.select([sys.stdin], [], [], 0)[0]:       # until the benchmark says start
    rclpy.spin_once(node, timeout_sec=0.05)
sys.stdin.readline()
measuring[0] = True
t0 = time.monotonic()
end = t0 + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps({"ages": ages, "elapsed": time.monotonic() - t0}), flush=True)
"""


def node_cmd(module: str, params: dict) -> list[str]:
    # a path: run that file (a before/after comparison with another version of sim_node.py)
    start = [sys.executable, module] if module.endswith(".py") else [sys.executable, "-m", module]
    args = start + ["--ros-args", "--log-level", "warn"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return args


def fifo_threads(pid: int) -> tuple[int, int]:
    try:
        policies = process_policies(pid)
    except OSError:
        return 0, 0
    return sum(1 for p in policies.values() if p[0] == os.SCHED_FIFO), len(policies)


def run_once(path: str, busy: int, priority: int, duration: float, domain: int, tmp: Path,
             camera_hz: float = SIM_CAMERA_HZ, inproc: bool = False,
             sim_module: str = "tic_hand_driver.sim_node") -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    board = firmware = None
    procs: list[subprocess.Popen] = []
    logs = []
    rt = {"realtime_priority": priority}
    if path == "driver":
        from tic_hand_driver import emulators as em

        firmware = em.ArtichokeEmulator(tmp / f"hand{domain}", demo_moves=False).start()
        board = em.FsrBoardEmulator(tmp / f"fsr{domain}", noise_counts=2.0).start()
        board.force[:] = [2.5, 2.5, 2.5]
        hand = ("tic_hand_driver.driver_node", {
            "hand_port": str(tmp / f"hand{domain}"), "fsr_port": str(tmp / f"fsr{domain}"),
            "grasp_stroke": "[0.5,0.55,0.6]", "banner_timeout": 1.0, **rt})
        period = 1.0 / 200.0
    else:
        hand = (sim_module, {"object": "cup", "seed": 1, "randomise": False,
                                              "camera_rate_hz": camera_hz, **rt})
        period = 1.0 / 100.0
    if inproc:
        hand[1].update(reflex_in_process=True, policy_timeout=1.0)
        nodes = [hand]
    else:
        nodes = [hand, ("tic_reactive.reactive_node", {"policy_timeout": 1.0, **rt})]
    workers = start_busy(busy)
    probe = meter = None
    images = None
    try:
        for module, params in nodes:
            log = open(tmp / f"{module}.{domain}.log", "w")  # noqa: SIM115 - closed below
            logs.append(log)
            procs.append(subprocess.Popen(node_cmd(module, params), env=env, stdout=log, stderr=subprocess.STDOUT,
                                          preexec_fn=reset_priority_in_child))
        if path == "sim" and camera_hz > 0:
            meter = subprocess.Popen([sys.executable, "-c", _IMAGE_METER, str(duration)], env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        probe = Probe(domain)
        rec = probe.rec
        # ready: commands flowing (bounds arrived, the driver's hand-shake done)
        deadline = time.monotonic() + 60.0
        rec.measuring = True
        while time.monotonic() < deadline:
            with rec.lock:
                if len(rec.commands) > 20:
                    break
            if any(p.poll() is not None for p in procs):
                tails = [(tmp / f"{m}.{domain}.log").read_text()[-800:] for m, _ in nodes]
                raise RuntimeError(f"a node exited: {tails}")
            time.sleep(0.1)
        else:
            raise RuntimeError(f"{path}: no commands within 60 s")
        if meter is not None:                                 # the camera's first image has come
            line = ""
            while time.monotonic() < deadline + 60.0 and line.strip() != "first":
                if select.select([meter.stdout], [], [], 1.0)[0]:
                    line = meter.stdout.readline()
                if meter.poll() is not None:
                    break
            if line.strip() != "first":
                raise RuntimeError(f"{path}: no camera image within 60 s")
        time.sleep(1.0)                                       # past the start-up
        with rec.lock:
            rec.tactile.clear()
            rec.tactile_age.clear()
            rec.commands.clear()
            rec.states.clear()
        load_start = os.getloadavg()[0]
        if meter is not None:
            meter.stdin.write("start\n")
            meter.stdin.flush()
        sent0 = board.sent if board is not None else 0
        t0 = time.monotonic()
        time.sleep(duration)
        rec.measuring = False
        elapsed = time.monotonic() - t0
        rt_threads = [fifo_threads(p.pid) for p in procs]
        sent = (board.sent - sent0) if board is not None else None
        time.sleep(0.3)                                       # the last commands in flight
        if meter is not None:
            import json
            out, _ = meter.communicate(timeout=60)
            images = json.loads(out.strip().splitlines()[-1])
    finally:
        if probe is not None:
            probe.close()
        stop(procs + ([meter] if meter is not None else []))
        stop(workers)
        for log in logs:
            log.close()
        if firmware is not None:
            firmware.stop()
            board.stop()
    with rec.lock:
        tactile = list(rec.tactile)
        hop = np.array(rec.tactile_age)
        commands = dict(rec.commands)
        states = list(rec.states)
    keys = tactile
    lat = np.array([commands[k] for k in commands])
    matched = sum(1 for k in keys if k in commands)
    per_sample = [s for s, sample, _ in states if sample]
    stale = sum(1 for s in per_sample if s == 1)
    # per sample: its command later than one period, or not at the probe by the end of the run
    late = sum(1 for k in keys if k in commands and commands[k] > period)
    lost = max(0, len(keys) - matched)
    return {"path": path + (" inproc" if inproc else ""), "busy": busy, "priority": priority,
            "samples": len(keys), "rate": len(keys) / elapsed, "board_rate": None if sent is None else sent / elapsed,
            "commands": len(lat),
            "p50": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "p99": float(np.percentile(lat, 99)) if lat.size else float("nan"),
            "max": float(lat.max()) if lat.size else float("nan"),
            "hop_p50": float(np.percentile(hop, 50)) if hop.size else float("nan"),
            "hop_p99": float(np.percentile(hop, 99)) if hop.size else float("nan"),
            "stale": stale / max(1, len(per_sample)), "watchdog": len(states) - len(per_sample),
            "missed": (late + lost) / max(1, len(keys)), "late": late, "lost": lost,
            "rt_threads": rt_threads, "load": (load_start, os.getloadavg()[0]),
            "images": _image_figures(images)}


def _image_figures(images) -> dict | None:
    if not images:
        return None
    ages = np.array(images["ages"])
    return {"rate": ages.size / images["elapsed"],
            "p50": float(np.percentile(ages, 50)) if ages.size else float("nan"),
            "p99": float(np.percentile(ages, 99)) if ages.size else float("nan")}


def fmt(r: dict) -> str:
    rt = " ".join(f"{a}/{b}" for a, b in r["rt_threads"])
    rate = f"{r['rate']:.0f} Hz" + (f" (board {r['board_rate']:.0f})" if r["board_rate"] else "")
    return (f"| {r['path']} | {r['busy']} | {r['priority'] or 'off'} ({rt}) | {r['samples']} at {rate} | "
            f"{r['hop_p50'] * 1e3:.2f} / {r['hop_p99'] * 1e3:.2f} | "
            f"{r['p50'] * 1e3:.2f} | {r['p99'] * 1e3:.2f} | {r['max'] * 1e3:.1f} | {100 * r['stale']:.2f} % "
            f"| {r['watchdog']} | {100 * r['missed']:.2f} % ({r['late']} late, {r['lost']} lost) | "
            f"{r['load'][0]:.1f}-{r['load'][1]:.1f} | {_fmt_images(r['images'])} |")


def _fmt_images(images) -> str:
    if images is None:
        return "-"
    return f"{images['rate']:.0f} Hz, {images['p50'] * 1e3:.0f} / {images['p99'] * 1e3:.0f} ms"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--paths", default="driver,sim", help="comma list of driver, sim")
    parser.add_argument("--loads", default="0,2,8", help="comma list of busy-process counts")
    parser.add_argument("--duration", type=float, default=8.0, help="[s] measured part of each run")
    parser.add_argument("--priority", type=int, default=50, help="the nodes' realtime_priority when on")
    parser.add_argument("--no-inproc", action="store_true", help="skip the reflex-in-process variant")
    parser.add_argument("--sim-camera-hz", type=float, default=SIM_CAMERA_HZ, help="sim_hand's camera_rate_hz")
    parser.add_argument("--sim-node", default="tic_hand_driver.sim_node",
                        help="the sim_hand module, or a .py file of another version for a before/after "
                             "comparison (git show <commit>:src/tic_hand_driver/tic_hand_driver/sim_node.py "
                             "> /tmp/sim_node_old.py)")
    args = parser.parse_args(argv)
    me = request_realtime(PROBE_PRIORITY)
    print(f"bench_hand_loop_load: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start; "
          f"this process (emulators, probe): {me.message}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_load_"))
    domain = 150 + os.getpid() % 60
    rows = []
    print("| path | busy | priority (FIFO threads/threads per node) | samples | stamp->tactile p50 / p99 [ms] "
          "| stamp->command p50 [ms] | p99 [ms] "
          "| max [ms] | stale at 50 ms | watchdog | missed cycles | load avg | images: rate, age p50 / p99 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    k = 0
    for path in args.paths.split(","):
        for busy in (int(b) for b in args.loads.split(",")):
            variants = [(args.priority, False), (0, False)] + ([(args.priority, True)] if not args.no_inproc else [])
            if k % 2:
                variants.reverse()
            for priority, inproc in variants:
                domain += 1
                r = run_once(path, busy, priority, args.duration, domain, tmp, args.sim_camera_hz, inproc,
                             args.sim_node)
                rows.append(r)
                print(fmt(r), flush=True)
            k += 1
    print("\nratios, default priority / real-time (same path and load):")
    for r in rows:
        if r["priority"]:
            base = next((b for b in rows if b["path"] == r["path"].split()[0] and b["busy"] == r["busy"]
                         and not b["priority"]), None)
            if base:
                print(f"  {r['path']:7s} busy {r['busy']}: p50 x{base['p50'] / r['p50']:.2f}, "
                      f"p99 x{base['p99'] / r['p99']:.2f}, "
                      f"stale {100 * base['stale']:.2f} % vs {100 * r['stale']:.2f} %")
    goal = [r for r in rows if r["busy"] == max(int(b) for b in args.loads.split(",")) and r["priority"]]
    for r in goal:
        print(f"  target with {r['busy']} busy, priority granted ({r['path']}): stale < 1 %: "
              f"{'met' if r['stale'] < 0.01 else 'NOT met'} ({100 * r['stale']:.2f} %); p99 <= 5 ms: "
              f"{'met' if r['p99'] <= 0.005 else 'NOT met'} ({r['p99'] * 1e3:.2f} ms)")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
