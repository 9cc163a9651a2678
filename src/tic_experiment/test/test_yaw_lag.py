"""yaw_lag against a signal whose staleness is known in closed form."""

import math

import numpy as np
import pytest

from tic_experiment.yaw_lag import tick_bursts, yaw_error_stats, yaw_errors


def test_a_stale_yaw_is_wrong_by_rate_times_age():
    # Truth turns at 100 deg/s for 1 s, then stands still; the tracker reports the yaw 40 ms late.
    # Oracle: while turning the error is exactly 100 deg/s * 0.04 s = 4 deg; once still (after the
    # tracker has caught up) it is 0.
    rate = math.radians(100.0)
    truth_t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    truth_yaw = rate * np.minimum(truth_t, 1.0)
    truth_rate = np.where(truth_t < 1.0, rate, 0.0)
    tracker_t = np.arange(0.1, 1.9, 1.0 / 30.0)
    tracker_yaw = rate * np.minimum(tracker_t - 0.04, 1.0)
    error, turning = yaw_errors(tracker_t, tracker_yaw, truth_t, truth_yaw, truth_rate)
    assert turning.any() and (~turning).any()
    np.testing.assert_allclose(error[tracker_t < 0.99], 4.0, atol=1e-9)
    np.testing.assert_allclose(error[tracker_t > 1.05], 0.0, atol=1e-9)
    stats = yaw_error_stats(error, turning)
    assert stats.n == tracker_t.size
    assert stats.turning_median_deg == pytest.approx(4.0, abs=1e-9)


def test_messages_outside_the_truth_span_are_left_out_and_bad_truth_is_refused():
    truth_t = np.array([1.0, 2.0])
    error, turning = yaw_errors([0.5, 1.5, 2.5], [0.0, 0.0, 0.0], truth_t, [0.0, 1.0], [1.0, 1.0])
    assert error.size == 1 and error[0] == pytest.approx(math.degrees(0.5))
    with pytest.raises(ValueError):
        yaw_errors([1.0], [0.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0])
    assert math.isnan(yaw_error_stats(np.array([1.0]), np.array([False])).turning_median_deg)


def test_tick_bursts_counts_samples_published_together():
    # Bursts of 3, 1 and 4 ticks 0.1 ms apart, the bursts 40 ms apart: sizes exactly 3, 1, 4.
    times = np.r_[0.0, 1e-4, 2e-4, 0.04, 0.08, 0.0801, 0.0802, 0.0803]
    np.testing.assert_array_equal(tick_bursts(times), [3, 1, 4])
    # Evenly paced 100 Hz ticks are bursts of one.
    np.testing.assert_array_equal(tick_bursts(np.arange(0, 1, 0.01)), np.ones(100))
    assert tick_bursts([]).size == 0


def test_recorded_state_ages_are_log_time_minus_the_frame_stamp(tmp_path):
    # A recording written with the mcap library's own writer (not the project's): ObjectState messages
    # stamped at t and logged at t + age, ages known exactly (to the nanosecond of the log time).
    pytest.importorskip("rclpy")
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message

    from tic_experiment.yaw_lag import read_recording
    from tic_msgs.msg import ObjectState

    ages_ns = [5_000_000, 93_000_000, 173_000_000]
    path = tmp_path / "ages.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("tic_msgs/msg/ObjectState", "ros2msg", b"")
        channel = writer.register_channel("/object/state", "cdr", schema)
        for k, age in enumerate(ages_ns):
            msg = ObjectState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k, 250_000_000
            stamp_ns = (100 + k) * 1_000_000_000 + 250_000_000
            writer.add_message(channel, log_time=stamp_ns + age, data=serialize_message(msg), publish_time=stamp_ns)
        writer.finish()
    np.testing.assert_allclose(read_recording(str(path))[5], np.array(ages_ns) * 1e-9, atol=1e-6)


def test_the_age_at_a_step_is_from_the_newest_state_logged_before_it():
    from tic_experiment.yaw_lag import ages_at_steps

    state_t = np.array([1.00, 1.05, 1.10])         # logged
    stamps = np.array([0.93, 0.99, 1.02])          # their frames' exposure
    steps = np.array([0.90, 1.00, 1.07, 1.10, 2.0])
    ages = ages_at_steps(steps, state_t, stamps)
    assert np.isnan(ages[0])                        # nothing logged yet
    np.testing.assert_allclose(ages[1:], [1.00 - 0.93, 1.07 - 0.99, 1.10 - 1.02, 2.0 - 1.02], atol=1e-12)
    with pytest.raises(ValueError, match="sorted"):
        ages_at_steps(steps, state_t[::-1], stamps)
