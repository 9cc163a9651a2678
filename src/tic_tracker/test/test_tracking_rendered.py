"""The tracker on real pixels from the simulator's camera model (tic_hand_driver.camera_model).

These tests also check the camera model itself where checking needs a detector.
"""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tic_tracker import accuracy
from tic_tracker.marker_pose import DetectionStatus, MarkerTracker, TrackerConfig

camera_model = pytest.importorskip("tic_hand_driver.camera_model")
CameraModel, CameraParams = camera_model.CameraModel, camera_model.CameraParams


@pytest.fixture(scope="module")
def cup_camera():
    return CameraModel(CameraParams())


@pytest.fixture(scope="module")
def cup_sweep(cup_camera):
    """0..90 deg in 0.5 deg steps at 30 fps, noise and blur on: the figures of docs/tracker.md."""
    return accuracy.sweep(cup_camera, np.radians(np.arange(0.0, 90.0 + 1e-9, 0.5)), seed=0)


def tracker_for(camera, **overrides):
    tracker = MarkerTracker(accuracy.tracker_config_for(camera, **overrides))
    tracker.set_intrinsics(accuracy.camera_intrinsics(camera))
    return tracker


def grey(camera, yaw, height=0.0, seed=0):
    return cv2.cvtColor(camera.render(yaw, height, np.random.default_rng(seed)), cv2.COLOR_BGR2GRAY)


def test_accuracy_over_the_task_range(cup_sweep):
    """Measured over seeds 0, 1, 2: detection 97.2 % over 0..70 deg and 87.8-88.4 % over 0..90 deg
    (lost above ~75 deg, where the marker is 35-50 deg off-axis), |yaw error| median 0.52 deg and
    95th percentile 2.29-2.49 deg, 99-100 % of errors within 2 reported sigma. The tolerances leave
    headroom for other seeds but fail on a real regression (an IPPE flip, a lost cylinder correction,
    a broken detector set-up).
    """
    assert cup_sweep.detection_rate(0, 70) >= 0.95
    assert cup_sweep.detection_rate(0, 90) >= 0.83
    assert cup_sweep.error_percentile_deg(50, 0, 90) <= 0.8
    assert cup_sweep.error_percentile_deg(95, 0, 90) <= 3.5
    # the reported uncertainty is honest without being vacuous
    assert cup_sweep.within_2_sigma() >= 0.9
    assert math.degrees(np.nanmedian(cup_sweep.yaw_std)) < 2.0


def test_marker_is_lost_at_grazing_angles(cup_camera):
    """Facing the camera at 40 deg; 60 deg of azimuth off-axis (yaw -20 or 100) does not decode."""
    for yaw_deg in (-20.0, 100.0, 130.0):
        obs = tracker_for(cup_camera).process(grey(cup_camera, math.radians(yaw_deg)), 0.0)
        assert obs.status is DetectionStatus.NOT_FOUND
        assert math.isnan(obs.yaw)
    assert tracker_for(cup_camera).process(grey(cup_camera, math.radians(40.0)), 0.0).detected


def test_slip_moves_the_marker_down_and_the_tracker_measures_it(cup_camera):
    tracker = tracker_for(cup_camera)
    assert tracker.process(grey(cup_camera, 0.3, 0.0, seed=1), 0.0).is_reference
    for i, drop in enumerate([0.002, 0.005, 0.010]):
        obs = tracker.process(grey(cup_camera, 0.3, -drop, seed=2 + i), 0.1 * (i + 1))
        assert obs.detected
        assert obs.height == pytest.approx(-drop, abs=1e-3)


def test_occlusion_gives_detected_false_never_a_stale_yaw(cup_camera):
    occluding = CameraModel(CameraParams(occlusion_probability=1.0))
    tracker = tracker_for(cup_camera)
    assert tracker.process(grey(cup_camera, 0.2), 0.0).detected
    hidden = tracker.process(grey(occluding, 0.4, seed=3), 0.033)
    assert hidden.status is DetectionStatus.NOT_FOUND and math.isnan(hidden.yaw) and hidden.quality == 0.0
    back = tracker.process(grey(cup_camera, 0.5, seed=4), 0.066)
    assert back.detected and back.yaw == pytest.approx(0.3, abs=math.radians(3))


def test_wrong_id_is_not_tracked(cup_camera):
    other = CameraModel(CameraParams(marker_id=3))
    obs = tracker_for(cup_camera).process(grey(other, 0.5), 0.0)
    assert obs.status is DetectionStatus.NOT_FOUND


