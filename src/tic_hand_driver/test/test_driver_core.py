"""HandDriverCore with a fake clock: activation, staleness, faults, bad commands, drops; plain pytest."""

import numpy as np
import pytest

from tic_hand_driver import artichoke as ak
from tic_hand_driver import fsr_board
from tic_hand_driver.driver_core import (
    CommandVerdict,
    CoreConfig,
    HandDriverCore,
    HandStatus,
    Level,
    ResetOutcome,
)
from tic_hand_driver.fsr_calibration import FsrCalibration
from tic_hand_driver.protocol import LineFault
from tic_hand_driver.serial_link import Fault

RAW = "300,400,500,600,700"


class Rig:
    """A core brought to streaming on a fake clock, with both streams fed by hand."""

    def __init__(self, **config):
        cfg = dict(stale_timeout=0.25, fault_timeout=1.0, drop_confirm_time=0.5, log_throttle=1.0)
        cfg.update(config)
        self.logs = []
        self.map = ak.StrokeMap((0, 1, 2), (10, 10, 10), (90, 90, 90))
        self.cal = FsrCalibration.default()
        self.core = HandDriverCore(CoreConfig(**cfg), self.map, self.cal,
                                   lambda level, msg: self.logs.append((level, msg)))
        self.t = 0.0
        self.board_ms = 0
        self.board_rate = 1.0
        self.core.on_hand_link(True, "open", self.t)
        self.core.on_fsr_link(True, "open", self.t)
        self.hand(["Open Bionics - Artichoke V1.10"])
        self.advance(0.4)                                   # quiet after the banner
        assert self.written == [ak.RESEARCH_TOGGLE]
        self.hand(["Research mode 1 toggled ON", RAW])
        self.fsr([1.0, 1.0, 1.0])
        assert self.core.session.streaming

    def hand(self, lines):
        out, samples = [], []
        for line in lines:
            o, s = self.core.on_hand_line(line, self.t)
            out += o
            samples.append(s)
        return out, samples

    def fsr(self, force, raw_line=None):
        # the board's millis() runs with the host clock (board_rate 1), or slow/fast
        self.board_ms = int(round(self.t * 1000 * self.board_rate)) + 5000
        if raw_line is None:
            counts = np.rint(self.cal.newtons_to_counts(np.asarray(force, dtype=float))).astype(int)
            raw_line = fsr_board.format_sample(self.board_ms, counts)
        line = raw_line
        return self.core.on_fsr_line(line, self.t)

    def advance(self, dt, hand_lines=True, fsr_force=(1.0, 1.0, 1.0), step=0.01):
        """Move the fake clock; streams keep arriving unless switched off; returns ticks' output."""
        self.written = []
        end = self.t + dt
        while self.t < end - 1e-12:
            self.t = round(self.t + step, 9)
            if hand_lines and self.core.session.streaming:
                self.hand([RAW])
            if fsr_force is not None:
                self.fsr(fsr_force)
            self.written += self.core.tick(self.t)
        return self.written

    def messages(self, level=None):
        return [m for lv, m in self.logs if level is None or lv == level]


def test_activation_sends_the_measured_position_first():
    rig = Rig()
    out = rig.advance(0.1)
    expected_p = rig.map.raw_to_position(np.array([300, 400, 500, 600, 700]))
    assert sorted(out) == sorted(ak.encode_finger_command(i, int(p), 200) for i, p in enumerate(expected_p))
    assert rig.core.status(rig.t).status is HandStatus.OK


def test_finger_lines_spaced_by_the_command_period():
    rig = Rig(command_period=0.02)
    rig.advance(0.1)
    rig.core.on_command([0.5, 0.25, 1.0], rig.t)
    first = rig.core.send_due(rig.t)                  # a new command goes out at once ...
    assert len(first) == 1
    assert rig.core.send_due(rig.t + 0.019) == []     # ... but never closer than the period to the last
    assert len(rig.core.send_due(rig.t + 0.021)) == 1


