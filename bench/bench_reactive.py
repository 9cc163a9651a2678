"""Benchmark of the reactive slip loop (tic_reactive): latency through DDS and the law's cost per cycle.

1. The pure law: cost of one ReactiveController.step (eqs. 6-10 plus the safety rules) and of the
   bare law, measured side by side with a straightforward numpy version of the same equations.
2. Tactile-to-command latency between separate processes: the reactive node runs as a subprocess
   (its own environment and ROS_DOMAIN_ID); this script plays the hand driver: it publishes grasp
   bounds, a policy command at 10 Hz and tactile samples at --rate Hz for --duration s, and times
   each hand/command from just before the matching tactile publish to the command's arrival
   callback here (perf_counter, one clock). A cycle is missed when its command arrives after the
   next sample is due (later than one period) or never. The same measurement against a bare relay
   (subscribe tactile, publish a HandCommand, no law) in the same run gives the share of the
   latency that is DDS + rclpy rather than our code.
3. The machine's floor, measured in the same run: (a) a raw UDP relay, the same exchange without
   ROS (a Python process that echoes each datagram), which is what any Python program can reach
   through the kernel's loopback; (b) a stall meter: one busy-looping process per vCPU that
   records every gap in its own clock readings. A gap is time in which that vCPU ran nothing of
   ours: with nothing else runnable in the guest, it is the hypervisor running something else.
   A sample that arrives during a gap waits for the rest of it, so the share of samples that
   must be later than 2 ms is at least sum(max(0, gap - 2 ms)) / duration on the vCPU that serves
   it, whatever the software does.

Usage:
    source scripts/env.sh
    python bench/bench_reactive.py                    # 60 s at 200 Hz, then a 60 s bare-relay baseline
    python bench/bench_reactive.py --duration 10 --no-baseline --no-floor
"""

from __future__ import annotations

import argparse
import os
import selectors
import shlex
import signal
import socket
import struct
import subprocess
import sys
import time
import timeit
from pathlib import Path

import numpy as np

WARMUP_S = 1.0   # [s] samples in the first second are sent but not counted (discovery, JIT of caches)


# ---------------------------------------------------------------------------------------------------
# 1. the pure law
# ---------------------------------------------------------------------------------------------------
def bench_law(repeats: int = 7, number: int = 20000) -> None:
    from tic_reactive.calibration import SlipCalibration
    from tic_reactive.slip_law import ControllerConfig, ReactiveController, SlipLaw

    calibration = SlipCalibration.default()
    law = SlipLaw(gain=(2.0, 2.0, 2.0), calibration=calibration)
    controller = ReactiveController(ControllerConfig(law=law, tactile_timeout=1.0, policy_timeout=1e9))
    lower, upper = (0.35, 0.40, 0.42), (0.85, 0.90, 0.92)
    controller.set_bounds(lower, upper)
    controller.set_policy((0.5, 0.55, 0.6), now=0.0)
    force, valid = [1.2, 2.5, 3.1], [True, True, True]
    scale, gain = calibration.force_scale, np.array(law.gain)
    lo, hi, u_p = np.array(lower), np.array(upper), np.array([0.5, 0.55, 0.6])

    def numpy_law():
        f = np.asarray(force)
        alpha = np.exp(-np.sum((f / scale) ** 2))                  # eq. (6)
        e_r = alpha - 0.25                                         # eq. (9)
        return np.clip(u_p + gain * e_r, lo, hi), abs(e_r)         # eqs. (7), (8), (10)

    # Same numbers from both: the comparison is of equal work.
    np.testing.assert_allclose(numpy_law()[0], law.evaluate(force, u_p, lower, upper).command, rtol=1e-12)
    cases = {
        "controller.step (law + safety rules)": lambda: controller.step(force, 0.0, 0.0, valid),
        "SlipLaw.evaluate (eqs. 6-10)": lambda: law.evaluate(force, u_p, lower, upper),
        "numpy version of eqs. 6-10": numpy_law,
    }
    medians = {}
    for name, fn in cases.items():
        runs = timeit.repeat(fn, repeat=repeats, number=number)
        medians[name] = float(np.median(runs)) / number
    print(f"pure law, median of {repeats} x {number} calls:")
    reference = medians["numpy version of eqs. 6-10"]
    for name, t in medians.items():
        print(f"  {name:40s} {t * 1e6:7.2f} us/cycle   ({t / reference:.2f} x numpy version)")


