"""Two builds of tic_pilco's compiled kernel side by side: J + dJ/dtheta CPU, one process, call by call (A B A B).

Standalone: python bench/kernel_ab.py OLD.so NEW.so [--pairs 20] [--workloads NAME ...]

For a change to native/mm_pairs.c or mm_step.c: build the old sources into OLD.so (e.g. from `git show
REV:src/tic_pilco/tic_pilco/native/mm_pairs.c`, the flags of scripts/setup.sh) and the new into NEW.so. Both
libraries are loaded into this process (ctypes, each with its own symbols) and used in turn on the same
workload, one J + dJ call each. The ratio is taken pair by pair, so a machine whose speed drifts (other
processes, a noisy host) moves both calls of a pair alike: timings of separate processes on a shared 2-core
machine spread 0.7-1.03 in one session where these pair ratios held within +-2 %. Workloads:
bench/speed_vs_pilco.py's (n = 440, H = 40). Prints per workload the median CPU seconds of each build and the
median and quartiles of the pair ratios NEW / OLD. Results are not compared here. For that, see
speed_vs_pilco.py, or save J and dJ under each build with TIC_PILCO_NATIVE_LIB.
"""

# ruff: noqa: E402  (the BLAS thread settings below must precede the numpy import)

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from speed_vs_pilco import WORKLOADS

from tic_pilco import native_kernel


def load(path: str):
    native_kernel._state.update(tried=False, lib=None)
    os.environ["TIC_PILCO_NATIVE_LIB"] = path
    lib = native_kernel._load()
    if lib is None:
        raise SystemExit(f"kernel_ab: {path} could not be loaded as tic_pilco's kernel (missing, or built from "
                         "sources older than this tic_pilco's ctypes signatures)")
    return lib


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", help="library A (the baseline)")
    p.add_argument("new", help="library B")
    p.add_argument("--pairs", type=int, default=20, help="A B call pairs per workload (default 20)")
    p.add_argument("--workloads", nargs="+", default=list(WORKLOADS), choices=list(WORKLOADS))
    args = p.parse_args()
    libs = {"A": load(args.old), "B": load(args.new)}
    for name in args.workloads:
        workload = WORKLOADS[name]()
        times = {"A": [], "B": []}
        for tag in "AB":                                 # warm-up: caches, first-call allocations
            native_kernel._state["lib"] = libs[tag]
            workload.predict(True)
        for _ in range(args.pairs):
            for tag in "AB":
                native_kernel._state["lib"] = libs[tag]
                start = time.process_time()
                workload.predict(True)
                times[tag].append(time.process_time() - start)
        ratios = [b / a for a, b in zip(times["A"], times["B"], strict=True)]
        q = statistics.quantiles(ratios, n=4)
        print(f"{name}: A {statistics.median(times['A']):.4f} s, B {statistics.median(times['B']):.4f} s; "
              f"B/A median {statistics.median(ratios):.3f} (quartiles {q[0]:.3f}-{q[2]:.3f}, {args.pairs} pairs)",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
