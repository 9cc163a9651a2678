"""Accuracy suite of the tracker on the independent ray-cast renderer (raycast_renderer.py).

A sequence = one camera set-up (distance, tilt, roll, radius), one imaging condition (clean; noise +
blur; noise + blur + JPEG q50), one layout (the single 15 mm marker, or the 16-marker bundle of
src/tic_tracker/config/bundle_cup.yaml) and a yaw sweep at ``step_deg`` per frame at 30 fps, the first frame being the
reference (the grasp). Error = tracker yaw - (true yaw - true yaw at the reference).

Used by test_accuracy_raycast.py (a fast subset) and bench/bench_tracker_accuracy.py (the full suite
whose figures docs/tracker.md and the README quote).
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tic_tracker.marker_layout import MarkerLayout
from tic_tracker.marker_pose import CameraIntrinsics, MarkerTracker, TrackerConfig


def _load_renderer():
    name = "tic_tracker_test_raycast_renderer"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("raycast_renderer.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


rr = _load_renderer()

IMAGING = {
    "clean": rr.Imaging(),
    "noise3_blur0.8": rr.Imaging(noise_std=3.0, blur_sigma=0.8),
    "noise3_blur0.8_jpeg50": rr.Imaging(noise_std=3.0, blur_sigma=0.8, jpeg_quality=50),
}


CONFIG = Path(__file__).resolve().parents[1] / "config"


def ring_layout(radius: float) -> MarkerLayout:
    """The example bundle (config/bundle_cup.yaml: two staggered rings of 8) on a cylinder of ``radius``."""
    cup = MarkerLayout.load(CONFIG / "bundle_cup.yaml")
    return MarkerLayout(cup.dictionary, radius, cup.markers)


def single_layout(radius: float, marker_id: int = 7, side: float = 0.015) -> MarkerLayout:
    return MarkerLayout.single("DICT_4X4_50", marker_id, side, radius)


@dataclass(frozen=True)
class Sequence:
    distance: float
    tilt_deg: float
    roll_deg: float
    radius: float
    imaging: str
    bundle: bool
    yaw_lo_deg: float
    yaw_hi_deg: float
    step_deg: float = 1.0
    facing_deg: float = 35.0     # single marker: it faces the camera at this object yaw
    seed: int = 0

    @property
    def name(self) -> str:
        kind = "bundle" if self.bundle else "single"
        return (f"{kind} d={self.distance:.2f} tilt={self.tilt_deg:g} roll={self.roll_deg:+g} "
                f"R={1e3 * self.radius:g}mm {self.imaging}")


@dataclass
class Result:
    sequence: Sequence
    yaw_true_deg: np.ndarray
    error_deg: np.ndarray = field(repr=False)      # NaN where no yaw
    std_deg: np.ndarray = field(repr=False)
    ambiguous: np.ndarray = field(repr=False)
    seconds_per_frame: float = 0.0

    @property
    def detected(self) -> np.ndarray:
        return np.isfinite(self.error_deg)


def run_sequence(seq: Sequence, tracker_overrides: dict | None = None) -> Result:
    import time

    layout = ring_layout(seq.radius) if seq.bundle else single_layout(seq.radius)
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    renderer = rr.RaycastRenderer(rr.Scene(distance=seq.distance, tilt_deg=seq.tilt_deg, roll_deg=seq.roll_deg,
                                           radius=seq.radius), markers)
    lens = renderer.lens
    tracker = MarkerTracker(TrackerConfig(layout=layout, **(tracker_overrides or {})))
    tracker.set_intrinsics(CameraIntrinsics(k=lens.k, d=np.array(lens.dist), width=lens.width, height=lens.height))
    rng = np.random.default_rng(seq.seed)
    yaws = np.arange(seq.yaw_lo_deg, seq.yaw_hi_deg + 1e-9, seq.step_deg)
    # The bundle's body reference direction faces the camera at yaw 0; the single marker at facing_deg.
    offset = 0.0 if seq.bundle else -math.radians(seq.facing_deg)
    error = np.full(len(yaws), np.nan)
    std = np.full(len(yaws), np.nan)
    ambiguous = np.zeros(len(yaws), bool)
    reference = None
    spent = 0.0
    for i, yaw_deg in enumerate(yaws):
        grey = renderer.render(math.radians(yaw_deg), offset, 0.0, IMAGING[seq.imaging], rng)
        t0 = time.perf_counter()
        obs = tracker.process(grey, i / 30.0)
        spent += time.perf_counter() - t0
        if not obs.detected:
            continue
        if obs.is_reference:
            reference = yaw_deg
        error[i] = math.degrees(obs.yaw) - (yaw_deg - reference)
        std[i] = math.degrees(obs.yaw_std)
        ambiguous[i] = obs.ambiguous
    return Result(seq, yaws, error, std, ambiguous, spent / len(yaws))


def suite(full: bool = True, step_deg: float = 1.0) -> list[Sequence]:
    """The sequences: every distance x tilt x imaging x layout; roll and radius cycle through their ranges."""
    distances = (0.20, 0.25, 0.35, 0.50) if full else (0.25, 0.50)
    tilts = (0.0, 20.0, 35.0) if full else (20.0,)
    imaging = tuple(IMAGING) if full else ("noise3_blur0.8_jpeg50",)
    rolls = itertools.cycle((0.0, 10.0, -10.0, 5.0))
    radii = itertools.cycle((0.035, 0.030, 0.050, 0.040))
    out = []
    for k, (d, tilt, im, bundle) in enumerate(itertools.product(distances, tilts, imaging, (False, True))):
        lo, hi = (-60.0, 130.0) if bundle else (0.0, 70.0)
        out.append(Sequence(d, tilt, next(rolls), next(radii), im, bundle, lo, hi, step_deg, seed=k))
    return out


def summary(results: list[Result], bundle: bool | None = None, max_distance: float = 1.0) -> dict:
    sel = [r for r in results if (bundle is None or r.sequence.bundle == bundle)
           and r.sequence.distance <= max_distance + 1e-9]
    if not sel:
        return {}
    err = np.concatenate([np.abs(r.error_deg) for r in sel])
    amb = np.concatenate([r.ambiguous for r in sel])
    std = np.concatenate([r.std_deg for r in sel])
    det = np.isfinite(err)
    e = err[det]
    return {
        "frames": int(err.size), "detected": float(det.mean()), "ambiguous": float(amb[det].mean()),
        "median": float(np.median(e)) if e.size else math.nan,
        "p95": float(np.percentile(e, 95)) if e.size else math.nan,
        "max": float(e.max()) if e.size else math.nan,
        "unflagged_over_10": int(np.sum((e > 10.0) & ~amb[det])),
        "within_2_std": float(np.mean(e <= 2 * std[det])) if e.size else math.nan,
        "ms_per_frame": 1e3 * float(np.median([r.seconds_per_frame for r in sel])),
    }
