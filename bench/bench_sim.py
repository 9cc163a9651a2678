"""Benchmark of the simulated hand: model step cost and the rates the sim_hand node achieves.

Usage (after `source scripts/env.sh`):  python bench/bench_sim.py [--quick]

Part 1, in-process, no ROS: physics steps per second and the real-time factor (simulated seconds per
wall second) of HandModel at its 1 kHz internal rate, in four physical situations measured side by
side (held, turning, creeping, dropped) plus a rollout-like loop that also reads the FSRs at 100 Hz.
Part 2, ROS: sim_hand started as its own process (the installed executable) at several tactile rates;
a probe node in this process measures the arrival rates of every topic over a window.
Medians over repeats; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from tic_hand_driver.hand_model import PRESETS, HandModel

ROOT = Path(__file__).resolve().parents[1]


def time_model(scenario: str, sim_seconds: float, repeats: int) -> float:
    """Median wall time [s] to simulate sim_seconds of one scenario."""
    walls = []
    for _ in range(repeats):
        model = HandModel(PRESETS["cup"], seed=0)
        lower, _ = model.grasp_bounds
        commands = {
            "held": model.hold_stroke,
            "turning": lower + np.array([0.42, 0.22, 0.22]),
            "creeping": lower + 0.17,
            "dropped": np.zeros(3),
        }
        if scenario == "dropped":
            model.step(commands["dropped"], 1.0)
        start = time.perf_counter()
        if scenario == "rollout":      # what the experiment does: command + FSR read at 100 Hz
            rng = np.random.default_rng(0)
            for _ in range(round(sim_seconds * 100)):
                model.step(rng.uniform(lower, lower + 0.5), 0.01)
                model.read_tactile()
        else:
            model.step(commands[scenario], sim_seconds)
        walls.append(time.perf_counter() - start)
    return statistics.median(walls)


def bench_model(quick: bool) -> None:
    sim_seconds, repeats = (5.0, 3) if quick else (20.0, 5)
    print(f"HandModel, cup preset, physics {PRESETS['cup'].physics_rate_hz:g} Hz, {sim_seconds:g} s simulated, "
          f"median of {repeats}")
    print(f"{'scenario':<10} {'steps/s':>12} {'real-time x':>12} {'us/step':>9}")
    base = None
    for scenario in ("held", "turning", "creeping", "dropped", "rollout"):
        wall = time_model(scenario, sim_seconds, repeats)
        steps = sim_seconds * PRESETS["cup"].physics_rate_hz
        rtf = sim_seconds / wall
        base = base or rtf
        print(f"{scenario:<10} {steps / wall:>12,.0f} {rtf:>12,.0f} {1e6 * wall / steps:>9.2f}"
              f"   ({rtf / base:.2f} x held)")


def bench_node(rates, window: float) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from tic_hand_driver.sim_node import RELIABLE_10
    from tic_msgs.msg import HandState, SimTruth, Tactile

    os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 30))
    exe = ROOT / "ros2_ws" / "install" / "tic_hand_driver" / "lib" / "tic_hand_driver" / "sim_hand"
    print(f"\nsim_hand node as a separate process ({exe.name}); probe in this process; window {window:g} s")
    print(f"{'tactile cfg':>11} {'camera cfg':>10} | {'tactile':>8} {'state':>8} {'truth':>8} {'image':>7} "
          f"{'tactile/cfg':>11} {'image/cfg':>9}")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_probe", context=context)
    arrivals: dict[str, list[float]] = {}
    lock = threading.Lock()

    def recorder(topic):
        def record(_msg):
            with lock:
                arrivals.setdefault(topic, []).append(time.monotonic())
        return record

    for topic, kind, qos in (("tactile", Tactile, RELIABLE_10), ("hand/state", HandState, RELIABLE_10),
                             ("sim/truth", SimTruth, RELIABLE_10),
                             ("camera/image_raw", Image, qos_profile_sensor_data)):
        node.create_subscription(kind, topic, recorder(topic), qos)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        for tactile_rate, camera_rate in rates:
            process = subprocess.Popen(
                [str(exe), "--ros-args", "-p", f"tactile_rate_hz:={tactile_rate}",
                 "-p", f"camera_rate_hz:={camera_rate}", "--log-level", "error"],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            try:
                deadline = time.monotonic() + 20.0
                while time.monotonic() < deadline:
                    with lock:
                        if len(arrivals.get("tactile", [])) > 20:
                            break
                    time.sleep(0.05)
                with lock:
                    arrivals.clear()
                start = time.monotonic()
                time.sleep(window)
                with lock:
                    measured = {t: len([a for a in v if a >= start]) / window for t, v in arrivals.items()}
            finally:
                process.send_signal(signal.SIGINT)
                try:
                    _, err = process.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    _, err = process.communicate()
            tac = measured.get("tactile", 0.0)
            img = measured.get("camera/image_raw", 0.0)
            print(f"{tactile_rate:>11g} {camera_rate:>10g} | {tac:>8.1f} {measured.get('hand/state', 0.0):>8.1f} "
                  f"{measured.get('sim/truth', 0.0):>8.1f} {img:>7.1f} {tac / tactile_rate:>11.2f} "
                  f"{(img / camera_rate if camera_rate else float('nan')):>9.2f}"
                  + (f"   (exit {process.returncode}: {err.strip()[-200:]})" if process.returncode else ""))
            with lock:
                arrivals.clear()
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.shutdown(context=context)
        spinner.join(timeout=5.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    parser.add_argument("--no-node", action="store_true", help="only the in-process model benchmark")
    args = parser.parse_args()
    bench_model(args.quick)
    if not args.no_node:
        rates = [(100.0, 30.0), (100.0, 0.0), (500.0, 30.0), (1000.0, 0.0)]
        bench_node(rates, window=3.0 if args.quick else 5.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
