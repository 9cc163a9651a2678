"""The hand loop inside the whole graph, on a saturated machine (issue 23's judged condition).

bench_hand_loop_load.py measures the hand's process and the reflex alone. Here the whole graph runs
a TIC learning trial as `make demo` does (sim_hand with its camera, tracker, reactive_node, rollout
executor with the recorder, learner optimising between rollouts, each its own process, DDS between
them) while N busy processes (half pure-Python loops, half numpy Cholesky solves, as in
bench_hand_loop_load) keep both cores saturated. A probe in this process (SCHED_FIFO 60 when it
may, listening only) measures the loop throughout the trial, rollouts and policy updates alike:

* stale share: reactive/state for a sample with STATUS_STALE_TACTILE (older than the default
  tactile_timeout 50 ms when the law saw it) over all per-sample states, overall and while the
  reflex is active (during rollouts);
* stamp -> hand/command: receipt of the command carrying a tactile sample's stamp minus that stamp
  (bounds the sample's age at the law), p50 / p99 / max; commands later than one tick;
* the trial's outcome (learned / slipped / not learned) and the audit of every rollout's MCAP file
  (bench/audit_recordings.py: no message unaccounted, no tactile stamp missing), and the stale share
  the recorder saw in reactive/state (a second view, from the files).

With --driver-beside the emulated driver path (hand_driver on the pty emulators of the Artichoke
firmware and the FSR board, 200 Hz, and reactive_node, in a DDS domain of their own) is measured at
the same time, in back-to-back windows of --driver-window seconds for as long as the trial runs: the
driver's hand loop with the whole learning graph and the busy processes beside it.

Usage (after source scripts/env.sh; one trial, 3-8 minutes):
    python bench/bench_graph_under_load.py --busy 8
    python bench/bench_graph_under_load.py --busy 8 --driver-beside
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from tic_common.realtime import request_realtime, reset_priority_in_child

ROOT = Path(__file__).resolve().parents[1]
STATUS_STALE_TACTILE = 1          # tic_msgs/ReactiveState
SIM_TICK_S = 0.01                 # sim_hand's 100 Hz tactile


def _bench(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # dataclasses look their module up while it is executed
    spec.loader.exec_module(module)
    return module


load_bench = _bench("bench_hand_loop_load")
audit_bench = _bench("audit_recordings")


def loop_figures(rec) -> dict:
    with rec.lock:
        tactile = list(rec.tactile)
        commands = dict(rec.commands)
        states = list(rec.states)
    lat = np.array(list(commands.values()))
    per_sample = [(status, active) for status, sample, active in states if sample]
    active = [status for status, a in per_sample if a]
    return {"samples": len(tactile), "commands": int(lat.size),
            "answered": sum(1 for k in tactile if k in commands) / max(1, len(tactile)),
            "p50": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "p99": float(np.percentile(lat, 99)) if lat.size else float("nan"),
            "max": float(lat.max()) if lat.size else float("nan"),
            "late": int((lat > SIM_TICK_S).sum()),
            "stale": sum(1 for s, _ in per_sample if s == STATUS_STALE_TACTILE) / max(1, len(per_sample)),
            "stale_active": sum(1 for s in active if s == STATUS_STALE_TACTILE) / max(1, len(active)),
            "states": len(per_sample), "active_states": len(active),
            "watchdog": len(states) - len(per_sample)}


def recorded_figures(recordings: list[Path]) -> dict:
    """From the rollouts' MCAP files: the audit, and the stale share the recorder saw."""
    from tic_recording.bag_reader import read_bag
    from tic_recording.mcap_writer import END_METADATA_NAME
    problems, stale, states, lost, behind, stall = [], 0, 0, [], [], []
    for path in recordings:
        row, bad = audit_bench.audit(str(path))
        if bad:
            problems.append(f"{path.name}: {row}")
        bag = read_bag(str(path))
        end = bag.metadata.get(END_METADATA_NAME, {})
        # lost before the recorder (publication sequence gaps), how far the recorder fell behind (its
        # largest log-time correction) and the executor's own scheduling stalls (its watchdog's credit)
        lost.append(sum((end.get("lost_before_recorder_counts") or {}).values()))
        behind.append(float(end.get("log_time_max_adjustment_s") or 0.0))
        stall.append(float((end.get("executor_stall_s") or {}).get("max", float("nan"))))
        if "reactive/state" in bag and len(bag["reactive/state"]):
            status = np.asarray(bag["reactive/state"].array("status"))
            alpha = np.asarray(bag["reactive/state"].array("alpha_slip"), dtype=float)
            sample = np.isfinite(alpha)
            states += int(sample.sum())
            stale += int((status[sample] == STATUS_STALE_TACTILE).sum())
    return {"files": len(recordings), "audit_problems": problems,
            "recorded_stale": stale / max(1, states), "recorded_states": states,
            "lost": lost, "behind_s": behind, "stall_s": stall}