def test_command_forwarded_one_finger_per_line():
    rig = Rig()
    rig.advance(0.1)
    assert rig.core.on_command([0.5, 0.25, 1.0], rig.t) is CommandVerdict.FORWARDED
    out = rig.advance(0.1)
    assert sorted(out) == ["F0 P50 S200", "F1 P30 S200", "F2 P90 S200"]


@pytest.mark.parametrize("stroke, verdict", [
    ([0.5, np.nan, 0.5], CommandVerdict.REJECTED_NOT_FINITE),
    ([0.5, np.inf, 0.5], CommandVerdict.REJECTED_NOT_FINITE),
    ([0.5, 1.2, 0.5], CommandVerdict.REJECTED_OUT_OF_RANGE),
    ([-0.01, 0.5, 0.5], CommandVerdict.REJECTED_OUT_OF_RANGE),
    ([0.5, 0.5], CommandVerdict.REJECTED_SHAPE),
])
def test_bad_command_rejected_and_last_safe_command_kept(stroke, verdict):
    rig = Rig()
    rig.advance(0.1)
    rig.core.on_command([0.4, 0.4, 0.4], rig.t)
    rig.advance(0.1)
    assert rig.core.on_command(stroke, rig.t) is verdict
    assert rig.advance(0.1) == []                                  # nothing new goes out
    assert rig.core.commanded() == pytest.approx([0.4, 0.4, 0.4], abs=0.01)
    assert any("rejected" in m and "keeping [0.4, 0.4, 0.4]" in m for m in rig.messages(Level.WARN))


def test_stale_hand_stream_holds_commands_then_faults_with_one_estop():
    rig = Rig()
    rig.advance(0.1)
    out = rig.advance(0.3, hand_lines=False)
    assert rig.core.status(rig.t).status is HandStatus.STALE
    assert "no finger positions" in rig.core.status(rig.t).message
    assert rig.core.on_command([0.9, 0.9, 0.9], rig.t) is CommandVerdict.HELD
    out += rig.advance(0.8, hand_lines=False)
    assert out.count(ak.EMERGENCY_STOP) == 1 and all(not o.startswith("F") for o in out)
    assert rig.core.status(rig.t).status is HandStatus.FAULT
    # positions come back: still FAULT (latched) until an operator confirms
    rig.advance(0.1)
    assert rig.core.status(rig.t).status is HandStatus.FAULT
    assert rig.core.reset_grasp(False, rig.t)[0] is ResetOutcome.REFUSED_FAULT
    assert rig.core.reset_grasp(True, rig.t)[0] is ResetOutcome.REGISTERED
    assert rig.core.status(rig.t).status is HandStatus.OK


def test_stale_tactile_holds_commands_and_resume_restores():
    rig = Rig()
    rig.advance(0.1)
    rig.advance(0.3, fsr_force=None)
    status = rig.core.status(rig.t)
    assert status.status is HandStatus.STALE and "FSR board" in status.message
    assert rig.core.on_command([0.8, 0.8, 0.8], rig.t) is CommandVerdict.HELD
    rig.advance(0.1)
    assert rig.core.on_command([0.8, 0.8, 0.8], rig.t) is CommandVerdict.FORWARDED


def test_resume_after_stale_reactivates_from_the_measured_state():
    rig = Rig()
    rig.advance(0.1)
    rig.core.on_command([0.9, 0.9, 0.9], rig.t)
    rig.advance(0.3, hand_lines=False)                   # stale before the target was all sent
    out = rig.advance(0.1)
    held = rig.map.raw_to_position(np.array([300, 400, 500, 600, 700]))
    assert sorted(out) == sorted(ak.encode_finger_command(i, int(p), 200) for i, p in enumerate(held))


def test_disconnect_reports_and_reconnect_handshakes_again():
    rig = Rig()
    rig.advance(0.1)
    rig.core.on_hand_link(False, "/dev/x lost: [Errno 5]", rig.t)
    assert rig.core.status(rig.t).status is HandStatus.DISCONNECTED
    assert rig.core.on_command([0.5, 0.5, 0.5], rig.t) is CommandVerdict.HELD
    assert rig.advance(5.0, hand_lines=False) == []      # no "?" or A5 written into a closed port
    rig.core.on_hand_link(True, "open", rig.t)
    assert rig.core.session.state is ak.SessionState.WAIT_BANNER


