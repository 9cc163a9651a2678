"""The tracker on frames of the independent ray-cast renderer (raycast_renderer.py): the fast subset of
the accuracy suite (bench/bench_tracker_accuracy.py runs the whole of it and prints the figures).

Oracle: the renderer's true yaw. The renderer shares no code with the tracker or the simulator's
camera_model: its own camera pose (tilt, roll), lens inversion, ray-cylinder hits and marker cells.
Bounds: measured values (in each test's docstring) with headroom for other seeds; they fail on a
mirror lock-in (errors of 10-40 deg), a lost cylinder model (a bias of several deg), or a broken bundle.
"""

import importlib.util
import itertools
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


def test_duplicate_id_in_view_is_resolved_by_the_body_and_the_others_still_track():
    """A second print of id 10 glued 4 cm below its place: the copy that fits the other markers' body is
    used, the other rejected (counted); the yaw matches the truth; a lone duplicated marker gives no pose
    at all (nothing to tell the copies apart)."""
    layout = suite.ring_layout(0.035)
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    spare = rr.Marker(10, 0.015, 0.0, -0.03)   # a second print of id 10, below the bundle
    renderer = rr.RaycastRenderer(rr.Scene(distance=0.25, tilt_deg=10.0, body_height=0.09), markers + [spare])
    # The full frame every time (roi_margin_px 0): both copies are seen in every frame.
    tracker = MarkerTracker(TrackerConfig(layout=layout, roi_margin_px=0.0))
    tracker.set_intrinsics(_intrinsics(renderer.lens))
    yaws = np.radians([-10.0, -8.0, -6.0, -4.0])
    frames = [renderer.render(float(yaw), 0.0) for yaw in yaws]
    first = None
    for i, (yaw, grey) in enumerate(zip(yaws, frames, strict=True)):
        obs = tracker.process(grey, i / 30)
        assert obs.detected and obs.duplicate_ids == (10,)
        first = yaw if first is None else first
        assert math.degrees(abs(obs.yaw - (yaw - first))) < 1.0
    assert tracker.rejected_markers >= 3   # the misplaced copy, in every frame after the reference
    # With the search box (the default) the first frame is searched whole and resolves the copies as
    # above; later frames are searched in the box of the layout, which the copy 4 cm below is outside of.
    boxed = MarkerTracker(TrackerConfig(layout=layout))
    boxed.set_intrinsics(_intrinsics(renderer.lens))
    for i, (yaw, grey) in enumerate(zip(yaws, frames, strict=True)):
        obs = boxed.process(grey, i / 30)
        assert obs.detected and obs.duplicate_ids == ((10,) if i == 0 else ())
        assert math.degrees(abs(obs.yaw - (yaw - first))) < 1.0

    lone = MarkerLayout("DICT_4X4_50", 0.035, (MarkerSpec(10, 0.015, 0.0),))
    twice = rr.RaycastRenderer(rr.Scene(distance=0.25, body_height=0.09), [rr.Marker(10, 0.015, 0.0), spare])
    single = MarkerTracker(TrackerConfig(layout=lone))
    single.set_intrinsics(_intrinsics(twice.lens))
    obs = single.process(twice.render(math.radians(-11.0), 0.0), 0.0)
    assert obs.status is DetectionStatus.DUPLICATE_ID and not obs.detected and math.isnan(obs.yaw)


@pytest.mark.parametrize("distance", [0.35, 0.5])
def test_turn_away_from_the_frontal_view_is_not_published_with_the_wrong_sign(distance):
    """The issue's failure: a single marker facing the camera at the grasp, the object turning 0 -> -25
    deg, published as 0 -> +29.7 deg and never flagged. Here (0.5 deg/frame, noise 3 + blur 0.8)
    beyond 5 deg of turn every frame's error is under 10 deg, or the frame is flagged ambiguous with a
    yaw_std that reaches the truth (2 sigma)."""
    r = suite.run_sequence(suite.Sequence(distance, 0.0, 0.0, 0.035, "noise3_blur0.8", False, 0.0, -25.0, -0.5,
                                          facing_deg=0.0))
    assert np.mean(r.detected) > 0.7   # 15 mm at 0.5 m behind blur 0.8: the detector loses ~20 %
    for truth, e, s_, amb in zip(r.yaw_true_deg, r.error_deg, r.std_deg, r.ambiguous, strict=True):
        if np.isfinite(e) and truth < -5.0:
            assert (amb and abs(e) <= 2 * s_) or abs(e) < 10.0, (truth, e, s_, amb)


def _object_run(case, distance, sampling, obj="cup", step=5.0, overrides=None):
    lo, hi = suite.TASK_RANGE_DEG[obj]
    return suite.run_sequence(suite.Sequence(distance, 20.0, 10.0, suite.object_layout(obj).cylinder_radius,
                                             "noise3_blur0.8_jpeg50", True, lo - 30.0, hi + 30.0, step,
                                             obj=obj, sampling=sampling, case=case), overrides)