# (the first mark found in a process's command line names it: the camera's before sim_hand's)
_NODE_MARKS = {"camera_process": "camera", "tic_hand_driver/sim_hand": "sim_hand", "tic_tracker/tracker": "tracker",
               "reactive_node": "reactive", "rollout_executor": "rollout_executor",
               "tic_bringup/learner": "learner", "tic_experiment.experiment": "experiment runner"}


def graph_cpu_seconds() -> dict[str, float]:
    """User + system CPU seconds of the graph's processes now, by node, from /proc/<pid>/stat."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        name = next((n for mark, n in _NODE_MARKS.items() if mark in cmdline), None)
        if name is not None:
            fields = stat.rsplit(")", 1)[1].split()
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def _node_logs(out: Path) -> list[str]:
    lines = []
    for path in sorted((out / "logs").rglob("*")) if (out / "logs").is_dir() else []:
        if path.is_file():
            lines += path.read_text(errors="replace").splitlines()
    return lines


def driver_windows(stop: threading.Event, window: float, domain: int, tmp: Path, rows: list) -> None:
    while not stop.is_set():
        domain += 1
        try:
            rows.append(load_bench.run_once("driver", 0, 50, window, domain, tmp))
        except RuntimeError as error:          # a window that could not start is reported, not hidden
            rows.append({"error": str(error)})
            return


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--busy", type=int, default=8, help="busy processes beside the graph")
    parser.add_argument("--object", default="cup", choices=("cup", "bottle"))
    parser.add_argument("--rows", default="tic+prev_command", help="the experiment row (make demo's by default)")
    parser.add_argument("--first-trial", type=int, default=0, help="the trial's index in the seed set")
    parser.add_argument("--seed-set", default="evaluation")
    parser.add_argument("--driver-beside", action="store_true", help="also measure the emulated driver path")
    parser.add_argument("--driver-window", type=float, default=20.0, help="[s] each driver measurement window")
    parser.add_argument("--out", type=Path, default=None, help="the trial's output folder (default: a temporary one)")
    args = parser.parse_args(argv)

    me = request_realtime(load_bench.PROBE_PRIORITY)
    print(f"bench_graph_under_load: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start; "
          f"this process (probe{', emulators' if args.driver_beside else ''}): {me.message}", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_graph_load_"))
    out = args.out or tmp / "trial"
    domain = 100 + os.getpid() % 40
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    probe = load_bench.Probe(domain, publish_policy=False)
    probe.rec.measuring = True
    object_ages: list[float] = []

    def on_object(msg):
        now = probe.node.get_clock().now().nanoseconds
        object_ages.append((now - (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)) * 1e-9)

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from tic_msgs.msg import ObjectState
    probe.node.create_subscription(ObjectState, "object/state", on_object,
                                   QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    workers = load_bench.start_busy(args.busy)
    driver_rows: list = []
    stop = threading.Event()
    driver = None
    log_path = tmp / "experiment.log"
    cmd = [sys.executable, "-m", "tic_experiment.experiment", "--backend", "graph", "--rows", args.rows,
           "--objects", args.object, "--trials", "1", "--first-trial", str(args.first_trial),
           "--seed-set", args.seed_set, "--out", str(out)]
    t0 = time.monotonic()
    loads = [os.getloadavg()[0]]
    node_cpu: dict[str, float] = {}
    try:
        with open(log_path, "w") as log:
            experiment = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                          preexec_fn=reset_priority_in_child)
            if args.driver_beside:
                driver = threading.Thread(target=driver_windows, daemon=True,
                                          args=(stop, args.driver_window, domain + 40, tmp, driver_rows))
                driver.start()
            while experiment.poll() is None:
                time.sleep(5.0)
                loads.append(os.getloadavg()[0])
                node_cpu.update(graph_cpu_seconds())
                print(f"  {time.monotonic() - t0:5.0f} s: {len(probe.rec.tactile)} tactile samples seen, "
                      f"load {loads[-1]:.1f}", flush=True)
    finally:
        stop.set()
        probe.rec.measuring = False
        if driver is not None:
            driver.join(args.driver_window + 60)
        probe.close()
        load_bench.stop(workers)
    elapsed = time.monotonic() - t0
    loop = loop_figures(probe.rec)
    trials = sorted(out.glob("*.json"))
    result = json.loads(trials[0].read_text()) if trials else {}
    recordings = sorted((out / "recordings").glob("*.mcap")) if (out / "recordings").is_dir() else []
    files = recorded_figures(recordings)
    print(f"\n{args.rows} on the {args.object}, trial {args.first_trial} ({args.seed_set} seeds), {args.busy} busy "
          f"processes, {elapsed:.0f} s, load average {min(loads):.1f}-{max(loads):.1f}; experiment exit "
          f"{experiment.returncode} (log {log_path})")
    print(f"outcome: {result.get('status', 'no trial result')} after {len(result.get('rollouts', []))} rollouts; "
          f"final yaw per rollout {[round(r['final_yaw_deg']) for r in result.get('rollouts', [])]}")
    print(f"sim path, whole graph: {loop['samples']} tactile samples, {100 * loop['answered']:.2f} % answered by "
          f"a command; stamp->command p50 {loop['p50'] * 1e3:.2f} ms, p99 {loop['p99'] * 1e3:.2f} ms, max "
          f"{loop['max'] * 1e3:.1f} ms, {loop['late']} later than one tick; stale at 50 ms "
          f"{100 * loop['stale']:.2f} % of {loop['states']} states ({100 * loop['stale_active']:.2f} % of "
          f"{loop['active_states']} during rollouts), watchdog states {loop['watchdog']}")
    print(f"recordings: {files['files']} files, audit problems {len(files['audit_problems'])}"
          + "".join(f"\n  {p}" for p in files["audit_problems"])
          + f"; stale in the recorded reactive/state {100 * files['recorded_stale']:.2f} % "
            f"of {files['recorded_states']}")
    print(f"  per rollout: lost before the recorder {files['lost']}, recorder behind by up to "
          f"{[round(b, 2) for b in files['behind_s']]} s, executor stalls up to "
          f"{[round(b, 2) for b in files['stall_s']]} s")
    ages = np.array(object_ages)
    if ages.size:
        print(f"object/state at the probe: {ages.size} states, {ages.size / elapsed:.1f} Hz, age (receipt - "
              f"exposure stamp) p50 {np.percentile(ages, 50) * 1e3:.0f} ms, p99 {np.percentile(ages, 99) * 1e3:.0f} ms")
    print("CPU per node over the trial (cores, from /proc, last sample every 5 s): " + ", ".join(
        f"{name} {seconds / elapsed:.2f}" for name, seconds in sorted(node_cpu.items(), key=lambda kv: -kv[1])))
    for name in ("rollout_executor", "tracker"):
        nice = [line.strip() for line in _node_logs(out) if name in line and "nice" in line][:1]
        print(f"{name}: {nice[0] if nice else 'no nice line in its log'}")
    goal_stale = loop["stale"] < 0.01
    goal_p99 = loop["p99"] <= 0.005
    print(f"targets (priority {'granted' if me.granted else 'NOT granted'}): stale < 1 %: "
          f"{'met' if goal_stale else 'NOT met'}; p99 <= 5 ms: {'met' if goal_p99 else 'NOT met'}; "
          f"learned: {'yes' if result.get('status') == 'learned' else 'no'}")
    if args.driver_beside:
        print("\ndriver path beside the graph (hand_driver on the pty emulators + reactive_node, SCHED_FIFO 50):")
        for r in driver_rows:
            print("  " + (f"window not started: {r['error']}" if "error" in r else load_bench.fmt(r)))
        ok = [r for r in driver_rows if "error" not in r]
        if ok:
            print(f"  over {len(ok)} windows: stale max {100 * max(r['stale'] for r in ok):.2f} %, "
                  f"p99 max {1e3 * max(r['p99'] for r in ok):.2f} ms, "
                  f"median {1e3 * np.median([r['p99'] for r in ok]):.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
