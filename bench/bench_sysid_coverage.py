"""Coverage of tic_sysid's 95 % intervals over hidden-truth draws, and the identified simulator's
prediction of held-out rollouts (docs/identification.md has the figures and the command).

    nice -n 10 python bench/bench_sysid_coverage.py --draws 10 --rollouts 6 --duration 10

Each draw: constants drawn in their prior ranges, excitation rollouts recorded from that hidden
simulator to MCAP, `tic_sysid` fitted on the files, then: for every constant reported identifiable,
whether the truth is inside its interval; for two held-out rollouts, the RMS yaw difference between
the identified and the true simulator and the difference of their largest slide.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tic_sysid.validation import coverage_table, run_draw


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--draws", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--rollouts", type=int, default=6)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--object", default="cup")
    args = parser.parse_args(argv)
    draws = []
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first_seed, args.first_seed + args.draws):
            draw = run_draw(seed, Path(tmp) / str(seed), args.object, args.rollouts, args.duration)
            draws.append(draw)
            missed = [n for n, ok in draw.covered.items() if not ok]
            print(f"draw {seed}: fit {draw.fit_seconds:.0f} s, {len(draw.covered)} identifiable, missed {missed}, "
                  f"not identifiable {draw.non_identifiable}, held-out yaw RMS "
                  f"{[round(v, 2) for v in draw.yaw_rms_deg]} deg, slide diff "
                  f"{[round(v, 2) for v in draw.slide_difference_mm]} mm, left out {draw.left_out}; -log L truth - fit "
                  f"{draw.cost_gap:.1f} (noise model expects {draw.expected_gap:.1f}); "
                  f"{'consistent' if draw.consistent else 'FLAGGED: not consistent with the noise model'}; "
                  "errors / sigma "
                  f"{ {n: round(v, 2) for n, v in draw.errors_in_sigma.items() if n in draw.covered} }", flush=True)
    total = sum(len(d.covered) for d in draws)
    inside = sum(sum(d.covered.values()) for d in draws)
    print(f"\n{args.draws} draws x {args.rollouts} rollouts of {args.duration:g} s ({args.object}), "
          f"{time.monotonic() - started:.0f} s")
    print("| constant | identifiable in | truth inside the 95 % interval |\n|---|---|---|")
    for name, n, k in coverage_table(draws):
        print(f"| {name} | {n}/{len(draws)} | {k}/{n} |" if n else f"| {name} | 0/{len(draws)} | - |")
    print("\ncovariance variants (the reported interval takes the largest of noise_model, cluster, plain):")
    for name in draws[0].covered_by_variant:
        hits = [ok for d in draws for ok in d.covered_by_variant[name].values()]
        print(f"  {name:16s} {sum(hits)}/{len(hits)} = {100 * sum(hits) / max(1, len(hits)):.0f} %")
    errors = np.asarray([v for d in draws for n, v in d.errors_in_sigma.items() if n in d.covered])
    print(f"errors / reported sigma of the identifiable constants: rms {np.sqrt(np.mean(errors ** 2)):.2f} "
          f"(1 if the intervals are calibrated), |e| > 1.96 in {np.mean(np.abs(errors) > 1.96) * 100:.0f} %")
    yaw = [v for d in draws for v in d.yaw_rms_deg]
    slide = [v for d in draws for v in d.slide_difference_mm]
    print(f"| all identifiable | | {inside}/{total} = {100 * inside / max(1, total):.0f} % |")
    # what a user is told with confidence: the fits the tool itself does not flag (FitResult.consistent)
    trusted = [d for d in draws if d.consistent]
    t_total = sum(len(d.covered) for d in trusted)
    t_inside = sum(sum(d.covered.values()) for d in trusted)
    print(f"| identifiable, fits not flagged ({len(trusted)} of {len(draws)} draws) | | {t_inside}/{t_total} = "
          f"{100 * t_inside / max(1, t_total):.0f} % |")
    flagged = [d for d in draws if not d.consistent]
    print(f"flagged fits (the report says NOT consistent): {[d.seed for d in flagged]}, their misses "
          f"{sum(len(d.covered) - sum(d.covered.values()) for d in flagged)} of {total - inside}")
    print(f"held-out yaw RMS (identified vs true simulator): median {np.median(yaw):.2f} deg, "
          f"max {np.max(yaw):.2f} deg over {len(yaw)} rollouts; largest-slide difference median "
          f"{np.median(slide):.2f} mm, max {np.max(slide):.2f} mm")
    print(f"fit time per draw: median {np.median([d.fit_seconds for d in draws]):.0f} s wall; "
          f"process CPU of the whole bench {time.process_time():.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
