import numpy as np
import pytest

from tic_bringup.rollout import (
    FULL_STATE_NAMES,
    RolloutBuffer,
    RolloutSettings,
    StateAssembler,
    Strategy,
    StreamWatchdog,
)


def test_strategies_follow_the_paper():
    assert Strategy.VISUAL_RL.state_names == ("yaw",) and not Strategy.VISUAL_RL.reactive_enabled
    assert Strategy.VISUO_TACTILE_RL.state_names == FULL_STATE_NAMES
    assert not Strategy.VISUO_TACTILE_RL.reactive_enabled
    assert Strategy.TIC.state_names == FULL_STATE_NAMES and Strategy.TIC.reactive_enabled


def test_state_is_latest_yaw_and_mean_force_of_the_period():
    a = StateAssembler()
    assert not a.ready
    with pytest.raises(RuntimeError, match="tracker"):
        a.sample()
    a.add_object(True, 0.1)
    a.add_tactile([1.0, 2.0, 3.0])
    a.add_tactile([3.0, 2.0, 1.0])
    a.add_tactile([np.nan, 0.0, 0.0])  # rejected, not averaged in
    x, fresh = a.sample()
    np.testing.assert_allclose(x, [0.1, 2.0, 2.0, 2.0])
    assert fresh
    # Marker lost: the yaw is held but flagged as not fresh; no tactile: the last sample is used.
    a.add_object(False, float("nan"))
    x, fresh = a.sample()
    np.testing.assert_allclose(x, [0.1, 3.0, 2.0, 1.0])
    assert not fresh


def test_buffer_shapes_and_learning_data():
    buffer = RolloutBuffer(dt=0.25)
    for t in range(3):
        buffer.add_state([0.1 * t, 1.0, 1.0, 1.0], True, 0.1, t)
        buffer.add_action([0.5, 0.5, 0.5], [0.6, 0.6, 0.6])
    with pytest.raises(RuntimeError, match="3 states for 3 actions"):
        buffer.finish(False)
    buffer.add_state([0.3, 1.0, 1.0, 1.0], True, 0.0, 0)
    record = buffer.finish(False)
    assert record.length == 3 and record.total_reactions == 3
    x, u, x_next = record.learning_data(("yaw",))
    np.testing.assert_allclose(x[:, 0], [0.0, 0.1, 0.2])
    np.testing.assert_allclose(x_next[:, 0], [0.1, 0.2, 0.3])
    assert u.shape == (3, 3) and record.final_yaw == pytest.approx(0.3)


@pytest.mark.parametrize("kwargs,match", [({"dt": 0.0}, "dt"), ({"horizon": 0}, "horizon"),
                                          ({"hold_time": -1.0}, "hold_time")])
def test_settings_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RolloutSettings(**kwargs)


def test_stream_watchdog_names_the_silent_streams_and_their_nodes():
    watchdog = StreamWatchdog(["tactile", "object/state", "reactive/state"], timeout=1.0)
    assert watchdog.silent(100.0) == []                    # nothing expected before a rollout starts
    watchdog.restart(10.0)
    assert watchdog.silent(10.9) == []                     # each stream has one timeout to appear
    watchdog.arrived("tactile", 10.5)
    watchdog.arrived("object/state", 10.8)
    watchdog.arrived("reactive/state", 10.2)
    watchdog.arrived("sim/truth", 10.2)                    # not watched: ignored
    silent = watchdog.silent(11.3)
    assert [name for name, _ in silent] == ["reactive/state"]
    assert silent[0][1] == pytest.approx(1.1)
    text = watchdog.describe(11.7)
    assert text.startswith("no tactile for 1.20 s (timeout 1 s): has the hand driver (hand_driver or sim_hand) "
                           "stopped?; no reactive/state for 1.50 s"), text
    assert text.endswith("; also silent for more than half the timeout: object/state for 0.90 s (from the "
                         "tracker (or the camera feeding it))"), text
    watchdog.arrived("tactile", 11.7)
    watchdog.arrived("reactive/state", 11.7)
    text = watchdog.describe(11.85)                                       # object/state 1.05 s, tactile 0.15 s
    assert text == ("no object/state for 1.05 s (timeout 1 s): has the tracker (or the camera feeding it) stopped?")
    watchdog.arrived("reactive/state", 11.0)                              # 0.85 s: on its way to silence
    text = watchdog.describe(11.85)
    assert text.endswith("; also silent for more than half the timeout: reactive/state for 0.85 s (from "
                         "reactive_node)"), text