# ---------------------------------------------------------------------------------------------------
# 2. latency through DDS
# ---------------------------------------------------------------------------------------------------
def relay_main() -> int:
    """Baseline subprocess: tactile -> HandCommand with no computation (what DDS + rclpy cost)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from tic_msgs.msg import HandCommand, Tactile
    from tic_reactive.reactive_node import RELIABLE_10

    rclpy.init()
    node = Node("bench_relay")
    pub = node.create_publisher(HandCommand, "hand/command", RELIABLE_10)

    def on_tactile(msg):
        out = HandCommand()
        out.header = msg.header
        out.stroke = msg.force
        pub.publish(out)

    node.create_subscription(Tactile, "tactile", on_tactile, RELIABLE_10)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def udp_relay_main(port: int) -> int:
    """Floor subprocess: echo every datagram on 127.0.0.1:port back to its sender, no ROS."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
    while True:
        data, sender = sock.recvfrom(64)
        sock.sendto(data, sender)


def _runqueue_wait_ns() -> int:
    """Time this process has waited on a guest run queue (/proc/self/schedstat, second field)."""
    with open("/proc/self/schedstat") as f:
        return int(f.read().split()[1])


def stall_meter_main(cpu: int, duration: float) -> int:
    """Floor subprocess: busy-loop on one vCPU for `duration` s and print each gap > 0.1 ms in its clock
    readings with the part of it the guest kernel accounts as waiting on its run queue (both in ns).

    The rest of a gap is time in which the guest believed this process was running: the vCPU was not
    (the hypervisor ran something else; this VM does not report steal time) or was in an interrupt.
    """
    os.sched_setaffinity(0, {cpu})
    gaps = []
    end = time.monotonic_ns() + int(duration * 1e9)
    last = time.monotonic_ns()
    waited = _runqueue_wait_ns()
    while last < end:
        now = time.monotonic_ns()
        if now - last > 100_000:
            waited_now = _runqueue_wait_ns()
            gaps.append((now - last, waited_now - waited))
            waited = waited_now
            now = time.monotonic_ns()   # reading schedstat is not part of the next gap
        last = now
    print(" ".join(f"{g}:{w}" for g, w in gaps))
    return 0


def measure_stalls(duration: float, deadline: float) -> list[dict]:
    """Run one stall meter per vCPU at the same time; statistics of the gaps each one saw, split into
    guest preemption (another guest task ran) and vCPU stalls (the guest ran nothing)."""
    cpus = sorted(os.sched_getaffinity(0))
    procs = [subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--stall-meter", str(cpu),
                               str(duration)], stdout=subprocess.PIPE, text=True) for cpu in cpus]
    results = []
    for cpu, proc in zip(cpus, procs, strict=True):
        out, _ = proc.communicate(timeout=duration + 30)
        pairs = np.array([[int(v) for v in item.split(":")] for item in out.split()], dtype=float).reshape(-1, 2)
        gaps, preempted = pairs[:, 0] * 1e-9, pairs[:, 1] * 1e-9
        stalls = np.clip(gaps - preempted, 0.0, None)   # the part the guest cannot see or avoid
        results.append({"cpu": cpu, "duration": duration,
                        "preempted_share": float(preempted.sum()) / duration,
                        "stalls_over_deadline": int(np.sum(stalls > deadline)),
                        "stalls_over_10ms": int(np.sum(stalls > 0.01)),
                        "max_stall": float(stalls.max()) if stalls.size else 0.0,
                        "stalled_share": float(stalls.sum()) / duration,
                        # a sample arriving at a uniformly random instant waits out the rest of a stall
                        "forced_late_share": float(np.sum(np.clip(stalls - deadline, 0.0, None))) / duration})
    return results