def test_bad_lines_counted_and_logged_throttled():
    rig = Rig()
    for _ in range(50):
        rig.hand(["1,2,3"])
        rig.fsr(None, raw_line="12,1,2,3*00")
    rig.core.on_fsr_fault(Fault(LineFault.GARBAGE, "b'\\xff'"), rig.t)
    assert rig.core.hand.rejected == {LineFault.WRONG_FIELD_COUNT: 50}
    assert rig.core.fsr.rejected == {LineFault.BAD_CHECKSUM: 50, LineFault.GARBAGE: 1}
    warns = rig.messages(Level.WARN)
    assert len(warns) == 3                                # one per kind within the throttle period
    rig.t += 1.5
    rig.hand(["1,2,3"])
    assert "(49 more since the last report)" in rig.messages(Level.WARN)[-1]


def test_tactile_conversion_and_saturation_flag():
    rig = Rig()
    sample, _ = rig.fsr([2.0, 0.05, 1.0])
    assert sample.force == pytest.approx([2.0, 0.0, 1.0], rel=0.02, abs=1e-9)
    sample, _ = rig.core.on_fsr_line(fsr_board.format_sample(10, [1023, 500, 0]), rig.t)
    assert sample.valid.tolist() == [False, True, True]


def test_drop_detected_after_contact_and_reset_refused_until_confirmed():
    rig = Rig()
    rig.advance(0.1)
    assert rig.core.reset_grasp(False, rig.t)[0] is ResetOutcome.REGISTERED
    lower, upper = rig.core.bounds
    g = rig.core.grasp_stroke
    assert g == pytest.approx(rig.core.measured)                              # the hold, as measured
    assert lower == pytest.approx(np.clip(g - 0.24, 0, 1)) and upper == pytest.approx(np.minimum(lower + 0.55, 1))
    rig.advance(0.1)                                     # holding the object: contact seen
    rig.advance(0.3, fsr_force=(0.05, 0.0, 0.02))        # released, not long enough yet
    assert not rig.core.drop.dropped
    rig.advance(0.3, fsr_force=(0.05, 0.0, 0.02))
    assert rig.core.drop.dropped
    assert any("DROP detected" in m for m in rig.messages(Level.ERROR))
    outcome, message = rig.core.reset_grasp(False, rig.t)
    assert outcome is ResetOutcome.REFUSED_DROPPED and "operator_confirmed=true" in message
    rig.advance(0.05, fsr_force=(1.5, 1.5, 1.5))         # the operator puts the object back
    assert rig.core.reset_grasp(True, rig.t)[0] is ResetOutcome.REGISTERED
    assert not rig.core.drop.dropped


def test_registering_needs_contact_on_every_fingertip():
    rig = Rig()
    rig.advance(0.1, fsr_force=(1.0, 0.0, 1.0))         # the index finger is off the object
    outcome, message = rig.core.reset_grasp(False, rig.t)
    assert outcome is ResetOutcome.REFUSED_NO_CONTACT and "forces [1.0, 0.0, 1.0] N" in message
    assert rig.core.bounds is None
    rig.advance(0.3, fsr_force=None)                     # no tactile at all
    assert rig.core.reset_grasp(True, rig.t)[0] is ResetOutcome.REFUSED_NO_CONTACT


def test_no_drop_without_contact_since_reset_and_second_reset_returns_to_grasp():
    rig = Rig()
    rig.advance(0.1)
    assert rig.core.reset_grasp(False, rig.t)[0] is ResetOutcome.REGISTERED
    rig.advance(0.1, fsr_force=(0.0, 0.0, 0.0))
    rig.core.reset_grasp(False, rig.t)                   # re-arms: contact must be seen again
    rig.advance(1.0, fsr_force=(0.0, 0.0, 0.0))
    assert not rig.core.drop.dropped
    grasp = rig.core.grasp_stroke.copy()
    rig.core.on_command([0.9, 0.9, 0.9], rig.t)
    outcome, _ = rig.core.reset_grasp(False, rig.t)
    assert outcome is ResetOutcome.RETURNING
    assert rig.core.commanded() == pytest.approx(grasp, abs=1 / 80)


