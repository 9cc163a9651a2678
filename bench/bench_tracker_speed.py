"""process() of the tracker side by side with an earlier commit's, on the object file's ring (issue 24).

Standalone: python bench/bench_tracker_speed.py [--baseline REV] [--frames N] [--pairs P]

The baseline is ``git show REV:src/tic_tracker/tic_tracker/marker_pose.py`` loaded as a module of its own
(default f4064fb, the tracker before the issue-24 speed work), the tracker under test is the working
tree's. Both are built as the node builds them, ``TrackerConfig(layout=MarkerLayout.load(cup.yaml))`` with
node defaults, OpenCV on one thread. Workloads, every frame rendered before timing:
  sim     the simulator's camera (tic_hand_driver.camera_model, as bench/bench_tracker.py), yaw -30..+100 deg
  ray25   the independent ray-cast renderer (src/tic_tracker/test/raycast_renderer.py), 0.25 m, tilt 20,
          roll +10, noise 3 + blur 0.8 + JPEG q50, point-sampled, yaw -30..+100 deg
  ray50   the same at 0.50 m
Passes alternate baseline, now, baseline, now ... (one fresh tracker per pass), so that a drift of the
shared machine's speed hits both alike; each pass's median per-frame wall time and thread CPU time are
taken, and the ratio now / baseline pair by pair. Reported: the median over the passes of each, and the
median of the pair ratios. The two trackers' outputs are compared frame by frame (same frames detected,
largest yaw difference). Load average printed before and after: wall times under load are inflated,
thread CPU times much less so.
"""

import argparse
import importlib.util
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
CUP = ROOT / "src" / "tic_objects" / "config" / "cup.yaml"


def load_baseline(rev: str):
    source = subprocess.run(["git", "show", f"{rev}:src/tic_tracker/tic_tracker/marker_pose.py"], cwd=ROOT,
                            check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "marker_pose_baseline.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("marker_pose_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def sim_frames(n: int):
    from tic_hand_driver.camera_model import CameraModel, CameraParams
    from tic_tracker import accuracy

    section = yaml.safe_load(CUP.read_text())
    camera = CameraModel(CameraParams(marker_azimuth_at_zero_yaw=-math.radians(section["camera"]["azimuth_deg"]))
                         .with_layout(section["marker_layout"]))
    rng = np.random.default_rng(1)
    frames = [cv2.cvtColor(camera.render(float(y), 0.0, rng), cv2.COLOR_BGR2GRAY)
              for y in np.radians(np.linspace(-30.0, 100.0, n))]
    intr = accuracy.camera_intrinsics(camera)
    return frames, (intr.k, intr.d, intr.width, intr.height)


def ray_frames(n: int, distance: float):
    sys.path.insert(0, str(ROOT / "bench"))
    import bench_tracker_accuracy

    suite = bench_tracker_accuracy.load_suite()
    rr = suite.rr
    layout = suite.object_layout("cup")
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    renderer = rr.RaycastRenderer(rr.Scene(distance=distance, tilt_deg=20.0, roll_deg=10.0,
                                           radius=layout.cylinder_radius, supersampling=1, body_height=0.06),
                                  markers)
    rng = np.random.default_rng(3)
    offset = -math.radians(suite.GRASP_FACING_DEG["cup"])
    frames = [renderer.render(math.radians(y), offset, 0.0, suite.IMAGING["noise3_blur0.8_jpeg50"], rng)
              for y in np.linspace(-30.0, 100.0, n)]
    lens = renderer.lens
    return frames, (lens.k, np.array(lens.dist), lens.width, lens.height)


def one_pass(module, layout, frames, camera):
    tracker = module.MarkerTracker(module.TrackerConfig(layout=layout))
    k, d, width, height = camera
    tracker.set_intrinsics(module.CameraIntrinsics(k=k, d=d, width=width, height=height))
    wall, cpu, out = [], [], []
    for i, grey in enumerate(frames):
        t0, c0 = time.perf_counter(), time.thread_time()
        obs = tracker.process(grey, i / 30.0)
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.thread_time() - c0))
        out.append((obs.detected, obs.yaw, obs.ambiguous, len(obs.marker_ids)))
    return wall, cpu, out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="f4064fb", help="git revision of the baseline marker_pose.py")
    parser.add_argument("--frames", type=int, default=120, help="frames per workload")
    parser.add_argument("--pairs", type=int, default=5, help="baseline/now pass pairs per workload")
    parser.add_argument("--workloads", default="sim,ray25,ray50")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    from tic_tracker import marker_pose as now
    from tic_tracker.marker_layout import MarkerLayout

    before = load_baseline(args.baseline)
    layout = MarkerLayout.load(CUP)
    print(f"tracker process(), cup.yaml ring (16 markers), baseline {args.baseline} vs the working tree, "
          f"{args.frames} frames per workload, {args.pairs} pass pairs; load average at start "
          f"{'/'.join(f'{v:.1f}' for v in os.getloadavg())}")
    med = statistics.median
    for name in args.workloads.split(","):
        if name == "sim":
            frames, camera = sim_frames(args.frames)
        else:
            frames, camera = ray_frames(args.frames, {"ray25": 0.25, "ray50": 0.50}[name])
        passes = {"baseline": [], "now": []}
        outputs = {}
        for _ in range(args.pairs):
            for label, module in (("baseline", before), ("now", now)):
                wall, cpu, out = one_pass(module, layout, frames, camera)
                passes[label].append((med(wall), med(cpu), float(np.percentile(cpu, 95))))
                outputs[label] = out
        ratios_cpu = [n[1] / b[1] for b, n in zip(passes["baseline"], passes["now"], strict=True)]
        ratios_wall = [n[0] / b[0] for b, n in zip(passes["baseline"], passes["now"], strict=True)]
        a, b = outputs["baseline"], outputs["now"]
        both = [(x, y) for x, y in zip(a, b, strict=True) if x[0] and y[0]]
        dyaw = max((abs(math.degrees(x[1] - y[1])) for x, y in both), default=math.nan)
        counts = np.bincount([o[3] for o in b]).tolist()
        print(f"{name}: markers in the fit (count of frames with 0, 1, 2, ... markers, now) {counts}")
        for label in ("baseline", "now"):
            p = passes[label]
            print(f"  {label:8s} median per-frame wall {med(x[0] for x in p):5.2f} ms  thread CPU "
                  f"{med(x[1] for x in p):5.2f} ms (p95 {med(x[2] for x in p):5.2f})  "
                  f"detected {sum(o[0] for o in outputs[label])}/{len(frames)}  "
                  f"flagged {sum(o[0] and o[2] for o in outputs[label])}")
        print(f"  ratio now/baseline, median of {args.pairs} pairs: thread CPU {med(ratios_cpu):.2f} "
              f"(range {min(ratios_cpu):.2f}-{max(ratios_cpu):.2f}), wall {med(ratios_wall):.2f}; "
              f"largest |yaw now - yaw baseline| {dyaw:.3f} deg over {len(both)} frames detected by both")
    print(f"load average at end {'/'.join(f'{v:.1f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