def measure_udp_latency(rate: float, duration: float) -> dict:
    """The same paced exchange as measure_latency against the raw UDP echo process."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--udp-relay", str(port)])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent: dict[int, float] = {}
    received: dict[int, float] = {}

    def drain():
        while True:
            try:
                data = sock.recv(64)
            except BlockingIOError:
                return
            received[struct.unpack("q", data)[0]] = time.perf_counter()

    try:
        deadline = time.monotonic() + 10.0
        while not received:   # wait until the echo process answers
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the UDP echo process did not come up")
            sock.sendto(struct.pack("q", -1), ("127.0.0.1", port))
            time.sleep(0.05)
            drain()
        received.clear()
        period = 1.0 / rate
        n_total = int(round((duration + WARMUP_S) * rate))
        n_warmup = int(round(WARMUP_S * rate))
        selector = selectors.DefaultSelector()
        selector.register(sock, selectors.EVENT_READ)
        start = time.perf_counter()
        for i in range(n_total):
            due = start + i * period
            while (remaining := due - time.perf_counter()) > 0:
                if selector.select(timeout=min(remaining, 0.002)):
                    drain()
            sent[i] = time.perf_counter()
            sock.sendto(struct.pack("q", i), ("127.0.0.1", port))
        end = time.perf_counter() + 0.5
        while time.perf_counter() < end:
            if selector.select(timeout=0.01):
                drain()
    finally:
        stop_subprocess(proc)
        sock.close()
    keys = range(n_warmup, n_total)
    return latency_statistics("raw UDP relay", keys, sent, received, period)


def start_subprocess(kind: str, domain: int, prefix: tuple = ()) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    if kind == "reactive":
        try:
            from tic_bringup.cli import resolve_executable
            cmd = [str(resolve_executable("tic_reactive", "reactive_node"))]
        except Exception:   # no built workspace on the path: run the module directly
            cmd = [sys.executable, "-m", "tic_reactive.reactive_node"]
        cmd += ["--ros-args", "-p", "policy_timeout:=1.0", "--log-level", "warn"]
    else:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--relay"]
    return subprocess.Popen([*prefix, *cmd], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop_subprocess(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return proc.stderr.read() if proc.stderr else ""


def measure_latency(kind: str, rate: float, duration: float, domain: int, prefix: tuple = ()) -> dict:
    """Run the driver side in this process against a `kind` subprocess (started under the command
    `prefix`, e.g. ("chrt", "-f", "50")); returns the statistics."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from tic_msgs.msg import GraspBounds, HandCommand, PolicyCommand, Tactile
    from tic_reactive.reactive_node import LATCHED_1, RELIABLE_10

    proc = start_subprocess(kind, domain, prefix)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bench_driver", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    sent: dict[tuple[int, int], float] = {}
    received: dict[tuple[int, int], float] = {}

    def on_command(msg):
        received[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.perf_counter()

    node.create_subscription(HandCommand, "hand/command", on_command, RELIABLE_10)
    tactile_pub = node.create_publisher(Tactile, "tactile", RELIABLE_10)
    policy_pub = node.create_publisher(PolicyCommand, "policy/command", RELIABLE_10)
    bounds_pub = node.create_publisher(GraspBounds, "hand/grasp_bounds", LATCHED_1)
    try:
        bounds_pub.publish(GraspBounds(lower=[0.35, 0.40, 0.42], upper=[0.85, 0.90, 0.92]))
        deadline = time.monotonic() + 30.0
        while tactile_pub.get_subscription_count() == 0 or node.count_publishers("hand/command") == 0:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{kind} process did not come up: {stop_subprocess(proc)}")
            executor.spin_once(timeout_sec=0.05)
        # Let the latched bounds and a first policy command arrive before timing.
        for _ in range(20):
            policy_pub.publish(PolicyCommand(stroke=[0.5, 0.55, 0.6]))
            executor.spin_once(timeout_sec=0.025)

        rng = np.random.default_rng(0)
        period = 1.0 / rate
        n_total = int(round((duration + WARMUP_S) * rate))
        n_warmup = int(round(WARMUP_S * rate))
        policy_every = max(1, int(round(rate / 10.0)))
        forces = rng.uniform(0.0, 6.0, (n_total, 3))
        keys = []
        start = time.perf_counter()
        msg = Tactile()
        msg.valid = [True, True, True]
        for i in range(n_total):
            due = start + i * period
            while True:   # serve incoming commands until the sample is due
                remaining = due - time.perf_counter()
                if remaining <= 0:
                    break
                executor.spin_once(timeout_sec=min(remaining, 0.002))
            now_ns = node.get_clock().now().nanoseconds
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 10**9)
            msg.force = forces[i]
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            sent[key] = time.perf_counter()
            tactile_pub.publish(msg)
            if i >= n_warmup:
                keys.append(key)
            if i % policy_every == 0:
                policy_pub.publish(PolicyCommand(stroke=[0.5, 0.55, 0.6]))
        end = time.perf_counter() + 0.5
        while time.perf_counter() < end:
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        err = stop_subprocess(proc)
    if proc.returncode not in (0, -signal.SIGINT):
        print(f"  warning: {kind} exited {proc.returncode}: {err.strip()[-500:]}")
    if "Traceback" in err:
        print(f"  warning: {kind} printed a traceback on shutdown:\n{err[-1000:]}")
    return latency_statistics(kind, keys, sent, received, period)


def latency_statistics(kind: str, keys, sent: dict, received: dict, period: float) -> dict:
    """Percentiles of received - sent over the timed samples; a cycle is missed when late or lost."""
    keys = list(keys)
    latencies = np.array([received[k] - sent[k] for k in keys if k in received])
    if latencies.size == 0:
        raise RuntimeError(f"{kind}: no replies to {len(keys)} samples; is the process running?")
    lost = sum(1 for k in keys if k not in received)
    late = int(np.sum(latencies > period))
    return {"kind": kind, "samples": len(keys), "lost": lost, "late": late, "missed": lost + late,
            "p50": float(np.percentile(latencies, 50)), "p99": float(np.percentile(latencies, 99)),
            "max": float(latencies.max()), "over_2ms": float(np.mean(latencies > 2e-3)),
            "rate": (len(keys) - 1) / (sent[keys[-1]] - sent[keys[0]])}


