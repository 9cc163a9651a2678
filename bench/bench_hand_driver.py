"""Benchmark of the hardware driver (hand_driver) on the emulated firmware and FSR board.

Standalone: python bench/bench_hand_driver.py   (after source scripts/env.sh)

1. Cost of the per-line work (parse, convert, core) against the time between lines it must fit in.
2. The node in-process against the pty emulators: publish rates beside the device rates, the
   latency from a hand/command to the finger line on the wire, from a load change on the board to
   the tactile message, and the time to reach STATUS_OK from power-up and after a replug.
Prints medians (and quartiles); ratios are measured side by side in this run.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))

import numpy as np  # noqa: E402

from tic_hand_driver import artichoke, fsr_board  # noqa: E402
from tic_hand_driver import emulators as em  # noqa: E402
from tic_hand_driver.driver_core import CoreConfig, HandDriverCore  # noqa: E402
from tic_hand_driver.fsr_calibration import FsrCalibration  # noqa: E402
from tic_hand_driver.serial_link import LineAssembler  # noqa: E402


def per_call_us(fn, n=20000, repeats=5):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(times))


def bench_codecs():
    print("1. per-line cost [us, median of 5 x 20000 calls]")
    hand_line = "512,300,973,50,700"
    fsr_line = fsr_board.format_sample(1234567, [512, 300, 900])
    cal = FsrCalibration.default()
    counts = np.array([512, 300, 900])
    core = HandDriverCore(CoreConfig(), artichoke.StrokeMap(), cal)
    asm = LineAssembler(synced=True)
    chunk = (fsr_line + "\r\n").encode()
    rows = [
        ("artichoke.parse_line (position)", per_call_us(lambda: artichoke.parse_line(hand_line)), 10_000),
        ("fsr_board.parse_line", per_call_us(lambda: fsr_board.parse_line(fsr_line)), 5_000),
        ("LineAssembler.feed (one line)", per_call_us(lambda: asm.feed(chunk)), 5_000),
        ("FsrCalibration.counts_to_newtons", per_call_us(lambda: cal.counts_to_newtons(counts)), 5_000),
        ("HandDriverCore.on_fsr_line (all of it)", per_call_us(lambda: core.on_fsr_line(fsr_line, 1.0)), 5_000),
    ]
    for name, us, budget_us in rows:
        print(f"   {name:42s} {us:8.1f} us   budget {budget_us} us (line period)   headroom x{budget_us / us:6.0f}")


def bench_node():
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from tic_hand_driver.driver_node import HandDriverNode
    from tic_msgs.msg import HandCommand, HandState, Tactile

    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
    tmp = Path(tempfile.mkdtemp(prefix="bench_driver_"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    lock = threading.Lock()
    states, tactile = [], []
    firmware = em.ArtichokeEmulator(tmp / "ttyHAND", demo_moves=False).start()
    board = em.FsrBoardEmulator(tmp / "ttyFSR").start()
    board.force[:] = 1.0
    t_start = time.monotonic()
    driver = HandDriverNode(context=ctx, parameter_overrides=[
        Parameter("hand_port", value=str(tmp / "ttyHAND")), Parameter("fsr_port", value=str(tmp / "ttyFSR")),
        Parameter("reconnect_backoff_max", value=0.2)])
    probe = rclpy.create_node("bench_probe", context=ctx)
    probe.create_subscription(HandState, "hand/state", lambda m: states.append((time.monotonic(), m)), qos)
    probe.create_subscription(Tactile, "tactile", lambda m: tactile.append((time.monotonic(), m)), qos)
    command_pub = probe.create_publisher(HandCommand, "hand/command", qos)
    executor.add_node(driver)
    executor.add_node(probe)

    def ok_since(t0):
        with lock:
            return any(t >= t0 and m.status == 0 for t, m in list(states))

    def wait(pred, timeout):
        deadline = time.monotonic() + timeout
        while not pred() and time.monotonic() < deadline:
            time.sleep(0.005)
        return pred()

    try:
        assert wait(lambda: ok_since(t_start), 20.0), "driver never reached STATUS_OK"
        t_ok = next(t for t, m in list(states) if m.status == 0) - t_start
        print("2. node in-process against the pty emulators")
        print(f"   power-up (banner, demo on) to first STATUS_OK: {t_ok:.2f} s "
              f"(of it, the emulated demo cycle: up to {firmware.demo_cycle_s} s)")

        # rates, side by side over 3 s
        t0, hand0, fsr0 = time.monotonic(), firmware.samples_sent, board.sent
        time.sleep(3.0)
        dt = time.monotonic() - t0
        n_state = sum(1 for t, _ in list(states) if t >= t0)
        n_tact = sum(1 for t, _ in list(tactile) if t >= t0)
        hand_hz, fsr_hz = (firmware.samples_sent - hand0) / dt, (board.sent - fsr0) / dt
        print(f"   hand/state {n_state / dt:6.1f} Hz   firmware position lines {hand_hz:6.1f} Hz   "
              f"ratio {n_state / dt / hand_hz:.3f}")
        print(f"   tactile    {n_tact / dt:6.1f} Hz   FSR board lines         {fsr_hz:6.1f} Hz   "
              f"ratio {n_tact / dt / fsr_hz:.3f}")

        # command latency: publish, then watch for the finger line on the emulated wire
        latencies = []
        for k in range(30):
            stroke = 0.2 + 0.6 * ((k * 7) % 30) / 30.0
            n_before = len(firmware.received)
            msg = HandCommand()
            msg.stroke = [stroke, stroke, stroke]
            t_pub = time.monotonic()
            command_pub.publish(msg)
            if wait(lambda n=n_before: len(firmware.received) > n, 1.0):
                latencies.append(time.monotonic() - t_pub)
            time.sleep(0.15)
        q = np.percentile(np.array(latencies) * 1e3, [25, 50, 75])
        print(f"   hand/command -> first finger line at the firmware: median {q[1]:.1f} ms "
              f"(IQR {q[0]:.1f}-{q[2]:.1f}; command_period 20 ms, n={len(latencies)})")

        # tactile latency: change the load on the board, wait for a tactile message showing it
        tl = []
        for k in range(30):
            target = 2.0 if k % 2 == 0 else 0.5
            t_change = time.monotonic()
            board.force[:] = target
            if wait(lambda tc=t_change, f=target: any(t >= tc and abs(m.force[0] - f) < 0.1
                                                      for t, m in list(tactile)[-20:]), 1.0):
                t_seen = next(t for t, m in list(tactile) if t >= t_change and abs(m.force[0] - target) < 0.1)
                tl.append(t_seen - t_change)
            time.sleep(0.05)
        q = np.percentile(np.array(tl) * 1e3, [25, 50, 75])
        print(f"   load change on the board -> tactile message: median {q[1]:.1f} ms "
              f"(IQR {q[0]:.1f}-{q[2]:.1f}; includes up to one 5 ms sample period, n={len(tl)})")

        # reconnect
        firmware.unplug()
        time.sleep(0.5)
        t_replug = time.monotonic()
        firmware.replug()
        assert wait(lambda: ok_since(t_replug), 20.0), "no STATUS_OK after replug"
        t_back = next(t for t, m in list(states) if t >= t_replug and m.status == 0) - t_replug
        print(f"   hand replugged -> STATUS_OK again: {t_back:.2f} s (backoff ceiling 0.2 s, bootloader 0.1 s; "
              "research mode persisted, so no toggles)")
    finally:
        driver.close()
        executor.shutdown(timeout_sec=2.0)
        driver.destroy_node()
        probe.destroy_node()
        rclpy.shutdown(context=ctx)
        firmware.stop()
        board.stop()


if __name__ == "__main__":
    bench_codecs()
    bench_node()
    sys.exit(0)
