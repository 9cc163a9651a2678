"""How long each node process takes to end after SIGTERM: the figure behind the exit watchdog's bound.

    python bench/bench_shutdown.py [--rounds 5] [--burners 0]

Each round starts the six node executables side by side, as the graph and
tests/test_supervisor.py do (sim_hand publishing frames the tracker detects in, a learner that
waits for a graph of its own namespace), waits until every log has a line and one more second,
sends SIGTERM to all six at once and times each process's end (exit status, and whether
tic_common.node_main.ExitWatchdog had to end it: its warning line in the log). --burners N runs N
busy processes beside it (a loaded CI machine). Prints per node the median and largest time from
SIGTERM to the end over the rounds, and the exit watchdog's bound (EXIT_WATCHDOG_S) for comparison.
Own ROS domain (77) so that nothing else on the machine is disturbed.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NODES = {"sim_hand": "tic_hand_driver", "hand_driver": "tic_hand_driver", "tracker": "tic_tracker",
         "reactive_node": "tic_reactive", "rollout_executor": "tic_bringup", "learner": "tic_bringup"}


def one_round(folder: Path) -> dict[str, tuple[float, int, bool]]:
    from tic_bringup.cli import resolve_executable

    args = {"hand_driver": ["-p", f"hand_port:={folder / 'h'}", "-p", f"fsr_port:={folder / 'f'}"],
            "rollout_executor": ["-p", "record:=false"],
            "learner": ["-r", "__ns:=/alone", "-p", "timeout:=600.0"]}
    procs = {}
    for name, package in NODES.items():
        with open(folder / f"{name}.log", "w") as log:
            procs[name] = subprocess.Popen([str(resolve_executable(package, name)), "--ros-args", *args.get(name, [])],
                                           stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all((folder / f"{n}.log").stat().st_size for n in NODES):
            time.sleep(0.05)
        time.sleep(1.0)
        sent = time.monotonic()
        for proc in procs.values():
            proc.send_signal(signal.SIGTERM)
        ended: dict[str, float] = {}
        while len(ended) < len(procs) and time.monotonic() - sent < 30:
            for name, proc in procs.items():
                if name not in ended and proc.poll() is not None:
                    ended[name] = time.monotonic() - sent
            time.sleep(0.005)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {name: (ended.get(name, float("inf")), procs[name].returncode,
                   "still running" in (folder / f"{name}.log").read_text()) for name in NODES}


def main(argv=None) -> int:
    from tic_common.node_main import EXIT_WATCHDOG_S

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--burners", type=int, default=0, help="busy processes beside the graph")
    a = parser.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = "77"
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.burners)]
    times: dict[str, list[float]] = {n: [] for n in NODES}
    codes: dict[str, set] = {n: set() for n in NODES}
    watchdog: dict[str, int] = {n: 0 for n in NODES}
    try:
        for r in range(a.rounds):
            with tempfile.TemporaryDirectory() as folder:
                result = one_round(Path(folder))
            for name, (seconds, code, fired) in result.items():
                times[name].append(seconds)
                codes[name].add(code)
                watchdog[name] += fired
            print(f"round {r + 1}/{a.rounds}: " + ", ".join(f"{n} {s:.2f} s" for n, (s, _, _) in result.items()),
                  flush=True)
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()
    print(f"\nSIGTERM -> process ended, {a.rounds} rounds, {a.burners} busy process(es) beside, "
          f"load average {os.getloadavg()[0]:.1f} at the end (exit watchdog bound {EXIT_WATCHDOG_S:g} s)")
    print(f"{'node':18s} {'median s':>9s} {'max s':>7s}  exit codes  watchdog fired")
    for name in NODES:
        print(f"{name:18s} {statistics.median(times[name]):9.2f} {max(times[name]):7.2f}  "
              f"{sorted(codes[name], key=str)!s:10s}  {watchdog[name]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