def print_latency(stats: dict, period: float) -> None:
    print(f"  {stats['kind']:18s}: {stats['samples']} samples at {stats['rate']:.1f} Hz: "
          f"p50 {stats['p50'] * 1e3:.3f} ms, p99 {stats['p99'] * 1e3:.3f} ms, max {stats['max'] * 1e3:.3f} ms, "
          f"{100 * stats['over_2ms']:.1f} % over 2 ms; missed cycles {stats['missed']} "
          f"(late > {period * 1e3:.1f} ms: {stats['late']}, "
          f"lost: {stats['lost']})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="[s] timed part of each latency run")
    parser.add_argument("--rate", type=float, default=200.0, help="[Hz] tactile rate")
    parser.add_argument("--no-baseline", action="store_true", help="skip the bare relay baseline run")
    parser.add_argument("--no-latency", action="store_true", help="only the pure law's cost")
    parser.add_argument("--no-floor", action="store_true", help="skip the raw UDP relay and the stall meter")
    parser.add_argument("--floor-duration", type=float, default=20.0, help="[s] stall meter run")
    parser.add_argument("--node-prefix", default="", help="command prefix for the reactive and relay processes, "
                        "e.g. 'chrt -f 50' (real-time priority) or 'taskset -c 1'")
    parser.add_argument("--relay", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--udp-relay", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--stall-meter", type=float, nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.relay:
        return relay_main()
    if args.udp_relay is not None:
        return udp_relay_main(args.udp_relay)
    if args.stall_meter is not None:
        return stall_meter_main(int(args.stall_meter[0]), args.stall_meter[1])
    if not (args.duration > 0 and 1.0 <= args.rate <= 2000.0):
        parser.error(f"--duration must be > 0 s and --rate in [1, 2000] Hz, got {args.duration}, {args.rate}")

    print(f"bench_reactive: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    bench_law()
    if args.no_latency:
        return 0
    domain = 150 + os.getpid() % 80   # away from the test sessions' 1..100
    period = 1.0 / args.rate
    print(f"tactile -> hand/command latency through DDS, separate processes, {args.rate:.0f} Hz for "
          f"{args.duration:.0f} s (after {WARMUP_S:.0f} s warm-up), ROS_DOMAIN_ID {domain}:")
    prefix = tuple(shlex.split(args.node_prefix))
    if prefix:
        print(f"  the reactive and relay processes run under: {' '.join(prefix)}")
    results = {"reactive": measure_latency("reactive", args.rate, args.duration, domain, prefix)}
    print_latency(results["reactive"], period)
    r = results["reactive"]
    if not args.no_baseline:
        results["relay"] = b = measure_latency("relay", args.rate, args.duration, domain, prefix)
        print_latency(b, period)
        print(f"  ratio reactive / bare relay: p50 {r['p50'] / b['p50']:.2f}, p99 {r['p99'] / b['p99']:.2f}; "
              f"the law and safety rules add {1e3 * (r['p50'] - b['p50']):.3f} ms at the median")
    goal = 2e-3
    if not args.no_floor:
        results["udp"] = u = measure_udp_latency(args.rate, args.duration)
        print_latency(u, period)
        print(f"machine floor: one busy-looping process per vCPU for {args.floor_duration:.0f} s, gaps in its "
              f"clock (time that vCPU ran nothing of ours):")
        for st in measure_stalls(args.floor_duration, goal):
            rate_over = st["stalls_over_deadline"] / st["duration"]
            print(f"  vCPU {st['cpu']}: preempted by other guest tasks {100 * st['preempted_share']:.1f} % of the "
                  f"time; stalls the guest cannot see: {st['stalls_over_deadline']} > 2 ms ({rate_over:.1f}/s), "
                  f"{st['stalls_over_10ms']} > 10 ms, max {st['max_stall'] * 1e3:.1f} ms, "
                  f"{100 * st['stalled_share']:.1f} % of the time; a sample arriving at a random instant is "
                  f"> 2 ms late from them alone with probability {100 * st['forced_late_share']:.2f} %")
    verdict = "meets" if r["p99"] <= goal else "MISSES"
    print(f"  goal p99 <= {goal * 1e3:.0f} ms: reactive {verdict} it (p99 {r['p99'] * 1e3:.3f} ms, "
          f"load average {os.getloadavg()[0]:.2f} at the end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