def test_far_steep_view_of_the_ring_keeps_its_yaw():
    """Both object files' rings at 0.5 m, looked down on at 35 deg (roll -10), noisy JPEG, point and area
    sampled, the task range plus 30 deg each side at 2.5 deg a frame: 15 mm markers of 18 px, 3 px a cell,
    foreshortened by the tilt and the cylinder, where OpenCV's default bit sampling (4 px a cell) and
    threshold windows (3, 13, 23 px) lost them. Measured (the tracker's detector parameters, marker_pose.py):
    yaw in 201 of 204 frames (98.5 %), 8.5 % flagged, none more than 10 deg off unflagged; with OpenCV's
    defaults 185 of 204 (90.7 %) and 35 % flagged, which fails both bounds."""
    runs = []
    for obj, sampling in itertools.product(("cup", "bottle"), (1, 3)):
        lo, hi = suite.TASK_RANGE_DEG[obj]
        runs.append(suite.run_sequence(suite.Sequence(0.5, 35.0, -10.0, suite.object_layout(obj).cylinder_radius,
                                                      "noise3_blur0.8_jpeg50", True, lo - 30.0, hi + 30.0, 2.5,
                                                      obj=obj, sampling=sampling)))
    s = suite.summary(runs)
    assert s["unflagged_over_10"] == 0, s
    assert s["detected"] >= 0.96, s
    assert s["ambiguous"] <= 0.20, s


@pytest.mark.parametrize(("case", "distance", "sampling"), [
    ("fingers", 0.25, 1), ("spare", 0.25, 3), ("spoilt_reference", 0.35, 1), ("spoilt_reference", 0.25, 3),
])
def test_bad_cases_are_never_confidently_wrong(case, distance, sampling):
    """The object file's ring (cup) with fingers over the markers, a flat spare print of a ring id in view
    (rejected by the body's geometry, counted), a finger along a marker's edge at the reference frame.
    No unflagged frame more than 10 deg off; the spare print is rejected whenever it decodes. Measured
    (bench/bench_tracker_accuracy.py, 2.5 deg steps): none over 10 deg in any bad case. The print lies
    6 cm beside the object, outside the search box of later frames: it is searched for in the full
    frame too (roi_margin_px 0), where it is in view all along and must be rejected."""
    runs = [_object_run(case, distance, sampling)]
    if case == "spare":
        runs.append(_object_run(case, distance, sampling, overrides={"roi_margin_px": 0.0}))
    for r in runs:
        s = suite.summary([r])
        assert s["unflagged_over_10"] == 0, s
        if case == "spare":
            assert s["p95_free"] <= 2.0, s
    if case == "spare":
        assert suite.summary(runs[1:])["rejected"] >= 5   # in view all along: rejected, not used


def test_lone_spare_print_is_rejected_when_the_object_is_hidden():
    """A flat spare print of id 12 on the table and, after the reference, a hand over the whole object:
    the print is then the only marker in view, alone of its id, and is rejected (INCONSISTENT, its id in
    rejected_ids), never published as the object (the issue's 563 frames up to 188 deg off)."""
    layout = suite.object_layout("cup")
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    renderer = rr.RaycastRenderer(rr.Scene(distance=0.25, tilt_deg=25.0, roll_deg=5.0, radius=layout.cylinder_radius,
                                           body_height=0.06), markers,
                                  spare=rr.SparePrint(12, 0.015, centre=(-0.06, 0.045, -0.035), turn=0.4))
    tracker = MarkerTracker(TrackerConfig(layout=layout))
    tracker.set_intrinsics(_intrinsics(renderer.lens))
    offset = -math.radians(suite.GRASP_FACING_DEG["cup"])
    hand = (rr.Finger(0.0, 0.0, 0.2, 0.0, 0.2),)   # covers every marker of the object
    statuses = []
    for i in range(12):
        yaw = math.radians(2.0 * i)
        obs = tracker.process(renderer.render(yaw, offset, fingers=hand if i >= 4 else ()), i / 30)
        statuses.append(obs.status)
        if i >= 4:
            assert not obs.detected and math.isnan(obs.yaw)
            if obs.status is DetectionStatus.INCONSISTENT:
                assert 12 in obs.rejected_ids
    assert statuses[0] is DetectionStatus.DETECTED
    assert statuses[4:].count(DetectionStatus.INCONSISTENT) >= 6, statuses


