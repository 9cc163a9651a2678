"""Benchmark: memory of a PILCO policy update and of each node of the graph during rollouts.

Standalone: python bench/bench_memory.py [--rollouts N] [--no-graph] [--no-pilco]

1. One PILCO policy update at the hand problem's size (bench_pilco.hand_update: state 4, action 3,
   linear policy, TIC cost) for 11 and for 22 rollouts of 15 steps. Each update runs in a fresh
   interpreter. It reports the peak of the Python-visible allocations (tracemalloc, which numpy
   reports to), i.e. the algorithm's working memory, and the process's peak resident set
   (ru_maxrss), next to the same interpreter after the imports alone.
2. The node graph: sim_hand, tracker, reactive_node and rollout_executor (recording on) run as
   separate processes; this script plays the learner and runs --rollouts rollouts of 4 s with a
   1 s hold. It reads each process's resident set (VmRSS) and its peak (VmHWM) from /proc after
   the first rollout and after the last one. A node whose resident set keeps growing between the
   two leaks.
"""
# ruff: noqa: E402  (the BLAS thread settings below must precede the numpy import)

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

HERE = Path(__file__).resolve().parent


# ---------------------------------------------------------------------------------------------------
# 1. one PILCO update, in a fresh interpreter
# ---------------------------------------------------------------------------------------------------
def _update_child(n_rollouts: int, baseline: bool) -> None:
    import resource
    import tracemalloc

    sys.path.insert(0, str(HERE))
    import bench_pilco  # noqa: F401  (the imports an update needs: numpy, scipy, tic_pilco)

    tracemalloc.start()
    seconds = 0.0
    if not baseline:
        seconds, _, _ = bench_pilco.hand_update(seed=0, n_rollouts=n_rollouts, horizon=15, max_iter=50)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(json.dumps({"traced_peak": peak, "maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                      "seconds": seconds}))


def measure_update(n_rollouts: int, baseline: bool = False) -> dict:
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--update-child", str(n_rollouts),
                          *(["--baseline"] if baseline else [])], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_pilco_memory() -> None:
    base = measure_update(11, baseline=True)
    print("one PILCO policy update (linear policy, TIC cost, 50 L-BFGS-B iterations), fresh interpreter each:")
    print(f"  imports only            : peak RSS {base['maxrss'] / 2**20:6.1f} MiB")
    results = {}
    for n in (11, 22):
        r = results[n] = measure_update(n)
        print(f"  {n:2d} rollouts (N = {n * 15:3d})  : traced peak {r['traced_peak'] / 2**20:6.1f} MiB, peak RSS "
              f"{r['maxrss'] / 2**20:6.1f} MiB (+{(r['maxrss'] - base['maxrss']) / 2**20:.1f} over the imports); "
              f"{r['seconds']:.1f} s under tracemalloc, which slows allocation; bench_pilco.py times it")
    print(f"  ratio traced peak N = 330 / N = 165: {results[22]['traced_peak'] / results[11]['traced_peak']:.2f}")


# ---------------------------------------------------------------------------------------------------
# 2. the graph's processes
# ---------------------------------------------------------------------------------------------------
def _status_kib(pid: int) -> dict:
    values = {}
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                values[key] = int(rest.split()[0])
    return values


def _memory_of(graph) -> dict:
    """name -> {VmRSS, VmHWM} in KiB, summed over each node's process (the executables are wrappers)."""
    out = {}
    for node in graph.nodes:
        pids = [node.process.pid] + _children(node.process.pid)
        total = {"VmRSS": 0, "VmHWM": 0}
        for pid in pids:
            try:
                for key, value in _status_kib(pid).items():
                    total[key] += value
            except FileNotFoundError:
                pass
        out[node.name] = total
    return out


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            kids = [int(p) for p in f.read().split()]
    except FileNotFoundError:
        return []
    return kids + [g for k in kids for g in _children(k)]


def bench_graph_memory(n_rollouts: int) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from tic_bringup.graph_env import GraphEnvironment
    from tic_bringup.launch import Graph
    from tic_bringup.rollout import RolloutSettings, Strategy
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.experiment import start_rollout_nodes
    from tic_pilco.policies import RandomActionPolicy

    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    with tempfile.TemporaryDirectory() as tmp, Graph(Path(tmp) / "logs") as graph:
        start_rollout_nodes(graph, "cup", 0, True, Path(tmp) / "recordings")
        node = Node("bench_memory", context=context)
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        env = GraphEnvironment(node, timeout=60.0)
        snapshots = []
        print(f"the node graph: {n_rollouts} rollouts of 4 s + 1 s hold (random policy), recording on:", flush=True)
        for k in range(n_rollouts):
            lower, upper = env.reset(operator_confirmed=True)
            policy = RandomActionPolicy(4, 3, lower + 0.25 * (upper - lower), upper - 0.25 * (upper - lower),
                                        seed=k)
            _, outcome = env.run_rollout(policy, RolloutRequest(Strategy.TIC, RolloutSettings(0.25, 16, 1.0),
                                                                "memory", 0, k + 1, {}))
            graph.check()
            snapshots.append(_memory_of(graph))
            print(f"  rollout {k + 1}/{n_rollouts}: {outcome.name}", flush=True)
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
    rclpy.shutdown(context=context)
    first, last = snapshots[0], snapshots[-1]
    print(f"  {'node':18s} {'RSS after rollout 1':>20s} {'RSS after rollout ' + str(n_rollouts):>22s} "
          f"{'peak RSS':>10s} {'growth per rollout':>20s}")
    for name in last:
        growth = (last[name]["VmRSS"] - first[name]["VmRSS"]) / max(1, n_rollouts - 1)
        print(f"  {name:18s} {first[name]['VmRSS'] / 1024:17.1f} MiB {last[name]['VmRSS'] / 1024:19.1f} MiB "
              f"{last[name]['VmHWM'] / 1024:6.1f} MiB {growth / 1024:16.2f} MiB")
    total = sum(v["VmRSS"] for v in last.values())
    print(f"  all four nodes: {total / 1024:.0f} MiB resident after the last rollout")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=5, help="rollouts through the graph (>= 2)")
    parser.add_argument("--no-graph", action="store_true", help="skip the node graph")
    parser.add_argument("--no-pilco", action="store_true", help="skip the PILCO update")
    parser.add_argument("--update-child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.update_child is not None:
        _update_child(args.update_child, args.baseline)
        return 0
    if args.rollouts < 2:
        parser.error(f"--rollouts must be at least 2 (growth is measured between the first and the last), "
                     f"got {args.rollouts}")
    print(f"bench_memory: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    if not args.no_pilco:
        bench_pilco_memory()
    if not args.no_graph:
        bench_graph_memory(args.rollouts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
