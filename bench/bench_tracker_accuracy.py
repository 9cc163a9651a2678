"""Tracker yaw accuracy on the independent ray-cast renderer: the full suite quoted in docs/tracker.md.

Standalone: python bench/bench_tracker_accuracy.py [--quick] [--step DEG] [--bundle-step DEG]

Renderer: src/tic_tracker/test/raycast_renderer.py (written independently of the simulator's
camera_model). Suite: src/tic_tracker/test/accuracy_suite.py, every distance (0.20, 0.25, 0.35, 0.50 m)
x tilt (0, 20, 35 deg) x imaging (clean; noise sigma 3 + blur 0.8 px; the same + JPEG q50) x layout (the
single 15 mm marker over object yaw 0..70 deg, facing the camera at 35 deg; the 8-marker ring over
-60..+130 deg), roll (0, +10, -10, +5 deg) and radius (35, 30, 50, 40 mm) cycling. Then the bundle's
coverage at 0.25 m: the share of frames with a yaw over -90..+130 deg (the cup's 0..70 and the
bottle's -60..0 task ranges each with 30 deg either side, and the -60..+130 of the issue).
Each sequence starts from its first frame as the reference, as after a grasp.
"""

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
SUITE = HERE.parent / "src" / "tic_tracker" / "test" / "accuracy_suite.py"


def load_suite():
    spec = importlib.util.spec_from_file_location("tic_tracker_accuracy_suite", SUITE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def line(name, s):
    return (f"{name:<58} frames {s['frames']:5d}  yaw given {100 * s['detected']:5.1f} %  "
            f"ambiguous {100 * s['ambiguous']:4.1f} %  |err| median {s['median']:5.2f}  p95 {s['p95']:5.2f}  "
            f"max {s['max']:5.1f} deg  unflagged >10 deg: {s['unflagged_over_10']}  "
            f"within 2 std {100 * s['within_2_std']:5.1f} %")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the pytest subset only (2 distances, 1 tilt)")
    parser.add_argument("--step", type=float, default=1.0, help="[deg] single-marker yaw step per frame")
    parser.add_argument("--bundle-step", type=float, default=2.0, help="[deg] bundle yaw step per frame")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    suite = load_suite()
    t0 = time.time()
    sequences = []
    for seq in suite.suite(full=not args.quick, step_deg=args.step):
        if seq.bundle:
            seq = suite.Sequence(**{**seq.__dict__, "step_deg": args.bundle_step})
        sequences.append(seq)
    results = []
    for seq in sequences:
        result = suite.run_sequence(seq)
        results.append(result)
        print(line(seq.name, suite.summary([result])), flush=True)
    print()
    print("summary (frames pooled)")
    for bundle in (False, True):
        kind = "bundle (8-marker ring)" if bundle else "single 15 mm marker"
        for lo, hi in ((0.2, 0.25), (0.35, 0.35), (0.5, 0.5), (0.2, 0.5)):
            sel = [r for r in results if r.sequence.bundle == bundle and lo - 1e-9 <= r.sequence.distance <= hi + 1e-9]
            s = suite.summary(sel)
            if s:
                print(line(f"{kind}, {lo:g}-{hi:g} m", s))
        for im in suite.IMAGING:
            sel = [r for r in results if r.sequence.bundle == bundle and r.sequence.imaging == im]
            s = suite.summary(sel)
            if s:
                print(line(f"{kind}, {im}", s))
    # Coverage of the bundle at 0.25 m: -90..+130 deg at 0.5 deg per frame, every tilt, noisy + JPEG.
    print()
    print("bundle coverage at 0.25 m, yaw -90..+130 deg at 0.5 deg/frame, noise 3 + blur 0.8 + JPEG q50")
    for k, tilt in enumerate((0.0, 20.0, 35.0) if not args.quick else (20.0,)):
        seq = suite.Sequence(0.25, tilt, (0.0, 10.0, -10.0)[k % 3], 0.035, "noise3_blur0.8_jpeg50", True,
                             -90.0, 130.0, 0.5, seed=100 + k)
        r = suite.run_sequence(seq)
        given = r.detected
        for name, lo, hi in (("-60..+130 (issue)", -60, 130), ("cup 0..70 +-30", -30, 100),
                             ("bottle -60..0 +-30", -90, 30)):
            sel = (r.yaw_true_deg >= lo) & (r.yaw_true_deg <= hi)
            print(f"  tilt {tilt:4.0f} deg roll {seq.roll_deg:+4.0f}: {name:<20} yaw given in "
                  f"{100 * np.mean(given[sel]):6.2f} % of {int(sel.sum())} frames, not ambiguous in "
                  f"{100 * np.mean(given[sel] & ~r.ambiguous[sel]):6.2f} %")
        print("  " + line("  all", suite.summary([r])))
    print(f"\n{len(results)} sequences in {time.time() - t0:.0f} s; figures per frame, truth from the renderer")
    assert all(math.isfinite(suite.summary([r])["frames"]) for r in results)


if __name__ == "__main__":
    main()
