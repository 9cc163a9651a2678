"""The tracker on frames of the independent ray-cast renderer (raycast_renderer.py): the fast subset of
the accuracy suite (bench/bench_tracker_accuracy.py runs the whole of it and prints the figures).

Oracle: the renderer's true yaw. The renderer shares no code with the tracker or the simulator's
camera_model: its own camera pose (tilt, roll), lens inversion, ray-cylinder hits and marker cells.
Bounds: measured values (in each test's docstring) with headroom for other seeds; they fail on a
mirror lock-in (errors of 10-40 deg), a lost cylinder model (a bias of several deg), or a broken bundle.
"""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from tic_tracker.marker_layout import MarkerLayout, MarkerSpec
from tic_tracker.marker_pose import CameraIntrinsics, DetectionStatus, MarkerTracker, TrackerConfig


def _load(name):
    key = f"tic_tracker_test_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, Path(__file__).with_name(f"{name}.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]


suite = _load("accuracy_suite")
rr = suite.rr


def _check(result, median_max, p95_max, given_min):
    s = suite.summary([result])
    assert s["unflagged_over_10"] == 0, s
    assert s["detected"] >= given_min, s
    assert s["median"] <= median_max, s
    assert s["p95"] <= p95_max, s
    return s


def test_single_marker_noisy_jpeg_tilted_near():
    """0.25 m, tilt 20, roll +5, R 35 mm, noise 3 + blur 0.8 + JPEG q50, yaw 0..70 in 2.5 deg steps.
    Measured (1 deg steps): median 0.28 deg, p95 0.96 deg, 95.8 % of frames with a yaw (the first
    frames are 35 deg + tilt off the camera)."""
    r = suite.run_sequence(suite.Sequence(0.25, 20.0, 5.0, 0.035, "noise3_blur0.8_jpeg50", False, 0.0, 70.0, 2.5))
    _check(r, 0.8, 2.5, 0.9)


def test_single_marker_far_never_confidently_wrong():
    """0.5 m, frontal camera, clean: the 15 mm marker is 18 px and each frame's yaw scatters by 2-4 deg;
    the frames near the frontal view are flagged ambiguous with a yaw_std that covers their error.
    Measured: median 5 deg: a single marker is NOT good enough at 0.5 m (docs/tracker.md)."""
    r = suite.run_sequence(suite.Sequence(0.5, 0.0, 0.0, 0.035, "clean", False, 0.0, 70.0, 2.5))
    s = suite.summary([r])
    assert s["unflagged_over_10"] == 0, s
    flagged = r.ambiguous & r.detected
    assert np.all(np.abs(r.error_deg[flagged]) <= 2.0 * r.std_deg[flagged] + 1.0)


@pytest.mark.parametrize(("distance", "tilt", "roll", "radius", "imaging", "median_max", "p95_max"), [
    (0.25, 20.0, -10.0, 0.035, "noise3_blur0.8_jpeg50", 0.5, 1.5),
    (0.50, 35.0, 10.0, 0.050, "noise3_blur0.8", 1.2, 3.0),
])
def test_bundle_accuracy_and_coverage(distance, tilt, roll, radius, imaging, median_max, p95_max):
    """The 16-marker bundle over -60..+130 deg in 5 deg steps (150 deg/s, under max_turn_rate).
    Measured: 0.25 m median 0.3 deg, p95 1.1 deg, yaw in 100 % of frames; 0.5 m tilt 35: median
    0.8 deg, p95 2.0 deg, 96 % (re-measured for the 16-marker bundle in docs/tracker.md)."""
    r = suite.run_sequence(suite.Sequence(distance, tilt, roll, radius, imaging, True, -60.0, 130.0, 5.0))
    _check(r, median_max, p95_max, 1.0 if distance < 0.3 else 0.9)


def _intrinsics(lens):
    return CameraIntrinsics(k=lens.k, d=np.array(lens.dist), width=lens.width, height=lens.height)


def test_duplicate_id_in_view_is_rejected_and_the_others_still_track():
    """A spare print of id 10 below the bundle: id 10 is never used (neither copy), the pose comes from
    the other markers and matches the truth; a lone duplicated marker gives no pose at all."""
    layout = suite.ring_layout(0.035)
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    spare = rr.Marker(10, 0.015, 0.0, -0.03)   # a second print of id 10, below the bundle
    renderer = rr.RaycastRenderer(rr.Scene(distance=0.25, tilt_deg=10.0, body_height=0.09), markers + [spare])
    tracker = MarkerTracker(TrackerConfig(layout=layout))
    tracker.set_intrinsics(_intrinsics(renderer.lens))
    yaws = np.radians([-10.0, -8.0, -6.0, -4.0])
    first = None
    for i, yaw in enumerate(yaws):
        obs = tracker.process(renderer.render(float(yaw), 0.0), i / 30)
        assert obs.detected and obs.duplicate_ids == (10,) and 10 not in obs.marker_ids
        first = yaw if first is None else first
        assert math.degrees(abs(obs.yaw - (yaw - first))) < 1.0

    lone = MarkerLayout("DICT_4X4_50", 0.035, (MarkerSpec(10, 0.015, 0.0),))
    twice = rr.RaycastRenderer(rr.Scene(distance=0.25, body_height=0.09), [rr.Marker(10, 0.015, 0.0), spare])
    single = MarkerTracker(TrackerConfig(layout=lone))
    single.set_intrinsics(_intrinsics(twice.lens))
    obs = single.process(twice.render(math.radians(-11.0), 0.0), 0.0)
    assert obs.status is DetectionStatus.DUPLICATE_ID and not obs.detected and math.isnan(obs.yaw)