def test_stream_watchdog_does_not_count_its_callers_own_stall_as_silence():
    streams = ["tactile", "reactive/state"]
    # The caller checks every 0.05 s; its process then goes unscheduled for 2.5 s (a saturated
    # machine), while both sources go on sending into DDS: not silent, and the stall is reported.
    stalled = StreamWatchdog(streams, timeout=2.0)
    stalled.restart(0.0)
    for t in np.arange(0.05, 1.0001, 0.05):
        stalled.arrived("tactile", t)
        stalled.arrived("reactive/state", t)
        assert stalled.silent(t, 0.05) == []
    assert stalled.silent(3.5, 0.05) == []              # 2.5 s since the last check: 2.45 s credited
    assert stalled.stall_max == pytest.approx(2.45) and stalled.stall_total == pytest.approx(2.45)
    stalled.arrived("tactile", 3.5)                       # the queued messages come in after the check
    stalled.arrived("reactive/state", 3.5)
    assert stalled.silent(3.55, 0.05) == []
    # Without the period (the old rule) the same stall is taken for two dead sources.
    old_rule = StreamWatchdog(streams, timeout=2.0)
    old_rule.restart(0.0)
    old_rule.arrived("tactile", 1.0)
    old_rule.arrived("reactive/state", 1.0)
    assert [name for name, _ in old_rule.silent(3.5)] == streams
    # A source that really stops is still found: one timeout after its last message, plus the
    # caller's own stall (1 s, once), and only that source.
    dead = StreamWatchdog(streams, timeout=2.0)
    dead.restart(0.0)
    now, found = 0.0, None
    for check in range(1, 200):
        now += 0.05 + (1.0 if check == 40 else 0.0)       # the 40th check comes 1 s late
        if now < 1.0:
            dead.arrived("tactile", now)                  # the hand stops sending at 1 s
        dead.arrived("reactive/state", now)
        silent = dead.silent(now, 0.05)
        if silent:
            found = (now, silent)
            break
    assert found is not None
    assert [name for name, _ in found[1]] == ["tactile"]
    assert 0.95 + 2.0 + 1.0 < found[0] <= 0.95 + 2.0 + 1.0 + 0.1   # last message + timeout + the stall


def test_stream_watchdog_rejects_unknown_streams_and_bad_timeouts():
    with pytest.raises(ValueError, match="unknown streams \\['camera'\\]"):
        StreamWatchdog(["tactile", "camera"], timeout=1.0)
    with pytest.raises(ValueError, match="must be > 0"):
        StreamWatchdog(["tactile"], timeout=0.0)


def test_measured_transitions_follow_the_detection_flags():
    buffer = RolloutBuffer(0.25)
    for step, detected in enumerate([False, True, False, True]):   # step 0 need not be flagged
        buffer.add_state(np.array([0.1 * step, 1.0, 1.0, 1.0]), detected, 0.0, 0)
        if step:
            buffer.add_action(np.full(3, 0.5), np.full(3, 0.5))
    record = buffer.finish(slipped=False)
    np.testing.assert_array_equal(record.measured_transitions(), [True, False, True])
    assert record.final_yaw_seen
    record.yaw_detected[-1] = False
    assert not record.final_yaw_seen
    record.yaw_detected = np.ones(2, dtype=bool)                   # flags missing or of the wrong length
    np.testing.assert_array_equal(record.measured_transitions(), [True, True, True])
