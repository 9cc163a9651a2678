"""Yaw accuracy of the tracker on rendered camera frames (pure; no rclpy).

A sweep turns the simulated object through a range of yaws at the camera rate, renders every frame
with the simulator's camera model (noise, blur, lighting, distortion), runs the tracker on the real
pixels and compares its yaw with the truth. The first frame of the sweep is the reference, exactly
as after a grasp. ``python -m tic_tracker.accuracy`` prints the figures quoted in docs/tracker.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tic_tracker.marker_layout import MarkerLayout, MarkerSpec
from tic_tracker.marker_pose import CameraIntrinsics, MarkerTracker, TrackerConfig


@dataclass(frozen=True)
class AccuracyReport:
    yaw_true: np.ndarray          # [rad] per frame
    yaw_error: np.ndarray         # [rad] tracker - truth, NaN where not detected
    yaw_std: np.ndarray           # [rad] reported one sigma, NaN where not detected
    height_error: np.ndarray      # [m]

    @property
    def detected(self) -> np.ndarray:
        return np.isfinite(self.yaw_error)

    def detection_rate(self, lo_deg: float = -np.inf, hi_deg: float = np.inf) -> float:
        sel = self._select(lo_deg, hi_deg)
        return float(np.mean(self.detected[sel])) if np.any(sel) else math.nan

    def error_percentile_deg(self, q: float, lo_deg: float = -np.inf, hi_deg: float = np.inf) -> float:
        sel = self._select(lo_deg, hi_deg) & self.detected
        return float(np.degrees(np.percentile(np.abs(self.yaw_error[sel]), q))) if np.any(sel) else math.nan

    def within_2_sigma(self) -> float:
        sel = self.detected
        return float(np.mean(np.abs(self.yaw_error[sel]) <= 2 * self.yaw_std[sel]))

    def _select(self, lo_deg, hi_deg):
        deg = np.degrees(self.yaw_true)
        return (deg >= lo_deg - 1e-9) & (deg <= hi_deg + 1e-9)


def camera_intrinsics(camera) -> CameraIntrinsics:
    info = camera.camera_info()
    return CameraIntrinsics.from_camera_info(info["k"], info["d"], info["width"], info["height"],
                                             info["distortion_model"])


def tracker_config_for(camera, **overrides) -> TrackerConfig:
    """A TrackerConfig that matches a CameraModel's marker(s) (what a user configures by hand)."""
    p = camera.params
    if p.markers is not None:
        layout = MarkerLayout(p.marker_dictionary, p.cylinder_radius, tuple(
            MarkerSpec(m.marker_id, m.side, m.azimuth, m.height) for m in p.markers))
        return TrackerConfig(layout=layout, **overrides)
    return TrackerConfig(marker_dictionary=p.marker_dictionary, marker_id=p.marker_id,
                         marker_side=p.marker_side, cylinder_radius=p.cylinder_radius, **overrides)


def sweep(camera, yaws: np.ndarray, seed: int = 0, frame_period: float = 1 / 30,
          heights: np.ndarray | None = None, **tracker_overrides) -> AccuracyReport:
    """Render and track ``yaws`` [rad] in order (one frame each); yaw 0 of the truth = first frame."""
    rng = np.random.default_rng(seed)
    tracker = MarkerTracker(tracker_config_for(camera, **tracker_overrides))
    tracker.set_intrinsics(camera_intrinsics(camera))
    heights = np.zeros_like(yaws) if heights is None else heights
    errors = np.full(len(yaws), np.nan)
    stds = np.full(len(yaws), np.nan)
    height_errors = np.full(len(yaws), np.nan)
    reference_yaw = reference_height = None
    for i, (yaw, height) in enumerate(zip(yaws, heights, strict=True)):
        grey = cv2.cvtColor(camera.render(float(yaw), float(height), rng), cv2.COLOR_BGR2GRAY)
        obs = tracker.process(grey, i * frame_period)
        if not obs.detected:
            continue
        if obs.is_reference:
            reference_yaw, reference_height = yaw, height
        errors[i] = obs.yaw - tracker.config.yaw_at_reference - (yaw - reference_yaw)
        stds[i] = obs.yaw_std
        height_errors[i] = obs.height - (height - reference_height)
    return AccuracyReport(np.asarray(yaws, float), errors, stds, height_errors)


def _print_report(name: str, report: AccuracyReport, lo: float, hi: float) -> None:
    print(f"{name}: yaw {lo:g}..{hi:g} deg, {len(report.yaw_true)} frames")
    for a, b in [(lo, hi), (lo, lo + 70 if hi > lo else lo - 70)]:
        a_, b_ = min(a, b), max(a, b)
        print(f"  {a_:g}..{b_:g} deg: detection {100 * report.detection_rate(a_, b_):.1f} %, |yaw error| "
              f"median {report.error_percentile_deg(50, a_, b_):.2f} deg, "
              f"95th pct {report.error_percentile_deg(95, a_, b_):.2f} deg")
    print(f"  |error| <= 2 yaw_std in {100 * report.within_2_sigma():.1f} % of detections; "
          f"height error 95th pct {1e3 * np.nanpercentile(np.abs(report.height_error), 95):.2f} mm")


def main() -> None:
    from tic_hand_driver.camera_model import CameraModel, CameraParams

    step = math.radians(0.5)
    cup = CameraModel(CameraParams())
    _print_report("camera defaults (cup radius 35 mm, marker faces the camera at 40 deg)",
                  sweep(cup, np.arange(0.0, math.radians(90.0) + 1e-9, step), seed=0), 0, 90)
    bottle = CameraModel(CameraParams(cylinder_radius=0.030, marker_azimuth_at_zero_yaw=math.radians(30.0)))
    _print_report("sim_hand bottle (radius 30 mm, marker +30 deg: faces the camera at yaw -30 deg)",
                  sweep(bottle, -np.arange(0.0, math.radians(60.0) + 1e-9, step), seed=0), 0, -60)
    from pathlib import Path

    config = Path(__file__).resolve().parent.parent / "config" / "bundle_cup.yaml"
    if not config.exists():   # installed: the share directory
        from ament_index_python.packages import get_package_share_directory

        config = Path(get_package_share_directory("tic_tracker")) / "config" / "bundle_cup.yaml"
    layout = MarkerLayout.load(config)
    ring = CameraModel(CameraParams(marker_azimuth_at_zero_yaw=0.0).with_layout(layout.to_mapping()))
    _print_report("camera defaults with the example bundle (config/bundle_cup.yaml), yaw -60..130 deg",
                  sweep(ring, np.arange(math.radians(-60.0), math.radians(130.0) + 1e-9, step), seed=0), -60, 130)


if __name__ == "__main__":
    main()