def test_several_markers_in_view_the_configured_one_is_tracked():
    """Three flat markers side by side (ids 3, 7, 11), fronto-parallel: id 7 is the one reported."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    canvas = np.full((480, 640), 200, np.uint8)
    side_px = 80
    for slot, marker_id in enumerate((3, 7, 11)):
        x0 = 80 + slot * 180
        canvas[200:200 + side_px, x0:x0 + side_px] = cv2.aruco.generateImageMarker(dictionary, marker_id, side_px)
    k = [600.0, 0, 320.0, 0, 600.0, 240.0, 0, 0, 1]
    from tic_tracker.marker_pose import CameraIntrinsics
    tracker = MarkerTracker(TrackerConfig(marker_id=7, marker_side=0.02, cylinder_radius=0.0))
    tracker.set_intrinsics(CameraIntrinsics.from_camera_info(k, [0.0] * 5, 640, 480))
    obs = tracker.process(cv2.GaussianBlur(canvas, (0, 0), 0.7), 0.0)
    assert obs.detected
    centre = obs.corners.mean(axis=0)
    assert centre[0] == pytest.approx(80 + 180 + side_px / 2 - 0.5, abs=1.0)
    # the marker is 80 px for 20 mm at f = 600 px: 0.15 m away, facing the camera
    assert obs.translation[2] == pytest.approx(0.15, rel=0.02)
    assert abs(obs.rotation[2, 2]) == pytest.approx(1.0, abs=0.02)


def test_image_size_different_from_camera_info_is_refused(cup_camera):
    obs = tracker_for(cup_camera).process(np.zeros((240, 320), np.uint8), 0.0)
    assert obs.status is DetectionStatus.SIZE_MISMATCH


def test_camera_model_pose_matches_the_tracker_frame(cup_camera):
    """The camera model's true marker frame (R, t) is what solvePnP recovers from its pixels."""
    yaw = math.radians(15.0)
    obs = tracker_for(cup_camera).process(grey(cup_camera, yaw, seed=5), 0.0)
    rotation, centre = cup_camera.marker_pose(yaw, 0.0)
    assert obs.detected
    # Range reads ~1 % long (measured 0.7 % without blur, 1.2 % with): the detector's corners sit a
    # fraction of a pixel inside the true ones. 4 mm at 0.22 m bounds that; yaw is not affected.
    np.testing.assert_allclose(obs.translation, centre, atol=0.004)
    assert float(obs.rotation[:, 2] @ rotation[:, 2]) > math.cos(math.radians(4.0))


def test_camera_model_renders_a_layout_and_the_tracker_fuses_it():
    """CameraParams.with_layout: the example bundle on the simulated cup; the tracker with the same layout
    follows a 200 deg turn (every marker passes the camera) and sees two or more markers at once."""
    from tic_tracker.marker_layout import MarkerLayout

    path = Path(__file__).resolve().parents[1] / "config" / "bundle_cup.yaml"
    layout = MarkerLayout.load(path)
    camera = CameraModel(CameraParams().with_layout(layout.to_mapping()))
    tracker = MarkerTracker(TrackerConfig(layout=layout))
    tracker.set_intrinsics(accuracy.camera_intrinsics(camera))
    rng = np.random.default_rng(3)
    yaws = np.radians(np.arange(-60.0, 140.0, 2.5))
    errors, seen = [], []
    for i, yaw in enumerate(yaws):
        obs = tracker.process(cv2.cvtColor(camera.render(float(yaw), 0.0, rng), cv2.COLOR_BGR2GRAY), i / 30)
        assert obs.detected, f"yaw {math.degrees(yaw):.1f}"
        errors.append(abs(obs.yaw - (yaw - yaws[0])))
        seen.append(len(obs.marker_ids))
    # measured: median 0.2 deg, max 1.1 deg; 2-3 markers in 90 % of frames
    assert math.degrees(np.median(errors)) < 0.6 and math.degrees(max(errors)) < 3.0
    assert np.mean(np.array(seen) >= 2) > 0.7


def test_camera_model_single_marker_default_is_the_one_marker_layout():
    """Without markers the camera renders exactly what the one-marker layout at azimuth 0 renders."""
    plain = CameraModel(CameraParams())
    layout = CameraModel(CameraParams(markers=(camera_model.LayoutMarker(7, 0.015, 0.0, 0.0),)))
    for yaw in (0.0, 0.6):
        a = plain.render(yaw, -0.001, np.random.default_rng(1))
        b = layout.render(yaw, -0.001, np.random.default_rng(1))
        np.testing.assert_array_equal(a, b)
