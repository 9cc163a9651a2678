"""Tracker yaw accuracy on the independent ray-cast renderer: the full suite quoted in docs/tracker.md.

Standalone: python bench/bench_tracker_accuracy.py [--quick] [--step DEG] [--single-step DEG]

Renderer: src/tic_tracker/test/raycast_renderer.py (written independently of the simulator's
camera_model and of the tracker). Suite: src/tic_tracker/test/accuracy_suite.py.

1. The object files' layout (src/tic_objects/config/cup.yaml and bottle.yaml, as the node builds it:
   ``TrackerConfig(layout=MarkerLayout.load(<object file>))``, node defaults), every distance (0.20,
   0.25, 0.35, 0.50 m) x tilt (0, 20, 35 deg; roll 0, +10, -10) x imaging (clean; noise sigma 3 + blur
   0.8 px; the same + JPEG q50) x pixel sampling (point; 3x3 area), the yaw swept over the task range
   plus 30 deg each side (cup -30..100, bottle -90..30) at ``--step`` deg per frame, 30 fps.
2. Bad cases on the same layout, noise + blur + JPEG, every distance, tilt 20 (roll +10): two fingers
   over the markers, a spare print of a ring id lying flat in view, a finger along a marker's edge at the
   reference frame (a spoilt reference). The spare print again with roi_margin_px = 0 (the full frame
   searched every time, so that the print is in view in every frame, not only the first).
3. The single 15 mm marker (0.20-0.50 m, tilt 0 and 20, noise + blur + JPEG, both samplings), object yaw
   0..70 deg facing the camera at 35 deg.
Each sequence's first frame is offered as the reference, as after a grasp. Errors per frame against the
renderer's truth. Coverage = share of unflagged frames with |error| <= k yaw_std (a normal: 68.3, 95.4,
99.7 %).
"""

import argparse
import importlib.util
import itertools
import sys
import time
from pathlib import Path

import cv2

HERE = Path(__file__).resolve().parent
SUITE = HERE.parent / "src" / "tic_tracker" / "test" / "accuracy_suite.py"


def load_suite():
    spec = importlib.util.spec_from_file_location("tic_tracker_accuracy_suite", SUITE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def line(name, s):
    cov = "/".join(f"{100 * c:4.1f}" for c in s["coverage"])
    return (f"{name:<44} frames {s['frames']:5d}  yaw {100 * s['detected']:5.1f} %"
            f"  flagged {100 * s['ambiguous']:4.1f} %"
            f"  unflagged |err| median {s['median_free']:5.2f} p95 {s['p95_free']:5.2f}  max(all) {s['max']:5.1f}"
            f"  >10 unflagged {s['unflagged_over_10']}  cover 1/2/3 sd {cov} %  rejected {s['rejected']}"
            f"  corrections {s['corrections']}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="0.25 and 0.5 m, tilt 20, noisy JPEG only")
    parser.add_argument("--step", type=float, default=2.0, help="[deg] object-layout yaw step per frame")
    parser.add_argument("--single-step", type=float, default=2.0, help="[deg] single-marker yaw step per frame")
    parser.add_argument("--imaging", default=",".join(("clean", "noise3_blur0.8", "noise3_blur0.8_jpeg50")),
                        help="imaging conditions of part 1, comma-separated")
    parser.add_argument("--bad-distances", default="0.2,0.25,0.35,0.5", help="[m] distances of the bad cases")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    suite = load_suite()
    t0 = time.time()
    distances = (0.25, 0.50) if args.quick else (0.20, 0.25, 0.35, 0.50)
    tilts = ((20.0, 10.0),) if args.quick else ((0.0, 0.0), (20.0, 10.0), (35.0, -10.0))
    imaging = ("noise3_blur0.8_jpeg50",) if args.quick else tuple(args.imaging.split(","))
    bad_distances = distances if args.quick else tuple(float(d) for d in args.bad_distances.split(","))
    results = []
    spare_full_frame = []   # the spare-print case again with the full frame searched every time

    def run(seq, overrides=None, into=results):
        r = suite.run_sequence(seq, overrides)
        into.append(r)
        print(line(seq.name + (" (full-frame search)" if overrides else ""), suite.summary([r])), flush=True)

    seed = itertools.count()
    for obj in ("cup", "bottle"):
        radius = suite.object_layout(obj).cylinder_radius
        lo, hi = suite.TASK_RANGE_DEG[obj]
        for d, (tilt, roll), im, sampling in itertools.product(distances, tilts, imaging, (1, 3)):
            run(suite.Sequence(d, tilt, roll, radius, im, True, lo - 30.0, hi + 30.0, args.step, seed=next(seed),
                               obj=obj, sampling=sampling))
        for case, d, sampling in itertools.product(("fingers", "spare", "spoilt_reference"), bad_distances, (1, 3)):
            seq = suite.Sequence(d, 20.0, 10.0, radius, "noise3_blur0.8_jpeg50", True, lo - 30.0, hi + 30.0,
                                 args.step, seed=next(seed), obj=obj, sampling=sampling, case=case)
            run(seq)
            if case == "spare":
                # The print lies 6 cm beside the object, outside the search box after the first frame:
                # searched in the full frame, it is in view all along and the body's geometry must reject it.
                run(seq, {"roi_margin_px": 0.0}, spare_full_frame)
    for d, tilt, sampling in itertools.product(distances, (0.0, 20.0), (1, 3)):
        run(suite.Sequence(d, tilt, 0.0, 0.035, "noise3_blur0.8_jpeg50", False, 0.0, 70.0, args.single_step,
                           seed=next(seed), sampling=sampling))

    def pooled(name, keep):
        s = suite.summary([r for r in results if keep(r.sequence)])
        if s:
            print(line(name, s))

    print("\nsummary (frames pooled)")
    for obj in ("cup", "bottle"):
        for d in distances:
            pooled(f"{obj} file layout, {d:.2f} m", lambda q, o=obj, d=d: q.obj == o and not q.case
                   and abs(q.distance - d) < 1e-9)
        pooled(f"{obj} file layout, all", lambda q, o=obj: q.obj == o and not q.case)
    pooled("both objects, all normal frames", lambda q: q.bundle and not q.case)
    for sampling, name in ((1, "point"), (3, "area")):
        pooled(f"both objects, {name}-sampled", lambda q, s=sampling: q.bundle and not q.case and q.sampling == s)
    for im in imaging:
        pooled(f"both objects, {im}", lambda q, i=im: q.bundle and not q.case and q.imaging == i)
    for case in ("fingers", "spare", "spoilt_reference"):
        pooled(f"bad case: {case}", lambda q, c=case: q.case == c)
    print(line("bad case: spare, full-frame search", suite.summary(spare_full_frame)))
    for d in distances:
        pooled(f"single 15 mm marker, {d:.2f} m", lambda q, d=d: not q.bundle and abs(q.distance - d) < 1e-9)
    pooled("single 15 mm marker, all", lambda q: not q.bundle)
    print(f"\n{len(results)} sequences in {time.time() - t0:.0f} s; figures per frame, truth from the renderer")


if __name__ == "__main__":
    main()