def test_reset_refused_without_fresh_positions():
    rig = Rig()
    rig.advance(0.5, hand_lines=False)
    outcome, message = rig.core.reset_grasp(True, rig.t)
    assert outcome is ResetOutcome.REFUSED_NOT_READY and "no fresh finger positions" in message


def test_firmware_restart_reactivates():
    rig = Rig()
    rig.advance(0.1)
    rig.hand(["Open Bionics - Artichoke V1.10"])
    assert not rig.core.session.streaming
    assert rig.core.status(rig.t).status is HandStatus.DISCONNECTED
    assert any("firmware restarted" in m for m in rig.messages(Level.WARN))


def test_emergency_stop_is_spaced_from_the_last_finger_line():
    # the firmware reads everything that arrives together as one command: an A5 right behind a
    # finger line would be swallowed, so the stop waits out the line spacing
    rig = Rig(command_period=0.02)
    rig.advance(0.1)
    rig.core.on_command([0.9, 0.9, 0.9], rig.t)
    assert len(rig.core.send_due(rig.t)) == 1
    delay, lines = rig.core.shutdown_lines(rig.t + 0.005)
    assert lines == [ak.EMERGENCY_STOP] and delay == pytest.approx(0.015)


def test_failed_handshake_recovers_once_the_firmware_answers_and_a_confirmed_reset_clears_it():
    # a firmware that does not answer (a demo cycle longer than reply_timeout, the hand unpowered):
    # the hand-shake fails, A5 goes out and FAULT is latched ...
    logs = []
    core = HandDriverCore(CoreConfig(banner_timeout=0.5, reply_timeout=1.0, stale_timeout=0.25),
                          ak.StrokeMap(), FsrCalibration.default(), lambda level, msg: logs.append(msg))
    core.on_hand_link(True, "open", 0.0)
    core.on_fsr_link(True, "open", 0.0)
    written, t = [], 0.0
    while t < 3.0:
        t = round(t + 0.01, 9)
        written += core.tick(t)
    assert core.session.state is ak.SessionState.FAILED
    assert core.status(t).status is HandStatus.FAULT and ak.EMERGENCY_STOP in written
    assert written.count(ak.HELP) >= 2               # asked at the banner timeout, and asked again since
    # ... then the firmware speaks again: it boots (banner) with research mode persisted in EEPROM
    core.on_hand_line("Open Bionics - Artichoke V1.10", t)
    for _ in range(5):
        t = round(t + 0.01, 9)
        core.on_hand_line(RAW, t)
        core.on_fsr_line(fsr_board.format_sample(int(t * 1000), [600, 600, 600]), t)
        core.tick(t)
    assert core.session.streaming, core.session.state
    assert core.status(t).status is HandStatus.FAULT  # still latched: the operator must confirm
    assert core.reset_grasp(False, t)[0] is ResetOutcome.REFUSED_FAULT
    outcome, message = core.reset_grasp(True, t)
    assert outcome is ResetOutcome.REGISTERED, message
    assert core.status(t).status is HandStatus.OK


def test_a_board_clock_fault_shows_on_the_status_and_does_not_blind_the_reflex():
    rig = Rig()
    rig.advance(1.0)
    assert rig.core.status(rig.t).status is HandStatus.OK
    rig.board_rate = 0.97                    # 3 % slow: far beyond a ceramic resonator's 0.5 %
    rig.advance(6.0)                         # a rate is judged over at least 5 s of history
    sample = rig.core.status(rig.t)
    assert sample.status is HandStatus.CLOCK_FAULT and "FSR board clock" in sample.message, sample
    assert any("FSR board clock" in m for m in rig.messages(Level.WARN))
    # the stamps follow the fitted rate (fresh for the reactive loop) and commands still go out
    tactile, _ = rig.fsr((1.0, 1.0, 1.0))
    assert rig.t - 0.025 < tactile.stamp <= rig.t
    assert rig.core.on_command([0.7, 0.7, 0.7], rig.t) is CommandVerdict.FORWARDED
    assert any(o.startswith("F") for o in rig.advance(0.1))