def test_yaw_std_is_calibrated_on_point_and_area_sampled_frames():
    """Coverage of yaw_std over the unflagged frames of the object files' rings (cup and bottle, 0.25 and
    0.5 m, tilt 20, roll +10, noise + blur + JPEG q50, point- and area-sampled, the task range +-30 deg
    in 5 deg steps; 8 sequences, about 200 frames): |error| <= k yaw_std for k = 1, 2, 3 (a normal:
    68.3 / 95.4 / 99.7 %). Bounds: 1 sigma 60-93 %, 2 sigma >= 93 %, 3 sigma >= 98 %, and the median of
    |error| / yaw_std 0.3-0.9 (a normal: 0.674). Measured on these frames: 86.4 / 100 / 100 %, median
    0.53; with the yaw_std before (the foreshortening floor of the most frontal marker set it in every
    multi-marker frame) 99.5 / 100 / 100 %, median 0.32: too wide, which the 93 % bound rejects. Without
    the per-marker corner shift: 77.7 / 98.1 / 100 %, median 0.64 (and 53 / 80 / 98 % in the suite's
    spare-print case). docs/tracker.md, "yaw_std calibration", has the whole suite."""
    ratios = []
    for obj, distance, sampling in itertools.product(("cup", "bottle"), (0.25, 0.5), (1, 3)):
        r = _object_run("", distance, sampling, obj=obj)
        free = r.detected & ~r.ambiguous
        ratios.append(np.abs(r.error_deg[free]) / r.std_deg[free])
    z = np.concatenate(ratios)
    assert z.size >= 150, z.size
    coverage = [float(np.mean(z <= k)) for k in (1, 2, 3)]
    assert 0.60 <= coverage[0] <= 0.93, coverage
    assert coverage[1] >= 0.93 and coverage[2] >= 0.98, coverage
    assert 0.3 <= float(np.median(z)) <= 0.9, (float(np.median(z)), coverage)


def test_search_box_finds_what_the_full_frame_finds_and_falls_back_when_the_object_leaves_it():
    """Detection in the box of the layout projected at the last pose (roi_margin_px) against the full
    frame on the same frames (cup file's ring, 0.25 and 0.5 m, noise + blur + JPEG, yaw -30..+100 in
    5 deg steps): the same frames detected, the same markers in the fit in at least 97 % of frames
    (measured: all but one of 186 frames of three sequences, where the box found one marker more), yaws
    within 0.05 deg where the markers agree. An object that jumps out of the box (the frame shifted by
    160 px) is found by the full-frame fallback in the same frame."""
    layout = suite.object_layout("cup")
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    offset = -math.radians(suite.GRASP_FACING_DEG["cup"])
    for distance in (0.25, 0.5):
        renderer = rr.RaycastRenderer(rr.Scene(distance=distance, tilt_deg=20.0, roll_deg=10.0,
                                               radius=layout.cylinder_radius, body_height=0.06, supersampling=1),
                                      markers)
        rng = np.random.default_rng(5)
        frames = [renderer.render(math.radians(y), offset, 0.0, suite.IMAGING["noise3_blur0.8_jpeg50"], rng)
                  for y in np.arange(-30.0, 101.0, 5.0)]
        full = MarkerTracker(TrackerConfig(layout=layout, roi_margin_px=0.0))
        boxed = MarkerTracker(TrackerConfig(layout=layout))
        for t in (full, boxed):
            t.set_intrinsics(_intrinsics(renderer.lens))
        same = 0
        for i, grey in enumerate(frames):
            a, b = full.process(grey, i / 30), boxed.process(grey, i / 30)
            assert a.detected == b.detected
            if a.marker_ids == b.marker_ids:
                same += 1
                if a.detected:
                    assert math.degrees(abs(a.yaw - b.yaw)) < 0.05
        assert boxed._roi is not None   # the box was in use
        assert same >= 0.97 * len(frames), (distance, same, len(frames))
    jumped = np.roll(frames[-1], 160, axis=1)
    obs = boxed.process(jumped, len(frames) / 30)
    assert len(obs.marker_ids) + len(obs.rejected_ids) >= 2, obs   # found, wherever the pose then goes


def test_renderer_true_corners_match_the_detected_ones():
    """The renderer's own forward lens model (true_corners) against the detector on a clean area-sampled
    frame: the corner error is the detector's sub-pixel error (measured RMS 0.3 px, p99 1.3 px,
    bench/tracker_corner_error.py), not a convention mismatch (a swapped corner or a mirrored azimuth
    would be 10-40 px off)."""
    layout = suite.object_layout("cup")
    markers = [rr.Marker(m.marker_id, m.side, m.azimuth, m.height) for m in layout.markers]
    renderer = rr.RaycastRenderer(rr.Scene(distance=0.25, tilt_deg=20.0, roll_deg=10.0, radius=layout.cylinder_radius,
                                           body_height=0.06), markers)
    tracker = MarkerTracker(TrackerConfig(layout=layout))
    errors = []
    for yaw in np.radians([-20.0, 5.0, 40.0]):
        truth = renderer.true_corners(float(yaw), 0.0)
        found, _ = tracker._find_markers(renderer.render(float(yaw), 0.0))
        assert len(found) >= 2
        for marker_id, corners in found.items():
            errors.append(corners - truth[marker_id])
    errors = np.abs(np.concatenate(errors))
    assert errors.max() < 2.0 and math.sqrt(np.mean(errors ** 2)) < 0.6, errors
