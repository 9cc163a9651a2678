"""pilco-matlab's own cart-pole scenario under GNU Octave, seed by seed, reported like bench/cartpole_trials.py.

Standalone: python bench/cartpole_pilco_matlab.py [--seeds 0 1 ...] [--max-updates 15] [--n-check 10]
            [--pilco-root DIR] [--json out.json] [--compare tic_pilco.json]
pilco-matlab (https://github.com/ICL-SML/pilco-matlab, BSD-3-Clause; the comparison used commit
a0b48b7) is a reference run next to ours, never part of the project: give its checkout with
--pilco-root or PILCO_MATLAB_ROOT (default /work/ref/pilco-matlab). Without Octave or without the
checkout the script says so and exits 0 (skipped).

What runs: bench/octave/tic_cartpole_driver.m (ours) calls pilco-matlab's scripts settings_cp,
trainDynModel, learnPolicy, applyController and rollout unchanged, with the generators seeded per
seed, no plots, and after each update --n-check extra rollouts of the new policy (not training
data) whose latent states decide the strict test, the same test as bench/cartpole_trials.py: the
tip within cost.width = 0.25 m of upright at every state of the last second in all of them.

One adaptation, to a scratch copy of the checkout (the checkout itself is read only): Octave reserves
`do` as a keyword (do ... until), and base/propagate.m and base/propagated.m name a variable `do`
(in the sub-plant branch, unused by the cart-pole, but Octave cannot parse the file); the copy
renames it do_ in those two files. Nothing else is changed.

Timing: "update" = trainDynModel + learnPolicy (the GP's training and the policy search), measured
by tic/toc in Octave. Octave's pilco takes minutes per update: run it niced (nice -n 10).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_ROOT = "/work/ref/pilco-matlab"
DURATION_S = 4.0                      # settings_cp.m: T = 4 s per rollout
OCTAVE_KEYWORD_FILES = ("base/propagate.m", "base/propagated.m")


def scratch_copy(root: Path, into: Path) -> Path:
    """A copy of the checkout Octave can parse (module docstring): `do` -> `do_` outside comments."""
    dest = into / "pilco-matlab"
    shutil.copytree(root, dest, ignore=shutil.ignore_patterns(".git"))
    for rel in OCTAVE_KEYWORD_FILES:
        path = dest / rel
        if path.exists():
            lines = path.read_text().splitlines(keepends=True)
            path.write_text("".join(line if line.lstrip().startswith("%") else re.sub(r"\bdo\b", "do_", line)
                                    for line in lines))
    return dest


def octave_and_checkout(octave_name: str, pilco_root: str, needed: str):
    """(Octave's path, the checkout's root), or None after saying which one is missing (the caller skips)."""
    octave = shutil.which(octave_name)
    root = Path(pilco_root)
    if octave is None:
        print(f"SKIPPED: Octave ('{octave_name}') is not on PATH; install GNU Octave (e.g. apt-get install "
              "octave) or give --octave")
        return None
    if not (root / needed).exists():
        print(f"SKIPPED: no pilco-matlab checkout at {root} ({needed} missing); git clone "
              "https://github.com/ICL-SML/pilco-matlab and give --pilco-root or PILCO_MATLAB_ROOT")
        return None
    return octave, root


def run_seed(octave: str, pilco: Path, seed: int, max_updates: int, n_check: int, workdir: Path,
             timeout: float) -> dict:
    out = workdir / f"seed{seed}.txt"
    run_dir = workdir / f"run{seed}"
    run_dir.mkdir(exist_ok=True)
    call = (f"addpath('{HERE / 'octave'}'); tic_cartpole_driver('{pilco}', {seed}, {max_updates}, {n_check}, "
            f"'{out}')")
    start = time.perf_counter()
    with open(workdir / f"seed{seed}.log", "w") as log:
        proc = subprocess.Popen([octave, "--no-gui", "--no-window-system", "--quiet", "--eval", call],
                                cwd=run_dir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            for line in proc.stdout:
                log.write(line)
                if line.startswith("seed "):
                    print("  octave: " + line.rstrip(), flush=True)
            proc.wait(timeout=max(1.0, timeout - (time.perf_counter() - start)))
        except subprocess.TimeoutExpired:
            proc.kill()
    rows = []
    if out.exists():
        for line in out.read_text().split("\n"):
            if line.strip():
                trial, t_gp, t_pol, held, passes, real, cpu = line.split()
                rows.append({"trial": int(trial), "gp_seconds": float(t_gp), "policy_seconds": float(t_pol),
                             "held_upright": bool(int(held)), "passes": int(passes), "real_cost": float(real),
                             "update_cpu_seconds": float(cpu)})
    success = next((r["trial"] for r in rows if r["trial"] > 1 and r["passes"] == n_check), None)
    return {"seed": seed, "trials_to_success": success, "completed_trials": len(rows),
            "returncode": proc.returncode, "seconds": time.perf_counter() - start, "trials": rows,
            "update_seconds": [r["gp_seconds"] + r["policy_seconds"] for r in rows if r["trial"] > 1],
            "update_cpu_seconds": [r["update_cpu_seconds"] for r in rows if r["trial"] > 1]}


def summarise(results: list[dict], within: int = 10) -> dict:
    trials = [r["trials_to_success"] for r in results if r["trials_to_success"]]
    updates = [s for r in results for s in r["update_seconds"]]
    cpu = [s for r in results for s in r["update_cpu_seconds"]]
    return {"seeds": len(results), f"successes_within_{within}_trials": sum(t <= within for t in trials),
            "successes_within_budget": len(trials),
            "median_trials_to_success": statistics.median(trials) if trials else None,
            "median_interaction_seconds": statistics.median(trials) * DURATION_S if trials else None,
            "median_update_seconds": statistics.median(updates) if updates else None,
            "median_update_cpu_seconds": statistics.median(cpu) if cpu else None}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--max-updates", type=int, default=15, help="N in settings_cp.m")
    parser.add_argument("--n-check", type=int, default=10)
    parser.add_argument("--pilco-root", default=os.environ.get("PILCO_MATLAB_ROOT", DEFAULT_ROOT))
    parser.add_argument("--octave", default=os.environ.get("OCTAVE", "octave"))
    parser.add_argument("--timeout", type=float, default=4 * 3600.0, help="per seed [s]")
    parser.add_argument("--json", help="write per-seed results and the summary here (after every seed)")
    parser.add_argument("--compare", help="a bench/cartpole_trials.py --json file to print side by side")
    args = parser.parse_args()
    found = octave_and_checkout(args.octave, args.pilco_root, "scenarios/cartPole/settings_cp.m")
    if found is None:
        return 0
    octave, root = found
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    results = []
    with tempfile.TemporaryDirectory(prefix="pilco_matlab_") as tmp:
        pilco = scratch_copy(root, Path(tmp))
        for seed in args.seeds:
            result = run_seed(octave, pilco, seed, args.max_updates, args.n_check, Path(tmp), args.timeout)
            results.append(result)
            med = statistics.median(result["update_seconds"]) if result["update_seconds"] else float("nan")
            print(f"seed {seed:3d}: " + (f"success at trial {result['trials_to_success']}"
                                         if result["trials_to_success"] else
                                         f"no success in {result['completed_trials']} trials") +
                  f" ({result['seconds']:.0f} s, median update {med:.1f} s, octave exit {result['returncode']})",
                  flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(
                    {"command": "python bench/cartpole_pilco_matlab.py " + " ".join(sys.argv[1:]),
                     "pilco_matlab_commit": commit, "summary": summarise(results), "seeds": results}, indent=1))
    summary = summarise(results)
    rows = [("pilco-matlab (Octave)", summary)]
    if args.compare:
        ours = json.loads(Path(args.compare).read_text())
        rows.append((f"tic_pilco ({ours.get('settings', '?')})", ours["summary"]))
    print("\n| learner | seeds | successes within 10 trials | median trials to success | interaction time | "
          "median update (wall / CPU) |\n|---|---|---|---|---|---|")
    for name, s in rows:
        med = s["median_trials_to_success"]
        print(f"| {name} | {s['seeds']} | {s['successes_within_10_trials']} | {med if med else '-'} | "
              f"{s['median_interaction_seconds'] or '-'} s | {s['median_update_seconds'] or float('nan'):.1f} s / "
              f"{s.get('median_update_cpu_seconds') or float('nan'):.1f} s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
